"""Obstacle layouts: the fixed layout, generated layouts, and random obstacles
(docs/environment.md, "Obstacles").

The paper's Fig. 1 is not in the source, so the A = 15 layout is ours (deviation 1): three
vertical walls (left, centre, right) with gaps, four horizontal bars, start and goal areas
free, shortest start-goal path 28 = 2(A-1), several routes, and no free route along the
borders. Other grid sizes use a layout generated with the same rules from a seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NoReturn

import numpy as np

from uavnav.env.grid import (
    UNREACHABLE,
    Cell,
    bfs_distances,
    bfs_length_bits,
    cells_of,
    chebyshev_mask,
    free_bits,
    occupancy,
    shortest_path_length,
    shortest_routes,
)

#: The fixed layout of A = 15 (docs/environment.md, "The fixed layout"), rows from y = 14
#: (top) to y = 0; '#' obstacle, 'S' start, 'G' goal.
PAPER_LAYOUT_ASCII = """\
.......#......G
.......#.......
.......#....##.
...#...#...#...
...###.#...#...
...#...#.......
...#.......#...
...#...#...#...
...#...#...#...
...#...###.#...
.......#...#...
...#...#...#...
...#.##....#...
...#.......#...
S..#.......#...
"""

#: Chebyshev radius of the start and goal safe zones that a layout keeps free.
LAYOUT_SAFE_RADIUS = 2


def parse_ascii(text: str) -> list[Cell]:
    """Obstacle cells of a text map whose first line is the top row (y = A-1)."""
    rows = [line for line in text.splitlines() if line.strip()]
    a = len(rows)
    if any(len(r) != a for r in rows):
        raise ValueError("a text map must be square")
    return sorted(
        (x, a - 1 - i) for i, row in enumerate(rows) for x, ch in enumerate(row) if ch == "#"
    )


PAPER_LAYOUT: tuple[Cell, ...] = tuple(parse_ascii(PAPER_LAYOUT_ASCII))


def wall_columns(grid_size: int) -> tuple[int, int, int]:
    """x of the left, centre and right walls: A//5, A//2, A-1-A//5 (docs/environment.md, "Layout
    rules")."""
    return grid_size // 5, grid_size // 2, grid_size - 1 - grid_size // 5


def wall_openings(occ: np.ndarray, x: int) -> list[tuple[int, int]]:
    """Maximal runs ``(y_lo, y_hi)`` of free cells in column ``x`` (a wall's gaps and ends)."""
    runs: list[tuple[int, int]] = []
    start = None
    column = occ[x]
    for y, blocked in enumerate(column):
        if not blocked and start is None:
            start = y
        if blocked and start is not None:
            runs.append((start, y - 1))
            start = None
    if start is not None:
        runs.append((start, len(column) - 1))
    return runs


def has_two_routes(occ: np.ndarray, start: Cell, goal: Cell) -> bool:
    """True if some wall column has two openings that each carry a start-goal route alone."""
    for x in wall_columns(occ.shape[0]):
        runs = wall_openings(occ, x)
        if len(runs) < 2:
            continue
        usable = 0
        for keep in runs:
            only = occ.copy()
            only[x, :] = True
            only[x, keep[0] : keep[1] + 1] = False
            if shortest_path_length(only, start, goal) != UNREACHABLE:
                usable += 1
        if usable >= 2:
            return True
    return False


def border_routes_blocked(occ: np.ndarray) -> bool:
    """True if both L-shaped routes along the borders hit an obstacle (no trivial solution)."""
    a = occ.shape[0]
    low = occ[:, 0].any() or occ[a - 1, :].any()  # along y = 0, then x = A-1
    high = occ[0, :].any() or occ[:, a - 1].any()  # along x = 0, then y = A-1
    return bool(low and high)


def layout_problems(cells: Sequence[Cell], grid_size: int, start: Cell, goal: Cell) -> list[str]:
    """Every rule of docs/environment.md, "Layout rules" that a fixed layout breaks (empty list:
    a valid layout)."""
    occ = occupancy(cells, grid_size)
    problems = []
    for name, centre in (("start", start), ("goal", goal)):
        if (occ & chebyshev_mask(grid_size, centre, LAYOUT_SAFE_RADIUS)).any():
            problems.append(f"the {name} safe zone is not free")
    length = shortest_path_length(occ, start, goal)
    bound = abs(goal[0] - start[0]) + abs(goal[1] - start[1])
    if length != bound:
        problems.append(f"shortest path is {length}, not {bound}")
    for x in wall_columns(grid_size):
        column = occ[x]
        if column.sum() < grid_size // 2:
            problems.append(f"no wall at x={x}")
        elif column.all():
            problems.append(f"the wall at x={x} has no gap")
    cell_set, walls = set(cells), wall_columns(grid_size)
    bars = sum(
        1 for x, y in cells if (x + 1, y) in cell_set and x not in walls and x + 1 not in walls
    )
    if bars < 2:
        problems.append(f"{bars} horizontal bars, at least 2 required")
    if not has_two_routes(occ, start, goal):
        problems.append("fewer than two routes through different gaps")
    if not border_routes_blocked(occ):
        problems.append("a free route follows the borders")
    return problems


def generate_layout(grid_size: int, seed: int = 0, max_tries: int = 10_000) -> tuple[Cell, ...]:
    """A layout with the rules of the A = 15 one, deterministic for ``(grid_size, seed)``.

    Walls at ``wall_columns(A)``: the left and right ones rise from the bottom border to
    ``y = A-1-A//5``, the centre one hangs from the top border down to ``y = A//5``, each with one
    random single-cell gap; then ``max(2, 4A // 15)`` random two-cell horizontal bars. A draw
    that breaks a rule of :func:`layout_problems` is redrawn.
    """
    a = grid_size
    rng = np.random.default_rng(seed)
    start, goal = (0, 0), (a - 1, a - 1)
    left, centre, right = wall_columns(a)
    top, bottom = a - 1 - a // 5, a // 5
    spans = {left: (0, top), centre: (bottom, a - 1), right: (0, top)}
    safe = chebyshev_mask(a, start, LAYOUT_SAFE_RADIUS) | chebyshev_mask(
        a, goal, LAYOUT_SAFE_RADIUS
    )
    n_bars = max(2, 4 * a // 15)
    for _ in range(max_tries):
        occ = np.zeros((a, a), dtype=bool)
        for x, (lo, hi) in spans.items():
            occ[x, lo : hi + 1] = True
            occ[x, rng.integers(lo + 1, hi)] = False  # gap strictly inside the wall
        occ &= ~safe
        walls = occ.copy()
        for _ in range(n_bars):
            x, y = int(rng.integers(0, a - 1)), int(rng.integers(1, a - 1))
            bar = [(x, y), (x + 1, y)]
            if any(safe[c] or c[0] in spans for c in bar):
                continue
            for c in bar:
                occ[c] = True
        cells = cells_of(occ)
        if (occ & ~walls).sum() >= 4 and not layout_problems(cells, a, start, goal):
            return tuple(cells)
    raise RuntimeError(f"no valid layout found for grid_size={a}, layout_seed={seed}")


def default_layout(grid_size: int, seed: int = 0) -> tuple[Cell, ...]:
    """The paper layout for A = 15, a generated one otherwise."""
    return PAPER_LAYOUT if grid_size == 15 else generate_layout(grid_size, seed)


def random_candidates(
    fixed_occ: np.ndarray, start: Cell, goal: Cell, safe_radius: int
) -> np.ndarray:
    """``[K, 2]`` cells, sorted by ``(x, y)``, where a random obstacle may be drawn: free of the
    fixed layout, not the start or goal, Chebyshev distance >= ``safe_radius`` to both."""
    a = fixed_occ.shape[0]
    allowed = ~fixed_occ
    allowed &= ~chebyshev_mask(a, start, max(safe_radius, 1))
    allowed &= ~chebyshev_mask(a, goal, max(safe_radius, 1))
    return np.argwhere(allowed)


class RandomObstacleSampler:
    """Draws ``n_random`` cells uniformly without replacement from ``candidates``
    (docs/environment.md, "Random obstacles").

    The whole draw is rejected and redrawn until the goal is reachable and, when
    ``required_length`` is given, the shortest path has exactly that length. Calling it with a
    generator returns the cells ``[n_random, 2]`` sorted by ``(x, y)`` and the BFS length.

    Each draw is one ``rng.choice(len(candidates), n_random, replace=False)``; what a draw
    consumes and which draws are accepted do not depend on how the test is decided. Most are
    decided without a BFS by :func:`~uavnav.env.grid.shortest_routes`' certificates (obstacles
    only lengthen paths): a draw that leaves one of the fixed layout's shortest routes free keeps
    its length, one that blocks a cell on every shortest route loses it. The rest get a
    bitboard BFS.
    """

    def __init__(
        self,
        fixed_occ: np.ndarray,
        candidates: np.ndarray,
        n_random: int,
        start: Cell,
        goal: Cell,
        required_length: int | None,
        max_draws: int,
    ) -> None:
        a = fixed_occ.shape[0]
        w = a + 1
        self.candidates = candidates
        self.n_random, self.required_length, self.max_draws = n_random, required_length, max_draws
        self.fixed_length = shortest_path_length(fixed_occ, start, goal)
        #: the certificates per flat cell (:func:`~uavnav.env.grid.shortest_routes`); the
        #: vector env reads them too
        self.route_bits, self.on_every_route = shortest_routes(fixed_occ, start, goal)
        flat = (candidates[:, 0] * a + candidates[:, 1]).tolist()
        self._routes = [int(self.route_bits[c]) for c in flat]
        self._all_routes = int(np.bitwise_or.reduce(self.route_bits))
        self._on_every = [bool(self.on_every_route[c]) for c in flat]
        self._bits = [1 << (x * w + y) for x, y in candidates.tolist()]
        self._free = free_bits(fixed_occ)
        self._source, self._target, self._width = start[0] * w + start[1], goal[0] * w + goal[1], w

    def __call__(self, rng: np.random.Generator) -> tuple[np.ndarray, int]:
        required, fixed_length = self.required_length, self.fixed_length
        n_candidates = len(self.candidates)
        for _ in range(self.max_draws):
            idx = sorted(rng.choice(n_candidates, size=self.n_random, replace=False).tolist())
            if required is not None and any(self._on_every[i] for i in idx):
                continue  # blocks every shortest route: certainly longer
            blocked = 0
            for i in idx:
                blocked |= self._routes[i]
            if blocked != self._all_routes:  # a shortest route of the fixed layout is free
                length = fixed_length
            else:
                free = self._free
                for i in idx:
                    free &= ~self._bits[i]
                length = bfs_length_bits(free, self._source, self._target, self._width)
            if length != UNREACHABLE and (required is None or length == required):
                return self.candidates[idx], length  # candidates are sorted, so are the cells
        too_many_draws(self.max_draws, self.n_random, required)


def too_many_draws(max_draws: int, n_random: int, required: int | None) -> NoReturn:
    """Stop: every one of ``max_draws`` draws was rejected (``required``: the shortest path
    length the draws had to keep, None: any path)."""
    rule = f"a shortest path of {required}" if required is not None else "a path"
    raise RuntimeError(
        f"env.n_random: {max_draws} draws of {n_random} random obstacles all failed to keep "
        f"{rule} to the goal; lower n_random, raise max_draws or set require_shortest_path=False"
    )


__all__ = [
    "LAYOUT_SAFE_RADIUS",
    "PAPER_LAYOUT",
    "PAPER_LAYOUT_ASCII",
    "RandomObstacleSampler",
    "bfs_distances",
    "border_routes_blocked",
    "default_layout",
    "generate_layout",
    "has_two_routes",
    "layout_problems",
    "parse_ascii",
    "random_candidates",
    "wall_columns",
    "wall_openings",
]
