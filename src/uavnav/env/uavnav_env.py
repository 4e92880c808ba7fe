"""The Gymnasium environment ``uavnav/UAVNav-v0`` (docs/environment.md)."""

from __future__ import annotations

import dataclasses
import difflib
import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from uavnav.env import render
from uavnav.env.config import Cell, EnvConfig
from uavnav.env.dynamics import MapTables, tabulator
from uavnav.env.grid import N_ACTIONS, UNREACHABLE, chebyshev_mask, occupancy, shortest_path_length
from uavnav.env.layouts import RandomObstacleSampler, random_candidates
from uavnav.env.reward import N_TERMS


class UAVNavEnv(gym.Env):
    """Communication-constrained UAV navigation on an A x A grid.

    ## Description
    The UAV flies from the start ``(0, 0)`` to the goal ``(A-1, A-1)`` of a 15 x 15 grid
    (default) within ``T_max = 40`` steps, avoiding obstacles and keeping its link to a base
    station at ``(0, 0)``. The map has a fixed layout (three vertical walls with gaps and
    four horizontal bars, ``env.unwrapped.fixed_obstacles``) plus ``n_random = 6`` random
    obstacles drawn each episode outside the start and goal safe zones, redrawn until the
    shortest path stays ``2(A-1) = 28`` steps. From *UAV Trajectory Optimization via Improved
    Noisy Deep Q-Network*; the deviations from the paper are listed in the README.

    ## Action Space
    ``Discrete(5)``: ``0`` up ``(x, y+1)``, ``1`` right ``(x+1, y)``, ``2`` down ``(x, y-1)``,
    ``3`` left ``(x-1, y)``, ``4`` hover. A move off the grid leaves the UAV in place.

    ## Observation Space
    ``obs_mode="paper"`` (default), the paper's state vector, float32 in ``[0, 1]``:
    ``[x, y, ox_1, oy_1, ..., ox_I, oy_I, sigma]`` with coordinates divided by ``A-1`` and the
    obstacles in canonical order (fixed ones sorted by ``(x, y)``, then random ones sorted by
    ``(x, y)``); length ``2 + 2 I + 1 = 97`` by default. ``obs_mode="grid"``:
    ``[occupancy (A*A, index x*A + y), x/(A-1), y/(A-1), sigma]``.

    ## Starting State
    The UAV at the start cell; a new draw of the random obstacles (or the ones pinned by
    ``reset(options={"random_obstacles": [[x, y], ...]})``).

    ## Rewards
    ``R = sum_i nu_i phi_i`` over the seven normalised terms of Eq. 1 (distance to goal, move,
    time, position, remaining distance, the C4 hinge to nearby obstacles, signal), weights
    ``nu = (0.25, 0.10, 0.05, 0.10, 0.05, 0.30, 0.15)``. On reaching the goal ``R + r_goal``
    (100); on a collision ``-|R| + r_collision`` (-20, Eq. 2). Optional
    ``r_progress (d(p_{n-1}) - d(p_n)) / L`` shaping and ``- step_cost`` (ours, defaults 20 and
    0.6; both 0 give the paper's reward).

    ## Episode End
    Terminated on reaching the goal or on entering an obstacle (the observation then shows
    the UAV at the crash cell); truncated when ``max_steps`` steps pass without termination.

    ## Information
    ``position`` (x, y), ``step``, ``signal`` sigma, ``link_ok`` (sigma > sigma_min),
    ``off_grid``, ``collision``, ``is_success``, ``reward_terms`` (phi1..phi7, an array of 7;
    zeros at reset), ``shortest_path`` (BFS length on this episode's map).

    ## Arguments
    Every field of :class:`uavnav.env.config.EnvConfig`, as keyword arguments of
    ``gymnasium.make("uavnav/UAVNav-v0", ...)``, or ``config=EnvConfig(...)``; plus
    ``render_mode`` ``"rgb_array"`` or ``"ansi"``.

    ## Version History
    * v0: the initial version, defined in docs/environment.md ("Versions" lists the registered ids).
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 4}
    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The registration this env was made from (``gymnasium.make``), its
        ``max_episode_steps`` the env's own time limit, ``max_steps`` (the env truncates
        itself, so no ``TimeLimit`` wrapper is added)."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.config.max_steps)
        self._spec = value

    def __init__(
        self, config: EnvConfig | None = None, render_mode: str | None = None, **kwargs: Any
    ) -> None:
        if config is not None and kwargs:
            raise TypeError("pass either config=EnvConfig(...) or keyword arguments, not both")
        self.config = cfg = config if config is not None else EnvConfig(**_fields(kwargs))
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: must be one of {', '.join(self.metadata['render_modes'])}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode

        a = cfg.grid_size
        self.grid_size = a
        self.fixed_obstacles: list[Cell] = list(cfg.layout)
        self._fixed_occ = occupancy(self.fixed_obstacles, a)
        # the config has checked that the goal is reachable and the random obstacles fit
        self.fixed_shortest_path = shortest_path_length(self._fixed_occ, cfg.start, cfg.goal)
        self._candidates = random_candidates(self._fixed_occ, cfg.start, cfg.goal, cfg.safe_radius)
        self._safe = chebyshev_mask(a, cfg.start, max(cfg.safe_radius, 1)) | chebyshev_mask(
            a, cfg.goal, max(cfg.safe_radius, 1)
        )
        self._tabulate = tabulator(cfg)  # shared by the envs of this config
        self._moves = self._tabulate.moves
        self._sample = RandomObstacleSampler(
            self._fixed_occ,
            self._candidates,
            cfg.n_random,
            cfg.start,
            cfg.goal,
            self.fixed_shortest_path if cfg.require_shortest_path else None,
            cfg.max_draws,
        )
        # hot-path copies as Python lists: scalar indexing of lists beats numpy's (the per-map
        # tables are read with ndarray.item instead: converting them at every reset costs more)
        self._next = self._moves.next_cell.tolist()
        self._off_grid = self._moves.off_grid.tolist()
        self._scale = 1.0 / (a - 1)

        n_obstacles = len(self.fixed_obstacles) + cfg.n_random
        if cfg.obs_mode == "paper":
            obs_len = 2 + 2 * n_obstacles + 1
        else:
            obs_len = a * a + 3
        self.observation_space = spaces.Box(0.0, 1.0, shape=(obs_len,), dtype=np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)

        # per-episode state, set by reset()
        self.random_obstacles: list[Cell] = []
        self.shortest_path = self.fixed_shortest_path
        self.tables: MapTables | None = None
        self._obs = np.zeros(obs_len, dtype=np.float32)
        if cfg.obs_mode == "paper":
            fixed = np.asarray(self.fixed_obstacles, dtype=np.float64).reshape(-1) * self._scale
            self._random_slot = 2 + len(fixed)
            self._obs[2 : self._random_slot] = fixed
            self._pos_slot = 0
        else:
            self._pos_slot = a * a
        self._cell = cfg.start[0] * a + cfg.start[1]
        self._step = 0
        self._done = True
        self._trajectory: list[Cell] = []

    # ------------------------------------------------------------------ episode
    @property
    def position(self) -> Cell:
        return divmod(self._cell, self.grid_size)

    @property
    def obstacles(self) -> list[Cell]:
        """All obstacles of this episode in canonical order: fixed, then random, each sorted."""
        return self.fixed_obstacles + self.random_obstacles

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        cfg = self.config
        pinned = (options or {}).get("random_obstacles")
        if pinned is not None:
            cells = self.validate_pinned(pinned)
            drawn = np.array(cells, dtype=np.int64).reshape(-1, 2)
            occ = self._fixed_occ.copy()
            occ[drawn[:, 0], drawn[:, 1]] = True
            length = shortest_path_length(occ, cfg.start, cfg.goal)
            if length == UNREACHABLE:
                raise ValueError(
                    "options.random_obstacles: the goal is unreachable with these cells"
                )
        else:
            drawn, length = self._sample(self.np_random)
            cells = [tuple(c) for c in drawn.tolist()]
        self.random_obstacles = cells
        self.shortest_path = int(length)
        self.tables = tables = self._tabulate.with_obstacles(drawn)
        self._reward, self._collision = tables.reward, tables.collision
        self._goal, self._signal = tables.goal, tables.signal

        if cfg.obs_mode == "paper":  # the fixed obstacles' coordinates never change
            self._obs[self._random_slot : -1] = drawn.reshape(-1) * self._scale
        else:
            self._obs[: self.grid_size**2] = tables.occupancy.reshape(-1)
        self._cell = cfg.start[0] * self.grid_size + cfg.start[1]
        self._step = 0
        self._done = False
        self._trajectory = [cfg.start]
        info = self._info(off_grid=False, collision=False, success=False, terms=np.zeros(N_TERMS))
        return self._observe(), info

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise ValueError(
                f"action: must be an integer in 0..{N_ACTIONS - 1}, got {action!r}"
            ) from None
        if a != action or not 0 <= a < N_ACTIONS:
            raise ValueError(f"action: must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        c = self._cell
        nxt = self._next[c][a]
        reward = self._reward.item(c, a)
        collision = self._collision.item(c, a)
        success = self._goal.item(c, a)
        self._cell = nxt
        self._step += 1
        self._trajectory.append(divmod(nxt, self.grid_size))
        terminated = collision or success
        truncated = not terminated and self._step >= self.config.max_steps
        self._done = terminated or truncated
        info = self._info(
            off_grid=self._off_grid[c][a],
            collision=collision,
            success=success,
            terms=self.tables.terms[c, a].copy(),
        )
        return self._observe(), reward, terminated, truncated, info

    def _observe(self) -> np.ndarray:
        x, y = divmod(self._cell, self.grid_size)
        i = self._pos_slot
        self._obs[i] = x * self._scale
        self._obs[i + 1] = y * self._scale
        self._obs[-1] = self._signal.item(self._cell)
        return self._obs.copy()

    def _info(
        self, off_grid: bool, collision: bool, success: bool, terms: np.ndarray
    ) -> dict[str, Any]:
        sigma = self._signal.item(self._cell)
        return {
            "position": divmod(self._cell, self.grid_size),
            "step": self._step,
            "signal": sigma,
            "link_ok": sigma > self.config.sigma_min,
            "off_grid": off_grid,
            "collision": collision,
            "is_success": success,
            "reward_terms": terms,
            "shortest_path": self.shortest_path,
        }

    def validate_pinned(self, pinned: Any) -> list[Cell]:
        """The cells of ``options["random_obstacles"]``, checked and sorted by ``(x, y)``.

        Raises ``ValueError`` naming the rule a cell breaks (docs/environment.md, "Pinned
        obstacles"); reachability of the goal is checked by the caller, which builds the map
        anyway.
        """
        cfg = self.config
        name = "options.random_obstacles"
        try:
            raw = [list(c) for c in pinned]
        except TypeError:
            raise ValueError(f"{name}: expected a list of [x, y] integer pairs") from None
        if any(len(c) != 2 for c in raw):
            raise ValueError(f"{name}: every cell must be a pair [x, y]")
        for c in raw:
            if not all(_is_whole(v) for v in c):
                raise ValueError(f"{name}: cell {c} is not a pair of integers")
        cells = [(int(x), int(y)) for x, y in raw]
        if len(cells) != cfg.n_random:
            raise ValueError(
                f"{name}: expected exactly n_random={cfg.n_random} cells, got {len(cells)}"
            )
        if len(set(cells)) != len(cells):
            raise ValueError(f"{name}: cells must be distinct")
        a = self.grid_size
        for c in cells:
            if not (0 <= c[0] < a and 0 <= c[1] < a):
                raise ValueError(f"{name}: cell {c} lies outside the {a}x{a} grid")
            if self._fixed_occ[c]:
                raise ValueError(f"{name}: cell {c} is a fixed obstacle")
            if self._safe[c]:
                raise ValueError(
                    f"{name}: cell {c} lies in the start or goal safe zone "
                    f"(Chebyshev distance < {max(cfg.safe_radius, 1)})"
                )
        return sorted(cells)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """The episode in progress and the generator that draws the next maps, in plain types
        (for checkpoints that load with ``torch.load(weights_only=True)``); the env must have
        been reset."""
        if self.tables is None:
            raise RuntimeError("state_dict() before the first reset(): there is no episode yet")
        return {
            "np_random": self.np_random.bit_generator.state,
            "random_obstacles": [list(c) for c in self.random_obstacles],
            "cell": self._cell,
            "step": self._step,
            "done": self._done,
            "trajectory": [list(c) for c in self._trajectory],
        }

    def load_state_dict(self, state: dict[str, Any]) -> np.ndarray:
        """Go on from a :meth:`state_dict` of an env of the same config; returns the current
        observation."""
        self.reset(options={"random_obstacles": state["random_obstacles"]})  # the map's tables
        self.np_random.bit_generator.state = state["np_random"]
        self._cell, self._step = int(state["cell"]), int(state["step"])
        self._done = bool(state["done"])
        self._trajectory = [(int(x), int(y)) for x, y in state["trajectory"]]
        return self._observe()

    # ------------------------------------------------------------------ render
    @property
    def trajectory(self) -> list[Cell]:
        """Cells visited this episode, the start included."""
        return list(self._trajectory)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode= to make()")
            return None
        a, cfg = self.grid_size, self.config
        layout = (a, self.fixed_obstacles, self.random_obstacles, cfg.start, cfg.goal)
        if self.render_mode == "ansi":
            return render.ascii_map(*layout, uav=self.position, path=self.trajectory)
        signal = self.tables.signal.reshape(a, a) if self.tables is not None else None
        return render.rgb_array(
            *layout, path=self.trajectory, signal=signal, px=cfg.render_cell_pixels
        )


def _is_whole(value: Any) -> bool:
    """An integer coordinate: an int (not a bool), a numpy integer, or a whole float."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, numbers.Integral):
        return True
    return isinstance(value, numbers.Real) and float(value).is_integer()


def _fields(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` if every key is an :class:`EnvConfig` field; else one TypeError naming the
    closest field (``gymnasium.make(ENV_ID, foo=1)`` ends here)."""
    valid = [f.name for f in dataclasses.fields(EnvConfig)]
    for key in kwargs:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"the fields are {', '.join(valid)}"
            raise TypeError(f"UAVNavEnv: unknown keyword argument {key!r} ({hint})")
    return kwargs
