"""Throughput of the vector env with random actions, against SyncVectorEnv measured in the same run.

    .venv/bin/python bench/vector_env.py [--num-envs 1 64 1024 4096] [--seconds 3]

Counts sub-env steps (``N`` per ``step()`` call, the autoreset steps included, as a training loop
sees them) and, separately, transitions (the autoreset steps left out, as
``gymnasium.utils.performance.benchmark_vector_step`` counts). Run it on an idle core.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import uavnav  # noqa: F401  (registers the env)
from uavnav.env import ENV_ID
from uavnav.env.grid import N_ACTIONS


def measure(env: gym.vector.VectorEnv, seconds: float, seed: int = 0) -> tuple[float, float]:
    """(sub-env steps per second, transitions per second) over about ``seconds``."""
    n = env.num_envs
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, N_ACTIONS, size=(256, n))
    env.reset(seed=seed)
    env.step(actions[0])
    calls = transitions = 0
    was_done = np.zeros(n, dtype=bool)
    start = time.perf_counter()
    while True:
        _, _, terminated, truncated, _ = env.step(actions[calls % len(actions)])
        calls += 1
        transitions += n - int(was_done.sum())
        was_done = terminated | truncated
        elapsed = time.perf_counter() - start
        if elapsed > seconds:
            return calls * n / elapsed, transitions / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--peer-envs", type=int, default=64, help="N of the SyncVectorEnv peer")
    args = parser.parse_args()

    peer = gym.make_vec(ENV_ID, num_envs=args.peer_envs, vectorization_mode="sync")
    peer_rate, _ = measure(peer, args.seconds)
    print(f"SyncVectorEnv N={args.peer_envs}: {peer_rate:,.0f} steps/s")
    print(f"{'N':>6} {'steps/s':>12} {'transitions/s':>14} {'x sync':>8}")
    for n in args.num_envs:
        vec = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
        rate, transitions = measure(vec, args.seconds)
        print(f"{n:>6} {rate:>12,.0f} {transitions:>14,.0f} {rate / peer_rate:>8.1f}")


if __name__ == "__main__":
    main()
