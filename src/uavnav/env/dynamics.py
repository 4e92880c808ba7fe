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


def map_tables(occ: np.ndarray, config: EnvConfig, moves: Moves | None = None) -> MapTables:
    """Tabulate the MDP of the map(s) ``occ`` (``[..., A, A]`` bool)."""
    a = config.grid_size
    moves = moves if moves is not None else grid_moves(a)
    occ = np.asarray(occ, dtype=bool)
    batch = occ.shape[:-2]
    count, hinge = near_obstacle_sums(occ, config.d_min)
    signal = path_loss(a, config.base_station, config.beta) * np.power(config.kappa, count)
    signal = signal.reshape(*batch, a * a)
    hinge = hinge.reshape(*batch, a * a)
    occ_flat = occ.reshape(*batch, a * a)

    nxt = moves.next_cell
    collision = occ_flat[..., nxt]
    goal_cell = config.goal[0] * a + config.goal[1]
    goal = (nxt == goal_cell) & ~collision
    nx, ny = moves.x[nxt], moves.y[nxt]
    terms = reward_terms(nx, ny, moves.moved, hinge[..., nxt], signal[..., nxt], config)
    d_prev = manhattan_to_goal(moves.x, moves.y, config)[:, None]
    d_new = manhattan_to_goal(nx, ny, config)
    reward = step_reward(terms, goal, collision, d_prev, d_new, config)
    return MapTables(
        occupancy=occ,
        signal=signal,
        hinge=hinge,
        collision=collision,
        goal=goal,
        terms=terms,
        reward=reward,
    )


__all__ = ["MapTables", "Moves", "N_ACTIONS", "grid_moves", "map_tables"]
