"""Fuzzing the env (issue 6): random steps over random valid configs, invariants checked.

Slow-marked: ``pytest -m slow tests/env/test_env_fuzz.py`` runs at least 100k steps.
"""

import math

import gymnasium as gym
import numpy as np
import pytest

import uavnav  # noqa: F401

TOTAL_STEPS = 100_000


def random_config(rng):
    grid = int(rng.choice([10, 12, 15, 15, 15, 20]))
    weights = rng.dirichlet(np.ones(7))
    return dict(
        grid_size=grid,
        n_random=int(rng.integers(0, 12)),
        max_steps=int(rng.integers(1, 80)),
        kappa=float(rng.uniform(0.05, 1.0)),
        beta=float(rng.uniform(0, 5)),
        d_min=float(rng.uniform(0.5, 5)),
        reward_weights=[float(w) for w in weights / weights.sum()],
        r_progress=float(rng.uniform(0, 20)),
        step_cost=float(rng.uniform(0, 1)),
        require_shortest_path=bool(rng.random() < 0.7),
        obs_mode=str(rng.choice(["paper", "grid"])),
        layout_seed=int(rng.integers(0, 5)),
    )


@pytest.mark.slow
def test_random_steps_keep_every_invariant():
    rng = np.random.default_rng(2026)
    steps = 0
    configs = 0
    while steps < TOTAL_STEPS:
        kwargs = random_config(rng)
        env = gym.make("uavnav/UAVNav-v0", **kwargs).unwrapped
        configs += 1
        for _ in range(20):  # episodes per config
            obs, info = env.reset(seed=int(rng.integers(2**31)))
            obstacles = set(env.obstacles)
            t = 0
            while True:
                assert env.observation_space.contains(obs)
                obs, reward, terminated, truncated, info = env.step(int(rng.integers(5)))
                steps += 1
                t += 1
                x, y = info["position"]
                assert 0 <= x < env.grid_size and 0 <= y < env.grid_size
                assert ((x, y) in obstacles) == info["collision"]
                assert math.isfinite(reward) and np.all(np.isfinite(info["reward_terms"]))
                assert info["step"] == t <= kwargs["max_steps"]
                assert not (terminated and truncated)
                if terminated or truncated:
                    assert truncated == (t == kwargs["max_steps"] and not terminated)
                    assert terminated == (info["collision"] or info["is_success"])
                    break
    print(f"fuzzed {steps} steps over {configs} configs")
    assert steps >= TOTAL_STEPS
