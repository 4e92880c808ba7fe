"""Training throughput of ``train_seeds`` (S seeds in one batch) against ``train_run``
(one seed) and Stable-Baselines3's ``DQN``, all measured in this run, in env steps per second.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/train_throughput_batched.py [--agents dqn improved_noisy_dqn]
        [--seeds 1 4 8 16] [--episodes 50] [--encoding raw] [--no-sb3]

Each run uses the agent's defaults (docs/agents.md; one gradient step per env step) with
benchmark 2's settings: the raw paper vector (``--encoding``, as SB3's ``MlpPolicy`` reads it;
``local`` is the shipped agents' encoding), learning starts after 64 transitions, no
TensorBoard, no periodic evaluation or checkpoints (the final evaluation, on a few maps, is
part of the timed loop). Per-member throughput is a seed's env steps over the loop's wall
time; aggregate is all seeds' steps over the batch's wall time (the time the last seed
finished). SB3 (benchmark 2's configuration) runs ``--sb3-steps`` env steps. Goal: aggregate
agent-steps/s at S = 8 >= 6x SB3's env-steps/s.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from train_throughput import sb3  # benchmark 2's SB3 run (this script's folder is on sys.path)
from uavnav import config as C
from uavnav.training.loop import configure_torch, train_run, train_seeds

GOAL = 6.0  # aggregate agent-steps/s at S = 8 over SB3's env-steps/s


def run_config(agent: str, episodes: int, threads: int, encoding: str) -> C.RunConfig:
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
        ],
        agent=agent,
    )


def single_rate(config: C.RunConfig, root: Path) -> float:
    """Env steps per second of ``train_run`` for seed 0 (a stack of one)."""
    result = train_run(config, root / "single", progress=False, tensorboard=False)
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
    parser.add_argument("--no-sb3", action="store_true", help="skip the SB3 peer")
    parser.add_argument("--sb3-steps", type=int, default=7000, help="SB3's env steps")
    args = parser.parse_args()
    if min(args.seeds) < 1 or min(args.episodes, args.threads, args.sb3_steps) < 1:
        parser.error("--seeds, --episodes, --threads and --sb3-steps must be >= 1")
    configure_torch(args.threads)

    print(f"{'agent':<20} {'seeds':>6} {'per-member steps/s':>19} {'aggregate steps/s':>18}")
    ratios: list[str] = []
    aggregates: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for agent in args.agents:
            config = run_config(agent, args.episodes, args.threads, args.encoding)
            root = Path(tmp) / agent
            single = single_rate(config, root)
            print(f"{agent:<20} {'single':>6} {single:>19,.0f} {single:>18,.0f}", flush=True)
            parts = []
            for n in args.seeds:
                member, aggregate = batched_rates(config, n, root)
                print(f"{agent:<20} {n:>6} {member:>19,.0f} {aggregate:>18,.0f}", flush=True)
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
