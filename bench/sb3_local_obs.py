"""Plain Stable-Baselines3 DQN on the local observation, against the same on the paper vector.

    .venv/bin/python bench/sb3_local_obs.py [--steps 30000] [--every 5000] [--maps 100]
        [--obs local raw] [--seed 0] [--hyper tuned|hand]

For each ``--obs``: ``DQN("MlpPolicy", env)`` with a 128-128 network and no custom features
extractor, on ``gymnasium.make("uavnav/UAVNav-local-v0")`` (``local``) or
``gymnasium.make("uavnav/UAVNav-v0")`` (``raw``, the paper vector), one torch thread, CPU.
Every ``--every`` env steps its greedy policy flies ``--maps`` held-out maps
(``uavnav.training.evaluate.held_out_maps``, seed 10,000, as the runs' evaluation; the training env
draws its maps from ``--seed``); each line prints success, collision and steps over the
shortest path. ``--hyper tuned`` (default): the hyperparameters of our tuned ``sb3_dqn``
(``src/uavnav/configs/tuned/sb3_dqn.toml``, tuned with our features extractor on the same
features), mapped onto SB3's arguments as ``uavnav.baselines.sb3.build_model`` maps them;
``--hyper hand``: the ``HAND`` values below, near our tuned DQN's.
"""

from __future__ import annotations

import argparse
import math
import time
import tomllib
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

import uavnav  # registers the ids
from uavnav import config as C
from uavnav.env import EnvConfig, LocalObservation, UAVNavEnv
from uavnav.training.evaluate import evaluate, held_out_maps

ENV_IDS = {"local": "uavnav/UAVNav-local-v0", "raw": "uavnav/UAVNav-v0"}
HAND = {
    "learning_rate": 1e-3,
    "buffer_size": 100_000,
    "learning_starts": 1_000,
    "batch_size": 128,
    "gamma": 0.95,
    "tau": 0.01,  # soft target update every step
    "target_update_interval": 1,
    "train_freq": 2,
    "gradient_steps": 1,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.1,
    "policy_kwargs": {"net_arch": [128, 128]},
}
EPS_DECAY_STEPS = 12_000  # of HAND
TUNED = Path(uavnav.__file__).parent / "configs" / "tuned" / "sb3_dqn.toml"


def dqn_kwargs(hyper: str, steps: int) -> dict:
    """SB3 DQN's arguments for ``--hyper`` and a run of ``steps`` env steps (no features
    extractor: the policy's MLP reads the env's observation)."""
    if hyper == "hand":
        return {**HAND, "exploration_fraction": EPS_DECAY_STEPS / steps}
    ac = C.build(tomllib.loads(TUNED.read_text(encoding="utf-8"))).agent
    hard = ac.target_update == "hard"
    return {
        "learning_rate": ac.lr,
        "buffer_size": ac.buffer_size,
        "learning_starts": ac.learning_starts,
        "batch_size": ac.batch_size,
        "gamma": ac.gamma,
        "tau": 1.0 if hard else ac.tau,
        "target_update_interval": ac.target_update_every if hard else 1,
        "train_freq": ac.train_every,
        "gradient_steps": ac.gradient_steps,
        "exploration_initial_eps": ac.eps_start,
        "exploration_final_eps": ac.eps_end,
        "exploration_fraction": ac.eps_decay_steps / steps,
        "max_grad_norm": ac.grad_clip or math.inf,
        "policy_kwargs": {"net_arch": [ac.hidden, ac.hidden]},
    }


class Evaluations(BaseCallback):
    """Every ``every`` env steps, the greedy policy on the held-out maps, printed as a line."""

    def __init__(self, obs: str, every: int, maps, started: float) -> None:
        super().__init__()
        self.obs, self.every, self.maps, self.started = obs, every, maps, started
        # the policy reads the observation its env gave: the local features or the raw vector
        self.encode = LocalObservation(UAVNavEnv()).observation if obs == "local" else None
        self.results: list[tuple[int, float]] = []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            self.report()
        return True

    def report(self) -> None:
        def act(obs: np.ndarray) -> int:
            if self.encode is not None:
                obs = self.encode(obs)
            return int(self.model.predict(obs, deterministic=True)[0])

        result = evaluate(act, EnvConfig(), self.maps)
        self.results.append((self.num_timesteps, result.success_rate))
        print(
            f"{self.obs:>5} {self.num_timesteps:>7,} steps: success {result.success_rate:4.0%}, "
            f"collision {result.collision_rate:4.0%}, steps over shortest "
            f"{result.optimality_gap:5.2f} ({time.perf_counter() - self.started:4.0f} s)",
            flush=True,
        )


def run(obs: str, steps: int, every: int, maps, seed: int, kwargs: dict):
    env = gym.make(ENV_IDS[obs])
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", **kwargs)
    callback = Evaluations(obs, every, maps, time.perf_counter())
    model.learn(total_timesteps=steps, callback=callback)
    return callback.results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--every", type=int, default=5_000)
    parser.add_argument("--maps", type=int, default=100)
    parser.add_argument("--obs", nargs="+", choices=sorted(ENV_IDS), default=["local", "raw"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hyper", choices=["tuned", "hand"], default="tuned")
    args = parser.parse_args()
    torch.set_num_threads(1)
    kwargs = dqn_kwargs(args.hyper, args.steps)
    print(f"DQN {kwargs}", flush=True)
    maps = held_out_maps(EnvConfig(), args.maps, seed=10_000, gamma=kwargs["gamma"])
    final = {}
    for obs in args.obs:
        results = run(obs, args.steps, args.every, maps, args.seed, kwargs)
        final[obs] = results[-1][1] if results else float("nan")
        reached = next((n for n, s in results if s >= 0.95), None)
        print(f"{obs}: 95% greedy success first at {reached or 'never'} steps")
    print(
        f"ratio: greedy success after {args.steps:,} steps, "
        + ", ".join(f"{obs} {rate:.0%}" for obs, rate in final.items())
    )


if __name__ == "__main__":
    main()
