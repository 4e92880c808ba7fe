"""The local observation (uavnav.env.encodings): its definition on hand-built cases, its
wrappers and registered id, and the agents' ``local`` encoder reading the same features."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import uavnav  # noqa: F401  (registers the ids)
from uavnav.agents.encoders import make_encoder
from uavnav.env import LocalObservation, LocalVectorObservation, UAVNavVectorEnv, local_features

BLOCKED_CORNER = [  # 5 x 5 window [dx + 2][dy + 2] of the UAV at (0, 0), an obstacle at (1, 0)
    [1, 1, 1, 1, 1],  # dx = -2: off the grid
    [1, 1, 1, 1, 1],  # dx = -1: off the grid
    [1, 1, 0, 0, 0],  # dx = 0: y - 2, y - 1 off the grid; the UAV's cell, (0, 1), (0, 2) free
    [1, 1, 1, 0, 0],  # dx = 1: the obstacle at (1, 0)
    [1, 1, 0, 0, 0],  # dx = 2
]


def paper_obs(grid, uav, obstacles, sigma):
    cells = [*uav, *(c for o in obstacles for c in o)]
    return np.array([*(np.array(cells) / (grid - 1)), sigma], dtype=np.float32)


def grid_obs(grid, uav, obstacles, sigma):
    occupancy = np.zeros((grid, grid), dtype=np.float32)
    for x, y in obstacles:
        occupancy[x, y] = 1
    xy = np.array(uav) / (grid - 1)
    return np.array([*occupancy.reshape(-1), *xy, sigma], dtype=np.float32)


def test_local_features_of_a_uav_in_the_corner_beside_an_obstacle():
    expected = np.zeros(25 + 25 + 1, dtype=np.float32)
    expected[0] = 1  # the UAV's cell (0, 0): index x * 5 + y = 0
    expected[25:50] = np.array(BLOCKED_CORNER).reshape(-1)
    expected[50] = 0.5  # sigma
    for obs, n_obstacles in (
        (paper_obs(5, (0, 0), [(1, 0)], 0.5), 1),
        (grid_obs(5, (0, 0), [(1, 0)], 0.5), None),
    ):
        out = local_features(obs, 5, n_obstacles)
        assert out.dtype == np.float32, "local features keep the observation's float32"
        np.testing.assert_array_equal(
            out, expected, err_msg=f"local features, corner case, n_obstacles={n_obstacles}"
        )


def test_local_features_of_a_uav_in_the_centre_see_only_the_window():
    # UAV at (2, 2) of a 6 x 6 grid: (0, 0) is at offset (-2, -2), window index 0; (4, 3) at
    # (2, 1), index 4 * 5 + 3 = 23; (5, 5) at (3, 3) lies outside the window; (5, *) and
    # (*, 5) are on the grid, so nothing is off it
    obstacles = [(0, 0), (4, 3), (5, 5)]
    expected = np.zeros(36 + 25 + 1, dtype=np.float32)
    expected[2 * 6 + 2] = 1
    expected[36 + 0] = expected[36 + 23] = 1
    expected[-1] = 0.25
    batch = np.stack([paper_obs(6, (2, 2), obstacles, 0.25)] * 3).reshape(3, 1, -1)
    out = local_features(batch, 6, 3)
    assert out.shape == (3, 1, 62), "local features keep the leading axes"
    for row in out.reshape(3, -1):
        np.testing.assert_array_equal(row, expected, err_msg="local features, centre case")
    np.testing.assert_array_equal(
        local_features(grid_obs(6, (2, 2), obstacles, 0.25), 6, None), expected
    )


def test_local_features_refuse_an_observation_of_the_wrong_length():
    with pytest.raises(ValueError, match=r"^obs: the paper observation with 4 obstacles"):
        local_features(np.zeros((2, 97), dtype=np.float32), 15, 4)
    with pytest.raises(ValueError, match=r"^obs: the grid observation"):
        local_features(np.zeros(97, dtype=np.float32), 15, None)


def window_by_hand(position, obstacles, grid):
    """The 5 x 5 window by loops over the offsets: 1 at an obstacle or off the grid."""
    x, y = position
    blocked = set(map(tuple, obstacles))
    return np.array(
        [
            float(not (0 <= x + dx < grid and 0 <= y + dy < grid) or (x + dx, y + dy) in blocked)
            for dx in range(-2, 3)
            for dy in range(-2, 3)
        ],
        dtype=np.float32,
    )


def rollout(env, seed, steps=400):
    """``(observation, info, obstacles)`` along random-action episodes of ``env``."""
    rng = np.random.default_rng(seed)
    seen = []
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        seen.append((obs, info, list(env.unwrapped.obstacles)))
        obs, _, terminated, truncated, info = env.step(int(rng.integers(5)))
        if terminated or truncated:
            seen.append((obs, info, list(env.unwrapped.obstacles)))
            obs, info = env.reset()
    return seen


def test_wrapper_observes_the_cell_the_window_and_sigma_of_each_step():
    env = gym.make("uavnav/UAVNav-local-v0")
    for obs, info, obstacles in rollout(env, seed=1):
        x, y = info["position"]
        assert obs.shape == (251,) and obs[:225].sum() == 1 and obs[x * 15 + y] == 1, (
            "the first A*A features are the UAV's cell one-hot"
        )
        np.testing.assert_array_equal(
            obs[225:250], window_by_hand((x, y), obstacles, 15), err_msg="the 5 x 5 window"
        )
        assert obs[-1] == np.float32(info["signal"]), "sigma last"


def test_wrapper_observation_space_and_env_checkers():
    env = LocalObservation(gym.make("uavnav/UAVNav-v0"))
    assert env.observation_space == spaces.Box(0.0, 1.0, (251,), np.float32)
    made = gym.make("uavnav/UAVNav-local-v0")
    assert made.observation_space == env.observation_space
    more = gym.make("uavnav/UAVNav-local-v0", n_random=10, obs_mode="grid")
    assert more.observation_space == env.observation_space, (
        "the local observation's length does not depend on the obstacles or obs_mode"
    )
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(LocalObservation(uavnav.UAVNavEnv()), skip_render_check=True)
    other = [str(w.message) for w in caught if "unwrapped version" not in str(w.message)]
    assert other == [], f"gymnasium's check_env warns: {other}"

    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(made, warn=True)


def test_wrapper_refuses_an_env_that_is_not_uavnav():
    with pytest.raises(TypeError, match=r"^env: the local observation needs a UAVNav env"):
        LocalObservation(gym.make("CartPole-v1"))


@pytest.mark.parametrize("mode", ["paper", "grid"])
def test_agents_local_encoder_equals_the_wrapper(mode):
    raw = gym.make("uavnav/UAVNav-v0", obs_mode=mode)
    wrapped = gym.make("uavnav/UAVNav-local-v0", obs_mode=mode)
    plain, local = rollout(raw, seed=5), rollout(wrapped, seed=5)
    batch = torch.from_numpy(np.stack([obs for obs, *_ in plain]))
    encoder, width = make_encoder("local", 15, batch.shape[1])
    features = encoder(batch)
    assert width == 251 and features.dtype == torch.float32
    np.testing.assert_array_equal(
        features.numpy(),
        np.stack([obs for obs, *_ in local]),
        err_msg="the agents' local encoder and LocalObservation disagree",
    )
    grad = encoder(batch.clone().requires_grad_(True))
    assert torch.equal(grad, features), "an autograd input gives the same features"


def test_vector_wrapper_rows_are_the_single_wrapped_envs():
    n = 3
    venv = gym.make_vec(
        "uavnav/UAVNav-local-v0", num_envs=n, vectorization_mode="vector_entry_point"
    )
    assert isinstance(venv, LocalVectorObservation)
    assert venv.single_observation_space == spaces.Box(0.0, 1.0, (251,), np.float32)
    assert venv.observation_space.shape == (n, 251)
    singles = [gym.make("uavnav/UAVNav-local-v0") for _ in range(n)]
    obs, _ = venv.reset(seed=10)
    expected = [env.reset(seed=10 + i)[0] for i, env in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(expected), err_msg="reset rows")
    rng = np.random.default_rng(0)
    done = np.zeros(n, dtype=bool)
    for _ in range(60):  # through episode ends: the vector env resets on the next step
        actions = rng.integers(5, size=n)
        obs, _, terminated, truncated, _ = venv.step(actions)
        for i, env in enumerate(singles):
            expected[i] = env.reset()[0] if done[i] else env.step(int(actions[i]))[0]
        np.testing.assert_array_equal(obs, np.stack(expected), err_msg="step rows")
        done = terminated | truncated


def test_sb3_vec_env_takes_the_wrapped_vector_env():
    from uavnav.env.sb3 import UAVNavVecEnv

    venv = UAVNavVecEnv(LocalVectorObservation(UAVNavVectorEnv(2)))
    assert venv.observation_space == spaces.Box(0.0, 1.0, (251,), np.float32)
    obs = venv.reset()
    assert obs.shape == (2, 251)
    assert venv.get_attr("config")[0] is venv.config
    for _ in range(40):  # hovering to the step limit: the terminal observation is local too
        obs, _, done, infos = venv.step(np.array([4, 4]))
    assert done.all() and obs.shape == (2, 251)
    assert all(info["terminal_observation"].shape == (251,) for info in infos)
