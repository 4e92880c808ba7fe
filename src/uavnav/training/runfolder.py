"""The run folder of a training run, written by one :class:`RunFolder` for the training loop
(:func:`uavnav.training.loop.train_seeds`) and the Stable-Baselines3 baselines.

A run folder holds: ``config.toml`` (the resolved config), ``metrics.csv`` (one row per
episode), ``evaluations.csv`` (periodic greedy held-out evaluations), ``tb/`` (TensorBoard
events), ``checkpoints/`` (periodic and final, loadable with ``torch.load(weights_only=True)``,
plus ``resume.pt`` while the run is unfinished) and ``summary.json`` (written last: its presence
marks a finished run).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uavnav.config import RunConfig, build, to_toml
from uavnav.files import CsvLog, atomic_write_text, json_text, load_checkpoint, save_checkpoint
from uavnav.training.evaluate import Evaluation

if TYPE_CHECKING:
    from uavnav.agents.variants import Agent

METRICS = (
    "episode",
    "return",
    "steps",
    "success",
    "collision",
    "min_signal",
    "max_progress",
    "alpha",
    "epsilon",
    "lr",
    "loss",
    "smoothed_loss",
    "env_steps",
    "wall_time",
)
#: metrics.csv columns logged to TensorBoard under train/ (the counters are the x axis)
TB_SCALARS = METRICS[1:-2]
EVAL_FIELDS = (
    "episode",
    "env_steps",
    "maps",
    "success_rate",
    "collision_rate",
    "mean_steps",
    "mean_return",
    "optimality_gap",
    "return_gap",
)
RESUME_FILE = "resume.pt"
#: the resume state's format: 2 holds each seed mid-episode (env, buffer row, accumulators), so
#: stacked seeds resume exactly; 1 (older uavnav) held one seed at an episode end
RESUME_FORMAT = "uavnav-resume-2"
CHECKPOINT_FORMAT = "uavnav-checkpoint-1"


@dataclass
class RunResult:
    out: Path
    episodes: int
    env_steps: int
    wall_time: float
    final_evaluation: Evaluation
    first_episode: int = 1
    """The first episode this call trained: 1, or the one after the resume point it went on from."""


def metrics_row(
    *,
    episode: int,
    ep_return: float,
    steps: int,
    success: bool,
    collision: bool,
    min_signal: float,
    max_progress: int,
    alpha: float,
    epsilon: float,
    lr: float,
    losses: list[float],
    smoothed: list[float],
    env_steps: int,
    wall_time: float,
) -> dict[str, Any]:
    """One ``metrics.csv`` row from an episode's values; ``loss`` and ``smoothed_loss`` are the
    means of the episode's updates, nan for an episode without any."""
    return {
        "episode": episode,
        "return": ep_return,
        "steps": steps,
        "success": bool(success),
        "collision": bool(collision),
        "min_signal": float(min_signal),
        "max_progress": max_progress,
        "alpha": alpha,
        "epsilon": epsilon,
        "lr": lr,
        "loss": float(np.mean(losses)) if losses else float("nan"),
        "smoothed_loss": float(np.mean(smoothed)) if smoothed else float("nan"),
        "env_steps": env_steps,
        "wall_time": wall_time,
    }


#: called after each held-out evaluation as ``hook(seed, episode, env_steps, evaluation)``; an
#: exception it raises (e.g. ``optuna.TrialPruned``) ends the run with its logs closed
EvaluationHook = Callable[[int, int, int, Evaluation], None]


class RunFolder:
    """Every file of one run's folder: the CSV logs, the TensorBoard writer, the checkpoints and
    the summary. The training loops only run the algorithm and hand their results to it.

    Constructing it writes nothing; with ``resume=True`` it reads and checks the folder's resume
    state (:attr:`resumed`, None when there is none yet), so a damaged, older or mismatched one
    is refused with the folder untouched. :meth:`open` then writes ``config.toml`` (a fresh run)
    and starts the logs.
    """

    def __init__(
        self,
        out: str | os.PathLike,
        config: RunConfig,
        *,
        resume: bool = False,
        tensorboard: bool = True,
        on_evaluation: EvaluationHook | None = None,
    ) -> None:
        self.out = Path(out)
        self.on_evaluation = on_evaluation
        self.config = config
        self.tensorboard = tensorboard
        self.out.mkdir(parents=True, exist_ok=True)
        self.resumed: dict[str, Any] | None = (
            load_resume_state(self.out, config) if resume else None
        )
        #: the first episode this run trains (after the resumed one, else 1)
        self.first_episode = self.resumed["episode"] + 1 if self.resumed is not None else 1
        self.last_evaluation: Evaluation | None = None
        #: the last episode logged (the one before :attr:`first_episode` until one is)
        self.last_episode = self.first_episode - 1
        self.metrics: CsvLog | None = None
        self.evals: CsvLog | None = None
        self.writer = None

    @property
    def checkpoints(self) -> Path:
        return self.out / "checkpoints"

    def open(self) -> RunFolder:
        """Start the run's files: a resumed run keeps only the rows before :attr:`first_episode`
        (the later ones are recomputed) and purges those TensorBoard events; a fresh run writes
        ``config.toml`` and starts the logs empty."""
        first = self.first_episode
        if self.resumed is None:  # a resumed run keeps the config.toml its state was checked with
            atomic_write_text(self.out / "config.toml", to_toml(self.config))
        for name in ("metrics.csv", "evaluations.csv"):
            if self.resumed is not None:
                keep_rows(self.out / name, lambda row: int(row["episode"]) < first)
            else:
                (self.out / name).unlink(missing_ok=True)
        self.metrics = CsvLog(self.out / "metrics.csv", METRICS)
        self.evals = CsvLog(self.out / "evaluations.csv", EVAL_FIELDS)
        if self.tensorboard:
            self.writer = summary_writer(self.out / "tb", purge_step=first)
        return self

    # ------------------------------------------------------------------ schedule
    def evaluation_due(self, episode: int) -> bool:
        """Whether ``episode`` ends with a held-out evaluation (every ``eval_every``, and the
        last episode)."""
        tc = self.config.train
        return bool(tc.eval_every and episode % tc.eval_every == 0) or episode == tc.episodes

    def checkpoint_due(self, episode: int) -> bool:
        """Whether ``episode`` ends with a periodic checkpoint (every ``checkpoint_every``)."""
        every = self.config.train.checkpoint_every
        return bool(every and episode % every == 0)

    def resume_due(self, episode: int) -> bool:
        """Whether ``episode`` ends with a resume checkpoint: at a periodic checkpoint before
        the last episode (the last one ends with :meth:`finish` instead)."""
        return self.checkpoint_due(episode) and episode < self.config.train.episodes

    # ------------------------------------------------------------------ writes
    def episode(self, row: dict[str, Any]) -> None:
        """Log one :func:`metrics_row` to ``metrics.csv`` and TensorBoard (``train/*``)."""
        self.metrics.write(row)
        self.last_episode = row["episode"]
        if self.writer is not None:
            for key in TB_SCALARS:
                self.writer.add_scalar(f"train/{key}", float(row[key]), row["episode"])

    def evaluation(self, episode: int, env_steps: int, evaluation: Evaluation) -> None:
        """Log a held-out evaluation to ``evaluations.csv`` and TensorBoard (``eval/*``); the
        last one logged goes into ``summary.json``."""
        self.last_evaluation = evaluation
        values = evaluation.to_dict()
        self.evals.write({"episode": episode, "env_steps": env_steps, **values})
        if self.writer is not None:
            for key, value in values.items():
                self.writer.add_scalar(f"eval/{key}", float(value), episode)
        if self.on_evaluation is not None:  # after the row is written: the hook may stop the run
            self.evals.sync()
            self.on_evaluation(self.config.train.seed, episode, env_steps, evaluation)

    #: the checkpoints' file suffix (a subclass that saves another kind of model changes it)
    checkpoint_suffix = ".pt"

    def save_model(self, agent: Agent, path: Path, episode: int, env_steps: int) -> None:
        """Write one checkpoint of the model to ``path`` (:func:`write_checkpoint`); the one
        method a subclass overrides to save another kind of model."""
        write_checkpoint(path, agent, self.config, episode, env_steps)

    def checkpoint(self, agent: Agent, episode: int, env_steps: int) -> Path:
        """Write the periodic checkpoint ``checkpoints/episode_NNNNNN.pt``."""
        path = self.checkpoints / f"episode_{episode:06d}{self.checkpoint_suffix}"
        self.save_model(agent, path, episode, env_steps)
        return path

    def resume_checkpoint(self, env_steps: int, state: dict[str, Any]) -> Path:
        """Write ``checkpoints/resume.pt``: ``state`` (tensors and plain types) with the format,
        the config, the last finished episode and the global step, after syncing the logs so that
        every row up to that episode is on disk before the state that follows it."""
        self.metrics.sync()
        self.evals.sync()
        path = self.checkpoints / RESUME_FILE
        save_checkpoint(
            path,
            {
                "format": RESUME_FORMAT,
                "config": self.config.to_dict(),
                "episode": self.last_episode,
                "env_steps": env_steps,
                **state,
            },
        )
        return path

    def finish(self, agent: Agent, env_steps: int, wall_time: float) -> RunResult:
        """End the run: close the logs, write ``checkpoints/final.pt``, remove the resume
        checkpoint (nothing is left to resume) and write ``summary.json`` last."""
        if self.last_evaluation is None:
            raise RuntimeError(f"{self.out}: finished without a final evaluation")
        self.close()
        tc = self.config.train
        final = self.checkpoints / f"final{self.checkpoint_suffix}"
        self.save_model(agent, final, tc.episodes, env_steps)
        (self.checkpoints / RESUME_FILE).unlink(missing_ok=True)
        summary = {
            "agent": self.config.agent.name,
            "seed": tc.seed,
            "episodes": tc.episodes,
            "env_steps": env_steps,
            "wall_time": wall_time,
            "env_steps_per_s": env_steps / wall_time if wall_time else float("nan"),
            "final_evaluation": self.last_evaluation.to_dict(),
        }
        atomic_write_text(self.out / "summary.json", json_text(summary))
        return RunResult(
            self.out, tc.episodes, env_steps, wall_time, self.last_evaluation, self.first_episode
        )

    def close(self) -> None:
        """Close the logs and the TensorBoard writer (again: a no-op)."""
        for log in (self.metrics, self.evals):
            if log is not None:
                log.close()
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def load_resume_state(out: Path, config: RunConfig) -> dict[str, Any] | None:
    """The run's resume state, checked against ``config``; None when the run has none yet
    (killed before its first resume point: it starts again from episode 1). A damaged file, one
    of an older format or of another config is refused in one line (``ValueError``)."""
    path = out / "checkpoints" / RESUME_FILE
    if not path.is_file():
        return None
    state = load_checkpoint(path)
    found = state.get("format") if isinstance(state, dict) else None
    if isinstance(found, str) and found.startswith("uavnav-resume-") and found != RESUME_FORMAT:
        version = found.removeprefix("uavnav-resume-")
        raise ValueError(
            f"{path}: written by an older uavnav (resume format {version}, this one reads "
            f"{RESUME_FORMAT.removeprefix('uavnav-resume-')}); its run cannot go on exactly: "
            "rerun without --resume into a new folder"
        )
    if found != RESUME_FORMAT:
        raise ValueError(f"{path}: not a uavnav resume checkpoint")
    try:  # rebuilt, so fields added since the checkpoint was written take their defaults
        saved = build(state["config"]).to_dict()
    except (TypeError, ValueError):
        saved = state["config"]
    if saved != config.to_dict():
        raise ValueError(
            f"{path}: was written with another config than {out / 'config.toml'}; resume with "
            "the run's own config"
        )
    return state


def keep_rows(path: Path, keep: Callable[[dict[str, str]], bool]) -> None:
    """Rewrite a CSV log atomically with only the rows ``keep(row)`` accepts."""
    if not path.is_file():
        return
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        fields = reader.fieldnames or []
        # a kill can cut the last row short: only whole rows count
        rows = [r for r in reader if None not in r.values() and None not in r and keep(r)]
    lines = [",".join(fields)] + [",".join(r[f] for f in fields) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_checkpoint(path: Path, agent: Agent, config: RunConfig, episode: int, step: int) -> None:
    """A checkpoint of ``agent`` after ``episode`` (``Agent.state_dict`` and the config)."""
    save_checkpoint(
        path,
        {
            "format": CHECKPOINT_FORMAT,
            "agent_name": config.agent.name,
            "episode": episode,
            "env_steps": step,
            "config": config.to_dict(),
            "agent": agent.state_dict(),
        },
    )


def summary_writer(path: Path, purge_step: int | None = None):
    """TensorBoard writer; ``purge_step`` drops events a resumed run is about to rewrite."""
    # slow to import (TensorBoard): only for a run that writes its events
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(path), purge_step=purge_step)


__all__ = [
    "CHECKPOINT_FORMAT",
    "EVAL_FIELDS",
    "METRICS",
    "RESUME_FILE",
    "RESUME_FORMAT",
    "TB_SCALARS",
    "RunFolder",
    "RunResult",
    "keep_rows",
    "load_resume_state",
    "metrics_row",
    "summary_writer",
    "write_checkpoint",
]
