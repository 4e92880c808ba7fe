"""The training loop for stacked seeds: each seed of a stack is its own run (its env, buffer row,
generators, run folder), learns as its single-seed run does, and is deterministic."""

import csv
import json
import types

import pytest

from conftest import TINY
from uavnav import config as C
from uavnav.training import loop
from uavnav.training.evaluate import evaluate, held_out_maps, load_run_agent
from uavnav.training.loop import train_run, train_seeds


def tiny(agent, *extra):
    return C.build({}, TINY + list(extra), agent=agent)


def read_rows(path, drop=("wall_time",)):
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


@pytest.mark.parametrize("agent", ["dqn", "improved_noisy_dqn"])
def test_a_stacked_seed_learns_as_its_single_run(agent, tmp_path):
    """Seed 4 of the stack [3, 4] takes the steps of its single-seed run, with the same losses
    to float rounding; its folder is an ordinary run folder."""
    seeds = [3, 4]
    results = train_seeds(tiny(agent), seeds, [tmp_path / f"stack{s}" for s in seeds], False)
    train_run(tiny(agent, "train.seed=4"), tmp_path / "single", progress=False)
    stacked, single = (read_rows(tmp_path / d / "metrics.csv") for d in ("stack4", "single"))
    assert len(stacked) == len(single) == 6
    exact = ("episode", "steps", "success", "collision", "env_steps", "max_progress")
    for got, want in zip(stacked, single, strict=True):
        assert {k: got[k] for k in exact} == {k: want[k] for k in exact}, got["episode"]
        for key in ("return", "min_signal", "alpha", "epsilon", "lr", "loss", "smoothed_loss"):
            assert float(got[key]) == pytest.approx(float(want[key]), rel=1e-4, nan_ok=True), key
    assert any(float(r["loss"]) > 0 for r in single)  # it learnt, not only acted
    assert results[0].env_steps != results[1].env_steps  # one seed left the stack first
    assert (tmp_path / "stack4" / "config.toml").read_text() == (
        tmp_path / "single" / "config.toml"
    ).read_text()
    cfg, agent_, _ = load_run_agent(tmp_path / "stack4")
    maps = held_out_maps(cfg.env, cfg.train.eval_maps, cfg.train.eval_seed, cfg.agent.gamma)
    again = evaluate(agent_.greedy, cfg.env, maps).to_dict()
    assert again == pytest.approx(results[1].final_evaluation.to_dict(), nan_ok=True)


def test_the_same_seeds_twice_write_the_same_files(tmp_path):
    config = tiny("improved_noisy_dqn")
    for run in ("a", "b"):
        train_seeds(config, [3, 4], [tmp_path / run / "3", tmp_path / run / "4"], False, False)
    for seed in ("3", "4"):
        for name in ("metrics.csv", "evaluations.csv"):
            a, b = (read_rows(tmp_path / run / seed / name) for run in ("a", "b"))
            assert a == b, (seed, name)
    assert read_rows(tmp_path / "a" / "3" / "metrics.csv") != read_rows(
        tmp_path / "a" / "4" / "metrics.csv"
    )


@pytest.mark.parametrize("agent", ["dqn", "noisy_dqn"])
def test_episodes_before_learning_follow_the_single_seed_trajectories(agent, tmp_path):
    """No learning (eps = 1 or noise-driven): each seed's env trajectories are the single run's."""
    extra = ["agent.learning_starts=100000", "train.checkpoint_every=0", "train.eval_every=0"]
    seeds = [5, 6, 7]
    train_seeds(tiny(agent, *extra), seeds, [tmp_path / f"b{s}" for s in seeds], False, False)
    for s in seeds:
        train_run(tiny(agent, *extra, f"train.seed={s}"), tmp_path / f"s{s}", False, False)
        stacked, single = (read_rows(tmp_path / d / "metrics.csv") for d in (f"b{s}", f"s{s}"))
        assert stacked == single, s


def test_each_seed_is_charged_its_share_of_the_clock(tmp_path, monkeypatch):
    """A stacked seed's wall_time is its share of the process's clock: every stretch split
    evenly among the seeds running then, so the seeds' times add up to the clock's."""
    ticks = []

    def perf_counter():  # a clock that moves one second each time it is read
        ticks.append(len(ticks))
        return float(ticks[-1])

    monkeypatch.setattr(loop, "time", types.SimpleNamespace(perf_counter=perf_counter))
    seeds = [3, 4]
    outs = [tmp_path / f"s{s}" for s in seeds]
    results = train_seeds(tiny("dqn", "train.checkpoint_every=0"), seeds, outs, False, False)
    # read at the start and at every step that ended an episode, the last finish the last
    assert sum(r.wall_time for r in results) == pytest.approx(ticks[-1])
    first = min(results, key=lambda r: r.env_steps)
    assert first.wall_time < max(r.wall_time for r in results)
    for out, result in zip(outs, results, strict=True):
        walls = [float(r["wall_time"]) for r in read_rows(out / "metrics.csv", drop=())]
        assert walls == sorted(walls) and walls[-1] == pytest.approx(result.wall_time)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["wall_time"] == pytest.approx(result.wall_time)


def test_members_are_independent(tmp_path):
    """Changing member 1's seed changes nothing of member 0's steps."""
    config = tiny("improved_noisy_dqn", "train.checkpoint_every=0")
    train_seeds(config, [3, 4], [tmp_path / "a3", tmp_path / "a4"], False, False)
    train_seeds(config, [3, 9], [tmp_path / "b3", tmp_path / "b9"], False, False)
    exact = ("episode", "steps", "success", "collision", "env_steps")
    a3, b3 = (read_rows(tmp_path / d / "metrics.csv") for d in ("a3", "b3"))
    assert [{k: r[k] for k in exact} for r in a3] == [{k: r[k] for k in exact} for r in b3]
    for got, want in zip(a3, b3, strict=True):
        assert float(got["loss"]) == pytest.approx(float(want["loss"]), rel=1e-4, nan_ok=True)
    assert read_rows(tmp_path / "a4" / "metrics.csv") != read_rows(tmp_path / "b9" / "metrics.csv")


def test_train_seeds_rejects_bad_arguments(tmp_path):
    config = tiny("dqn")
    with pytest.raises(ValueError, match="out_dirs"):
        train_seeds(config, [1, 2], [tmp_path / "a"], progress=False)
    with pytest.raises(ValueError, match="distinct"):
        train_seeds(config, [1, 2], [tmp_path / "a", tmp_path / "a"], progress=False)
    with pytest.raises(ValueError, match="empty"):
        train_seeds(config, [], [], progress=False)
    with pytest.raises(ValueError, match="train.seed"):
        train_seeds(config, [-1], [tmp_path / "a"], progress=False)
