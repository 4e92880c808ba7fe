"""Training throughput of ``train_seeds`` (S seeds in one batch) against ``train.train``
(one seed), both measured in this run, in env steps per second of the training loop.

    .venv/bin/python bench/train_throughput_batched.py [--agents dqn improved_noisy_dqn]
        [--seeds 1 4 8 16] [--episodes 50]

Each run uses the agent's SPEC defaults (one gradient step per env step once the buffer holds
a batch), no TensorBoard, no periodic evaluation or checkpoints (the final evaluation, on a
few maps, is part of the timed loop in both). Per-member throughput is a seed's env steps over
the loop's wall time; aggregate is all seeds' steps over the batch's wall time (the time the
last seed finished). Run it on an otherwise idle core: other processes change the numbers.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from uavnav import config as C
from uavnav.train import train
from uavnav.train_batched import train_seeds


def run_config(agent: str, episodes: int, threads: int) -> C.RunConfig:
    return C.build(
        {},
        [
            f"train.episodes={episodes}",
            "train.eval_every=0",
            "train.eval_maps=5",
            "train.checkpoint_every=0",
            f"train.torch_threads={threads}",
        ],
        agent=agent,
    )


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
    parser.add_argument("--agents", nargs="+", default=["dqn", "improved_noisy_dqn"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 4, 8, 16])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1, help="train.torch_threads")
    args = parser.parse_args()

    print(f"{'agent':<20} {'seeds':>6} {'per-member steps/s':>19} {'aggregate steps/s':>18}")
    ratios: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for agent in args.agents:
            config = run_config(agent, args.episodes, args.threads)
            root = Path(tmp) / agent
            single = single_rate(config, root)
            print(f"{agent:<20} {'single':>6} {single:>19,.0f} {single:>18,.0f}")
            parts = []
            for n in args.seeds:
                member, aggregate = batched_rates(config, n, root)
                print(f"{agent:<20} {n:>6} {member:>19,.0f} {aggregate:>18,.0f}")
                parts.append(f"S={n} {aggregate / single:.2f}x")
            ratios.append(f"{agent}: " + ", ".join(parts))
    print("aggregate / single-seed env steps per second (same run): " + "; ".join(ratios))


if __name__ == "__main__":
    main()
