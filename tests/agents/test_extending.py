"""docs/extending.md: a network registered in one place, or a shipped block edited in its one
definition, trains through autograd, single-seed and stacked."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from uavnav.agents import QNetwork, ReplayBufferSamples, register_network
from uavnav.agents.networks import NoisyResidualBlock
from uavnav.agents.targets import bootstrap_discount, double_q_target, td_loss
from uavnav.agents.variants import NETWORKS, Agent, make_network
from uavnav.config import NETWORK_NAMES, build

pytestmark = pytest.mark.usefixtures("one_thread")  # 2 threads on a busy machine crawl

D, A, STATES = 12, 4, 24  # a bandit: 24 fixed states, 4 actions, every step terminal


class DuelingQNetwork(QNetwork):
    """``Q = V + A - mean(A)`` over a shared ReLU trunk (Wang et al. 2016)."""

    def __init__(self, in_dim: int, n_actions: int, hidden: int) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU())
        self.value = nn.Linear(hidden, 1)
        self.advantage = nn.Linear(hidden, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.trunk(x)
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=-1, keepdim=True)


def setup_module():
    register_network("dueling", lambda cfg, d, a: DuelingQNetwork(d, a, cfg.hidden))


def teardown_module():
    NETWORKS.pop("dueling", None)
    if "dueling" in NETWORK_NAMES:
        NETWORK_NAMES.remove("dueling")


def bandit_config(agent, *sets):
    return build(
        {},
        [
            'agent.encoding="raw"',
            "agent.hidden=32",
            "agent.lr=0.003",
            "agent.lr_schedule=constant",
            "agent.loss_smoothing=1.0",
            "agent.target_update=hard",
            "agent.target_update_every=1",
            *sets,
        ],
        agent=agent,
    ).agent


def bandit(n_members):
    """The bandit's fixed states and rewards, as a ``[S, STATES, ...]`` batch of every state
    and every action (terminal, so the TD target is the reward)."""
    g = torch.Generator().manual_seed(7)
    states = torch.rand(STATES, D, generator=g)
    rewards = torch.rand(STATES, A, generator=g)
    obs = states.repeat_interleave(A, dim=0)
    actions = torch.arange(A).repeat(STATES)
    r = rewards.reshape(-1)
    batch = ReplayBufferSamples(obs, actions, r, obs, torch.ones_like(r))
    return ReplayBufferSamples(*(t.expand(n_members, *t.shape) for t in batch)), states, rewards


def learn_bandit(agent: Agent, steps=300):
    """(first losses, last losses, greedy-action agreement per member) after ``steps`` steps."""
    batch, states, rewards = bandit(agent.n_members)
    first = agent.learn(batch)[0]
    for step in range(1, steps):
        agent.after_step(step, [0.5] * agent.n_members)
        last = agent.learn(batch)[0]
    agent.online.eval()
    with torch.no_grad():
        q = agent.online(states.expand(agent.n_members, *states.shape))
    agree = (q.argmax(-1) == rewards.argmax(-1)).float().mean(-1).tolist()
    return first, last, agree


CASES = {
    "dueling": ("double_dqn", ['agent.network="dueling"']),
    "improved": ("improved_noisy_dqn", ["agent.alpha_min=0", "agent.alpha_decay_steps=100"]),
}


@pytest.mark.parametrize("seeds", [[0], [1, 2]], ids=["single", "stacked"])
@pytest.mark.parametrize("case", list(CASES))
def test_a_network_learns_the_bandit_single_and_stacked(case, seeds):
    agent, sets = CASES[case]
    cfg = bandit_config(agent, *sets)
    first, last, agree = learn_bandit(Agent(cfg, D, A, 10_000, seeds))
    for i in range(len(seeds)):
        assert last[i] < 0.2 * first[i], f"member {i}: loss {first[i]:.4f} -> {last[i]:.4f}"
        assert agree[i] >= 0.6, f"member {i} picks the best arm in {agree[i]:.0%} of states"


def test_a_registered_network_is_the_module_acting_and_evaluating():
    cfg = bandit_config("double_dqn", 'agent.network="dueling"')
    agent = Agent(cfg, D, A, 1000, [3])
    assert isinstance(agent.online.member(0), DuelingQNetwork)
    torch.manual_seed(3)
    own = make_network(cfg, D, A)
    obs = torch.rand(5, D)
    assert torch.allclose(torch.from_numpy(agent.q_values(obs.numpy())), own(obs), atol=1e-6)


def test_its_gradients_are_autograd_on_the_module_itself():
    """The stacked members' first losses and updates equal a plain autograd step of each seed's
    own module (the TD loss written out here from the targets' functions)."""
    cfg = bandit_config("double_dqn", 'agent.network="dueling"', "agent.grad_clip=0")
    batch, _, _ = bandit(2)
    ens = Agent(cfg, D, A, 1000, seeds=[3, 4])
    losses, _ = ens.learn(batch)
    for i, seed in enumerate((3, 4)):
        torch.manual_seed(seed)
        online = make_network(cfg, D, A)
        with torch.no_grad():
            y = double_q_target(
                batch.rewards[i],
                bootstrap_discount(batch.terminated[i], cfg.gamma),
                online(batch.next_observations[i]),
                online(batch.next_observations[i]),
            )
        loss = td_loss(online(batch.observations[i]), batch.actions[i], y)
        loss.backward()
        torch.optim.Adam(online.parameters(), lr=cfg.lr).step()
        assert losses[i] == pytest.approx(loss.item(), rel=1e-6)
        for name, value in ens.online.member_state_dict(i).items():
            want = online.state_dict()[name]
            assert torch.allclose(value, want, atol=1e-7), f"member {i}: {name} after one step"


def doubled(self, h):
    """The residual block's output doubled: an edit to its one definition."""
    out = torch.relu(self.noisy(h))
    return 2 * (h + out if self.residual else out)


def test_an_edited_residual_block_is_what_trains(monkeypatch):
    """Doubling ``NoisyResidualBlock``'s output changes the stacked network's Q-values as it
    changes the module's, and the edited network learns, single and stacked."""
    cfg = bandit_config("improved_noisy_dqn", *CASES["improved"][1])
    obs = np.random.default_rng(0).random((2, D), dtype=np.float32)
    before = Agent(cfg, D, A, 1000, [1, 2]).greedy(obs)
    q_before = Agent(cfg, D, A, 1000, [1]).q_values(obs)
    monkeypatch.setattr(NoisyResidualBlock, "forward", doubled)
    single = Agent(cfg, D, A, 1000, [1])
    torch.manual_seed(1)
    own = make_network(cfg, D, A)
    own.load_state_dict(single.online.member(0).state_dict())
    q = single.q_values(obs)
    assert not np.allclose(q, q_before), "the edit did not reach the agent's network"
    assert np.allclose(q, own(torch.from_numpy(obs)).detach().numpy(), atol=1e-5)
    stacked = Agent(cfg, D, A, 1000, [1, 2])
    assert stacked.greedy(obs).shape == before.shape
    for agent in (single, stacked):
        first, last, agree = learn_bandit(agent)
        assert all(b < 0.2 * a for a, b in zip(first, last, strict=True)), (first, last)
        assert min(agree) >= 0.6, agree
