"""Learning statistics from run folders (README.md, "Reproducing the paper"): per-run numbers read
from ``metrics.csv``, ``evaluations.csv`` and ``summary.json``; aggregates over seeds (the
interquartile mean with percentile-bootstrap CIs over seeds, from rliable; a bootstrap band for
learning curves); and two agents compared on a time to solve in which unsolved seeds are
censored (ratio intervals, probability of improvement, Gehan's rank test, Fisher's exact test
on failures, Holm's adjustment).

Every bootstrap here resamples seeds with replacement. rliable calls its bootstrap "stratified":
its strata are tasks, and each metric here is a single task, so within a metric it is an ordinary
percentile bootstrap over seeds; the reports call it that.

rliable and SciPy are imported inside the functions that use them: the command line loads this
module, and starts faster without them."""

from __future__ import annotations

import contextlib
import csv
import gzip
import json
import lzma
import math
import os
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def read_columns(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A CSV file of numbers as columns of floats (``{}`` if it has no rows); a name ending
    in ``.xz`` or ``.gz`` is read decompressed."""
    opener = {".xz": lzma.open, ".gz": gzip.open}.get(Path(path).suffix, open)
    with opener(path, "rt", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {key: np.array([float(r[key]) for r in rows]) for key in rows[0]}


def read_metrics(run: str | os.PathLike) -> dict[str, np.ndarray]:
    """metrics.csv as columns of floats; where it is absent, ``metrics.csv.xz`` or
    ``metrics.csv.gz`` (the committed results keep long runs' metrics compressed:
    docs/results/README.md)."""
    plain = Path(run) / "metrics.csv"
    names = ("metrics.csv", "metrics.csv.xz", "metrics.csv.gz")
    found = [plain.with_name(n) for n in names if plain.with_name(n).is_file()]
    return read_columns(found[0] if found else plain)


def read_evaluations(run: str | os.PathLike) -> dict[str, np.ndarray]:
    """evaluations.csv (the periodic greedy held-out evaluations) as columns of floats."""
    path = Path(run) / "evaluations.csv"
    return read_columns(path) if path.is_file() else {}


def read_summary(run: str | os.PathLike) -> dict | None:
    """summary.json of a finished run; None while the run is unfinished (no summary.json)."""
    path = Path(run) / "summary.json"
    return json.loads(path.read_text()) if path.is_file() else None


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    x = np.asarray(x, dtype=np.float64)
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


def episodes_to_bound(
    steps: np.ndarray, bound: float, window: int = 100, tolerance: float = 0.5
) -> int | None:
    """First episode (1-based) at which the ``window``-episode moving average of steps is at
    most ``bound + tolerance``, counting only full windows; None if never."""
    steps = np.asarray(steps, dtype=np.float64)
    if len(steps) < window:
        return None
    ma = moving_average(steps, window)[window - 1 :]
    hit = np.nonzero(ma <= bound + tolerance)[0]
    return int(hit[0]) + window if hit.size else None


# ------------------------------------------------------------------ windows of a run's curve
def curve_window(episodes: int, window: int = 100) -> int:
    """The moving-average window of a run of ``episodes`` episodes: ``window`` (100, the
    paper's), or ``episodes // 5`` for runs too short for it (at least 1)."""
    return max(1, min(window, episodes // 5))


def final_window(episodes: int, last: int = 500, short: int = 1500) -> int:
    """Episodes that make up a run's end: the last ``last`` (500), or the last third for runs
    shorter than ``short`` episodes (at least 1)."""
    return last if episodes >= short else max(1, episodes // 3)


def steps_to_goal(steps: np.ndarray, success: np.ndarray, max_steps: int) -> np.ndarray:
    """Steps per episode with every episode that does not reach the goal counted as
    ``max_steps``: a crash after 5 steps has not flown a 5-step path, and must not pull a
    moving average of steps below the shortest path."""
    return np.where(
        np.asarray(success, dtype=bool), np.asarray(steps, dtype=np.float64), float(max_steps)
    )


def near_limit_fraction(steps: np.ndarray, max_steps: int, margin: int = 2) -> float:
    """Share of episodes that last at least ``max_steps - margin`` steps ("near T_max")."""
    steps = np.asarray(steps, dtype=np.float64)
    return float(np.mean(steps >= max_steps - margin)) if steps.size else float("nan")


# ------------------------------------------------------------------ aggregates over seeds
@dataclass(frozen=True)
class Interval:
    """A point estimate over ``n`` seeds and its bootstrap confidence interval."""

    point: float
    low: float
    high: float
    n: int


def iqm_intervals(
    scores: np.ndarray, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> list[Interval | None]:
    """IQM and percentile-bootstrap CI over seeds (rliable's ``get_interval_estimates``) of
    every column of ``scores`` (``[seeds, metrics]``), each column its own task, so each
    column's seeds are resampled independently.

    NaN entries (a metric a seed does not have) are left out of their column; a column with no
    value gives None. The bootstrap generator is seeded: the same data give the same CIs.
    """
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim == 1:
        scores = scores[:, None]
    out: list[Interval | None] = [None] * scores.shape[1]
    complete = [j for j in range(scores.shape[1]) if np.isfinite(scores[:, j]).all()]
    groups = [complete] if complete else []
    groups += [[j] for j in range(scores.shape[1]) if j not in complete]
    for cols in groups:
        block = scores[:, cols]
        if len(cols) == 1:
            block = block[np.isfinite(block[:, 0])]
        if block.shape[0] == 0:
            continue
        point, low, high = _rliable_iqm(block, confidence, reps, seed)
        for k, j in enumerate(cols):
            out[j] = Interval(float(point[k]), float(low[k]), float(high[k]), block.shape[0])
    return out


def iqm_interval(
    values: np.ndarray, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> Interval | None:
    """:func:`iqm_intervals` of one metric (``values``: one number per seed)."""
    return iqm_intervals(np.asarray(values, dtype=np.float64)[:, None], confidence, reps, seed)[0]


def _rliable_iqm(block: np.ndarray, confidence: float, reps: int, seed: int):
    from scipy import stats

    def per_column(s: np.ndarray) -> np.ndarray:
        # rliable's aggregate_iqm of each column, in one vectorised call (the bootstrap calls
        # this ``reps`` times): aggregate_iqm is exactly trim_mean(scores, 0.25)
        return stats.trim_mean(s, proportiontocut=0.25, axis=0)

    point, ci = _rliable_estimate(block, per_column, confidence, reps, seed)
    # percentile ends can fall a rounding error outside a degenerate (one-value) sample
    return point, np.minimum(ci[0], point), np.maximum(ci[1], point)


def _rliable_estimate(data, func, confidence: float, reps: int, seed: int):
    """rliable's ``get_interval_estimates`` (percentile method) of ``func`` on ``data``: one
    ``[runs, tasks]`` array (runs resampled within each task), or a list of them (each
    resampled independently); returns (point, [low, high])."""
    from rliable import library

    with _global_seed(seed):
        point, ci = library.get_interval_estimates(
            {"x": data},
            func,
            reps=reps,
            confidence_interval_size=confidence,
            random_state=np.random.RandomState(seed),  # noqa: NPY002
        )
    return np.asarray(point["x"], dtype=np.float64), np.asarray(ci["x"], dtype=np.float64)


@contextlib.contextmanager
def _global_seed(seed: int) -> Iterator[None]:
    """numpy's global generator seeded inside, put back as it was afterwards: rliable's
    bootstraps draw their resamples from it (``random_state`` seeds only arch's own draws)."""
    saved = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            # arch deprecates the RandomState that rliable hands it; the numbers are unaffected
            warnings.simplefilter("ignore", FutureWarning)
            yield
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def _percentiles(samples: np.ndarray, confidence: float, axis=None):
    """The ends of the central ``confidence`` interval of ``samples`` (percentile method)."""
    tail = 100 * (1 - confidence) / 2
    return np.percentile(samples, [tail, 100 - tail], axis=axis)


def bootstrap_band(
    curves: np.ndarray, confidence: float = 0.95, reps: int = 1000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds of ``curves`` (``[seeds, episodes]``) and the percentile-bootstrap
    ``confidence`` band of that mean, seeds resampled with replacement (the same resample
    for every episode, so the band is that of a whole curve's seeds)."""
    curves = np.asarray(curves, dtype=np.float64)
    n = curves.shape[0]
    mean = curves.mean(axis=0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    means = _bootstrap_means(curves, reps, np.random.default_rng(seed))  # [reps, episodes]
    low, high = _percentiles(means, confidence, axis=0)
    return mean, low, high


# ------------------------------------------------------------------ comparing two groups
def _finite(values) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    return values[np.isfinite(values)]


def _bootstrap_means(values: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` means of resamples (with replacement) of ``values`` (of its rows, if 2-D)."""
    n = len(values)
    weights = rng.multinomial(n, np.full(n, 1.0 / n), size=reps) / n  # [reps, n]
    return weights @ values


def mean_interval(
    values, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> Interval | None:
    """The mean over seeds and its percentile-bootstrap CI (seeds resampled with replacement,
    seeded generator). NaN values are left out; None if none is left."""
    x = _finite(values)
    if x.size == 0:
        return None
    low, high = _percentiles(_bootstrap_means(x, reps, np.random.default_rng(seed)), confidence)
    point = float(x.mean())
    return Interval(point, min(float(low), point), max(float(high), point), int(x.size))


def difference_interval(
    a, b, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> Interval | None:
    """mean(a) - mean(b) and its percentile-bootstrap CI: the seeds of ``a`` and of ``b``
    resampled independently (two groups of runs share nothing), seeded. ``n`` is the smaller
    of the two sample sizes; None if either has no finite value."""
    x, y = _finite(a), _finite(b)
    if x.size == 0 or y.size == 0:
        return None
    rng = np.random.default_rng(seed)
    diffs = _bootstrap_means(x, reps, rng) - _bootstrap_means(y, reps, rng)
    low, high = _percentiles(diffs, confidence)
    point = float(x.mean() - y.mean())
    return Interval(
        point, min(float(low), point), max(float(high), point), int(min(x.size, y.size))
    )


# ------------------------------------------------------------------ censored times to solve
def censored_order(x, x_censored, y, y_censored) -> np.ndarray:
    """``[len(x), len(y)]`` of +1 where ``x[i]`` is surely below ``y[j]``, -1 where surely
    above, 0 where the order is unknown (Gehan's pair scores).

    A censored value ``c`` (a run that had not solved by ``c``) is above every observed value
    below ``c`` and tied with every value at or above ``c`` and with every censored value: its
    true time is somewhere past ``c``."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    xc, yc = np.asarray(x_censored, dtype=bool), np.asarray(y_censored, dtype=bool)
    xi, yj = x[:, None], y[None, :]
    below = ~xc[:, None] & (xi < yj)  # x observed, and before y's time (observed or censored)
    above = ~yc[None, :] & (yj < xi)
    return below.astype(np.int64) - above.astype(np.int64)


def _gehan_scores(values: np.ndarray, censored: np.ndarray) -> np.ndarray:
    """Mantel's score of each value of a pooled sample: how many others it is surely below,
    minus how many it is surely above. Gehan's statistic is the sum over one group's scores."""
    return censored_order(values, censored, values, censored).sum(axis=1)


@dataclass(frozen=True)
class RankTest:
    """Gehan's generalised Wilcoxon test of two groups of censored times."""

    statistic: int
    """Pairs where x is surely sooner minus pairs where y is surely sooner."""
    pvalue: float
    """Two-sided permutation p-value."""
    exact: bool
    """Every relabelling of the pooled seeds enumerated (else a seeded Monte-Carlo sample)."""


PERMUTATIONS = 200_000
"""Relabellings a permutation test enumerates (exact up to C(N, n) of this many; 10 + 10
seeds is 184,756), or samples beyond that."""


def gehan_test(
    x, x_censored, y, y_censored, resamples: int = PERMUTATIONS, seed: int = 0
) -> RankTest:
    """Gehan's generalised Wilcoxon (Mann-Whitney) test for censored times: two-sided, by
    permutation of the pooled seeds' Mantel scores (scipy's ``permutation_test``).

    With every censored value at one point past every observed value (unsolved runs of one
    length, censored at ``episodes + 1``) it is the Mann-Whitney test with the censored seeds
    tied at the end; it also stays right when runs differ in length. A permutation p-value
    rather than the normal approximation: with 3 to 20 seeds per agent the approximation is
    poor, and the exact distribution is cheap."""
    from scipy import stats

    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    xc, yc = np.asarray(x_censored, dtype=bool), np.asarray(y_censored, dtype=bool)
    statistic = int(censored_order(x, xc, y, yc).sum())
    scores = _gehan_scores(np.concatenate([x, y]), np.concatenate([xc, yc])).astype(np.float64)
    if not scores.any():  # every pair tied: no evidence either way
        return RankTest(statistic, 1.0, True)
    hx, hy = scores[: len(x)], scores[len(x) :]
    # the statistic of a relabelling is the sum of x's scores (Mantel 1967): a seed surely
    # below others (sooner) scores positive, so this sum is Gehan's statistic
    result = stats.permutation_test(
        (hx, hy),
        lambda a, b, axis: np.sum(a, axis=axis),
        permutation_type="independent",
        vectorized=True,
        n_resamples=resamples,
        alternative="two-sided",
        rng=np.random.default_rng(seed),
    )
    exact = math.comb(len(x) + len(y), len(x)) <= resamples
    return RankTest(statistic, float(min(result.pvalue, 1.0)), exact)


def probability_sooner(x, x_censored, y, y_censored) -> float:
    """P(a seed of x solves sooner than a seed of y), a pair of unknown order counting 1/2:
    rliable's probability of improvement with censored pairs tied (on uncensored data it is
    ``rliable.metrics.probability_of_improvement(-x, -y)``)."""
    order = censored_order(x, x_censored, y, y_censored)
    return 0.5 + float(order.mean()) / 2


def probability_sooner_interval(
    x, x_censored, y, y_censored, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> Interval:
    """:func:`probability_sooner` and its percentile-bootstrap CI, the seeds of x and of y
    resampled independently (rliable's ``StratifiedIndependentBootstrap``)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    xs = np.stack([x, np.asarray(x_censored, dtype=np.float64)], axis=1)  # [seeds, 2]
    ys = np.stack([y, np.asarray(y_censored, dtype=np.float64)], axis=1)

    def func(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([probability_sooner(a[:, 0], a[:, 1] > 0, b[:, 0], b[:, 1] > 0)])

    return _interval(func, [xs, ys], confidence, reps, seed, min(len(x), len(y)))


def ratio_interval(
    x, y, statistic: str = "mean", confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> Interval | None:
    """``stat(y) / stat(x)`` (how many times sooner x solves than y when the values are times)
    and its percentile-bootstrap CI, the seeds of x and of y resampled independently (rliable's
    ``StratifiedIndependentBootstrap``). ``statistic``: ``mean`` or ``iqm``. None if either
    group is empty or ``stat(x)`` is not positive."""
    x, y = _finite(x), _finite(y)
    if statistic not in ("mean", "iqm"):
        raise ValueError(f"statistic: expected 'mean' or 'iqm', got {statistic!r}")
    if x.size == 0 or y.size == 0:
        return None

    def stat(v: np.ndarray) -> float:
        return float(np.mean(v)) if statistic == "mean" else _trimmed_mean(v)

    if stat(x) <= 0:
        return None

    def func(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        low = stat(a)
        return np.array([stat(b) / low if low > 0 else np.inf])

    return _interval(func, [x[:, None], y[:, None]], confidence, reps, seed, min(x.size, y.size))


def _trimmed_mean(v: np.ndarray) -> float:
    """rliable's IQM of one sample (``scipy.stats.trim_mean(v, 0.25)``: ``int(n / 4)`` values
    cut from each end), without SciPy's per-call overhead inside a bootstrap loop."""
    v = np.sort(np.ravel(v))
    k = int(0.25 * v.size)
    return float(v[k : v.size - k].mean())


def _interval(func, data, confidence: float, reps: int, seed: int, n: int) -> Interval:
    point, ci = _rliable_estimate(data, func, confidence, reps, seed)
    p = float(point[0])
    return Interval(p, min(float(ci[0][0]), p), max(float(ci[1][0]), p), n)


def fisher_failures(failed_x: int, n_x: int, failed_y: int, n_y: int) -> float:
    """Two-sided p-value of Fisher's exact test that x and y fail at the same rate (SciPy)."""
    from scipy import stats

    table = [[failed_x, n_x - failed_x], [failed_y, n_y - failed_y]]
    return float(stats.fisher_exact(table, alternative="two-sided").pvalue)


def holm(pvalues) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values (the family-wise error rate is
    at most the level), in the order given: the k-th smallest times (m - k + 1), made
    non-decreasing in that order, capped at 1. NaN entries are left out of the family."""
    p = np.asarray(pvalues, dtype=np.float64)
    out = np.full(p.shape, np.nan)
    keep = np.flatnonzero(np.isfinite(p))
    m = keep.size
    if m == 0:
        return out
    order = keep[np.argsort(p[keep], kind="stable")]
    scaled = p[order] * (m - np.arange(m))
    out[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return out


def collapsed(success_rates, solved_at: float = 0.95, below: float = 0.5) -> bool:
    """Whether a run's held-out success, after first reaching ``solved_at``, later falls
    below ``below`` (it solved and then collapsed)."""
    rates = np.asarray(success_rates, dtype=np.float64)
    hit = np.flatnonzero(rates >= solved_at)
    return bool(hit.size and (rates[hit[0] + 1 :] < below).any())


def performance_profile(
    times: dict[str, np.ndarray],
    thresholds: np.ndarray,
    confidence: float = 0.95,
    reps: int = 2000,
    seed: int = 0,
    censored: Mapping[str, np.ndarray] | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per group: the share of its seeds solved by each threshold (``time <= t``), with
    rliable's percentile-bootstrap band over seeds (``create_performance_profile`` with a custom
    profile). Group -> (share, low, high). A seed ``censored[group]`` marks never solved and
    counts at no threshold, however far the thresholds run (runs of different lengths)."""
    from rliable import library

    thresholds = np.asarray(thresholds, dtype=np.float64)

    def solved_by(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
        return np.array([np.mean(scores <= t) for t in taus])

    out = {}
    for k, (group, values) in enumerate(times.items()):
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if censored is not None and group in censored:
            values = np.where(np.asarray(censored[group], dtype=bool), np.inf, values)
        values = values[~np.isnan(values)]
        if values.size == 0:
            continue
        with _global_seed(seed + k):
            profile, band = library.create_performance_profile(
                {"x": values[:, None]},
                thresholds,
                custom_profile_func=solved_by,
                reps=reps,
                confidence_interval_size=confidence,
            )
        share = np.asarray(profile["x"], dtype=np.float64)
        low = np.minimum(band["x"][0], share)
        high = np.maximum(band["x"][1], share)
        out[group] = (share, low, high)
    return out
