"""How a Q-network reads the observation (``agent.encoding``; the buffer keeps the env's vector).
Imports ``env/`` only.

``raw``: the paper vector as it is; ``onehot``: the UAV's x and y one-hot, the obstacles as an
A x A occupancy image, and sigma; ``local``: the env's local features
(:func:`uavnav.env.encodings.local_features`, as ``uavnav/UAVNav-local-v0`` observes);
``raw_window``: the raw vector, then the 5 x 5 obstacle window around the UAV. The last two call
the env's NumPy definition (parameter-free, no gradient flows into an observation).
"""

from __future__ import annotations

import torch
from torch import nn

from uavnav.env.encodings import PATCH, check_length, local_features, local_width, obstacle_window

ENCODINGS = ("raw", "onehot", "local", "raw_window")


class OneHotCoordinates(nn.Module):
    """Paper vector -> ``[onehot(x), onehot(y), occupancy(A*A, index x*A+y), sigma]``."""

    def __init__(self, grid_size: int, n_obstacles: int) -> None:
        super().__init__()
        self.grid_size, self.n_obstacles = grid_size, n_obstacles

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        a = self.grid_size
        cells = torch.round(obs[:, : 2 + 2 * self.n_obstacles] * (a - 1)).long().clamp_(0, a - 1)
        batch = obs.shape[0]
        position = torch.zeros(batch, 2 * a, dtype=obs.dtype, device=obs.device)
        position.scatter_(1, torch.stack((cells[:, 0], a + cells[:, 1]), dim=1), 1.0)
        occupancy = torch.zeros(batch, a * a, dtype=obs.dtype, device=obs.device)
        occupancy.scatter_(1, cells[:, 2::2] * a + cells[:, 3::2], 1.0)
        return torch.cat((position, occupancy, obs[:, -1:]), dim=1)


class LocalView(nn.Module):
    """Paper observation (or, with ``n_obstacles=None``, the grid observation) -> the env's
    local features."""

    def __init__(self, grid_size: int, n_obstacles: int | None) -> None:
        super().__init__()
        self.grid_size, self.n_obstacles = grid_size, n_obstacles

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        features = local_features(obs.detach().cpu().numpy(), self.grid_size, self.n_obstacles)
        return torch.from_numpy(features).to(obs.device)


class RawWithWindow(LocalView):
    """Paper vector -> ``[the paper vector, 5x5 obstacle window around the UAV]``."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        batch = obs.detach().cpu().numpy()
        check_length(batch.shape[-1], self.grid_size, self.n_obstacles)
        window = obstacle_window(batch, self.grid_size, self.n_obstacles)[1]
        window = torch.from_numpy(window.astype(batch.dtype)).to(obs.device)
        return torch.cat((obs, window), dim=1)


def make_encoder(encoding: str, grid_size: int, obs_dim: int) -> tuple[nn.Module, int]:
    """``(encoder, its output width)`` for an observation of length ``obs_dim``: the paper's
    vector, or for ``local`` also the grid observation (length ``A*A + 3``)."""
    if encoding == "raw":
        return nn.Identity(), obs_dim
    if encoding == "local" and obs_dim == grid_size**2 + 3:
        return LocalView(grid_size, None), local_width(grid_size)
    if encoding not in ENCODINGS:
        raise ValueError(f"agent.encoding: must be one of {', '.join(ENCODINGS)}; got {encoding!r}")
    n_obstacles = (obs_dim - 3) // 2
    if 2 + 2 * n_obstacles + 1 != obs_dim:
        raise ValueError(
            f"agent.encoding: {encoding} needs the paper observation (env.obs_mode = paper); "
            f"an observation of length {obs_dim} is not one"
        )
    a = grid_size
    kind, width = {
        "onehot": (OneHotCoordinates, 2 * a + a * a + 1),
        "local": (LocalView, local_width(a)),
        "raw_window": (RawWithWindow, obs_dim + PATCH**2),
    }[encoding]
    return kind(grid_size, n_obstacles), width
