"""Fixed and generated obstacle layouts, and the random-obstacle draw (SPEC 2.2)."""

import numpy as np
import pytest

from uavnav.env.grid import BITBOARD_MAX_MAPS, chebyshev_mask, occupancy, shortest_path_length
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
    assert list(PAPER_LAYOUT) == sorted(walls + bars)
    assert len(PAPER_LAYOUT) == 41


def test_paper_layout_keeps_every_rule():
    occ = occupancy(PAPER_LAYOUT, 15)
    assert shortest_path_length(occ, (0, 0), (14, 14)) == 28
    assert wall_columns(15) == (3, 7, 11)
    assert wall_openings(occ, 3) == [(4, 4), (12, 14)]
    assert wall_openings(occ, 7) == [(0, 2), (8, 8)]
    assert wall_openings(occ, 11) == [(9, 9), (12, 14)]
    assert has_two_routes(occ, (0, 0), (14, 14))
    assert border_routes_blocked(occ)
    assert layout_problems(PAPER_LAYOUT, 15, (0, 0), (14, 14)) == []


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
    assert layout_problems(cells, grid_size, (0, 0), (grid_size - 1, grid_size - 1)) == []
    occ = occupancy(cells, grid_size)
    assert shortest_path_length(occ, (0, 0), (grid_size - 1, grid_size - 1)) == 2 * (grid_size - 1)
    for x in wall_columns(grid_size):
        assert occ[x].sum() >= grid_size // 2 and not occ[x].all()


def test_generated_layout_is_deterministic_per_seed():
    assert generate_layout(20, 4) == generate_layout(20, 4)
    assert generate_layout(20, 4) != generate_layout(20, 5)


def test_other_grid_sizes_run_with_generated_layouts(make_env):
    env = make_env(grid_size=20, layout_seed=3)
    assert env.fixed_obstacles == sorted(generate_layout(20, 3))
    obs, info = env.reset(seed=0)
    assert info["shortest_path"] == 38
    assert obs.shape == (2 + 2 * (len(env.fixed_obstacles) + 6) + 1,)


def test_random_obstacles_respect_safe_zones_and_path(make_env):
    env = make_env()
    safe = chebyshev_mask(15, (0, 0), 2) | chebyshev_mask(15, (14, 14), 2)
    fixed = set(env.fixed_obstacles)
    seen = set()
    for seed in range(300):
        _, info = env.reset(seed=seed)
        cells = env.random_obstacles
        assert len(cells) == len(set(cells)) == 6 and cells == sorted(cells)
        assert not any(safe[c] or c in fixed for c in cells)
        assert info["shortest_path"] == 28
        seen.update(cells)
    # uniform over the candidates: with 1800 draws nearly every allowed cell appears
    allowed = 15 * 15 - len(fixed) - int(safe.sum())
    assert len(seen) >= 0.9 * allowed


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
    """SPEC 2.2's rejection draw written out: one choice, one BFS per draw."""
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
