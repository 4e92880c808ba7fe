"""``uavnav.training.evaluate.evaluate`` against scripted policies whose every number is known:
a policy that hovers, and one that flies the BFS shortest path on some maps and hovers on the
others."""

from __future__ import annotations

import json
import math
import zlib

import numpy as np
import pytest

from uavnav.env.config import EnvConfig
from uavnav.env.oracle import bfs_path
from uavnav.files import json_text
from uavnav.training.evaluate import evaluate, held_out_maps

U, R, D, L, H = 0, 1, 2, 3, 4
MOVES = {(0, 1): U, (1, 0): R, (0, -1): D, (-1, 0): L}


@pytest.fixture(scope="module")
def setting():
    config = EnvConfig()
    return config, held_out_maps(config, 3, seed=123)


def test_hovering_never_succeeds_never_collides_and_has_no_gap(setting):
    config, maps = setting
    ev = evaluate(lambda obs: H, config, maps)
    assert ev.maps == 3
    assert ev.success_rate == 0.0 and ev.collision_rate == 0.0
    assert ev.mean_steps == config.max_steps  # every episode runs to the time limit
    assert math.isnan(ev.optimality_gap)  # no successful episode to measure it on
    hover_return = -config.step_cost * config.max_steps  # -0.6 per step, no other term at start
    assert ev.mean_return == pytest.approx(hover_return)
    assert ev.return_gap == pytest.approx(float(np.mean(maps.oracle_return)) - hover_return)
    assert json.loads(json_text(ev.to_dict()))["optimality_gap"] is None  # JSON has no NaN


def test_success_and_gap_count_the_maps_that_reach_the_goal(setting):
    config, maps = setting
    plans = []
    for i, cells in enumerate(maps.random_obstacles):
        path = bfs_path(list(config.layout) + list(cells), config)
        moves = [MOVES[(b[0] - a[0], b[1] - a[1])] for a, b in zip(path, path[1:], strict=False)]
        plans.append(moves if i < 2 else [H] * config.max_steps)  # the third map: hover
    actions = iter([a for plan in plans for a in plan])
    ev = evaluate(lambda obs: next(actions), config, maps)
    assert ev.success_rate == pytest.approx(2 / 3)
    assert ev.collision_rate == 0.0
    shortest = maps.shortest_path
    assert ev.mean_steps == pytest.approx((shortest[0] + shortest[1] + config.max_steps) / 3)
    assert ev.optimality_gap == 0.0  # over the two successful maps only


def test_batched_evaluation_plays_the_same_episodes_as_one_map_at_a_time():
    config = EnvConfig()
    maps = held_out_maps(config, 6, seed=7)

    def act(obs):  # a deterministic function of the observation, differing between maps
        return zlib.crc32(np.ascontiguousarray(obs).tobytes()) % 5

    shapes = []

    def act_batch(obs):
        shapes.append(obs.shape)
        return [act(row) for row in obs]

    one_by_one, together = [], []
    ev = evaluate(act, config, maps, one_by_one)
    ev_batched = evaluate(act_batch, config, maps, together, batched=True)
    assert ev_batched.to_dict() == pytest.approx(ev.to_dict(), nan_ok=True)
    assert [list(t) for t in together] == [list(t) for t in one_by_one], "same trajectories"
    assert shapes[0][0] == 6, "the first call sees every map"
    sizes = [s[0] for s in shapes]
    assert sizes == sorted(sizes, reverse=True), "maps leave the batch as their episodes end"


def test_an_agents_batched_greedy_actions_are_its_one_at_a_time_actions():
    from uavnav import config as C
    from uavnav.agents.variants import Agent
    from uavnav.env.uavnav_env import UAVNavEnv

    env = UAVNavEnv()
    obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
    for name in ("dqn", "improved_noisy_dqn"):
        cfg = C.build({"agent": {"name": name}})
        agent = Agent(cfg.agent, obs.shape[1], 5, cfg.total_steps, [0])
        batched = agent.greedy_batch(obs)
        assert batched.shape == (8,)
        assert batched.tolist() == [agent.greedy(o) for o in obs], name


def _staircase(obs):
    """Right while x <= y, else up: (0, 0) -> (1, 0) -> (1, 1) -> ... -> (14, 14) in 28 steps on
    a grid without obstacles, if the policy reads each step's observation [x / 14, y / 14, ...]."""
    x, y = np.rint(np.asarray(obs)[:2] * 14)
    return R if x <= y else U


@pytest.mark.parametrize("batched", [False, True])
def test_the_policy_reads_each_steps_new_observation(batched):
    config = EnvConfig(fixed_obstacles=[], n_random=0)
    maps = held_out_maps(config, 2, seed=0)
    policy = (lambda obs: [_staircase(o) for o in obs]) if batched else _staircase
    ev = evaluate(policy, config, maps, batched=batched)
    # with the first observation only it flies right into the border and stays: no success
    assert (ev.success_rate, ev.mean_steps, ev.optimality_gap) == (1.0, 28.0, 0.0)


def test_the_optimality_gap_is_against_the_shortest_path_not_the_oracles_steps():
    # no goal reward and no step cost: the oracle's best return takes all 40 steps
    config = EnvConfig(fixed_obstacles=[], n_random=0, r_goal=0.0, step_cost=0.0)
    maps = held_out_maps(config, 2, seed=0)
    assert maps.shortest_path.tolist() == [28, 28] and maps.oracle_steps.tolist() == [40, 40]
    ev = evaluate(_staircase, config, maps)
    assert ev.success_rate == 1.0 and ev.optimality_gap == 0.0  # 28 - 28, not 28 - 40
