"""The numpy-batched vector env of ``uavnav/UAVNav-v0`` (docs/environment.md, "Vector env").

``N`` independent copies of :class:`~uavnav.env.uavnav_env.UAVNavEnv` held as arrays: the
UAV cell and step count of every sub-env, and per sub-env its map as per-cell arrays (occupancy,
and each cell's pattern of nearby obstacles, from which tables give sigma and the C4 hinge
phi6: :meth:`~uavnav.env.dynamics.MapTabulator.near_patterns`). A step gathers the ``N``
current ``(cell, action)`` outcomes and evaluates them with the expressions that
:func:`uavnav.env.dynamics.map_tables` uses to tabulate the single env's MDP
(:func:`~uavnav.env.reward.reward_terms`, :func:`~uavnav.env.reward.step_reward`; what depends
on the pair alone is tabulated once), so the rewards are the single env's to the last bit
without ``[N, C, 5]`` tables to build at every reset. Resets are batched: rejection sampling
for all sub-envs that need a map at once, where exact certificates
(:func:`~uavnav.env.grid.shortest_routes`) decide most draws and a BFS the rest. Every sub-env
keeps its own ``np.random.Generator`` and draws from it exactly what the single env draws:
sub-env ``i`` reset with seed ``s`` is the single env reset with seed ``s``, step for step. Its
``choice`` calls are computed in batches from the generator's outputs
(:class:`~uavnav.env.streams.ChoiceStreams`), each sub-env's next draw prepared ahead for many
sub-envs at once.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any, NoReturn

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from uavnav.env.config import Cell, EnvConfig, is_int
from uavnav.env.dynamics import tabulator
from uavnav.env.grid import (
    N_ACTIONS,
    UNREACHABLE,
    bfs_length_bits,
    free_bits,
    occupancy,
    shortest_routes,
)
from uavnav.env.layouts import random_candidates, too_many_draws
from uavnav.env.reward import (
    N_TERMS,
    manhattan_to_goal,
    progress_reward,
    reward_terms,
    weighted_sum,
)
from uavnav.env.streams import MAX_ROUNDS, ChoiceStreams, rows_any
from uavnav.env.uavnav_env import UAVNavEnv

#: draws="per_env": the draws prepared ahead per sub-env
QUEUE = 2


class UAVNavVectorEnv(VectorEnv):
    """``num_envs`` copies of UAVNav-v0 stepped together as numpy arrays.

    ## Description
    Exactly the per-env semantics of :class:`~uavnav.env.uavnav_env.UAVNavEnv` (its docstring
    describes the task), batched. Create it with
    ``gymnasium.make_vec("uavnav/UAVNav-v0", num_envs=N, vectorization_mode="vector_entry_point",
    **env_kwargs)`` or directly.

    ## Action Space
    ``MultiDiscrete([5] * N)``, one action per sub-env (``single_action_space`` is ``Discrete(5)``).

    ## Observation Space
    ``Box(0, 1, (N, obs_len), float32)``; row ``i`` is sub-env ``i``'s observation, as the single
    env builds it (``obs_mode="paper"`` or ``"grid"``).

    ## Starting State
    As the single env. ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` (a list gives one seed
    per sub-env, ``None`` entries keep a sub-env's generator), like ``SyncVectorEnv``.
    ``options={"random_obstacles": cells}`` pins the random obstacles of every sub-env to
    ``cells``; a list of ``num_envs`` such lists (``None`` for a random draw) pins them per
    sub-env. ``options={"reset_mask": mask}`` resets only the sub-envs where ``mask`` is True.

    With ``draws="shared"`` the random obstacles of every sub-env come from one generator of the
    vector env (``reset(seed=s)`` seeds it with ``s``), drawn for all resetting sub-envs in a few
    array operations: the same distribution (uniform over the valid draws, docs/environment.md,
    "Random obstacles"), but sub-env
    ``i`` is no longer the single env of a seed. The default ``draws="per_env"`` keeps that
    identity; it reads each sub-env's generator ahead and prepares its next draw, so it costs
    more per step at large ``N`` (``bench/env_throughput.py`` measures both).
    ``np_random`` hands the generators out where their draws left them.

    ## Rewards
    As the single env.

    ## Episode End
    As the single env, with next-step autoreset (``metadata["autoreset_mode"]`` is
    ``AutoresetMode.NEXT_STEP``, as ``SyncVectorEnv``): the step after a sub-env's episode ended
    ignores its action, resets it (a new random draw from its own generator, never the pinned
    obstacles) and returns the reset observation, reward 0, ``terminated = truncated = False``
    and the reset info.

    ## Information
    A dict of arrays with the single env's keys, each paired with a ``"_key"`` mask of the
    sub-envs that report it (the ``VectorEnv`` convention): ``position`` ``[N, 2]`` int,
    ``step``, ``signal``, ``link_ok``, ``off_grid``, ``collision``, ``is_success``,
    ``reward_terms`` ``[N, 7]``, ``shortest_path``.

    ## Arguments
    ``num_envs``, ``draws`` (``"per_env"`` or ``"shared"``, see Starting State) and every field of
    :class:`uavnav.env.config.EnvConfig` as keyword arguments, or ``config=EnvConfig(...)``.
    Rendering is not batched: use ``vectorization_mode="sync"`` for frames.

    ## Version History
    * v0: the initial version, defined in docs/environment.md ("Vector env").
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        draws: str = "per_env",
        **kwargs: Any,
    ) -> None:
        if not is_int(num_envs) or num_envs < 1:
            raise ValueError(f"num_envs: must be a positive integer, got {num_envs!r}")
        if draws not in DRAWS:
            raise ValueError(f"draws: must be one of {', '.join(DRAWS)}, got {draws!r}")
        self.draws = draws
        if render_mode is not None:
            raise ValueError(
                f"render_mode: the vector env does not render, got {render_mode!r}; "
                "use gymnasium.make_vec(..., vectorization_mode='sync') for frames"
            )
        # The single env validates the config and the layout; it also checks pinned obstacles.
        self._single = single = UAVNavEnv(config, **kwargs)
        self.config = cfg = single.config
        self.num_envs = n = int(num_envs)
        self.render_mode = None
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)

        a = cfg.grid_size
        n_cells = a * a
        self.grid_size = a
        self.fixed_obstacles: list[Cell] = single.fixed_obstacles
        self.fixed_shortest_path = single.fixed_shortest_path
        self._fixed_occ = occupancy(self.fixed_obstacles, a)
        self._candidates = random_candidates(self._fixed_occ, cfg.start, cfg.goal, cfg.safe_radius)
        self._candidate_cells = self._candidates[:, 0] * a + self._candidates[:, 1]  # flat
        self._required = self.fixed_shortest_path if cfg.require_shortest_path else None
        self._start_cell = cfg.start[0] * a + cfg.start[1]
        self._goal_cell = cfg.goal[0] * a + cfg.goal[1]
        self._scale = 1.0 / (a - 1)

        self._tabulate = tabulator(cfg)  # the config's tables, shared with its single envs
        # map-independent parts of the transition, flat over (cell, action): index c * 5 + a
        moves = self._tabulate.moves
        self._x, self._y = moves.x, moves.y
        self._next = nxt = moves.next_cell.reshape(-1)
        self._off_grid = moves.off_grid.reshape(-1)
        # what a step's reward takes from its (cell, action) pair alone, with step_reward's
        # functions: phi1..phi5 (phi6, phi7 are the map's, filled in per step) and the
        # progress shaping
        self._pair_terms = reward_terms(
            self._x[nxt], self._y[nxt], moves.moved.reshape(-1), 0.0, cfg.sigma_min, cfg
        )
        to_goal = manhattan_to_goal(self._x, self._y, cfg)
        self._pair_progress = progress_reward(np.repeat(to_goal, N_ACTIONS), to_goal[nxt], cfg)
        self._weights = w = np.asarray(cfg.reward_weights, dtype=np.float64)
        self._pair_reward = weighted_sum(self._pair_terms[:, :5], w[:5])  # continued per step
        self._xy = np.stack((self._x, self._y), axis=1)  # info["position"] per cell
        self._pos_obs = (self._xy * self._scale).astype(np.float32)  # its observation
        # sigma and phi6 of a sub-env's map: by each cell's pattern of nearby obstacles (small
        # ints, tables by pattern) where there are few offsets, else as float arrays per cell
        self._patterns = self._tabulate.near_patterns()
        if self._patterns is None:
            fixed_tables = self._tabulate.with_obstacles(np.zeros((0, 2), dtype=np.int64))
            self._fixed_signal, self._fixed_hinge = fixed_tables.signal, fixed_tables.hinge
        else:
            # an obstacle at cell q sets bit j at cell q - offsets[j]; the spare cell n_cells
            # takes the offsets that leave the grid
            offsets = self._patterns.offsets
            self._near_cell = np.full((n_cells, len(offsets)), n_cells, dtype=np.int64)
            self._near_bit = np.zeros((n_cells, len(offsets)), dtype=np.uint16)
            for j, (dx, dy) in enumerate(offsets):
                px, py = self._x - dx, self._y - dy
                inside = (px >= 0) & (px < a) & (py >= 0) & (py < a)
                self._near_cell[inside, j] = px[inside] * a + py[inside]
                self._near_bit[inside, j] = 1 << j
            self._fixed_pattern = np.append(self._patterns.fixed, 0).astype(np.uint16)
        # draws="shared" draws with replacement and rejects repeats while most draws are free
        # of them (P(no repeat) ~ exp(-n^2 / 2K) > 0.6), else random keys per candidate
        n_rand, n_cand = cfg.n_random, len(self._candidates)
        self._draw_with_replacement = n_rand * (n_rand - 1) <= n_cand
        # the layout's route certificates (computed once per map, as for the single env)
        self._route_bits, self._on_every_route = shortest_routes(
            self._fixed_occ, cfg.start, cfg.goal
        )
        self._all_routes = np.bitwise_or.reduce(self._route_bits)
        self._free_bits = free_bits(self._fixed_occ)  # the bitboard BFS's grid

        # per-sub-env state
        # draws="per_env": each sub-env's generator, its choice calls computed in batches
        self._streams = ChoiceStreams(n, len(self._candidates), cfg.n_random)
        # and each sub-env's next draw, prepared ahead for many at once (_prepare)
        self._queued = np.zeros(n, dtype=np.int64)  # draws prepared, up to QUEUE
        self._head = np.zeros(n, dtype=np.int64)  # the slot of the next one (a ring)
        self._next_cells = np.zeros((n, QUEUE, cfg.n_random, 2), dtype=np.int64)
        self._next_lengths = np.zeros((n, QUEUE), dtype=np.int64)
        self._next_tries = np.zeros((n, QUEUE), dtype=np.int64)
        self._prepare_at = max(1, n // 2)  # draws missing from the queues
        self._shared_rng: np.random.Generator | None = None  # draws="shared"
        self._shared_seed: int | None = None
        self._rng_seeds: list[int | None] = [None] * n
        self._cell = np.full(n, self._start_cell, dtype=np.int64)
        self._step = np.zeros(n, dtype=np.int64)
        self._ready = np.zeros(n, dtype=bool)
        self._autoreset = np.zeros(n, dtype=bool)
        self._random = np.zeros((n, cfg.n_random, 2), dtype=np.int64)
        self._shortest = np.full(n, self.fixed_shortest_path, dtype=np.int64)
        self._occ = np.zeros((n, n_cells), dtype=bool)
        self._row_cell = np.arange(n, dtype=np.int64) * n_cells  # flat index of row i, cell 0
        if self._patterns is None:
            self._signal = np.zeros((n, n_cells), dtype=np.float64)
            self._hinge = np.zeros((n, n_cells), dtype=np.float64)
        else:
            self._pattern = np.zeros((n, n_cells + 1), dtype=np.uint16)
            self._row_pattern = np.arange(n, dtype=np.int64) * (n_cells + 1)

        # the observation's columns: the UAV's position and sigma change every step, the map's
        # (random obstacles, or the occupancy grid) at resets, the fixed obstacles never
        self._obs_len = self.single_observation_space.shape[0]
        if cfg.obs_mode == "paper":
            self._pos_slot = 0
            n_fixed = 2 * len(self.fixed_obstacles)
            fixed_slot = slice(2, 2 + n_fixed)
            fixed = np.asarray(self.fixed_obstacles, dtype=np.float64).reshape(-1) * self._scale
            # a whole row with the fixed obstacles in place: one contiguous write per step
            self._fixed_obs = np.zeros(self._obs_len, dtype=np.float32)
            self._fixed_obs[fixed_slot] = fixed
            self._map_slot = slice(2 + n_fixed, self._obs_len - 1)
        else:
            self._pos_slot = n_cells
            self._fixed_obs = None
            self._map_slot = slice(0, n_cells)
        width = self._map_slot.stop - self._map_slot.start
        self._map_obs = np.zeros((n, width), dtype=np.float32)

    # ------------------------------------------------------------------ state
    @property
    def np_random(self) -> tuple[np.random.Generator, ...] | np.random.Generator:
        """Each sub-env's generator (created with a random seed where none is set yet); with
        ``draws="shared"`` the one generator."""
        if self.draws == "shared":
            return self._shared()
        return tuple(self._rng(i) for i in range(self.num_envs))

    @property
    def np_random_seed(self) -> tuple[int | None, ...] | int | None:
        """Each sub-env's seed, as ``gymnasium.Env.np_random_seed``; with ``draws="shared"`` the
        shared generator's."""
        if self.draws == "shared":
            self._shared()
            return self._shared_seed
        for i in np.flatnonzero(~self._streams.has_generator).tolist():
            self._new_rng(i)
        return tuple(self._rng_seeds)

    @property
    def random_obstacles(self) -> np.ndarray:
        """``[N, n_random, 2]`` this episode's random obstacles per sub-env, sorted by (x, y)."""
        return self._random.copy()

    @property
    def shortest_path(self) -> np.ndarray:
        """``[N]`` BFS length of this episode's map per sub-env."""
        return self._shortest.copy()

    @property
    def position(self) -> np.ndarray:
        """``[N, 2]`` the UAV's (x, y) per sub-env."""
        return np.stack((self._x[self._cell], self._y[self._cell]), axis=1)

    @property
    def occupancy(self) -> np.ndarray:
        """``[N, A, A]`` bool: each sub-env's map, fixed and random obstacles."""
        return self._occ.reshape(self.num_envs, self.grid_size, self.grid_size).copy()

    @property
    def signal_field(self) -> np.ndarray:
        """``[N, A, A]`` sigma at every cell of each sub-env's map."""
        n, a = self.num_envs, self.grid_size
        if self._patterns is None:
            return self._signal.reshape(n, a, a).copy()
        cells = np.broadcast_to(np.arange(a * a), (n, a * a))
        return self._fields(cells, np.arange(n)[:, None])[0].reshape(n, a, a)

    def _fields(
        self, cells: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """sigma and phi6 at ``cells`` (flat), one per sub-env or for the sub-envs ``rows``."""
        if self._patterns is None:
            at = (self._row_cell if rows is None else self._row_cell[rows]) + cells
            return self._signal.take(at), self._hinge.take(at)
        at = (self._row_pattern if rows is None else self._row_pattern[rows]) + cells
        pattern = self._pattern.take(at)
        sigma = self._patterns.path_loss.take(cells) * self._patterns.attenuation.take(pattern)
        return sigma, self._patterns.hinge.take(pattern)

    def _rng(self, i: int) -> np.random.Generator:
        """Sub-env ``i``'s generator, where its draws left it (created if there is none), to
        hand out or draw from directly."""
        if self._streams.generators[i] is None:
            self._new_rng(i)
        self._queued[i] = 0  # it may be drawn from: its prepared draws are void
        return self._streams.generator(i)

    def _new_rng(self, i: int, seed: int | None = None) -> None:
        """Seed sub-env ``i``'s generator (a random seed for None), as ``gymnasium.Env``."""
        generator, self._rng_seeds[i] = seeding.np_random(seed)
        self._streams.set_generator(i, generator)
        self._queued[i] = 0

    def _shared(self) -> np.random.Generator:
        if self._shared_rng is None:
            self._shared_rng, self._shared_seed = seeding.np_random()
        return self._shared_rng

    # ------------------------------------------------------------------ episode
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ):
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, numbers.Integral):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(
                    f"seed: a list of seeds must have num_envs={n} entries, got {len(seeds)}"
                )
        options = options or {}
        mask = options.get("reset_mask")
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
            raise ValueError(
                f"options.reset_mask: expected a bool numpy array of shape ({n},), got {mask!r}"
            )
        elif not mask.any():
            raise ValueError("options.reset_mask: must select at least one sub-env")
        ids = np.flatnonzero(mask)

        if self.draws == "shared":
            if seed is not None and not isinstance(seed, numbers.Integral):
                raise ValueError(
                    "seed: with draws='shared' the sub-envs share one generator; pass one int, "
                    f"got {seed!r}"
                )
            if seed is not None:
                self._shared_rng, self._shared_seed = seeding.np_random(int(seed))
        else:
            for i in ids:
                if seeds[i] is not None:  # as gymnasium.Env.reset(seed=...)
                    self._new_rng(i, seeds[i])
        pinned = self._pinned_cells(options.get("random_obstacles"), ids)
        self._reset_envs(ids, pinned)
        self._autoreset[ids] = False
        sigma = self._fields(self._cell)[0]
        obs = self._observe(sigma)
        false = np.zeros(n, dtype=bool)
        info = self._info(sigma, false, false, false, np.zeros((n, N_TERMS)), mask)
        return obs, info

    def step(self, actions):
        if not self._ready.all():
            raise RuntimeError("step() called before every sub-env was reset; call reset() first")
        act = self._check_actions(actions)
        cfg = self.config
        pair = self._cell * N_ACTIONS + act
        nxt = self._next.take(pair)
        at_next = self._row_cell + nxt
        # map_tables' expressions (reward_terms, step_reward) for the N current pairs instead of
        # every (cell, action), with the pair's own parts read from the tables built at init
        collision = self._occ.take(at_next)
        success = (nxt == self._goal_cell) & ~collision
        off_grid = self._off_grid.take(pair)
        sigma, hinge = self._fields(nxt)
        phi7 = sigma - cfg.sigma_min
        terms = self._pair_terms.take(pair, axis=0)
        terms[:, 5], terms[:, 6] = hinge, phi7
        w = self._weights
        reward = self._pair_reward.take(pair) + hinge * w[5] + phi7 * w[6]
        if np.count_nonzero(success):
            reward[success] += cfg.r_goal
        if np.count_nonzero(collision):
            reward[collision] = -np.abs(reward[collision]) + cfg.r_collision
        reward += self._pair_progress.take(pair)
        reward -= cfg.step_cost
        self._step += 1
        self._cell = nxt
        terminated = collision | success
        truncated = ~terminated & (self._step >= cfg.max_steps)

        if np.count_nonzero(self._autoreset):  # next-step autoreset, as SyncVectorEnv
            ids = np.flatnonzero(self._autoreset)
            self._reset_envs(ids)
            reward[ids] = 0.0
            for flag in (terminated, truncated, collision, success, off_grid):
                flag[ids] = False
            terms[ids] = 0.0
            sigma[ids] = self._fields(self._cell[ids], ids)[0]
        self._autoreset = terminated | truncated
        obs = self._observe(sigma)
        info = self._info(sigma, off_grid, collision, success, terms, None)
        return obs, reward, terminated, truncated, info

    def _check_actions(self, actions: Any) -> np.ndarray:
        act = np.asarray(actions)
        if act.shape != (self.num_envs,):
            raise ValueError(f"actions: expected shape ({self.num_envs},), got {act.shape}")
        if act.dtype.kind not in "iu":
            if act.dtype.kind != "f" or not np.all(np.floor(act) == act):
                raise ValueError(f"actions: must be integers in 0..{N_ACTIONS - 1}, got {act!r}")
        act = act.astype(np.int64, copy=False)
        bad = act.view(np.uint64) >= N_ACTIONS  # negative ones too
        if np.count_nonzero(bad):
            act = act.copy()  # the caller's array stays as it was
            wrong = bad & ~self._autoreset  # a sub-env about to autoreset ignores its action
            if wrong.any():
                i = int(np.flatnonzero(wrong)[0])
                raise ValueError(
                    f"actions: must be integers in 0..{N_ACTIONS - 1}, got "
                    f"{actions[i]!r} for sub-env {i}"
                )
            act[bad] = 0
        return act

    def _observe(self, sigma: np.ndarray) -> np.ndarray:
        """A new ``[N, obs_len]`` array of the observations, the single env's layout."""
        obs = np.empty((self.num_envs, self._obs_len), dtype=np.float32)
        if self._fixed_obs is not None:
            obs[...] = self._fixed_obs
        obs[:, self._map_slot] = self._map_obs
        i = self._pos_slot
        obs[:, i : i + 2] = self._pos_obs.take(self._cell, axis=0)
        obs[:, -1] = sigma
        return obs

    def _info(
        self,
        sigma: np.ndarray,
        off_grid: np.ndarray,
        collision: np.ndarray,
        success: np.ndarray,
        terms: np.ndarray,
        mask: np.ndarray | None,
    ) -> dict[str, Any]:
        values = {
            "position": self._xy.take(self._cell, axis=0),
            "step": self._step.copy(),
            "signal": sigma,
            "link_ok": sigma > self.config.sigma_min,
            "off_grid": off_grid,
            "collision": collision,
            "is_success": success,
            "reward_terms": terms,
            "shortest_path": self._shortest.copy(),
        }
        everyone = mask is None or mask.all()
        # each key's mask of the sub-envs that report it: rows of one array, one per key
        masks = np.ones((len(values), self.num_envs), dtype=bool) if everyone else None
        info: dict[str, Any] = {}
        for j, (key, value) in enumerate(values.items()):
            if not everyone:  # as VectorEnv._add_info: zeros where a sub-env did not report
                value[~mask] = 0
            info[key] = value
            info[f"_{key}"] = masks[j] if everyone else mask.copy()
        return info

    # ------------------------------------------------------------------ maps
    def _pinned_cells(self, pinned: Any, ids: np.ndarray) -> list[list[Cell] | None]:
        """Per reset sub-env: its validated pinned cells, or None for a random draw."""
        if pinned is None:
            return [None] * len(ids)
        if _is_per_env(pinned):
            if len(pinned) != self.num_envs:
                raise ValueError(
                    f"options.random_obstacles: a list per sub-env must have "
                    f"num_envs={self.num_envs} entries, got {len(pinned)}"
                )
            return [
                None if pinned[i] is None else self._single.validate_pinned(pinned[i]) for i in ids
            ]
        cells = self._single.validate_pinned(pinned)
        return [cells] * len(ids)

    def _path_lengths(self, flat: np.ndarray, skip: np.ndarray | None = None) -> np.ndarray:
        """``[K]`` BFS start-goal length of the fixed layout plus obstacles at each row of the
        flat cells ``flat`` (``[K, n]``, ``x * A + y``); rows ``skip`` get the fixed layout's
        length, not computed.

        Obstacles only lengthen paths, so where one of the fixed layout's shortest routes avoids
        every cell of a row, the length is the fixed layout's: exact, and no BFS for that row
        (about 99% of the accepted draws on the default map).
        """
        a = self.grid_size
        routes = self._route_bits[flat]
        blocked = np.zeros(len(flat), dtype=np.uint64)  # the rows' unions, column by column
        for j in range(routes.shape[1]):
            np.bitwise_or(blocked, routes[:, j], out=blocked)
        needs_bfs = blocked == self._all_routes
        if skip is not None:
            needs_bfs &= ~skip
        lengths = np.full(len(flat), self.fixed_shortest_path, dtype=np.int64)
        rows = np.flatnonzero(needs_bfs)
        if len(rows):  # a bitboard BFS per row, as RandomObstacleSampler
            w = a + 1
            start, goal = self.config.start, self.config.goal
            bits = (flat[rows] + flat[rows] // a).tolist()  # x * (A + 1) + y
            for row, row_bits in zip(rows.tolist(), bits, strict=True):
                free = self._free_bits
                for bit in row_bits:
                    free &= ~(1 << bit)
                lengths[row] = bfs_length_bits(
                    free, start[0] * w + start[1], goal[0] * w + goal[1], w
                )
        return lengths

    def _random_maps(self, env_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Random obstacles and path lengths for the sub-envs ``env_ids``: the single env's
        rejection draw (:meth:`_draw_rounds`, :meth:`_draw_random`). With ``draws="per_env"``
        most sub-envs take the draw prepared
        for them ahead (:meth:`_prepare`, computed for many sub-envs at once); their
        generators move on only now."""
        if self.draws == "shared" or not self._streams.batched:
            return self._draw_rounds(env_ids, self.config.max_draws)
        cfg = self.config
        cells = np.empty((len(env_ids), cfg.n_random, 2), dtype=np.int64)
        lengths = np.empty(len(env_ids), dtype=np.int64)
        ready = self._queued[env_ids] > 0
        take = env_ids[ready]
        slot = self._head[take]
        cells[ready] = self._next_cells[take, slot]
        lengths[ready] = self._next_lengths[take, slot]
        self._streams.consume(take, self._next_tries[take, slot])
        self._head[take] = (slot + 1) % QUEUE
        self._queued[take] -= 1
        if not ready.all():
            cells[~ready], lengths[~ready] = self._draw_random(env_ids[~ready])
        if QUEUE * self.num_envs - self._queued.sum() >= self._prepare_at:
            self._prepare(np.flatnonzero(self._queued < QUEUE))
        return cells, lengths

    def _prepare(self, env_ids: np.ndarray) -> None:
        """Fill the queues of the sub-envs ``env_ids`` with their next draws, ahead of their
        resets (where a 32-bit draw is rejected, the queue stops: the reset draws itself)."""
        while len(env_ids):
            queued, head = self._queued[env_ids], self._head[env_ids]
            skip = np.zeros(len(env_ids), dtype=np.int64)  # tries the queue already read
            for j in range(QUEUE - 1):
                tries = self._next_tries[env_ids, (head + j) % QUEUE]
                skip += np.where(j < queued, tries, 0)
            drawn, length, used, found, exact = self._draw_ahead(
                env_ids, np.zeros_like(env_ids), skip
            )
            ok = found & exact
            ids, slot = env_ids[ok], (head[ok] + queued[ok]) % QUEUE
            self._next_cells[ids, slot], self._next_lengths[ids, slot] = drawn[ok], length[ok]
            self._next_tries[ids, slot] = used[ok]
            self._queued[ids] += 1
            env_ids = ids[self._queued[ids] < QUEUE]

    def _draw_random(self, env_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``draws="per_env"``: the single env's rejection draw (``RandomObstacleSampler``)
        for many sub-envs at once, ``[k, n_random, 2]`` cells and ``[k]`` path lengths. Each
        sub-env draws from its own generator exactly what the single env draws
        (:meth:`_draw_ahead`), its generator then moved on past the tries its draw took.
        """
        cfg, streams = self.config, self._streams
        k = len(env_ids)
        cells = np.empty((k, cfg.n_random, 2), dtype=np.int64)
        lengths = np.empty(k, dtype=np.int64)
        pending = np.arange(k)
        tries = np.zeros(k, dtype=np.int64)
        while len(pending):
            ids = env_ids[pending]
            drawn, length, used, found, exact = self._draw_ahead(ids, tries[pending])
            streams.consume(ids[exact], used[exact])
            tries[pending[exact]] += used[exact]
            cells[pending[found]], lengths[pending[found]] = drawn[found], length[found]
            for row in pending[~exact].tolist():  # a rejected 32-bit draw: the real calls
                found_one = self._draw_rounds(env_ids[row : row + 1], cfg.max_draws - tries[row])
                cells[row], lengths[row] = found_one[0][0], found_one[1][0]
            pending = pending[exact & ~found]  # all MAX_ROUNDS tries ahead rejected: more
        return cells, lengths

    def _draw_ahead(
        self, env_ids: np.ndarray, tries: np.ndarray, skip: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``draws="per_env"``: each sub-env's next draw, computed from its generator's
        outputs without moving the generator on
        (:class:`~uavnav.env.streams.ChoiceStreams`): 1, 2, 4, ... tries ahead per pass (4,
        8, ... for a few sub-envs), all checked at once. ``tries`` counts the sub-envs' tries
        so far (``max_draws`` bounds them); the draw starts ``skip`` tries on (those of the
        draws queued before it). Returns the cells ``[k, n_random, 2]``, path
        lengths ``[k]``, the tries each read ``[k]``, and ``[k]`` bool: found (the draw is the
        cells and lengths; else every try up to ``MAX_ROUNDS`` was rejected) and exact (False:
        a 32-bit draw was rejected, nothing of that row is the generator's).
        """
        cfg, streams = self.config, self._streams
        k, n_random = len(env_ids), cfg.n_random
        for i in env_ids[~streams.has_generator[env_ids]].tolist():
            self._new_rng(i)
        cells = np.empty((k, n_random, 2), dtype=np.int64)
        lengths = np.empty(k, dtype=np.int64)
        used = np.zeros(k, dtype=np.int64)
        found = np.zeros(k, dtype=bool)
        exact = np.ones(k, dtype=bool)
        offset = np.zeros(k, dtype=np.int64) if skip is None else skip
        pending = np.arange(k)[offset < MAX_ROUNDS]
        ahead = 1 if k > 64 else 4  # a few sub-envs: check more tries in one pass
        while len(pending):
            read = offset[pending] + used[pending]
            ahead = min(ahead, MAX_ROUNDS - int(read.max()))
            idx, ok_bits = streams.choices(env_ids[pending], ahead, skip=read)
            exact[pending[~ok_bits]] = False
            pending, idx = pending[ok_bits], idx[ok_bits]
            length, ok = self._accept(self._candidate_cells[idx].reshape(-1, n_random))
            ok = ok.reshape(len(pending), ahead)
            ok &= (tries[pending] + used[pending])[:, None] + np.arange(ahead) < cfg.max_draws
            hit = rows_any(ok)
            first = ok.argmax(axis=1)
            at = np.flatnonzero(hit), first[hit]
            cells[pending[hit]] = self._candidates[idx[at]]
            lengths[pending[hit]] = length.reshape(len(hit), ahead)[at]
            used[pending] += np.where(hit, first + 1, ahead)
            found[pending[hit]] = True
            pending = pending[~hit]
            if (tries[pending] + used[pending] >= cfg.max_draws).any():
                self._too_many_draws()
            pending = pending[offset[pending] + used[pending] < MAX_ROUNDS]
            ahead *= 2
        return cells, lengths, used, found, exact

    def _draw_rounds(self, env_ids: np.ndarray, max_tries: int) -> tuple[np.ndarray, np.ndarray]:
        """The rejection draw one try per round for all sub-envs still drawing, up to
        ``max_tries`` rounds. With ``draws="per_env"`` each sub-env calls its own generator's
        ``choice``; with ``"shared"`` every row of a round comes from the one generator:
        ``n_random`` uniform candidates, a row that repeats one rejected (uniform subsets once
        accepted), or for large ``n_random`` the ``n_random`` smallest of uniform keys per
        candidate."""
        cfg = self.config
        n_random, n_candidates = cfg.n_random, len(self._candidates)
        cells = np.empty((len(env_ids), n_random, 2), dtype=np.int64)
        lengths = np.empty(len(env_ids), dtype=np.int64)
        pending = np.arange(len(env_ids))
        shared = self._shared() if self.draws == "shared" else None
        rngs = [self._rng(i) for i in env_ids.tolist()] if shared is None else []
        for _ in range(max_tries):
            repeats = None
            if shared is None:
                idx = np.empty((len(pending), n_random), dtype=np.int64)
                for row, j in enumerate(pending.tolist()):
                    idx[row] = rngs[j].choice(n_candidates, size=n_random, replace=False)
            else:
                # half as many rows again as sub-envs waiting: most get a map in one round
                rows = len(pending) + len(pending) // 2 + 1
                if self._draw_with_replacement:
                    # uniform n-tuples; one with a repeated cell is rejected below like a
                    # blocked draw, so the accepted ones are uniform subsets
                    idx = shared.integers(0, n_candidates, size=(rows, n_random))
                else:
                    keys = shared.random((rows, n_candidates))
                    idx = np.argpartition(keys, n_random - 1, axis=1)[:, :n_random]
            idx.sort(axis=1)  # candidates are sorted, so this sorts the cells
            if shared is not None and self._draw_with_replacement:
                repeats = (idx[:, 1:] == idx[:, :-1]).any(axis=1)
            length, ok = self._accept(self._candidate_cells[idx], repeats)
            drawn = self._candidates[idx]
            if shared is None:
                cells[pending[ok]] = drawn[ok]
                lengths[pending[ok]] = length[ok]
                pending = pending[~ok]
            else:  # the accepted rows in order, to the sub-envs in order
                good = np.flatnonzero(ok)[: len(pending)]
                cells[pending[: len(good)]] = drawn[good]
                lengths[pending[: len(good)]] = length[good]
                pending = pending[len(good) :]
            if len(pending) == 0:
                return cells, lengths
        self._too_many_draws()

    def _accept(
        self, flat: np.ndarray, rejected: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``[K]`` path lengths of the draws ``flat`` (``[K, n_random]`` flat cells; not
        computed for the rows certainly rejected) and ``[K]`` whether each is accepted; rows
        ``rejected`` are not."""
        rejected = np.zeros(len(flat), dtype=bool) if rejected is None else rejected
        if self._required is not None:  # certainly rejected: no BFS
            rejected = rejected | rows_any(self._on_every_route[flat])
        length = self._path_lengths(flat, skip=rejected)
        ok = ~rejected & (length != UNREACHABLE)
        if self._required is not None:
            ok &= length == self._required
        return length, ok

    def _too_many_draws(self) -> NoReturn:
        too_many_draws(self.config.max_draws, self.config.n_random, self._required)

    def _reset_envs(self, ids: np.ndarray, pinned: list[list[Cell] | None] | None = None) -> None:
        """New maps for the sub-envs ``ids`` (pinned cells or random draws; ``None``: all
        random), UAVs at the start."""
        cfg = self.config
        k = len(ids)
        cells = np.empty((k, cfg.n_random, 2), dtype=np.int64)
        lengths = np.empty(k, dtype=np.int64)
        is_pinned = np.zeros(k, dtype=bool)
        if pinned is not None:
            is_pinned = np.array([p is not None for p in pinned], dtype=bool)
        if is_pinned.any():
            rows = np.flatnonzero(is_pinned)
            given = np.array([pinned[j] for j in rows], dtype=np.int64)
            given = given.reshape(len(rows), cfg.n_random, 2)
            length = self._path_lengths(given[..., 0] * self.grid_size + given[..., 1])
            if (length == UNREACHABLE).any():
                i = int(ids[rows[np.flatnonzero(length == UNREACHABLE)[0]]])
                raise ValueError(
                    "options.random_obstacles: the goal is unreachable with these "
                    f"cells (sub-env {i})"
                )
            cells[rows], lengths[rows] = given, length
        if not is_pinned.all():
            rows = np.flatnonzero(~is_pinned)
            cells[rows], lengths[rows] = self._random_maps(ids[rows])

        at = cells[..., 0] * self.grid_size + cells[..., 1]  # [k, n_random] flat cells
        self._occ[ids] = self._fixed_occ.reshape(-1)
        self._occ.reshape(-1)[(self._row_cell[ids][:, None] + at).reshape(-1)] = True
        if self._patterns is not None:
            # the fixed layout's patterns plus each random obstacle's bits near it: a sum, as
            # no two obstacles (fixed or random) share a cell, so none sets a bit twice
            self._pattern[ids] = self._fixed_pattern
            near = self._row_pattern[ids][:, None, None] + self._near_cell[at]
            bits = self._near_bit[at]
            np.add.at(self._pattern.reshape(-1), near.reshape(-1), bits.reshape(-1))
        else:
            # sigma and phi6 per cell, as map_tables computes them: the fixed layout's, then
            # the cells near a random obstacle
            changed, signal, hinge = self._tabulate.near_fields(cells)
            rows = ids[:, None]
            self._signal[ids] = self._fixed_signal
            self._signal[rows, changed] = signal
            self._hinge[ids] = self._fixed_hinge
            self._hinge[rows, changed] = hinge
        self._random[ids] = cells
        self._shortest[ids] = lengths
        self._cell[ids] = self._start_cell
        self._step[ids] = 0
        self._ready[ids] = True
        if cfg.obs_mode == "paper":
            self._map_obs[ids] = cells.reshape(k, -1) * self._scale
        else:
            self._map_obs[ids] = self._occ[ids]


def _is_sequence(value: Any) -> bool:
    return isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes))


def _is_per_env(pinned: Any) -> bool:
    """True for a list of per-sub-env cell lists (or None), False for one list of cells."""
    if not _is_sequence(pinned) or len(pinned) == 0:
        return False
    return all(p is None or (_is_sequence(p) and all(_is_sequence(c) for c in p)) for p in pinned)


#: the vector env's ways to draw random obstacles (``UAVNavVectorEnv(draws=...)``)
DRAWS = ("per_env", "shared")

__all__ = ["DRAWS", "UAVNavVectorEnv", "shortest_routes"]
