"""uavnav sweep: grid parsing, point names, the local and Ray backends, reruns (issue 7)."""

import json

import pytest

from uavnav.cli import main
from uavnav.experiments.sweep import grid_points, parse_grid, point_name, sweep_preset

#: a run of a few seconds: 3 episodes of 40 steps, a final evaluation on 2 maps
TINY = [
    "agent.batch_size=16",
    "agent.learning_starts=32",
    "train.eval_every=0",
    "train.eval_maps=2",
    "train.checkpoint_every=0",
]


def _sets(*items):
    return [arg for item in items for arg in ("--set", item)]


# ---------------------------------------------------------------- the grid
def test_grid_values_are_read_like_set_values_in_the_order_given():
    axes = parse_grid(
        ["agent.noise_reset_every=1,10,40", "agent.lr=1e-4, 3e-4", "agent.double=true,false"]
    )
    assert [a.key for a in axes] == ["agent.noise_reset_every", "agent.lr", "agent.double"]
    assert axes[0].values == (1, 10, 40) and axes[1].values == (1e-4, 3e-4)
    assert axes[2].values == (True, False) and axes[1].texts == ("1e-4", "3e-4")
    assert parse_grid(["agent.lr_schedule=constant,warmup_cosine"])[0].values == (
        "constant",
        "warmup_cosine",
    )


def test_point_names_are_deterministic_and_filesystem_safe():
    assert point_name([("agent.noise_reset_every", 1), ("agent.lr", 1e-4)]) == (
        "noise_reset_every=1,lr=0.0001"
    )
    assert (
        point_name([("agent.double", False), ("agent.loss", "huber")]) == "double=false,loss=huber"
    )
    assert point_name([("env.x", "a/b c")]) == "x=a_b_c"
    # a field name two axes share keeps its section
    assert point_name([("env.seed", 1), ("train.seed", 2), ("agent.lr", 0.5)]) == (
        "env.seed=1,train.seed=2,lr=0.5"
    )
    points = grid_points(parse_grid(["agent.noise_reset_every=1,10,40", "agent.lr=1e-4,3e-4"]))
    assert [n for n, _ in points] == [
        "noise_reset_every=1,lr=0.0001",
        "noise_reset_every=1,lr=0.0003",
        "noise_reset_every=10,lr=0.0001",
        "noise_reset_every=10,lr=0.0003",
        "noise_reset_every=40,lr=0.0001",
        "noise_reset_every=40,lr=0.0003",
    ]
    assert points[1][1] == ("agent.noise_reset_every=1", "agent.lr=3e-4")


GRID_ERRORS = [
    (["agent.lr"], "expected section.field=V1,V2"),
    (["lr=1,2"], "expected section.field=V1,V2"),
    (["agent.lr=1e-4,,3e-4"], "empty value"),
    (["agent.lr=1e-4,1e-4"], "repeated value"),
    (["agent.lr=1e-4", "agent.lr=3e-4"], "given twice"),
    (["train.seed=1,2"], "--seeds"),
    (["agent.name=dqn,double_dqn"], "--agent"),
    ([], "at least one"),
]


@pytest.mark.parametrize("items,message", GRID_ERRORS)
def test_malformed_grids_are_refused(items, message):
    with pytest.raises(ValueError, match=message):
        parse_grid(items)


@pytest.mark.parametrize(
    "item,message",
    [
        ("agent.lrr=1e-4,3e-4", r"--grid agent\.lrr=1e-4: unknown field agent\.lrr"),
        ("agent.lr=3e-4,0", r"--grid agent\.lr=0: agent\.lr"),
        ("agent.target_update=soft,medium", r"agent\.target_update: must be one of"),
        ("envv.n_random=1,2", r"unknown config section 'envv'"),
    ],
)
def test_bad_grid_fields_and_values_name_the_field(item, message):
    with pytest.raises((ValueError, TypeError), match=message):
        sweep_preset("dqn", parse_grid([item]), [0], 3)


def test_cli_refuses_a_bad_grid_before_any_work(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--agent", "dqn", "--grid", "agent.gama=0.9,0.99", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "agent.gama" in err and "did you mean 'gamma'" in err
    assert not out.exists()
    argv = ["sweep", "--agent", "dqn", "--grid", "agent.lr=1e-4", "--out", str(out)]
    assert main([*argv, "--address", "auto"]) == 2
    assert "only with --backend ray" in capsys.readouterr().err
    assert main([*argv, "--seeds", "0,0"]) == 2
    assert main([*argv, "--workers", "0"]) == 2
    assert not out.exists()


# ---------------------------------------------------------------- end to end
def test_local_sweep_writes_run_folders_and_a_report_and_skips_finished_points(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = [
        "sweep",
        "--agent",
        "dqn",
        "--grid",
        "agent.lr=1e-4,3e-4",
        "--seeds",
        "0",
        "--episodes",
        "3",
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-progress",
        *_sets(*TINY),
    ]
    assert main(argv) == 0
    assert "2 points x 1 seed x 3 episodes of dqn on the local backend" in capsys.readouterr().out
    runs = [out / "runs" / p / "seed-0" for p in ("lr=0.0001", "lr=0.0003")]
    for run in runs:
        assert (run / "summary.json").is_file()
        assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3
    assert "lr = 0.0003" in (runs[1] / "config.toml").read_text()
    meta = json.loads((out / "reproduce.json").read_text())
    assert meta["kind"] == "sweep" and meta["backend"] == "local"
    assert meta["groups"]["lr=0.0003"] == {
        "agent": "dqn",
        "set": ["agent.lr=3e-4"],
        "removes": None,
    }
    text = (out / "report.md").read_text()
    assert text.startswith("# Sweep report") and "Ranked by held-out success" in text
    assert "`lr=0.0001`" in text and "`lr=0.0003`" in text
    # Fig. 2 shows the network this sweep trained, not a default Improved one
    assert "Fig. 2: the DQN network (config of runs/" in text
    assert "Improved" not in text.split("## Figures")[1].split("Fig. 3")[0]
    stamps = [(r / "summary.json").stat().st_mtime_ns for r in runs]
    # a rerun with one more value trains only the new point
    argv[argv.index("agent.lr=1e-4,3e-4")] = "agent.lr=1e-4,3e-4,1e-3"
    assert main(argv) == 0
    assert [(r / "summary.json").stat().st_mtime_ns for r in runs] == stamps
    assert (out / "runs" / "lr=0.001" / "seed-0" / "summary.json").is_file()
    # the same folder with another agent under the same point names is refused
    argv[argv.index("dqn")] = "double_dqn"
    assert main(argv) == 2
    assert "group lr=0.0001 was run as dqn" in capsys.readouterr().err


def test_ray_sweep_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    argv = [
        "sweep",
        "--agent",
        "dqn",
        "--grid",
        "agent.double=false,true",
        "--episodes",
        "2",
        "--out",
        str(out),
        "--backend",
        "ray",
        "--workers",
        "1",
        "--no-progress",
        *_sets(*TINY),
    ]
    assert main(argv) == 0
    for point in ("double=false", "double=true"):
        assert (out / "runs" / point / "seed-0" / "summary.json").is_file()
    assert json.loads((out / "reproduce.json").read_text())["backend"] == "ray"
    assert (out / "report.md").read_text().startswith("# Sweep report")


def test_missing_ray_is_one_line_naming_the_extra(monkeypatch, tmp_path, capsys):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    argv = ["sweep", "--agent", "dqn", "--grid", "agent.lr=1e-4", "--out", str(tmp_path / "s")]
    assert main([*argv, "--backend", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and 'pip install "uavnav[ray]"' in err
    assert not (tmp_path / "s").exists()
