"""The three Q-networks (docs/agents.md, "Networks"): plain MLP, NoisyNet MLP and the Improved
residual network.

All map a batch of observations ``[B, obs_dim]`` to Q-values ``[B, n_actions]`` and share one
small interface, so the training loop treats them alike:

- ``reset_noise(generator=None)``: resample every NoisyLinear (a no-op for the plain MLP);
- ``set_noise_scale(alpha)``: set ``alpha`` on every NoisyLinear (a no-op for the plain MLP);
- ``encode(obs)`` and ``from_features(features)``: ``net(obs)`` in two steps, so a training
  step can encode a batch once and feed every network that reads it (the encoders are
  parameter-free and row-wise; without one, ``encode`` is the identity).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from uavnav.agents.noisy import NoisyLinear, noisy_layers, reset_noise


class QNetwork(nn.Module):
    """Base class: the noise interface, implemented over whatever NoisyLinear layers exist."""

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """Resample the noise of every NoisyLinear layer, in module order."""
        reset_noise(self, generator)

    def set_noise_scale(self, alpha: float) -> None:
        """Set the noise scale ``alpha`` of every NoisyLinear layer (docs/agents.md,
        "Exploration")."""
        for layer in self.noisy_layers:
            layer.set_noise_scale(alpha)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The features the network's layers read; the identity without an encoder."""
        return obs

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        """``Q`` from :meth:`encode`'s features: ``net.from_features(net.encode(obs))`` is
        ``net(obs)``."""
        return self(features)

    @property
    def noisy_layers(self) -> list[NoisyLinear]:
        """The NoisyLinear layers in module order, found once (the hot path calls this)."""
        cached = self.__dict__.get("_noisy_layers")
        if cached is None:
            cached = self.__dict__["_noisy_layers"] = noisy_layers(self)
        return cached


def _check_sizes(obs_dim: int, n_actions: int, hidden_sizes: Sequence[int]) -> None:
    if obs_dim < 1 or n_actions < 1:
        raise ValueError(f"obs_dim and n_actions must be >= 1, got {obs_dim} and {n_actions}")
    if len(hidden_sizes) == 0 or any(h < 1 for h in hidden_sizes):
        raise ValueError(f"hidden_sizes must be a non-empty list of sizes >= 1, got {hidden_sizes}")


class MLPQNetwork(QNetwork):
    """Standard / Double DQN: ``Linear-ReLU`` per hidden size, then a linear head (2x128)."""

    def __init__(
        self, obs_dim: int, n_actions: int, hidden_sizes: Sequence[int] = (128, 128)
    ) -> None:
        super().__init__()
        _check_sizes(obs_dim, n_actions, hidden_sizes)
        layers: list[nn.Module] = []
        in_size = obs_dim
        for size in hidden_sizes:
            layers += [nn.Linear(in_size, size), nn.ReLU()]
            in_size = size
        layers.append(nn.Linear(in_size, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class NoisyQNetwork(QNetwork):
    """NoisyNet DQN: the MLP above with every layer, the head included, a NoisyLinear."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden_sizes: Sequence[int] = (128, 128),
        sigma0: float = 0.5,
    ) -> None:
        super().__init__()
        _check_sizes(obs_dim, n_actions, hidden_sizes)
        layers: list[nn.Module] = []
        in_size = obs_dim
        for size in hidden_sizes:
            layers += [NoisyLinear(in_size, size, sigma0), nn.ReLU()]
            in_size = size
        layers.append(NoisyLinear(in_size, n_actions, sigma0))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class NoisyResidualBlock(nn.Module):
    """``h + relu(noisy(h))``: the Improved network's residual NoisyLinear block (paper 3).

    ``residual=False`` gives the plain ``relu(noisy(h))`` (the ablation without skip connections).
    """

    def __init__(self, size: int, sigma0: float = 0.5, residual: bool = True) -> None:
        super().__init__()
        self.noisy = NoisyLinear(size, size, sigma0)
        self.residual = residual

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.noisy(h))
        return h + out if self.residual else out


class ImprovedNoisyQNetwork(QNetwork):
    """Improved Noisy DQN (paper Fig. 2; docs/agents.md, "Networks").

    A plain feature extractor (``n_feature_layers`` x ``Linear-ReLU`` of width ``hidden_size``),
    then ``n_residual_blocks`` blocks ``h = h + relu(noisy(h))``, then a value head that is
    linear by default (the paper's) or a NoisyLinear with ``noisy_head=True`` (the Improved
    agent's default: docs/decisions.md, "A noisy value head: `noisy_head = true`").
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden_size: int = 128,
        n_feature_layers: int = 2,
        n_residual_blocks: int = 2,
        sigma0: float = 0.5,
        noisy_head: bool = False,
        residual: bool = True,
    ) -> None:
        super().__init__()
        _check_sizes(obs_dim, n_actions, [hidden_size] * max(n_feature_layers, 1))
        if n_feature_layers < 1 or n_residual_blocks < 0:
            raise ValueError(
                f"n_feature_layers must be >= 1 and n_residual_blocks >= 0, "
                f"got {n_feature_layers} and {n_residual_blocks}"
            )
        layers: list[nn.Module] = []
        in_size = obs_dim
        for _ in range(n_feature_layers):
            layers += [nn.Linear(in_size, hidden_size), nn.ReLU()]
            in_size = hidden_size
        self.features = nn.Sequential(*layers)
        self.blocks = nn.Sequential(
            *(NoisyResidualBlock(hidden_size, sigma0, residual) for _ in range(n_residual_blocks))
        )
        self.head: nn.Module = (
            NoisyLinear(hidden_size, n_actions, sigma0)
            if noisy_head
            else nn.Linear(hidden_size, n_actions)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.blocks(self.features(obs)))


class EncodedQNetwork(QNetwork):
    """``body(encoder(obs))``: a Q-network reading the observation through an encoder
    (see :mod:`uavnav.agents.encoders`); the noise interface reaches the body's layers."""

    def __init__(self, encoder: nn.Module, body: QNetwork) -> None:
        super().__init__()
        self.encoder = encoder
        self.body = body

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The encoder's features of ``obs`` ``[..., obs_dim]`` (rows of any leading axes)."""
        features = self.encoder(obs.reshape(-1, obs.shape[-1]))  # a view for [B, obs_dim]
        return features.reshape(*obs.shape[:-1], features.shape[-1])

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return self.body(features)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.encode(obs))
