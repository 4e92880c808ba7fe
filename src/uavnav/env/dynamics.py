"""The deterministic MDP of one map as tables over (cell, action) (docs/environment.md: signal,
actions, reward, episode end).

Given the occupancy of a map, every outcome of every action in every cell is fixed: the next
cell, Delta, off-grid, collision, goal, the seven reward terms and the reward. Tabulating
them once per map (at reset) makes the env's step a lookup and gives the oracle exactly the
env's own reward. All functions accept a leading batch of maps.

Cells are flat indices ``c = x * A + y``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from uavnav.env.config import EnvConfig
from uavnav.env.grid import MOVES, N_ACTIONS, occupancy
from uavnav.env.reward import N_TERMS, manhattan_to_goal, reward_terms, step_reward
from uavnav.env.signal import near_obstacle_sums, near_offsets, path_loss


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
        self._fixed: _FixedMap | None = None  # with_obstacles' base, built on first use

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
        return MapTables(occ, signal, hinge, collision, goal, terms, reward)

    def with_obstacles(self, cells: np.ndarray) -> MapTables:
        """The tables of the config's fixed layout plus obstacles at ``cells`` (``[k, 2]``),
        equal to ``self(occupancy)`` bit for bit.

        Only a new obstacle's neighbourhood changes: the cells within ``sqrt(d_min)`` of it
        (their sigma and phi6) and the (cell, action) pairs that enter those cells (collision,
        goal, phi6, phi7, reward). Those are recomputed with :meth:`__call__`'s expressions,
        summed in the same order; everything else is copied from the fixed layout's tables.
        """
        fixed = self._fixed_map()
        config, base = self.config, fixed.tables
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        occ = base.occupancy.copy()
        occ[cells[:, 0], cells[:, 1]] = True
        changed, signal_changed, hinge_changed = (v[0] for v in self.near_fields(cells[None]))
        signal = base.signal.copy()
        signal[changed] = signal_changed
        hinge = base.hinge.copy()
        hinge[changed] = hinge_changed
        near = np.zeros(len(signal), dtype=bool)
        near[changed] = True

        pairs = np.flatnonzero(near[fixed.next_flat])  # (cell, action) entering a changed cell
        nxt = fixed.next_flat[pairs]
        collision_p = occ.reshape(-1)[nxt]
        goal_p = fixed.goal_at_next[pairs] & ~collision_p
        terms_p = fixed.terms[pairs]
        terms_p[:, 5] = hinge[nxt]
        terms_p[:, 6] = signal[nxt] - config.sigma_min
        reward_p = step_reward(
            terms_p, goal_p, collision_p, fixed.d_prev[pairs], fixed.d_new[pairs], config
        )
        collision, goal = base.collision.copy(), base.goal.copy()
        terms, reward = base.terms.copy(), base.reward.copy()
        collision.reshape(-1)[pairs] = collision_p
        goal.reshape(-1)[pairs] = goal_p
        terms.reshape(-1, N_TERMS)[pairs] = terms_p
        reward.reshape(-1)[pairs] = reward_p
        return MapTables(occ, signal, hinge, collision, goal, terms, reward)

    def near_fields(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where obstacles added to the fixed layout change sigma and phi6, and to what.

        ``cells`` is ``[k, n, 2]``: ``k`` maps, each the fixed layout plus ``n`` obstacles.
        Returns ``(changed, signal, hinge)``, each ``[k, n * M]``: flat cells within
        ``sqrt(d_min)`` of a new obstacle (each obstacle's ``M`` nearest, some repeated) and
        their sigma and phi6 on that map, as :meth:`__call__` computes them, bit for bit.
        Every other cell keeps the fixed layout's values.
        """
        fixed = self._fixed_map()
        cells = np.asarray(cells, dtype=np.int64)
        k = cells.shape[0]
        n_cells = self.config.grid_size**2
        flat = cells[..., 0] * self.config.grid_size + cells[..., 1]  # [k, n]
        near = fixed.near_cells[flat]  # [k, n, M]
        changed = near.reshape(k, -1)
        if fixed.by_pattern is not None:
            # each cell's pattern of nearby obstacles (bit j: one at offset j): the fixed
            # layout's plus each new obstacle's bit at the cells near it (distinct bits, so a
            # sum; exact in float64), then the table's sums for that pattern
            at = (np.arange(k) * n_cells)[:, None, None] + near
            added = np.bincount(
                at.reshape(-1), weights=fixed.near_bits[flat].reshape(-1), minlength=k * n_cells
            )
            pattern = fixed.pattern[changed] + added[at.reshape(k, -1)].astype(np.int64)
            hinge = fixed.by_pattern[1].take(pattern)
            attenuation = fixed.by_pattern[2].take(pattern)
        else:  # near_obstacle_sums at the changed cells, the offsets in its order
            padded = np.repeat(fixed.padded[None], k, axis=0)
            padded[np.arange(k)[:, None], fixed.padded_index[flat]] = 1.0
            rows = (np.arange(k) * len(fixed.padded))[None, :, None]
            seen = padded.reshape(-1)[fixed.neighbours[:, changed] + rows]  # [offsets, k, n*M]
            count, hinge = _near_sums(seen, fixed.hinge_weights)
            attenuation = np.power(self.config.kappa, count)
        signal = self._path_loss.reshape(-1)[changed] * attenuation
        return changed, signal, hinge

    def near_patterns(self) -> NearPatterns | None:
        """sigma and phi6 of any map of this config as functions of each cell's pattern of
        nearby obstacles (None for more than :data:`MAX_PATTERN_OFFSETS` offsets)."""
        fixed = self._fixed_map()
        if fixed.by_pattern is None:
            return None
        offsets = tuple((dx, dy) for dx, dy, _ in near_offsets(self.config.d_min))
        return NearPatterns(
            fixed=fixed.pattern,
            offsets=offsets,
            hinge=fixed.by_pattern[1],
            attenuation=fixed.by_pattern[2],
            path_loss=self._path_loss.reshape(-1),
        )

    def _fixed_map(self) -> _FixedMap:
        return self._fixed if self._fixed is not None else self._build_fixed()

    def _build_fixed(self) -> _FixedMap:
        config, moves = self.config, self.moves
        a = config.grid_size
        occ = occupancy(config.layout, a)
        offsets = near_offsets(config.d_min)
        r = max((max(abs(dx), abs(dy)) for dx, dy, _ in offsets), default=0)
        side = a + 2 * r
        by_table = len(offsets) <= MAX_PATTERN_OFFSETS
        padded = np.zeros((side, side))
        padded[r : r + a, r : r + a] = occ
        x, y = moves.x, moves.y
        neighbours = np.array(
            [(x + r + dx) * side + (y + r + dy) for dx, dy, _ in offsets], dtype=np.int64
        ).reshape(len(offsets), a * a)
        # each cell's cells within sqrt(d_min), itself first, padded with itself to one length
        dx, dy = x[:, None] - x[None, :], y[:, None] - y[None, :]
        near = dx * dx + dy * dy < config.d_min
        near[np.arange(a * a), np.arange(a * a)] = False
        width = 1 + int(near.sum(axis=1).max())
        near_cells = np.repeat(np.arange(a * a)[:, None], width, axis=1)
        # the pattern bit an obstacle at cell c sets at each of those cells (0 for the padding)
        offset_index = {(dx, dy): j for j, (dx, dy, _) in enumerate(offsets)}
        near_bits = np.zeros((a * a, width))
        near_bits[:, 0] = 2.0 ** offset_index.get((0, 0), -np.inf)  # 0 if d_min <= 0
        for c in range(a * a):
            others = np.flatnonzero(near[c])
            near_cells[c, 1 : 1 + len(others)] = others
            for m, q in enumerate(others.tolist(), start=1):  # the offset from q to c
                near_bits[c, m] = 2.0 ** offset_index[(x[c] - x[q], y[c] - y[q])]
        weights = [(d2 - config.d_min) / config.d_min for _, _, d2 in offsets]
        by_pattern = None
        if by_table:
            # every pattern of obstacles among the offsets (bit k: offset k), summed as the loop
            patterns = np.arange(1 << len(offsets))
            seen_by_pattern = ((patterns[None, :] >> np.arange(len(offsets))[:, None]) & 1).astype(
                np.float64
            )
            count, hinge = _near_sums(seen_by_pattern, weights)
            by_pattern = np.stack((count, hinge, np.power(config.kappa, count)))
        self._fixed = _FixedMap(
            tables=self(occ),
            padded=padded.reshape(-1),
            padded_index=(x + r) * side + (y + r),
            neighbours=neighbours,
            hinge_weights=weights,
            pattern=(2.0 ** np.arange(len(offsets)) @ padded.reshape(-1)[neighbours]).astype(
                np.int64
            ),
            near_bits=near_bits,
            by_pattern=by_pattern,
            near_cells=near_cells,
            next_flat=moves.next_cell.reshape(-1),
            goal_at_next=self._goal_at_next.reshape(-1),
            terms=self._terms.reshape(-1, N_TERMS),
            d_prev=np.broadcast_to(self._d_prev, self._d_new.shape).reshape(-1),
            d_new=self._d_new.reshape(-1),
        )
        return self._fixed


#: :meth:`MapTabulator.with_obstacles` looks the near-obstacle sums up by pattern up to this
#: many offsets (9 for the default d_min = 2.5: a 512-entry table)
MAX_PATTERN_OFFSETS = 12


def _near_sums(seen: np.ndarray, weights: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~uavnav.env.signal.near_obstacle_sums`' two sums from ``seen`` (``[offsets,
    ...]``, 1.0 where an obstacle lies at that offset), accumulated in the same order."""
    count = np.zeros(seen.shape[1:])
    hinge = np.zeros(seen.shape[1:])
    for k, weight in enumerate(weights):
        count += seen[k]
        hinge += seen[k] * weight
    return count, hinge


@dataclass(frozen=True)
class NearPatterns:
    """sigma and phi6 at a cell from its pattern of nearby obstacles: bit ``j`` set where an
    obstacle lies at ``offsets[j]`` from the cell (``near_offsets``' order). At a cell ``c``
    with pattern ``b``, ``sigma = path_loss[c] * attenuation[b]`` and ``phi6 = hinge[b]``, as
    :class:`MapTabulator` computes them, bit for bit."""

    fixed: np.ndarray
    """``[C]`` int64 each cell's pattern on the fixed layout"""
    offsets: tuple[tuple[int, int], ...]
    hinge: np.ndarray
    """``[2**offsets]`` phi6 of every pattern"""
    attenuation: np.ndarray
    """``[2**offsets]`` ``kappa**count`` of every pattern"""
    path_loss: np.ndarray
    """``[C]`` the obstacle-free signal"""


@dataclass(frozen=True)
class _FixedMap:
    """:meth:`MapTabulator.with_obstacles`' precomputed base: the fixed layout's tables and
    the index arrays that find what a new obstacle changes (flat cells ``c``, pairs ``c*5+a``)."""

    tables: MapTables
    padded: np.ndarray
    """the fixed occupancy as float64 0/1, zero-padded by the offsets' reach, flattened"""
    padded_index: np.ndarray
    """``[C]`` each cell's index in ``padded``"""
    neighbours: np.ndarray
    """``[offsets, C]`` index in ``padded`` of cell + offset, offsets in near_offsets' order"""
    hinge_weights: list[float]
    """``(d2 - d_min) / d_min`` per offset, as near_obstacle_sums computes it"""
    pattern: np.ndarray
    """``[C]`` each cell's pattern of nearby fixed obstacles (bit ``j``: one at offset ``j``)"""
    near_bits: np.ndarray
    """``[C, M]`` the bit an obstacle at the cell sets in the pattern of each of ``near_cells``"""
    by_pattern: np.ndarray | None
    """``[3, 2**offsets]`` count, hinge and ``kappa**count`` of every pattern; None for many
    offsets"""
    near_cells: np.ndarray
    """``[C, M]`` each cell, then the cells at squared distance below d_min (padded with it)"""
    next_flat: np.ndarray
    goal_at_next: np.ndarray
    terms: np.ndarray
    """``[C*5, 7]`` the map-independent terms (phi6, phi7 placeholders)"""
    d_prev: np.ndarray
    d_new: np.ndarray


@functools.lru_cache(maxsize=32)
def tabulator(config: EnvConfig) -> MapTabulator:
    """The :class:`MapTabulator` of ``config``, one per config and shared: everything it keeps
    is built once and only read after (environments of one config build it once)."""
    return MapTabulator(config)


def map_tables(occ: np.ndarray, config: EnvConfig, moves: Moves | None = None) -> MapTables:
    """Tabulate the MDP of the map(s) ``occ`` (``[..., A, A]`` bool); for many maps of one
    config, a :class:`MapTabulator` does the map-independent work once."""
    return MapTabulator(config, moves)(occ)


__all__ = [
    "MapTables",
    "MapTabulator",
    "Moves",
    "NearPatterns",
    "N_ACTIONS",
    "grid_moves",
    "map_tables",
    "tabulator",
]
