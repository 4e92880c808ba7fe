"""Fixed and generated obstacle layouts, and the random-obstacle draw (docs/environment.md,
"Obstacles")."""

from collections import deque

import numpy as np
import pytest

from uavnav.env.grid import BITBOARD_MAX_MAPS, occupancy, shortest_path_length
from uavnav.env.layouts import (
    PAPER_LAYOUT,
    RandomObstacleSampler,
    border_routes_blocked,
    generate_layout,
    has_two_routes,
    layout_problems,
    wall_columns,
    wall_openings,
)


def test_paper_layout_is_the_spec_map():
    walls = (
        [(3, y) for y in range(12) if y != 4]
        + [(7, y) for y in range(3, 15) if y != 8]
        + [(11, y) for y in range(12) if y != 9]
    )
    bars = [(4, 10), (5, 10), (8, 5), (9, 5), (12, 12), (13, 12), (5, 2), (6, 2)]
    assert list(PAPER_LAYOUT) == sorted(walls + bars), "the paper layout is the documented map"
    assert len(PAPER_LAYOUT) == 41, "the paper layout has 41 cells"


def test_paper_layout_keeps_every_rule():
    occ = occupancy(PAPER_LAYOUT, 15)
    assert shortest_path_length(occ, (0, 0), (14, 14)) == 28, "shortest path 28 = 2(A-1)"
    assert wall_columns(15) == (3, 7, 11), "wall columns A//5, A//2, A-1-A//5"
    # each column's openings: its gap and the free run beyond the wall's end
    assert wall_openings(occ, 3) == [(4, 4), (12, 14)], "openings of the wall x=3"
    assert wall_openings(occ, 7) == [(0, 2), (8, 8)], "openings of the wall x=7"
    assert wall_openings(occ, 11) == [(9, 9), (12, 14)], "openings of the wall x=11"
    assert has_two_routes(occ, (0, 0), (14, 14)), "two routes through different openings"
    assert border_routes_blocked(occ), "no free route along the borders"
    problems = layout_problems(PAPER_LAYOUT, 15, (0, 0), (14, 14))
    assert problems == [], f"the paper layout breaks {problems}"


def test_rule_checks_catch_broken_layouts():
    bare = []
    problems = layout_problems(bare, 15, (0, 0), (14, 14))
    assert "no wall at x=3" in problems and "a free route follows the borders" in problems
    closed = list(PAPER_LAYOUT) + [(3, 4), (3, 12), (3, 13), (3, 14)]
    assert any("shortest path" in p for p in layout_problems(closed, 15, (0, 0), (14, 14)))
    crowded = list(PAPER_LAYOUT) + [(1, 1)]
    assert "the start safe zone is not free" in layout_problems(crowded, 15, (0, 0), (14, 14))


@pytest.mark.parametrize("grid_size", [10, 12, 16, 20, 25, 30])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generated_layouts_keep_the_rules(grid_size, seed):
    cells = generate_layout(grid_size, seed)
    label = f"A={grid_size} layout_seed={seed}"
    problems = layout_problems(cells, grid_size, (0, 0), (grid_size - 1, grid_size - 1))
    assert problems == [], f"{label}: the generated layout breaks {problems}"
    occ = occupancy(cells, grid_size)
    length = shortest_path_length(occ, (0, 0), (grid_size - 1, grid_size - 1))
    assert length == 2 * (grid_size - 1), f"{label}: shortest path {length}, not 2(A-1)"
    for x in wall_columns(grid_size):
        assert occ[x].sum() >= grid_size // 2, f"{label}: fewer than A//2 cells in the wall x={x}"
        assert not occ[x].all(), f"{label}: the wall x={x} has no gap"


#: the three walls of docs/environment.md, "Generated layouts", worked out for some grid sizes:
#: (x, lowest y, highest y) of the left (x = A//5, y = 0..A-1-A//5), centre (x = A//2,
#: y = A//5..A-1) and right (x = A-1-A//5, y = 0..A-1-A//5) walls
WALL_SPANS = {
    10: ((2, 0, 7), (5, 2, 9), (7, 0, 7)),
    15: ((3, 0, 11), (7, 3, 14), (11, 0, 11)),  # the paper layout's walls
    21: ((4, 0, 16), (10, 4, 20), (16, 0, 16)),
    30: ((6, 0, 23), (15, 6, 29), (23, 0, 23)),
}


def documented_wall_spans(a):
    """The walls' spans from the documented rule (the generator's helpers are not used)."""
    return (
        (a // 5, 0, a - 1 - a // 5),
        (a // 2, a // 5, a - 1),
        (a - 1 - a // 5, 0, a - 1 - a // 5),
    )


def bfs_length(blocked, a, start, goal):
    """Plain 4-neighbour BFS over the cells not in ``blocked`` (-1: unreachable)."""
    dist, queue = {start: 0}, deque([start])
    while queue:
        x, y = queue.popleft()
        if (x, y) == goal:
            return dist[goal]
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if 0 <= nx < a and 0 <= ny < a and (nx, ny) not in blocked and (nx, ny) not in dist:
                dist[nx, ny] = dist[x, y] + 1
                queue.append((nx, ny))
    return -1


def test_documented_wall_spans_by_hand():
    for a, spans in WALL_SPANS.items():
        assert documented_wall_spans(a) == spans, f"A={a}: the walls' spans"


def assert_walls_blocked_at_both_ends(cells, a, label):
    """Each wall column holds exactly its span less one gap strictly inside it: both ends are
    obstacles, nothing lies beyond them (bars skip the wall columns)."""
    cells = set(cells)
    for x, lo, hi in documented_wall_spans(a):
        column = {y for y in range(a) if (x, y) in cells}
        assert lo in column, f"{label}: the wall x={x} is not blocked at its end y={lo}"
        assert hi in column, f"{label}: the wall x={x} is not blocked at its end y={hi}"
        beyond = sorted(y for y in column if not lo <= y <= hi)
        assert not beyond, f"{label}: the wall x={x} has obstacles beyond its span at y={beyond}"
        gaps = sorted(set(range(lo, hi + 1)) - column)
        assert len(gaps) == 1, f"{label}: the wall x={x} has gaps at y={gaps}, not one"
        assert lo < gaps[0] < hi, f"{label}: the wall x={x}'s gap y={gaps[0]} is not inside it"


def test_paper_layout_walls_are_blocked_at_both_ends():
    assert_walls_blocked_at_both_ends(PAPER_LAYOUT, 15, "the paper layout")


@pytest.mark.parametrize("grid_size", range(10, 31))
def test_generated_walls_are_blocked_at_both_ends(grid_size):
    """docs/environment.md, "Generated layouts" and "Layout rules", checked without the
    generator's helpers, on five seeds of every grid size from 10 to 30."""
    a = grid_size
    start, goal = (0, 0), (a - 1, a - 1)
    # the 2 x 2 corner blocks: Chebyshev distance below 2 from the start and from the goal
    zones = {(0, 0), (0, 1), (1, 0), (1, 1), (a - 2, a - 2), (a - 2, a - 1), (a - 1, a - 2)}
    zones.add(goal)
    walls = {x for x, _, _ in documented_wall_spans(a)}
    for seed in range(5):
        cells = set(generate_layout(a, seed))
        label = f"A={a} layout_seed={seed}"
        assert_walls_blocked_at_both_ends(cells, a, label)
        assert not cells & zones, f"{label}: an obstacle in a safe zone"
        bar_cells = {c for c in cells if c[0] not in walls}
        assert len(bar_cells) >= 4, f"{label}: {len(bar_cells)} bar cells, at least 4"
        bars = sum((x + 1, y) in bar_cells for x, y in bar_cells)
        assert bars >= 2, f"{label}: {bars} horizontal bars, at least 2"
        length = bfs_length(cells, a, start, goal)
        assert length == 2 * (a - 1), f"{label}: shortest path {length}, not 2(A-1) = {2 * a - 2}"
        low = [(x, 0) for x in range(a)] + [(a - 1, y) for y in range(a)]
        high = [(0, y) for y in range(a)] + [(x, a - 1) for x in range(a)]
        for name, route in (("y = 0, x = A-1", low), ("x = 0, y = A-1", high)):
            assert cells & set(route), f"{label}: the border route along {name} is free"
        assert two_routes(cells, a, start, goal), f"{label}: fewer than two routes"


def two_routes(cells, a, start, goal):
    """Some wall column has two openings (maximal free runs) each of which alone, the column's
    other cells blocked, connects the start to the goal."""
    for x, _, _ in documented_wall_spans(a):
        free = [y for y in range(a) if (x, y) not in cells]
        runs = [[free[0]]] if free else []
        for y in free[1:]:
            if y == runs[-1][-1] + 1:
                runs[-1].append(y)
            else:
                runs.append([y])
        usable = 0
        for run in runs:
            blocked = cells | {(x, y) for y in range(a) if y not in run}
            usable += bfs_length(blocked, a, start, goal) != -1
        if usable >= 2:
            return True
    return False


def test_generated_layout_is_deterministic_per_seed():
    assert generate_layout(20, 4) == generate_layout(20, 4)
    assert generate_layout(20, 4) != generate_layout(20, 5)


def test_other_grid_sizes_run_with_generated_layouts(make_env):
    env = make_env(grid_size=20, layout_seed=3)
    assert env.fixed_obstacles == sorted(generate_layout(20, 3))
    obs, info = env.reset(seed=0)
    assert info["shortest_path"] == 38
    assert obs.shape == (2 + 2 * (len(env.fixed_obstacles) + 6) + 1,)


#: the safe zones of the default 15 x 15 map, cell by cell: Chebyshev distance below 2 from the
#: start (0, 0) and from the goal (14, 14), i.e. their 3 x 3 neighbourhoods cut by the border
SAFE_ZONES_15 = {(0, 0), (0, 1), (1, 0), (1, 1), (13, 13), (13, 14), (14, 13), (14, 14)}
#: the random obstacles' candidates on the default map: 225 cells - 41 fixed - 8 safe = 176
CANDIDATES_15 = 176


def test_random_obstacles_respect_safe_zones_and_path(make_env):
    env = make_env()
    fixed = set(env.fixed_obstacles)
    assert not fixed & SAFE_ZONES_15, "the paper layout keeps the safe zones free"
    seen = set()
    for seed in range(300):
        _, info = env.reset(seed=seed)
        cells = env.random_obstacles
        assert len(cells) == len(set(cells)) == 6, f"seed {seed}: 6 distinct random obstacles"
        assert cells == sorted(cells), f"seed {seed}: random obstacles sorted by (x, y)"
        assert not set(cells) & SAFE_ZONES_15, f"seed {seed}: a random obstacle in a safe zone"
        assert not set(cells) & fixed, f"seed {seed}: a random obstacle on the fixed layout"
        assert info["shortest_path"] == 28, f"seed {seed}: the shortest path stays 28"
        seen.update(cells)
    # uniform over the candidates: with 1800 draws nearly every allowed cell appears
    assert len(seen) >= 0.9 * CANDIDATES_15, f"{len(seen)} of {CANDIDATES_15} candidates drawn"


def _hand_candidates(grid_size, fixed, excluded):
    """Every cell of the grid that is neither fixed nor in ``excluded``, sorted by (x, y)."""
    cells = [(x, y) for x in range(grid_size) for y in range(grid_size)]
    return [c for c in cells if c not in set(fixed) and c not in excluded]


@pytest.mark.parametrize(
    ("kwargs", "excluded", "count"),
    [
        # safe_radius 2, the default: the two 2 x 2 corner blocks; 225 - 41 - 8
        ({}, SAFE_ZONES_15, 176),
        # safe_radius 0 and 1: only the start and the goal themselves; 225 - 41 - 2
        ({"safe_radius": 0}, {(0, 0), (14, 14)}, 182),
        ({"safe_radius": 1}, {(0, 0), (14, 14)}, 182),
        # safe_radius 3: the 3 x 3 corner blocks, 9 cells each, of which the bar cells (12, 12)
        # and (13, 12) are fixed already; 225 - 41 - 18 + 2
        (
            {"safe_radius": 3},
            {(x, y) for x in range(3) for y in range(3)}
            | {(x, y) for x in range(12, 15) for y in range(12, 15)},
            168,
        ),
        # a start off the corner, (0, 7): its zone is x in 0..1, y in 6..8 (6 cells), none
        # fixed; with the goal's 4: 225 - 41 - 10
        (
            {"start": (0, 7)},
            {(x, y) for x in range(2) for y in range(6, 9)}
            | {(13, 13), (13, 14), (14, 13), (14, 14)},
            174,
        ),
    ],
)
def test_random_obstacle_candidates_by_hand(make_env, kwargs, excluded, count):
    """The cells a random obstacle may take: free of the layout and outside both safe zones."""
    env = make_env(**kwargs).unwrapped
    got = [tuple(c) for c in env._candidates.tolist()]
    want = _hand_candidates(15, env.fixed_obstacles, excluded)
    assert len(want) == count, f"hand count of the candidates: {len(want)}, not {count}"
    assert len(got) == count, f"{kwargs}: {len(got)} candidates, {count} by hand"
    assert got == want, f"{kwargs}: the candidates differ from the cells worked out by hand"


def test_random_draw_is_reproducible(make_env):
    env = make_env()
    env.reset(seed=11)
    first = env.random_obstacles
    env.reset(seed=11)
    assert env.random_obstacles == first
    env.reset()  # no seed: the env's generator goes on, so a new draw
    assert env.random_obstacles != first


def test_without_shortest_path_rule_only_reachability_is_required(make_env):
    env = make_env(n_random=30, require_shortest_path=False)
    lengths = {env.reset(seed=s)[1]["shortest_path"] for s in range(40)}
    assert min(lengths) >= 28 and max(lengths) > 28


def test_impossible_draw_fails_clearly(make_env):
    env = make_env(n_random=120, max_draws=5)
    with pytest.raises(RuntimeError, match="n_random"):
        env.reset(seed=0)


def test_too_many_random_obstacles_rejected_at_construction(make_env):
    with pytest.raises(ValueError, match="env.n_random"):
        make_env(n_random=500)


def test_obstacle_cells_are_canonical_in_the_observation(make_env):
    env = make_env()
    obs, _ = env.reset(seed=2)
    coords = np.rint(obs[2:-1].reshape(-1, 2) * 14).astype(int)
    expected = sorted(env.fixed_obstacles) + sorted(env.random_obstacles)
    assert [tuple(c) for c in coords] == expected


def _reference_draw(rng, fixed_occ, candidates, n_random, required, max_draws=10_000):
    """The rejection draw of docs/environment.md, "Random obstacles", written out: one
    choice, one BFS per draw."""
    for _ in range(max_draws):
        cells = candidates[np.sort(rng.choice(len(candidates), size=n_random, replace=False))]
        occ = fixed_occ.copy()
        occ[cells[:, 0], cells[:, 1]] = True
        length = shortest_path_length(occ, (0, 0), (len(occ) - 1, len(occ) - 1))
        if length != -1 and (required is None or length == required):
            return cells, length
    raise AssertionError("no draw")


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"n_random": 20},
        {"n_random": 30, "require_shortest_path": False},
        {"grid_size": 21, "n_random": 12},
    ],
)
def test_sampler_certificates_decide_as_the_bfs_does(make_env, kwargs):
    """RandomObstacleSampler skips most BFS checks (route certificates); it must draw and
    accept exactly what the plain rejection loop does, draw for draw, generator state included."""
    env = make_env(**kwargs).unwrapped
    cfg = env.config
    a = cfg.grid_size
    # the candidates both draws use: every cell off the layout and outside the 2 x 2 safe zones
    # of the corners, written out
    zones = {(0, 0), (0, 1), (1, 0), (1, 1), (a - 2, a - 2), (a - 2, a - 1), (a - 1, a - 2)}
    zones.add((a - 1, a - 1))
    want = _hand_candidates(a, env.fixed_obstacles, zones)
    assert [tuple(c) for c in env._candidates.tolist()] == want, "the sampler's candidates"
    required = env.fixed_shortest_path if cfg.require_shortest_path else None
    sampler = RandomObstacleSampler(
        env._fixed_occ, env._candidates, cfg.n_random, cfg.start, cfg.goal, required, 10_000
    )
    ours, theirs = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(200):
        cells, length = sampler(ours)
        want_cells, want_length = _reference_draw(
            theirs, env._fixed_occ, env._candidates, cfg.n_random, required
        )
        np.testing.assert_array_equal(cells, want_cells)
        assert length == want_length
    assert ours.random() == theirs.random()  # the same number of draws consumed


def test_batched_path_lengths_agree_between_bitboards_and_numpy_bfs(make_env):
    env = make_env(n_random=40, require_shortest_path=False).unwrapped
    maps = []
    for seed in range(BITBOARD_MAX_MAPS + 8):
        env.reset(seed=seed)
        maps.append(env.tables.occupancy)
    maps = np.stack(maps)
    maps[0, 1, 0] = maps[0, 0, 1] = True  # start walled in: unreachable
    small = shortest_path_length(maps[:BITBOARD_MAX_MAPS], (0, 0), (14, 14))  # bitboards
    large = shortest_path_length(maps, (0, 0), (14, 14))  # numpy BFS
    np.testing.assert_array_equal(small, large[:BITBOARD_MAX_MAPS])
    assert small[0] == -1 and small.dtype == large.dtype
    assert len(set(large.tolist())) > 2
