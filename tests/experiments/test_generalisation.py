"""Generalisation to more random obstacles: uavnav evaluate DIR --n-random (issue 7)."""

import dataclasses
import json

import numpy as np
import pytest

from uavnav import config as C
from uavnav.cli import main
from uavnav.experiments.generalisation import evaluate_generalisation
from uavnav.experiments.report.build import write_report
from uavnav.experiments.report.figures import GENERALISATION_FIGURE
from uavnav.files import json_text
from uavnav.training.evaluate import evaluate, held_out_maps, load_run_agent
from uavnav.training.loop import train_run

TINY = [
    "train.episodes=2",
    "train.eval_every=0",
    "train.eval_maps=2",
    "train.checkpoint_every=0",
    "agent.batch_size=16",
    "agent.learning_starts=16",
]


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    """A tiny finished run with the grid observation, inside a one-group ablation folder."""
    folder = tmp_path_factory.mktemp("gen")
    cfg = C.build({}, [*TINY, "env.obs_mode=grid"], agent="dqn")
    run = folder / "runs" / "grid" / "seed-0"
    train_run(cfg, run, progress=False, tensorboard=False)
    meta = {
        "kind": "ablation",
        "preset": "test",
        "reference": "grid",
        "groups": {"grid": {"agent": "dqn", "set": ["env.obs_mode=grid"], "removes": None}},
        "seeds": [0],
        "episodes": 2,
    }
    (folder / "reproduce.json").write_text(json.dumps(meta))
    return run


def test_generalisation_per_obstacle_count(grid_run, capsys):
    assert main(["evaluate", str(grid_run), "--n-random", "12,6", "--maps", "4"]) == 0
    printed = capsys.readouterr().out
    assert "trained with 6 random obstacles" in printed
    data = json.loads((grid_run / "generalisation.json").read_text())
    assert data["trained_n_random"] == 6 and data["require_shortest_path"] is False
    rows = data["results"]
    assert [r["n_random"] for r in rows] == [6, 12]
    cfg, agent, _ = load_run_agent(grid_run)
    for r in rows:
        assert r["maps"] == 4
        # the same maps drawn and scored here: every number of the row, recomputed
        env = dataclasses.replace(cfg.env, n_random=r["n_random"], require_shortest_path=False)
        maps = held_out_maps(env, 4, cfg.train.eval_seed, cfg.agent.gamma)
        assert all(len(cells) == r["n_random"] for cells in maps.random_obstacles)
        ev = evaluate(agent.greedy, env, maps)
        assert (r["success_rate"], r["collision_rate"]) == (ev.success_rate, ev.collision_rate)
        assert r["mean_steps"] == ev.mean_steps
        assert r["mean_shortest_path"] == float(np.mean(maps.shortest_path))
        assert r["oracle_success_rate"] == 1.0  # the oracle reaches every goal on these maps
        assert r["mean_oracle_steps"] >= r["mean_shortest_path"] >= 28
        # a two-episode agent reaches no goal: no gap to measure, written as JSON null
        assert r["success_rate"] == 0.0 and r["gap_to_oracle"] is None
    assert rows[0]["collision_rate"] != rows[1]["collision_rate"]  # the count changes the maps
    assert (grid_run / "generalisation.png").read_bytes().startswith(b"\x89PNG")
    # the same maps and the same greedy policy: the same numbers
    again = evaluate_generalisation(grid_run, [6, 12], maps=4)
    assert json.loads(json_text(again["results"])) == rows


def test_more_obstacles_keep_the_observation_length(grid_run):
    import dataclasses

    from uavnav.env.uavnav_env import UAVNavEnv

    cfg = C.build(C.load_toml(grid_run / "config.toml"))
    more = dataclasses.replace(cfg.env, n_random=18, require_shortest_path=False)
    assert (
        UAVNavEnv(config=more).observation_space.shape
        == UAVNavEnv(config=cfg.env).observation_space.shape
    )


def test_report_adds_a_generalisation_section(grid_run):
    from uavnav.experiments.generalisation import write_generalisation

    write_generalisation(grid_run, evaluate_generalisation(grid_run, [6, 12], maps=4))
    folder = grid_run.parent.parent.parent
    text = write_report(folder, reps=50).read_text()
    assert "## Generalisation to more obstacles" in text
    assert "| grid | 6 (trained) | 1 | 4 |" in text and "| grid | 12 | 1 | 4 |" in text
    assert (folder / "figures" / GENERALISATION_FIGURE).read_bytes().startswith(b"\x89PNG")


def test_paper_observation_runs_are_refused_in_one_line(tmp_path, capsys):
    run = tmp_path / "paper"
    train_run(C.build({}, TINY, agent="dqn"), run, progress=False, tensorboard=False)
    assert main(["evaluate", str(run), "--n-random", "6,10"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "env.obs_mode=grid" in err
    assert not (run / "generalisation.json").exists()
    assert main(["evaluate", str(run), "--n-random", "6,x"]) == 2
    assert "--n-random" in capsys.readouterr().err
    assert main(["evaluate", str(run), "--n-random", "6", "--render", "x.png"]) == 2


def test_the_maps_come_from_the_seed_given(grid_run):
    cfg, _, _ = load_run_agent(grid_run)
    data = evaluate_generalisation(grid_run, [6], maps=2, seed=cfg.train.eval_seed + 1)
    assert data["maps_seed"] == cfg.train.eval_seed + 1
    env = dataclasses.replace(cfg.env, require_shortest_path=False)
    maps = held_out_maps(env, 2, cfg.train.eval_seed + 1, cfg.agent.gamma)
    assert data["results"][0]["mean_shortest_path"] == float(np.mean(maps.shortest_path))


def test_gaps_count_the_steps_of_the_maps_the_agent_solves(grid_run, monkeypatch):
    """An agent that hovers one step at the start, then plays the oracle's episode, solves
    every map, one step above the oracle on each."""
    from types import SimpleNamespace

    import uavnav.experiments.generalisation as G
    from uavnav.env.oracle import solve_env
    from uavnav.env.uavnav_env import UAVNavEnv

    cfg, _, path = load_run_agent(grid_run)
    env = UAVNavEnv(config=dataclasses.replace(cfg.env, n_random=8, require_shortest_path=False))
    maps = held_out_maps(env.config, 3, cfg.train.eval_seed, cfg.agent.gamma)
    a, hover, actions = env.config.grid_size, 4, []
    for cells in maps.random_obstacles:
        env.reset(options={"random_obstacles": cells})
        best = solve_env(env, cfg.agent.gamma)
        oracle = [int(best.policy[t, x * a + y]) for t, (x, y) in enumerate(best.path[:-1])]
        actions += [hover, *oracle]
    plays = iter(actions)
    agent = SimpleNamespace(greedy=lambda obs: next(plays))
    monkeypatch.setattr(G, "load_run_agent", lambda run, checkpoint: (cfg, agent, path))
    (row,) = evaluate_generalisation(grid_run, [8], maps=3)["results"]
    assert next(plays, None) is None  # every action played
    assert row["success_rate"] == row["oracle_success_rate"] == 1.0
    assert row["gap_to_oracle"] == 1.0
    assert row["mean_steps"] == row["mean_oracle_steps"] + 1
    assert row["gap_to_shortest_path"] == float(np.mean(maps.oracle_steps + 1 - maps.shortest_path))


def test_generalisation_json_is_replaced_whole_never_rewritten_in_place(grid_run, tmp_path):
    """A reader that has generalisation.json open still reads that whole version after the
    next write."""
    from uavnav.experiments.generalisation import write_generalisation

    result = evaluate_generalisation(grid_run, [6], maps=2)
    run = tmp_path / "runs" / "grid" / "seed-0"
    run.mkdir(parents=True)
    (run / "generalisation.json").write_text(json_text(result))
    with open(run / "generalisation.json") as reader:
        write_generalisation(run, {**result, "maps": 3})
        assert json.loads(reader.read())["maps"] == 2
    assert json.loads((run / "generalisation.json").read_text())["maps"] == 3
