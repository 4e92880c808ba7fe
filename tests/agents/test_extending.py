"""docs/extending.md's example: a network variant added in one place trains single-seed and
stacked through its own module, each equal to the autograd reference."""

from __future__ import annotations

import csv

import pytest
import torch
from torch import nn

from uavnav.agents import QNetwork, ReplayBufferSamples, register_network
from uavnav.agents.targets import bootstrap_discount, double_q_target, td_loss
from uavnav.agents.variants import NETWORKS, Agent, EnsembleAgent, make_network
from uavnav.config import NETWORK_NAMES, build
from uavnav.training.loop import train_run, train_seeds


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


def _register():
    register_network("dueling", lambda cfg, d, a: DuelingQNetwork(d, a, cfg.hidden))


def _config(*sets):
    _register()
    return build(
        {},
        [
            'agent.network="dueling"',
            "agent.hidden=32",
            "train.episodes=6",
            "train.eval_every=3",
            "train.eval_maps=3",
            "agent.warmup_steps=10",
            *sets,
        ],
        agent="double_dqn",
    )


def teardown_module():
    NETWORKS.pop("dueling", None)
    if "dueling" in NETWORK_NAMES:
        NETWORK_NAMES.remove("dueling")


def test_a_registered_network_is_the_one_every_path_trains(tmp_path):
    cfg = _config()
    agent = Agent(cfg.agent, 57, 5, cfg.total_steps, seed=0)
    assert isinstance(agent.online.body, DuelingQNetwork)  # behind the local encoder
    assert agent.core.hand is None  # not an affine chain: the module trains through autograd
    train_run(cfg, tmp_path / "single", progress=False, tensorboard=False)
    train_seeds(cfg, [0, 1], [tmp_path / "s0", tmp_path / "s1"], progress=False, tensorboard=False)

    def rows(path):
        with open(path) as fh:
            return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]

    # member 0 is the single-seed run, to float rounding: batched products of other member
    # counts may add in another order (the shipped networks' are tested bit for bit)
    assert rows(tmp_path / "single" / "evaluations.csv") == rows(
        tmp_path / "s0" / "evaluations.csv"
    )
    single, stacked = (
        rows(tmp_path / "single" / "metrics.csv"),
        rows(tmp_path / "s0" / "metrics.csv"),
    )
    assert len(single) == len(stacked) == 6
    for a, b in zip(single, stacked, strict=True):
        for key in a:
            if key in ("loss", "smoothed_loss"):
                assert float(a[key]) == pytest.approx(float(b[key]), rel=1e-5, nan_ok=True)
            else:
                assert a[key] == b[key], key


def test_its_gradients_equal_autograd_on_the_module_itself():
    cfg = _config().agent
    torch.manual_seed(0)
    ens = EnsembleAgent(cfg, 57, 5, 1000, seeds=[3, 4])
    g = torch.Generator().manual_seed(1)
    obs = torch.rand(2, 16, 57, generator=g)
    batch = ReplayBufferSamples(
        obs,
        torch.randint(0, 5, (2, 16), generator=g),
        torch.rand(2, 16),
        obs.flip(1),
        torch.zeros(2, 16),
    )
    ens._gradients(batch, 1.0)
    for i, seed in enumerate((3, 4)):
        torch.manual_seed(seed)
        online, target = make_network(cfg, 57, 5), make_network(cfg, 57, 5)
        target.load_state_dict(online.state_dict())
        with torch.no_grad():
            y = double_q_target(
                batch.rewards[i],
                bootstrap_discount(batch.terminated[i], cfg.gamma),
                target(batch.next_observations[i]),
                online(batch.next_observations[i]),
            )
        td_loss(online(batch.observations[i]), batch.actions[i], y).backward()
        for (name, p), stacked in zip(
            online.named_parameters(), ens.online.module.parameters(), strict=True
        ):
            assert torch.allclose(stacked.grad[i], p.grad, rtol=1e-5, atol=1e-7), name
