"""The project's `UAVNav-v0` against the independent reference in `reference_env.py`.

Step by step, to 1e-5: observation, reward, terminated, truncated and every `info` entry
docs/environment.md names ("Information"), over random-action episodes on the env's own
random maps and over handcrafted action sequences (shortest path, a crash into every
obstacle, flying off every border, hovering to truncation), for the default config and
several non-default ones.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from reference_env import (
    DOWN,
    FIXED_OBSTACLES_15,
    HOVER,
    LEFT,
    MOVES,
    RIGHT,
    UP,
    Cell,
    ReferenceEnv,
    RefParams,
    bfs_actions,
    bfs_distances,
    bfs_shortest_path,
    in_grid,
    map_rule_failures,
    optimal_policy_rollout,
    spec_text_layout_15,
)

import uavnav  # noqa: F401  (registers uavnav/UAVNav-v0)

ATOL = 1e-5

# Configs compared; A = 15 ones use the documented ASCII map (docs/environment.md, "The fixed
# layout"), the others the env's generated layout (the docs fix its rules, not its cells) as
# the reference's input.
CONFIGS: dict[str, RefParams] = {
    "default": RefParams(),
    "kappa_0.5": RefParams(kappa=0.5),
    "paper_reward": RefParams(r_progress=0.0, step_cost=0.0),
    "r_progress_10": RefParams(r_progress=10.0),
    "step_cost_0.45": RefParams(step_cost=0.45),
    "progress_and_cost": RefParams(r_progress=3.0, step_cost=0.2),
    "max_steps_12": RefParams(max_steps=12),
    "max_steps_60": RefParams(max_steps=60),
    "n_random_0": RefParams(n_random=0),
    "n_random_12": RefParams(n_random=12),
    "n_random_30_reachable_only": RefParams(n_random=30, require_shortest_path=False),
    "obs_grid": RefParams(obs_mode="grid"),
    "physics": RefParams(beta=1.0, d_min=5.0, sigma_min=0.5, base_station=(7, 7)),
    # d_min on a squared distance of the grid (1, 2, 4): the strict "<" and the hinge's zero.
    "d_min_1": RefParams(d_min=1.0),
    "d_min_2": RefParams(d_min=2.0, kappa=0.5),
    "d_min_4": RefParams(d_min=4.0, sigma_min=0.3),
    "flat_signal": RefParams(beta=0.0, kappa=1.0),
    "max_steps_1": RefParams(max_steps=1),
    "rewards": RefParams(
        reward_weights=(0.125, 0.125, 0.0625, 0.1875, 0.0625, 0.25, 0.1875),
        r_goal=50.0,
        r_collision=-5.0,
        kappa=0.9,
    ),
    "start_0_2": RefParams(start=(0, 2)),
    "goal_14_13": RefParams(goal=(14, 13), base_station=(14, 0)),
    "grid_10": RefParams(grid_size=10, n_random=3),
    "grid_21_grid_obs": RefParams(grid_size=21, n_random=8, obs_mode="grid"),
}
EPISODES = {"default": 200}  # others: EPISODES_OTHER
EPISODES_OTHER = 40
FULL_HANDCRAFTED = {"default", "physics", "obs_grid"}  # the others crash into fewer cells

# Hand-picked maps for the default n_random = 6: every cell free and outside the safe zones.
# PINNED_6 keeps the shortest path at 28; PINNED_DETOUR_6 blocks the approach to the centre
# wall's gap, so the map stays solvable but its shortest path is 34 (pinned cells need only
# leave the goal reachable, docs/environment.md, "Pinned obstacles"; a draw must keep 28).
PINNED_6: list[Cell] = [(2, 6), (4, 6), (5, 12), (9, 2), (10, 13), (13, 5)]
PINNED_DETOUR_6: list[Cell] = [(2, 6), (5, 12), (6, 8), (9, 2), (10, 13), (13, 5)]
PINNED = {"pinned": PINNED_6, "pinned_detour": PINNED_DETOUR_6}


# ----------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------


def make_env(params: RefParams) -> gym.Env:
    return gym.make("uavnav/UAVNav-v0", **params.env_kwargs())


def fixed_layout(params: RefParams, env: gym.Env) -> list[Cell]:
    """The documented map for A = 15 (docs/environment.md), else the env's generated layout."""
    if params.grid_size == 15:
        return FIXED_OBSTACLES_15
    return sorted(tuple(int(v) for v in c) for c in env.unwrapped.fixed_obstacles)


def episode_map(env: gym.Env) -> list[Cell]:
    return [tuple(int(v) for v in c) for c in env.unwrapped.random_obstacles]


def terms_as_list(terms) -> list[float]:
    """info["reward_terms"] may be an array or a dict keyed phi1..phi7 ("Information")."""
    if isinstance(terms, dict):
        return [float(terms[f"phi{i}"]) for i in range(1, 8)]
    terms = np.asarray(terms, dtype=np.float64)
    assert terms.shape == (7,), f"reward_terms shape {terms.shape}"
    return [float(t) for t in terms]


def assert_info_equal(got: dict, want: dict, where: str) -> None:
    assert tuple(int(v) for v in got["position"]) == want["position"], (
        f"{where}: position got {got['position']} want {want['position']}"
    )
    assert int(got["step"]) == want["step"], f"{where}: step got {got['step']}"
    assert abs(float(got["signal"]) - want["signal"]) <= ATOL, (
        f"{where}: signal got {got['signal']!r} want {want['signal']!r}"
    )
    for key in ("link_ok", "off_grid", "collision", "is_success"):
        assert bool(got[key]) == want[key], f"{where}: {key} got {got[key]} want {want[key]}"
    got_terms = terms_as_list(got["reward_terms"])
    np.testing.assert_allclose(
        got_terms, want["reward_terms"], rtol=0, atol=ATOL, err_msg=f"{where}: reward_terms"
    )
    assert got["shortest_path"] == want["shortest_path"], (
        f"{where}: shortest_path got {got['shortest_path']} want {want['shortest_path']}"
    )


def run_and_compare(
    env: gym.Env,
    ref: ReferenceEnv,
    actions: list[int],
    where: str,
    reset_kwargs: dict,
) -> list[tuple]:
    """Reset both, then step both until the actions run out or the episode ends.

    Returns the reference's transitions (for the scenario's own intent checks).
    """
    obs, info = env.reset(**reset_kwargs)
    assert episode_map(env) == ref.random, f"{where}: random obstacles differ"
    ref_obs, ref_info = ref.reset()
    np.testing.assert_allclose(obs, ref_obs, rtol=0, atol=ATOL, err_msg=f"{where}: reset obs")
    assert obs.dtype == np.float32, f"{where}: obs dtype {obs.dtype}"
    assert_info_equal(info, ref_info, f"{where} reset")
    transitions = []
    for n, action in enumerate(actions):
        at = f"{where} step {n + 1} action {action} from {ref.position}"
        at += f" (actions {actions[: n + 1]})"
        obs, reward, terminated, truncated, info = env.step(action)
        ref_obs, ref_reward, ref_terminated, ref_truncated, ref_info = ref.step(action)
        transitions.append((ref_obs, ref_reward, ref_terminated, ref_truncated, ref_info))
        np.testing.assert_allclose(obs, ref_obs, rtol=0, atol=ATOL, err_msg=f"{at}: obs")
        assert abs(float(reward) - ref_reward) <= ATOL, (
            f"{at}: reward got {reward!r} want {ref_reward!r}"
        )
        assert bool(terminated) == ref_terminated, f"{at}: terminated got {terminated}"
        assert bool(truncated) == ref_truncated, f"{at}: truncated got {truncated}"
        assert_info_equal(info, ref_info, at)
        if ref_terminated or ref_truncated:
            break
    return transitions


def random_actions(rng: np.random.Generator, ref: ReferenceEnv, kind: int, n: int) -> list[int]:
    """Three behaviours: uniform, up/right-biased, and noisy shortest-path following."""
    if kind == 0:
        return [int(a) for a in rng.integers(0, 5, size=n)]
    if kind == 1:
        return [int(a) for a in rng.choice(5, size=n, p=[0.35, 0.35, 0.1, 0.1, 0.1])]
    # Noisy greedy on the BFS distance to the goal, simulated on the reference's map.
    a = ref.params.grid_size
    to_goal = bfs_distances(a, ref.obstacle_set, ref.params.goal_cell)
    cell = ref.params.start
    actions = []
    for _ in range(n):
        best = [
            act
            for act in (UP, RIGHT, DOWN, LEFT)
            if (nxt := (cell[0] + MOVES[act][0], cell[1] + MOVES[act][1])) in to_goal
            and to_goal[nxt] < to_goal.get(cell, 10**9)
        ]
        action = int(rng.integers(0, 5)) if rng.random() < 0.25 or not best else best[0]
        actions.append(action)
        dx, dy = MOVES[action]
        nxt = (cell[0] + dx, cell[1] + dy)
        if in_grid(nxt, a):
            if nxt in ref.obstacle_set or nxt == ref.params.goal_cell:
                break
            cell = nxt
    return actions


# ----------------------------------------------------------------------------------------
# Layout
# ----------------------------------------------------------------------------------------


def test_fixed_layout_is_the_spec_ascii_map():
    env = gym.make("uavnav/UAVNav-v0")
    fixed = env.unwrapped.fixed_obstacles
    assert len(FIXED_OBSTACLES_15) == 41
    assert FIXED_OBSTACLES_15 == spec_text_layout_15()  # the documented picture and prose agree
    assert [tuple(c) for c in fixed] == FIXED_OBSTACLES_15
    assert len(fixed) == 41
    assert bfs_shortest_path(15, set(FIXED_OBSTACLES_15), (0, 0), (14, 14)) == 28


# ----------------------------------------------------------------------------------------
# Random-action episodes on the env's own maps
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CONFIGS))
def test_random_episodes_match_reference(name):
    params = CONFIGS[name]
    env = make_env(params)
    fixed = fixed_layout(params, env)
    if params.grid_size == 15:
        assert sorted(tuple(c) for c in env.unwrapped.fixed_obstacles) == fixed
    n_episodes = EPISODES.get(name, EPISODES_OTHER)
    for episode in range(n_episodes):
        seed = 1000 * (list(CONFIGS).index(name) + 1) + episode
        env.reset(seed=seed)
        random_obstacles = episode_map(env)
        failures = map_rule_failures(params, fixed, random_obstacles)
        assert failures == [], f"{name} seed {seed}: draw {random_obstacles} breaks {failures}"
        ref = ReferenceEnv(params, fixed, random_obstacles)
        rng = np.random.default_rng(seed)
        actions = random_actions(rng, ref, episode % 3, params.max_steps)
        where = f"[{name}] seed {seed} map {random_obstacles}"
        run_and_compare(env, ref, actions, where, {"seed": seed})
    env.close()


# ----------------------------------------------------------------------------------------
# Handcrafted sequences
# ----------------------------------------------------------------------------------------


def handcrafted_sequences(ref: ReferenceEnv, every_crash: bool) -> dict[str, list[int]]:
    """Named action sequences built on the reference's map with BFS.

    Crashes go into every obstacle, or (to keep the run fast) into every sixth fixed one and
    every random one.
    """
    params = ref.params
    a = params.grid_size
    start, goal = params.start, params.goal_cell
    obstacles = ref.obstacle_set
    t_max = params.max_steps
    from_start = bfs_distances(a, obstacles, start)
    seqs: dict[str, list[int]] = {}
    seqs["shortest_path"] = bfs_actions(a, obstacles, start, goal)
    seqs["hover_to_truncation"] = [HOVER] * t_max
    seqs["off_grid_left_to_truncation"] = [LEFT] * t_max
    seqs["oscillate_to_truncation"] = [RIGHT, LEFT] * t_max
    # A crash into each target obstacle reachable from a free 4-neighbour.
    targets = ref.obstacles if every_crash else ref.fixed[::6] + ref.random
    for o in targets:
        approaches = []
        for act in (UP, RIGHT, DOWN, LEFT):
            dx, dy = MOVES[act]
            before = (o[0] - dx, o[1] - dy)
            if before in from_start:
                approaches.append((from_start[before], act, before))
        if approaches:
            _, act, before = min(approaches)
            kind = "random" if o in ref.random else "fixed"
            seqs[f"crash_{kind}_{o}"] = bfs_actions(a, obstacles, start, before) + [act]
    # Off every border from the nearest reachable border cell (not the goal), then a hover,
    # a second off-grid try, and on to the goal.
    borders = {
        LEFT: [(0, y) for y in range(a)],
        DOWN: [(x, 0) for x in range(a)],
        UP: [(x, a - 1) for x in range(a)],
        RIGHT: [(a - 1, y) for y in range(a)],
    }
    for act, cells in borders.items():
        reachable = [(from_start[c], c) for c in cells if c in from_start and c != goal]
        _, cell = min(reachable)
        to_border = bfs_actions(a, obstacles, start, cell)
        onwards = bfs_actions(a, obstacles, cell, goal)
        name = {LEFT: "left", DOWN: "down", UP: "up", RIGHT: "right"}[act]
        seqs[f"off_grid_{name}_at_{cell}"] = to_border + [act, HOVER, act] + onwards
    return seqs


def handcrafted_cases():
    cases = []
    for name, params in CONFIGS.items():
        sources = ["seed0"] + (["seed1"] if name in FULL_HANDCRAFTED else [])
        sources += list(PINNED) if params.n_random == 6 else []
        for source in sources:
            cases.append(pytest.param(name, source, id=f"{name}-{source}"))
    return cases


@pytest.mark.parametrize(("name", "source"), handcrafted_cases())
def test_handcrafted_sequences_match_reference(name, source):
    params = CONFIGS[name]
    env = make_env(params)
    fixed = fixed_layout(params, env)
    if source in PINNED:
        cells = [list(c) for c in PINNED[source]]
        reset_kwargs = {"seed": 0, "options": {"random_obstacles": cells}}
    else:
        reset_kwargs = {"seed": int(source[-1])}
    env.reset(**reset_kwargs)
    random_obstacles = episode_map(env)
    if source in PINNED:
        assert random_obstacles == sorted(PINNED[source])
    ref = ReferenceEnv(params, fixed, random_obstacles)
    seqs = handcrafted_sequences(ref, every_crash=name in FULL_HANDCRAFTED)
    assert len(seqs) >= 8
    for scenario, actions in seqs.items():
        where = f"[{name}] map {random_obstacles} scenario {scenario}"
        transitions = run_and_compare(env, ref, actions, where, reset_kwargs)
        check_intent(ref, scenario, actions, transitions, where)
    env.close()


def check_intent(ref: ReferenceEnv, scenario: str, actions, transitions, where: str) -> None:
    """The sequence does what its name says whenever it fits in T_max steps."""
    t_max = ref.params.max_steps
    last_info = transitions[-1][4]
    if scenario == "shortest_path":
        if len(actions) <= t_max:
            assert last_info["is_success"] and transitions[-1][2], where
            assert len(transitions) == ref.shortest_path, where
    elif scenario.endswith("to_truncation"):
        assert len(transitions) == t_max, where
        assert transitions[-1][3] and not transitions[-1][2], where
        assert all(not t[3] for t in transitions[:-1]), where
    elif scenario.startswith("crash_"):
        if len(actions) <= t_max:
            assert last_info["collision"] and transitions[-1][2], where
            assert len(transitions) == len(actions), where
    elif scenario.startswith("off_grid_"):
        k = len(actions) - len(transitions)  # steps not taken (truncated early)
        n_border = actions.index(HOVER) - 1 if HOVER in actions else None
        if k == 0 and n_border is not None:
            assert transitions[n_border][4]["off_grid"], where
            assert transitions[n_border + 2][4]["off_grid"], where
            assert transitions[-1][4]["is_success"], where


def test_draws_cover_every_eligible_cell():
    """Uniform draws over the free cells outside the safe zones ("Random obstacles"): over 1000
    seeds every such cell that keeps the 28-step path on its own turns up, at Chebyshev distance
    exactly 2 included, and nothing else does."""
    env = gym.make("uavnav/UAVNav-v0")
    fixed = set(FIXED_OBSTACLES_15)
    counts: dict[Cell, int] = {}
    for seed in range(1000):
        env.reset(seed=seed)
        for cell in episode_map(env):
            counts[cell] = counts.get(cell, 0) + 1
    eligible = [
        (x, y)
        for x in range(15)
        for y in range(15)
        if (x, y) not in fixed and max(x, y) >= 2 and max(14 - x, 14 - y) >= 2
    ]
    keeps_28 = [c for c in eligible if bfs_shortest_path(15, fixed | {c}, (0, 0), (14, 14)) == 28]
    assert len(eligible) == 225 - 41 - 2 * 4  # each safe zone is the 2x2 corner block
    assert set(counts) == set(keeps_28)
    assert {(2, 0), (2, 2), (0, 2), (12, 14), (14, 12)} <= set(counts)
    # 6000 cells over 170 candidates, about 35 each; loose bounds (the seeds are fixed).
    assert 10 <= min(counts.values()) and max(counts.values()) <= 80


def test_pinned_maps_under_the_reference_rules():
    assert map_rule_failures(RefParams(), FIXED_OBSTACLES_15, PINNED_6) == []
    assert map_rule_failures(RefParams(), FIXED_OBSTACLES_15, PINNED_DETOUR_6) == ["shortest_path"]
    fixed = set(FIXED_OBSTACLES_15)
    assert bfs_shortest_path(15, fixed | set(PINNED_DETOUR_6), (0, 0), (14, 14)) == 34


# ----------------------------------------------------------------------------------------
# The vector env (docs/environment.md, "Vector env": "exactly the single env's semantics")
# ----------------------------------------------------------------------------------------


def vector_info(info: dict, i: int) -> dict:
    return {key: value[i] for key, value in info.items() if not key.startswith("_")}


@pytest.mark.parametrize(
    "name", ["default", "obs_grid", "progress_and_cost", "max_steps_12", "n_random_0", "physics"]
)
def test_vector_env_matches_reference(name):
    params = CONFIGS[name]
    n_envs = 6
    envs = gym.make_vec(
        "uavnav/UAVNav-v0",
        num_envs=n_envs,
        vectorization_mode="vector_entry_point",
        **params.env_kwargs(),
    )
    # Gymnasium's default autoreset: the step after an episode's end is a reset step.
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    fixed = FIXED_OBSTACLES_15
    assert sorted(tuple(c) for c in envs.unwrapped.fixed_obstacles) == fixed

    def vector_map(i: int) -> list[Cell]:
        cells = np.asarray(envs.unwrapped.random_obstacles[i]).reshape(-1, 2)
        return sorted((int(x), int(y)) for x, y in cells)

    def new_reference(i: int, where: str) -> tuple[ReferenceEnv, tuple]:
        cells = vector_map(i)
        assert map_rule_failures(params, fixed, cells) == [], f"{where}: bad draw {cells}"
        ref = ReferenceEnv(params, fixed, cells)
        return ref, ref.reset()

    obs, info = envs.reset(seed=7)
    refs = []
    for i in range(n_envs):
        ref, (ref_obs, ref_info) = new_reference(i, f"[{name}] env {i} reset")
        refs.append(ref)
        np.testing.assert_allclose(obs[i], ref_obs, rtol=0, atol=ATOL)
        assert_info_equal(vector_info(info, i), ref_info, f"[{name}] env {i} reset")
    rng = np.random.default_rng(7)
    reset_next = [False] * n_envs
    episodes_ended = 0
    for t in range(120):
        actions = rng.choice(5, size=n_envs, p=[0.3, 0.3, 0.15, 0.15, 0.1])
        obs, reward, terminated, truncated, info = envs.step(actions)
        for i in range(n_envs):
            where = f"[{name}] env {i} vector step {t + 1} action {actions[i]}"
            if reset_next[i]:
                refs[i], (ref_obs, _) = new_reference(i, where)
                np.testing.assert_allclose(obs[i], ref_obs, rtol=0, atol=ATOL, err_msg=where)
                assert reward[i] == 0.0 and not terminated[i] and not truncated[i], where
                reset_next[i] = False
                continue
            where += f" from {refs[i].position} map {refs[i].random}"
            ref_obs, ref_reward, ref_term, ref_trunc, ref_info = refs[i].step(int(actions[i]))
            np.testing.assert_allclose(obs[i], ref_obs, rtol=0, atol=ATOL, err_msg=where)
            assert abs(float(reward[i]) - ref_reward) <= ATOL, (
                f"{where}: reward got {reward[i]!r} want {ref_reward!r}"
            )
            assert bool(terminated[i]) == ref_term, f"{where}: terminated"
            assert bool(truncated[i]) == ref_trunc, f"{where}: truncated"
            assert_info_equal(vector_info(info, i), ref_info, where)
            reset_next[i] = ref_term or ref_trunc
            episodes_ended += reset_next[i]
    assert episodes_ended >= n_envs  # autoreset exercised
    envs.close()


# ----------------------------------------------------------------------------------------
# Calibration (docs/environment.md, "Calibration"), on the reference's reward, which the
# tests above tie to the env's
# ----------------------------------------------------------------------------------------


def calibration(n_maps: int) -> list[tuple[int, float, bool, int]]:
    env = gym.make("uavnav/UAVNav-v0")
    params = RefParams()
    results = []
    for seed in range(n_maps):
        _, info = env.reset(seed=seed)
        obstacles = FIXED_OBSTACLES_15 + episode_map(env)
        steps, total, success = optimal_policy_rollout(params, obstacles, gamma=0.99)
        results.append((steps, total, success, info["shortest_path"]))
    return results


def check_calibration(results) -> None:
    on_shortest = sum(1 for steps, _, ok, sp in results if ok and steps == sp)
    assert on_shortest >= 0.99 * len(results), f"{on_shortest}/{len(results)} on the bound"
    returns = [total for _, total, ok, _ in results if ok]
    # "within a few units of 100", the band test_oracle.py checks on the env itself: [95, 110].
    # The paper's reward (no shaping, no cost) gives 101.7-104.2; the shipped r_progress = 20
    # with step_cost = 0.6 adds 20 - 28 x 0.6 = 3.2 along a shortest path: 104.3-107.4.
    assert 95.0 <= min(returns) and max(returns) <= 110.0, (min(returns), max(returns))


def test_calibration_on_40_maps():
    check_calibration(calibration(40))


@pytest.mark.slow
def test_calibration_on_1000_maps():
    check_calibration(calibration(1000))
