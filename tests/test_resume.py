"""Exact resume after a kill, for one seed and for stacked seeds: SIGKILL a training process,
resume, compare with an uninterrupted run; damaged and older resume checkpoints are refused."""

import csv
import hashlib
import io
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch

from uavnav import config as C
from uavnav.cli import main
from uavnav.env import UAVNavEnv
from uavnav.training.loop import train_seeds
from uavnav.training.runfolder import RESUME_FILE

SETTINGS = [
    "train.episodes=16",
    "train.eval_every=4",
    "train.eval_maps=3",
    "train.checkpoint_every=4",
    "agent.learning_starts=32",
    "agent.batch_size=16",
    "agent.warmup_steps=50",
    "agent.buffer_size=1000",  # more than a run's steps, and resume states of a few hundred kB
]


def rows_without_wall_time(path):
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


def cli_process(*args):
    """``python -m uavnav.cli train ARGS --no-progress --no-tensorboard``, output discarded."""
    argv = [sys.executable, "-m", "uavnav.cli", "train", *args, "--no-progress", "--no-tensorboard"]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def start_training(out, agent, extra=(), seeds=("--seed", "5")):
    settings = [arg for item in [*SETTINGS, *extra] for arg in ("--set", item)]
    return cli_process("--agent", agent, *seeds, "--out", str(out), *settings)


def reference_run(tmp_path, agent, seeds, extra=()):
    """The uninterrupted run a resumed one must equal: ``reference`` for one seed, its
    ``seed-S`` folders for several (stacked, as ``--seeds`` trains them)."""
    out = tmp_path / "reference"
    cfg = C.build({}, [*SETTINGS, *extra], agent=agent)
    outs = [out] if len(seeds) == 1 else [out / f"seed-{s}" for s in seeds]
    train_seeds(cfg, seeds, outs, progress=False, tensorboard=False)
    return out


def same_logs(out, reference, runs=("",)):
    """Whether every run's metrics.csv and evaluations.csv equal the reference's (wall-time
    columns aside)."""
    return all(
        rows_without_wall_time(out / run / name) == rows_without_wall_time(reference / run / name)
        for run in runs
        for name in ("metrics.csv", "evaluations.csv")
    )


def resume_matches(out, reference, runs=("",)):
    """``uavnav train --resume`` on ``out``; True if its logs then equal the reference's."""
    assert main(["train", "--resume", "--out", str(out), "--no-progress", "--no-tensorboard"]) == 0
    return same_logs(out, reference, runs)


def snapshot(folder):
    """Every file under ``folder`` with its bytes' hash and modification time."""
    return {
        p: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def kill_after(proc, out, episodes, timeout=120, delay=0.0):
    """SIGKILL ``proc`` ``delay`` seconds after metrics.csv has ``episodes`` rows (or once it
    finished)."""
    deadline = time.monotonic() + timeout
    path = out / "metrics.csv"
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and len(path.read_text().splitlines()) - 1 >= episodes:
            break
        time.sleep(0.01)
    time.sleep(delay)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.fixture(scope="module")
def killed_dqn(tmp_path_factory):
    """A dqn run of seed 5 killed after episode 9 (resumable from episode 8), and the run it
    must become: ``(killed, reference)``, copied per test."""
    root = tmp_path_factory.mktemp("dqn")
    reference = reference_run(root, "dqn", [5])
    out = root / "killed"
    kill_after(start_training(out, "dqn"), out, 9)
    assert (out / "checkpoints" / RESUME_FILE).is_file() and not (out / "summary.json").exists()
    return out, reference


@pytest.fixture
def interrupted(killed_dqn, tmp_path):
    """This test's copy of the killed run; the reference (read only)."""
    out = tmp_path / "killed"
    shutil.copytree(killed_dqn[0], out)
    return out, killed_dqn[1]


def test_an_env_goes_on_from_its_state_mid_episode():
    """UAVNavEnv.state_dict mid-episode: a fresh env loaded with it takes the same steps, and
    draws the same next maps, as the env it came from."""
    env, copy = UAVNavEnv(), UAVNavEnv()
    env.reset(seed=3)
    env.reset()
    for action in (1, 1, 4):
        env.step(action)
    state = torch.load(_saved(env.state_dict()), weights_only=True)  # as a checkpoint holds it
    obs = copy.load_state_dict(state)
    assert copy.trajectory == env.trajectory and copy.position == env.position
    for action in (4, 4, 1):  # hover twice, then right into the wall at (3, 0): a collision
        a, b = env.step(action), copy.step(action)
        assert (a[0] == b[0]).all() and a[1:4] == b[1:4], action
        assert a[4]["position"] == b[4]["position"] and a[4]["signal"] == b[4]["signal"]
    assert obs.shape == env.observation_space.shape
    assert (env.reset()[0] == copy.reset()[0]).all()  # the generator went on alike
    assert env.random_obstacles == copy.random_obstacles


def _saved(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return buffer


def test_killed_run_resumes_to_the_uninterrupted_metrics(tmp_path):
    """One seed, killed after episode 6 (dqn's kill is in the tests below)."""
    agent, kill_at = "improved_noisy_dqn", 6
    reference = reference_run(tmp_path, agent, [5])
    out = tmp_path / "killed"
    kill_after(start_training(out, agent), out, kill_at)
    assert not (out / "summary.json").exists()  # really interrupted
    assert resume_matches(out, reference)
    assert not (out / "checkpoints" / "resume.pt").exists()  # removed once finished


def test_resume_before_the_first_checkpoint_starts_again(killed_dqn, tmp_path):
    reference = killed_dqn[1]
    out = tmp_path / "early"
    kill_after(start_training(out, "dqn"), out, 1)
    assert resume_matches(out, reference)


def test_resume_errors(tmp_path, capsys):
    assert main(["train", "--resume", "--out", str(tmp_path / "none")]) == 2
    assert "holds no run" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(tmp_path), "--episodes", "3"]) == 2
    assert "drop --episodes" in capsys.readouterr().err


def test_killed_stack_resumes_every_seed_to_the_uninterrupted_metrics(tmp_path):
    """Three stacked seeds, killed while each is inside an episode of its own: the resumed stack
    writes the logs of the uninterrupted one for every seed."""
    agent, kill_at = "improved_noisy_dqn", 6
    seeds = [5, 6, 7]
    runs = [f"seed-{s}" for s in seeds]
    reference = reference_run(tmp_path, agent, seeds)
    out = tmp_path / "stack"
    # the first seed writes the stack's resume points (after its episodes 4, 8, 12)
    kill_after(start_training(out, agent, seeds=("--seeds", "5,6,7")), out / "seed-5", kill_at)
    assert not any((out / run / "summary.json").exists() for run in runs)
    states = [
        torch.load(out / run / "checkpoints" / RESUME_FILE, weights_only=True) for run in runs
    ]
    assert len({s["env_steps"] for s in states}) == 1  # one resume point for the stack
    assert any(s["env"]["step"] > 0 for s in states)  # a seed was stopped mid-episode
    assert resume_matches(out, reference, runs)
    assert not any((out / run / "checkpoints" / RESUME_FILE).exists() for run in runs)


def test_a_stack_stopped_after_a_seed_finished_resumes_the_others(tmp_path):
    """Seeds finish at different steps: a stack stopped after one has finished leaves that
    seed's files as they are, and the resumed stack goes on with the others only."""
    seeds, runs = [5, 6], ["seed-5", "seed-6"]
    every = ["train.eval_every=1"]  # the hook below sees every episode end
    reference = reference_run(tmp_path, "dqn", seeds, extra=every)
    ends = [
        int(rows_without_wall_time(reference / r / "metrics.csv")[-1]["env_steps"]) for r in runs
    ]
    first, last = sorted(range(2), key=lambda k: ends[k])
    assert ends[first] < ends[last]  # the seeds finish at different steps

    class Stop(Exception):
        pass

    def stop_once_a_seed_finished(seed, episode, env_steps, ev):
        if seed == seeds[last] and env_steps > ends[first] and episode < 16:
            raise Stop

    out = tmp_path / "stack"
    cfg = C.build({}, [*SETTINGS, *every], agent="dqn")
    with pytest.raises(Stop):
        train_seeds(
            cfg, seeds, [out / r for r in runs], progress=False, tensorboard=False,
            on_evaluation=stop_once_a_seed_finished,
        )  # fmt: skip
    assert (out / runs[first] / "summary.json").exists()
    assert not (out / runs[last] / "summary.json").exists()
    finished = snapshot(out / runs[first])
    assert resume_matches(out, reference, runs)
    assert snapshot(out / runs[first]) == finished  # the finished seed is left as it was


def test_reproduce_plans_interrupted_runs_as_resume_jobs(tmp_path):
    from uavnav.experiments.reproduce import load_preset, plan_jobs, run_dir

    preset = load_preset("smoke", seeds=[0, 1], agents=["dqn"])
    run = run_dir(tmp_path, "dqn", 1)
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "resume.pt").write_bytes(b"x")
    # an interrupted run holds the config.toml train_run() wrote first (the plan checks it)
    cfg = C.build(preset.config("dqn").to_dict(), ["train.seed=1"])
    (run / "config.toml").write_text(C.to_toml(cfg))
    jobs = plan_jobs(tmp_path, preset, workers=2)
    assert [(j.seeds, j.resume) for j in jobs] == [((1,), True), ((0,), False)]


def test_an_older_resume_checkpoint_is_refused_in_one_line_leaving_the_folder_untouched(
    interrupted, capsys
):
    out = interrupted[0]
    path = out / "checkpoints" / RESUME_FILE
    state = torch.load(path, weights_only=True)
    torch.save({**state, "format": "uavnav-resume-1"}, path)  # as an older uavnav wrote it
    before = snapshot(out)
    assert main(["train", "--resume", "--out", str(out), "--no-progress"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "older uavnav (resume format 1" in err[0], err
    assert "without --resume" in err[0] and str(path) in err[0]
    assert captured.out == ""
    assert snapshot(out) == before


def test_a_cut_off_resume_checkpoint_is_refused_in_one_line_leaving_the_folder_untouched(
    interrupted, capsys
):
    out = interrupted[0]
    path = out / "checkpoints" / RESUME_FILE
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    before = snapshot(out)
    assert main(["train", "--resume", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "damaged or cut off" in err[0] and str(path) in err[0], err
    assert snapshot(out) == before


def test_one_damaged_seed_refuses_the_whole_stack_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "stack"
    kill_after(start_training(out, "dqn", seeds=("--seeds", "5,6")), out / "seed-5", 9)
    path = out / "seed-6" / "checkpoints" / RESUME_FILE
    path.write_bytes(b"PK\x03\x04 not a whole checkpoint")
    before = snapshot(out)
    assert main(["train", "--resume", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0], err
    assert snapshot(out) == before


def test_a_kill_during_writes_leaves_the_last_good_state(interrupted):
    """A half-written metrics row and a temp file from an interrupted checkpoint write (what a
    SIGKILL inside CsvLog.write or save_checkpoint leaves) do not disturb the resume."""
    out, reference = interrupted
    with open(out / "metrics.csv", "a") as fh:
        fh.write("1")  # the start of a row, cut off: episode "1..." must not be kept
    (out / "checkpoints" / ".resume.abc123.pt").write_bytes(b"\x80\x02partial")
    assert resume_matches(out, reference)


def test_repeated_kills_of_a_stack_with_a_resume_point_every_episode(tmp_path):
    """A stack of two seeds killed twice, at staggered moments, with a resume point at
    each of the first seed's episode ends (so a kill can land inside a resume write), resumed each
    time: still the logs of the uninterrupted stack."""
    every = ["train.checkpoint_every=1"]
    runs = ["seed-5", "seed-6"]
    reference = reference_run(tmp_path, "dqn", [5, 6], extra=every)
    out = tmp_path / "killed"
    proc = start_training(out, "dqn", extra=every, seeds=("--seeds", "5,6"))
    for kill_at, delay in ((4, 0.0), (10, 0.03)):
        kill_after(proc, out / "seed-5", kill_at, delay=delay)
        assert not (out / "seed-5" / "summary.json").exists()
        proc = cli_process("--resume", "--out", str(out))
    proc.wait()
    assert proc.returncode == 0
    assert same_logs(out, reference, runs)


def test_resume_of_a_checkpoint_written_before_a_config_field_existed(interrupted):
    """A field added to the config since the checkpoint was written takes its default."""
    out, reference = interrupted
    path = out / "checkpoints" / "resume.pt"
    state = torch.load(path, weights_only=True)
    del state["config"]["agent"]["learn_sigma"]  # as written before learn_sigma existed
    torch.save(state, path)
    assert resume_matches(out, reference)
