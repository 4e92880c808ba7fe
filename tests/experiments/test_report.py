"""The reproduction report: statistics helpers, verdict rules, report.md and its figures
(docs/reproducing.md, "Reports"; issue 4)."""

import re

import numpy as np
import pytest

from conftest import PROFILES, fake_reproduction, fake_run, unequal_length_agents  # noqa: E402
from uavnav import config as C
from uavnav.experiments import stats as S
from uavnav.experiments.report.architecture import layer_table
from uavnav.experiments.report.build import write_report
from uavnav.experiments.report.claims import (
    claim_bound_fastest,
    claim_highest_reward,
    claim_near_limit,
    claim_noisy_later,
    judge_claims,
)
from uavnav.experiments.report.figures import FIGURES
from uavnav.experiments.report.load import read_reproduction
from uavnav.experiments.report.metrics import AgentStats, RunStats, run_stats
from uavnav.experiments.stats import Interval
from uavnav.training.loop import train_run

PNG = b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------- statistics helpers
def test_moving_average_is_trailing_and_shorter_at_the_start():
    ma = S.moving_average(np.array([2.0, 4.0, 6.0, 8.0, 10.0]), 3)
    np.testing.assert_allclose(ma, [2.0, 3.0, 4.0, 6.0, 8.0])


def test_episodes_to_bound_counts_full_windows_only():
    steps = np.array([40, 40, 28, 28, 28, 28], dtype=float)
    # windows of 3 end at episodes 3..6 with means 36, 32, 28, 28
    assert S.episodes_to_bound(steps, 28, window=3) == 5
    assert S.episodes_to_bound(steps, 28, window=3, tolerance=4.0) == 4
    # a short first episode must not count: its 1-episode "average" is not a full window
    assert S.episodes_to_bound(np.array([28, 40, 40, 40.0]), 28, window=3) is None
    assert S.episodes_to_bound(np.full(50, 40.0), 28, window=3) is None  # never
    assert S.episodes_to_bound(np.full(2, 28.0), 28, window=3) is None  # shorter than a window
    assert S.episodes_to_bound(np.array([28.4, 28.6, 28.5]), 28, window=3) == 3  # <= 28 + 0.5


def test_windows_of_short_and_long_runs():
    assert S.curve_window(5000) == 100 and S.curve_window(60) == 12 and S.curve_window(3) == 1
    assert S.final_window(5000) == 500 and S.final_window(1500) == 500
    assert S.final_window(1499) == 499 and S.final_window(60) == 20 and S.final_window(2) == 1
    assert S.near_limit_fraction(np.array([40, 39, 38, 37, 28]), 40) == pytest.approx(0.6)


def test_episodes_that_miss_the_goal_count_as_the_step_limit():
    steps = np.array([5, 28, 12, 40, 29])
    success = np.array([0, 1, 0, 0, 1])
    np.testing.assert_allclose(S.steps_to_goal(steps, success, 40), [40, 28, 40, 40, 29])
    # early crashes do not "reach" the 28-step bound
    crashes = np.full(10, 6.0)
    assert S.episodes_to_bound(crashes, 28, window=5) == 5
    assert S.episodes_to_bound(S.steps_to_goal(crashes, np.zeros(10), 40), 28, window=5) is None


def test_iqm_is_the_mean_of_the_middle_half():
    # rliable's IQM: the trimmed fraction rounded down, so 2 or 3 values give the plain mean
    iqm = lambda xs: S.iqm_interval(np.array(xs), reps=10).point  # noqa: E731
    assert iqm([1.0, 2.0, 3.0, 4.0, 10.0]) == pytest.approx(3.0)  # (2+3+4)/3
    assert iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]) == pytest.approx(4.5)
    assert iqm([1.0, 5.0]) == pytest.approx(3.0)  # too few to trim


def test_iqm_intervals_match_rliable_per_column_and_skip_nan():
    from rliable import metrics

    scores = np.array([[1.0, 10.0], [2.0, 30.0], [3.0, 20.0], [4.0, np.nan], [10.0, 50.0]])
    a, b = S.iqm_intervals(scores, reps=300)
    assert a.point == pytest.approx(metrics.aggregate_iqm(scores[:, 0])) and a.n == 5
    assert b.point == pytest.approx(25.0)  # IQM of 10, 20, 30, 50
    assert b.n == 4
    assert S.iqm_intervals(np.full((3, 1), np.nan))[0] is None


def test_bootstrap_ci_contains_the_point_and_shrinks_with_more_seeds():
    rng = np.random.default_rng(0)
    few = S.iqm_interval(rng.normal(10.0, 2.0, size=4), reps=500)
    many = S.iqm_interval(rng.normal(10.0, 2.0, size=64), reps=500)
    for iv in (few, many):
        assert iv.low <= iv.point <= iv.high
    assert many.high - many.low < few.high - few.low
    one = S.iqm_interval(np.array([7.0]), reps=50)
    assert (one.point, one.low, one.high, one.n) == (7.0, 7.0, 7.0, 1)
    # seeded: the same numbers give the same CI, whatever numpy's global state
    np.random.seed(123)  # noqa: NPY002
    assert S.iqm_interval(np.arange(5.0), reps=200) == S.iqm_interval(np.arange(5.0), reps=200)


def test_bootstrap_band_brackets_the_mean_over_seeds():
    curves = np.array([[0.0, 1.0, 2.0], [2.0, 3.0, 4.0], [4.0, 5.0, 6.0]])
    mean, low, high = S.bootstrap_band(curves, reps=400)
    np.testing.assert_allclose(mean, [2.0, 3.0, 4.0])
    assert np.all(low <= mean) and np.all(mean <= high) and np.all(high - low > 0)
    assert np.all(low >= curves.min(axis=0)) and np.all(high <= curves.max(axis=0))


# ---------------------------------------------------------------- verdict rules
def iv(point, half=1.0, n=5):
    return Interval(point, point - half, point + half, n)


def bound_run(seed, bound_episode, episodes=5000, solve_episode=None):
    """A RunStats that holds only what the rank tests read: episodes and the bound's episode."""
    nan = float("nan")
    return RunStats(seed, episodes, 100, 500, *[nan] * 5, bound_episode, *[nan] * 6, solve_episode)


SPREAD = (-50, -25, 0, 25, 50)
"""Each seed's episodes to the bound around an agent's centre."""


def agent(name, etb=None, reached=5, ret=50.0, var=10.0, near=0.2, n=5, episodes=5000):
    runs = tuple(
        bound_run(i, etb + SPREAD[i] if i < reached and etb is not None else None, episodes)
        for i in range(n)
    )
    return AgentStats(
        name,
        n=n,
        episodes=episodes,
        reached=reached,
        runs=runs,
        episodes_to_bound=iv(etb if etb is not None else episodes + 1, 50.0, n),
        final_return=iv(ret, 1.0, n),
        return_variance=iv(var, 1.0, n),
        near_limit=iv(near, 0.05, n),
    )


def paper(**changes):
    agents = {
        "dqn": agent("dqn", reached=0, ret=20.0, var=40.0, near=0.8),
        "double_dqn": agent("double_dqn", reached=0, ret=22.0, var=35.0, near=0.7),
        "noisy_dqn": agent("noisy_dqn", etb=2500, ret=57.0, var=15.0),
        "improved_noisy_dqn": agent("improved_noisy_dqn", etb=900, ret=60.0, var=5.0),
    }
    agents.update(changes)
    return {k: v for k, v in agents.items() if v is not None}


def test_claims_reproduced_when_the_data_agree():
    verdicts = judge_claims(paper(), bound=28, max_steps=40, optimal_return=70.0)
    assert [v.verdict for v in verdicts] == ["reproduced"] * 4
    assert "28-step" in verdicts[0].claim and "40 steps" in verdicts[3].claim
    assert "never" in verdicts[0].evidence  # DQN never reaches the bound


def test_claim_1_not_reproduced_when_improved_never_reaches_or_another_is_faster():
    v = claim_bound_fastest(paper(improved_noisy_dqn=agent("improved_noisy_dqn", reached=0)), 28)
    assert v.verdict == "not reproduced" and "never reaches" in v.reason
    v = claim_bound_fastest(paper(noisy_dqn=agent("noisy_dqn", etb=400)), 28)
    assert v.verdict == "not reproduced"
    # Improved 850..950 vs NoisyNet 900..1000 (steps of 25): 19 pairs Improved sooner, 3 later,
    # 2 tied; far from the 25-of-25 a 5-seed test at 0.05 needs
    v = claim_bound_fastest(paper(noisy_dqn=agent("noisy_dqn", etb=950)), 28)
    assert v.label == "inconclusive (not significant)"


def test_claim_2_needs_both_highest_reward_and_smallest_variance():
    v = claim_highest_reward(paper(noisy_dqn=agent("noisy_dqn", ret=61.0, var=15.0)))
    assert v.label == "inconclusive (CIs overlap)"  # 61 +- 1 vs 60 +- 1
    v = claim_highest_reward(paper(noisy_dqn=agent("noisy_dqn", ret=57.0, var=2.0)))
    assert v.verdict == "not reproduced" and "variance" in v.reason
    v = claim_highest_reward(paper(dqn=agent("dqn", ret=80.0)))
    assert v.verdict == "not reproduced" and "final return" in v.reason


def test_claim_3_similar_level_and_later():
    assert claim_noisy_later(paper(), 70.0).verdict == "reproduced"
    v = claim_noisy_later(paper(noisy_dqn=agent("noisy_dqn", reached=0, ret=57.0)), 70.0)
    assert v.verdict == "not reproduced" and "never reaches" in v.reason
    v = claim_noisy_later(paper(noisy_dqn=agent("noisy_dqn", etb=2500, ret=40.0)), 70.0)
    assert v.verdict == "not reproduced" and "similar level" in v.reason  # 20 > 7 apart
    v = claim_noisy_later(paper(noisy_dqn=agent("noisy_dqn", etb=500, ret=57.0)), 70.0)
    assert v.verdict == "not reproduced"  # earlier, not later
    v = claim_noisy_later(paper(noisy_dqn=agent("noisy_dqn", etb=950, ret=57.0)), 70.0)
    assert v.label == "inconclusive (not significant)"  # 900 +- 50 vs 950 +- 50


def test_claim_4_most_episodes_near_the_step_limit():
    v = claim_near_limit(paper(dqn=agent("dqn", reached=0, near=0.3)), 40)
    assert v.verdict == "not reproduced" and "38 steps" in v.reason
    v = claim_near_limit(paper(dqn=agent("dqn", reached=0, near=0.52)), 40)
    assert v.label == "inconclusive (CI includes 50%)"
    v = claim_near_limit(paper(dqn=agent("dqn", reached=0, near=0.9, n=1)), 40)
    assert v.label == "inconclusive (fewer than 2 seeds)"


def test_missing_agents_make_claims_inconclusive_not_crash():
    verdicts = judge_claims(paper(double_dqn=None), 28, 40, 70.0)
    labels = [v.label for v in verdicts]
    assert labels[0] == labels[1] == labels[3] == "inconclusive (agent not run)"
    assert labels[2] == "reproduced"  # needs only NoisyNet and Improved
    assert verdicts[3].reason == "Double DQN not run"
    # a contradiction by the agents that did run still shows
    v = claim_near_limit(paper(double_dqn=None, dqn=agent("dqn", near=0.1)), 40)
    assert v.verdict == "not reproduced"
    unfinished = paper(noisy_dqn=AgentStats("noisy_dqn"))  # planned, no run finished
    assert claim_noisy_later(unfinished, 70.0).reason == "no finished run of NoisyNet DQN"
    none = judge_claims({}, 28, 40)
    assert all(v.label == "inconclusive (agent not run)" for v in none)


# ---------------------------------------------------------------- the report end to end
SECTIONS = [
    "# Reproduction report",
    "## Figures",
    "## Results",
    "## Claims",
    "## How this was produced",
    "### Resolved configs",
    "```toml",
    "Package versions",
    "Machine",
    "Wall time",
]


def test_report_end_to_end(tmp_path):
    fake_reproduction(tmp_path, PROFILES)
    for agent, learned in PROFILES.items():
        for seed in (0, 1):
            fake_run(tmp_path, agent, seed, learned)
    out = write_report(tmp_path, reps=200)
    assert out == tmp_path / "report.md"
    text = out.read_text()
    for section in SECTIONS:
        assert section in text, section
    for name in FIGURES.values():
        data = (tmp_path / "figures" / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name
        assert f"figures/{name}" in text
    assert text.count("```toml") == len(PROFILES)
    assert "uavnav reproduce --preset smoke" in text and "1 min 02 s" in text
    # the report records the command that wrote it and the code's commit
    assert f"```sh\nuavnav plot {tmp_path}\n```" in text, "the report's own command"
    assert re.search(r"This report written by \(git commit: ([0-9a-f]{40}|unknown)", text)
    for claim in range(1, 5):
        assert f"### Claim {claim}:" in text
    # the labels, read from the fake runs (60 episodes, moving-average window 12, 2 seeds):
    # 1: Improved reaches the bound at episodes 19 and 20, NoisyNet at 41 and 42, the DQNs
    #    never (61, censored). Improved is sooner in every pair, but with 2 + 2 seeds the exact
    #    permutation test has C(4, 2) = 6 relabellings, so its smallest two-sided p is 2/6:
    #    not significant.
    # 2: NoisyNet and Improved both fly the 28-step path in all 20 final episodes (return
    #    100 - 28 plus N(0, 2) noise); these seeds' noise puts NoisyNet's final-return CI
    #    (72.01 [72.00, 72.02]) wholly above Improved's (71.77 [71.69, 71.85]): contradicted.
    # 3: NoisyNet is later in every pair, again p = 2/6: not significant.
    # 4: the DQNs fly 40, 40, 40 or 36 steps at random: 3/4 of episodes at >= 38 steps, CIs
    #    wholly above 50%.
    expected = {
        1: "inconclusive (not significant)",
        2: "not reproduced",
        3: "inconclusive (not significant)",
        4: "reproduced",
    }
    for number, verdict in expected.items():
        assert f"| {number} |" in text and f"**{verdict}**" in text, f"claim {number}: {verdict}"
    labels = re.findall(r"^\| (\d) \| .* \| \*\*(.*)\*\* \|$", text, flags=re.M)
    assert dict((int(n), v) for n, v in labels) == expected, "claim verdict labels"
    assert "Gehan p = 0.333" in text  # 2/6, the smallest p of 2 + 2 seeds
    assert "never (0 of 2 seeds)" in text  # the DQNs never reach the bound
    # uavnav plot rebuilds the same report from the folder alone
    assert write_report(tmp_path, reps=200).read_text() == text


def test_report_with_a_missing_agent_and_an_unfinished_run(tmp_path):
    agents = ["dqn", "noisy_dqn", "improved_noisy_dqn"]  # a preset without double_dqn
    fake_reproduction(tmp_path, agents)
    for agent in agents:
        fake_run(tmp_path, agent, 0, PROFILES[agent])
    fake_run(tmp_path, "dqn", 1, None)
    fake_run(tmp_path, "noisy_dqn", 1, PROFILES["noisy_dqn"], finished=False)
    text = write_report(tmp_path, reps=100).read_text()
    assert "## Unfinished runs" in text
    assert "| NoisyNet DQN | 1 | unfinished | 30 of 60 |" in text
    assert "| Improved Noisy DQN | 1 | not started | 0 of 60 |" in text
    assert "inconclusive (agent not run)" in text  # claims 1, 2 and 4 need Double DQN
    assert "Double DQN not run" in text
    for name in FIGURES.values():
        assert (tmp_path / "figures" / name).read_bytes().startswith(PNG)


def test_report_reads_real_run_folders(tmp_path):
    """The layout that `uavnav train` writes, not a copy of it made by the test."""
    fake_reproduction(tmp_path, ["improved_noisy_dqn"], seeds=(0,))
    cfg = C.build(
        {},
        [
            "train.episodes=3",
            "train.eval_maps=2",
            "agent.learning_starts=16",
            "agent.warmup_steps=10",
        ],
        agent="improved_noisy_dqn",
    )
    train_run(
        cfg, tmp_path / "runs" / "improved_noisy_dqn" / "seed-0", progress=False, tensorboard=False
    )
    text = write_report(tmp_path, reps=50).read_text()
    assert "| Improved Noisy DQN | 1 |" in text
    assert "never (0 of 1 seed)" in text
    layers, total, obs_dim = layer_table(cfg)
    # learnable parameters: the default Improved agent keeps its noise sigmas fixed
    net = _network(cfg, obs_dim)
    assert total == sum(p.numel() for p in net.parameters() if p.requires_grad)
    assert total < sum(p.numel() for p in net.parameters())
    assert f"**{total:,}**" in text
    assert "learnable μ, fixed σ" in text
    assert [layer.name for layer in layers if "NoisyLinear" in layer.kind] == [
        "body.blocks.0.noisy",
        "body.blocks.1.noisy",
        "body.head",
    ]


def _network(cfg, obs_dim):
    from uavnav.agents.variants import make_network

    return make_network(cfg.agent, obs_dim, 5, cfg.env.grid_size)


def test_plot_needs_only_the_run_folders(tmp_path):
    """Without reproduce.json (e.g. copied runs only) agents and seeds come from runs/."""
    for agent in ("noisy_dqn", "dqn"):
        fake_run(tmp_path, agent, 3, PROFILES[agent])
    text = write_report(tmp_path, reps=50).read_text()
    assert "2 agents x 1 seed x ? episodes; 2 of 2 runs finished" in text
    assert text.index("| DQN | 1 |") < text.index("| NoisyNet DQN | 1 |")  # the paper's order
    assert "(not recorded)" in text  # no command to show


def test_time_to_solve_is_the_first_held_out_evaluation_at_95_percent(tmp_path):
    """Episode, env steps and wall time of the first evaluation at >= 95% held-out success;
    a run that never gets there counts with its whole run."""
    from conftest import write_csv
    from uavnav.experiments.report.load import Run
    from uavnav.experiments.report.metrics import agent_stats, run_stats
    from uavnav.training.runfolder import EVAL_FIELDS

    solved = fake_run(tmp_path, "dqn", 0, learned_from=10)
    rows = [
        {"episode": e, "env_steps": steps, "maps": 20, "success_rate": rate,
         "collision_rate": 0.0, "mean_steps": 30.0, "mean_return": 50.0,
         "optimality_gap": 0.0, "return_gap": 1.0}
        for e, steps, rate in ((20, 700, 0.5), (40, 1300, 0.95), (60, 1900, 1.0))
    ]  # fmt: skip
    write_csv(solved / "evaluations.csv", EVAL_FIELDS, rows)
    never = fake_run(tmp_path, "dqn", 1, learned_from=None)
    stats = [
        run_stats(Run("dqn", seed, path, "finished", 60), 28.0, 40)
        for seed, path in ((0, solved), (1, never))
    ]
    first, missed = stats
    assert (first.solve_episode, first.solve_env_steps) == (40, 1300.0)  # 0.95 counts
    assert first.solve_wall == pytest.approx(40 * 0.01)  # metrics.csv's wall time at episode 40
    assert missed.solve_episode is None and missed.solve_episodes == 61
    last = S.read_metrics(never)
    assert missed.solve_env_steps == last["env_steps"][-1]  # the whole run's
    assert missed.solve_wall == pytest.approx(last["wall_time"][-1])
    assert agent_stats("dqn", stats, reps=200).solved == 1


def test_results_json_holds_every_finished_runs_numbers(tmp_path):
    import json
    import math

    from uavnav.experiments.report.companions import _run_stats

    fake_reproduction(tmp_path, ["dqn"])
    for seed in (0, 1):
        fake_run(tmp_path, "dqn", seed, learned_from=10)
    write_report(tmp_path, reps=200)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["preset"] == "smoke" and data["seeds"] == [0, 1] and data["solved_at"] == 0.95
    group = data["groups"]["dqn"]
    assert group["agent"] == "dqn" and group["config"]["train"]["eval_every"] == 20
    rep = read_reproduction(tmp_path)
    want = [run_stats(r, 28.0, 40) for r in rep.runs_of("dqn")]
    back = [_run_stats(row) for row in group["runs"]]
    for a, b in zip(want, back, strict=True):
        for name, value in vars(a).items():
            other = getattr(b, name)
            both_nan = isinstance(value, float) and math.isnan(value) and math.isnan(other)
            assert both_nan or other == value, name


def test_a_reproduction_inside_the_folder_is_compared_agent_by_agent(tmp_path):
    import json
    import shutil

    agents = {"dqn": None, "improved_noisy_dqn": 8}
    fake_reproduction(tmp_path, agents)
    inner = tmp_path / "defaults"
    fake_reproduction(inner, agents)
    meta = json.loads((inner / "reproduce.json").read_text())
    meta.update(preset="tuned-defaults", about="the same agents at their defaults")
    (inner / "reproduce.json").write_text(json.dumps(meta))
    for seed in (0, 1):
        for agent, learned in agents.items():
            fake_run(tmp_path, agent, seed, learned)
        fake_run(inner, "dqn", seed, learned_from=10)  # learns there, never here
        fake_run(inner, "improved_noisy_dqn", seed, learned_from=None)
        cfg = inner / "runs" / "dqn" / f"seed-{seed}" / "config.toml"
        cfg.write_text(C.to_toml(C.build(C.load_toml(cfg), ["agent.lr=0.01"])))
    write_report(inner, reps=200)
    text = write_report(tmp_path, reps=200).read_text()
    assert "## Compared with `defaults/`: the same agents at their defaults" in text
    assert "preset `tuned-defaults`" in text
    rows = {}
    for line in text.splitlines():
        if line.startswith("| "):
            rows[tuple(c.strip() for c in line.strip("|").split("|")[:2])] = line
    here, there = rows[("DQN", "this report")], rows[("DQN", "`defaults/`")]
    assert "| 0% [0%, 0%] |" in here and "| 0 of 2 | never | never |" in here
    assert "| 100% [100%, 100%] |" in there and "| 2 of 2 | 700 [700, 700] |" in there
    improved = rows[("Improved Noisy DQN", "`defaults/`")]
    assert "| 0% [0%, 0%] |" in improved and "never (0 of 2 seeds)" in improved
    assert "- DQN: the configs differ in `agent.lr`." in text
    assert "Improved Noisy DQN: the configs differ" not in text
    shutil.rmtree(inner / "runs")  # the companion's results.json is all the report reads of it
    assert write_report(tmp_path, reps=200).read_text() == text


def test_a_damaged_inner_results_json_is_one_line(tmp_path, capsys):
    from uavnav.cli import main

    fake_reproduction(tmp_path, ["dqn"])
    fake_run(tmp_path, "dqn", 0, learned_from=10)
    (tmp_path / "defaults").mkdir()
    (tmp_path / "defaults" / "results.json").write_text('{"groups": {"dqn": {"runs": [{"x": 1')
    assert main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "defaults/results.json: not a results.json that uavnav wrote" in err[0]


def test_fig7_never_counts_an_unsolved_seed_of_a_shorter_run(tmp_path, monkeypatch):
    """DQN's seeds ran 60 episodes and never solved (censored at 61); Improved's ran 100, so
    Fig. 7's thresholds reach 100: DQN's share stays 0 there, not 1."""
    from types import SimpleNamespace

    from uavnav.experiments.report import figures

    agents = unequal_length_agents()
    drawn = {}
    real = S.performance_profile
    monkeypatch.setattr(
        S, "performance_profile", lambda *a, **k: drawn.setdefault("p", real(*a, **k))
    )
    rep = SimpleNamespace(agents=list(agents), variants=(), reference=None)
    figures.figure_profiles(rep, agents, tmp_path / "fig7.png", reps=100)
    dqn, improved = drawn["p"]["dqn"][0], drawn["p"]["improved_noisy_dqn"][0]
    assert dqn.max() == 0.0, f"DQN never solved, yet its share reaches {dqn.max()}"
    assert improved[-1] == 1.0, "both of Improved's seeds solved by episode 40"


def _hand_run(tmp_path):
    """Ten episodes (moving-average window 10 // 5 = 2, final window 10 // 3 = 3: episodes
    8-10) and five held-out evaluations."""
    from conftest import write_csv
    from uavnav.training.runfolder import EVAL_FIELDS, METRICS

    run = tmp_path / "runs" / "dqn" / "seed-0"
    run.mkdir(parents=True)
    # (steps, success, return, collision) per episode; 3 and 9 crash early
    episodes = [(28, 1, 72.0, 0), (30, 1, 70.0, 0), (5, 0, -5.0, 1), (40, 0, -40.0, 0),
                (39, 0, -39.0, 0), (30, 1, 70.0, 0), (38, 0, -38.0, 0), (30, 1, 70.0, 0),
                (12, 0, -12.0, 1), (28, 1, 72.0, 0)]  # fmt: skip
    filler = dict.fromkeys(METRICS, 0.0)
    rows = [
        {**filler, "episode": e, "steps": s, "success": ok, "return": r, "collision": c,
         "env_steps": 30 * e, "wall_time": 0.5 * e}
        for e, (s, ok, r, c) in enumerate(episodes, 1)
    ]  # fmt: skip
    write_csv(run / "metrics.csv", METRICS, rows)
    rates = (0.5, 0.95, 0.7, 0.5, 1.0)  # solves at episode 4; later 0.7 and 0.5, never < 0.5
    write_csv(
        run / "evaluations.csv",
        EVAL_FIELDS,
        [{**dict.fromkeys(EVAL_FIELDS, 0.0), "episode": 2 * i, "env_steps": 100 * i,
          "success_rate": rate} for i, rate in enumerate(rates, 1)],
    )  # fmt: skip
    return run


def test_run_stats_of_a_hand_made_run(tmp_path):
    from uavnav.experiments.report.load import Run

    s = run_stats(Run("dqn", 0, _hand_run(tmp_path), "finished", 10), 28.0, 40)
    assert (s.episodes, s.curve_window, s.final_window) == (10, 2, 3)
    # the last 3 episodes: steps 30, 12, 28; success 1, 0, 1; returns 70, -12, 72
    assert s.final_steps == pytest.approx(70 / 3)
    assert s.final_success == pytest.approx(2 / 3), "the final window's, not the whole run's 6/10"
    assert s.final_collision == pytest.approx(1 / 3)
    assert s.final_return == pytest.approx(130 / 3)
    # sample variance: (70^2 + 12^2 + 72^2 - 130^2 / 3) / (3 - 1) = 4594.67 / 2
    assert s.return_variance == pytest.approx((10228 - 130**2 / 3) / 2)
    # misses count as 40: 28 30 40 40 40 30 40 30 40 28; full 2-episode windows from episode 2
    # average 29 35 40 40 35 35 35 35 34: never <= 28.5, closest 29 (episodes 1-2)
    assert s.bound_episode is None and s.episodes_to_bound == 11.0
    assert s.best_average == 29.0
    # raw steps >= 40 - 2: episodes 4, 5 and 7 (the crashes at 5 and 12 steps are not near it)
    assert s.near_limit == pytest.approx(0.3)
    assert (s.solve_episode, s.solve_env_steps, s.solve_wall) == (4, 200.0, 2.0)
    assert s.collapsed is False, "0.7 and 0.5 after solving: not below 50%"


def _seed(i, episodes, bound=None, solve=None, collapsed=False):
    return RunStats(i, episodes, 10, 10, *[1.0] * 5, bound, *[1.0] * 6, solve, 1.0, 1.0,
                    collapsed)  # fmt: skip


def test_agent_stats_counts_and_censors_per_seed():
    from uavnav.experiments.report.metrics import agent_stats

    runs = [_seed(0, 100), _seed(1, 60, bound=20, solve=30, collapsed=True)]
    s = agent_stats("dqn", runs, reps=100)
    assert (s.n, s.episodes, s.reached, s.solved, s.collapsed) == (2, 60, 1, 1, 1)
    # the unsolved seed counts as 100 + 1: (101 + 30) / 2
    assert s.solve_mean.point == pytest.approx(65.5)
    unknown = agent_stats("dqn", [runs[0], _seed(1, 60, solve=30, collapsed=None)], reps=100)
    assert unknown.collapsed is None, "one seed without the record: the count is unknown"


def test_bound_text_notes_the_censoring_only_when_a_seed_never_got_there():
    from uavnav.experiments.report.metrics import _bound_text, _count

    etb = Interval(40.0, 30.0, 50.0, 2)
    assert _bound_text(AgentStats("a", n=2, episodes=60, reached=2, episodes_to_bound=etb)) == (
        "40 [30, 50] (2 of 2 seeds)"
    )
    assert _bound_text(AgentStats("a", n=2, episodes=60, reached=1, episodes_to_bound=etb)) == (
        "40 [30, 50] (1 of 2 seeds; 'never' counted as 61)"
    )
    assert (_count(0, "seed"), _count(1, "seed"), _count(2, "seed")) == (
        "0 seeds",
        "1 seed",
        "2 seeds",
    )


def test_oracle_reference_averages_the_held_out_maps(monkeypatch):
    from types import SimpleNamespace

    from uavnav.experiments.report import metrics

    maps = SimpleNamespace(
        random_obstacles=[(), ()],
        shortest_path=np.array([28, 30]),
        oracle_steps=np.array([28, 34]),
        oracle_return=np.array([70.0, 60.0]),
    )
    monkeypatch.setattr(metrics, "held_out_maps", lambda *a: maps)
    ref = metrics.oracle_reference(C.build({}, [], agent="dqn"), "dqn")
    # (28 + 30) / 2, (28 + 34) / 2, (70 + 60) / 2
    assert (ref.maps, ref.shortest_path, ref.optimal_steps, ref.optimal_return) == (
        2,
        29.0,
        31.0,
        65.0,
    )
    assert (ref.max_steps, ref.source) == (40, "dqn")


def test_generalisation_rows_average_the_seeds_that_hold_each_count(tmp_path):
    import json
    from types import SimpleNamespace

    from uavnav.experiments.report.metrics import _generalisation

    def row(k, success, gap, oracle, collision):
        return {"n_random": k, "maps": 4, "success_rate": success, "gap_to_oracle": gap,
                "gap_to_shortest_path": gap + 1.0, "oracle_success_rate": oracle,
                "collision_rate": collision}  # fmt: skip

    found = {
        "seed-0": [row(6, 1.0, 2.0, 1.0, 0.0), row(12, 0.5, 4.0, 0.9, 0.2)],
        "seed-1": [row(6, 0.5, 0.0, 0.8, 0.4)],  # evaluated at 6 obstacles only
    }
    runs = []
    for name, results in found.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "generalisation.json").write_text(
            json.dumps({"trained_n_random": 6, "results": results})
        )
        runs.append(SimpleNamespace(path=tmp_path / name))
    rep = SimpleNamespace(agents=["grid"], runs_of=lambda group: runs)
    six, twelve = _generalisation(rep, reps=100)["grid"]
    # 6 obstacles: both seeds, success (1 + 0.5) / 2, gap (2 + 0) / 2, oracle (1 + 0.8) / 2
    assert (six["n_random"], six["seeds"], six["trained_n_random"], six["maps"]) == (6, 2, 6, 4)
    assert six["success"].point == pytest.approx(0.75)
    assert six["gap_to_oracle"].point == pytest.approx(1.0)
    assert six["oracle_success"] == pytest.approx(0.9)
    assert six["collision"] == pytest.approx(0.2)
    assert (twelve["n_random"], twelve["seeds"]) == (12, 1)
    assert twelve["success"].point == 0.5 and twelve["gap_to_oracle"].point == 4.0
