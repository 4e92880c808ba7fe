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


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"n_random": 10, "max_steps": 30},
        # maps of other path lengths: the reset infos of an autoreset tell them apart
        {"n_random": 12, "max_steps": 30, "require_shortest_path": False},
    ],
)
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


def test_the_goal_reached_at_the_last_step_is_an_end_not_a_truncation():
    # one step from the goal, one step allowed: the episode ends terminated and truncated
    ours = UAVNavVecEnv(2, start=(14, 13), max_steps=1)
    theirs = DummyVecEnv([lambda: UAVNavEnv(start=(14, 13), max_steps=1) for _ in range(2)])
    for venv in (ours, theirs):
        venv.seed(0)
        venv.reset()
    up = np.array([0, 0])  # (x, y+1): the goal
    (*_, infos), (*_, infos_t) = ours.step(up), theirs.step(up)
    assert [i["is_success"] for i in infos] == [True, True]
    assert [i["TimeLimit.truncated"] for i in infos] == [False, False]
    assert [i["TimeLimit.truncated"] for i in infos_t] == [False, False]


def test_options_apply_at_the_next_reset_only():
    venv = UAVNavVecEnv(1)
    pinned = [[5, 5], [6, 9], [9, 3], [4, 11], [10, 7], [8, 12]]
    venv.set_options({"random_obstacles": pinned})
    venv.reset()
    assert venv.get_attr("random_obstacles")[0].tolist() == sorted(pinned)
    venv.reset()
    assert venv.get_attr("random_obstacles")[0].tolist() != sorted(pinned)


def test_get_attr_indexes_only_the_per_sub_env_attributes():
    venv = UAVNavVecEnv(2)
    venv.set_attr("label", ("a", "b"))  # two values, but one attribute of the vector env
    assert venv.get_attr("label") == [("a", "b"), ("a", "b")]
    venv.reset()
    (position,) = venv.get_attr("position", 1)
    assert np.array_equal(position, venv.base.position[1])


def test_a_vector_env_and_env_arguments_are_refused_together():
    from uavnav.env.vector import UAVNavVectorEnv

    with pytest.raises(TypeError, match="not both"):
        UAVNavVecEnv(UAVNavVectorEnv(2), n_random=3)
    with pytest.raises(TypeError, match="expected a number of envs or a UAVNavVectorEnv"):
        UAVNavVecEnv(DummyVecEnv([UAVNavEnv]))
