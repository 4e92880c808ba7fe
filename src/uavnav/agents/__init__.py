"""Building blocks of the four agents of docs/agents.md (Standard, Double, NoisyNet, Improved DQN).

The agents differ only in which parts they compose: network (:mod:`.networks`, :mod:`.noisy`,
:mod:`.encoders`), exploration (:mod:`.schedules`), target and loss (:mod:`.targets`), target
sync (:mod:`.updates`); all share the replay buffer (:mod:`.buffer`), one ``torch.optim.Adam``
(:mod:`.optim`: each seed's view of it) and one learner (:mod:`.variants`), which trains ``S``
seeds at once through the networks' stacked form (:mod:`.stacked`), every gradient from autograd.

May import ``env/`` and ``config`` only.
"""

from uavnav.agents.buffer import ReplayBuffer, ReplayBufferSamples
from uavnav.agents.networks import (
    ImprovedNoisyQNetwork,
    MLPQNetwork,
    NoisyQNetwork,
    NoisyResidualBlock,
    QNetwork,
)
from uavnav.agents.noisy import NoisyLinear
from uavnav.agents.stacked import EnsembleQNetwork
from uavnav.agents.variants import Agent, EnsembleAgent, make_agent, make_network, register_network

__all__ = [
    "Agent",
    "EnsembleAgent",
    "EnsembleQNetwork",
    "ImprovedNoisyQNetwork",
    "MLPQNetwork",
    "NoisyLinear",
    "NoisyQNetwork",
    "NoisyResidualBlock",
    "QNetwork",
    "ReplayBuffer",
    "ReplayBufferSamples",
    "make_agent",
    "make_network",
    "register_network",
]
