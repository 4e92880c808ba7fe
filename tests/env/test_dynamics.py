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
    """The tables written out as docs/environment.md composes them, every term on every
    (cell, action)."""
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


# Hand-computed table entries (docs/environment.md, "Signal model" and "Reward"), on the default
# 15 x 15 config with two obstacles, (2, 1) and (3, 0): A - 1 = 14, L = 28, T_max = 40, goal
# (14, 14), b = (0, 0), beta = 2.5, kappa = 0.7, D_min = 2.5, nu = (.25, .1, .05, .1, .05, .3,
# .15), r_goal = 100, r_collision = -20, r_progress = 20, step_cost = 0.6. Flat cell x * 15 + y.
HAND_OBSTACLES = [(2, 1), (3, 0)]
UP, RIGHT, LEFT, HOVER = 0, 1, 3, 4
HAND_ENTRIES = {
    # (0,0) left: off the grid, stays at (0,0), Delta = 0. Both obstacles at d^2 >= 4 > D_min:
    # m = 0, phi6 = 0, sigma = exp(0) = 1. phi1 = -(14^2 + 14^2) / 392 = -1, phi3 = 40/40 = 1,
    # phi4 = 0, phi5 = 28/28 = 1. R = -.25 + .05 + .05 + .15 = 0; shaping 0; reward -0.6.
    "off grid": (
        (0, 0),
        LEFT,
        (-1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0),
        1.0,
        -0.6,
    ),
    # (0,0) right -> (1,0), Delta = 1. (2,1) at d^2 = 2: m = 1, phi6 = (2 - 2.5) / 2.5 = -0.2;
    # (3,0) at d^2 = 4: not counted. sigma = exp(-2.5 / 196) * 0.7 = 0.987326 * 0.7 = 0.691128.
    # phi1 = -(13^2 + 14^2) / 392 = -365/392 = -0.931122, phi3 = 39/40, phi4 = 1/28,
    # phi5 = 27/28. R = -0.232781 + 0.1 + 0.04875 + 0.003571 + 0.048214 - 0.06 + 0.103669
    # = 0.011424; shaping 20 * (28 - 27) / 28 = 0.714286; reward 0.011424 + 0.714286 - 0.6.
    "move towards the goal": (
        (0, 0),
        RIGHT,
        (-0.931122, 1.0, 0.975, 0.035714, 0.964286, -0.2, 0.691128),
        0.691128,
        0.125710,
    ),
    # (2,0) hover, Delta = 0. Both obstacles beside it (d^2 = 1): m = 2, phi6 = 2 * -0.6 = -1.2;
    # sigma = exp(-2.5 * 4 / 196) * 0.7^2 = 0.950259 * 0.49 = 0.465627. phi1 = -(144 + 196) / 392
    # = -0.867347, phi3 = 1, phi4 = 2/28, phi5 = 26/28. R = -0.216837 + 0 + 0.05 + 0.007143
    # + 0.046429 - 0.36 + 0.069844 = -0.403421; shaping 0; reward -0.403421 - 0.6.
    "hover beside two obstacles": (
        (2, 0),
        HOVER,
        (-0.867347, 0.0, 1.0, 0.071429, 0.928571, -1.2, 0.465627),
        0.465627,
        -1.003421,
    ),
    # (2,0) up -> (2,1): a collision, evaluated at the crash cell. (2,1) itself at d^2 = 0:
    # -1; (3,0) at d^2 = 2: -0.2; m = 2, phi6 = -1.2. sigma = exp(-2.5 * 5 / 196) * 0.49 =
    # 0.938216 * 0.49 = 0.459726. phi1 = -(144 + 169) / 392 = -0.798469, phi4 = 3/28,
    # phi5 = 25/28. R = -0.199617 + 0.1 + 0.04875 + 0.010714 + 0.044643 - 0.36 + 0.068959
    # = -0.286551; Eq. 2: -|R| - 20 = -20.286551; shaping 20 * (26 - 25) / 28; minus 0.6.
    "collision": (
        (2, 0),
        UP,
        (-0.798469, 1.0, 0.975, 0.107143, 0.892857, -1.2, 0.459726),
        0.459726,
        -20.172266,
    ),
    # (13,14) right -> (14,14), the goal. No obstacle near: m = 0, phi6 = 0; sigma =
    # exp(-2.5 * 2) = 0.006738. phi1 = 0, phi4 = 28/28 = 1, phi5 = 0. R = 0.1 + 0.04875 + 0.1
    # + 0.15 * 0.006738 = 0.249761; + r_goal 100; shaping 20 * (1 - 0) / 28; minus 0.6.
    "goal": (
        (13, 14),
        RIGHT,
        (0.0, 1.0, 0.975, 1.0, 0.0, 0.0, 0.006738),
        0.006738,
        100.364046,
    ),
}


@pytest.mark.parametrize("name", list(HAND_ENTRIES))
def test_table_entries_by_hand(name):
    """Each (cell, action) entry of the tables equals the equations worked out by hand."""
    (x, y), action, want_terms, want_signal, want_reward = HAND_ENTRIES[name]
    config = EnvConfig()
    occ = np.zeros((15, 15), dtype=bool)
    for ox, oy in HAND_OBSTACLES:
        occ[ox, oy] = True
    tables = MapTabulator(config)(occ)
    cell = x * 15 + y
    nxt = int(grid_moves(15).next_cell[cell, action])
    got_terms = tables.terms[cell, action]
    for i, (got, want) in enumerate(zip(got_terms, want_terms, strict=True)):
        assert got == pytest.approx(want, abs=1e-6), f"{name}: phi{i + 1} is {got}, not {want}"
    assert tables.signal[nxt] == pytest.approx(want_signal, abs=1e-6), f"{name}: sigma"
    reward = tables.reward[cell, action]
    assert reward == pytest.approx(want_reward, abs=1e-6), f"{name}: reward {reward}"
    assert bool(tables.collision[cell, action]) == (name == "collision"), f"{name}: collision"
    assert bool(tables.goal[cell, action]) == (name == "goal"), f"{name}: goal"


def test_paper_reward_entries_by_hand():
    """The paper's reward (no shaping, no step cost) and other weights, worked out by hand:
    Eq. 2's -|R| on a collision whose R is positive, and each weight on its own term."""
    # nu = (.1, .2, .1, .3, .1, .1, .1) at the crash (2,0) up -> (2,1) of HAND_ENTRIES:
    # R = -0.079847 + 0.2 + 0.0975 + 0.032143 + 0.089286 - 0.12 + 0.045973 = 0.265054 > 0,
    # so the collision reward is -0.265054 - 20 = -20.265054 (not R - 20 = -19.734946).
    weights = [0.1, 0.2, 0.1, 0.3, 0.1, 0.1, 0.1]
    config = EnvConfig(r_progress=0.0, step_cost=0.0, reward_weights=weights)
    occ = np.zeros((15, 15), dtype=bool)
    for ox, oy in HAND_OBSTACLES:
        occ[ox, oy] = True
    tables = MapTabulator(config)(occ)
    crash = tables.reward[2 * 15 + 0, UP]
    assert crash == pytest.approx(-20.265054, abs=1e-6), f"collision reward -|R| - 20: {crash}"
    # (0,0) right -> (1,0) with the default weights and no shaping: R alone, 0.011424
    default = MapTabulator(EnvConfig(r_progress=0.0, step_cost=0.0))(occ)
    move = default.reward[0, RIGHT]
    assert move == pytest.approx(0.011424, abs=1e-6), f"paper reward of a move: {move}"
    # the goal: R + r_goal = 0.249761 + 100
    goal = default.reward[13 * 15 + 14, RIGHT]
    assert goal == pytest.approx(100.249761, abs=1e-6), f"paper reward at the goal: {goal}"
