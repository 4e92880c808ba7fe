"""Independent reference implementation of the `UAVNav-v0` environment.

Written from the environment's documentation (docs/environment.md) alone, without reading
`src/uavnav/env/`, so that `test_env_reference.py` compares two implementations that share
no code. Plain Python loops over cells and obstacles: clarity over speed. Every formula
cites the section of that page it implements.

The reference does not draw random obstacles (the documentation fixes the distribution, not
the `np_random` call sequence); it takes the episode's random obstacles as input and offers
`map_rule_failures` to check a draw against the documented rules instead.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

Cell = tuple[int, int]

# docs/environment.md, "The fixed layout", copied verbatim: rows from y = 14 (top) to y = 0,
# `#` = obstacle.
FIXED_MAP_15 = """
.......#......G 14
.......#....... 13
.......#....##. 12
...#...#...#... 11
...###.#...#... 10
...#...#....... 9
...#.......#... 8
...#...#...#... 7
...#...#...#... 6
...#...###.#... 5
.......#...#... 4
...#...#...#... 3
...#.##....#... 2
...#.......#... 1
S..#.......#... 0
"""


def parse_ascii_map(text: str) -> list[Cell]:
    """Obstacle cells of an ASCII map drawn as in docs/environment.md (top row y = A-1), sorted."""
    rows = [line.split()[0] for line in text.strip().splitlines()]
    size = len(rows)
    obstacles = []
    for row_index, row in enumerate(rows):
        assert len(row) == size, f"row {row_index} has {len(row)} cells, expected {size}"
        y = size - 1 - row_index
        for x, char in enumerate(row):
            if char == "#":
                obstacles.append((x, y))
    return sorted(obstacles)


FIXED_OBSTACLES_15 = parse_ascii_map(FIXED_MAP_15)


def spec_text_layout_15() -> list[Cell]:
    """The same layout from the prose under the map ("Walls: ... Bars: ..."), to cross-check it."""
    cells = set()
    cells |= {(3, y) for y in range(0, 12) if y != 4}
    cells |= {(7, y) for y in range(3, 15) if y != 8}
    cells |= {(11, y) for y in range(0, 12) if y != 9}
    cells |= {(4, 10), (5, 10), (8, 5), (9, 5), (12, 12), (13, 12), (5, 2), (6, 2)}
    return sorted(cells)


# docs/environment.md, "Actions and dynamics": the paper's action table.
UP, RIGHT, DOWN, LEFT, HOVER = 0, 1, 2, 3, 4
MOVES: dict[int, Cell] = {UP: (0, 1), RIGHT: (1, 0), DOWN: (0, -1), LEFT: (-1, 0), HOVER: (0, 0)}


@dataclass(frozen=True)
class RefParams:
    """Environment parameters with the documented defaults; field names match the project's
    `EnvConfig` keywords so `env_kwargs()` can be passed to `gym.make`."""

    grid_size: int = 15
    max_steps: int = 40  # T_max
    start: Cell = (0, 0)
    goal: Cell | None = None
    base_station: Cell = (0, 0)  # b
    n_random: int = 6
    require_shortest_path: bool = True
    safe_radius: int = 2  # Chebyshev distance to start and goal must be >= this
    beta: float = 2.5
    kappa: float = 0.7
    d_min: float = 2.5
    sigma_min: float = 0.0
    reward_weights: tuple[float, ...] = (0.25, 0.10, 0.05, 0.10, 0.05, 0.30, 0.15)  # nu
    r_goal: float = 100.0
    r_collision: float = -20.0
    r_progress: float = 20.0  # README deviations: the shipped shaping (0, 0: the paper's reward)
    step_cost: float = 0.6
    obs_mode: str = "paper"

    @property
    def goal_cell(self) -> Cell:
        a = self.grid_size
        return self.goal if self.goal is not None else (a - 1, a - 1)

    def env_kwargs(self) -> dict:
        """Keyword arguments for `gym.make`, only those that differ from the defaults."""
        defaults = RefParams()
        kwargs = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value != getattr(defaults, f.name):
                kwargs[f.name] = value
        return kwargs


# ----------------------------------------------------------------------------------------
# Grid helpers
# ----------------------------------------------------------------------------------------


def in_grid(cell: Cell, size: int) -> bool:
    return 0 <= cell[0] < size and 0 <= cell[1] < size


def chebyshev(a: Cell, b: Cell) -> int:
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]))


def squared_distance(a: Cell, b: Cell) -> float:
    return float((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2)


def bfs_distances(size: int, obstacles: set[Cell], source: Cell) -> dict[Cell, int]:
    """4-neighbour BFS distance from `source` to every reachable free cell."""
    distances = {source: 0}
    queue = deque([source])
    while queue:
        cell = queue.popleft()
        for action in (UP, RIGHT, DOWN, LEFT):
            dx, dy = MOVES[action]
            nxt = (cell[0] + dx, cell[1] + dy)
            if in_grid(nxt, size) and nxt not in obstacles and nxt not in distances:
                distances[nxt] = distances[cell] + 1
                queue.append(nxt)
    return distances


def bfs_shortest_path(size: int, obstacles: set[Cell], start: Cell, goal: Cell) -> int | None:
    """Length of the shortest start-goal path (None if the goal is unreachable)."""
    return bfs_distances(size, obstacles, start).get(goal)


def bfs_actions(size: int, obstacles: set[Cell], start: Cell, target: Cell) -> list[int] | None:
    """One shortest action sequence from `start` to `target` (None if unreachable).

    Walks back from `target` along decreasing distance-from-start; ties broken by action
    order UP, RIGHT, DOWN, LEFT so the result is deterministic.
    """
    dist = bfs_distances(size, obstacles, start)
    if target not in dist:
        return None
    actions: list[int] = []
    cell = target
    while cell != start:
        for action in (UP, RIGHT, DOWN, LEFT):
            dx, dy = MOVES[action]
            prev = (cell[0] - dx, cell[1] - dy)
            if dist.get(prev) == dist[cell] - 1:
                actions.append(action)
                cell = prev
                break
    return actions[::-1]


def map_rule_failures(
    params: RefParams,
    fixed: list[Cell],
    random_obstacles: list[Cell],
    require_shortest_path: bool | None = None,
) -> list[str]:
    """Which rules of docs/environment.md, "Random obstacles" a set of random obstacles breaks
    (empty list = valid).

    `require_shortest_path` defaults to the params' own; pass False for the rules a pinned
    map must keep ("map solvable").
    """
    if require_shortest_path is None:
        require_shortest_path = params.require_shortest_path
    a = params.grid_size
    failures = []
    cells = [tuple(int(v) for v in c) for c in random_obstacles]
    if len(cells) != params.n_random:
        failures.append("count")
    if len(set(cells)) != len(cells):
        failures.append("distinct")
    if any(not in_grid(c, a) for c in cells):
        failures.append("in_grid")
    if any(c in set(fixed) for c in cells):
        failures.append("fixed")
    for c in cells:
        if chebyshev(c, params.start) < params.safe_radius:
            failures.append("safe_zone")
            break
        if chebyshev(c, params.goal_cell) < params.safe_radius:
            failures.append("safe_zone")
            break
    if not failures:
        length = bfs_shortest_path(a, set(fixed) | set(cells), params.start, params.goal_cell)
        if length is None:
            failures.append("solvable")
        elif require_shortest_path and length != required_path_length(params):
            failures.append("shortest_path")
    return failures


def required_path_length(params: RefParams) -> int:
    """The shortest path a draw must keep: the fixed layout's (docs/environment.md, "Random
    obstacles"), which for a layout keeping the "Layout rules" is the start-goal Manhattan
    distance, 2(A-1) for the default corners; used for any configured start or goal."""
    return manhattan(params.start, params.goal_cell)


# ----------------------------------------------------------------------------------------
# Signal (docs/environment.md, "Signal model") and reward terms ("The seven terms")
# ----------------------------------------------------------------------------------------


def signal(params: RefParams, obstacles: list[Cell], p: Cell) -> float:
    """sigma(p) = exp(-beta ||(p - b)/(A-1)||^2) * kappa ** m(p)."""
    scale = params.grid_size - 1
    b = params.base_station
    norm_sq = ((p[0] - b[0]) / scale) ** 2 + ((p[1] - b[1]) / scale) ** 2
    m = 0
    for o in obstacles:
        if squared_distance(p, o) < params.d_min:
            m += 1
    return math.exp(-params.beta * norm_sq) * params.kappa**m


def reward_terms(params: RefParams, obstacles: list[Cell], p: Cell, q: Cell) -> list[float]:
    """phi1..phi7 ("The seven terms") at position p = p_n, previous position q = p_{n-1}."""
    a = params.grid_size
    t_max = params.max_steps
    g = params.goal_cell
    length = 2 * (a - 1)
    delta = squared_distance(p, q)
    x, y = p
    phi1 = -squared_distance(p, g) / (2 * (a - 1) ** 2)
    phi2 = delta
    phi3 = (t_max - delta) / t_max
    phi4 = (x + y) / length
    phi5 = ((a - 1 - x) + (a - 1 - y)) / length
    phi6 = 0.0
    for o in obstacles:
        phi6 += min(0.0, squared_distance(p, o) - params.d_min) / params.d_min
    phi7 = signal(params, obstacles, p) - params.sigma_min
    return [phi1, phi2, phi3, phi4, phi5, phi6, phi7]


def manhattan(a: Cell, b: Cell) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


# ----------------------------------------------------------------------------------------
# The environment
# ----------------------------------------------------------------------------------------


class ReferenceEnv:
    """Step-by-step model of `UAVNav-v0` on one map (fixed + given random obstacles)."""

    def __init__(self, params: RefParams, fixed: list[Cell], random_obstacles: list[Cell]):
        self.params = params
        self.fixed = sorted(tuple(int(v) for v in c) for c in fixed)
        self.random = sorted(tuple(int(v) for v in c) for c in random_obstacles)
        # Canonical order ("Observation"): fixed sorted by (x, y), then random sorted by (x, y).
        self.obstacles = self.fixed + self.random
        self.obstacle_set = set(self.obstacles)
        self.position: Cell = params.start
        self.steps = 0
        self.done = False
        self.shortest_path = bfs_shortest_path(
            params.grid_size, self.obstacle_set, params.start, params.goal_cell
        )

    # -- observation ("Observation") -----------------------------------------------------
    def observation(self) -> np.ndarray:
        a = self.params.grid_size
        scale = a - 1
        x, y = self.position
        sigma = signal(self.params, self.obstacles, self.position)
        if self.params.obs_mode == "paper":
            values = [x / scale, y / scale]
            for ox, oy in self.obstacles:
                values.append(ox / scale)
                values.append(oy / scale)
            values.append(sigma)
        elif self.params.obs_mode == "grid":
            occupancy = [0.0] * (a * a)
            for ox, oy in self.obstacles:
                occupancy[ox * a + oy] = 1.0
            values = occupancy + [x / scale, y / scale, sigma]
        else:
            raise ValueError(f"unknown obs_mode {self.params.obs_mode!r}")
        return np.array(values, dtype=np.float32)

    def _info(self, terms: list[float], off_grid: bool, collision: bool, success: bool) -> dict:
        sigma = signal(self.params, self.obstacles, self.position)
        return {
            "position": self.position,
            "step": self.steps,
            "signal": sigma,
            "link_ok": sigma > self.params.sigma_min,
            "off_grid": off_grid,
            "collision": collision,
            "is_success": success,
            "reward_terms": list(terms),
            "shortest_path": self.shortest_path,
        }

    def reset(self) -> tuple[np.ndarray, dict]:
        self.position = self.params.start
        self.steps = 0
        self.done = False
        return self.observation(), self._info([0.0] * 7, False, False, False)

    # -- transition and reward ("Actions and dynamics", "Reward", "Episode end") ---------
    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert not self.done, "step() after the episode ended"
        t = transition(self.params, self.obstacles, self.position, action)
        self.position = t.position
        self.steps += 1
        terminated = t.success or t.collision
        # "Episode end": truncated only when the step limit is reached without termination.
        truncated = (not terminated) and self.steps >= self.params.max_steps
        self.done = terminated or truncated
        info = self._info(t.terms, t.off_grid, t.collision, t.success)
        return self.observation(), t.reward, terminated, truncated, info


@dataclass(frozen=True)
class Transition:
    position: Cell
    reward: float
    terms: list[float]
    off_grid: bool
    collision: bool
    success: bool


def transition(params: RefParams, obstacles: list[Cell], q: Cell, action: int) -> Transition:
    """One move from q ("Actions and dynamics") and its reward ("Reward"); independent of the
    step count."""
    dx, dy = MOVES[int(action)]
    target = (q[0] + dx, q[1] + dy)
    off_grid = not in_grid(target, params.grid_size)
    p = q if off_grid else target  # C3: a move off the grid leaves the UAV in place
    collision = p in set(obstacles)  # C2: the UAV is shown at the crash cell
    success = (not collision) and p == params.goal_cell

    terms = reward_terms(params, obstacles, p, q)
    r = sum(nu * phi for nu, phi in zip(params.reward_weights, terms, strict=True))
    if success:
        reward = r + params.r_goal
    elif collision:
        reward = -abs(r) + params.r_collision
    else:
        reward = r
    length = 2 * (params.grid_size - 1)
    g = params.goal_cell
    reward += params.r_progress * (manhattan(q, g) - manhattan(p, g)) / length
    reward -= params.step_cost
    return Transition(p, float(reward), terms, off_grid, collision, success)


def optimal_policy_rollout(
    params: RefParams, obstacles: list[Cell], gamma: float = 0.99
) -> tuple[int, float, bool]:
    """Exact finite-horizon value iteration over (step, position) ("Value iteration"), then a greedy
    rollout from the start: (steps, undiscounted return, reached the goal)."""
    a = params.grid_size
    t_max = params.max_steps
    cells = [(x, y) for x in range(a) for y in range(a) if (x, y) not in set(obstacles)]
    table = {(q, act): transition(params, obstacles, q, act) for q in cells for act in MOVES}
    value_next = {q: 0.0 for q in cells}  # V_{T_max} = 0: truncation ends the sum
    policy: list[dict[Cell, int]] = [{} for _ in range(t_max)]
    for t in range(t_max - 1, -1, -1):
        value = {}
        for q in cells:
            best_action, best_q = 0, -math.inf
            for act in MOVES:
                tr = table[(q, act)]
                ends = tr.success or tr.collision
                q_value = tr.reward + (0.0 if ends else gamma * value_next[tr.position])
                if q_value > best_q + 1e-12:
                    best_action, best_q = act, q_value
            value[q] = best_q
            policy[t][q] = best_action
        value_next = value
    q, total = params.start, 0.0
    for t in range(t_max):
        tr = table[(q, policy[t][q])]
        total += tr.reward
        q = tr.position
        if tr.success or tr.collision:
            return t + 1, total, tr.success
    return t_max, total, False
