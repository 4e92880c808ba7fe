"""The statistics of the reports against cases computed by hand, each with a second case where
the answer flips."""

import math

import numpy as np
import pytest

from uavnav.experiments import stats as S

C = 61.0  # a run of 60 episodes that never solves: censored at episodes + 1


# ---------------------------------------------------------------- bootstrap widths
def test_bootstrap_band_has_the_width_of_the_normal_approximation():
    # 100 seeds alternating 0/1: mean 0.5, plug-in sd 0.5, standard error 0.5 / sqrt(100)
    # = 0.05; a 95% band is 2 * 1.96 * 0.05 = 0.196 wide, a 90% band 2 * 1.645 * 0.05 = 0.1645
    curves = np.tile([0.0, 1.0], 50)[:, None]
    _, low, high = S.bootstrap_band(curves, confidence=0.95)
    width = float(high[0] - low[0])
    assert abs(width - 0.196) <= 0.015, f"95% bootstrap band width {width:.3f}, expected ~0.196"
    _, low90, high90 = S.bootstrap_band(curves, confidence=0.90)
    width90 = float(high90[0] - low90[0])
    assert abs(width90 - 0.1645) <= 0.015, f"90% band width {width90:.3f}, expected ~0.1645"
    assert abs(width90 - 0.196) > 0.015, "a 90% band must not pass for a 95% one"


def test_mean_and_iqm_intervals_have_the_width_of_the_normal_approximation():
    # the same 100 seeds: a 95% CI of the mean is 0.196 wide. The IQM of 50 zeros and 50 ones
    # is the mean of the middle 50 values; its width is not the mean's, so only the mean is
    # pinned to the number
    values = np.tile([0.0, 1.0], 50)
    iv = S.mean_interval(values)
    assert abs((iv.high - iv.low) - 0.196) <= 0.015, f"95% CI of the mean {iv}"
    narrow = S.mean_interval(values, confidence=0.90)
    assert abs((narrow.high - narrow.low) - 0.1645) <= 0.015, f"90% CI of the mean {narrow}"


# ---------------------------------------------------------------- censored rank test
def test_gehan_test_on_a_small_censored_case():
    # x = 10, 20, 30 (solved); y = 40 (solved), 61, 61 (censored). Every x is surely below
    # every y: statistic 3 * 3 = 9. Mantel scores of the pooled six (surely below minus surely
    # above): 10 -> 5, 20 -> 3, 30 -> 1, 40 -> -1, 61c -> -4, 61c -> -4. Of the C(6, 3) = 20
    # ways to pick x's three seeds only {10, 20, 30} sums to 9 and only {40, 61c, 61c} to -9:
    # two-sided p = 2 / 20 = 0.1
    r = S.gehan_test([10, 20, 30], [0, 0, 0], [40, C, C], [0, 1, 1])
    assert r.statistic == 9 and r.exact, r
    assert r.pvalue == pytest.approx(0.1), f"two-sided exact p {r.pvalue}, expected 2/20"
    # the other way round: the statistic flips sign, the two-sided p is the same
    back = S.gehan_test([40, C, C], [0, 1, 1], [10, 20, 30], [0, 0, 0])
    assert back.statistic == -9 and back.pvalue == pytest.approx(0.1), back


def test_gehan_test_ties_a_censored_value_with_every_later_one():
    # x solved at 70 and 80 in runs of 100 episodes; y never solved in runs of 60 (censored at
    # 61). Read as plain numbers 61 < 70, so y would look sooner in all 4 pairs; censored, 61
    # only says "after 60", so every pair is of unknown order: statistic 0. Scores: 70 -> +1
    # (below 80), 80 -> -1, 61c -> 0, 61c -> 0; the relabelled sums of two are 0, 1, 1, -1,
    # -1, 0, so P(T >= 0) = P(T <= 0) = 4/6 and the two-sided p is 1
    r = S.gehan_test([70, 80], [0, 0], [C, C], [1, 1])
    assert r.statistic == 0 and r.pvalue == pytest.approx(1.0), f"censored ties: {r}"
    # the same numbers uncensored: y is sooner in every pair, statistic -4, p = 2/6
    plain = S.gehan_test([70, 80], [0, 0], [C, C], [0, 0])
    assert plain.statistic == -4 and plain.pvalue == pytest.approx(2 / 6), plain


def test_censored_order_of_each_pair():
    order = S.censored_order([10, C, 70], [0, 1, 0], [20, C], [0, 1])
    # 10 vs 20: below; 10 vs 61c: below; 61c vs 20: above; 61c vs 61c: unknown;
    # 70 vs 20: above; 70 vs 61c: unknown (61c is only "after 60")
    np.testing.assert_array_equal(order, [[1, 1], [-1, 0], [-1, 0]], err_msg="Gehan pair scores")


# ---------------------------------------------------------------- probability of improvement
def test_probability_sooner_counts_unknown_pairs_as_half():
    # x = 10, 20, 61c; y = 15, 61c, 61c. Pairs x sooner: 10 < all three (3), 20 < 61c twice
    # (2); unknown: 61c with 61c twice (1/2 each, 1); 6 of 9 = 2/3
    x, xc, y, yc = [10, 20, C], [0, 0, 1], [15, C, C], [0, 1, 1]
    assert S.probability_sooner(x, xc, y, yc) == pytest.approx(6 / 9), "P(x sooner)"
    assert S.probability_sooner(y, yc, x, xc) == pytest.approx(3 / 9), "P(y sooner) = 1 - 2/3"
    iv = S.probability_sooner_interval(x, xc, y, yc, reps=300)
    assert iv.low <= 6 / 9 <= iv.high and 0 <= iv.low and iv.high <= 1, iv


def test_probability_sooner_is_rliables_probability_of_improvement_without_censoring():
    from rliable import metrics

    x, y = np.array([3.0, 5.0, 9.0, 2.0]), np.array([4.0, 4.0, 8.0])
    # x sooner: 3 < 4, 4, 8 (3); 5 < 8 (1); 9 (0); 2 < all (3): 7 of 12
    ours = S.probability_sooner(x, np.zeros(4), y, np.zeros(3))
    assert ours == pytest.approx(7 / 12), "P(x sooner) by hand"
    theirs = metrics.probability_of_improvement(-x[:, None], -y[:, None])  # sooner = higher -t
    assert ours == pytest.approx(theirs), "rliable's probability of improvement on -times"


def test_probability_sooner_interval_of_separated_groups_is_one():
    iv = S.probability_sooner_interval([1, 2, 3], [0, 0, 0], [4, 5, 6], [0, 0, 0], reps=200)
    assert (iv.point, iv.low, iv.high) == (1.0, 1.0, 1.0), f"every resample has x sooner: {iv}"
    iv = S.probability_sooner_interval([4, 5, 6], [0, 0, 0], [1, 2, 3], [0, 0, 0], reps=200)
    assert (iv.point, iv.low, iv.high) == (0.0, 0.0, 0.0), f"every resample has x later: {iv}"


# ---------------------------------------------------------------- ratio intervals
def test_ratio_of_means_interval_by_enumeration():
    # x = 10, 20; y = 40, 40. Resampled means of x: 10 (1/4), 15 (1/2), 20 (1/4); y's is 40.
    # Ratio y/x: 4, 2.667, 2 with those weights; point 40 / 15 = 2.667. Each end holds 1/4 of
    # the resamples, more than the 2.5% a 95% CI cuts: the CI is [2, 4]
    iv = S.ratio_interval([10, 20], [40, 40], "mean")
    assert iv.point == pytest.approx(40 / 15) and (iv.low, iv.high) == (2.0, 4.0), iv
    back = S.ratio_interval([40, 40], [10, 20], "mean")  # flipped: 15/40 in [0.25, 0.5]
    assert back.point == pytest.approx(15 / 40) and (back.low, back.high) == (0.25, 0.5), back


def test_ratio_of_iqms_trims_what_the_ratio_of_means_does_not():
    # x = 10, 10, 10, 1000: IQM cuts int(4/4) = 1 value from each end: mean(10, 10) = 10; the
    # mean is 1030 / 4 = 257.5. y = 30 x 4. IQM ratio 30 / 10 = 3; ratio of means
    # 30 / 257.5 = 0.1165: x looks 3x sooner by IQM and 8.6x later by the mean
    x, y = [10, 10, 10, 1000], [30] * 4
    assert S.ratio_interval(x, y, "iqm", reps=200).point == pytest.approx(3.0), "IQM ratio"
    assert S.ratio_interval(x, y, "mean", reps=200).point == pytest.approx(30 / 257.5), "means"


def test_ratio_of_iqms_sorts_the_seeds_and_cuts_a_quarter_rounded_down():
    # x in seed order 100, 1, 10, 2, 4, 3: sorted 1, 2, 3, 4, 10, 100, int(6/4) = 1 cut from
    # each end: mean(2, 3, 4, 10) = 4.75; y = 19, 19: 19 / 4.75 = 4.0 (rounding 1.5 up to 2
    # cuts would give mean(3, 4) = 3.5; cutting the unsorted ends, mean(1, 10, 2, 4) = 4.25)
    iv = S.ratio_interval([100, 1, 10, 2, 4, 3], [19, 19], "iqm", reps=200)
    assert iv.point == pytest.approx(4.0), f"IQM ratio of six unsorted seeds: {iv}"
    # the same values in order give the same IQM: the seeds' order must not matter
    assert S.ratio_interval([1, 2, 3, 4, 10, 100], [19, 19], "iqm", reps=200).point == iv.point


# ---------------------------------------------------------------- Fisher and Holm
def test_fisher_on_failed_seeds():
    # 2 of 10 failed each: the observed table is the most likely one: p = 1
    assert S.fisher_failures(2, 10, 2, 10) == pytest.approx(1.0), "equal failure counts"
    # 0 of 5 vs 5 of 5: P(table) = C(5,0) C(5,5) / C(10,5) = 1/252, and the mirror table is as
    # extreme: p = 2/252
    assert S.fisher_failures(0, 5, 5, 5) == pytest.approx(2 / 252), "all against none"


def test_holm_adjustment():
    # sorted 0.01, 0.03, 0.04 times 3, 2, 1: 0.03, 0.06, 0.04 -> non-decreasing 0.03, 0.06,
    # 0.06; in the given order [0.01, 0.04, 0.03] -> [0.03, 0.06, 0.06]
    np.testing.assert_allclose(S.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06], err_msg="Holm")
    # only the first is below 0.05 after adjustment; unadjusted all three were
    assert (S.holm([0.01, 0.04, 0.03]) < 0.05).tolist() == [True, False, False]
    np.testing.assert_allclose(S.holm([0.5, 0.9]), [1.0, 1.0], err_msg="capped at 1")
    out = S.holm([0.02, math.nan])  # NaN left out of the family: m = 1
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1]), out


def test_holm_adjusted_p_values_are_capped_at_one_after_scaling():
    # 0.6 and 0.9: sorted times 2, 1: 1.2, 0.9 -> non-decreasing 1.2, 1.2 -> capped 1, 1
    np.testing.assert_allclose(S.holm([0.6, 0.9]), [1.0, 1.0], err_msg="a p-value above 1")
    # 0.4 and 0.9: 0.8, 0.9: below 1, left as they are
    np.testing.assert_allclose(S.holm([0.4, 0.9]), [0.8, 0.9], err_msg="no cap below 1")


# ---------------------------------------------------------------- collapse
def test_a_run_collapses_when_it_falls_below_half_after_solving():
    assert S.collapsed([0.2, 0.96, 0.7, 0.4]), "solved at 0.96, then 0.4 < 0.5"
    assert S.collapsed([0.3, 0.95, 0.49]), "0.95 counts as solved, 0.49 < 0.5"
    assert not S.collapsed([0.2, 0.96, 0.5, 0.6]), "0.5 is not below 0.5"
    assert not S.collapsed([0.4, 0.96, 0.97]), "a low rate before solving is no collapse"
    assert not S.collapsed([0.9, 0.3, 0.1]), "never solved"


def test_a_run_that_collapses_and_then_recovers_has_still_collapsed():
    # solved at 0.96 (the first evaluation), fell to 0.3 < 0.5, solved again at 0.97: the fall
    # after the first solve is a collapse, whatever comes after it
    assert S.collapsed([0.96, 0.3, 0.97]), "fell below 0.5 after first solving"
    assert not S.collapsed([0.96, 0.6, 0.97]), "0.6 after solving is a dip, not a collapse"


# ---------------------------------------------------------------- performance profiles
def test_performance_profile_is_the_share_of_seeds_solved_by_each_episode():
    # seeds solved at 10 and 20, two never (61): by 0: 0; by 10 (solved at 10 counts): 1/4;
    # by 15: 1/4; by 30: 2/4; by 60: 2/4
    taus = np.array([0, 10, 15, 30, 60])
    share, low, high = S.performance_profile({"a": np.array([10.0, 20.0, C, C])}, taus)["a"]
    np.testing.assert_allclose(share, [0, 0.25, 0.25, 0.5, 0.5], err_msg="share solved by episode")
    assert np.all(low <= share) and np.all(share <= high)
    assert high[0] == 0.0, "no seed has solved by episode 0, in any resample"


def test_a_censored_seed_counts_at_no_threshold_past_its_run():
    # runs of 60 episodes: solved at 10 and 20, two never (censored at 61); thresholds run to a
    # longer agent's 100: by 61 and 100 still 2/4 solved, not 4/4
    taus, never = np.array([0, 60, 61, 100]), np.array([False, False, True, True])
    times = {"a": np.array([10.0, 20.0, C, C])}
    share = S.performance_profile(times, taus, reps=200, censored={"a": never})["a"][0]
    np.testing.assert_allclose(share, [0, 0.5, 0.5, 0.5], err_msg="an unsolved seed counted")
