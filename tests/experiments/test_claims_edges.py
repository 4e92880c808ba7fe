"""The claims' verdicts at the edges of their rules: CIs that touch, a share whose CI ends at
exactly 50%, a difference range that ends at exactly the tolerance; and what claim 3's reason
says about a single rank test."""

from uavnav.experiments.report.claims import (
    _similar,
    claim_highest_reward,
    claim_near_limit,
    claim_noisy_later,
)
from uavnav.experiments.report.metrics import AgentStats, RunStats
from uavnav.experiments.stats import Interval

NAN = float("nan")


def run(seed, bound_episode):
    return RunStats(seed, 5000, 100, 500, *[NAN] * 5, bound_episode, *[NAN] * 6)


def agent(name, bounds, ret, var, near, n=5):
    """``ret``, ``var``, ``near``: (point, low, high) of the final return, its variance and the
    share of episodes near the step limit."""
    reached = [b for b in bounds if b is not None]
    return AgentStats(
        name,
        n=n,
        episodes=5000,
        reached=len(reached),
        runs=tuple(run(i, b) for i, b in enumerate(bounds)),
        episodes_to_bound=Interval(1000.0, 900.0, 1100.0, n),
        final_return=Interval(*ret, n),
        return_variance=Interval(*var, n),
        near_limit=Interval(*near, n),
    )


def paper(**changes):
    spread = (-50, -25, 0, 25, 50)
    agents = {
        "dqn": agent("dqn", [None] * 5, (20, 19, 21), (40, 39, 41), (0.8, 0.75, 0.85)),
        "double_dqn": agent(
            "double_dqn", [None] * 5, (22, 21, 23), (35, 34, 36), (0.7, 0.65, 0.75)
        ),
        "noisy_dqn": agent(
            "noisy_dqn", [2500 + d for d in spread], (57, 56, 58), (15, 14, 16), (0.2, 0.15, 0.25)
        ),
        "improved_noisy_dqn": agent(
            "improved_noisy_dqn",
            [900 + d for d in spread],
            (60, 59, 61),
            (5, 4, 6),
            (0.2, 0.15, 0.25),
        ),
    }
    agents.update(changes)
    return agents


def test_touching_cis_overlap():
    # Improved's final return [59, 61] against NoisyNet's [61, 63]: they share 61, so neither
    # lies wholly above the other: not the contradiction a higher NoisyNet would be
    touching = agent("noisy_dqn", [None] * 5, (62, 61, 63), (15, 14, 16), (0.2, 0.15, 0.25))
    v = claim_highest_reward(paper(noisy_dqn=touching))
    assert v.label == "inconclusive (CIs overlap)", v
    # the same the other way: DQN's variance [6, 8] touches Improved's [4, 6]
    close = agent("dqn", [None] * 5, (20, 19, 21), (7, 6, 8), (0.8, 0.75, 0.85))
    assert claim_highest_reward(paper(dqn=close)).label == "inconclusive (CIs overlap)"


def test_a_share_whose_ci_ends_at_half_is_not_most_episodes():
    # DQN near the step limit in 45% [40%, 50%] of episodes: at most half, so not "most"
    half = agent("dqn", [None] * 5, (20, 19, 21), (40, 39, 41), (0.45, 0.4, 0.5))
    v = claim_near_limit(paper(dqn=half), 40)
    assert v.verdict == "not reproduced" and "not most episodes" in v.reason, v


def test_a_difference_range_ending_at_the_tolerance_is_similar():
    # NoisyNet 55 [54, 56] vs Improved 60 [59, 61]: the CIs allow differences [54 - 61, 56 - 59]
    # = [-7, -3], within +-7 (10% of 70) including its end
    check = _similar(
        Interval(55.0, 54.0, 56.0, 5), Interval(60.0, 59.0, 61.0, 5), 7.0, "the optimum"
    )
    assert check.status == "holds", check.note
    mirror = _similar(
        Interval(60.0, 59.0, 61.0, 5), Interval(55.0, 54.0, 56.0, 5), 7.0, "the optimum"
    )
    assert mirror.status == "holds", mirror.note


def test_claim_3_shows_its_one_rank_test_without_holm():
    # NoisyNet 2450..2550 later than Improved 850..950 in all 25 pairs: p = 2 / C(10, 5); one
    # test, so no Holm adjustment to show
    v = claim_noisy_later(paper(), 70.0)
    assert v.verdict == "reproduced" and "Gehan p = 0.00794: NoisyNet DQN later" in v.reason, v
    assert "Holm" not in v.reason
