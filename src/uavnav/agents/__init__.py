"""Building blocks of the four agents of docs/agents.md (Standard, Double, NoisyNet, Improved DQN).

The agents differ only in which of these parts they compose: network (:mod:`.networks`,
:mod:`.noisy`, :mod:`.encoders`), exploration schedule (:mod:`.schedules`), target and loss
(:mod:`.targets`), target sync (:mod:`.updates`); all share the replay buffer (:mod:`.buffer`),
one ``torch.optim.Adam`` (each seed's view of it: :mod:`.optim`) and one learner
(:mod:`.variants`), which trains ``S`` seeds at once through the networks' stacked form
(:mod:`.stacked`), every gradient from autograd.
"""

from uavnav.agents.buffer import ReplayBuffer, ReplayBufferSamples
from uavnav.agents.networks import (
    ImprovedNoisyQNetwork,
    MLPQNetwork,
    NoisyQNetwork,
    NoisyResidualBlock,
    QNetwork,
)
from uavnav.agents.noisy import NoisyLinear, noisy_layers, reset_noise, set_noise_scale, signed_sqrt
from uavnav.agents.schedules import (
    WarmupCosine,
    adaptive_alpha,
    constant,
    constant_scheduler,
    linear_epsilon,
    noise_reset_due,
    performance_gain,
    warmup_cosine,
    warmup_cosine_scheduler,
)
from uavnav.agents.stacked import EnsembleQNetwork
from uavnav.agents.targets import (
    SmoothedLoss,
    bootstrap_discount,
    double_q_target,
    q_learning_target,
    q_value_at,
    td_loss,
)
from uavnav.agents.updates import hard_update, soft_update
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
    "SmoothedLoss",
    "WarmupCosine",
    "adaptive_alpha",
    "bootstrap_discount",
    "constant",
    "constant_scheduler",
    "double_q_target",
    "hard_update",
    "linear_epsilon",
    "make_agent",
    "make_network",
    "noise_reset_due",
    "noisy_layers",
    "performance_gain",
    "q_learning_target",
    "q_value_at",
    "register_network",
    "reset_noise",
    "set_noise_scale",
    "signed_sqrt",
    "soft_update",
    "td_loss",
    "warmup_cosine",
    "warmup_cosine_scheduler",
]
