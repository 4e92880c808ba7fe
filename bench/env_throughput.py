"""Env throughput (issue 5, benchmark 1): the single env, and the numpy-batched vector env
against Gymnasium's SyncVectorEnv of the single env at the same N, measured in the same run.

The vector env runs twice: with ``draws="per_env"`` (the default: sub-env ``i`` is the single env
of its seed, one ``Generator.choice`` per reset) and ``draws="shared"`` (the same distribution of
maps from one generator, drawn for all resetting sub-envs at once).

    .venv/bin/python bench/env_throughput.py [--num-envs 1 64 1024 4096] [--seconds 3]

Goals: single env >= 100k steps/s; vector env >= 5M env-steps/s at N = 4096 (one core).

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
from uavnav.env.vector import DRAWS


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


def measure_single(seconds: float, seed: int = 0) -> float:
    """Steps per second of one ``gymnasium.make`` env (wrappers included), random actions,
    resets counted in the time but not as steps."""
    env = gym.make(ENV_ID)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, N_ACTIONS, size=4096).tolist()
    env.reset(seed=seed)
    steps = 0
    start = time.perf_counter()
    while True:
        for _ in range(1000):
            _, _, terminated, truncated, _ = env.step(actions[steps % 4096])
            steps += 1
            if terminated or truncated:
                env.reset()
        elapsed = time.perf_counter() - start
        if elapsed > seconds:
            return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()

    single = measure_single(args.seconds)
    print(f"single env: {single:,.0f} steps/s (goal 100,000: {single / 1e5:.2f}x)")
    print(
        f"{'N':>6} {'draws':>8} {'steps/s':>12} {'transitions/s':>14} {'sync steps/s':>13} "
        f"{'x sync':>8}"
    )
    rates: dict[str, float] = {}
    peer_rate = 0.0
    for n in args.num_envs:
        peer = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync")
        peer_rate, _ = measure(peer, min(args.seconds, 2.0))
        peer.close()
        for draws in DRAWS:
            vec = gym.make_vec(
                ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", draws=draws
            )
            rates[draws], transitions = measure(vec, args.seconds)
            print(
                f"{n:>6} {draws:>8} {rates[draws]:>12,.0f} {transitions:>14,.0f} "
                f"{peer_rate:>13,.0f} {rates[draws] / peer_rate:>8.1f}"
            )
    n = args.num_envs[-1]
    vector = "; ".join(
        f"draws={d} {r / peer_rate:.1f}x SyncVectorEnv, {r / 5e6:.2f}x the 5M goal"
        for d, r in rates.items()
    )
    print(f"ratio: vector env at N={n}: {vector}; single env {single / 1e5:.2f}x the 100k goal")


if __name__ == "__main__":
    main()
