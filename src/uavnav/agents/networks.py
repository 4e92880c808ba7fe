"""The three Q-networks (docs/agents.md, "Networks"): plain MLP, NoisyNet MLP and the Improved
residual network, each mapping observations ``[B, obs_dim]`` to Q-values ``[B, n_actions]``.

Their shared interface (:class:`QNetwork`): ``reset_noise(generator)`` and
``set_noise_scale(alpha)`` reach every NoisyLinear (no-ops without one); ``encode(obs)`` and
``from_features(features)`` are ``net(obs)`` in two steps, so a training step encodes a batch
once for every network that reads it (without an encoder, ``encode`` is the identity).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from uavnav.agents.noisy import NoisyLinear, noisy_layers


class QNetwork(nn.Module):
    """Base class: the noise interface over whatever NoisyLinear layers exist, in module order."""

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
        raise ValueError(f"hidden_sizes must be a non-empty list of sizes >= 1, got {hidden_sizes}")


def _relu_layers(layer: Callable[[int, int], nn.Module], sizes: Sequence[int]) -> list[nn.Module]:
    """``layer(sizes[k], sizes[k + 1])``, ``ReLU`` for each consecutive pair, in order."""
    return [m for i, o in zip(sizes, sizes[1:], strict=False) for m in (layer(i, o), nn.ReLU())]


class MLPQNetwork(QNetwork):
    """Standard / Double DQN: ``layer-ReLU`` per hidden size, then a ``layer`` head (2x128)."""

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
        self,
        obs_dim: int,
        n_actions: int,
        hidden_sizes: Sequence[int] = (128, 128),
        sigma0: float = 0.5,
    ) -> None:
        super().__init__(obs_dim, n_actions, hidden_sizes, lambda i, o: NoisyLinear(i, o, sigma0))


class NoisyResidualBlock(nn.Module):
    """``h + relu(noisy(h))``: the Improved network's residual NoisyLinear block (paper 3);
    ``residual=False`` gives ``relu(noisy(h))`` (the ablation without skip connections)."""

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
        self.features = nn.Sequential(
            *_relu_layers(nn.Linear, [obs_dim] + [hidden_size] * n_feature_layers)
        )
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
    (:mod:`uavnav.agents.encoders`)."""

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
