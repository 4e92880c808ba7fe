"""Training throughput of ``train_seeds`` (S seeds in one batch) against ``train.train``
(one seed) and Stable-Baselines3's ``DQN``, all measured in this run, in env steps per second.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/train_throughput_batched.py [--agents dqn improved_noisy_dqn]
        [--seeds 1 4 8 16] [--episodes 50] [--encoding raw] [--compile]

Each run uses the agent's SPEC defaults (one gradient step per env step) with benchmark 2's
settings: the raw paper vector (``--encoding``, as SB3's ``MlpPolicy`` reads it; ``local`` is
the shipped agents' encoding), learning starts after 64 transitions, no TensorBoard, no
periodic evaluation or checkpoints (the final evaluation, on a few maps, is part of the timed
loop). Per-member throughput is a seed's env steps over the loop's wall time; aggregate is all
seeds' steps over the batch's wall time (the time the last seed finished). SB3 (benchmark 2's
configuration) runs ``--sb3-steps`` env steps, about as many as in benchmark 2. Goal (issue
5): aggregate agent-steps/s at S = 8 >= 6x SB3's env-steps/s. Run it on an otherwise idle
core: other processes change the numbers. ``--compile`` times our runs with ``agent.compile``
(other float rounding than the eager default), each after an untimed warm-up run that
compiles its graphs.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from unittest import mock

import torch

from train_throughput import sb3  # benchmark 2's SB3 run (this script's folder is on sys.path)
from uavnav import config as C
from uavnav import train_batched
from uavnav.train import train
from uavnav.train_batched import train_seeds

GOAL = 6.0  # aggregate agent-steps/s at S = 8 over SB3's env-steps/s
WARM_UP_EPISODES = 10  # a --compile warm-up run: enough transitions to learn (64), drops


def run_config(
    agent: str, episodes: int, threads: int, encoding: str, compiled: bool = False
) -> C.RunConfig:
    return C.build(
        {},
        [
            f"train.episodes={episodes}",
            "train.eval_every=0",
            "train.eval_maps=5",
            "train.checkpoint_every=0",
            f"train.torch_threads={threads}",
            f"agent.encoding={encoding}",
            "agent.learning_starts=64",
            *(["agent.compile=true"] if compiled else []),
        ],
        agent=agent,
    )


def warm_up(config: C.RunConfig, n_seeds: int | None, root: Path) -> float:
    """Compile ``config``'s graphs in this process before a timed run: a run of
    ``WARM_UP_EPISODES`` with the same seeds (None: ``train.train``'s single seed), whose
    members finish one after another as in the timed run (so the graphs for S members, for any
    count and for one all compile); seconds it took. The timed run's agent finds the compiled
    code."""
    train_cfg = dataclasses.replace(config.train, episodes=WARM_UP_EPISODES)
    # the learning rate's warm-up inside the short run's T_total (a value fed to the graphs)
    limit = WARM_UP_EPISODES * config.env.max_steps - 1
    agent_cfg = dataclasses.replace(
        config.agent, warmup_steps=min(config.agent.warmup_steps, limit)
    )
    short = dataclasses.replace(config, train=train_cfg, agent=agent_cfg)
    start = time.perf_counter()
    if n_seeds is None:
        single_rate(short, root / "warm-up")
    else:
        # finished members leave at once: in a run this short the trainer would keep them
        # (a recompile would not pay, train_batched._drop_pays), and the graphs for fewer
        # members would then compile inside the timed run
        with mock.patch.object(train_batched, "_drop_pays", lambda *args: True):
            batched_rates(short, n_seeds, root / "warm-up")
    return time.perf_counter() - start


def single_rate(config: C.RunConfig, root: Path) -> float:
    """Env steps per second of ``train.train`` for seed 0."""
    result = train(config, root / "single", progress=False, tensorboard=False)
    return result.env_steps / result.wall_time


def batched_rates(config: C.RunConfig, n_seeds: int, root: Path) -> tuple[float, float]:
    """(mean per-member, aggregate) env steps per second of ``train_seeds`` for seeds 0..S-1."""
    seeds = list(range(n_seeds))
    results = train_seeds(
        config,
        seeds,
        [root / f"s{n_seeds}" / f"seed{s}" for s in seeds],
        progress=False,
        tensorboard=False,
    )
    wall = max(r.wall_time for r in results)
    total = sum(r.env_steps for r in results)
    return total / wall / n_seeds, total / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--agents", nargs="+", default=["dqn", "improved_noisy_dqn"], help="agents to time"
    )
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=[1, 4, 8, 16], help="batch sizes S to time"
    )
    parser.add_argument("--episodes", type=int, default=50, help="episodes of every seed")
    parser.add_argument("--threads", type=int, default=1, help="train.torch_threads")
    parser.add_argument(
        "--encoding", default="raw", help="agent.encoding (raw: as SB3 reads the observation)"
    )
    parser.add_argument(
        "--compile",
        action="store_true",
        help="our runs with agent.compile = true (each after a warm-up run that compiles)",
    )
    parser.add_argument("--no-sb3", action="store_true", help="skip the SB3 peer")
    parser.add_argument(
        "--sb3-steps", type=int, default=7000, help="SB3's env steps (benchmark 2: ~7,000)"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    print(f"{'agent':<20} {'seeds':>6} {'per-member steps/s':>19} {'aggregate steps/s':>18}")
    ratios: list[str] = []
    aggregates: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for agent in args.agents:
            config = run_config(agent, args.episodes, args.threads, args.encoding, args.compile)
            root = Path(tmp) / agent
            note = f" (warm-up {warm_up(config, None, root):.1f} s)" if args.compile else ""
            single = single_rate(config, root)
            print(f"{agent:<20} {'single':>6} {single:>19,.0f} {single:>18,.0f}{note}", flush=True)
            parts = []
            for n in args.seeds:
                note = f" (warm-up {warm_up(config, n, root):.1f} s)" if args.compile else ""
                member, aggregate = batched_rates(config, n, root)
                print(f"{agent:<20} {n:>6} {member:>19,.0f} {aggregate:>18,.0f}{note}", flush=True)
                parts.append(f"S={n} {aggregate / single:.2f}x")
                if n == 8:
                    aggregates[agent] = aggregate
            ratios.append(f"{agent}: " + ", ".join(parts))
    print("aggregate / single-seed env steps per second (same run): " + "; ".join(ratios))
    if args.no_sb3:
        return
    peer = sb3(args.sb3_steps)
    print(f"{'SB3 DQN':<20} {'single':>6} {peer:>19,.0f} {peer:>18,.0f} ({args.sb3_steps:,} steps)")
    if aggregates:
        print(
            "ratio at S=8, aggregate agent-steps/s over SB3's env-steps/s: "
            + "; ".join(f"{a} {v / peer:.2f}x (goal {GOAL}x)" for a, v in aggregates.items())
        )


if __name__ == "__main__":
    main()
