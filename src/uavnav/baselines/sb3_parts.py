"""The two subclasses of Stable-Baselines3 classes that :mod:`uavnav.baselines.sb3` needs, kept
apart so that the rest imports without SB3 installed."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from uavnav.agents.encoders import make_encoder


class EncoderExtractor(BaseFeaturesExtractor):
    """Our observation encoder (:func:`uavnav.agents.encoders.make_encoder`) as SB3's features
    extractor, so that the policy's layers read what our networks read."""

    def __init__(self, observation_space: spaces.Box, encoding: str = "local", grid_size: int = 15):
        encoder, width = make_encoder(encoding, grid_size, observation_space.shape[0])
        super().__init__(observation_space, features_dim=width)
        self.encoder = encoder

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.encoder(observations)


class StepCallback(BaseCallback):
    """Calls ``on_step(infos, env_steps)`` after every vector step of ``learn``; its False ends
    ``learn`` there."""

    def __init__(self, on_step: Callable[[list[dict[str, Any]], int], bool]) -> None:
        super().__init__()
        self.on_step_fn = on_step

    def _on_step(self) -> bool:
        return self.on_step_fn(self.locals["infos"], self.num_timesteps)
