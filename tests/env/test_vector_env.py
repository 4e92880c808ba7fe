"""The numpy-batched vector env (docs/environment.md, "Vector env"): the single env's
semantics, sub-env by sub-env."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_match import check_environments_match
from gymnasium.vector import AutoresetMode

import uavnav  # noqa: F401  (registers the env)
from uavnav.env import ENV_ID, EnvConfig, UAVNavEnv, UAVNavVectorEnv
from uavnav.env.dynamics import map_tables
from uavnav.env.grid import MOVES, N_ACTIONS, occupancy, shortest_path, shortest_path_length
from uavnav.env.vector import shortest_routes

INFO_KEYS = (
    "position",
    "step",
    "signal",
    "link_ok",
    "off_grid",
    "collision",
    "is_success",
    "reward_terms",
    "shortest_path",
)

CONFIGS = {
    "default": {},
    "grid_obs": {"obs_mode": "grid"},
    "other_map": {
        "grid_size": 12,
        "n_random": 8,
        "max_steps": 30,
        "r_progress": 5.0,
        "step_cost": 0.1,
        "require_shortest_path": False,
        "kappa": 0.5,
    },
    # 21 offsets within sqrt(d_min): sigma and phi6 kept per cell instead of by pattern
    "wide_hinge": {"d_min": 5.5, "require_shortest_path": False},
    # nothing to draw: each sub-env's choice calls are real ones (ChoiceStreams not batched)
    "no_random": {"n_random": 0},
}


def assert_row_matches(i, obs, reward, terminated, truncated, info, single):
    """Sub-env ``i`` of a vector step equals the single env's ``(obs, r, te, tr, info)``."""
    s_obs, s_reward, s_terminated, s_truncated, s_info = single
    np.testing.assert_array_equal(obs[i], s_obs)
    assert reward[i] == s_reward  # to the last bit
    assert terminated[i] == s_terminated and truncated[i] == s_truncated
    assert_info_row(info, i, s_info)


def assert_info_row(info, i, s_info):
    assert set(s_info) == set(INFO_KEYS)
    assert {k for k in info if not k.startswith("_")} == set(INFO_KEYS)
    for key, value in s_info.items():
        assert info[f"_{key}"][i], key
        np.testing.assert_array_equal(info[key][i], np.asarray(value), err_msg=key)


def lockstep(vec, singles, rng, n_steps, done=None):
    """Step ``vec`` and the single envs on the same random actions, the singles autoreset by
    hand as NEXT_STEP mode prescribes; assert every step equal. Returns the episodes ended.
    ``done`` (updated in place) carries the sub-envs due to autoreset from one call to the
    next; without it, none is."""
    n = len(singles)
    done = np.zeros(n, dtype=bool) if done is None else done
    episodes = 0
    for _ in range(n_steps):
        actions = rng.integers(0, N_ACTIONS, size=n)
        out = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:
                s_obs, s_info = env.reset()
                single = (s_obs, 0.0, False, False, s_info)
            else:
                single = env.step(actions[i])
            assert_row_matches(i, *out, single)
            done[i] = single[2] or single[3]
            episodes += int(done[i])
        np.testing.assert_array_equal(
            vec.random_obstacles,
            [np.asarray(env.random_obstacles).reshape(-1, 2) for env in singles],
        )
    return episodes


@pytest.mark.parametrize("name", list(CONFIGS))
def test_matches_single_envs(name):
    kwargs = CONFIGS[name]
    n, seed = 6, 100
    vec = UAVNavVectorEnv(num_envs=n, **kwargs)
    singles = [UAVNavEnv(**kwargs) for _ in range(n)]
    obs, info = vec.reset(seed=seed)
    assert obs.shape == (n, singles[0].observation_space.shape[0]) and obs.dtype == np.float32
    for i, env in enumerate(singles):
        s_obs, s_info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], s_obs)
        assert_info_row(info, i, s_info)
    episodes = lockstep(vec, singles, np.random.default_rng(0), 240)
    assert episodes >= 40  # many autoresets were compared
    # a later explicit reset with a list of seeds, then more steps
    seeds = [7, None, 9, None, 11, 12]
    obs, info = vec.reset(seed=seeds)
    for i, env in enumerate(singles):
        s_obs, s_info = env.reset(seed=seeds[i])
        np.testing.assert_array_equal(obs[i], s_obs)
        assert_info_row(info, i, s_info)
    lockstep(vec, singles, np.random.default_rng(1), 60)


def as_comparable(info):
    """SyncVectorEnv batches the position tuples into an object array; make it [N, 2] int."""
    out = dict(info)
    out["position"] = np.array(
        [p if p is not None else (0, 0) for p in info["position"]], dtype=np.int64
    )
    return out


def assert_same_batch(out_a, out_b):
    *arrays_a, info_a = out_a
    *arrays_b, info_b = out_b
    np.testing.assert_array_equal(arrays_a[0], arrays_b[0])  # observations
    if len(arrays_a) == 4:  # a step: reward, terminated, truncated too
        np.testing.assert_array_equal(arrays_a[1], arrays_b[1])
        for a, b in zip(arrays_a[2:], arrays_b[2:], strict=True):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype == np.bool_
    info_a, info_b = as_comparable(info_a), info_b
    assert list(info_a) == list(info_b)  # same keys, same order
    for key in info_a:
        np.testing.assert_array_equal(info_a[key], info_b[key], err_msg=key)
        assert info_a[key].dtype == info_b[key].dtype, key


def test_matches_sync_vector_env():
    n = 5
    sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync")
    vec = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
    assert isinstance(vec, UAVNavVectorEnv)
    assert vec.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"]
    assert vec.observation_space == sync.observation_space
    assert vec.action_space == sync.action_space
    assert vec.single_observation_space == sync.single_observation_space
    assert vec.single_action_space == sync.single_action_space
    pinned = [[4, 6], [6, 12], [9, 1], [9, 9], [10, 13], [13, 4]]
    rng = np.random.default_rng(3)
    for reset_kwargs in (
        {"seed": 21},
        {"seed": None},
        {"seed": [5, 4, 3, 2, 1]},
        {"options": {"random_obstacles": pinned}},
    ):
        assert_same_batch(sync.reset(**reset_kwargs), vec.reset(**reset_kwargs))
        for _ in range(120):
            actions = rng.integers(0, N_ACTIONS, size=n)
            assert_same_batch(sync.step(actions), vec.step(actions))
    # a partial reset through reset_mask, then a step that autoresets some sub-envs
    mask = np.array([True, False, True, False, False])
    assert_same_batch(
        sync.reset(seed=[1, 2, 3, 4, 5], options={"reset_mask": mask.copy()}),
        vec.reset(seed=[1, 2, 3, 4, 5], options={"reset_mask": mask.copy()}),
    )
    for _ in range(60):
        actions = rng.integers(0, N_ACTIONS, size=n)
        assert_same_batch(sync.step(actions), vec.step(actions))
    assert vec.np_random_seed == sync.np_random_seed


def test_episode_statistics_wrapper_matches_sync():
    """Gymnasium's vector wrappers read our infos and autoresets as they read SyncVectorEnv's."""
    n = 4
    wrap = gym.wrappers.vector.RecordEpisodeStatistics
    sync = wrap(gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync"))
    vec = wrap(gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point"))
    sync.reset(seed=0)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(150):
        actions = rng.integers(0, N_ACTIONS, size=n)
        info_s, info_v = sync.step(actions)[-1], vec.step(actions)[-1]
        if "episode" in info_s:
            ended += int(info_s["_episode"].sum())
            np.testing.assert_array_equal(info_s["_episode"], info_v["_episode"])
            np.testing.assert_allclose(info_s["episode"]["r"], info_v["episode"]["r"], atol=1e-9)
            np.testing.assert_array_equal(info_s["episode"]["l"], info_v["episode"]["l"])
        else:
            assert "episode" not in info_v
    assert ended >= 10
    listed = gym.wrappers.vector.DictInfoToList(
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    )
    _, infos = listed.reset(seed=0)
    assert [tuple(i["position"]) for i in infos] == [(0, 0), (0, 0)]


def test_gymnasium_environment_match():
    """gymnasium's own match check against SyncVectorEnv (it supports one sub-env)."""
    sync = gym.make_vec(ENV_ID, num_envs=1, vectorization_mode="sync")
    vec = gym.make_vec(ENV_ID, num_envs=1, vectorization_mode="vector_entry_point")
    # positions differ in container type only (object array of tuples vs [N, 2] int), and the
    # rewards are held to 1e-12 in the tests above rather than bit for bit
    check_environments_match(
        sync, vec, num_steps=300, seed=4, skip_rew=True, info_comparison="keys-equivalence"
    )


def test_spaces_and_returned_data():
    vec = UAVNavVectorEnv(num_envs=3)
    obs, _ = vec.reset(seed=0)
    assert vec.observation_space.contains(obs)
    obs[:] = 0.5  # the returned observation is a copy
    obs2, reward, terminated, truncated, _ = vec.step(np.array([1, 1, 0]))
    assert vec.observation_space.contains(obs2)
    assert not np.shares_memory(obs, obs2)
    np.testing.assert_array_equal(obs2[:, :2] * 14, [[1, 0], [1, 0], [0, 1]])
    assert reward.dtype == np.float64 and reward.shape == (3,)
    assert terminated.dtype == truncated.dtype == np.bool_


def test_maps_match_map_tables():
    for kwargs in CONFIGS.values():
        vec = UAVNavVectorEnv(num_envs=8, **kwargs)
        vec.reset(seed=3)
        cfg = vec.config
        for i in range(vec.num_envs):
            cells = vec.fixed_obstacles + [tuple(c) for c in vec.random_obstacles[i]]
            tables = map_tables(occupancy(cells, cfg.grid_size), cfg)
            np.testing.assert_array_equal(
                vec.occupancy[i], tables.occupancy, err_msg=f"sub-env {i}: the map's occupancy"
            )
            np.testing.assert_array_equal(
                vec.signal_field[i].reshape(-1), tables.signal, err_msg=f"sub-env {i}: sigma"
            )


#: six pinned random obstacles on the default 15 x 15 map (clear of the safe zones)
HAND_PINS = [(0, 5), (2, 7), (5, 13), (9, 1), (13, 5), (13, 6)]
#: sigma(p) = exp(-2.5 * ||p / 14||^2) * 0.7^m(p) (docs/environment.md, "Signal model"), m(p)
#: the obstacles among p and its 8 neighbours, counted by hand on the paper layout plus HAND_PINS
HAND_SIGNAL = {
    (0, 0): 1.0,  # nothing in (0..1, 0..1): exp(0) * 0.7^0
    (14, 14): 0.006738,  # nothing in (13..14, 13..14): exp(-2.5 * 392 / 196) = exp(-5)
    (2, 0): 0.465627,  # walls (3,0), (3,1): exp(-2.5 * 4 / 196) * 0.7^2 = 0.950259 * 0.49
    (1, 6): 0.305658,  # pins (0,5), (2,7): exp(-2.5 * 37 / 196) * 0.49 = 0.623792 * 0.49
    (13, 5): 0.041261,  # pins (13,5), (13,6): exp(-2.5 * 194 / 196) * 0.49 = 0.084206 * 0.49
    # walls (11,4), (11,5), (11,6) and pins (13,5), (13,6): 0.115832 * 0.7^5 = 0.115832 * 0.16807
    (12, 5): 0.019468,
}


@pytest.mark.parametrize("draws", ["per_env", "shared"])
def test_signal_field_by_hand(draws):
    """The vector env's sigma on a pinned map equals the signal model worked out by hand."""
    vec = UAVNavVectorEnv(num_envs=2, draws=draws)
    vec.reset(seed=0, options={"random_obstacles": [list(c) for c in HAND_PINS]})
    assert sorted(map(tuple, vec.random_obstacles[1].tolist())) == HAND_PINS
    for i in range(vec.num_envs):
        for (x, y), want in HAND_SIGNAL.items():
            got = vec.signal_field[i, x, y]
            assert got == pytest.approx(want, abs=1e-6), f"sub-env {i}: sigma{(x, y)} is {got}"


@pytest.mark.parametrize("name", list(CONFIGS))
def test_goal_reward_matches_single_env(name):
    """Random actions never reach the goal: follow a shortest path, in the vector env's sub-env 1
    and in a single env, and compare every step (the r_goal branch of Eq. 2 included)."""
    vec = UAVNavVectorEnv(num_envs=3, **CONFIGS[name])
    single = UAVNavEnv(**CONFIGS[name])
    cfg = vec.config
    vec.reset(seed=11)
    single.reset(seed=12)
    path = shortest_path(vec.occupancy[1], cfg.start, cfg.goal)
    moves = {tuple(d): a for a, d in enumerate(MOVES.tolist())}
    actions = [moves[(q[0] - p[0], q[1] - p[1])] for p, q in zip(path, path[1:], strict=False)]
    assert len(actions) == vec.shortest_path[1]
    for action in actions:
        out = vec.step(np.array([4, action, 4]))
        single_out = single.step(action)
        assert_row_matches(1, *out, single_out)
    assert out[2][1] and out[4]["is_success"][1] and out[1][1] > cfg.r_goal - 1


@pytest.mark.parametrize("grid_size", [15, 12])
def test_shortest_routes_prove_the_path_length(grid_size):
    """The shortcuts of the rejection test: each route is a shortest path of the fixed layout, so
    a draw that leaves one route free keeps the fixed shortest path, and one that blocks a cell
    on every route loses it (the BFS agrees)."""
    vec = UAVNavVectorEnv(num_envs=1, grid_size=grid_size)
    cfg, a = vec.config, grid_size
    fixed = occupancy(vec.fixed_obstacles, a)
    bits, on_every = shortest_routes(fixed, cfg.start, cfg.goal)
    assert bits.dtype == np.uint64 and bits.shape == (a * a,)
    for r in range(64):
        cells = np.flatnonzero(bits & np.uint64(1 << r))
        assert len(cells) == vec.fixed_shortest_path + 1
        off_route = occupancy([divmod(int(c), a) for c in np.setdiff1d(np.arange(a * a), cells)], a)
        assert shortest_path_length(off_route, cfg.start, cfg.goal) == vec.fixed_shortest_path
    if grid_size == 15:  # the gaps of the left and centre walls, and the cells either side
        assert {(3, 4), (7, 8)} <= {divmod(int(c), a) for c in np.flatnonzero(on_every)}
    free = np.argwhere(~fixed)
    rng = np.random.default_rng(0)
    kept = lost = 0
    for _ in range(300):
        cells = free[rng.choice(len(free), size=8, replace=False)]
        flat = cells[:, 0] * a + cells[:, 1]
        occ = fixed.copy()
        occ[cells[:, 0], cells[:, 1]] = True
        length = shortest_path_length(occ, cfg.start, cfg.goal)
        if np.bitwise_or.reduce(bits[flat]) != ~np.uint64(0):
            assert length == vec.fixed_shortest_path
            kept += 1
        if on_every[flat].any():
            assert length != vec.fixed_shortest_path
            lost += 1
    assert kept > 100 and lost > 20


def test_pinned_obstacles():
    n = 3
    cells = [[13, 4], [4, 6], [9, 9], [6, 12], [9, 1], [10, 13]]
    vec = UAVNavVectorEnv(num_envs=n)
    single = UAVNavEnv()
    obs, info = vec.reset(seed=0, options={"random_obstacles": cells})
    s_obs, s_info = single.reset(options={"random_obstacles": cells})
    for i in range(n):
        np.testing.assert_array_equal(obs[i], s_obs)
        assert_info_row(info, i, s_info)
    np.testing.assert_array_equal(vec.random_obstacles, [sorted(cells)] * n)

    other = [[5, 5], [5, 6], [9, 2], [9, 3], [12, 8], [13, 8]]
    obs, info = vec.reset(seed=0, options={"random_obstacles": [cells, None, other]})
    np.testing.assert_array_equal(vec.random_obstacles[0], sorted(cells))
    np.testing.assert_array_equal(vec.random_obstacles[2], sorted(other))
    drawn = UAVNavEnv()
    np.testing.assert_array_equal(obs[1], drawn.reset(seed=1)[0])  # sub-env 1 drew with seed 1

    # every rule the single env checks, with its message
    for bad, rule in (
        ([[13, 4]] * 6, "distinct"),
        (cells[:5], "exactly n_random"),
        ([[3, 1]] + cells[1:], "fixed obstacle"),
        ([[1, 1]] + cells[1:], "safe zone"),
        ([[15, 4]] + cells[1:], "outside"),
    ):
        with pytest.raises(ValueError, match=rule):
            single.reset(options={"random_obstacles": bad})
        with pytest.raises(ValueError, match=rule):
            vec.reset(options={"random_obstacles": bad})
        with pytest.raises(ValueError, match=rule):
            vec.reset(options={"random_obstacles": [cells, bad, None]})
    with pytest.raises(ValueError, match="num_envs=3"):
        vec.reset(options={"random_obstacles": [cells, cells]})
    # the right wall's gap (11, 9) and its open top (11, 12..14) closed: no route left
    walled = UAVNavVectorEnv(num_envs=2, n_random=4)
    blocked = [[11, 9], [11, 12], [11, 13], [11, 14]]
    with pytest.raises(ValueError, match="unreachable.*sub-env 1"):
        walled.reset(options={"random_obstacles": [[[5, 5], [5, 6], [9, 2], [9, 3]], blocked]})


def test_grid_observation():
    vec = UAVNavVectorEnv(num_envs=4, obs_mode="grid")
    a = vec.grid_size
    obs, _ = vec.reset(seed=5)
    assert obs.shape == (4, a * a + 3)
    for i in range(4):
        expected = occupancy(vec.fixed_obstacles + [tuple(c) for c in vec.random_obstacles[i]], a)
        np.testing.assert_array_equal(obs[i, : a * a], expected.reshape(-1))
    np.testing.assert_array_equal(obs[:, a * a : a * a + 2], 0.0)
    np.testing.assert_array_equal(obs[:, -1], vec.signal_field[:, 0, 0].astype(np.float32))
    obs, *_ = vec.step(np.array([0, 1, 4, 2]))
    np.testing.assert_array_equal(
        obs[:, a * a : a * a + 2] * (a - 1), [[0, 1], [1, 0], [0, 0], [0, 0]]
    )


def test_make_vec_kwargs_reach_the_config():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vec = gym.make_vec(
            ENV_ID,
            num_envs=3,
            vectorization_mode="vector_entry_point",
            grid_size=12,
            max_steps=25,
            obs_mode="grid",
            r_goal=50.0,
        )
    assert isinstance(vec, UAVNavVectorEnv) and vec.num_envs == 3
    assert (vec.config.grid_size, vec.config.max_steps, vec.config.r_goal) == (12, 25, 50.0)
    assert vec.observation_space.shape == (3, 12 * 12 + 3)
    assert vec.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert vec.spec.id == ENV_ID and vec.spec.kwargs["grid_size"] == 12
    # a vector entry point is the default vectorisation; config= works as for gymnasium.make
    default = gym.make_vec(ENV_ID, num_envs=2, config=EnvConfig(n_random=3))
    assert isinstance(default, UAVNavVectorEnv) and default.config.n_random == 3
    with pytest.raises(ValueError, match="env.grid_size"):
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", grid_size=3)


def test_truncation_and_autoreset():
    vec = UAVNavVectorEnv(num_envs=2, max_steps=3)
    vec.reset(seed=0)
    hover = np.full(2, 4)
    for step in (1, 2):
        _, _, terminated, truncated, info = vec.step(hover)
        assert not terminated.any() and not truncated.any()
        np.testing.assert_array_equal(info["step"], [step, step])
    _, _, terminated, truncated, info = vec.step(hover)
    assert truncated.all() and not terminated.any()
    # the next step ignores the actions (even invalid ones) and resets
    obs, reward, terminated, truncated, info = vec.step(np.array([9, -1]))
    np.testing.assert_array_equal(reward, 0.0)
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(info["step"], 0)
    np.testing.assert_array_equal(info["reward_terms"], 0.0)
    np.testing.assert_array_equal(info["position"], 0)
    np.testing.assert_array_equal(obs[:, :2], 0.0)


def test_errors():
    with pytest.raises(ValueError, match="num_envs"):
        UAVNavVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="render_mode"):
        UAVNavVectorEnv(num_envs=2, render_mode="rgb_array")
    vec = UAVNavVectorEnv(num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros(2, dtype=int))
    with pytest.raises(ValueError, match="2 entries"):
        vec.reset(seed=[1, 2, 3])
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="sub-env 1"):
        vec.step(np.array([0, 5]))
    with pytest.raises(ValueError, match="integers"):
        vec.step(np.array([0.5, 1.0]))
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.zeros(2, dtype=bool)})
    crowded = {"n_random": 150, "max_draws": 3}
    with pytest.raises(RuntimeError, match="3 draws of 150 random obstacles"):
        UAVNavEnv(**crowded).reset(seed=0)
    with pytest.raises(RuntimeError, match="3 draws of 150 random obstacles"):
        UAVNavVectorEnv(num_envs=2, **crowded).reset(seed=0)


def test_large_batch_rows_match_single_envs():
    n = 512
    vec = UAVNavVectorEnv(num_envs=n)
    obs, _ = vec.reset(seed=1000)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, N_ACTIONS, size=(30, n))
    rows = (0, 257, n - 1)
    singles = {i: UAVNavEnv() for i in rows}
    for i, env in singles.items():
        np.testing.assert_array_equal(obs[i], env.reset(seed=1000 + i)[0])
    done = dict.fromkeys(rows, False)
    for t in range(len(actions)):
        out = vec.step(actions[t])
        for i, env in singles.items():
            if done[i]:
                s_obs, s_info = env.reset()
                single = (s_obs, 0.0, False, False, s_info)
            else:
                single = env.step(actions[t, i])
            assert_row_matches(i, *out, single)
            done[i] = single[2] or single[3]


def generator_key(generator):
    """What decides a generator's future outputs (``uinteger`` only counts while held)."""
    s = generator.bit_generator.state
    return s["state"], s["has_uint32"], s["uinteger"] if s["has_uint32"] else None


@pytest.mark.parametrize("rejected", [False, True])
def test_generators_end_where_the_single_envs_do(rejected):
    """The batched choice calls leave each sub-env's generator where the single env's is; where
    a 32-bit draw is rejected (forced here for every draw) the sub-env takes its generator's
    real choice calls, with the same result."""
    n, seed = 5, 40
    vec = UAVNavVectorEnv(num_envs=n)
    if rejected:
        vec._streams._threshold[:] = 2**32 - 1
    singles = [UAVNavEnv() for _ in range(n)]
    vec.reset(seed=seed)
    for i, env in enumerate(singles):
        env.reset(seed=seed + i)
    assert lockstep(vec, singles, np.random.default_rng(2), 60) >= 5
    assert vec.np_random_seed == tuple(seed + i for i in range(n))  # reading it changes nothing
    lockstep(vec, singles, np.random.default_rng(4), 60)
    for generator, env in zip(vec.np_random, singles, strict=True):
        assert generator_key(generator) == generator_key(env.np_random)
    # handed out, drawn from by their owner, they go on from there
    for generator, env in zip(vec.np_random, singles, strict=True):
        generator.random(3), env.np_random.random(3)
    lockstep(vec, singles, np.random.default_rng(3), 60)
    for generator, env in zip(vec.np_random, singles, strict=True):
        assert generator_key(generator) == generator_key(env.np_random)


def test_interleaved_resets_and_draws_keep_every_sub_env_single():
    """Random interleavings of partial reseeds, pinned resets and owners drawing from handed-out
    generators, between lockstep runs: each sub-env stays its single env (prepared draws are
    dropped whenever the generator may have moved)."""
    n, rng = 6, np.random.default_rng(7)
    cells = [[13, 4], [4, 6], [9, 9], [6, 12], [9, 1], [10, 13]]
    vec = UAVNavVectorEnv(num_envs=n)
    singles = [UAVNavEnv() for _ in range(n)]
    vec.reset(seed=50)
    for i, env in enumerate(singles):
        env.reset(seed=50 + i)
    done = np.zeros(n, dtype=bool)  # sub-envs whose episode ended: the next step resets them
    for round_ in range(30):
        lockstep(vec, singles, rng, int(rng.integers(1, 30)), done)
        mask = rng.random(n) < 0.5
        mask[rng.integers(n)] = True
        what = round_ % 3
        if what == 0:  # reseed some of the masked sub-envs, redraw the others
            seeds = [int(s) if rng.random() < 0.5 else None for s in rng.integers(0, 999, n)]
            obs, info = vec.reset(seed=seeds, options={"reset_mask": mask})
            expected = {i: singles[i].reset(seed=seeds[i]) for i in np.flatnonzero(mask)}
        elif what == 1:  # pinned obstacles for some, a draw for the others
            pinned = [cells if rng.random() < 0.5 else None for _ in range(n)]
            obs, info = vec.reset(options={"reset_mask": mask, "random_obstacles": pinned})
            expected = {
                i: singles[i].reset(options={"random_obstacles": pinned[i]})
                if pinned[i] is not None
                else singles[i].reset()
                for i in np.flatnonzero(mask)
            }
        else:  # owners draw from some generators, then those sub-envs reset
            for i in np.flatnonzero(mask):
                k = int(rng.integers(1, 5))
                vec.np_random[i].random(k), singles[i].np_random.random(k)
            obs, info = vec.reset(options={"reset_mask": mask})
            expected = {i: singles[i].reset() for i in np.flatnonzero(mask)}
        for i, (s_obs, s_info) in expected.items():
            np.testing.assert_array_equal(obs[i], s_obs)
            assert_info_row(info, i, s_info)
        done[mask] = False
    for generator, env in zip(vec.np_random, singles, strict=True):
        assert generator_key(generator) == generator_key(env.np_random)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_shared_draws_step_as_single_envs_on_their_maps(name):
    """draws="shared": each sub-env's map is a valid draw (the "Random obstacles" rules,
    its BFS length, its tables), and on that map the sub-env steps exactly as a single env
    with those obstacles pinned, through autoresets (which draw again from the shared
    generator)."""
    kwargs = CONFIGS[name]
    n = 16
    vec = UAVNavVectorEnv(num_envs=n, draws="shared", **kwargs)
    cfg = vec.config
    fixed = set(vec.fixed_obstacles)
    safe_start = {(x, y) for x in range(2) for y in range(2)}
    far = cfg.grid_size - 1
    safe_goal = {(far - x, far - y) for x in range(2) for y in range(2)}
    singles = [UAVNavEnv(**kwargs) for _ in range(n)]
    obs, info = vec.reset(seed=5)
    rng = np.random.default_rng(0)

    def check_maps(rows):
        for i in rows:
            cells = [tuple(c) for c in vec.random_obstacles[i].tolist()]
            assert len(set(cells)) == cfg.n_random and cells == sorted(cells)
            assert not set(cells) & (fixed | safe_start | safe_goal)
            occ = occupancy(vec.fixed_obstacles + cells, cfg.grid_size)
            length = shortest_path_length(occ, cfg.start, cfg.goal)
            assert length == vec.shortest_path[i] >= 0
            if cfg.require_shortest_path:
                assert length == vec.fixed_shortest_path
            tables = map_tables(occ, cfg)
            np.testing.assert_array_equal(vec.signal_field[i].reshape(-1), tables.signal)
            s_obs, s_info = singles[i].reset(options={"random_obstacles": cells})
            np.testing.assert_array_equal(obs[i], s_obs)
            assert_info_row(info, i, s_info)

    check_maps(range(n))
    resets = 0
    for _ in range(120):
        actions = rng.integers(0, N_ACTIONS, n)
        was_done = vec._autoreset.copy()
        obs, reward, terminated, truncated, info = vec.step(actions)
        check_maps(np.flatnonzero(was_done))
        resets += int(was_done.sum())
        for i in np.flatnonzero(~was_done):
            assert_row_matches(
                i, obs, reward, terminated, truncated, info, singles[i].step(int(actions[i]))
            )
    assert resets > n  # the autoresets were exercised


def test_shared_draws_are_reproducible_and_uniform():
    """Same seed, same maps; and the random cells follow the per-env (single env) draw's
    distribution: a chi-square of the cell counts over 4000 maps of each stays far below what a
    biased draw gives (~ its degrees of freedom for equal distributions)."""
    n = 4000
    first = UAVNavVectorEnv(num_envs=n, draws="shared")
    first.reset(seed=1)
    again = UAVNavVectorEnv(num_envs=n, draws="shared")
    again.reset(seed=1)
    np.testing.assert_array_equal(first.random_obstacles, again.random_obstacles)
    per_env = UAVNavVectorEnv(num_envs=n)
    per_env.reset(seed=1)
    cells = first._candidates
    index = {tuple(c): k for k, c in enumerate(cells.tolist())}

    def counts(vec):
        flat = [index[tuple(c)] for c in vec.random_obstacles.reshape(-1, 2).tolist()]
        return np.bincount(flat, minlength=len(cells)).astype(float)

    a, b = counts(first), counts(per_env)
    keep = (a + b) > 0
    chi2 = float((((a - b) ** 2)[keep] / (a + b)[keep]).sum())
    dof = int(keep.sum()) - 1
    assert chi2 < dof + 6 * np.sqrt(2 * dof), (chi2, dof)
    # a draw biased toward low candidate indices fails the same test by far
    biased = np.bincount(
        np.random.default_rng(0).integers(0, len(cells) // 2, size=int(a.sum())),
        minlength=len(cells),
    ).astype(float)
    keep = (biased + b) > 0
    assert float((((biased - b) ** 2)[keep] / (biased + b)[keep]).sum()) > 10 * dof


def test_shared_draws_arguments():
    with pytest.raises(ValueError, match="draws"):
        UAVNavVectorEnv(num_envs=2, draws="batched")
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", draws="shared")
    assert vec.unwrapped.draws == "shared"
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2])
    vec.reset(seed=3)
    assert vec.unwrapped.np_random_seed == 3
    assert isinstance(vec.unwrapped.np_random, np.random.Generator)
    big = UAVNavVectorEnv(num_envs=4, draws="shared", n_random=30, require_shortest_path=False)
    assert not big._draw_with_replacement  # many cells: random keys per candidate instead
    big.reset(seed=0)
    assert all(len(set(map(tuple, r.tolist()))) == 30 for r in big.random_obstacles)
