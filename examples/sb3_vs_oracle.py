"""Train Stable-Baselines3's DQN on UAVNav-v0 for a few minutes, then score its greedy policy
against the exact oracle on held-out maps.

    pip install "uavnav[sb3]"
    python examples/sb3_vs_oracle.py

UAVNAV_EXAMPLE_STEPS sets the training budget in env steps (default 50,000: a few minutes on
one CPU core), UAVNAV_EXAMPLE_MAPS the held-out maps (default 50).
"""

import os

import gymnasium as gym
from stable_baselines3 import DQN

import uavnav  # registers uavnav/UAVNav-v0

STEPS = int(os.environ.get("UAVNAV_EXAMPLE_STEPS", 50_000))
MAPS = int(os.environ.get("UAVNAV_EXAMPLE_MAPS", 50))


def main() -> None:
    env = gym.make("uavnav/UAVNav-v0")
    model = DQN(
        "MlpPolicy",
        env,
        buffer_size=min(STEPS, 100_000),  # SB3's default million is more than the run
        learning_starts=min(1_000, STEPS // 4),
        exploration_fraction=0.3,
        seed=0,
        verbose=0,
    )
    model.learn(total_timesteps=STEPS)
    # any SB3 model is scored through predict(obs, deterministic=True)
    ev = uavnav.evaluate_policy(model, n_maps=MAPS)
    print(
        f"SB3 DQN after {STEPS:,} steps, {ev.maps} held-out maps: success {ev.success_rate:.0%}, "
        f"collisions {ev.collision_rate:.0%}, mean steps {ev.mean_steps:.1f}"
    )
    print(f"return gap to the oracle's optimum: {ev.return_gap:.2f} per episode")


if __name__ == "__main__":
    main()
