"""The four agents of docs/agents.md (Standard, Double, NoisyNet, Improved DQN) as one learner.

Networks (:mod:`.networks`, :mod:`.noisy`, :mod:`.encoders`) and their stacked form for ``S``
seeds (:mod:`.stacked`), pure targets, losses and target sync (:mod:`.targets`), schedules
(:mod:`.schedules`), the replay buffer (:mod:`.buffer`) and the learner (:mod:`.variants`).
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
from uavnav.agents.variants import Agent, make_network, register_network

__all__ = [
    "Agent",
    "EnsembleQNetwork",
    "ImprovedNoisyQNetwork",
    "MLPQNetwork",
    "NoisyLinear",
    "NoisyQNetwork",
    "NoisyResidualBlock",
    "QNetwork",
    "ReplayBuffer",
    "ReplayBufferSamples",
    "make_network",
    "register_network",
]
