"""uavnav.env.sb3.UAVNavVecEnv: the numpy-batched vector env as a Stable-Baselines3 VecEnv."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv  # noqa: E402

import uavnav  # noqa: E402, F401  (registers the env)
from uavnav.env.sb3 import UAVNavVecEnv  # noqa: E402
from uavnav.env.uavnav_env import UAVNavEnv  # noqa: E402

INFO_KEYS = ("position", "step", "signal", "is_success", "collision", "shortest_path")


@pytest.mark.parametrize("kwargs", [{}, {"n_random": 10, "max_steps": 30}])
def test_transitions_equal_dummy_vec_env_for_the_same_seeds_and_actions(kwargs):
    n = 4
    ours = UAVNavVecEnv(n, **kwargs)
    theirs = DummyVecEnv([lambda: UAVNavEnv(**kwargs) for _ in range(n)])
    assert isinstance(ours, VecEnv) and ours.observation_space == theirs.observation_space
    assert ours.seed(7) == theirs.seed(7)
    assert np.array_equal(ours.reset(), theirs.reset())
    rng, ends = np.random.default_rng(0), {"terminated": 0, "truncated": 0}
    for _ in range(300):
        actions = rng.integers(0, 5, size=n)
        obs, rewards, dones, infos = ours.step(actions)
        obs_t, rewards_t, dones_t, infos_t = theirs.step(actions)
        assert np.array_equal(obs, obs_t) and np.array_equal(dones, dones_t)
        assert rewards.dtype == rewards_t.dtype and np.array_equal(rewards, rewards_t)
        for info, info_t in zip(infos, infos_t, strict=True):
            assert info["TimeLimit.truncated"] == info_t["TimeLimit.truncated"]
            assert ("terminal_observation" in info) == ("terminal_observation" in info_t)
            if "terminal_observation" in info:
                assert np.array_equal(info["terminal_observation"], info_t["terminal_observation"])
                ends["truncated" if info["TimeLimit.truncated"] else "terminated"] += 1
            assert {k: info[k] for k in INFO_KEYS} == {k: info_t[k] for k in INFO_KEYS}
        for reset, reset_t in zip(ours.reset_infos, theirs.reset_infos, strict=True):
            assert reset["shortest_path"] == reset_t["shortest_path"]
    assert ends["terminated"] > 0 and ends["truncated"] > 0  # both ends were compared


def test_ppo_trains_through_it():
    venv = UAVNavVecEnv(
        gym.make_vec("uavnav/UAVNav-v0", num_envs=4, vectorization_mode="vector_entry_point")
    )
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0)
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4,)


def test_options_seeds_and_attributes_follow_sb3s_api():
    venv = UAVNavVecEnv(2)
    pinned = [[5, 5], [6, 9], [9, 3], [4, 11], [10, 7], [8, 12]]
    venv.set_options({"random_obstacles": pinned})
    venv.reset()
    assert venv.get_attr("random_obstacles", 1)[0].tolist() == sorted(pinned)
    assert venv.get_attr("render_mode") == [None, None]
    assert venv.get_attr("config")[0] is venv.config
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False]
    venv.seed(3)
    first = venv.reset()
    venv.reset()
    venv.seed(3)
    assert np.array_equal(venv.reset(), first)  # a seed applies at the next reset only
    with pytest.raises(ValueError, match="set it for all"):
        venv.set_attr("render_mode", None, indices=[0])
    with pytest.raises(ValueError, match="only random_obstacles"):
        venv.set_options({"colour": 1})
        venv.reset()


def test_without_sb3_it_imports_and_making_one_names_the_install():
    code = (
        "import sys\n"
        "sys.modules['stable_baselines3'] = None  # as if not installed\n"
        "from uavnav.env.sb3 import UAVNavVecEnv\n"
        "try:\n"
        "    UAVNavVecEnv(2)\n"
        "except ImportError as exc:\n"
        "    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == (
        'uavnav.env.sb3.UAVNavVecEnv needs Stable-Baselines3: pip install "uavnav[sb3]"'
    )
