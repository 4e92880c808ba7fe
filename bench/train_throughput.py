"""Training throughput (issue 5, benchmark 2): env-steps/s of our four agents against
Stable-Baselines3's ``DQN`` on UAVNav-v0, same settings, measured in the same run.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/train_throughput.py [--episodes 300]

Shared settings: MLP 2 x 128 on the raw paper vector (``agent.encoding=raw``, as SB3's
``MlpPolicy`` reads it), batch 64, one gradient step per env step, buffer 50,000, learning
starts after 64 transitions, hard target copy every 1000 steps (SB3), one torch thread, no
evaluation, checkpoints or TensorBoard. Our agents run ``--episodes`` episodes; SB3 runs as many
env steps as our DQN took. Goals: our ``dqn`` >= 3x SB3's env-steps/s, the others >= 2.5x.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch

from uavnav import config as C
from uavnav.env import ENV_ID
from uavnav.train import train

GOALS = {"dqn": 3.0, "double_dqn": 2.5, "noisy_dqn": 2.5, "improved_noisy_dqn": 2.5}


def ours(agent: str, episodes: int) -> tuple[float, int]:
    """(env-steps/s, env steps) of one run of our ``agent``."""
    cfg = C.build(
        {},
        [
            f"train.episodes={episodes}",
            "train.eval_every=0",
            "train.eval_maps=1",
            "train.checkpoint_every=0",
            "agent.encoding=raw",
            "agent.learning_starts=64",
        ],
        agent=agent,
    )
    with tempfile.TemporaryDirectory() as out:
        result = train(cfg, out, progress=False, tensorboard=False)
    return result.env_steps / result.wall_time, result.env_steps


def sb3(steps: int, seed: int = 0) -> float:
    """env-steps/s of SB3 DQN for ``steps`` env steps."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    env = gym.make(ENV_ID)
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=3e-4,
        buffer_size=50_000,
        learning_starts=64,
        batch_size=64,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=1000,
        exploration_fraction=0.25,
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300, help="episodes of each of our runs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rates = {}
    steps = 0
    for agent in GOALS:
        rates[agent], n = ours(agent, args.episodes)
        steps = steps or n
        print(f"{agent:>20}: {rates[agent]:8,.0f} env-steps/s ({n:,} steps)", flush=True)
    peer = sb3(steps)
    print(f"{'SB3 DQN':>20}: {peer:8,.0f} env-steps/s ({steps:,} steps)")
    print(
        "ratio: " + "; ".join(f"{a} {rates[a] / peer:.2f}x (goal {g}x)" for a, g in GOALS.items())
    )


if __name__ == "__main__":
    main()
