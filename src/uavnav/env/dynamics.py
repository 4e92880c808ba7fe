"""The deterministic MDP of one map as tables over (cell, action), SPEC 2.3-2.7.

Given the occupancy of a map, every outcome of every action in every cell is fixed: the next
cell, Delta, off-grid, collision, goal, the seven reward terms and the reward. Tabulating
them once per map (at reset) makes the env's step a lookup and gives the oracle exactly the
env's own reward. All functions accept a leading batch of maps.

Cells are flat indices ``c = x * A + y``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.env.config import EnvConfig
from uavnav.env.grid import MOVES, N_ACTIONS
from uavnav.env.reward import manhattan_to_goal, reward_terms, step_reward
from uavnav.env.signal import near_obstacle_sums, path_loss


@dataclass(frozen=True)
class Moves:
    """Map-independent part of the transition: where each action leads on the bare grid."""

    x: np.ndarray
    """``[C]`` x of each cell."""
    y: np.ndarray
    """``[C]`` y of each cell."""
    next_cell: np.ndarray
    """``[C, 5]`` cell after the action (the same cell when the move leaves the grid)."""
    off_grid: np.ndarray
    """``[C, 5]`` the move would leave the grid (C3), so the UAV stays."""
    moved: np.ndarray
    """``[C, 5]`` Delta = ||p_n - p_{n-1}||^2: 1.0 if the cell changed, else 0.0."""


def grid_moves(grid_size: int) -> Moves:
    a = grid_size
    cells = np.arange(a * a)
    x, y = cells // a, cells % a
    nx = x[:, None] + MOVES[None, :, 0]
    ny = y[:, None] + MOVES[None, :, 1]
    off = (nx < 0) | (nx >= a) | (ny < 0) | (ny >= a)
    nx = np.where(off, x[:, None], nx)
    ny = np.where(off, y[:, None], ny)
    next_cell = nx * a + ny
    moved = (next_cell != cells[:, None]).astype(np.float64)
    return Moves(x=x, y=y, next_cell=next_cell, off_grid=off, moved=moved)


@dataclass(frozen=True)
class MapTables:
    """Everything the env needs about one map (or a batch of maps, leading dims ``...``)."""

    occupancy: np.ndarray
    """``[..., A, A]`` bool, fixed and random obstacles."""
    signal: np.ndarray
    """``[..., C]`` sigma at every cell."""
    hinge: np.ndarray
    """``[..., C]`` phi6 at every cell."""
    collision: np.ndarray
    """``[..., C, 5]`` the action enters an obstacle."""
    goal: np.ndarray
    """``[..., C, 5]`` the action reaches the goal."""
    terms: np.ndarray
    """``[..., C, 5, 7]`` phi1..phi7 of the step."""
    reward: np.ndarray
    """``[..., C, 5]`` R_n of the step (Eq. 2 with r_goal, r_collision and the shaping)."""

    @property
    def terminated(self) -> np.ndarray:
        return self.goal | self.collision


class MapTabulator:
    """:func:`map_tables` for one config and move set, with the map-independent parts (the
    next cells, phi1..phi5, the shaping's distances, the obstacle-free signal) computed once.

    A reset then only adds what the obstacles decide: collisions, phi6, phi7 and the reward,
    through the same functions, so the tables are :func:`map_tables`' to the last bit.
    """

    def __init__(self, config: EnvConfig, moves: Moves | None = None) -> None:
        a = config.grid_size
        self.config = config
        self.moves = moves = moves if moves is not None else grid_moves(a)
        nxt = moves.next_cell
        self._goal_at_next = nxt == config.goal[0] * a + config.goal[1]
        nx, ny = moves.x[nxt], moves.y[nxt]
        # phi6 and phi7 are the map's: placeholders here, filled in per map
        self._terms = reward_terms(nx, ny, moves.moved, 0.0, 0.0, config)
        self._d_prev = manhattan_to_goal(moves.x, moves.y, config)[:, None]
        self._d_new = manhattan_to_goal(nx, ny, config)
        self._path_loss = path_loss(a, config.base_station, config.beta)

    def __call__(self, occ: np.ndarray) -> MapTables:
        """Tabulate the MDP of the map(s) ``occ`` (``[..., A, A]`` bool)."""
        config, nxt = self.config, self.moves.next_cell
        a = config.grid_size
        occ = np.asarray(occ, dtype=bool)
        batch = occ.shape[:-2]
        count, hinge = near_obstacle_sums(occ, config.d_min)
        signal = self._path_loss * np.power(config.kappa, count)
        signal = signal.reshape(*batch, a * a)
        hinge = hinge.reshape(*batch, a * a)
        occ_flat = occ.reshape(*batch, a * a)

        collision = occ_flat[..., nxt]
        goal = self._goal_at_next & ~collision
        terms = np.broadcast_to(self._terms, (*batch, *self._terms.shape)).copy()
        terms[..., 5] = hinge[..., nxt]
        terms[..., 6] = signal[..., nxt] - config.sigma_min  # reward_terms' phi6, phi7
        reward = step_reward(terms, goal, collision, self._d_prev, self._d_new, config)
        return MapTables(
            occupancy=occ,
            signal=signal,
            hinge=hinge,
            collision=collision,
            goal=goal,
            terms=terms,
            reward=reward,
        )


def map_tables(occ: np.ndarray, config: EnvConfig, moves: Moves | None = None) -> MapTables:
    """Tabulate the MDP of the map(s) ``occ`` (``[..., A, A]`` bool); for many maps of one
    config, a :class:`MapTabulator` does the map-independent work once."""
    return MapTabulator(config, moves)(occ)


__all__ = ["MapTables", "MapTabulator", "Moves", "N_ACTIONS", "grid_moves", "map_tables"]
