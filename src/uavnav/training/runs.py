"""One entry point for training any agent on one or more seeds: the four DQN agents through
:func:`uavnav.train.train` (one seed) or :func:`uavnav.train_batched.train_seeds` (several
seeds stacked), the Stable-Baselines3 baselines through :mod:`uavnav.baselines.sb3`. Every
path writes the same run folder per seed."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from uavnav.config import RunConfig, stacks_seeds
from uavnav.runfolder import EvaluationHook, RunResult


def train_runs(
    config: RunConfig,
    seeds: Sequence[int],
    outs: Sequence[str | os.PathLike],
    *,
    progress: bool = True,
    tensorboard: bool = True,
    on_evaluation: EvaluationHook | None = None,
) -> list[RunResult]:
    """Train ``config`` once per seed, seed ``seeds[i]`` into ``outs[i]`` (``config.train.seed``
    is ignored); one :class:`~uavnav.runfolder.RunResult` per seed, in order. Our agents' seeds
    train stacked; an SB3 baseline's one after another, or side by side without progress bars
    when ``on_evaluation`` watches several (:func:`uavnav.baselines.sb3.train_sb3_seeds`)."""
    from uavnav.train_batched import seed_config

    seeds, outs = [int(s) for s in seeds], [Path(o) for o in outs]
    kwargs = dict(progress=progress, tensorboard=tensorboard, on_evaluation=on_evaluation)
    if not stacks_seeds(config.agent.name):
        from uavnav.baselines.sb3 import train_sb3, train_sb3_seeds

        if on_evaluation is not None and len(seeds) > 1:  # the hook compares seeds at each episode
            configs = [seed_config(config, s) for s in seeds]
            return train_sb3_seeds(configs, outs, on_evaluation, tensorboard=tensorboard)
        return [
            train_sb3(seed_config(config, s), out, **kwargs)
            for s, out in zip(seeds, outs, strict=True)
        ]
    if len(seeds) == 1:
        from uavnav.train import train

        return [train(seed_config(config, seeds[0]), outs[0], **kwargs)]
    from uavnav.train_batched import train_seeds

    return train_seeds(config, seeds, outs, **kwargs)
