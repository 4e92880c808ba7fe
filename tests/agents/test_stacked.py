"""Stacked seeds: member ``k`` of a stack learns as the single-seed agent of its seed, runs are
deterministic, unknown layers are stacked by copies, and a forward that mixes seeds is refused
when the agent is built."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from conftest import GRID, N_ACTIONS, OBS_DIM, network_config, paper_obs
from uavnav.agents import NoisyLinear, QNetwork, ReplayBufferSamples, register_network
from uavnav.agents.stacked import EnsembleQNetwork, PerMember
from uavnav.agents.variants import NETWORKS, Agent
from uavnav.config import NETWORK_NAMES, build

pytestmark = pytest.mark.usefixtures("one_thread")  # 2 threads on a busy machine crawl


def batches(n_members, n=12, size=16, seed=0):
    """``n`` replay batches ``[S, size, ...]`` of paper observations."""
    rng = torch.Generator().manual_seed(seed)
    np_rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs, nxt = paper_obs(np_rng, n_members, size), paper_obs(np_rng, n_members, size)
        actions = torch.randint(0, N_ACTIONS, (n_members, size), generator=rng)
        rewards = torch.randn(n_members, size, generator=rng)
        terminated = (torch.rand(n_members, size, generator=rng) < 0.2).float()
        out.append(ReplayBufferSamples(obs, actions, rewards, nxt, terminated))
    return out


def run(cfg, seeds, batch_list, member=None):
    """Each step's losses of an agent of ``seeds`` fed ``batch_list`` (``member``: only that
    member's rows of a batch of more members) and its actions, with per-member success rates."""
    agent = Agent(cfg, OBS_DIM, N_ACTIONS, 5_000, seeds, GRID)
    rates = [0.1, 0.5, 0.9]
    rates = rates[: len(seeds)] if member is None else rates[member : member + 1]
    losses, actions = [], []
    for step, batch in enumerate(batch_list, start=1):
        if member is not None:
            batch = ReplayBufferSamples(*(t[member : member + 1] for t in batch))
        actions.append(agent.act(batch.observations[:, 0].numpy()).tolist())
        agent.after_step(step, rates)
        losses.append(agent.learn(batch)[0])
    return losses, actions


KINDS = ["mlp", "noisy", "improved", "local_encoding"]


@pytest.mark.parametrize("kind", KINDS)
def test_member_k_of_a_stack_learns_as_its_single_seed(kind):
    cfg = network_config(kind, ["agent.learning_starts=0", "agent.target_update_every=5"])
    data = batches(3, n=8)
    stacked, stacked_actions = run(cfg, [5, 6, 7], data)
    for k, seed in enumerate((5, 6, 7)):
        single, single_actions = run(cfg, [seed], data, member=k)
        got = [step[k] for step in stacked]
        want = [step[0] for step in single]
        assert got == pytest.approx(want, rel=1e-4, abs=1e-6), f"member {k}'s losses"
        assert [a[k] for a in stacked_actions] == [a[0] for a in single_actions], f"member {k}"


@pytest.mark.parametrize("kind", ["mlp", "improved"])
def test_runs_are_deterministic_for_a_seed(kind):
    cfg = network_config(kind, ["agent.learning_starts=0"])
    data = batches(2, n=6)
    assert run(cfg, [3, 4], data) == run(cfg, [3, 4], data)


class Scaled(nn.Module):
    """A layer the stacker does not know: a learnt per-feature scale."""

    def __init__(self, size):
        super().__init__()
        self.scale = nn.Parameter(torch.linspace(0.5, 1.5, size))

    def forward(self, h):
        return h * self.scale


class MeanOverBatch(nn.Module):
    """``h - mean(h)`` over dim 0: the batch for one seed, the seeds once they are stacked."""

    def forward(self, h):
        return h - h.mean(dim=0)


class Flatten(nn.Module):
    """``h.reshape(h.shape[0], -1)``: a no-op on ``[B, F]``, a merge of rows on ``[S, B, F]``."""

    def forward(self, h):
        return h.reshape(h.shape[0], -1)


class WithLayer(QNetwork):
    def __init__(self, in_dim, n_actions, middle):
        super().__init__()
        self.inp = nn.Linear(in_dim, 16)
        self.middle = middle
        self.out = nn.Linear(16, n_actions)

    def forward(self, x):
        return self.out(self.middle(torch.relu(self.inp(x))))


@pytest.fixture
def network():
    """``network(layer)``: a config whose network has ``layer()`` in the middle."""
    names = []

    def make(layer):
        name = f"with_{layer.__name__.lower()}"
        register_network(
            name, lambda cfg, d, a: WithLayer(d, a, layer(16) if layer is Scaled else layer())
        )
        names.append(name)
        return build({}, [f'agent.network="{name}"', 'agent.encoding="raw"'], agent="dqn").agent

    yield make
    for name in names:
        NETWORKS.pop(name)
        NETWORK_NAMES.remove(name)


def test_an_unknown_layer_is_stacked_by_copies_and_trains(network):
    cfg = network(Scaled)
    agent = Agent(cfg, 8, 3, 1000, [0, 1])
    assert isinstance(agent.online.module.middle, PerMember)
    batch = ReplayBufferSamples(
        torch.rand(2, 8, 8),
        torch.zeros(2, 8, dtype=torch.long),
        torch.ones(2, 8),
        torch.rand(2, 8, 8),
        torch.ones(2, 8),
    )
    before = [agent.online.member_state_dict(i)["middle.scale"] for i in range(2)]
    single = Agent(cfg, 8, 3, 1000, [1])
    for _ in range(3):
        losses, _ = agent.learn(batch)
        one, _ = single.learn(ReplayBufferSamples(*(t[1:] for t in batch)))
    after = [agent.online.member_state_dict(i)["middle.scale"] for i in range(2)]
    assert all(not torch.equal(a, b) for a, b in zip(before, after, strict=True)), "scale trains"
    assert losses[1] == pytest.approx(one[0], rel=1e-5)
    agent.select_members([1])
    assert torch.equal(agent.online.member_state_dict(0)["middle.scale"], after[1])
    assert agent.state_dict(0)["optimizer"]["state"].keys() == {0, 1, 2, 3, 4}


@pytest.mark.parametrize("layer", [MeanOverBatch, Flatten])
def test_a_forward_that_mixes_seeds_is_refused_in_one_line_naming_it(network, layer):
    cfg = network(layer)
    for seeds in ([0], [0, 1]):
        with pytest.raises(
            ValueError, match=r"^agent\.network: middle mixes the stacked seeds"
        ) as err:
            Agent(cfg, 8, 3, 1000, seeds)
        assert "\n" not in str(err.value)


def test_member_state_dicts_are_single_networks_state_dicts():
    cfg = network_config("improved")
    agent = Agent(cfg, OBS_DIM, N_ACTIONS, 5_000, [0, 1], GRID)
    single = agent.member_agent(1).online.member(0)
    assert single.state_dict().keys() == agent.online.member_state_dict(1).keys()
    for key, value in single.state_dict().items():
        assert torch.equal(value, agent.online.member_state_dict(1)[key]), key
    again = EnsembleQNetwork([single, single])
    assert torch.equal(
        again.member_state_dict(0)["body.head.bias_sigma"], single.body.head.bias_sigma
    )


def test_every_members_state_round_trips():
    cfg = network_config("improved", ["agent.learning_starts=0"])
    data = batches(2, n=4)
    a = Agent(cfg, OBS_DIM, N_ACTIONS, 5_000, [0, 1], GRID)
    for step, batch in enumerate(data[:2], start=1):
        a.after_step(step, [0.1, 0.9])
        a.learn(batch)
    b = Agent(cfg, OBS_DIM, N_ACTIONS, 5_000, [0, 1], GRID)
    for i in range(2):
        b.load_state_dict(a.state_dict(i), i)
    for step, batch in enumerate(data[2:], start=3):
        for agent in (a, b):
            agent.after_step(step, [0.1, 0.9])
        assert a.learn(batch) == b.learn(batch)


class OneNoisy(QNetwork):
    def __init__(self):
        super().__init__()
        self.q = NoisyLinear(2, 3)

    def forward(self, x):
        return self.q(x)


def test_a_stacked_noisy_layer_uses_the_noise_just_drawn():
    """After ``reset_noise`` member ``i`` computes what its NoisyLinear computes with the same
    generator's draws, also when an earlier forward cached the previous noise."""
    torch.manual_seed(0)
    net = OneNoisy()
    ens = EnsembleQNetwork([net, net])
    x = torch.tensor([[1.0, 2.0], [-0.5, 0.25]])
    ens(torch.stack([x, x]))  # caches alpha * eps of the construction's draws
    ens.reset_noise([torch.Generator().manual_seed(s) for s in (3, 4)])
    got = ens(torch.stack([x, x]))
    for i, seed in enumerate((3, 4)):
        net.reset_noise(torch.Generator().manual_seed(seed))
        torch.testing.assert_close(got[i], net(x))


def test_select_members_keeps_each_members_optimizer_state():
    cfg = network_config("mlp", ["agent.learning_starts=0"])
    agent = Agent(cfg, OBS_DIM, N_ACTIONS, 5_000, [5, 6, 7], GRID)
    agent.learn(batches(3, n=1)[0])
    want = [agent.state_dict(i)["optimizer"]["state"] for i in (2, 0)]
    agent.select_members([2, 0])
    for j in range(2):
        got = agent.state_dict(j)["optimizer"]["state"]
        assert got.keys() == want[j].keys()
        for index, state in want[j].items():
            for key in ("exp_avg", "exp_avg_sq"):
                assert torch.equal(got[index][key], state[key]), (j, index, key)
