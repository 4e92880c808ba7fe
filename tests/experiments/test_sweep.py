"""uavnav sweep: grid parsing, point names, the local and Ray backends, reruns (issue 7)."""

import json
import os

import pytest

from uavnav.cli import main
from uavnav.experiments.backends import LocalBackend, drive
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
    assert point_name([("env.x", -1), ("env.y", "a-b")]) == "x=-1,y=a-b"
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
    (["agent.lr=1e-4,0.0001"], "repeated value"),  # the same value, written twice
    (["agent.lr=1e-4", "agent.lr=3e-4"], "given twice"),
    (["train.seed=1,2"], "--seeds"),
    (["agent.name=dqn,double_dqn"], "--agent"),
    (["train.episodes=3,4"], "--episodes"),
    ([], "at least one"),
]


@pytest.mark.parametrize("items,message", GRID_ERRORS)
def test_malformed_grids_are_refused(items, message):
    with pytest.raises(ValueError, match=message):
        parse_grid(items)


def test_points_whose_folder_names_collide_are_refused():
    with pytest.raises(ValueError, match="the same folder name"):
        grid_points(parse_grid(["env.x=a/b,a_b"]))


@pytest.mark.parametrize(
    ("seeds", "episodes", "message"),
    [
        ([-1], 3, "--seeds: expected distinct non-negative"),
        ([0], 0, "--episodes: must be at least 1"),
    ],
)
def test_bad_seeds_and_episodes_name_the_option(seeds, episodes, message):
    with pytest.raises(ValueError, match=message):
        sweep_preset("dqn", parse_grid(["agent.lr=1e-4"]), seeds, episodes)


def test_every_point_takes_the_sweeps_own_settings_under_its_values():
    axes = parse_grid(["agent.lr=1e-4,3e-4"])
    sections = {"env": {"n_random": 4}, "agent": {"lr": 0.5, "gamma": 0.9}}
    preset = sweep_preset("dqn", axes, [0], 3, sections)
    for name, lr in zip(preset.names, (1e-4, 3e-4), strict=True):
        cfg = preset.config(name)
        assert (cfg.env.n_random, cfg.agent.gamma, cfg.agent.lr) == (4, 0.9, lr)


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


# ---------------------------------------------------------------- the backends
def _fail_on_2(job):
    if job == 2:
        raise ValueError("job 2 failed")
    return job


class _Recorder:
    """A backend in this process, its calls recorded: a job's handle is the job, the first
    wait ends none, each later one the smallest job pending."""

    name, slots = "test", 1

    def __init__(self):
        self.calls, self.waits = [], 0

    def start(self, fn, n_jobs):
        self.fn = fn
        self.calls.append(("start", n_jobs))

    def submit(self, job):
        return job

    def wait(self, pending, timeout):
        self.calls.append("wait")
        self.waits += 1
        if self.waits == 1:
            return set(), set(pending)
        first = min(pending)
        return {first}, set(pending) - {first}

    def result(self, handle):
        return self.fn(handle)

    def cancel(self, pending):
        self.calls.append(("cancel", sorted(pending)))

    def close(self):
        self.calls.append("close")


def test_drive_ticks_after_every_wait_and_closes_the_backend():
    backend, ticks = _Recorder(), []
    drive(backend, lambda job: job, [1, 2], on_tick=lambda: ticks.append(backend.waits))
    assert backend.calls == [("start", 2), "wait", "wait", "wait", "close"]
    assert ticks == [1, 2, 3]  # the wait that ended no job too


def test_a_failed_job_cancels_the_others_and_closes_the_backend():
    backend = _Recorder()
    with pytest.raises(ValueError, match="job 2 failed"):
        drive(backend, _fail_on_2, [1, 2, 3])
    assert backend.calls[-2:] == [("cancel", [3]), "close"]


def test_a_failed_local_worker_stops_the_run_with_its_error():
    with pytest.raises(ValueError, match="job 2 failed"):
        drive(LocalBackend(1), _fail_on_2, [1, 2, 3])


def test_the_local_backend_has_one_worker_per_core_by_default():
    assert LocalBackend().slots == (os.cpu_count() or 1)


class _FakeRay:
    """The calls RayBackend makes of ``ray``, recorded."""

    def __init__(self, running=False, cpus=8.0):
        self.running, self.cpus, self.calls = running, cpus, []

    def is_initialized(self):
        return self.running

    def init(self, **kwargs):
        self.calls.append(("init", kwargs))
        self.running = True

    def cluster_resources(self):
        return {"CPU": self.cpus}

    def remote(self, **kwargs):
        self.calls.append(("remote", kwargs))
        return lambda fn: fn

    def shutdown(self):
        self.calls.append("shutdown")


def test_ray_backend_stops_only_the_ray_instance_it_started(monkeypatch):
    import uavnav.experiments.backends as B

    local = _FakeRay()
    monkeypatch.setattr(B, "import_ray", lambda: local)
    backend = B.RayBackend(workers=3, cpus_per_trial=0.5)
    backend.start(_fail_on_2, 4)
    backend.close()
    init = ("init", {"num_cpus": 3, "include_dashboard": False})
    assert local.calls == [init, ("remote", {"num_cpus": 0.5}), "shutdown"]
    cluster = _FakeRay(running=True, cpus=8.0)
    monkeypatch.setattr(B, "import_ray", lambda: cluster)
    backend = B.RayBackend(address="auto", cpus_per_trial=2)
    assert backend.slots == 4  # 8 CPUs, 2 a task
    backend.start(_fail_on_2, 4)
    backend.close()
    assert cluster.calls == [("remote", {"num_cpus": 2.0})]  # connected to, left running


def test_a_ray_backend_of_no_cpus_per_trial_is_refused(monkeypatch):
    import uavnav.experiments.backends as B

    monkeypatch.setattr(B, "import_ray", lambda: None)
    with pytest.raises(ValueError, match="--cpus-per-trial: must be positive, got 0"):
        B.make_backend("ray", cpus_per_trial=0)
