"""The ``local`` observation, defined once in NumPy, and the wrappers that emit it
(docs/environment.md, "Which observation to use").

The paper's vector gives each obstacle as two scalar coordinates; an MLP fed it must carve
walls out of smooth functions of them. The local features say the same thing about the UAV's
surroundings directly: ``[onehot(UAV cell, A*A, index x*A + y), the 5 x 5 window of obstacles
centred on the UAV (index (dx + 2) * 5 + (dy + 2), cells off the grid count as blocked),
sigma]``: ``A*A + 25`` values in ``{0, 1}``, then sigma, whatever the number of obstacles.

:func:`local_features` reads the paper observation (``n_obstacles`` given) or the grid
observation (``n_obstacles=None``) and gives the same features for the same state.
:class:`LocalObservation` and :class:`LocalVectorObservation` apply it to an env's
observations (the id ``uavnav/UAVNav-local-v0`` is the env wrapped so); the agents' ``local``
encoding (:mod:`uavnav.agents.encoders`) calls it on their replay batches.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorObservationWrapper
from gymnasium.vector.utils import batch_space

from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.env.vector import UAVNavVectorEnv

PATCH = 5  # side of the window around the UAV


def local_width(grid_size: int) -> int:
    """Length of the local features: ``A*A + 25 + 1``."""
    return grid_size**2 + PATCH**2 + 1


def local_space(grid_size: int) -> spaces.Box:
    """The observation space of the local features."""
    return spaces.Box(0.0, 1.0, shape=(local_width(grid_size),), dtype=np.float32)


@functools.cache
def _window_tables(grid_size: int) -> tuple[np.ndarray, ...]:
    """The lookup tables of :func:`obstacle_window` for an ``A x A`` grid.

    The window is held as the 25 low bits of an int32, bit ``(dx + 2) * 5 + (dy + 2)`` for the
    cell at offset ``(dx, dy)`` from the UAV. Per UAV cell: its window cells' flat indices
    (clipped onto the grid) and the bits of those off the grid. Per offset ``(ox - x, oy - y)``
    of an obstacle from the UAV, coded ``(dx + A-1) * (2A-1) + (dy + A-1)``: its bit (0 outside
    the window).
    """
    a, r = grid_size, PATCH // 2
    x, y = np.divmod(np.arange(a * a), a)
    dx, dy = np.divmod(np.arange(PATCH * PATCH), PATCH)
    wx = x[:, None] + dx[None, :] - r
    wy = y[:, None] + dy[None, :] - r
    off_grid = (wx < 0) | (wx >= a) | (wy < 0) | (wy >= a)
    at = np.clip(wx, 0, a - 1) * a + np.clip(wy, 0, a - 1)
    shifts = np.arange(PATCH * PATCH, dtype=np.int32)
    off_grid_bits = (off_grid.astype(np.int32) << shifts).sum(1, dtype=np.int32)
    side = 2 * a - 1
    ox, oy = np.divmod(np.arange(side * side), side)
    ox, oy = ox - (a - 1) + r, oy - (a - 1) + r
    inside = (ox >= 0) & (ox < PATCH) & (oy >= 0) & (oy < PATCH)
    obstacle_bit = np.where(inside, 1 << np.where(inside, ox * PATCH + oy, 0), 0).astype(np.int32)
    tables = (at, off_grid, shifts, off_grid_bits, obstacle_bit)
    for table in tables:
        table.flags.writeable = False
    return tables


def _cells(coords: np.ndarray, grid_size: int) -> np.ndarray:
    """Normalised coordinates ``c / (A-1)`` back to integer cells in ``0..A-1``, in the
    smallest integer type that holds :func:`obstacle_window`'s offset codes."""
    cells = np.rint(coords * (grid_size - 1))
    np.clip(cells, 0, grid_size - 1, out=cells)
    return cells.astype(np.int16 if (2 * grid_size - 1) ** 2 < 2**15 else np.int32)


def obstacle_window(
    obs: np.ndarray, grid_size: int, n_obstacles: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(the UAV's cell x*A + y [B], the 5 x 5 obstacle window around it [B, 25])`` of a 2-D
    batch of observations; the window 1 at obstacles and off the grid, 0 elsewhere."""
    a = grid_size
    at, off_grid, shifts, off_grid_bits, obstacle_bit = _window_tables(a)
    if n_obstacles is None:  # the grid observation: occupancy (A*A), x, y, sigma
        xy = _cells(obs[:, a * a : a * a + 2], a).astype(np.intp)
        cell = xy[:, 0] * a + xy[:, 1]
        window = np.take_along_axis(obs[:, : a * a], at[cell], axis=1)
        window[off_grid[cell]] = 1
        return cell, window
    # the paper observation [x, y, ox_1, oy_1, ..., sigma]: each obstacle's offset from the
    # UAV as one code, its window bit looked up, the bits or-ed with the off-grid ones
    side = 2 * a - 1
    cells = _cells(obs[:, : 2 + 2 * n_obstacles], a)
    code = cells[:, 0::2] * side + cells[:, 1::2]  # [B, 1 + I]: the UAV, then the obstacles
    offset = code[:, 1:] - (code[:, :1] - ((a - 1) * side + (a - 1)))
    cell = cells[:, 0].astype(np.intp) * a + cells[:, 1]
    bits = np.bitwise_or.reduce(obstacle_bit.take(offset), axis=1)
    bits |= off_grid_bits[cell]
    return cell, (bits[:, None] >> shifts) & 1


def check_length(length: int, grid_size: int, n_obstacles: int | None) -> None:
    """Stop with one line unless ``length`` is that of the observation described."""
    if n_obstacles is None:
        want, what = grid_size**2 + 3, f"the grid observation of a {grid_size} x {grid_size} grid"
    else:
        want, what = 2 + 2 * n_obstacles + 1, f"the paper observation with {n_obstacles} obstacles"
    if length != want:
        raise ValueError(f"obs: {what} has length {want}; got {length}")


def local_features(obs: np.ndarray, grid_size: int, n_obstacles: int | None) -> np.ndarray:
    """The local features of observations ``[..., n]`` as ``[..., A*A + 25 + 1]``, in
    ``obs``'s float dtype: the UAV's cell one-hot, the obstacle window around it, sigma.

    ``n_obstacles``: the number of obstacles of the paper observation (fixed and random), or
    ``None`` for the grid observation.
    """
    obs = np.asarray(obs)
    if not np.issubdtype(obs.dtype, np.floating):
        obs = obs.astype(np.float32)
    check_length(obs.shape[-1], grid_size, n_obstacles)
    lead = obs.shape[:-1]
    flat = obs.reshape(-1, obs.shape[-1])
    cell, window = obstacle_window(flat, grid_size, n_obstacles)
    a2 = grid_size**2
    out = np.zeros((flat.shape[0], local_width(grid_size)), dtype=obs.dtype)
    out[np.arange(flat.shape[0]), cell] = 1
    out[:, a2:-1] = window
    out[:, -1] = flat[:, -1]
    return out.reshape(*lead, out.shape[-1])


def _layout(env: Any) -> tuple[int, int | None]:
    """``(grid size, n_obstacles or None)`` of a UAVNav env or vector env, wrapped or not."""
    base = env.unwrapped
    config = getattr(base, "config", None)
    if config is None or not hasattr(base, "fixed_obstacles"):
        raise TypeError(f"env: the local observation needs a UAVNav env, got {type(base).__name__}")
    if config.obs_mode == "grid":
        return config.grid_size, None
    return config.grid_size, len(base.fixed_obstacles) + config.n_random


class LocalObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """A UAVNav env (paper or grid observation) that observes :func:`local_features`:
    ``Box(0, 1, (A*A + 26,), float32)``, 251 values on the default grid.

    ``LocalObservation(gym.make("uavnav/UAVNav-v0"))``, or ``gym.make("uavnav/UAVNav-local-v0")``.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.grid_size, self.n_obstacles = _layout(env)
        check_length(env.observation_space.shape[0], self.grid_size, self.n_obstacles)
        self.observation_space = local_space(self.grid_size)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return local_features(observation, self.grid_size, self.n_obstacles)


class LocalVectorObservation(VectorObservationWrapper):
    """:class:`LocalObservation` for the vector env: every sub-env's observation as its local
    features, ``Box(0, 1, (N, A*A + 26), float32)``."""

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        super().__init__(env)
        self.grid_size, self.n_obstacles = _layout(env)
        check_length(env.single_observation_space.shape[0], self.grid_size, self.n_obstacles)
        self.single_observation_space = local_space(self.grid_size)
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def observations(self, observations: np.ndarray) -> np.ndarray:
        return local_features(observations, self.grid_size, self.n_obstacles)


def make_local_env(**kwargs: Any) -> LocalObservation:
    """Entry point of ``uavnav/UAVNav-local-v0``: ``UAVNavEnv(**kwargs)`` observing the local
    features."""
    return LocalObservation(UAVNavEnv(**kwargs))


def make_local_vector_env(num_envs: int = 1, **kwargs: Any) -> LocalVectorObservation:
    """Vector entry point of ``uavnav/UAVNav-local-v0``: ``UAVNavVectorEnv(num_envs, **kwargs)``
    observing the local features."""
    return LocalVectorObservation(UAVNavVectorEnv(num_envs, **kwargs))


__all__ = [
    "PATCH",
    "LocalObservation",
    "LocalVectorObservation",
    "local_features",
    "local_space",
    "local_width",
    "obstacle_window",
]
