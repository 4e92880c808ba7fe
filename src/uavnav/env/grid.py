"""The grid core: coordinates, moves, occupancy arrays and breadth-first search.

Arrays over the grid are indexed ``[x, y]`` (docs/environment.md, "Grid and coordinates"); a
flat cell index is ``x * A + y``, the same order as the ``grid`` observation. Every function
accepts a leading batch dimension so that the single env, the vector env and the oracle share
one implementation.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable

import numpy as np

Cell = tuple[int, int]

#: Action -> (dx, dy), the paper's action table (docs/environment.md, "Actions and dynamics"):
#: up, right, down, left, hover.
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
    maps = occ.reshape(-1, *occ.shape[-2:])
    if len(maps) <= BITBOARD_MAX_MAPS:
        lengths = [_bfs_length_bits(m, start, goal) for m in maps]
        return np.array(lengths, dtype=np.int64).reshape(occ.shape[:-2])
    return bfs_distances(occ, start)[..., goal[0], goal[1]]


#: up to this many maps, :func:`shortest_path_length` runs one bitboard BFS per map rather than
#: one numpy BFS for all: the numpy BFS costs the same for any batch, so for a few maps the
#: per-map bitboard BFS is faster
BITBOARD_MAX_MAPS = 32


def _bfs_length_bits(occ: np.ndarray, start: Cell, goal: Cell) -> int:
    """One map's BFS length with the grid as a Python integer bitboard (:func:`free_bits`)."""
    w = occ.shape[0] + 1
    return bfs_length_bits(free_bits(occ), start[0] * w + start[1], goal[0] * w + goal[1], w)


def free_bits(occ: np.ndarray) -> int:
    """The free cells of one ``[A, A]`` map as a Python integer bitboard.

    Cell ``(x, y)`` is bit ``x * (A + 1) + y``; the spare bit closing each row is never free, so
    a shift by 1 (a y move) cannot wrap into the next row. A BFS layer is then a handful of
    integer operations, far cheaper than a numpy layer on a small grid.
    """
    a = occ.shape[0]
    padded = np.zeros((a, a + 1), dtype=bool)
    padded[:, :a] = ~occ
    return int.from_bytes(np.packbits(padded.ravel(), bitorder="little").tobytes(), "little")


def bfs_length_bits(free: int, source: int, target: int, width: int) -> int:
    """BFS length from bit ``source`` to bit ``target`` over the bitboard ``free`` (rows of
    ``width`` bits, :func:`free_bits`), stopping at the target; ``UNREACHABLE`` if none."""
    source, target = 1 << source, 1 << target
    if not free & source or not free & target:
        return UNREACHABLE
    frontier = source
    unseen = free & ~source  # free cells not reached yet
    d = 0
    while frontier:
        if frontier & target:
            return d
        grown = (frontier << 1) | (frontier >> 1) | (frontier << width) | (frontier >> width)
        frontier = grown & unseen
        unseen ^= frontier
        d += 1
    return UNREACHABLE


def shortest_routes(
    fixed_occ: np.ndarray, start: Cell, goal: Cell, n_routes: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """Certificates for the rejection test of random obstacles on the map ``fixed_occ``.

    Returns ``route_bits``, ``[C]`` uint64, whose bit ``r`` is set at the cells of shortest
    start-goal route ``r`` (``n_routes`` <= 64 routes, each using the cells the earlier ones used
    least, so that together they survive as many draws as possible), and ``on_every_route``,
    ``[C]`` bool, the cells that every shortest route passes through (the only cell of its BFS
    layer on a shortest route: a wall's gap on the default map). Adding obstacles never shortens
    a path, so a draw that leaves one of the routes free keeps the shortest length, and a draw
    that blocks a cell on every route loses it. Deterministic; no generator is touched.
    """
    if not 1 <= n_routes <= 64:
        raise ValueError(f"n_routes: must lie in 1..64, got {n_routes}")
    occ = np.ascontiguousarray(fixed_occ, dtype=bool)
    key = (occ.tobytes(), occ.shape, tuple(start), tuple(goal), n_routes)
    return _routes(key)


@functools.lru_cache(maxsize=32)
def _routes(key: tuple) -> tuple[np.ndarray, np.ndarray]:
    """:func:`shortest_routes`, once per map (it is costly next to an env's construction, and
    every env of a config shares the result, read-only)."""
    data, shape, start, goal, n_routes = key
    fixed_occ = np.frombuffer(data, dtype=bool).reshape(shape)
    a = fixed_occ.shape[0]
    from_start, to_goal = bfs_distances(fixed_occ, start), bfs_distances(fixed_occ, goal)
    length = int(from_start[goal])
    on_route = (from_start >= 0) & (to_goal >= 0) & (from_start + to_goal == length)
    layer_sizes = np.bincount(from_start[on_route], minlength=length + 1)
    on_every_route = np.zeros_like(on_route)
    on_every_route[on_route] = layer_sizes[from_start[on_route]] == 1
    successors = {
        (x, y): [
            (x + dx, y + dy)
            for dx, dy in MOVES[:4].tolist()
            if 0 <= x + dx < a
            and 0 <= y + dy < a
            and on_route[x + dx, y + dy]
            and from_start[x + dx, y + dy] == from_start[x, y] + 1
        ]
        for x, y in np.argwhere(on_route).tolist()
    }
    goal_first = sorted(successors, key=lambda c: -from_start[c])
    usage = np.zeros((a, a))
    bits = np.zeros((a, a), dtype=np.uint64)
    for r in range(n_routes):
        cost: dict[Cell, float] = {}  # least total usage from a cell to the goal
        for c in goal_first:
            cost[c] = usage[c] + min((cost[s] for s in successors[c]), default=0.0)
        c = start
        while True:
            usage[c] += 1
            bits[c] |= np.uint64(1) << np.uint64(r)
            if c == goal:
                break
            c = min(successors[c], key=cost.__getitem__)  # ties: action order
    bits, on_every_route = bits.reshape(-1), on_every_route.reshape(-1)
    bits.flags.writeable = on_every_route.flags.writeable = False
    return bits, on_every_route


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
