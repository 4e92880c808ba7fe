"""What report.md's tables and sentences say, cell by cell, from hand-made statistics: each
column reads its own number, in its own units and digits (the sections of
uavnav.experiments.report.markdown, rendered without any run folder)."""

import pytest

from uavnav.experiments.compare import COMPARED, GroupComparison, MetricComparison
from uavnav.experiments.report.claims import Verdict
from uavnav.experiments.report.companions import Companion, _differences, section_companions
from uavnav.experiments.report.comparisons import SolveComparison
from uavnav.experiments.report.load import Reproduction
from uavnav.experiments.report.markdown import (
    _Context,
    _section_claims,
    _section_comparison,
    _section_figures,
    _section_generalisation,
    _section_reproduce,
    _section_results,
    _summary_comparison,
)
from uavnav.experiments.report.metrics import AgentStats, OracleReference, RunStats
from uavnav.experiments.stats import Interval, RankTest


def context(tmp_path, agents, **fields):
    rep = Reproduction(tmp_path, {}, tuple(agents), (0,), ())
    ctx = _Context(rep, agents, None, 28.0, 40, [], None, 0, "")
    for name, value in fields.items():
        setattr(ctx, name, value)
    return ctx


def table(lines, first):
    """The rows of the Markdown table whose header starts with ``first``, as dicts by column;
    a row with more or fewer cells than the header fails."""

    def cells(line):
        return [c.strip() for c in line.strip().strip("|").split("|")]

    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first} |"))
    header = cells(lines[start])
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(dict(zip(header, cells(line), strict=True)))
    return rows


def run(**changes):
    """One seed whose every number differs from the others (none on a rounding tie)."""
    values = dict(
        seed=7, episodes=60, curve_window=12, final_window=20, final_return=12.346,
        final_steps=31.26, final_success=0.6, final_collision=0.15, return_variance=7.77,
        bound_episode=41, best_average=29.44, near_limit=0.33, heldout_success=0.85,
        heldout_steps=30.26, heldout_gap=2.346, wall_time=12.7, solve_episode=40,
        solve_env_steps=1300.0, solve_wall=3.2, collapsed=False,
    )  # fmt: skip
    return RunStats(**{**values, **changes})


def stats_of(runs=(), **changes):
    values = dict(
        n=3, episodes=60, reached=3, runs=tuple(runs),
        final_return=Interval(12.346, 11.0, 13.0, 3),
        final_steps=Interval(31.26, 30.0, 32.5, 3),
        episodes_to_bound=Interval(41.4, 40.0, 43.0, 3),
        best_average=Interval(29.44, 28.8, 30.1, 3),
        final_success=Interval(0.61, 0.5, 0.7, 3),
        final_collision=Interval(0.12, 0.05, 0.2, 3),
        return_variance=Interval(7.77, 6.0, 9.0, 3),
        near_limit=Interval(0.33, 0.25, 0.4, 3),
        heldout_success=Interval(0.85, 0.8, 0.9, 3),
        heldout_steps=Interval(30.26, 29.5, 31.0, 3),
        heldout_gap=Interval(2.346, 2.0, 2.5, 3),
    )  # fmt: skip
    return AgentStats("dqn", **{**values, **changes})


def test_results_table_puts_each_interval_in_its_own_column(tmp_path):
    agents = {"dqn": stats_of(), "noisy_dqn": AgentStats("noisy_dqn")}
    (dqn, noisy) = table(_section_results(context(tmp_path, agents)), "agent")
    # IQM [low, high] of each field: returns and gaps to 2 digits, steps and variance to 1,
    # shares as whole percents, episodes to the bound to 0 with the seeds that reached it
    assert dqn == {
        "agent": "DQN",
        "seeds": "3",
        "final return": "12.35 [11.00, 13.00]",
        "final steps": "31.3 [30.0, 32.5]",
        "episodes to bound": "41 [40, 43] (3 of 3 seeds)",
        "best moving average": "29.4 [28.8, 30.1]",
        "success": "61% [50%, 70%]",
        "collision": "12% [5%, 20%]",
        "return variance": "7.8 [6.0, 9.0]",
        "near limit": "33% [25%, 40%]",
        "held-out success": "85% [80%, 90%]",
        "held-out steps": "30.3 [29.5, 31.0]",
        "held-out optimality gap": "2.35 [2.00, 2.50]",
    }
    # an agent without a finished run: n/a in every one of the 11 result columns
    assert noisy["seeds"] == "0" and list(noisy.values())[2:] == ["n/a"] * 11


def test_per_seed_table_puts_each_number_in_its_own_column(tmp_path):
    agents = {"dqn": stats_of([run(), run(seed=8, bound_episode=None, wall_time=float("nan"))])}
    lines = _section_results(context(tmp_path, agents))
    first, second = table(lines[lines.index("### DQN: per seed") :], "seed")
    assert first == {
        "seed": "7",
        "episodes": "60",
        "final return": "12.35",
        "final steps": "31.3",
        "episodes to bound": "41",
        "best moving average": "29.4",
        "success": "60%",
        "collision": "15%",
        "return variance": "7.8",
        "near limit": "33%",
        "held-out success": "85%",
        "held-out steps": "30.3",
        "held-out optimality gap": "2.35",
        "wall time (s)": "13",
    }
    assert (second["seed"], second["episodes to bound"], second["wall time (s)"]) == (
        "8",
        "never",
        "n/a",
    ), "a seed that never reaches the bound, without a recorded wall time"


def test_results_sentence_names_the_windows_and_the_step_limit(tmp_path):
    agents = {"dqn": stats_of([run(final_window=20, curve_window=12)])}
    text = "\n".join(_section_results(context(tmp_path, agents)))
    # final window 20, moving-average window 12, bound 28 + 0.5, near the limit: >= 40 - 2
    assert "final values over the last 20 episodes" in text
    assert "the 12-episode moving average of steps is at most 28 + 0.5" in text
    assert "misses the goal counts as 40 steps" in text
    assert "episodes with at least 38 steps" in text


def test_time_to_solve_table_counts_seeds_and_puts_mean_before_iqm(tmp_path):
    solved = stats_of(
        solved=1,
        collapsed=1,
        solve_mean=Interval(45.4, 40.0, 50.0, 3),
        solve_episodes=Interval(52.6, 41.0, 61.0, 3),
        solve_env_steps=Interval(1300.2, 1200.0, 1400.0, 3),
        solve_wall=Interval(3.4, 2.0, 4.0, 3),
    )
    never = AgentStats("noisy_dqn", n=2, episodes=60, runs=(run(),), solved=0, collapsed=None)
    lines = _section_results(context(tmp_path, {"dqn": solved, "noisy_dqn": never}))
    dqn, noisy = table(lines[lines.index("### Time to solve") :], "agent")
    # 1 of 3 seeds solved, so 2 failed; the one collapse is 1 of the 1 seed that solved
    assert dqn == {
        "agent": "DQN",
        "solved": "1 of 3",
        "failed": "2",
        "collapsed": "1 of 1",
        "episodes (mean)": "45 [40, 50]",
        "episodes (IQM)": "53 [41, 61]",
        "env steps (IQM)": "1,300 [1,200, 1,400]",
        "wall s (IQM)": "3 [2, 4]",
    }
    assert noisy == {
        "agent": "NoisyNet DQN",
        "solved": "0 of 2",
        "failed": "2",
        "collapsed": "n/a",
        "episodes (mean)": "never",
        "episodes (IQM)": "never",
        "env steps (IQM)": "never",
        "wall s (IQM)": "never",
    }


def test_time_to_solve_against_the_reference_row(tmp_path):
    c = SolveComparison(
        agent="dqn",
        reference="improved_noisy_dqn",
        n=4,
        n_reference=5,
        failed=1,
        failed_reference=3,
        mean_ratio=Interval(1.234, 1.1, 1.4, 4),
        iqm_ratio=Interval(2.346, 2.0, 2.6, 4),
        sooner=Interval(0.756, 0.6, 0.9, 4),
        rank=RankTest(10, 0.0123, True),
        rank_adjusted=0.0246,
        fisher=0.5,
        fisher_adjusted=0.75,
    )
    agents = {"dqn": stats_of([run()], solved=1)}
    ctx = context(tmp_path, agents, solve=[c], solve_reference="improved_noisy_dqn")
    lines = _section_results(ctx)
    (row,) = table(lines[lines.index("### Time to solve against Improved Noisy DQN") :], "agent")
    # the agent's 1 failed seed of 4 first, the reference's 3 of 5 second; raw p then Holm's
    assert row == {
        "agent": "DQN",
        "ratio of means": "1.23 [1.10, 1.40]",
        "ratio of IQMs": "2.35 [2.00, 2.60]",
        "P(sooner)": "0.76 [0.60, 0.90]",
        "rank p": "0.0123",
        "rank p (Holm)": "0.0246",
        "failed": "1 of 4 vs 3 of 5",
        "Fisher p": "0.5",
        "Fisher p (Holm)": "0.75",
    }


def test_claim_1_lists_the_agents_that_never_reach_the_bound(tmp_path):
    agents = {
        "dqn": AgentStats("dqn", n=2, reached=0, solved=2),  # solves, yet never at the bound
        "noisy_dqn": AgentStats("noisy_dqn", n=2, reached=2, solved=0),
        "double_dqn": AgentStats("double_dqn"),  # not run: not named
    }
    verdict = Verdict(1, "Improved reaches the bound fastest.", "reproduced", "", "why", "data")
    solve = [SolveComparison("dqn", "improved_noisy_dqn", *[None] * 11)]
    ctx = context(tmp_path, agents, verdicts=[verdict], solve=solve)
    lines = _section_claims(ctx)
    assert "- Never reach the bound in any seed: DQN." in lines
    # the time-to-solve sentences follow claim 1 only when they compare with Improved
    assert not any("on the time to solve" in line for line in lines), "no Improved reference"
    ctx.solve_reference = "improved_noisy_dqn"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SolveComparison, "sentence", property(lambda c: "DQN solves sooner"))
        text = "\n".join(_section_claims(ctx))
    assert "on the time to solve" in text and ": DQN solves sooner." in text


def test_generalisation_table_rows(tmp_path):
    def row(k, seeds, success, gap, oracle, collision):
        return {"n_random": k, "seeds": seeds, "trained_n_random": 6, "maps": 4,
                "success": success, "gap_to_oracle": gap, "oracle_success": oracle,
                "collision": collision}  # fmt: skip

    general = {
        "grid": [
            row(6, 2, Interval(0.75, 0.5, 1.0, 2), Interval(1.0, 0.0, 2.0, 2), 0.9, 0.2),
            row(12, 1, Interval(0.5, 0.5, 0.5, 1), None, 1.0, 0.25),
        ]
    }
    lines = _section_generalisation(context(tmp_path, {}, generalisation=general))
    six, twelve = table(lines, "group")
    # only the trained count is marked; oracle success and collisions as plain percents
    assert six == {
        "group": "grid",
        "random obstacles": "6 (trained)",
        "seeds": "2",
        "maps": "4",
        "success": "75% [50%, 100%]",
        "gap to oracle (steps)": "1.00 [0.00, 2.00]",
        "oracle success": "90%",
        "collisions": "20%",
    }
    assert (twelve["random obstacles"], twelve["gap to oracle (steps)"]) == ("12", "n/a")
    assert (twelve["oracle success"], twelve["collisions"]) == ("100%", "25%")


ORACLE = OracleReference(3, 28.0, 30.5, 71.256, 40, "config of runs/dqn/seed-0")


def test_oracle_numbers_in_the_captions_and_the_results(tmp_path):
    ctx = context(tmp_path, {"dqn": stats_of([run()])}, oracle=ORACLE)
    figures = "\n".join(_section_figures(ctx))
    # Fig. 3: the optimal return (71.256 to 2 digits); Fig. 4: the shortest path and T_max
    assert "the oracle's mean optimal return on the 3 held-out maps (71.26)." in figures
    assert "the shortest path (28 steps); dash-dotted: the step limit (40)." in figures
    results = "\n".join(_section_results(ctx))
    assert (
        "Oracle on the 3 held-out maps (config of runs/dqn/seed-0): shortest path 28 steps; "
        "the return-optimal policy takes 30.50 steps for a return of 71.26 (means)."
    ) in results


def test_training_time_sums_the_runs_with_a_recorded_wall_time(tmp_path):
    runs = [run(wall_time=2.0), run(wall_time=float("nan")), run(wall_time=1.4)]
    ctx = context(tmp_path, {"dqn": stats_of(runs)})
    text = "\n".join(_section_reproduce(ctx, {}))
    # 2.0 + 1.4 = 3.4 s, the run without one left out (not a NaN total)
    assert "training time summed over the finished runs' `summary.json`: 3 s (3 s)" in text


def test_companion_configs_differ_in_anything_but_the_seed():
    ours = {"train": {"seed": 0, "episodes": 60}, "agent": {"lr": 0.001}}
    theirs = {"train": {"seed": 1, "episodes": 80}, "agent": {"lr": 0.001}}
    assert _differences(ours, theirs) == ["train.episodes"], "train.seed is not worth saying"


def test_companion_table_rows_and_config_notes(tmp_path):
    here = stats_of(
        solved=2,
        solve_env_steps=Interval(700.4, 650.0, 750.0, 3),
        solve_wall=Interval(2.4, 2.0, 3.0, 3),
    )
    there = {"dqn": stats_of(reached=1, solved=0), "noisy_dqn": AgentStats("noisy_dqn")}
    ten = {f"k{i}": 0 for i in range(10)}
    companion = Companion(
        "defaults", "", "p", there, {"dqn": {"agent": {k: 1 for k in ten}}, "noisy_dqn": {}}
    )
    lines = section_companions({"dqn": here}, {"dqn": {"agent": ten}}, [companion])
    rows = table(lines, "agent")
    # held-out success (not the final training success), episodes to the bound, the seeds
    # that solved and their env steps then wall seconds; the companion's own agents too
    assert rows == [
        {
            "agent": "DQN",
            "runs": "this report",
            "seeds": "3",
            "held-out success": "85% [80%, 90%]",
            "episodes to bound": "41 [40, 43] (3 of 3 seeds)",
            "solved (>= 95%)": "2 of 3",
            "env steps to solve": "700 [650, 750]",
            "wall s to solve": "2 [2, 3]",
        },
        {
            "agent": "DQN",
            "runs": "`defaults/`",
            "seeds": "3",
            "held-out success": "85% [80%, 90%]",
            "episodes to bound": "41 [40, 43] (1 of 3 seeds; 'never' counted as 61)",
            "solved (>= 95%)": "0 of 3",
            "env steps to solve": "never",
            "wall s to solve": "never",
        },
        {
            "agent": "NoisyNet DQN",
            "runs": "`defaults/`",
            "seeds": "0",
            **dict.fromkeys(list(rows[0])[3:], "n/a"),
        },
    ]
    # 10 fields differ: the first 8 by name, then how many more
    shown = ", ".join(f"`agent.k{i}`" for i in range(8))
    assert f"- DQN: the configs differ in {shown} and 2 more." in lines


def group(name, n, reached, etb, ret, success, differences=(None, None, None), verdict=None):
    """A GroupComparison holding what the comparison section reads (COMPARED's order)."""
    values = (etb, ret, success)
    metrics = tuple(
        MetricComparison(m, v, d, 0) for m, v, d in zip(COMPARED, values, differences, strict=True)
    )
    conclusion = f"{name} concluded" if verdict else ""
    return GroupComparison(name, n, reached, metrics, verdict, conclusion, 0.95, 0.99, 200)


def variants(tmp_path, kind, reference, comparisons):
    groups = {c.group: {"agent": "dqn", "set": [], "removes": None} for c in comparisons}
    rep = Reproduction(tmp_path, {}, tuple(groups), (0,), (), kind, reference, groups)
    ctx = context(tmp_path, {}, comparisons=comparisons)
    ctx.rep = rep
    return ctx


def test_a_sweep_is_ranked_by_heldout_success_then_final_return(tmp_path):
    comparisons = [
        group("a", 2, 0, Interval(61.0, 61.0, 61.0, 2), Interval(80.0, 79.0, 81.0, 2),
              Interval(0.5, 0.4, 0.6, 2)),
        group("b", 2, 1, Interval(41.4, 40.0, 43.0, 2), Interval(50.0, 49.0, 51.0, 2),
              Interval(0.9, 0.8, 1.0, 2)),
        group("c", 3, 2, Interval(30.2, 28.0, 33.0, 3), Interval(60.0, 59.0, 61.0, 3),
              Interval(0.9, 0.8, 1.0, 3)),
    ]  # fmt: skip
    ctx = variants(tmp_path, "sweep", None, comparisons)
    rows = table(_section_comparison(ctx), "rank")
    # b and c tie on success 90%: c's final return 60 beats b's 50; a's 50% comes last
    assert [(r["rank"], r["group"], r["reached the bound"]) for r in rows] == [
        ("1", "`c`", "2 of 3"),
        ("2", "`b`", "1 of 2"),
        ("3", "`a`", "0 of 2"),
    ]
    assert rows[0]["episodes to the bound"] == "30 [28, 33]"
    assert rows[0]["final return"] == "60.00 [59.00, 61.00]"
    assert _summary_comparison(ctx)[0] == "Best by held-out success, then final return: `c`."


def test_an_ablation_row_shows_value_difference_and_seeds_that_reached(tmp_path):
    ref = group(
        "ref",
        2,
        2,
        Interval(30.2, 28.0, 33.0, 2),
        Interval(60.0, 59.0, 61.0, 2),
        Interval(0.9, 0.8, 1.0, 2),
    )
    worse = group(
        "no_x", 3, 1, Interval(41.4, 40.0, 43.0, 3), Interval(50.0, 49.0, 51.0, 3),
        Interval(0.5, 0.4, 0.6, 3),
        differences=(Interval(11.2, 7.0, 15.0, 3), Interval(-10.0, -12.0, -8.0, 3), None),
        verdict="hurts",
    )  # fmt: skip
    lines = _section_comparison(variants(tmp_path, "ablation", "ref", [ref, worse]))
    ref_row, _ = table(lines, "group")  # (the Δ columns share a heading: read by position)
    cells = [c.strip() for c in next(x for x in lines if x.startswith("| `no_x`")).split("|")]
    # 1 of no_x's 3 seeds reached the bound; differences signed, in each metric's units
    assert cells[1:-1] == [
        "`no_x`",
        "",
        "3",
        "41 [40, 43] (1 of 3 reached)",
        "+11 [+7, +15]",
        "50.00 [49.00, 51.00]",
        "-10.00 [-12.00, -8.00]",
        "50% [40%, 60%]",
        "",
        "**hurts**",
    ]
    assert (ref_row["removes"], ref_row["conclusion"]) == ("reference", "reference")


def test_durations_in_hours_minutes_and_seconds():
    from uavnav.experiments.report.metrics import _duration

    # 3725.4 s = 1 h (3600 s) + 2 min (120 s) + 5.4 s, rounded to 5
    assert _duration(3725.4) == "1 h 02 min 05 s (3,725 s)"
    assert (_duration(59.6), _duration(None), _duration(float("inf"))) == (
        "1 min 00 s (60 s)",
        "unknown",
        "unknown",
    )


def test_report_head_counts_finished_runs_and_gives_each_claims_label(tmp_path):
    from uavnav.experiments.report.build import render_markdown
    from uavnav.experiments.report.load import Run

    runs = (
        Run("dqn", 0, tmp_path / "a", "finished", 60),
        Run("dqn", 1, tmp_path / "b", "unfinished", 30),
        Run("dqn", 2, tmp_path / "c", "missing", 0),
    )
    ctx = context(tmp_path, {"dqn": stats_of([run()])})
    ctx.rep = Reproduction(tmp_path, {"episodes": 60, "preset": "p"}, ("dqn",), (0, 1, 2), runs)
    ctx.verdicts = [
        Verdict(1, "one", "reproduced", "", "why", "data"),
        Verdict(2, "two", "inconclusive", "CIs overlap", "why", "data"),
    ]
    text = render_markdown(ctx, {})
    # 3 planned runs, 1 finished; each claim's label with its qualifier; the seeds planned
    assert "1 agent x 3 seeds x 60 episodes; 1 of 3 runs finished." in text
    assert "Claims: (1) reproduced; (2) inconclusive (CIs overlap)." in text
    assert "- Preset: `p`; agents: dqn; seeds: 0, 1, 2; episodes: 60" in text
