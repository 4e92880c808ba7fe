"""The grid core: coordinates, moves, occupancy arrays and breadth-first search.

Arrays over the grid are indexed ``[x, y]`` (SPEC 2.1); a flat cell index is ``x * A + y``,
the same order as the ``grid`` observation. Every function accepts a leading batch dimension
so that the single env, the vector env and the oracle share one implementation.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

Cell = tuple[int, int]

#: Action -> (dx, dy), the paper's action table (SPEC 2.4): up, right, down, left, hover.
MOVES = np.array([(0, 1), (1, 0), (0, -1), (-1, 0), (0, 0)], dtype=np.int64)
ACTION_NAMES = ("up", "right", "down", "left", "hover")
N_ACTIONS = len(MOVES)

UNREACHABLE = -1


def occupancy(cells: Iterable[Cell], grid_size: int) -> np.ndarray:
    """Boolean ``[A, A]`` array, True at every listed cell."""
    occ = np.zeros((grid_size, grid_size), dtype=bool)
    cells = list(cells)
    if cells:
        xy = np.asarray(cells, dtype=np.int64)
        occ[xy[:, 0], xy[:, 1]] = True
    return occ


def cells_of(occ: np.ndarray) -> list[Cell]:
    """The True cells of a ``[A, A]`` array, sorted by ``(x, y)``."""
    xs, ys = np.nonzero(occ)  # np.nonzero walks in C order: sorted by (x, y) already
    return [(int(x), int(y)) for x, y in zip(xs, ys, strict=True)]


def bfs_distances(occ: np.ndarray, source: Cell) -> np.ndarray:
    """Shortest 4-neighbour path lengths from ``source`` avoiding occupied cells.

    ``occ`` is ``[..., A, A]``; the result has the same shape, int64, ``UNREACHABLE`` (-1)
    where no path exists (and at occupied cells). Vectorised as a frontier dilation so that
    a batch of maps costs one pass of numpy operations per BFS layer.
    """
    occ = np.asarray(occ, dtype=bool)
    free = ~occ
    dist = np.full(occ.shape, UNREACHABLE, dtype=np.int64)
    frontier = np.zeros(occ.shape, dtype=bool)
    frontier[..., source[0], source[1]] = free[..., source[0], source[1]]
    seen = frontier.copy()
    d = 0
    while frontier.any():
        dist[frontier] = d
        grown = np.zeros_like(frontier)
        grown[..., 1:, :] |= frontier[..., :-1, :]
        grown[..., :-1, :] |= frontier[..., 1:, :]
        grown[..., :, 1:] |= frontier[..., :, :-1]
        grown[..., :, :-1] |= frontier[..., :, 1:]
        frontier = grown & free & ~seen
        seen |= frontier
        d += 1
    return dist


def shortest_path_length(occ: np.ndarray, start: Cell, goal: Cell) -> np.ndarray | int:
    """BFS length from ``start`` to ``goal`` (-1 if unreachable); batched like ``occ``."""
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim == 2:
        return _bfs_length_bits(occ, start, goal)
    return bfs_distances(occ, start)[..., goal[0], goal[1]]


def _bfs_length_bits(occ: np.ndarray, start: Cell, goal: Cell) -> int:
    """One map's BFS length with the grid as a Python integer bitboard, stopping at the goal.

    Cell ``(x, y)`` is bit ``x * (A + 1) + y``; the spare bit closing each row is never free, so
    a shift by 1 (a y move) cannot wrap into the next row. A BFS layer is a handful of integer
    operations, some 30x faster than a numpy layer on a 15 x 15 grid.
    """
    a = occ.shape[0]
    w = a + 1
    padded = np.zeros((a, w), dtype=bool)
    padded[:, :a] = ~occ
    free = int.from_bytes(np.packbits(padded.ravel(), bitorder="little").tobytes(), "little")
    source, target = 1 << (start[0] * w + start[1]), 1 << (goal[0] * w + goal[1])
    if not free & source or not free & target:
        return UNREACHABLE
    frontier = reached = source
    d = 0
    while frontier:
        if frontier & target:
            return d
        grown = (frontier << 1) | (frontier >> 1) | (frontier << w) | (frontier >> w)
        frontier = grown & free & ~reached
        reached |= frontier
        d += 1
    return UNREACHABLE


def shortest_path(occ: np.ndarray, start: Cell, goal: Cell) -> list[Cell] | None:
    """One shortest path start -> goal as a list of cells (both ends included), or None.

    Ties are broken in action order (up, right, down, left) walking back from the goal, so the
    result is deterministic.
    """
    to_goal = bfs_distances(occ, goal)
    if to_goal[start] == UNREACHABLE:
        return None
    a = occ.shape[-1]
    path = [start]
    x, y = start
    while (x, y) != goal:
        for dx, dy in MOVES[:4]:
            nx, ny = x + int(dx), y + int(dy)
            if 0 <= nx < a and 0 <= ny < a and to_goal[nx, ny] == to_goal[x, y] - 1:
                x, y = nx, ny
                break
        path.append((x, y))
    return path


def chebyshev_mask(grid_size: int, centre: Cell, radius: int) -> np.ndarray:
    """``[A, A]`` True where the Chebyshev distance to ``centre`` is below ``radius``."""
    x = np.arange(grid_size)
    dx = np.abs(x - centre[0])[:, None]
    dy = np.abs(x - centre[1])[None, :]
    return np.maximum(dx, dy) < radius
