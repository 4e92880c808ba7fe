"""MapTabulator: the env's per-map MDP tables, bit for bit the direct composition of the
reward functions (it only moves the map-independent work out of the reset)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavnav.env.config import EnvConfig
from uavnav.env.dynamics import MapTabulator, grid_moves, map_tables
from uavnav.env.reward import manhattan_to_goal, reward_terms, step_reward, weighted_sum
from uavnav.env.signal import near_obstacle_sums, near_offsets, path_loss
from uavnav.env.uavnav_env import UAVNavEnv


def direct_tables(occ: np.ndarray, config: EnvConfig):
    """The tables written out as SPEC 2.3-2.6 compose them, every term on every (cell, action)."""
    a = config.grid_size
    moves = grid_moves(a)
    count, hinge = near_obstacle_sums(occ, config.d_min)
    signal = path_loss(a, config.base_station, config.beta) * np.power(config.kappa, count)
    batch = occ.shape[:-2]
    signal, hinge = signal.reshape(*batch, a * a), hinge.reshape(*batch, a * a)
    nxt = moves.next_cell
    collision = occ.reshape(*batch, a * a)[..., nxt]
    goal = (nxt == config.goal[0] * a + config.goal[1]) & ~collision
    nx, ny = moves.x[nxt], moves.y[nxt]
    terms = reward_terms(nx, ny, moves.moved, hinge[..., nxt], signal[..., nxt], config)
    d_prev = manhattan_to_goal(moves.x, moves.y, config)[:, None]
    reward = step_reward(terms, goal, collision, d_prev, manhattan_to_goal(nx, ny, config), config)
    return signal, hinge, collision, goal, terms, reward


def _maps(config: EnvConfig, n: int) -> np.ndarray:
    env = UAVNavEnv(config)
    maps = []
    for seed in range(n):
        env.reset(seed=seed)
        maps.append(env.tables.occupancy)
    return np.stack(maps)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"r_progress": 0.0, "step_cost": 0.0}, {"n_random": 12, "d_min": 5.0, "kappa": 0.3}],
)
def test_tabulator_equals_the_direct_composition_bit_for_bit(kwargs):
    config = EnvConfig(**kwargs)
    maps = _maps(config, 25)
    tabulate = MapTabulator(config)
    for occ in maps:
        got = tabulate(occ)
        want = direct_tables(occ, config)
        for name, value in zip(
            ("signal", "hinge", "collision", "goal", "terms", "reward"), want, strict=True
        ):
            assert np.array_equal(getattr(got, name), value), name
    batched = map_tables(maps.reshape(5, 5, *maps.shape[1:]), config)  # leading batch dims
    assert batched.reward.shape == (5, 5, 225, 5)
    assert np.array_equal(batched.reward.reshape(25, 225, 5), direct_tables(maps, config)[-1])


def test_near_obstacle_sums_by_hand():
    occ = np.zeros((15, 15), dtype=bool)
    occ[0, 0] = occ[7, 8] = True
    count, hinge = near_obstacle_sums(occ, 2.5)
    assert count[0, 0] == 1 and count[1, 1] == 1 and count[2, 0] == 0  # d2 = 4 > 2.5
    assert count[7, 7] == 1 and count[6, 9] == 1 and count[7, 8] == 1
    assert hinge[0, 0] == pytest.approx(-1.0)  # (0 - 2.5) / 2.5
    assert hinge[0, 1] == pytest.approx(-0.6) and hinge[1, 1] == pytest.approx(-0.2)
    assert count.sum() == 4 + 9  # the corner obstacle is seen from 4 cells, the other from 9
    assert len(near_offsets(2.5)) == 9
    # corner: -1 - 2 x 0.6 - 0.2; interior: -1 - 4 x 0.6 - 4 x 0.2
    assert math.isclose(hinge.sum(), -2.4 - 4.2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"r_progress": 0.0, "step_cost": 0.0, "sigma_min": 0.2},
        {"n_random": 12, "d_min": 5.0, "kappa": 0.3},  # 13 offsets: the summing loop, no table
        {"grid_size": 21, "n_random": 10},
        {"d_min": 1.0, "kappa": 0.5},  # the cell itself only
    ],
)
def test_with_obstacles_equals_the_full_tabulation_bit_for_bit(kwargs):
    """The reset's incremental tables (fixed layout's, patched near the random obstacles)."""
    config = EnvConfig(**kwargs)
    env = UAVNavEnv(config)
    tabulate = MapTabulator(config)
    names = ("occupancy", "signal", "hinge", "collision", "goal", "terms", "reward")
    draws = []
    for seed in range(40):
        env.reset(seed=seed)
        cells = np.array(env.random_obstacles)
        draws.append(cells)
        got, want = tabulate.with_obstacles(cells), tabulate(env.tables.occupancy)
        for name in names:
            g, w = getattr(got, name), getattr(want, name)
            assert g.dtype == w.dtype and np.array_equal(g, w), name
    bare = tabulate.with_obstacles(np.zeros((0, 2), dtype=np.int64))
    want = tabulate(bare.occupancy)
    assert all(np.array_equal(getattr(bare, n), getattr(want, n)) for n in names)
    # near_fields for a batch of maps: every changed cell's sigma and phi6 as the full tables'
    changed, signal, hinge = tabulate.near_fields(np.stack(draws))
    for i, cells in enumerate(draws):
        full = tabulate.with_obstacles(cells)
        assert np.array_equal(signal[i], full.signal[changed[i]])
        assert np.array_equal(hinge[i], full.hinge[changed[i]])
        flat = cells[:, 0] * config.grid_size + cells[:, 1]
        assert set(flat.tolist()) <= set(changed[i].tolist())


def test_weighted_sum_adds_as_numpy_sums_and_continues_a_partial_sum():
    rng = np.random.default_rng(0)
    terms = rng.standard_normal((20_000, 7)) * 10.0 ** rng.integers(-6, 6, size=(20_000, 7))
    weights = rng.standard_normal(7)
    total = weighted_sum(terms, weights)
    np.testing.assert_array_equal(total, np.sum(terms * weights, axis=-1))
    partial = weighted_sum(terms[:, :5], weights[:5])  # what the vector env tabulates
    np.testing.assert_array_equal(
        partial + terms[:, 5] * weights[5] + terms[:, 6] * weights[6], total
    )
    pairwise = (terms[:, :3] * weights[:3]).sum(axis=1) + (terms[:, 3:] * weights[3:]).sum(axis=1)
    assert (pairwise != total).any()  # the order matters: this test can tell


def test_envs_of_one_config_share_their_tabulator_and_routes():
    first, second, other = UAVNavEnv(), UAVNavEnv(), UAVNavEnv(kappa=0.5)
    assert first._tabulate is second._tabulate and first._tabulate is not other._tabulate
    routes = first._sample.route_bits
    assert routes is second._sample.route_bits and not routes.flags.writeable
    first.reset(seed=0), other.reset(seed=0)  # both build and use their own tables
    np.testing.assert_array_equal(first.tables.occupancy, other.tables.occupancy)
    assert not np.array_equal(first.tables.signal, other.tables.signal)
