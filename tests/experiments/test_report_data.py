"""The data behind the report, checked against hand-computed values: the series each figure
draws (read back from its matplotlib Axes), the per-run numbers, the order in which a folder's
groups and seeds are read, and the time-to-solve comparisons' ratios and sentences."""

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import fake_reproduction, fake_run, unequal_length_agents, write_csv
from uavnav.experiments.report import figures
from uavnav.experiments.report.comparisons import solve_comparisons
from uavnav.experiments.report.load import Run, _seed_differences, read_reproduction
from uavnav.experiments.report.metrics import (
    AgentStats,
    OracleReference,
    RunStats,
    _generalisation,
    agent_stats,
    run_stats,
)
from uavnav.experiments.stats import Interval
from uavnav.training.runfolder import EVAL_FIELDS

ORACLE = OracleReference(3, 28.0, 30.5, 71.256, 40, "dqn")


@pytest.fixture
def drawn(monkeypatch):
    """The Axes each report figure saves, in the order drawn (the files still written)."""
    axes = []
    real = figures._save

    def keep(fig, ax, *args, **kwargs):
        axes.append(ax)
        return real(fig, ax, *args, **kwargs)

    monkeypatch.setattr(figures, "_save", keep)
    return axes


def column(run, name):
    with open(run / "metrics.csv") as fh:
        return np.array([float(row[name]) for row in csv.DictReader(fh)])


def trailing_means(x, w):
    """Mean of episodes e - w + 1 .. e for each e from w on (full windows only)."""
    return np.array([x[e - w : e].mean() for e in range(w, len(x) + 1)])


def test_learning_curves_draw_the_mean_of_the_seeds_moving_averages(tmp_path, drawn):
    fake_reproduction(tmp_path, ["dqn"])
    runs = [fake_run(tmp_path, "dqn", seed, None) for seed in (0, 1)]
    rep = read_reproduction(tmp_path)
    figures.figure_curves(rep, "return", tmp_path / "r.png", ORACLE, "Fig. 3", "return")
    figures.figure_curves(rep, "steps", tmp_path / "s.png", ORACLE, "Fig. 4", "steps")
    reward, steps = drawn
    for ax, name in ((reward, "return"), (steps, "steps")):
        curve = next(line for line in ax.get_lines() if line.get_label() == "DQN (2 seeds)")
        # 60 episodes: window 12, full windows end at episodes 12..60
        np.testing.assert_array_equal(curve.get_xdata(), np.arange(12, 61))
        want = np.mean([trailing_means(column(r, name), 12) for r in runs], axis=0)
        np.testing.assert_allclose(curve.get_ydata(), want, err_msg=name)
    # the reference lines: the optimal return on Fig. 3; shortest path, optimal policy's
    # steps and the step limit on Fig. 4
    levels = [
        {float(line.get_ydata()[0]) for line in ax.get_lines() if "DQN" not in line.get_label()}
        for ax in drawn
    ]
    assert levels == [{71.256}, {28.0, 30.5, 40.0}]


def test_heldout_figure_draws_mean_success_at_the_episodes_every_seed_evaluated(tmp_path, drawn):
    fake_reproduction(tmp_path, ["dqn"])
    for seed, rates in (
        (0, {20: 0.5, 30: 0.0, 40: 1.0, 60: 1.0}),
        (1, {20: 0.0, 40: 0.5, 60: 1.0}),
    ):
        run = fake_run(tmp_path, "dqn", seed, None)
        rows = [
            {**dict.fromkeys(EVAL_FIELDS, 0.25), "episode": e, "success_rate": r}
            for e, r in rates.items()
        ]  # collision rates 0.25 throughout: not what is drawn
        write_csv(run / "evaluations.csv", EVAL_FIELDS, rows)
    figures.figure_heldout(read_reproduction(tmp_path), tmp_path / "h.png")
    (curve,) = drawn[0].get_lines()
    # episode 30 is seed 0's only: left out; means (0.5 + 0) / 2, (1 + 0.5) / 2, (1 + 1) / 2
    np.testing.assert_array_equal(curve.get_xdata(), [20, 40, 60])
    np.testing.assert_allclose(curve.get_ydata(), [0.25, 0.75, 1.0])
    assert curve.get_label() == "DQN (2 seeds)"


def test_profiles_run_to_the_longest_runs_episodes(tmp_path, drawn):
    agents = unequal_length_agents()
    rep = SimpleNamespace(agents=list(agents), variants=(), reference=None)
    figures.figure_profiles(rep, agents, tmp_path / "p.png", reps=50)
    dqn, improved = drawn[0].get_lines()
    # thresholds 0, 0.5, ..., 100: the longer run's 100 episodes, not the shorter's 60
    np.testing.assert_allclose(improved.get_xdata(), np.linspace(0, 100, 201))
    y = improved.get_ydata()
    assert (y[39], y[40], y[79], y[80]) == (0.0, 0.5, 0.5, 1.0)  # episodes 19.5, 20, 39.5, 40
    assert dqn.get_ydata().max() == 0.0 and improved.get_label() == "Improved Noisy DQN (2 seeds)"


def test_generalisation_figure_gets_each_rows_numbers(monkeypatch):
    got = {}
    monkeypatch.setattr(
        figures, "figure_generalisation", lambda curves, path, title, **kw: got.update(kw, c=curves)
    )

    def row(k, seeds, success, gap, oracle):
        return {"n_random": k, "seeds": seeds, "trained_n_random": 6, "maps": 4,
                "success": success, "gap_to_oracle": gap, "oracle_success": oracle,
                "collision": 0.0}  # fmt: skip

    general = {
        "grid": [
            row(6, 2, Interval(0.75, 0.5, 1.0, 2), Interval(1.5, 0.0, 3.0, 2), 0.9),
            row(12, 1, Interval(0.25, 0.2, 0.3, 1), None, 0.8),
        ]
    }
    rep = SimpleNamespace(agents=["grid"], variants=False, reference=None)
    figures.figure_generalisation_groups(rep, general, "unused.png")
    (curve,) = got["c"]
    assert curve["label"] == "grid (2 seeds)" and curve["n_random"] == [6, 12]
    assert (curve["success_rate"], curve["success_low"], curve["success_high"]) == (
        [0.75, 0.25],
        [0.5, 0.2],
        [1.0, 0.3],
    )
    assert curve["gap_to_oracle"][0] == 1.5 and np.isnan(curve["gap_to_oracle"][1])
    # the oracle's own success per count, and the one trained count
    assert got["oracle"] == [(6, 0.9), (12, 0.8)] and got["trained"] == 6


# ---------------------------------------------------------------- per-run numbers
def test_a_run_that_never_solves_has_not_collapsed(tmp_path):
    never = fake_run(tmp_path, "dqn", 0, learned_from=None)  # held-out success 0 throughout
    s = run_stats(Run("dqn", 0, never, "finished", 60), 28.0, 40)
    assert s.solve_episode is None and s.collapsed is False, "known: not collapsed"
    assert agent_stats("dqn", [s], reps=20).collapsed == 0


def test_heldout_numbers_come_from_the_summarys_final_evaluation(tmp_path):
    run = fake_run(tmp_path, "dqn", 0, learned_from=10)
    summary = json.loads((run / "summary.json").read_text())
    summary["final_evaluation"].update(
        success_rate=0.8, mean_steps=31.5, optimality_gap=1.25, return_gap=9.0
    )
    (run / "summary.json").write_text(json.dumps(summary))
    s = run_stats(Run("dqn", 0, run, "finished", 60), 28.0, 40)
    # the optimality gap is in steps (1.25), not the return gap (9.0)
    assert (s.heldout_success, s.heldout_steps, s.heldout_gap) == (0.8, 31.5, 1.25)


def test_agent_stats_keeps_each_field_with_its_own_interval():
    def seed(i, steps, gap):
        return RunStats(i, 60, 12, 20, *[1.0] * 5, None, 1.0, 1.0, 1.0, steps, gap, 1.0)

    s = agent_stats("dqn", [seed(0, 30.0, 2.0), seed(1, 32.0, 4.0)], reps=50)
    # two seeds: the IQM is the plain mean, (30 + 32) / 2 steps and (2 + 4) / 2 gap
    assert (s.heldout_steps.point, s.heldout_gap.point) == (31.0, 3.0)


def test_generalisation_rows_go_by_obstacle_count(tmp_path):
    def row(k, success):
        return {"n_random": k, "maps": 4, "success_rate": success, "gap_to_oracle": 0.0,
                "oracle_success_rate": 1.0, "collision_rate": 0.0}  # fmt: skip

    (tmp_path / "seed-0").mkdir()
    results = [row(18, 0.25), row(6, 1.0), row(12, 0.5)]  # written out of order
    (tmp_path / "seed-0" / "generalisation.json").write_text(
        json.dumps({"trained_n_random": 6, "results": results})
    )
    rep = SimpleNamespace(
        agents=["grid"], runs_of=lambda g: [SimpleNamespace(path=tmp_path / "seed-0")]
    )
    rows = _generalisation(rep, reps=20)["grid"]
    assert [(r["n_random"], r["success"].point) for r in rows] == [(6, 1.0), (12, 0.5), (18, 0.25)]


# ---------------------------------------------------------------- reading a folder
def test_groups_found_under_runs_come_in_the_papers_order_then_by_name(tmp_path):
    for group in ("zeta", "improved_noisy_dqn", "alpha", "noisy_dqn", "double_dqn", "dqn"):
        (tmp_path / "runs" / group / "seed-0").mkdir(parents=True)
    rep = read_reproduction(tmp_path)
    assert rep.agents == ("dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn", "alpha", "zeta")


def test_seeds_found_under_runs_are_sorted_as_numbers(tmp_path):
    for seed in (10, 2, 1):
        (tmp_path / "runs" / "dqn" / f"seed-{seed}").mkdir(parents=True)
    assert read_reproduction(tmp_path).seeds == (1, 2, 10), "numbers, not '1' < '10' < '2'"


def test_seed_differences_name_only_the_fields_that_differ(tmp_path):
    fake_reproduction(tmp_path, ["dqn"])
    fake_run(tmp_path, "dqn", 0, None)
    fake_run(tmp_path, "dqn", 1, None, finished=False)  # unfinished: its config still counts
    assert _seed_differences(read_reproduction(tmp_path), "dqn") == ["train.seed"]


# ---------------------------------------------------------------- time-to-solve comparisons
def solver(name, episodes_to_solve, episodes=1000):
    def seed(i, e):
        return RunStats(i, episodes, 100, 500, *[float("nan")] * 12, e)

    runs = tuple(seed(i, e) for i, e in enumerate(episodes_to_solve))
    return AgentStats(name, n=len(runs), episodes=episodes, runs=runs)


def test_iqm_ratio_is_the_references_iqm_over_the_agents():
    agents = {
        "improved_noisy_dqn": solver("improved_noisy_dqn", [300, 400, 500, 600, 700]),
        "dqn": solver("dqn", [100, 150, 200, 250, 290]),
        "sb3_ppo": solver("sb3_ppo", [None] * 5),
    }
    dqn, _ = solve_comparisons(agents, "improved_noisy_dqn", reps=200)
    # IQMs of 5 seeds drop one each side: (400 + 500 + 600) / 3 = 500 over (150 + 200 + 250) / 3
    assert dqn.iqm_ratio.point == pytest.approx(500 / 200)
    # the sentence gives the raw Gehan p, 2/252, then Holm's over the 2 comparisons, 2 * 2/252
    assert "Gehan p 0.00794 (Holm 0.0159)" in dqn.sentence, dqn.sentence


def test_the_solve_sentence_says_fewer_failures_and_a_later_agent_that_sometimes_solves():
    flaky = solver("improved_noisy_dqn", [None] * 6 + [300, 400])
    steady = solver("dqn", [100, 150, 200, 250, 290, 310, 320, 330])
    (dqn,) = solve_comparisons({"improved_noisy_dqn": flaky, "dqn": steady}, "improved_noisy_dqn")
    # DQN fails 0 of 8 against 6 of 8: Fisher p = 2 * C(8, 6) / C(16, 6) = 56 / 8008
    assert dqn.fisher == pytest.approx(56 / 8008) and dqn.failures == "fewer"
    assert "; less often)" in dqn.sentence, dqn.sentence
    # NoisyNet later than every reference seed, but 1 of its 8 seeds failed, not all 8
    fast = solver("improved_noisy_dqn", [100, 110, 120, 130, 140, 150, 160, 170])
    slow = solver("noisy_dqn", [None] + [900 + i for i in range(7)])
    (noisy,) = solve_comparisons(
        {"improved_noisy_dqn": fast, "noisy_dqn": slow}, "improved_noisy_dqn"
    )
    assert noisy.speed == "later" and noisy.failed == 1
    assert "never solves" not in noisy.sentence, noisy.sentence


def test_an_agent_without_finished_runs_is_not_compared():
    agents = {
        "improved_noisy_dqn": solver("improved_noisy_dqn", [300, 400]),
        "dqn": AgentStats("dqn"),  # planned, nothing finished
        "noisy_dqn": solver("noisy_dqn", [500, 600]),
    }
    assert [c.agent for c in solve_comparisons(agents, "improved_noisy_dqn", reps=50)] == [
        "noisy_dqn"
    ]


# ---------------------------------------------------------------- Fig. 2's layer table
def test_layer_table_of_the_default_improved_network():
    from uavnav import config as C
    from uavnav.experiments.report.architecture import layer_table

    layers, total, obs_dim = layer_table(C.build({}, [], agent="improved_noisy_dqn"))
    rows = {layer.name: layer for layer in layers}
    # the paper's state: position (2), 6 random + 41 fixed obstacle cells (2 each), signal (1)
    assert obs_dim == 2 + 2 * 47 + 1
    assert (rows["input"].shape, rows["input"].note) == (
        "[B, 97]",
        "UAV position, 47 obstacle cells, signal",
    )
    first = rows["body.features.0"]  # the local view's 251 features in, 128 out
    assert (first.kind, first.shape, first.params, first.depth) == (
        "Linear(251, 128)",
        "[B, 128]",
        251 * 128 + 128,
        1,
    )
    block, noisy = rows["body.blocks.0"], rows["body.blocks.0.noisy"]
    assert (block.params, block.depth, block.note) == (None, 1, "h + ReLU(NoisyLinear(h))")
    # fixed sigmas are not learnable: only mu's weights and biases count
    assert (noisy.params, noisy.depth) == (128 * 128 + 128, 2)
    assert noisy.note == "learnable μ, fixed σ; noise scaled by α"
    head = rows["body.head"]
    assert (head.kind, head.shape, head.params) == ("NoisyLinear(128, 5)", "[B, 5]", 128 * 5 + 5)
    assert rows["body"].params is None, "a container: counted in its rows"
    assert total == (251 * 128 + 128) + (128 * 128 + 128) * 3 + (128 * 5 + 5)
    # without residual connections, with learnable sigmas: both counted, the note says so
    layers, total, _ = layer_table(
        C.build({}, ["agent.residual=false", "agent.learn_sigma=true"], agent="improved_noisy_dqn")
    )
    rows = {layer.name: layer for layer in layers}
    assert rows["body.blocks.1"].note == "ReLU(NoisyLinear(h))"
    assert rows["body.blocks.1.noisy"].params == 2 * (128 * 128 + 128)
    assert rows["body.blocks.1.noisy"].note == "learnable μ and σ; noise scaled by α"


def test_agent_stats_counts_the_seeds_that_reach_the_bound_not_those_that_solve():
    def seed(i, bound, solve):
        return RunStats(i, 60, 12, 20, *[1.0] * 5, bound, *[1.0] * 6, solve)

    # both seeds reach the bound (episodes 20 and 25); neither solves the held-out maps
    s = agent_stats("dqn", [seed(0, 20, None), seed(1, 25, None)], reps=20)
    assert (s.reached, s.solved) == (2, 0)


# ---------------------------------------------------------------- the report put together
def test_report_bound_is_the_shortest_path_and_notes_runs_of_different_lengths(
    tmp_path, monkeypatch
):
    from uavnav.experiments.report import build

    # an oracle whose optimal policy takes 31 steps where the shortest path is 28
    monkeypatch.setattr(
        build,
        "oracle_reference",
        lambda cfg, source: OracleReference(3, 28.0, 31.0, 70.0, 40, source),
    )
    fake_reproduction(tmp_path, ["dqn", "improved_noisy_dqn"])
    for seed in (0, 1):
        fake_run(tmp_path, "improved_noisy_dqn", seed, 8)
    fake_run(tmp_path, "dqn", 0, None)
    fake_run(tmp_path, "dqn", 1, None, episodes=40)
    text = build.write_report(tmp_path, reps=50).read_text()
    assert "moving average of steps is at most 28 + 0.5" in text, "the bound: the shortest path"
    # the step limit: the run config's T_max, 40
    assert "an episode that misses the goal counts as 40 steps" in text
    assert "DQN and Double DQN spend most episodes near 40 steps." in text
    assert "Improved Noisy DQN reaches the 28-step bound fastest." in text
    assert "- DQN's runs differ in length ([40, 60] episodes)" in text
    assert "Improved Noisy DQN's runs differ in length" not in text, "both ran 60 episodes"


def test_an_ablations_reference_group_gives_the_oracle_and_fig_2(tmp_path):
    import shutil

    from uavnav.experiments.report.build import write_report

    groups = {"variant": "the residual connections", "ref": None}
    meta = {
        "kind": "ablation",
        "preset": "ab",
        "reference": "ref",
        "seeds": [0, 1],
        "episodes": 60,
        "groups": {
            g: {"agent": "improved_noisy_dqn", "set": [], "removes": r} for g, r in groups.items()
        },
    }
    (tmp_path / "reproduce.json").write_text(json.dumps(meta))
    for group in groups:
        for seed in (0, 1):
            run = fake_run(tmp_path / "made", "improved_noisy_dqn", seed, 8)
            (tmp_path / "runs" / group).mkdir(parents=True, exist_ok=True)
            shutil.move(run, tmp_path / "runs" / group / f"seed-{seed}")
    text = write_report(tmp_path, reps=50).read_text()
    # both groups train the Improved network: the reference's first seed is the one shown
    assert "Oracle on the 3 held-out maps (config of runs/ref/seed-0)" in text
    assert "Fig. 2: the Improved Noisy DQN network (config of runs/ref/seed-0), 82,437 " in text


def test_extra_seeds_found_under_runs_follow_the_planned_ones_in_numeric_order(
    tmp_path, monkeypatch
):
    import pathlib

    (tmp_path / "reproduce.json").write_text(
        json.dumps({"agents": ["dqn", "noisy_dqn"], "seeds": [1]})
    )
    for agent, seed in (("dqn", 1), ("dqn", 10), ("dqn", 2), ("noisy_dqn", 0)):
        (tmp_path / "runs" / agent / f"seed-{seed}").mkdir(parents=True)
    real = pathlib.Path.glob

    def highest_first(self, pattern):  # glob's order is the filesystem's: here the worst one
        return iter(sorted(real(self, pattern), key=lambda p: -int(p.name.removeprefix("seed-"))))

    monkeypatch.setattr(pathlib.Path, "glob", highest_first)
    # the planned seed 1 first, then those found only under runs/: 0, 2, 10 as numbers
    assert read_reproduction(tmp_path).seeds == (1, 0, 2, 10)


def test_two_seeds_each_get_a_rank_test():
    agents = {
        "improved_noisy_dqn": solver("improved_noisy_dqn", [300, 400]),
        "dqn": solver("dqn", [100, 150]),
    }
    (c,) = solve_comparisons(agents, "improved_noisy_dqn", reps=50)
    # 2 + 2 seeds wholly separated: the exact two-sided p is 2 / C(4, 2) = 1/3, not "n/a"
    assert c.rank.pvalue == pytest.approx(1 / 3) and "Gehan p 0.333 (Holm 0.333)" in c.sentence


def test_a_results_json_null_is_nan_in_a_float_field_and_none_in_an_episode():
    import dataclasses
    import math

    from uavnav.experiments.report.companions import _run_stats
    from uavnav.files import json_text

    row = dataclasses.asdict(solver("dqn", [None]).runs[0])  # NaN numbers, never solved
    back = _run_stats(json.loads(json_text(row)))  # results.json writes NaN as null
    assert math.isnan(back.heldout_gap) and math.isnan(back.solve_wall), "float fields: NaN"
    assert back.bound_episode is None and back.solve_episode is None, "never: stays None"
