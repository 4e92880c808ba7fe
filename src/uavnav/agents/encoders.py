"""How a Q-network reads the paper's state vector (an agent setting the paper leaves open).

The paper's observation is ``[x, y, ox_1, oy_1, ..., ox_I, oy_I, sigma]`` with coordinates
divided by ``A-1``. Fed raw, an MLP must carve walls out of smooth functions of two scalars.
The encoders below re-express exactly the same information, inside the network (the env,
the replay buffer and any other library still see the paper's vector):

- ``raw``: the vector as it is;
- ``onehot``: the UAV's x and y each one-hot over the A values, the obstacle coordinates as an
  A x A occupancy image, and sigma (``2A + A^2 + 1`` inputs).
"""

from __future__ import annotations

import torch
from torch import nn

ENCODINGS = ("raw", "onehot")


class OneHotCoordinates(nn.Module):
    """Paper vector -> ``[onehot(x), onehot(y), occupancy(A*A, index x*A+y), sigma]``."""

    def __init__(self, grid_size: int, n_obstacles: int) -> None:
        super().__init__()
        self.grid_size = grid_size
        self.n_obstacles = n_obstacles

    @property
    def out_features(self) -> int:
        a = self.grid_size
        return 2 * a + a * a + 1

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        a = self.grid_size
        cells = torch.round(obs[:, : 2 + 2 * self.n_obstacles] * (a - 1)).long().clamp_(0, a - 1)
        batch = obs.shape[0]
        position = torch.zeros(batch, 2 * a, dtype=obs.dtype, device=obs.device)
        position.scatter_(1, torch.stack((cells[:, 0], a + cells[:, 1]), dim=1), 1.0)
        occupancy = torch.zeros(batch, a * a, dtype=obs.dtype, device=obs.device)
        flat = cells[:, 2::2] * a + cells[:, 3::2]
        occupancy.scatter_(1, flat, 1.0)
        return torch.cat((position, occupancy, obs[:, -1:]), dim=1)


def make_encoder(encoding: str, grid_size: int, obs_dim: int) -> tuple[nn.Module, int]:
    """``(encoder, its output width)`` for a paper observation of length ``obs_dim``."""
    if encoding == "raw":
        return nn.Identity(), obs_dim
    if encoding == "onehot":
        n_obstacles = (obs_dim - 3) // 2
        if 2 + 2 * n_obstacles + 1 != obs_dim:
            raise ValueError(
                f"agent.encoding: onehot needs the paper observation (env.obs_mode = paper); "
                f"an observation of length {obs_dim} is not one"
            )
        enc = OneHotCoordinates(grid_size, n_obstacles)
        return enc, enc.out_features
    raise ValueError(f"agent.encoding: must be one of {', '.join(ENCODINGS)}; got {encoding!r}")
