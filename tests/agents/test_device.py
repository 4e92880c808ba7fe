"""The agent keeps every tensor on ``agent.device`` (CPU here; a CUDA machine runs the same)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uavnav.agents import Agent, ReplayBuffer
from uavnav.config import build

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _tensors(agent: Agent):
    yield from agent.online.state_dict().values()
    yield from agent.target.state_dict().values()
    for state in agent.optimizer.state.values():
        yield from state.values()
    for p in agent.online.parameters():
        if p.grad is not None:
            yield p.grad


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", ["dqn", "improved_noisy_dqn"])
def test_every_tensor_stays_on_the_agents_device(name, device):
    cfg = build({}, [f'agent.device="{device}"'], agent=name).agent
    agent = Agent(cfg, 57, 5, total_steps=10_000, seeds=[0, 1])
    buffer = ReplayBuffer((57,), capacity=100, rows=2)
    rng = np.random.default_rng(0)
    obs = rng.random((2, 57), dtype=np.float32)
    for step in range(1, 80):
        actions = agent.act(obs)
        assert actions.shape == (2,) and actions.dtype == np.int64
        nxt = rng.random((2, 57), dtype=np.float32)
        buffer.add(obs, actions, rng.random(2), nxt, np.zeros(2))
        agent.after_step(step, [0.5, 0.1])
        obs = nxt
        if step > 8:
            agent.learn(buffer.sample(8, [rng, rng]))
    want = torch.device(device)
    assert agent.device.type == want.type
    assert all(t.device.type == want.type for t in _tensors(agent))
    assert all(g.device.type == want.type for g in agent.noise_generators)
    state = agent.state_dict(1)  # checkpoints load on the CPU (map_location="cpu")
    assert state["online"].keys() == agent.online.member(1).state_dict().keys()


@pytest.mark.parametrize("bad", ["gpu", "cuda:x", "", "CPU"])
def test_a_bad_device_names_the_field(bad):
    with pytest.raises(ValueError, match="agent.device"):
        build({}, [f'agent.device="{bad}"'])
