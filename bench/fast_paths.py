"""Each fast path the code keeps, timed against its reference where it is used, in one process.

    .venv/bin/python bench/fast_paths.py [--rounds 5] [--episodes 100]
        [--agents dqn improved_noisy_dqn] [--skip-runs]

Cases, per agent on its shipped config (the ``local`` encoding), one torch thread and
subnormals flushed (``uavnav.train.configure_torch(1)``):

- ``learn S=1`` / ``learn S=5``: ``EnsembleAgent.learn`` on one fixed replay batch of random
  env transitions, ``agent.fast_path = false`` (autograd) against ``true`` (the hand-written
  gradients, ``uavnav.agents.handgrad``), at 1 member (single-seed training) and 5 (the
  reproduction presets' stacked seeds); us per call;
- ``train``: ``uavnav.train.train`` of seed 0 for ``--episodes`` episodes (the final evaluation
  only, on 2 maps, no checkpoints, TensorBoard or progress bar), fast path off against on; us
  per env step (env-steps/s beside it); ``--skip-runs`` leaves these out.

The ``local`` encoding has one definition, the env's NumPy one (``bench/local_encoding.py``
times it).

Reference and fast run alternately, A B A B, for ``--rounds`` rounds after a warm-up; each
case prints the median of each and the ratio reference / fast (over 1: the fast path is
faster), and a table of all cases comes last.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch

from train_throughput import random_batches
from uavnav import config as C
from uavnav.agents.buffer import ReplayBufferSamples
from uavnav.agents.variants import EnsembleAgent
from uavnav.train import configure_torch, train

ROUND_SECONDS = 0.2  # the length of one timing round of a micro case
STACKED = 5  # the reproduction presets' stacked seeds


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def interleaved(ref: Callable[[], object], fast: Callable[[], object], rounds: int):
    """(median us per call of ``ref``, of ``fast``), A B A B over ``rounds`` rounds of as many
    calls as ``ref`` makes in about ``ROUND_SECONDS``, after a warm-up of each."""
    fast()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < ROUND_SECONDS / 4:
        ref()
        n += 1
    n *= 4
    times: list[list[float]] = [[], []]
    for _ in range(rounds):
        for fn, out in zip((ref, fast), times, strict=True):
            start = time.perf_counter()
            for _ in range(n):
                fn()
            out.append((time.perf_counter() - start) / n * 1e6)
    return float(np.median(times[0])), float(np.median(times[1]))


def run_config(agent: str, episodes: int, fast_path: bool) -> C.RunConfig:
    sets = [
        f"train.episodes={episodes}",
        "train.eval_every=0",
        "train.eval_maps=2",
        "train.checkpoint_every=0",
        f"agent.fast_path={str(fast_path).lower()}",
    ]
    return C.build({}, sets, agent=agent)


def stacked_batch(config: C.RunConfig, members: int) -> tuple[ReplayBufferSamples, int]:
    """(one ``[members, B, ...]`` replay batch of random env transitions, the action count)."""
    singles, n_actions = random_batches(config, members)
    return ReplayBufferSamples(*map(torch.stack, zip(*singles, strict=True))), n_actions


def learn_case(agent: str, members: int, rounds: int) -> tuple[float, float]:
    """(median us per learn call with fast_path false, true) of ``agent``'s shipped config."""
    config = C.build({}, [], agent=agent)
    batch, n_actions = stacked_batch(config, members)
    dim, seeds = batch.observations.shape[-1], list(range(members))
    agents = []
    for fast_path in (False, True):
        cfg = dataclasses.replace(config.agent, fast_path=fast_path)
        grid = config.env.grid_size
        agents.append(EnsembleAgent(cfg, dim, n_actions, config.total_steps, seeds, grid))
    if agents[1].hand is None:
        print(f"  ({agent} has no hand-written gradients: both are autograd)")
    ref, fast = agents
    return interleaved(lambda: ref.learn(batch), lambda: fast.learn(batch), rounds)


def train_case(agent: str, episodes: int, rounds: int) -> tuple[float, float, list[int]]:
    """(median us per env step with fast_path false, true; the runs' env steps)."""
    times: list[list[float]] = [[], []]
    steps = []
    for _ in range(rounds):
        for fast_path, out in zip((False, True), times, strict=True):
            with tempfile.TemporaryDirectory() as tmp:
                result = train(
                    run_config(agent, episodes, fast_path), tmp, progress=False, tensorboard=False
                )
            out.append(result.wall_time / result.env_steps * 1e6)
            steps.append(result.env_steps)
    return float(np.median(times[0])), float(np.median(times[1])), steps


def show(name: str, ref: float, fast: float, unit: str, note: str = "") -> None:
    print(
        f"{name:<34} reference {ref:9,.1f} fast {fast:9,.1f} {unit}  ratio {ref / fast:5.2f}x"
        + note,
        flush=True,
    )


def main() -> None:
    parser = Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="A B rounds per case (default 5)")
    parser.add_argument(
        "--episodes", type=int, default=100, help="episodes of each training run (default 100)"
    )
    parser.add_argument("--agents", nargs="+", default=list(C.PAPER_AGENTS), help="agents to time")
    parser.add_argument("--skip-runs", action="store_true", help="only the micro cases")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    unknown = [a for a in args.agents if a not in C.PAPER_AGENTS]
    if unknown:
        parser.error(f"unknown agent(s) {', '.join(unknown)} (valid: {', '.join(C.PAPER_AGENTS)})")
    if not args.skip_runs:
        try:
            for agent in args.agents:
                run_config(agent, args.episodes, True)
        except ValueError as exc:
            parser.error(f"--episodes {args.episodes}: {exc}")
    configure_torch(1)

    table: list[tuple[str, float, float, str]] = []
    for agent in args.agents:
        for members in (1, STACKED):
            name = f"{agent} learn S={members}"
            ref, fast = learn_case(agent, members, args.rounds)
            show(name, ref, fast, "us/call")
            table.append((name, ref, fast, "us/call"))
        if not args.skip_runs:
            name = f"{agent} train"
            ref, fast, steps = train_case(agent, args.episodes, args.rounds)
            note = f"  ({1e6 / ref:,.0f} vs {1e6 / fast:,.0f} env-steps/s; steps {min(steps):,}"
            note += f"-{max(steps):,})" if min(steps) != max(steps) else ")"
            show(name, ref, fast, "us/step", note)
            table.append((name, ref, fast, "us/step"))

    print(f"\nmedians of {args.rounds} interleaved round(s); ratio = reference / fast")
    print(f"{'case':<34} {'reference':>10} {'fast':>10} {'unit':>8} {'ratio':>7}")
    for name, ref, fast, unit in table:
        print(f"{name:<34} {ref:>10,.1f} {fast:>10,.1f} {unit:>8} {ref / fast:>6.2f}x")


if __name__ == "__main__":
    main()
