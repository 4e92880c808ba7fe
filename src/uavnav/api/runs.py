"""One entry point for training any agent on one or more seeds: the four DQN agents through
the training loop (:func:`uavnav.training.loop.train_seeds`, all seeds stacked), the
Stable-Baselines3 baselines through :mod:`uavnav.baselines.sb3`. Every path writes the same run
folder per seed."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from uavnav.baselines.sb3 import train_sb3, train_sb3_seeds
from uavnav.config import RunConfig, stacks_seeds
from uavnav.training.loop import seed_config, train_seeds
from uavnav.training.runfolder import EvaluationHook, RunResult


def train_runs(
    config: RunConfig,
    seeds: Sequence[int],
    outs: Sequence[str | os.PathLike],
    *,
    progress: bool = True,
    tensorboard: bool = True,
    on_evaluation: EvaluationHook | None = None,
    resume: bool = False,
) -> list[RunResult]:
    """Train ``config`` once per seed, seed ``seeds[i]`` into ``outs[i]`` (``config.train.seed``
    is ignored); one :class:`~uavnav.training.runfolder.RunResult` per seed, in order. Our
    agents' seeds train stacked, and ``resume`` goes on from their resume points; an SB3
    baseline's seeds one after another (``resume`` starts them again), or side by side without
    progress bars when ``on_evaluation`` watches several
    (:func:`uavnav.baselines.sb3.train_sb3_seeds`)."""
    seeds, outs = [int(s) for s in seeds], [Path(o) for o in outs]
    kwargs = dict(progress=progress, tensorboard=tensorboard, on_evaluation=on_evaluation)
    if stacks_seeds(config.agent.name):
        return train_seeds(config, seeds, outs, resume=resume, **kwargs)
    # Stable-Baselines3 is an optional dependency: its module is imported only for its agents

    if on_evaluation is not None and len(seeds) > 1:  # the hook compares seeds at each episode
        configs = [seed_config(config, s) for s in seeds]
        return train_sb3_seeds(configs, outs, on_evaluation, tensorboard=tensorboard)
    return [
        train_sb3(seed_config(config, s), out, resume=resume, **kwargs)
        for s, out in zip(seeds, outs, strict=True)
    ]


__all__ = ["train_runs"]
