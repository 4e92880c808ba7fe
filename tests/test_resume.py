"""Exact resume after a kill (issue 6): SIGKILL a training process, resume, compare."""

import csv
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from uavnav import config as C
from uavnav.cli import main
from uavnav.train import train

SETTINGS = [
    "train.episodes=16",
    "train.eval_every=4",
    "train.eval_maps=3",
    "train.checkpoint_every=4",
    "agent.learning_starts=32",
    "agent.batch_size=16",
    "agent.warmup_steps=50",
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


def reference_run(tmp_path, agent, seed, extra=()):
    """The uninterrupted run a resumed one must equal."""
    out = tmp_path / "reference"
    cfg = C.build({}, [*SETTINGS, *extra, f"train.seed={seed}"], agent=agent)
    train(cfg, out, progress=False, tensorboard=False)
    return out


def resume_matches(out, reference):
    """``uavnav train --resume`` on ``out``; True if its logs then equal the reference's."""
    assert main(["train", "--resume", "--out", str(out), "--no-progress", "--no-tensorboard"]) == 0
    return all(
        rows_without_wall_time(out / name) == rows_without_wall_time(reference / name)
        for name in ("metrics.csv", "evaluations.csv")
    )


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


@pytest.mark.parametrize(("agent", "kill_at"), [("improved_noisy_dqn", 6), ("dqn", 10)])
def test_killed_run_resumes_to_the_uninterrupted_metrics(agent, kill_at, tmp_path):
    reference = reference_run(tmp_path, agent, seed=5)
    out = tmp_path / "killed"
    kill_after(start_training(out, agent), out, kill_at)
    assert not (out / "summary.json").exists()  # really interrupted
    assert resume_matches(out, reference)
    assert not (out / "checkpoints" / "resume.pt").exists()  # removed once finished


def test_resume_before_the_first_checkpoint_starts_again(tmp_path):
    reference = reference_run(tmp_path, "dqn", seed=5)
    out = tmp_path / "early"
    kill_after(start_training(out, "dqn"), out, 1)
    assert resume_matches(out, reference)


def test_resume_errors(tmp_path, capsys):
    assert main(["train", "--resume", "--out", str(tmp_path / "none")]) == 2
    assert "holds no run" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(tmp_path), "--episodes", "3"]) == 2
    assert "drop --episodes" in capsys.readouterr().err


def test_batched_run_killed_then_resumed_seed_by_seed(tmp_path):
    reference = reference_run(tmp_path, "improved_noisy_dqn", seed=6)
    out = tmp_path / "batch"
    proc = start_training(out, "improved_noisy_dqn", seeds=("--seeds", "5,6"))
    kill_after(proc, out / "seed-6", 9)
    assert not (out / "seed-6" / "summary.json").exists()
    assert (out / "seed-6" / "checkpoints" / "resume.pt").exists()
    assert resume_matches(out / "seed-6", reference)


def test_reproduce_plans_interrupted_runs_as_resume_jobs(tmp_path):
    from uavnav.experiments.reproduce import load_preset, plan_jobs, run_dir

    preset = load_preset("smoke", seeds=[0, 1], agents=["dqn"])
    run = run_dir(tmp_path, "dqn", 1)
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "resume.pt").write_bytes(b"x")
    # an interrupted run holds the config.toml train() wrote first (the plan checks it)
    cfg = C.build(preset.config("dqn").to_dict(), ["train.seed=1"])
    (run / "config.toml").write_text(C.to_toml(cfg))
    jobs = plan_jobs(tmp_path, preset, workers=2)
    assert [(j.seeds, j.resume) for j in jobs] == [((1,), True), ((0,), False)]


def test_a_kill_during_writes_leaves_the_last_good_state(tmp_path):
    """A half-written metrics row and a temp file from an interrupted checkpoint write (what a
    SIGKILL inside CsvLog.write or save_checkpoint leaves) do not disturb the resume."""
    reference = reference_run(tmp_path, "dqn", seed=5)
    out = tmp_path / "killed"
    kill_after(start_training(out, "dqn"), out, 9)
    with open(out / "metrics.csv", "a") as fh:
        fh.write("1")  # the start of a row, cut off: episode "1..." must not be kept
    (out / "checkpoints" / ".resume.abc123.pt").write_bytes(b"\x80\x02partial")
    assert resume_matches(out, reference)


def test_repeated_kills_with_a_checkpoint_every_episode(tmp_path):
    """Killed three times, at staggered moments of runs that checkpoint after every episode
    (so a kill can land inside a checkpoint write), resumed each time: still the same logs."""
    every = ["train.checkpoint_every=1"]
    reference = reference_run(tmp_path, "dqn", seed=5, extra=every)
    out = tmp_path / "killed"
    proc = start_training(out, "dqn", extra=every)
    for kill_at, delay in ((3, 0.0), (7, 0.02), (12, 0.05)):
        kill_after(proc, out, kill_at, delay=delay)
        assert not (out / "summary.json").exists()
        proc = cli_process("--resume", "--out", str(out))
    proc.wait()
    assert proc.returncode == 0
    assert all(
        rows_without_wall_time(out / name) == rows_without_wall_time(reference / name)
        for name in ("metrics.csv", "evaluations.csv")
    )


def test_resume_of_a_checkpoint_written_before_a_config_field_existed(tmp_path):
    """A field added to the config since the checkpoint was written takes its default."""
    reference = reference_run(tmp_path, "dqn", seed=5)
    out = tmp_path / "older"
    kill_after(start_training(out, "dqn"), out, 9)
    path = out / "checkpoints" / "resume.pt"
    state = torch.load(path, weights_only=True)
    del state["config"]["agent"]["learn_sigma"]  # as written before learn_sigma existed
    torch.save(state, path)
    assert resume_matches(out, reference)
