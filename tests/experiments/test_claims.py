"""The claims' verdicts and the time-to-solve comparisons on cases whose answer is worked out
by hand, each with a second case where the answer flips."""

import pytest

from conftest import fake_run  # noqa: E402
from uavnav.experiments.report.claims import (
    SIMILAR_RETURN,
    claim_bound_fastest,
    claim_noisy_later,
    judge_claims,
)
from uavnav.experiments.report.comparisons import SolveComparison, solve_comparisons
from uavnav.experiments.report.load import Run
from uavnav.experiments.report.metrics import AgentStats, RunStats, run_stats
from uavnav.experiments.stats import Interval, RankTest, fisher_failures

NAN = float("nan")


def run(seed, bound_episode=None, episodes=5000, solve_episode=None):
    return RunStats(seed, episodes, 100, 500, *[NAN] * 5, bound_episode, *[NAN] * 6, solve_episode)


def iv(point, half, n):
    return Interval(point, point - half, point + half, n)


def agent(name, bounds, ret=50.0, ret_half=1.0, var=10.0, near=0.2, episodes=5000):
    """An agent whose seeds reach the bound at ``bounds`` (None: never)."""
    n = len(bounds)
    reached = [b for b in bounds if b is not None]
    centre = sum(reached) / len(reached) if reached else episodes + 1
    return AgentStats(
        name,
        n=n,
        episodes=episodes,
        reached=len(reached),
        runs=tuple(run(i, b, episodes) for i, b in enumerate(bounds)),
        episodes_to_bound=iv(centre, 50.0, n),
        final_return=iv(ret, ret_half, n),
        return_variance=iv(var, 1.0, n),
        near_limit=iv(near, 0.05, n),
    )


NEVER = [None] * 5


def paper(n=5, **changes):
    spread = [-50, -25, 0, 25, 50][:n]
    agents = {
        "dqn": agent("dqn", [None] * n, ret=20.0, var=40.0, near=0.8),
        "double_dqn": agent("double_dqn", [None] * n, ret=22.0, var=35.0, near=0.7),
        "noisy_dqn": agent("noisy_dqn", [2500 + d for d in spread], ret=57.0, var=15.0),
        "improved_noisy_dqn": agent("improved_noisy_dqn", [900 + d for d in spread], ret=60.0),
    }
    agents.update(changes)
    return agents


# ---------------------------------------------------------------- censoring
def test_a_run_that_never_reaches_the_bound_is_censored_at_episodes_plus_one():
    never = run(0, bound_episode=None, episodes=5000)
    assert never.episodes_to_bound == 5001, "censored time to the bound: episodes + 1"
    assert never.solve_episodes == 5001, "censored time to solve: episodes + 1"
    reached = run(0, bound_episode=4999, episodes=5000, solve_episode=5000)
    assert (reached.episodes_to_bound, reached.solve_episodes) == (4999, 5000), "not censored"


def test_run_stats_censor_a_fake_run_that_never_reaches_at_61(tmp_path):
    path = fake_run(tmp_path, "dqn", 0, learned_from=None)  # 60 episodes, never learns
    stats = run_stats(Run("dqn", 0, path, "finished", 60), 28.0, 40)
    assert stats.bound_episode is None and stats.episodes_to_bound == 61, "60 episodes -> 61"
    learned = fake_run(tmp_path, "noisy_dqn", 0, learned_from=30)  # 28 steps from episode 30
    # window 60 // 5 = 12: the first full window of 28s ends at episode 30 + 11 = 41
    assert run_stats(Run("noisy_dqn", 0, learned, "finished", 60), 28.0, 40).bound_episode == 41


# ---------------------------------------------------------------- fewer than two seeds
@pytest.mark.parametrize("number", [1, 2, 3, 4])
def test_every_claim_is_inconclusive_with_one_seed_per_agent(number):
    one = paper(n=1)
    # one seed each, data that would reproduce every claim with more seeds
    for name, a in one.items():
        one[name] = AgentStats(**{**a.__dict__, "n": 1})
    verdict = judge_claims(one, 28, 40, 70.0)[number - 1]
    assert verdict.label == "inconclusive (fewer than 2 seeds)", f"claim {number}: {verdict}"


def test_one_seed_of_an_agent_that_contradicts_a_claim_is_still_inconclusive():
    # Improved never reaching the bound contradicts claim 1, but not on a single seed
    one = paper(improved_noisy_dqn=agent("improved_noisy_dqn", [None]))
    assert claim_bound_fastest(one, 28).label == "inconclusive (fewer than 2 seeds)"
    two = paper(improved_noisy_dqn=agent("improved_noisy_dqn", [None, None]))
    assert claim_bound_fastest(two, 28).verdict == "not reproduced", "two seeds: judged"


def test_the_same_claims_are_judged_with_five_seeds():
    labels = [v.label for v in judge_claims(paper(), 28, 40, 70.0)]
    assert labels == ["reproduced"] * 4, labels


# ---------------------------------------------------------------- claim 1: censored rank tests
def test_claim_1_rank_test_counts_never_reaching_seeds_as_censored():
    # Improved 850..950 (5 seeds) against DQN and Double DQN (never: 5001, censored) and
    # NoisyNet 2450..2550: Improved sooner in all 25 pairs of each, exact p = 2 / C(10, 5)
    # = 2/252 = 0.00794 each; Holm over 3: 3 * 0.00794 = 0.0238 < 0.05: holds
    v = claim_bound_fastest(paper(), 28)
    assert v.verdict == "reproduced", v
    assert v.reason.count("Gehan p = 0.00794 (Holm-adjusted 0.0238)") == 3, v.reason
    # with 4 seeds each the smallest p is 2 / C(8, 4) = 2/70 and Holm's 3 * 2/70 = 0.086:
    # the same separation is no longer significant
    four = paper(n=4)
    assert claim_bound_fastest(four, 28).label == "inconclusive (not significant)"


def test_claim_1_contradicted_when_another_agent_is_significantly_sooner():
    sooner = paper(noisy_dqn=agent("noisy_dqn", [350, 375, 400, 425, 450], ret=57.0))
    v = claim_bound_fastest(sooner, 28)
    assert v.verdict == "not reproduced" and "Improved Noisy DQN later" in v.reason, v


# ---------------------------------------------------------------- claim 3: similar, both ways
def test_the_similar_level_tolerance_is_ten_percent():
    assert SIMILAR_RETURN == 0.10, "claim 3's 'similar level': 10% of the optimal return"


@pytest.mark.parametrize(
    "noisy_return, half, status",
    [
        # tolerance 10% of 70 = 7.0; the range of differences the CIs (+-half) allow is
        # [noisy - 60 - 2 half, noisy - 60 + 2 half]
        (57.0, 1.0, "holds"),  # [-5, -1] within +-7
        (63.0, 1.0, "holds"),  # [+1, +5]: the same, above
        (50.0, 1.0, "contradicted"),  # [-12, -8] outside +-7 (inside +-14: a 20% tolerance)
        (70.0, 1.0, "contradicted"),  # [+8, +12]: the same, above
        (60.0, 5.0, "unsure"),  # [-10, +10]: equal points, but the CIs reach past +-7
        (54.0, 1.0, "unsure"),  # [-8, -4] straddles -7
    ],
)
def test_claim_3_similar_level_is_judged_alike_in_both_directions(noisy_return, half, status):
    from uavnav.experiments.report.claims import _similar

    noisy, imp = iv(noisy_return, half, 5), iv(60.0, half, 5)
    check = _similar(noisy, imp, 0.10 * 70.0, "the oracle's optimal return")
    assert check.status == status, f"NoisyNet {noisy_return} +- {half} vs 60: {check.note}"
    mirror = _similar(imp, noisy, 7.0, "the oracle's optimal return")
    assert mirror.status == status, "the check must not depend on which side is higher"


def test_claim_3_later_is_a_rank_test_both_ways():
    # NoisyNet 2450..2550 vs Improved 850..950: later in all 25 pairs, p = 2/252: holds
    assert claim_noisy_later(paper(), 70.0).verdict == "reproduced"
    earlier = paper(noisy_dqn=agent("noisy_dqn", [350, 375, 400, 425, 450], ret=57.0))
    v = claim_noisy_later(earlier, 70.0)
    assert v.verdict == "not reproduced" and "NoisyNet DQN sooner" in v.reason, v


def test_claim_3_tolerance_is_ten_percent_of_the_size_of_a_negative_optimal_return():
    # optimal return -50: tolerance 10% of 50 = 5; NoisyNet -57 +- 1 vs Improved -55 +- 1:
    # the CIs allow differences [-4, 0], within +-5: a similar level, and NoisyNet is later
    negative = paper(
        noisy_dqn=agent("noisy_dqn", [2450, 2475, 2500, 2525, 2550], ret=-57.0),
        improved_noisy_dqn=agent("improved_noisy_dqn", [850, 875, 900, 925, 950], ret=-55.0),
    )
    assert claim_noisy_later(negative, -50.0).verdict == "reproduced", "a tolerance of +-5"
    # without the oracle's: 10% of Improved's -55, 5.5: the same
    assert claim_noisy_later(negative).verdict == "reproduced", "a tolerance of +-5.5"


# ---------------------------------------------------------------- time-to-solve comparisons
def solver(name, episodes_to_solve, episodes=1000):
    runs = tuple(run(i, None, episodes, e) for i, e in enumerate(episodes_to_solve))
    return AgentStats(name, n=len(runs), episodes=episodes, runs=runs)


def test_solve_comparisons_call_sooner_later_and_failures_only_when_carried():
    improved = [300, 400, 500, 600, 700]  # mean 500
    agents = {
        "improved_noisy_dqn": solver("improved_noisy_dqn", improved),
        "dqn": solver("dqn", [100, 150, 200, 250, 290]),  # mean 198, all 25 pairs sooner
        "noisy_dqn": solver("noisy_dqn", improved),  # the same times
        "sb3_ppo": solver("sb3_ppo", [None] * 5),  # never: 1001, censored
    }
    dqn, noisy, ppo = solve_comparisons(agents, "improved_noisy_dqn", reps=300)
    # rank tests: 2/252 = 0.00794 (DQN), 1 (NoisyNet), 0.00794 (PPO); Holm over 3: the two
    # smallest 3 * 0.00794 = 0.0238 and 2 * 0.00794 -> 0.0238 (non-decreasing), then 1
    assert dqn.rank.pvalue == pytest.approx(2 / 252) and ppo.rank.pvalue == pytest.approx(2 / 252)
    assert dqn.rank_adjusted == pytest.approx(6 / 252) and ppo.rank_adjusted == pytest.approx(
        6 / 252
    )
    assert noisy.rank.pvalue == pytest.approx(1.0)
    # ratio of means: 500 / 198 = 2.525 (DQN), 500 / 1001 = 0.4995 (PPO); P(sooner) 1, 0.5, 0
    assert dqn.mean_ratio.point == pytest.approx(500 / 198) and dqn.mean_ratio.low > 1
    assert ppo.mean_ratio.point == pytest.approx(500 / 1001) and ppo.mean_ratio.high < 1
    assert (dqn.sooner.point, noisy.sooner.point, ppo.sooner.point) == (1.0, 0.5, 0.0)
    assert (dqn.speed, noisy.speed, ppo.speed) == ("sooner", "inconclusive", "later")
    # Fisher: PPO 5 of 5 failed vs 0 of 5: 2/252; the others 0 vs 0: 1. Holm: 3 * 2/252
    assert ppo.fisher == pytest.approx(2 / 252) and ppo.fisher_adjusted == pytest.approx(6 / 252)
    assert (dqn.failures, ppo.failures) == ("inconclusive", "more")
    assert dqn.sentence.startswith("DQN solves sooner than Improved Noisy DQN (ratio of means")
    assert noisy.sentence.startswith(
        "NoisyNet DQN against Improved Noisy DQN: inconclusive on the time to solve"
    )
    assert ppo.sentence.startswith(
        "PPO (SB3) solves later than Improved Noisy DQN (it never solves in 5 seeds)"
    )
    assert "(Fisher p 0.00794, Holm 0.0238; more often)" in ppo.sentence


def test_solve_comparisons_with_three_seeds_cannot_be_significant():
    # 3 + 3 seeds: C(6, 3) = 20 relabellings, the smallest two-sided p is 2/20 = 0.1: even
    # wholly separated times are inconclusive
    agents = {
        "improved_noisy_dqn": solver("improved_noisy_dqn", [300, 400, 500]),
        "dqn": solver("dqn", [100, 150, 200]),
    }
    (dqn,) = solve_comparisons(agents, "improved_noisy_dqn", reps=200)
    assert dqn.rank.pvalue == pytest.approx(0.1) and dqn.speed == "inconclusive", dqn
    assert dqn.mean_ratio.low > 1, "the ratio alone would say sooner; the test does not"
    one = {**agents, "dqn": solver("dqn", [100])}
    (dqn,) = solve_comparisons(one, "improved_noisy_dqn", reps=200)
    assert dqn.speed == "too few seeds" and "too few seeds" in dqn.sentence


def test_sooner_needs_the_holm_adjusted_test():
    # 4 + 4 seeds wholly separated: p = 2 / C(8, 4) = 2/70 = 0.0286 < 0.05 for one comparison;
    # two such comparisons: Holm 2 * 0.0286 = 0.0571 >= 0.05 for both: inconclusive
    improved = solver("improved_noisy_dqn", [300, 400, 500, 600])
    fast = [100, 150, 200, 250]
    pair = {"improved_noisy_dqn": improved, "dqn": solver("dqn", fast)}
    (alone,) = solve_comparisons(pair, "improved_noisy_dqn", reps=200)
    assert alone.rank.pvalue == pytest.approx(2 / 70) and alone.speed == "sooner", alone
    two = solve_comparisons(
        {
            "improved_noisy_dqn": improved,
            "dqn": solver("dqn", fast),
            "double_dqn": solver("double_dqn", fast),
        },
        "improved_noisy_dqn",
        reps=200,
    )
    assert [c.rank_adjusted for c in two] == pytest.approx([4 / 70, 4 / 70]), "Holm over 2"
    assert [c.speed for c in two] == ["inconclusive", "inconclusive"], "adjusted p >= 0.05"


def test_sooner_needs_the_ratio_interval_too():
    # 10 + 10 seeds: the agent's 100..180 (9 seeds) and 4000; the reference's 200..290. Pairs
    # where the agent is sooner: 9 * 10 = 90, later: 10 (its 4000): statistic 80, and the
    # Mann-Whitney normal approximation puts the p near 0.0025 (U = 90 of 100, mean 50,
    # sd sqrt(10 * 10 * 21 / 12) = 13.2, z = 3.0): significant. But the ratio of means is
    # 245 / ((1260 + 4000) / 10) = 245 / 526 = 0.466: the interval does not carry "sooner"
    ref = solver("improved_noisy_dqn", list(range(200, 300, 10)), 5000)
    agents = {"improved_noisy_dqn": ref, "dqn": solver("dqn", [*range(100, 190, 10), 4000], 5000)}
    (c,) = solve_comparisons(agents, "improved_noisy_dqn", reps=500)
    assert c.rank.statistic == 80 and c.rank_adjusted < 0.05, c.rank
    assert c.mean_ratio.point == pytest.approx(245 / 526), c.mean_ratio
    assert c.speed == "inconclusive", f"a significant rank test alone is not 'sooner': {c}"
    steady = {**agents, "dqn": solver("dqn", list(range(100, 200, 10)), 5000)}  # no 4000
    (c,) = solve_comparisons(steady, "improved_noisy_dqn", reps=500)
    assert c.mean_ratio.low > 1 and c.speed == "sooner", f"without the slow seed: {c}"


def comparison(statistic, adjusted, ratio, n=10, n_reference=10, **fields):
    """A comparison holding only what its verdicts read."""
    return SolveComparison(
        **{
            "agent": "dqn", "reference": "improved_noisy_dqn", "n": n,
            "n_reference": n_reference, "failed": 0, "failed_reference": 0,
            "mean_ratio": ratio, "iqm_ratio": None, "sooner": None,
            "rank": RankTest(statistic, adjusted, True), "rank_adjusted": adjusted,
            "fisher": 1.0, "fisher_adjusted": 1.0, **fields,
        }
    )  # fmt: skip


@pytest.mark.parametrize(
    "statistic, low, high, speed",
    [
        # the rank test significant (Holm 0.003) each time: the verdict needs the ratio of
        # means' whole CI on the side the rank statistic says
        (80, 1.1, 1.6, "sooner"),  # agent sooner, CI above 1
        (80, 0.7, 1.6, "inconclusive"),  # agent sooner, point 1.15 above 1 but CI holds 1
        (-80, 0.6, 0.9, "later"),  # agent later, CI below 1
        (-80, 0.6, 1.2, "inconclusive"),  # agent later, point 0.9 below 1 but CI holds 1
        (-80, 1.2, 9.0, "inconclusive"),  # rank says later, ratio says sooner: they disagree
        (80, 0.1, 0.9, "inconclusive"),  # rank says sooner, ratio says later
    ],
)
def test_sooner_and_later_need_the_rank_test_and_the_whole_ratio_interval_to_agree(
    statistic, low, high, speed
):
    ratio = Interval((low + high) / 2, low, high, 10)
    c = comparison(statistic, 0.003, ratio)
    assert c.speed == speed, f"statistic {statistic}, ratio CI [{low}, {high}]: {c.speed}"


def test_failing_more_or_less_often_compares_rates_not_counts():
    # 6 of 20 seeds failed (30%) against 5 of 5 (100%): fewer failures, though more failed
    # seeds. Fisher: only the table with all 5 reference seeds failed is as unlikely,
    # C(11, 5) / C(25, 5) = 462 / 53130 = 0.0087 < 0.05
    p = fisher_failures(6, 20, 5, 5)
    assert p == pytest.approx(462 / 53130)
    fields = {"fisher": p, "fisher_adjusted": p}
    fewer = comparison(0, 1.0, None, 20, 5, failed=6, failed_reference=5, **fields)
    assert fewer.failures == "fewer", "a 30% failure rate against 100%"
    more = comparison(0, 1.0, None, 5, 20, failed=5, failed_reference=6, **fields)
    assert more.failures == "more", "100% against 30%, though 5 failed seeds against 6"


def test_two_seeds_each_are_judged_not_too_few():
    # MIN_SEEDS is 2: 2 + 2 wholly separated seeds have p = 2 / C(4, 2) = 1/3: inconclusive,
    # which is a verdict; 1 seed is too few to give one
    two = comparison(4, 1 / 3, Interval(2.0, 1.5, 2.5, 2), n=2, n_reference=2)
    assert (two.speed, two.failures) == ("inconclusive", "inconclusive")
    one = comparison(2, 1.0, Interval(2.0, 1.5, 2.5, 1), n=1, n_reference=2)
    assert (one.speed, one.failures) == ("too few seeds", "too few seeds")


def test_the_solve_sentence_names_the_faster_agent():
    agents = {
        "improved_noisy_dqn": solver("improved_noisy_dqn", [300, 400, 500, 600, 700]),
        "dqn": solver("dqn", [100, 150, 200, 250, 290]),
    }
    (c,) = solve_comparisons(agents, "improved_noisy_dqn", reps=500)
    assert c.sentence.startswith("DQN solves sooner than Improved Noisy DQN"), c.sentence
