import gymnasium as gym
import pytest

import uavnav  # noqa: F401  (registers uavnav/UAVNav-v0)


@pytest.fixture
def make_env():
    """``make_env(**kwargs)``: the unwrapped UAVNav env built through ``gymnasium.make``."""
    envs = []

    def factory(**kwargs):
        env = gym.make("uavnav/UAVNav-v0", **kwargs)
        envs.append(env)
        return env.unwrapped

    yield factory
    for env in envs:
        env.close()
