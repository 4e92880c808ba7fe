"""The three Q-networks (docs/agents.md, "Networks"): plain MLP, NoisyNet MLP and the Improved
residual network, each ``[B, obs_dim] -> [B, n_actions]``. Imports :mod:`.noisy` only.

:class:`QNetwork` is their interface: ``reset_noise``/``set_noise_scale`` reach every
NoisyLinear, and ``encode`` + ``from_features`` are ``net(obs)`` in two steps, so a training
step encodes a batch once for every network reading it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from uavnav.agents.noisy import NoisyLinear, noisy_layers


class QNetwork(nn.Module):
    """Base class: the noise interface over its NoisyLinear layers, and an identity encoder."""

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        for layer in noisy_layers(self):
            layer.reset_noise(generator)

    def set_noise_scale(self, alpha: float) -> None:
        for layer in noisy_layers(self):
            layer.set_noise_scale(alpha)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return self(features)


def _check_sizes(obs_dim: int, n_actions: int, hidden_sizes: Sequence[int]) -> None:
    if obs_dim < 1 or n_actions < 1:
        raise ValueError(f"obs_dim and n_actions must be >= 1, got {obs_dim} and {n_actions}")
    if len(hidden_sizes) == 0 or any(h < 1 for h in hidden_sizes):
        raise ValueError(f"hidden_sizes must be non-empty sizes >= 1, got {hidden_sizes}")


def _relu_layers(layer: Callable[[int, int], nn.Module], sizes: Sequence[int]) -> list[nn.Module]:
    """``layer(sizes[k], sizes[k + 1])``, ``ReLU`` for each consecutive pair."""
    return [m for i, o in zip(sizes, sizes[1:], strict=False) for m in (layer(i, o), nn.ReLU())]


class MLPQNetwork(QNetwork):
    """Standard / Double DQN: ``layer-ReLU`` per hidden size, then a ``layer`` head."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden_sizes: Sequence[int] = (128, 128),
        layer: Callable[[int, int], nn.Module] = nn.Linear,
    ) -> None:
        super().__init__()
        _check_sizes(obs_dim, n_actions, hidden_sizes)
        sizes = [obs_dim, *hidden_sizes]
        self.net = nn.Sequential(*_relu_layers(layer, sizes), layer(sizes[-1], n_actions))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class NoisyQNetwork(MLPQNetwork):
    """NoisyNet DQN: the MLP with every layer, the head included, a NoisyLinear."""

    def __init__(
        self, obs_dim: int, n_actions: int, hidden_sizes: Sequence[int] = (128, 128), sigma0=0.5
    ) -> None:
        super().__init__(obs_dim, n_actions, hidden_sizes, lambda i, o: NoisyLinear(i, o, sigma0))


class NoisyResidualBlock(nn.Module):
    """``h + relu(noisy(h))`` (paper 3); ``residual=False``: ``relu(noisy(h))`` (the ablation)."""

    def __init__(self, size: int, sigma0: float = 0.5, residual: bool = True) -> None:
        super().__init__()
        self.noisy = NoisyLinear(size, size, sigma0)
        self.residual = residual

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.noisy(h))
        return h + out if self.residual else out


class ImprovedNoisyQNetwork(QNetwork):
    """Improved Noisy DQN (paper Fig. 2): ``n_feature_layers`` x ``Linear-ReLU``, then
    ``n_residual_blocks`` residual NoisyLinear blocks, then a linear head (a NoisyLinear with
    ``noisy_head``: docs/decisions.md)."""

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
        _check_sizes(obs_dim, n_actions, [hidden_size])
        if n_feature_layers < 1 or n_residual_blocks < 0:
            raise ValueError(
                f"n_feature_layers must be >= 1 and n_residual_blocks >= 0, "
                f"got {n_feature_layers} and {n_residual_blocks}"
            )
        sizes = [obs_dim] + [hidden_size] * n_feature_layers
        self.features = nn.Sequential(*_relu_layers(nn.Linear, sizes))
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
    """``body(encoder(obs))``: a Q-network reading the observation through an encoder."""

    def __init__(self, encoder: nn.Module, body: QNetwork) -> None:
        super().__init__()
        self.encoder = encoder
        self.body = body

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The encoder's features of ``obs`` ``[..., obs_dim]`` (rows of any leading axes)."""
        features = self.encoder(obs.reshape(-1, obs.shape[-1]))
        return features.reshape(*obs.shape[:-1], features.shape[-1])

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return self.body(features)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.encode(obs))
