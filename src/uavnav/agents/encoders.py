"""How a Q-network reads the paper's state vector (an agent setting the paper leaves open).

The paper's observation is ``[x, y, ox_1, oy_1, ..., ox_I, oy_I, sigma]`` with coordinates
divided by ``A-1``. Fed raw, an MLP must carve walls out of smooth functions of two scalars.
The encoders below re-express exactly the same information, inside the network (the env,
the replay buffer and any other library still see the paper's vector):

- ``raw``: the vector as it is;
- ``onehot``: the UAV's x and y each one-hot over the A values, the obstacle coordinates as an
  A x A occupancy image, and sigma (``2A + A^2 + 1`` inputs);
- ``local``: the UAV's cell one-hot over the A^2 cells, the obstacles in the 5 x 5 window
  centred on the UAV (cells off the grid count as blocked), and sigma (``A^2 + 25 + 1``
  inputs): what is beside the UAV, read off the same coordinates;
- ``raw_window``: the vector as it is followed by that 5 x 5 window (``obs_dim + 25`` inputs):
  the coordinates stay scalars, so what the network learns about one cell carries over to its
  neighbours, and the window says where the walls are.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn

ENCODINGS = ("raw", "onehot", "local", "raw_window")
PATCH = 5  # side of the local window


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


class LocalView(nn.Module):
    """Paper vector -> ``[onehot(cell, A*A), 5x5 obstacle window around the UAV, sigma]``."""

    def __init__(self, grid_size: int, n_obstacles: int | None, patch: int = PATCH) -> None:
        """``n_obstacles=None`` reads the grid observation (``obs_mode="grid"``) instead."""
        super().__init__()
        self.grid_size = grid_size
        self.n_obstacles = n_obstacles
        self.patch = patch
        r = patch // 2
        dx, dy = torch.meshgrid(torch.arange(-r, r + 1), torch.arange(-r, r + 1), indexing="ij")
        self.register_buffer("dx", dx.reshape(-1), persistent=False)
        self.register_buffer("dy", dy.reshape(-1), persistent=False)
        # the NumPy path. The grid observation: the window's cells as offsets into the padded
        # grid, flattened. The paper observation: the window as the bits of an int32 (so up to
        # 5 x 5; a larger window takes the torch ops), per UAV cell its off-grid cells, and per
        # offset (ox - x, oy - y), coded (dx + A-1) * (2A-1) + (dy + A-1), the bit of an
        # obstacle there (0 outside the window)
        self._window_offsets = (dx * (grid_size + 2 * r) + dy).reshape(-1).numpy()
        self._numpy_path = n_obstacles is None or patch * patch <= 31
        if n_obstacles is not None and self._numpy_path:
            cx, cy = np.divmod(np.arange(grid_size**2), grid_size)
            wx = cx[:, None] + dx.reshape(1, -1).numpy()
            wy = cy[:, None] + dy.reshape(1, -1).numpy()
            off_grid = (wx < 0) | (wx >= grid_size) | (wy < 0) | (wy >= grid_size)
            side = 2 * grid_size - 1
            self._code_dtype = np.int16 if side * side < 2**15 else np.int32
            self._bit_shifts = np.arange(patch * patch, dtype=np.int32)
            self._off_grid_bits = (off_grid.astype(np.int32) << self._bit_shifts).sum(1)
            ox, oy = np.divmod(np.arange(side * side), side)
            ox, oy = ox - (grid_size - 1) + r, oy - (grid_size - 1) + r
            inside = (ox >= 0) & (ox < patch) & (oy >= 0) & (oy < patch)
            at = np.where(inside, ox * patch + oy, 0).astype(np.int32)
            self._obstacle_bit = np.where(inside, 1 << at, 0).astype(np.int32)

    @property
    def out_features(self) -> int:
        return self.grid_size**2 + self.patch**2 + 1

    def window(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(UAV cell index x*A+y, the 5x5 obstacle window around it)`` of a batch."""
        a, r = self.grid_size, self.patch // 2
        batch = obs.shape[0]
        side = a + 2 * r
        # occupancy on a grid padded by r blocked cells on every side
        padded = torch.ones(batch, side, side, dtype=obs.dtype, device=obs.device)
        if self.n_obstacles is None:  # the grid observation: occupancy, x, y, sigma
            xy = torch.round(obs[:, a * a : a * a + 2] * (a - 1)).long().clamp_(0, a - 1)
            x, y = xy[:, 0], xy[:, 1]
            padded[:, r : r + a, r : r + a] = obs[:, : a * a].reshape(batch, a, a)
        else:
            n = 2 + 2 * self.n_obstacles
            cells = torch.round(obs[:, :n] * (a - 1)).long().clamp_(0, a - 1)
            x, y = cells[:, 0], cells[:, 1]
            padded[:, r : r + a, r : r + a] = 0.0
            ox, oy = cells[:, 2::2] + r, cells[:, 3::2] + r
            padded.view(batch, -1).scatter_(1, ox * side + oy, 1.0)
        wx = (x + r).unsqueeze(1) + self.dx
        wy = (y + r).unsqueeze(1) + self.dy
        return x * a + y, padded.view(batch, -1).gather(1, wx * side + wy)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.device.type == "cpu" and not obs.requires_grad and self._numpy_path:
            # the same features from a few NumPy ops, where per-op dispatch is most of the
            # cost (bench/README.md); checked against the torch ops when built
            return torch.from_numpy(self.features_numpy(obs.numpy()))
        return self.features_torch(obs)

    def features_torch(self, obs: torch.Tensor) -> torch.Tensor:
        """The features by torch ops: the definition (:meth:`features_numpy` is its fast path)."""
        cell, window = self.window(obs)
        position = torch.zeros(obs.shape[0], self.grid_size**2, dtype=obs.dtype, device=obs.device)
        position.scatter_(1, cell.unsqueeze(1), 1.0)
        return torch.cat((position, window, obs[:, -1:]), dim=1)

    def check_numpy_path(self) -> None:
        """Stop with one line unless :meth:`features_numpy` equals :meth:`features_torch` on a
        probe batch of observations (every cell, obstacles around it, the grid's edges)."""
        if not self._numpy_path:
            return
        a = self.grid_size
        cells = torch.arange(a * a)
        x, y = cells // a, cells % a
        sigma = (cells % 10).float() / 10
        if self.n_obstacles is None:  # the grid observation: occupancy, x, y, sigma
            occupancy = ((cells.view(-1, 1) * 7 + torch.arange(a * a)) % 5 == 0).float()
            obs = torch.cat((occupancy, torch.stack((x, y), 1) / (a - 1), sigma[:, None]), 1)
        else:
            k = torch.arange(self.n_obstacles)
            ox = (x.view(-1, 1) + k % 5 - 2).clamp(0, a - 1)
            oy = (y.view(-1, 1) + k // 5 - 2).clamp(0, a - 1)
            coords = torch.stack((ox, oy), 2).reshape(a * a, -1)
            obs = torch.cat((torch.stack((x, y), 1), coords), 1) / (a - 1)
            obs = torch.cat((obs, sigma[:, None]), 1)
        if not torch.equal(
            torch.from_numpy(self.features_numpy(obs.numpy())), self.features_torch(obs)
        ):
            raise ValueError(
                f"agent.encoding: {type(self).__name__}'s NumPy features disagree with its torch "
                "definition (features_numpy against features_torch)"
            )

    def features_numpy(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`forward` of a NumPy batch, value for value (0/1 indicators and a copy of
        sigma: no arithmetic that could round differently); for the paper observation, windows
        up to 5 x 5."""
        if not self._numpy_path:
            raise ValueError(
                f"LocalView.features_numpy: a {self.patch} x {self.patch} window of the paper "
                "observation takes the torch ops (forward)"
            )
        a, r, p = self.grid_size, self.patch // 2, self.patch
        batch = obs.shape[0]
        rows = np.arange(batch)
        if self.n_obstacles is None:  # the grid observation: occupancy, x, y, sigma
            side = a + 2 * r
            padded = np.ones((batch, side, side), dtype=obs.dtype)
            xy = np.clip(np.rint(obs[:, a * a : a * a + 2] * (a - 1)).astype(np.int64), 0, a - 1)
            x, y = xy[:, 0], xy[:, 1]
            padded[:, r : r + a, r : r + a] = obs[:, : a * a].reshape(batch, a, a)
            cell = x * a + y
            window_at = (x + r)[:, None] * side + (y + r)[:, None] + self._window_offsets
            window = padded.reshape(batch, -1)[rows[:, None], window_at]
        else:
            # each obstacle's offset from the UAV as one code, its window bit looked up, the
            # bits or-ed with the UAV cell's off-grid bits, then unpacked into the 25 columns
            n = 2 + 2 * self.n_obstacles
            side = 2 * a - 1
            cells = np.rint(obs[:, :n] * (a - 1))
            np.clip(cells, 0, a - 1, out=cells)
            cells = cells.astype(self._code_dtype)
            code = cells[:, 0::2] * side + cells[:, 1::2]  # [B, 1 + I]: the UAV, the obstacles
            offset = code[:, 1:] - (code[:, :1] - ((a - 1) * side + (a - 1)))
            cell = cells[:, 0].astype(np.intp) * a + cells[:, 1]
            bits = np.bitwise_or.reduce(self._obstacle_bit.take(offset), axis=1)
            bits |= self._off_grid_bits[cell]
            window = (bits[:, None] >> self._bit_shifts) & 1
        out = np.zeros((batch, self.out_features), dtype=obs.dtype)
        out[rows, cell] = 1.0
        out[:, a * a : a * a + p * p] = window
        out[:, -1] = obs[:, -1]
        return out


class RawWithWindow(LocalView):
    """Paper vector -> ``[the paper vector, 5x5 obstacle window around the UAV]``."""

    @property
    def out_features(self) -> int:
        return 2 + 2 * self.n_obstacles + 1 + self.patch**2

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.cat((obs, self.window(obs)[1]), dim=1)


@functools.cache
def _check_numpy_path(grid_size: int, n_obstacles: int | None) -> None:
    """:meth:`LocalView.check_numpy_path`, once per process and layout."""
    LocalView(grid_size, n_obstacles).check_numpy_path()


def make_encoder(encoding: str, grid_size: int, obs_dim: int) -> tuple[nn.Module, int]:
    """``(encoder, its output width)`` for an observation of length ``obs_dim``: the paper's
    vector, or for ``local`` also the grid observation (length ``A*A + 3``)."""
    if encoding == "raw":
        return nn.Identity(), obs_dim
    if encoding == "local" and obs_dim == grid_size**2 + 3:
        # the grid observation [occupancy (A*A), x, y, sigma]: the same view, read off the grid
        enc = LocalView(grid_size, None)
        _check_numpy_path(grid_size, None)
        return enc, enc.out_features
    if encoding in ("onehot", "local", "raw_window"):
        n_obstacles = (obs_dim - 3) // 2
        if 2 + 2 * n_obstacles + 1 != obs_dim:
            raise ValueError(
                f"agent.encoding: {encoding} needs the paper observation (env.obs_mode = paper); "
                f"an observation of length {obs_dim} is not one"
            )
        kind = {"onehot": OneHotCoordinates, "local": LocalView, "raw_window": RawWithWindow}[
            encoding
        ]
        enc = kind(grid_size, n_obstacles)
        if type(enc) is LocalView:
            _check_numpy_path(grid_size, n_obstacles)
        return enc, enc.out_features
    raise ValueError(f"agent.encoding: must be one of {', '.join(ENCODINGS)}; got {encoding!r}")
