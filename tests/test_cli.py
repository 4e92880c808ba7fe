"""The ``uavnav`` command: map picture and clear errors on bad input."""

import subprocess
import sys

import pytest

from uavnav.cli import main


def test_map_writes_png_and_prints_the_optimum(tmp_path, capsys):
    out = tmp_path / "fig" / "map.png"
    assert main(["map", "--seed", "3", "--out", str(out), "--ascii"]) == 0
    text = capsys.readouterr().out
    assert "shortest path (BFS): 28 steps" in text
    assert "reaches the goal in 28 steps" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.parent.glob(".*"))  # no temp file left behind
    ascii_rows = [line for line in text.splitlines() if line[:15].count(".") > 3]
    assert len(ascii_rows) == 15 and sum(r[:15].count("*") for r in ascii_rows) == 27


def test_map_accepts_env_overrides(capsys):
    assert main(["map", "--set", "env.n_random=10", "--set", "env.kappa=0.5"]) == 0
    assert "10 random obstacles" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["map", "--set", "env.kappa=2"], "env.kappa"),
        (["map", "--set", "env.nrandom=3"], "did you mean 'n_random'"),
        (["map", "--set", "kappa"], "expected section.field=value"),
        (["map", "--set", "env.goal=[3, 0]"], "inside a fixed obstacle"),
        (["map", "--set", "env.obs_mode=pixels"], "env.obs_mode"),
        (["map", "--set", "env.reward_weights=[0.5, 0.5]"], "env.reward_weights"),
        (["map", "--gamma", "2"], "gamma"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_console_script_usage_errors_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "uavnav.cli", "map", "--seed", "x"], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "invalid int value" in proc.stderr and "Traceback" not in proc.stderr
    help_text = subprocess.run(
        [sys.executable, "-m", "uavnav.cli", "map", "--help"], capture_output=True, text=True
    ).stdout
    for option in ("--seed", "--out", "--ascii", "--gamma", "--set"):
        assert option in help_text


def test_written_files_follow_the_umask(tmp_path):
    import os

    from uavnav.files import atomic_write_text

    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("how", ["script", "python -m"])
def test_version_from_the_script_and_python_m_uavnav(how):
    from pathlib import Path

    from uavnav import __version__

    script = str(Path(sys.executable).with_name("uavnav"))
    argv = [script] if how == "script" else [sys.executable, "-m", "uavnav"]
    out = subprocess.run([*argv, "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"uavnav {__version__}"


def test_a_closed_pipe_ends_the_command_quietly():
    """`uavnav ... | head -1`: no "Broken pipe" error, exit 0."""
    code = (
        "import sys, uavnav.cli as c, uavnav.cli.env as m\n"
        "m.cmd_map = lambda args: [print('x' * 100) for _ in range(100_000)] and 0\n"
        "sys.exit(c.main(['map']))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.readline()
    proc.stdout.close()  # the reader goes away
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0
    assert err == ""


# ---------------------------------------------------------------- evaluate: any policy
def table(text):
    """The ``key  value`` rows of evaluation tables, in order."""
    rows = [line.strip().rsplit("  ", 1) for line in text.splitlines() if line.startswith("  ")]
    return [(k.strip(), v.strip()) for k, v in rows]


def test_evaluate_a_function_by_module_and_by_file(tmp_path, capsys, monkeypatch):
    (tmp_path / "mypolicies.py").write_text("def hover(obs):\n    return 4\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    monkeypatch.delitem(sys.modules, "mypolicies", raising=False)
    assert main(["evaluate", "--policy", "mypolicies:hover", "--maps", "3"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("mypolicies:hover, mypolicies, held-out maps from seed 10000")
    rows = dict(table(out))
    assert rows["success rate"] == "0.0%" and rows["mean steps"] == "40.00"
    argv = ["evaluate", "--policy", "./mypolicies.py:hover", "--maps", "3"]
    assert main([*argv, "--set", "env.max_steps=30"]) == 0
    assert dict(table(capsys.readouterr().out))["mean steps"] == "30.00"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate"], "give one of DIR, --policy MODULE:FUNCTION or --sb3 MODEL.zip"),
        (["evaluate", "x", "--sb3", "m.zip"], "; got DIR and --sb3"),
        (["evaluate", "--policy", "nosuchmodule:f"], "cannot import nosuchmodule"),
        (
            ["evaluate", "--policy", "uavnav.env.oracle:nothing"],
            "uavnav.env.oracle has no 'nothing'",
        ),
        (["evaluate", "--policy", "uavnav.env.oracle"], "expected MODULE:FUNCTION"),
        (["evaluate", "--policy", "uavnav:ENV_ID"], "ENV_ID is not callable"),
        (["evaluate", "--policy", "uavnav:ENV_ID", "--checkpoint", "c"], "--checkpoint: needs"),
        (["evaluate", "--sb3", "missing.zip"], "missing.zip: not found"),
        (["evaluate", "--policy", "m:f", "--algo", "ppo"], "--algo: names the algorithm"),
        (["evaluate", "--policy", "m:f", "--set", "agent.lr=1"], "only env fields"),
    ],
)
def test_evaluate_bad_input_is_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_evaluate_an_sb3_model_file_and_an_sb3_run_folder(trained_run, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    run = trained_run("sb3_dqn")
    assert main(["evaluate", str(run), "--maps", "2"]) == 0  # an SB3 run folder
    from_run = capsys.readouterr().out
    assert from_run.startswith(f"sb3_dqn, {run / 'checkpoints' / 'final.zip'}")
    assert main(["evaluate", "--sb3", str(run / "checkpoints" / "final.zip"), "--maps", "2"]) == 0
    from_file = capsys.readouterr().out
    assert from_file.startswith("DQN, ") and table(from_file) == table(from_run)
    assert main(["evaluate", "--sb3", str(run / "checkpoints" / "final.zip"), "--algo", "dqn"]) == 0


def test_evaluate_a_folder_of_seeds_prints_each_and_the_mean(tmp_path, capsys):
    import json

    import uavnav

    tiny = dict(episodes=2, eval_maps=2, learning_starts=16, batch_size=16, tensorboard=False)
    uavnav.train(agent="dqn", out=tmp_path, seeds=[0, 1], **tiny)
    uavnav.train(agent="dqn", out=tmp_path / "seed-1", seed=1, overwrite=True, **tiny)
    assert main(["evaluate", str(tmp_path), "--maps", "3"]) == 0
    out = capsys.readouterr().out
    assert out.count("held-out maps from seed 10000") == 2
    assert "mean over 2 seeds (seed-0, seed-1)" in out
    rows = table(out)
    assert len(rows) == 3 * 7
    payload = json.loads((tmp_path / "evaluation.json").read_text())
    per_seed = [payload["seeds"][s]["mean_return"] for s in ("seed-0", "seed-1")]
    assert payload["mean"]["mean_return"] == pytest.approx(sum(per_seed) / 2)
    assert rows[-2] == ("mean return", f"{payload['mean']['mean_return']:.2f}")
    assert (tmp_path / "seed-0" / "evaluation.json").is_file()
    assert main(["evaluate", str(tmp_path), "--render", "x.png"]) == 2
    assert "give one of the seed folders" in capsys.readouterr().err


def test_train_reads_a_presets_run_tables_and_says_what_it_ignores(tmp_path, capsys):
    from uavnav import config as C
    from uavnav.experiments.reproduce import PRESET_DIR

    smoke = PRESET_DIR / "smoke.toml"
    argv = ["train", "--config", str(smoke), "--agent", "dqn", "--episodes", "2"]
    assert main([*argv, "--out", str(tmp_path), "--no-progress", "--no-tensorboard"]) == 0
    err = capsys.readouterr().err
    assert err.count("note:") == 1 and "ignores [reproduce] (episodes = 30, seeds = [0, 1])" in err
    assert f"uavnav reproduce --preset {smoke}" in err
    cfg = C.build(C.load_toml(tmp_path / "config.toml"))
    assert cfg.agent.learning_starts == 32 and cfg.train.eval_maps == 5  # its [agent], [train]
    ablation = PRESET_DIR / "ablation.toml"
    assert main(["config", "show", "--config", str(ablation)]) == 0
    assert "ignores [reproduce] and [variants.*]" in capsys.readouterr().err
