"""Where a stacked training step's time goes: ``train_seeds``' own loop for S seeds of one
agent, with a timer around each call it makes.

    .venv/bin/python bench/stacked_loop_parts.py [--agent improved_noisy_dqn] [--seeds 5]
        [--episodes 600] [--skip 4000] [--set agent.lr=1e-3 ...]

Runs ``uavnav.training.loop.train_seeds`` unchanged on the agent's shipped config (the
``local`` encoding, one torch thread, no periodic evaluation: ``train.eval_every=0``; ``--set``:
any override) and wraps the ``Agent``'s ``act``, ``after_step``, ``learn`` (and, inside
it, the gradients), the replay buffer's ``add`` and ``sample``, the envs' ``step`` and
``reset`` and the episode ends. Prints microseconds per loop iteration (one env step of every
seed) from iteration ``--skip`` on, so that the warm-up stays out (the final evaluations' env
calls count in their episode ends and in the env rows).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter, defaultdict
from contextlib import ExitStack
from pathlib import Path
from unittest import mock

import torch

from uavnav import config as C
from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.variants import Agent
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.training import loop

#: (owner, attribute, row name, the row it is part of): the calls timed
PARTS = [
    (Agent, "act", "act", None),
    (UAVNavEnv, "step", "env steps", None),
    (ReplayBuffer, "add", "buffer add", None),
    (Agent, "after_step", "after_step (schedules, noise)", None),
    (ReplayBuffer, "sample", "sample", None),
    (Agent, "learn", "learn", None),
    (Agent, "td_loss", "  of which the TD loss (forward)", "learn"),
    (loop, "_end_episode", "episode ends (metrics, final evaluation)", None),
    (UAVNavEnv, "reset", "env resets", None),
]


class Timers:
    """Seconds spent in each wrapped call, counted once ``skip`` iterations have passed (an
    iteration is one ``Agent.act``); a call that is part of another row's is counted
    only inside that row's call."""

    def __init__(self, skip: int) -> None:
        self.skip = skip
        self.iterations = 0
        self.seconds: defaultdict[str, float] = defaultdict(float)
        self.calls: Counter[str] = Counter()
        self.running: Counter[str] = Counter()

    def wrap(self, fn, name: str, inside: str | None, counts_iterations: bool):
        def timed(*args, **kwargs):
            if inside is not None and not self.running[inside]:
                return fn(*args, **kwargs)
            start = time.perf_counter()
            self.running[name] += 1
            try:
                out = fn(*args, **kwargs)
            finally:
                self.running[name] -= 1
            if counts_iterations:
                self.iterations += 1
            if self.iterations > self.skip:
                self.seconds[name] += time.perf_counter() - start
                self.calls[name] += 1
            return out

        return timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="improved_noisy_dqn", help="agent name")
    parser.add_argument("--seeds", type=int, default=5, help="seeds trained at once (S)")
    parser.add_argument("--episodes", type=int, default=600, help="episodes of every seed")
    parser.add_argument(
        "--skip", type=int, default=4000, help="loop iterations left out first (warm-up)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override, as for uavnav train (repeat it), e.g. agent.lr=1e-3",
    )
    args = parser.parse_args()
    if args.seeds < 1 or args.episodes < 1 or args.skip < 0:
        parser.error("--seeds and --episodes must be >= 1 and --skip >= 0")
    config = C.build(
        {},
        [
            f"train.episodes={args.episodes}",
            "train.eval_every=0",
            "train.checkpoint_every=0",
            "train.torch_threads=1",
            *args.set,
        ],
        agent=args.agent,
    )
    timers = Timers(args.skip)
    with ExitStack() as stack, tempfile.TemporaryDirectory() as tmp:
        for owner, attr, name, inside in PARTS:
            first = owner is Agent and attr == "act"  # each iteration's first call
            wrapped = timers.wrap(getattr(owner, attr), name, inside, counts_iterations=first)
            stack.enter_context(mock.patch.object(owner, attr, wrapped))
        seeds = list(range(args.seeds))
        outs = [Path(tmp) / f"seed{s}" for s in seeds]
        start = time.perf_counter()
        loop.train_seeds(config, seeds, outs, progress=False, tensorboard=False)
        wall = time.perf_counter() - start
    counted = timers.iterations - args.skip
    if counted <= 0:
        raise SystemExit(f"error: --skip {args.skip} >= the run's {timers.iterations} iterations")
    print(
        f"{args.agent}, S = {args.seeds}, {args.episodes} episodes"
        f"{''.join(', ' + o for o in args.set)}: {timers.iterations:,} iterations in "
        f"{wall:.1f} s; per iteration from iteration {args.skip:,} on ({counted:,}):"
    )
    total = 0.0
    for _, _, name, inside in PARTS:
        us = timers.seconds[name] / counted * 1e6
        if inside is None:
            total += us
        print(f"  {name:<42} {us:9.1f} us  ({timers.calls[name]:,} calls)")
    print(f"  {'sum of the parts':<42} {total:9.1f} us")


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
