"""Train Stable-Baselines3's PPO on 8 UAVNav-v0 envs stepped as numpy arrays, through
``uavnav.env.sb3.UAVNavVecEnv`` (SB3 needs its own VecEnv API, which Gymnasium's
``make_vec`` does not give), then score it against the oracle.

    pip install "uavnav[sb3]"
    python examples/vector_env_sb3.py

UAVNAV_EXAMPLE_STEPS sets the training budget in env steps over all envs (default 200,000: a
few minutes), UAVNAV_EXAMPLE_MAPS the held-out maps (default 50).
"""

import os

import gymnasium as gym
from stable_baselines3 import PPO

import uavnav  # registers uavnav/UAVNav-v0
from uavnav.env.sb3 import UAVNavVecEnv

STEPS = int(os.environ.get("UAVNAV_EXAMPLE_STEPS", 200_000))
MAPS = int(os.environ.get("UAVNAV_EXAMPLE_MAPS", 50))
N_ENVS = 8


def main() -> None:
    # the numpy-batched vector env, as gymnasium makes it, adapted to SB3's VecEnv API
    # (UAVNavVecEnv(N_ENVS) makes the same thing directly)
    vector_env = gym.make_vec(
        "uavnav/UAVNav-v0", num_envs=N_ENVS, vectorization_mode="vector_entry_point"
    )
    venv = UAVNavVecEnv(vector_env)
    # a rollout is n_steps x N_ENVS steps: a multiple of 8 keeps it a whole number of batches
    n_steps = max(8, min(256, STEPS // N_ENVS // 8 * 8))
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=64, seed=0, verbose=0)
    model.learn(total_timesteps=STEPS)
    ev = uavnav.evaluate_policy(model, n_maps=MAPS)
    print(
        f"SB3 PPO on {N_ENVS} vectorised envs after {model.num_timesteps:,} steps, {ev.maps} "
        f"held-out maps: success {ev.success_rate:.0%}, collisions {ev.collision_rate:.0%}, "
        f"mean steps {ev.mean_steps:.1f}"
    )
    print(f"return gap to the oracle's optimum: {ev.return_gap:.2f} per episode")


if __name__ == "__main__":
    main()
