"""The exact oracle (docs/environment.md, "The oracle") and the reward calibration it
certifies ("Calibration")."""

import itertools

import numpy as np
import pytest

from uavnav import oracle
from uavnav.env.config import EnvConfig
from uavnav.env.grid import occupancy, shortest_path, shortest_path_length


def sample_maps(make_env, n, seed=12345, **kwargs):
    env = make_env(**kwargs)
    env.reset(seed=seed)
    occs = []
    for _ in range(n):
        env.reset()
        occs.append(env.tables.occupancy)
    return env.config, np.stack(occs)


def test_calibration_on_1000_maps(make_env):
    """docs/environment.md, "Calibration": the optimal policy reaches the goal in the
    shortest-path number of steps on >= 99% of 1000 sampled maps, with a return within
    [95, 110]."""
    config, occs = sample_maps(make_env, 1000)
    sol = oracle.solve(occs, config, gamma=0.99)
    assert (sol.shortest_path == 28).all()
    assert np.mean(sol.success & (sol.steps == sol.shortest_path)) >= 0.99
    assert sol.episode_return.min() >= 95.0
    assert sol.episode_return.max() <= 110.0
    assert not sol.collision.any()


@pytest.mark.parametrize("r_progress", [1.0, 10.0])
def test_calibration_holds_with_progress_shaping(make_env, r_progress):
    """The progress term is potential-based: the optimal behaviour stays the 28-step path."""
    config, occs = sample_maps(make_env, 200, r_progress=r_progress)
    sol = oracle.solve(occs, config)
    assert np.mean(sol.success & (sol.steps == sol.shortest_path)) >= 0.99


@pytest.mark.parametrize(
    ("start", "horizon", "reaches"),
    [
        ((12, 13), 5, True),  # the goal 3 steps away: the horizon does not bind
        ((10, 12), 5, False),  # 6 steps away, beyond T = 5: the best return never reaches it
        ((12, 10), 6, True),  # 6 steps away, T = 6: reached on the last step
    ],
)
def test_optimal_value_matches_brute_force(make_env, start, horizon, reaches):
    """V_0(start) equals the best discounted return over every action sequence of length T."""
    gamma = 0.9
    env = make_env(start=start, max_steps=horizon)
    env.reset(seed=3)
    sol = oracle.solve_env(env, gamma=gamma)
    tables, nxt = env.tables, env._moves.next_cell
    first = start[0] * 15 + start[1]
    best, best_reaches = -np.inf, False
    for actions in itertools.product(range(5), repeat=horizon):
        cell, total, goal = first, 0.0, False
        for t, a in enumerate(actions):
            total += gamma**t * tables.reward[cell, a]
            if tables.terminated[cell, a]:
                goal = nxt[cell, a] == 14 * 15 + 14
                break
            cell = nxt[cell, a]
        if total > best:
            best, best_reaches = total, goal
    assert sol.discounted_return == pytest.approx(best, abs=1e-9)
    assert sol.values[0, first] == pytest.approx(best, abs=1e-9)
    assert bool(sol.success) == best_reaches == reaches


def test_oracle_path_replays_in_the_env(make_env):
    """Following the oracle's policy in the env collects exactly its return and path."""
    env = make_env()
    env.reset(seed=7)
    sol = oracle.solve_env(env)
    total, t, done = 0.0, 0, False
    while not done:
        _, r, terminated, truncated, info = env.step(sol.policy[t, env._cell])
        total += r
        t += 1
        done = terminated or truncated
    assert info["is_success"] and t == sol.steps == info["shortest_path"]
    assert total == pytest.approx(sol.episode_return, abs=1e-9)
    assert env.trajectory == sol.path


def test_batched_solution_equals_single(make_env):
    config, occs = sample_maps(make_env, 5)
    batch = oracle.solve(occs, config)
    for i, occ in enumerate(occs):
        single = oracle.solve(occ, config)
        np.testing.assert_array_equal(batch.policy[i], single.policy)
        assert batch.episode_return[i] == pytest.approx(single.episode_return)
        assert batch.path[i] == single.path


def test_unreachable_goal_never_succeeds():
    config = EnvConfig(n_random=0)
    walls = [(x, 5) for x in range(15)]
    sol = oracle.solve(occupancy(walls, 15), config)
    assert sol.shortest_path == -1 and not sol.success
    assert not sol.collision  # the optimal policy does not crash into the wall
    assert sol.steps == config.max_steps


def test_bfs_shortest_path_on_bare_grid():
    occ = occupancy([], 15)
    path = shortest_path(occ, (0, 0), (14, 14))
    assert len(path) == 29 and path[0] == (0, 0) and path[-1] == (14, 14)
    assert all(
        abs(p[0] - q[0]) + abs(p[1] - q[1]) == 1 for p, q in zip(path, path[1:], strict=False)
    )
    assert shortest_path_length(occ, (0, 0), (14, 14)) == 28
    # a wall with one gap forces a detour of 2 * (distance to the gap)
    wall = occupancy([(7, y) for y in range(15) if y != 14], 15)
    assert shortest_path_length(wall, (0, 0), (0, 13)) == 13
    assert shortest_path_length(wall, (6, 0), (8, 0)) == 2 + 2 * 14


def test_gamma_is_validated():
    with pytest.raises(ValueError, match="gamma"):
        oracle.solve(occupancy([], 15), EnvConfig(n_random=0), gamma=1.5)


def test_calibration_with_the_papers_reward(make_env):
    """Without our shaping and cost the optimal return is the paper's "nearly 100"."""
    config, occs = sample_maps(make_env, 200, r_progress=0.0, step_cost=0.0)
    sol = oracle.solve(occs, config, gamma=0.99)
    assert np.mean(sol.success & (sol.steps == sol.shortest_path)) >= 0.99
    assert 100.0 <= sol.episode_return.min() and sol.episode_return.max() <= 105.0


def test_optimal_episode_two_steps_from_the_goal_by_hand():
    """From (12, 14) on the paper layout (no random obstacles) the optimum is right, right, with
    a return worked out by hand from docs/environment.md, "Reward"."""
    config = EnvConfig(start=(12, 14), n_random=0)
    occ = occupancy(config.layout, 15)
    sol = oracle.solve(occ, config, gamma=0.99)
    assert sol.success and not sol.collision, "the optimal episode reaches the goal"
    assert sol.steps == sol.shortest_path == 2, f"the optimal episode takes {sol.steps} steps"
    assert sol.path == [(12, 14), (13, 14), (14, 14)], f"the optimal path is {sol.path}"
    assert sol.policy[0, 12 * 15 + 14] == 1 and sol.policy[1, 13 * 15 + 14] == 1, "right, right"
    # step 1, (12,14) -> (13,14): no obstacle within D_min (the bar (13,12) is at d^2 = 4):
    # phi = (-1/392, 1, 39/40, 27/28, 1/28, 0, exp(-2.5 * 365/196) = 0.009508);
    # R = -0.000638 + 0.1 + 0.04875 + 0.096429 + 0.001786 + 0 + 0.001426 = 0.247753;
    # + 20 * (2 - 1) / 28 - 0.6 = 0.362038
    # step 2, (13,14) -> (14,14): R = 0.1 + 0.04875 + 0.1 + 0.15 * exp(-5) = 0.249761;
    # + 100 + 20/28 - 0.6 = 100.364046
    assert sol.episode_return == pytest.approx(0.362038 + 100.364046, abs=1e-5), (
        f"optimal return {sol.episode_return}, by hand 100.726085"
    )
    assert sol.discounted_return == pytest.approx(0.362038 + 0.99 * 100.364046, abs=1e-5), (
        f"optimal discounted return {sol.discounted_return}, by hand 99.722444"
    )
    value = sol.values[0, 12 * 15 + 14]
    assert value == pytest.approx(99.722444, abs=1e-5), f"V_0(start) {value}, by hand 99.722444"
    # one step from the goal: V_1(13,14) = 100.364046, and nothing after the goal
    value = sol.values[1, 13 * 15 + 14]
    assert value == pytest.approx(100.364046, abs=1e-5), f"V_1(13,14) {value}, by hand 100.364046"
