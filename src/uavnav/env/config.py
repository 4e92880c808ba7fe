"""Typed, frozen, validated configuration of the UAVNav environment (docs/environment.md).

The defaults are the shipped task (every field and its default: docs/environment.md,
"Configuration"); every field is a keyword argument of ``gymnasium.make("uavnav/UAVNav-v0",
...)``. A bad value raises ``ValueError`` (or
``TypeError`` for a wrong type) with a message that names the field.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from uavnav.env.grid import UNREACHABLE, occupancy, shortest_path_length
from uavnav.env.layouts import default_layout, random_candidates

Cell = tuple[int, int]

#: The seven reward weights nu_1..nu_7 (docs/environment.md, "Reward"): phi6 (safety) highest.
DEFAULT_REWARD_WEIGHTS: tuple[float, ...] = (0.25, 0.10, 0.05, 0.10, 0.05, 0.30, 0.15)

OBS_MODES = ("paper", "grid")

#: Smallest grid for which the three-wall layout keeps the start and goal safe zones free.
MIN_GRID_SIZE = 10


def _fail(name: str, message: str) -> ValueError:
    return ValueError(f"env.{name}: {message}")


def _as_cell(name: str, value: Any, grid_size: int) -> Cell:
    if (
        not isinstance(value, Sequence)
        or isinstance(value, str)
        or len(value) != 2
        or not all(is_int(v) for v in value)
    ):
        raise TypeError(f"env.{name}: expected a cell [x, y] of two integers, got {value!r}")
    x, y = int(value[0]), int(value[1])
    if not (0 <= x < grid_size and 0 <= y < grid_size):
        raise _fail(name, f"cell ({x}, {y}) lies outside the {grid_size}x{grid_size} grid")
    return (x, y)


def is_int(value: Any) -> bool:
    """An integer that is not a bool (TOML and JSON give both)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """A real number that is not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def as_float(value: Any) -> float:
    """``float(value)`` of a real number, an integer beyond the largest float as +-inf (which
    the checks refuse as not finite) instead of an ``OverflowError``."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


@dataclass(frozen=True)
class EnvConfig:
    """Every parameter of UAVNav-v0; the defaults are the shipped task (docs/environment.md)."""

    grid_size: int = 15
    """A: the grid has A x A cells (docs/environment.md, "Grid and coordinates")."""
    max_steps: int = 40
    """T_max: the episode is truncated after this many steps (docs/environment.md, "Episode
    end")."""
    start: Cell | None = None
    """Start cell; None means (0, 0)."""
    goal: Cell | None = None
    """Goal cell; None means (A-1, A-1)."""
    base_station: Cell | None = None
    """Base-station cell b of the signal model; None means (0, 0)."""
    n_random: int = 6
    """Random obstacles drawn each episode outside the safe zones (docs/environment.md, "Random
    obstacles")."""
    require_shortest_path: bool = True
    """Redraw random obstacles until the shortest path equals the fixed layout's (2(A-1));
    with False only reachability of the goal is required."""
    max_draws: int = 10_000
    """Give up drawing random obstacles after this many rejected draws."""
    safe_radius: int = 2
    """Random obstacles keep a Chebyshev distance of at least this to the start and the goal."""
    layout_seed: int = 0
    """Seed of the generated fixed layout for grid sizes other than 15."""
    fixed_obstacles: tuple[Cell, ...] | None = None
    """Replace the fixed layout with these cells; None means the paper layout (A=15) or the
    generated one (other A)."""
    beta: float = 2.5
    """Path-loss exponent of the signal model, Eq. 3."""
    kappa: float = 0.7
    """Attenuation factor per obstacle within D_min of the UAV (docs/environment.md, "Signal
    model")."""
    d_min: float = 2.5
    """D_min: squared-distance threshold of constraint C4 and of the attenuation count."""
    sigma_min: float = 0.0
    """sigma_min: the link is up when sigma > sigma_min (paper's Table I)."""
    reward_weights: tuple[float, ...] = DEFAULT_REWARD_WEIGHTS
    """nu_1..nu_7 of Eq. 1: seven weights in [0, 1] summing to 1."""
    r_goal: float = 100.0
    """Bonus added on reaching the goal."""
    r_collision: float = -20.0
    """Penalty added on a collision (Eq. 2: R_n = -|R| + r_collision)."""
    r_progress: float = 20.0
    """Potential-based progress shaping: r_progress * (d(p_{n-1}) - d(p_n)) / L (ours; 0 is
    the paper's reward). The default gives the per-step reward a direction, without which no
    agent learns to reach the goal (docs/decisions.md)."""
    step_cost: float = 0.6
    """Subtracted from every step's reward (ours; 0 is the paper's reward). The default takes
    back what the shaping adds along a shortest path (28 x 0.6 = 16.8 of 20), keeping the
    optimal return near 100 (docs/environment.md, "Calibration")."""
    obs_mode: str = "paper"
    """'paper': the paper's state vector s_n; 'grid': occupancy grid plus position and signal."""
    render_cell_pixels: int = 24
    """Size of one grid cell in rgb_array renders."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # the annotation is the type a TOML value must have
            name, value = f.name, getattr(self, f.name)
            if f.type == "int":
                if not is_int(value):
                    raise TypeError(f"env.{name}: expected an integer, got {value!r}")
                object.__setattr__(self, name, int(value))
            elif f.type == "float":
                if not is_real(value):
                    raise TypeError(f"env.{name}: expected a number, got {value!r}")
                if not math.isfinite(as_float(value)):
                    raise _fail(name, f"must be finite, got {as_float(value)}")
                object.__setattr__(self, name, float(value))
            elif f.type == "bool" and not isinstance(value, bool):
                raise TypeError(f"env.{name}: expected true or false, got {value!r}")

        a = self.grid_size
        if a < MIN_GRID_SIZE:
            raise _fail("grid_size", f"must be at least {MIN_GRID_SIZE}, got {a}")
        if self.max_steps < 1:
            raise _fail("max_steps", f"must be at least 1, got {self.max_steps}")
        if self.n_random < 0:
            raise _fail("n_random", f"must be non-negative, got {self.n_random}")
        if self.max_draws < 1:
            raise _fail("max_draws", f"must be at least 1, got {self.max_draws}")
        if self.safe_radius < 0:
            raise _fail("safe_radius", f"must be non-negative, got {self.safe_radius}")
        if self.beta < 0:
            raise _fail("beta", f"must be non-negative, got {self.beta}")
        if not 0.0 < self.kappa <= 1.0:
            raise _fail("kappa", f"must lie in (0, 1], got {self.kappa}")
        if self.d_min <= 0:
            raise _fail("d_min", f"must be positive, got {self.d_min}")
        if not 0.0 <= self.sigma_min < 1.0:
            raise _fail("sigma_min", f"must lie in [0, 1), got {self.sigma_min}")
        if self.render_cell_pixels < 1:
            raise _fail("render_cell_pixels", f"must be at least 1, got {self.render_cell_pixels}")
        if self.obs_mode not in OBS_MODES:
            raise _fail("obs_mode", f"must be one of {', '.join(OBS_MODES)}; got {self.obs_mode!r}")

        weights = self.reward_weights
        if isinstance(weights, (str, bytes)) or not isinstance(weights, Sequence):
            raise TypeError(f"env.reward_weights: expected seven numbers, got {weights!r}")
        if len(weights) != 7 or not all(is_real(w) for w in weights):
            raise _fail(
                "reward_weights", f"expected seven numbers nu_1..nu_7, got {list(weights)!r}"
            )
        weights = tuple(as_float(w) for w in weights)
        if any(not 0.0 <= w <= 1.0 for w in weights):
            raise _fail("reward_weights", f"each weight must lie in [0, 1], got {list(weights)}")
        if abs(sum(weights) - 1.0) > 1e-6:
            raise _fail("reward_weights", f"weights must sum to 1, got sum {sum(weights):.6g}")
        object.__setattr__(self, "reward_weights", weights)

        for name, default in (
            ("start", (0, 0)),
            ("goal", (a - 1, a - 1)),
            ("base_station", (0, 0)),
        ):
            value = getattr(self, name)
            object.__setattr__(self, name, default if value is None else _as_cell(name, value, a))
        if self.start == self.goal:
            raise _fail("goal", f"must differ from the start {self.start}")

        if self.fixed_obstacles is not None:
            if isinstance(self.fixed_obstacles, (str, bytes)) or not isinstance(
                self.fixed_obstacles, Sequence
            ):
                raise TypeError(
                    "env.fixed_obstacles: expected a list of [x, y] cells, "
                    f"got {self.fixed_obstacles!r}"
                )
            cells = tuple(sorted({_as_cell("fixed_obstacles", c, a) for c in self.fixed_obstacles}))
            if len(cells) != len(self.fixed_obstacles):
                raise _fail("fixed_obstacles", "contains a cell twice")
            object.__setattr__(self, "fixed_obstacles", cells)
        self._check_layout()

    def _check_layout(self) -> None:
        """Cross-field rules that need the layout in use (resolved once, kept as ``layout``)."""
        a = self.grid_size
        cells = self.fixed_obstacles
        if cells is None:
            cells = default_layout(a, self.layout_seed)
        object.__setattr__(self, "_layout", tuple(sorted(cells)))
        for name in ("start", "goal", "base_station"):
            if name != "base_station" and getattr(self, name) in self._layout:
                raise _fail(name, f"{getattr(self, name)} lies inside a fixed obstacle")
        occ = occupancy(self._layout, a)
        length = shortest_path_length(occ, self.start, self.goal)
        if length == UNREACHABLE:
            raise _fail("fixed_obstacles", "the goal is unreachable from the start")
        object.__setattr__(self, "_layout_shortest_path", int(length))
        room = len(random_candidates(occ, self.start, self.goal, self.safe_radius))
        if self.n_random > room:
            raise _fail(
                "n_random",
                f"{self.n_random} random obstacles do not fit in the {room} "
                "cells outside the fixed layout and the safe zones",
            )

    @property
    def layout_shortest_path(self) -> int:
        """BFS length start -> goal on the fixed layout alone (2(A-1) for the defaults)."""
        return self._layout_shortest_path

    @property
    def layout(self) -> tuple[Cell, ...]:
        """The fixed obstacles in use, sorted: ``fixed_obstacles``, or the paper layout (A = 15),
        or the generated one (other A, from ``layout_seed``)."""
        return self._layout

    @property
    def path_bound(self) -> int:
        """L = 2(A-1): the normaliser of phi4, phi5 and the progress term (docs/environment.md,
        "Reward")."""
        return 2 * (self.grid_size - 1)

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (lists for tuples), as written to a run's config.toml."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                value = [list(v) if isinstance(v, tuple) else v for v in value]
            out[f.name] = value
        return out


__all__ = [
    "Cell",
    "DEFAULT_REWARD_WEIGHTS",
    "EnvConfig",
    "MIN_GRID_SIZE",
    "OBS_MODES",
]
