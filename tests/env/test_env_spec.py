"""`UAVNav-v0` against numbers worked out by hand from the formulas of docs/environment.md.

Each expected value is written as that page's arithmetic, with its decimal value in a comment,
so a reader can check it without running anything.
"""

from __future__ import annotations

import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavnav  # noqa: F401  (registers uavnav/UAVNav-v0)

U, R, D, L, H = 0, 1, 2, 3, 4  # up, right, down, left, hover ("Actions and dynamics")
A = 15
NU = (0.25, 0.10, 0.05, 0.10, 0.05, 0.30, 0.15)

# Six random obstacles far from every cell these tests visit; shortest path stays 28.
PINNED = [[2, 6], [4, 6], [5, 12], [9, 2], [10, 13], [13, 5]]

# A 28-step route through the three walls' gaps (3,4), (7,8), (11,9), clear of PINNED.
SHORTEST_ROUTE = [U] * 4 + [R] * 6 + [U] * 4 + [R] * 4 + [U] + [R] * 4 + [U] * 5


def make(**kwargs) -> gym.Env:
    """The env with the paper's reward (no shaping, no step cost) unless kwargs say otherwise:
    the hand-computed values below are Eq. 1-2's."""
    return gym.make("uavnav/UAVNav-v0", **{"r_progress": 0.0, "step_cost": 0.0, **kwargs})


def reset_pinned(env: gym.Env, cells=PINNED):
    return env.reset(seed=0, options={"random_obstacles": cells})


def run(env: gym.Env, actions):
    out = None
    for action in actions:
        out = env.step(action)
    return out


def terms(info) -> np.ndarray:
    t = info["reward_terms"]
    if isinstance(t, dict):
        return np.array([t[f"phi{i}"] for i in range(1, 8)])
    return np.asarray(t, dtype=np.float64)


# ----------------------------------------------------------------------------------------
# Signal (docs/environment.md, "Signal model")
# ----------------------------------------------------------------------------------------


def test_signal_at_1_0_next_to_no_obstacle():
    env = make(n_random=1)
    reset_pinned(env, [[9, 2]])
    obs, _, _, _, info = env.step(R)
    # (1,0): ||(1,0)/14||^2 = 1/196; no obstacle within squared distance 2.5 -> m = 0.
    expected = math.exp(-2.5 * 1 / 196) * 0.7**0  # 0.987326
    assert info["position"] == (1, 0)
    assert info["signal"] == pytest.approx(0.9873259, abs=1e-6)
    assert info["signal"] == pytest.approx(expected, abs=1e-9)
    assert obs[-1] == pytest.approx(expected, abs=1e-6)  # sigma is the last entry
    assert info["link_ok"]


def test_signal_at_1_0_next_to_one_obstacle():
    env = make(n_random=1)
    # (2,1) is at Chebyshev distance 2 from the start (allowed) and squared distance
    # 1 + 1 = 2 < 2.5 from (1,0): m = 1.
    reset_pinned(env, [[2, 1]])
    _, _, _, _, info = env.step(R)
    expected = math.exp(-2.5 * 1 / 196) * 0.7**1  # 0.691128
    assert info["signal"] == pytest.approx(0.6911281, abs=1e-6)
    assert info["signal"] == pytest.approx(expected, abs=1e-9)


def test_signal_and_phi6_with_one_four_neighbour_obstacle():
    env = make()
    reset_pinned(env)
    # Up the x = 0 column to (0,12), right to (3,12): the cell above the left wall's top
    # (3,11), its only obstacle within squared distance 2.5 ((3,10) is at 4, (4,10) at 5).
    _, _, terminated, _, info = run(env, [U] * 12 + [R] * 3)
    assert info["position"] == (3, 12) and not terminated
    phi = terms(info)
    assert phi[5] == pytest.approx((1 - 2.5) / 2.5, abs=1e-9)  # -0.6
    # sigma = exp(-2.5 (3^2 + 12^2) / 14^2) * 0.7^1 = exp(-1.951531) * 0.7 = 0.099440
    assert info["signal"] == pytest.approx(math.exp(-2.5 * 153 / 196) * 0.7, abs=1e-9)
    assert phi[6] == pytest.approx(info["signal"] - 0.0, abs=1e-9)


# ----------------------------------------------------------------------------------------
# Reward (docs/environment.md, "Reward")
# ----------------------------------------------------------------------------------------


def test_first_move_reward_is_the_living_bonus():
    env = make()
    reset_pinned(env)
    _, reward, _, _, info = env.step(R)
    sigma = math.exp(-2.5 / 196)  # 0.987326
    phi = [
        -(13**2 + 14**2) / (2 * 14**2),  # phi1 = -365/392 = -0.931122
        1.0,  # phi2: moved
        (40 - 1) / 40,  # phi3 = 0.975
        (1 + 0) / 28,  # phi4 = 0.035714
        (13 + 14) / 28,  # phi5 = 0.964286
        0.0,  # phi6: (3,0) is at squared distance 4 >= 2.5
        sigma,  # phi7
    ]
    np.testing.assert_allclose(terms(info), phi, atol=1e-9)
    expected = sum(n * p for n, p in zip(NU, phi, strict=True))  # 0.115854 ("about +0.1")
    assert reward == pytest.approx(0.1158540, abs=1e-6)
    assert reward == pytest.approx(expected, abs=1e-9)


def test_hover_at_start_reward_is_zero():
    env = make()
    reset_pinned(env)
    _, reward, _, _, info = env.step(H)
    # phi = (-1, 0, 1, 0, 1, 0, 1): R = -0.25 + 0.05 + 0.05 + 0.15 = 0
    np.testing.assert_allclose(terms(info), [-1, 0, 1, 0, 1, 0, 1], atol=1e-9)
    assert reward == pytest.approx(0.0, abs=1e-9)
    assert not info["off_grid"]


@pytest.mark.parametrize("action", [L, D])
def test_off_grid_move_leaves_the_uav_in_place(action):
    env = make()
    reset_pinned(env)
    obs, reward, terminated, truncated, info = env.step(action)
    assert info["off_grid"] and info["position"] == (0, 0)
    assert not (terminated or truncated or info["collision"])
    assert obs[0] == 0 and obs[1] == 0
    # Delta = 0: same terms and reward as hovering.
    np.testing.assert_allclose(terms(info), [-1, 0, 1, 0, 1, 0, 1], atol=1e-9)
    assert reward == pytest.approx(0.0, abs=1e-9)


# Crash into the left wall's bottom cell (3,0) from (2,0). At the crash site, squared
# distances: (3,0) itself 0, (3,1) 1, nothing else below 2.5 -> m = 2.
CRASH_SIGMA = math.exp(-2.5 * 9 / 196) * 0.7**2  # 0.891541 * 0.49 = 0.436859
CRASH_PHI = [
    -(11**2 + 14**2) / (2 * 14**2),  # phi1 = -317/392 = -0.808673
    1.0,  # phi2
    39 / 40,  # phi3
    3 / 28,  # phi4
    25 / 28,  # phi5
    (0 - 2.5) / 2.5 + (1 - 2.5) / 2.5,  # phi6 = -1 - 0.6 = -1.6
    CRASH_SIGMA,  # phi7
]
CRASH_R = sum(n * p for n, p in zip(NU, CRASH_PHI, strict=True))  # -0.412532


def test_collision_reward_at_the_crash_cell():
    env = make()
    reset_pinned(env)
    obs, reward, terminated, truncated, info = run(env, [R, R, R])
    assert info["collision"] and terminated and not truncated
    assert info["position"] == (3, 0)  # the crash site, not the cell before it
    assert obs[0] == pytest.approx(3 / 14) and obs[1] == 0.0
    assert info["signal"] == pytest.approx(0.4368586, abs=1e-6)
    np.testing.assert_allclose(terms(info), CRASH_PHI, atol=1e-9)
    # R_n = -|R| + r_collision = -0.412532 - 20
    assert reward == pytest.approx(-20.4125324, abs=1e-6)
    assert reward == pytest.approx(-abs(CRASH_R) - 20.0, abs=1e-9)
    assert not info["is_success"]


def test_collision_reward_with_progress_shaping_and_step_cost():
    env = make(r_progress=10.0, step_cost=0.45)
    reset_pinned(env)
    _, reward, _, _, _ = run(env, [R, R, R])
    # Manhattan distance to the goal: (2,0) -> 26, (3,0) -> 25: +10 * 1/28 = +0.357143.
    assert reward == pytest.approx(-abs(CRASH_R) - 20.0 + 10.0 / 28 - 0.45, abs=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "shift"),
    [
        ({"r_progress": 10.0}, 10.0 * (28 - 27) / 28),  # +0.357143
        ({"step_cost": 0.45}, -0.45),
        ({"r_progress": 2.0, "step_cost": 0.1}, 2.0 / 28 - 0.1),
    ],
)
def test_progress_and_step_cost_on_a_plain_move(kwargs, shift):
    env = make(**kwargs)
    reset_pinned(env)
    _, reward, _, _, _ = env.step(R)
    assert reward == pytest.approx(0.1158539869677819 + shift, abs=1e-9)


def test_goal_reward_and_termination_at_exactly_max_steps():
    env = make(max_steps=28)
    _, info = reset_pinned(env)
    assert info["shortest_path"] == 28
    for n, action in enumerate(SHORTEST_ROUTE, start=1):
        _, reward, terminated, truncated, info = env.step(action)
        if n < 28:
            assert not (terminated or truncated), f"ended early at step {n}"
    assert info["position"] == (14, 14) and info["step"] == 28
    # The goal on the 28th (= max_steps) step: termination wins, no truncation.
    assert terminated and not truncated and info["is_success"] and not info["collision"]
    # At (14,14), entered from (14,13): phi = (0, 1, (T_max - 1)/T_max, 28/28, 0/28, 0,
    # exp(-2.5 * (14^2 + 14^2) / 14^2)), with T_max = 28 here. The nearest obstacle, (13,12),
    # is at squared distance 5; the safe zone keeps random ones at >= 4: phi6 = 0, m = 0.
    phi = [0.0, 1.0, (28 - 1) / 28, 1.0, 0.0, 0.0, math.exp(-5.0)]
    np.testing.assert_allclose(terms(info), phi, atol=1e-9)
    expected = 0.10 + 0.05 * 27 / 28 + 0.10 + 0.15 * math.exp(-5.0) + 100.0  # 100.249225
    assert reward == pytest.approx(expected, abs=1e-9)


def test_goal_reward_with_default_max_steps():
    env = make()
    reset_pinned(env)
    _, reward, terminated, truncated, info = run(env, SHORTEST_ROUTE)
    assert terminated and not truncated and info["is_success"]
    # R = 0.25*0 + 0.10*1 + 0.05*39/40 + 0.10*1 + 0.05*0 + 0.30*0 + 0.15*exp(-5) = 0.249761
    assert reward == pytest.approx(100.2497607, abs=1e-6)


# ----------------------------------------------------------------------------------------
# Termination vs truncation (docs/environment.md, "Episode end")
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("max_steps", [40, 7])
def test_hovering_truncates_at_exactly_max_steps(max_steps):
    env = make(max_steps=max_steps)
    reset_pinned(env)
    for n in range(1, max_steps + 1):
        _, _, terminated, truncated, info = env.step(H)
        assert not terminated
        assert truncated == (n == max_steps), f"step {n}: truncated={truncated}"
        assert info["step"] == n


def test_collision_on_the_last_step_is_termination_not_truncation():
    env = make(max_steps=3)
    reset_pinned(env)
    _, _, terminated, truncated, info = run(env, [R, R, R])
    assert info["collision"] and terminated and not truncated


# ----------------------------------------------------------------------------------------
# Observation (docs/environment.md, "Observation")
# ----------------------------------------------------------------------------------------


def test_paper_observation_at_reset():
    env = make()
    obs, info = reset_pinned(env)
    np.testing.assert_array_equal(terms(info), np.zeros(7))
    assert info["position"] == (0, 0) and info["step"] == 0 and info["signal"] == 1.0
    assert not (info["off_grid"] or info["collision"] or info["is_success"])
    fixed = sorted(env.unwrapped.fixed_obstacles)
    assert env.observation_space.shape == (2 + 2 * (41 + 6) + 1,) == (97,)
    expected = [0.0, 0.0]
    for x, y in fixed + sorted(tuple(c) for c in PINNED):
        expected += [x / 14, y / 14]
    expected.append(1.0)  # sigma at the base station with no obstacle around
    np.testing.assert_allclose(obs, expected, atol=1e-7)
    assert obs.dtype == np.float32


def test_grid_observation_at_reset():
    env = make(obs_mode="grid")
    obs, _ = reset_pinned(env)
    assert obs.shape == (15 * 15 + 3,)
    assert obs[3 * 15 + 0] == 1.0  # (3,0): wall, index x*A + y
    assert obs[0 * 15 + 3] == 0.0  # (0,3): free
    assert obs[9 * 15 + 2] == 1.0  # (9,2): pinned random obstacle
    assert obs[: 15 * 15].sum() == 41 + 6
    np.testing.assert_allclose(obs[-3:], [0.0, 0.0, 1.0], atol=1e-7)


# ----------------------------------------------------------------------------------------
# reset() options validation (docs/environment.md, "Pinned obstacles")
# ----------------------------------------------------------------------------------------

OK5 = PINNED[:5]


@pytest.mark.parametrize(
    ("cells", "pattern"),
    [
        pytest.param(OK5, r"n_random|exactly", id="count"),
        pytest.param(OK5 + [OK5[0]], r"distinct|duplicate", id="distinct"),
        pytest.param(OK5 + [[15, 3]], r"grid|bounds", id="in_grid_high"),
        pytest.param(OK5 + [[-1, 5]], r"grid|bounds", id="in_grid_negative"),
        pytest.param(OK5 + [[3, 5]], r"fixed", id="fixed_obstacle"),
        pytest.param(OK5 + [[1, 1]], r"safe", id="start_safe_zone"),
        pytest.param(OK5 + [[13, 14]], r"safe", id="goal_safe_zone"),
        # Blocks all four ways through the centre wall x = 7: y = 0, 1, 2 and the gap y = 8.
        pytest.param(
            [[7, 0], [7, 1], [7, 2], [7, 8], [5, 5], [9, 9]],
            r"unreachable|solvable|reach",
            id="solvable",
        ),
    ],
)
def test_pinned_obstacles_are_validated(cells, pattern):
    env = make()
    with pytest.raises(ValueError) as excinfo:
        env.reset(seed=0, options={"random_obstacles": cells})
    assert re.search(pattern, str(excinfo.value), re.IGNORECASE), str(excinfo.value)


@pytest.mark.parametrize(
    "cell",
    [[2.5, 7], [-0.5, 7], [14.5, 3], ["2", "7"]],
    ids=["fractional", "negative_fraction", "past_the_edge", "strings"],
)
def test_non_integer_pinned_cells_are_rejected(cell):
    """Positions are integers in 0..A-1 ("Grid and coordinates") and pinned cells must be
    "inside the grid", else ValueError naming the rule ("Pinned obstacles"): no silent
    truncation of [-0.5, 7] to (0, 7)."""
    env = make()
    with pytest.raises(ValueError, match=r"integer|grid|pair"):
        env.reset(seed=0, options={"random_obstacles": OK5 + [cell]})


def test_integral_pinned_values_of_other_types_are_accepted():
    env = make()
    cells = np.array(OK5 + [[2, 7]], dtype=np.int64)
    env.reset(seed=0, options={"random_obstacles": cells})
    assert (2, 7) in [tuple(c) for c in env.unwrapped.random_obstacles]
    env.reset(seed=0, options={"random_obstacles": [tuple(c) for c in OK5] + [(2.0, 7.0)]})
    assert (2, 7) in [tuple(c) for c in env.unwrapped.random_obstacles]


def test_impossible_draw_gives_up_with_a_clear_error():
    # 60 random cells almost never keep the 28-step path; after max_draws tries the env stops.
    env = make(n_random=60, max_draws=50)
    with pytest.raises((RuntimeError, ValueError), match=r"n_random|draw"):
        env.reset(seed=0)


def test_pinned_obstacles_on_the_safe_zone_edge_are_accepted():
    env = make()
    # (2,2) is at Chebyshev distance exactly 2 from the start: allowed.
    env.reset(seed=0, options={"random_obstacles": OK5 + [[2, 2]]})
    assert (2, 2) in [tuple(c) for c in env.unwrapped.random_obstacles]


def test_pinned_solvable_map_with_a_detour_is_accepted():
    # Pinned cells need only leave the goal reachable (docs/environment.md, "Pinned obstacles"),
    # while a draw must keep the shortest path at 2(A-1): (6,8) blocks the approach to
    # the centre wall's gap, the map stays solvable and its shortest path becomes 34.
    env = make()
    _, info = env.reset(
        seed=0, options={"random_obstacles": [[2, 6], [5, 12], [6, 8], [9, 2], [10, 13], [13, 5]]}
    )
    assert info["shortest_path"] == 34


def test_pinned_obstacles_are_used_and_sorted():
    env = make()
    env.reset(seed=0, options={"random_obstacles": PINNED[::-1]})
    assert [tuple(c) for c in env.unwrapped.random_obstacles] == sorted(tuple(c) for c in PINNED)


def test_same_seed_same_random_obstacles():
    env = make()
    env.reset(seed=123)
    first = list(env.unwrapped.random_obstacles)
    env.reset(seed=124)
    env.reset(seed=123)
    assert list(env.unwrapped.random_obstacles) == first
    assert len(first) == 6


# ----------------------------------------------------------------------------------------
# Config, registration, Gymnasium checker (docs/environment.md, "Configuration", "Versions")
# ----------------------------------------------------------------------------------------


def test_make_kwargs_reach_the_config():
    kwargs = {
        "grid_size": 10,
        "n_random": 3,
        "max_steps": 50,
        "kappa": 0.6,
        "obs_mode": "grid",
        "r_progress": 2.0,
        "step_cost": 0.1,
    }
    env = make(**kwargs)
    config = env.unwrapped.config
    for field, value in kwargs.items():
        assert getattr(config, field) == value, field
    assert env.observation_space.shape == (10 * 10 + 3,)
    obs, info = env.reset(seed=0)
    assert len(env.unwrapped.random_obstacles) == 3
    assert info["shortest_path"] == 2 * (10 - 1)
    for _ in range(50):
        _, _, terminated, truncated, _ = env.step(H)
    assert truncated and not terminated


def test_default_config_matches_the_spec():
    config = gym.make("uavnav/UAVNav-v0").unwrapped.config
    assert config.grid_size == 15 and config.max_steps == 40 and config.n_random == 6
    assert (config.beta, config.kappa, config.d_min, config.sigma_min) == (2.5, 0.7, 2.5, 0.0)
    assert tuple(config.reward_weights) == NU
    assert (config.r_goal, config.r_collision) == (100.0, -20.0)
    # ours (README deviations, docs/decisions.md): the shaping and cost the agents learn with
    assert (config.r_progress, config.step_cost, config.obs_mode) == (20.0, 0.6, "paper")


def test_default_env_adds_the_progress_shaping_and_the_step_cost():
    env = gym.make("uavnav/UAVNav-v0")
    reset_pinned(env)
    _, reward, _, _, _ = env.step(R)
    # the paper's 0.115854, + 20 * (28 - 27) / 28 for the step of progress, - 0.6
    assert reward == pytest.approx(0.1158539869677819 + 20.0 / 28 - 0.6, abs=1e-9)
    _, reward, _, _, _ = env.step(H)  # hover at (1, 0): no progress, still the cost
    assert reward < 0


@pytest.mark.parametrize(
    "weights",
    [(0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0), (1.2, -0.2, 0.0, 0.0, 0.0, 0.0, 0.0)],
    ids=["sum_not_1", "outside_0_1"],
)
def test_reward_weights_are_validated(weights):
    with pytest.raises(ValueError, match="reward_weights"):
        make(reward_weights=weights)


@pytest.mark.parametrize("kwargs", [{}, {"obs_mode": "grid"}, {"render_mode": "ansi"}])
def test_check_env_passes_without_warnings(kwargs):
    env = make(**kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    assert [str(w.message) for w in caught] == []


def test_spaces():
    env = make()
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == 5
    box = env.observation_space
    assert box.dtype == np.float32 and np.all(box.low == 0.0) and np.all(box.high == 1.0)


def test_spec_max_episode_steps_is_the_env_time_limit():
    env = gym.make("uavnav/UAVNav-v0")
    assert env.spec.max_episode_steps == 40
    assert "TimeLimit" not in str(env)  # the env truncates itself
    longer = gym.make("uavnav/UAVNav-v0", max_steps=60)
    assert longer.spec.max_episode_steps == 60
    again = gym.make(longer.spec)  # remade from its spec: the same limit
    assert again.spec.max_episode_steps == 60 and again.unwrapped.config.max_steps == 60


def test_registered_variants():
    paper = gym.make("uavnav/UAVNav-paper-v0").unwrapped.config
    assert (paper.r_progress, paper.step_cost) == (0.0, 0.0)
    grid = gym.make("uavnav/UAVNav-grid-v0")
    assert grid.observation_space.shape == (A * A + 3,)
    shipped = gym.make("uavnav/UAVNav-v0").unwrapped.config
    assert (shipped.r_progress, shipped.step_cost, shipped.obs_mode) == (20.0, 0.6, "paper")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"max_step": 5}, "did you mean 'max_steps'"), ({"foo": 1}, "the fields are grid_size")],
)
def test_make_with_an_unknown_keyword_names_the_field(kwargs, message):
    with pytest.raises(TypeError, match=message):
        gym.make("uavnav/UAVNav-v0", **kwargs)
