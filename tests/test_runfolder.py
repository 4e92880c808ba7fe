"""The run-folder writer of the training loop and the SB3 baselines, tested without training."""

import csv
import json
import math

import numpy as np
import pytest
import torch

from uavnav import config as C
from uavnav.files import load_checkpoint
from uavnav.training import runfolder
from uavnav.training.evaluate import Evaluation
from uavnav.training.runfolder import (
    EVAL_FIELDS,
    METRICS,
    RESUME_FILE,
    RESUME_FORMAT,
    RunFolder,
    metrics_row,
)

SETTINGS = [
    "train.episodes=5",
    "train.eval_every=2",
    "train.checkpoint_every=3",
    "agent.warmup_steps=10",
]


class FakeAgent:
    """Just what the writer asks of an agent: its state."""

    def __init__(self, value: float = 1.0) -> None:
        self.weight = torch.full((2, 3), value)

    def state_dict(self):
        return {"weight": self.weight.clone()}


def config(*extra):
    return C.build({}, [*SETTINGS, *extra], agent="dqn")


def row(episode, losses=(0.5, 1.5), smoothed=(0.25,)):
    return metrics_row(
        episode=episode,
        ep_return=-1.25 * episode,
        steps=10 + episode,
        success=episode % 2 == 0,
        collision=False,
        min_signal=np.float32(0.5),
        max_progress=episode,
        alpha=0.5,
        epsilon=0.9,
        lr=1e-3,
        losses=list(losses),
        smoothed=list(smoothed),
        env_steps=100 * episode,
        wall_time=0.1 * episode,
    )


def evaluation(gap=float("nan")):
    return Evaluation(
        maps=3,
        success_rate=0.0,
        collision_rate=1 / 3,
        mean_steps=40.0,
        mean_return=-12.5,
        optimality_gap=gap,
        return_gap=3.0,
    )


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def resume_checkpoint(folder, agent, episode):
    """A resume state as the loop writes one: tensors and plain types, after ``episode``."""
    return folder.resume_checkpoint(
        100 * episode,
        {
            "agent": agent.state_dict(),
            "buffer": {"obs": torch.arange(6.0).reshape(2, 3), "size": 2},
            "successes": [True, False],
            "clock": 1.5,
        },
    )


def test_metrics_row_means_the_losses_and_is_nan_without_updates():
    values = row(1)
    assert tuple(values) == METRICS
    assert values["loss"] == 1.0 and values["smoothed_loss"] == 0.25
    assert type(values["min_signal"]) is float and values["success"] is False
    empty = row(2, losses=(), smoothed=())
    assert math.isnan(empty["loss"]) and math.isnan(empty["smoothed_loss"])


def test_a_run_writes_rows_checkpoints_and_summary_last(tmp_path, monkeypatch):
    cfg = config()
    folder = RunFolder(tmp_path, cfg, tensorboard=True)
    assert not (tmp_path / "config.toml").exists()  # nothing is written before open()
    assert folder.resumed is None and folder.first_episode == 1
    folder.open()
    assert (tmp_path / "config.toml").read_text() == C.to_toml(cfg)
    agent = FakeAgent()
    for episode in range(1, 6):
        folder.episode(row(episode, losses=() if episode == 1 else (0.5, 1.5)))
        if folder.evaluation_due(episode):
            folder.evaluation(episode, 100 * episode, evaluation())
        if folder.checkpoint_due(episode):
            folder.checkpoint(agent, episode, 100 * episode)
        if folder.resume_due(episode):
            resume_checkpoint(folder, agent, episode)
    assert [e for e in range(1, 6) if folder.evaluation_due(e)] == [2, 4, 5]
    assert [e for e in range(1, 6) if folder.checkpoint_due(e)] == [3]
    assert (tmp_path / "checkpoints" / RESUME_FILE).is_file()

    written = []
    write = runfolder.atomic_write_text

    def recording(path, text):
        written.append(path.name)
        if path.name == "summary.json":  # by then the run's other files are final
            assert (tmp_path / "checkpoints" / "final.pt").is_file()
            assert not (tmp_path / "checkpoints" / RESUME_FILE).exists()
            assert folder.metrics._fh.closed and folder.evals._fh.closed
        return write(path, text)

    monkeypatch.setattr(runfolder, "atomic_write_text", recording)
    result = folder.finish(agent, 500, 0.0)
    assert written[-1] == "summary.json"
    folder.close()  # again: a no-op

    metrics = read_rows(tmp_path / "metrics.csv")
    assert tuple(metrics[0]) == METRICS
    assert [r["episode"] for r in metrics] == ["1", "2", "3", "4", "5"]
    assert metrics[0]["loss"] == "nan" and metrics[1]["loss"] == "1.0"
    assert metrics[1]["success"] == "1" and metrics[0]["success"] == "0"
    evals = read_rows(tmp_path / "evaluations.csv")
    assert tuple(evals[0]) == EVAL_FIELDS
    assert [r["episode"] for r in evals] == ["2", "4", "5"]
    assert evals[0]["optimality_gap"] == "nan" and evals[0]["env_steps"] == "200"
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episodes"] == 5 and summary["env_steps"] == 500 and summary["seed"] == 0
    assert summary["env_steps_per_s"] is None  # no wall time: no rate (JSON null, not NaN)
    assert summary["final_evaluation"]["optimality_gap"] is None
    assert result.episodes == 5 and result.env_steps == 500 and result.out == tmp_path
    assert result.final_evaluation is folder.last_evaluation

    final = load_checkpoint(tmp_path / "checkpoints" / "final.pt")
    assert final["format"] == "uavnav-checkpoint-1" and final["episode"] == 5
    assert torch.equal(final["agent"]["weight"], agent.weight)
    periodic = load_checkpoint(tmp_path / "checkpoints" / "episode_000003.pt")
    assert periodic["episode"] == 3 and periodic["env_steps"] == 300


def test_resume_keeps_the_rows_up_to_the_resume_checkpoint(tmp_path):
    cfg = config()
    folder = RunFolder(tmp_path, cfg, tensorboard=False).open()
    agent = FakeAgent(2.0)
    for episode in range(1, 5):  # killed after episode 4, resumable from episode 3
        folder.episode(row(episode))
        if folder.evaluation_due(episode):
            folder.evaluation(episode, 100 * episode, evaluation(gap=1.0))
        if folder.resume_due(episode):
            resume_checkpoint(folder, agent, episode)
    folder.close()
    with open(tmp_path / "metrics.csv", "a") as fh:
        fh.write("5,-6.25,1")  # a row cut short by the kill

    again = RunFolder(tmp_path, cfg, resume=True, tensorboard=False)
    assert again.first_episode == 4 and again.resumed["format"] == RESUME_FORMAT
    assert again.resumed["episode"] == 3 and again.resumed["env_steps"] == 300
    assert again.resumed["successes"] == [True, False] and again.resumed["clock"] == 1.5
    assert torch.equal(again.resumed["agent"]["weight"], agent.weight)
    assert isinstance(again.resumed["buffer"]["obs"], torch.Tensor)
    again.open()
    again.close()
    assert [r["episode"] for r in read_rows(tmp_path / "metrics.csv")] == ["1", "2", "3"]
    assert [r["episode"] for r in read_rows(tmp_path / "evaluations.csv")] == ["2"]


def test_a_fresh_run_starts_its_logs_empty(tmp_path):
    folder = RunFolder(tmp_path, config(), tensorboard=False).open()
    folder.episode(row(1))
    folder.close()
    RunFolder(tmp_path, config(), tensorboard=False).open().close()
    assert read_rows(tmp_path / "metrics.csv") == []


def test_resume_with_another_config_is_refused_before_anything_is_written(tmp_path):
    cfg = config()
    folder = RunFolder(tmp_path, cfg, tensorboard=False).open()
    folder.episode(row(1))
    resume_checkpoint(folder, FakeAgent(), 1)
    folder.close()
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="another config"):
        RunFolder(tmp_path, config("agent.lr=0.5"), resume=True, tensorboard=False)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_a_resume_checkpoint_of_an_older_format_is_refused_naming_it(tmp_path):
    cfg = config()
    folder = RunFolder(tmp_path, cfg, tensorboard=False).open()
    folder.episode(row(1))
    path = resume_checkpoint(folder, FakeAgent(), 1)
    folder.close()
    torch.save({**load_checkpoint(path), "format": "uavnav-resume-1"}, path)
    with pytest.raises(ValueError, match=r"older uavnav \(resume format 1") as error:
        RunFolder(tmp_path, cfg, resume=True, tensorboard=False)
    assert str(path) in str(error.value) and "\n" not in str(error.value)
    torch.save({"format": "something else"}, path)
    with pytest.raises(ValueError, match="not a uavnav resume checkpoint"):
        RunFolder(tmp_path, cfg, resume=True, tensorboard=False)


def test_finish_without_an_evaluation_is_an_error(tmp_path):
    folder = RunFolder(tmp_path, config(), tensorboard=False).open()
    with pytest.raises(RuntimeError, match="final evaluation"):
        folder.finish(FakeAgent(), 0, 1.0)
    assert not (tmp_path / "summary.json").exists()
    folder.close()


def test_the_last_episode_ends_with_the_final_checkpoint_and_no_resume_point(tmp_path):
    folder = RunFolder(tmp_path, config("train.episodes=6"), tensorboard=False)
    assert [e for e in range(1, 7) if folder.checkpoint_due(e)] == [3, 6]
    assert [e for e in range(1, 7) if folder.resume_due(e)] == [3]
    never = RunFolder(tmp_path, config("train.checkpoint_every=0"), tensorboard=False)
    assert not any(never.checkpoint_due(e) or never.resume_due(e) for e in range(1, 6))


def test_a_resumed_run_keeps_its_config_toml(tmp_path):
    cfg = config()
    folder = RunFolder(tmp_path, cfg, tensorboard=False).open()
    folder.episode(row(1))
    resume_checkpoint(folder, FakeAgent(), 1)
    folder.close()
    path = tmp_path / "config.toml"
    path.write_text("# written by the run\n" + path.read_text())
    before = path.read_bytes()
    RunFolder(tmp_path, cfg, resume=True, tensorboard=False).open().close()
    assert path.read_bytes() == before


def test_the_logs_are_synced_before_the_resume_checkpoint_is_written(tmp_path, monkeypatch):
    folder = RunFolder(tmp_path, config(), tensorboard=False).open()
    folder.episode(row(1))
    folder.evaluation(1, 100, evaluation())
    order = []

    def recording(name, call):
        def record(*args):
            order.append(name)
            return call(*args)

        return record

    monkeypatch.setattr(folder.metrics, "sync", recording("metrics", folder.metrics.sync))
    monkeypatch.setattr(folder.evals, "sync", recording("evals", folder.evals.sync))
    monkeypatch.setattr(runfolder, "save_checkpoint", recording("save", runfolder.save_checkpoint))
    resume_checkpoint(folder, FakeAgent(), 1)
    assert order == ["metrics", "evals", "save"], "the resume state was written before the rows"
    folder.close()


def test_a_resume_checkpoint_whose_config_no_longer_builds_is_another_config(tmp_path):
    cfg = config()
    folder = RunFolder(tmp_path, cfg, tensorboard=False).open()
    folder.episode(row(1))
    path = resume_checkpoint(folder, FakeAgent(), 1)
    folder.close()
    state = load_checkpoint(path)
    for section, field, value in (("agent", "lr", -1.0), ("agent", "batch_size", 2.5)):
        changed = {**state["config"], section: {**state["config"][section], field: value}}
        torch.save({**state, "config": changed}, path)
        with pytest.raises(ValueError, match="another config"):
            RunFolder(tmp_path, cfg, resume=True, tensorboard=False)
