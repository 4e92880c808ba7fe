"""The exact oracle: the physical limit of the task on a given map (docs/environment.md, "The
oracle").

Two answers for any map: the BFS shortest path, and the optimal policy of the env's own
finite-horizon MDP, found by exact value iteration over ``(step, position)`` for the env's
reward and discount ``gamma``. The MDP comes from the env's own tables
(:func:`uavnav.env.dynamics.map_tables`), so the oracle optimises exactly what an agent is
rewarded for. Vectorised with numpy over cells, actions and a batch of maps.

The optimal policy maximises the *discounted* return; ``episode_return`` is the undiscounted
sum of the rewards it collects, the number an agent's learning curve shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavnav.env.config import EnvConfig
from uavnav.env.dynamics import MapTables, grid_moves, map_tables
from uavnav.env.grid import Cell, occupancy, shortest_path, shortest_path_length


@dataclass(frozen=True)
class OracleSolution:
    """The optimal behaviour on one map (or a batch of maps, leading dims ``...``)."""

    policy: np.ndarray
    """``[..., T, C]`` optimal action at step t in cell c (ties: the lowest action index)."""
    values: np.ndarray
    """``[..., T+1, C]`` optimal discounted value-to-go V_t(c); V_T = 0."""
    steps: np.ndarray
    """``[...]`` steps the optimal policy takes from the start until the episode ends."""
    episode_return: np.ndarray
    """``[...]`` undiscounted return of the optimal policy's episode."""
    discounted_return: np.ndarray
    """``[...]`` V_0(start), its discounted return."""
    success: np.ndarray
    """``[...]`` the optimal episode ends at the goal."""
    collision: np.ndarray
    """``[...]`` the optimal episode ends in an obstacle (never, on a solvable map)."""
    shortest_path: np.ndarray
    """``[...]`` BFS length start -> goal (-1 if unreachable)."""
    path: list
    """Cells of the optimal episode (start included); a list of lists for a batch."""


def value_iteration(
    tables: MapTables, config: EnvConfig, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Backward induction ``Q_t = r + gamma (1 - terminated) V_{t+1}[next]``, ``V_T = 0``.

    Returns ``(policy [..., T, C], values [..., T+1, C])``. Truncation at ``T_max`` ends the
    episode with nothing more to earn, so the horizon is exact.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma: must lie in [0, 1], got {gamma}")
    nxt = grid_moves(config.grid_size).next_cell
    t_max = config.max_steps
    reward = tables.reward
    continues = gamma * ~tables.terminated
    batch, n_cells = reward.shape[:-2], reward.shape[-2]
    values = np.zeros((*batch, t_max + 1, n_cells))
    policy = np.zeros((*batch, t_max, n_cells), dtype=np.int64)
    for t in range(t_max - 1, -1, -1):
        q = reward + continues * values[..., t + 1, :][..., nxt]
        policy[..., t, :] = np.argmax(q, axis=-1)
        values[..., t, :] = np.max(q, axis=-1)
    return policy, values


def solve(
    occ: np.ndarray, config: EnvConfig, gamma: float = 0.99, tables: MapTables | None = None
) -> OracleSolution:
    """Solve the map(s) ``occ`` (``[..., A, A]`` bool, fixed and random obstacles)."""
    occ = np.asarray(occ, dtype=bool)
    a = config.grid_size
    moves = grid_moves(a)
    tables = tables if tables is not None else map_tables(occ, config, moves)
    policy, values = value_iteration(tables, config, gamma)
    batch = occ.shape[:-2]
    flat_policy = policy.reshape(-1, config.max_steps, a * a)
    flat_reward = tables.reward.reshape(-1, a * a, 5)
    flat_done = tables.terminated.reshape(-1, a * a, 5)
    flat_goal = tables.goal.reshape(-1, a * a, 5)
    n = flat_policy.shape[0]

    start = config.start[0] * a + config.start[1]
    cell = np.full(n, start)
    alive = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    ret = np.zeros(n)
    disc = np.zeros(n)
    success = np.zeros(n, dtype=bool)
    ended = np.zeros(n, dtype=bool)
    paths = [[config.start] for _ in range(n)]
    rows = np.arange(n)
    for t in range(config.max_steps):
        act = flat_policy[rows, t, cell]
        r = flat_reward[rows, cell, act]
        ret += np.where(alive, r, 0.0)
        disc += np.where(alive, gamma**t * r, 0.0)
        steps += alive
        done = flat_done[rows, cell, act] & alive
        success |= flat_goal[rows, cell, act] & alive
        ended |= done
        new_cell = np.where(alive, moves.next_cell[cell, act], cell)
        for i in np.nonzero(alive)[0]:
            paths[i].append(divmod(int(new_cell[i]), a))
        cell = new_cell
        alive &= ~done
        if not alive.any():
            break
    sp = shortest_path_length(occ, config.start, config.goal)

    def shaped(x):
        return x.reshape(batch) if batch else x.reshape(()).item()

    return OracleSolution(
        policy=policy,
        values=values,
        steps=shaped(steps),
        episode_return=shaped(ret),
        discounted_return=shaped(disc),
        success=shaped(success),
        collision=shaped(ended & ~success),
        shortest_path=np.asarray(sp) if batch else int(sp),
        path=paths if batch else paths[0],
    )


def solve_env(env, gamma: float = 0.99) -> OracleSolution:
    """Solve the current episode's map of a reset UAVNav env (wrapped or not)."""
    base = env.unwrapped
    if base.tables is None:
        raise RuntimeError("solve_env: reset() the env first, so that it has a map")
    return solve(base.tables.occupancy, base.config, gamma, tables=base.tables)


def bfs_path(obstacles: list[Cell], config: EnvConfig) -> list[Cell] | None:
    """One BFS shortest path on the map with these obstacles (None if unreachable)."""
    return shortest_path(occupancy(obstacles, config.grid_size), config.start, config.goal)


__all__ = ["OracleSolution", "bfs_path", "solve", "solve_env", "value_iteration"]
