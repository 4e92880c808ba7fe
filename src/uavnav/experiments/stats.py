"""Learning statistics from run folders (README.md, "Reproducing the paper"): per-run numbers read
from ``metrics.csv``,
``evaluations.csv`` and ``summary.json``, and aggregates over seeds (the interquartile mean with
rliable's stratified bootstrap CIs; a percentile-bootstrap band for learning curves)."""

from __future__ import annotations

import csv
import gzip
import json
import lzma
import os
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

    def overlaps(self, other: Interval) -> bool:
        return self.low <= other.high and other.low <= self.high


def iqm(values: np.ndarray) -> float:
    """Interquartile mean (rliable's ``aggregate_iqm``: the mean of the middle 50%, the
    trimmed fraction rounded down, so 2 or 3 values give the plain mean)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(values, dtype=np.float64)))


def iqm_intervals(
    scores: np.ndarray, confidence: float = 0.95, reps: int = 2000, seed: int = 0
) -> list[Interval | None]:
    """IQM and stratified-bootstrap CI (rliable, percentile method) of every column of
    ``scores`` (``[seeds, metrics]``), each column its own task resampled over its seeds.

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
    import warnings

    from rliable import library
    from scipy import stats

    def per_column(s: np.ndarray) -> np.ndarray:
        # rliable's aggregate_iqm of each column, in one vectorised call (the bootstrap calls
        # this ``reps`` times): aggregate_iqm is exactly trim_mean(scores, 0.25)
        return stats.trim_mean(s, proportiontocut=0.25, axis=0)

    # rliable's StratifiedBootstrap draws its resamples from numpy's global generator (its
    # update_indices calls np.random.choice; random_state seeds only arch's own draws), so the
    # global generator is seeded here, and put back as it was afterwards
    saved = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            # arch deprecates the RandomState that rliable hands it; the numbers are unaffected
            warnings.simplefilter("ignore", FutureWarning)
            point, ci = library.get_interval_estimates(
                {"x": block},
                per_column,
                reps=reps,
                confidence_interval_size=confidence,
                random_state=np.random.RandomState(seed),  # noqa: NPY002
            )
    finally:
        np.random.set_state(saved)  # noqa: NPY002
    # percentile ends can fall a rounding error outside a degenerate (one-value) sample
    low = np.minimum(ci["x"][0], point["x"])
    high = np.maximum(ci["x"][1], point["x"])
    return point["x"], low, high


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
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(n, np.full(n, 1.0 / n), size=reps) / n  # [reps, seeds]
    means = weights @ curves
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(means, [tail, 100 - tail], axis=0)
    return mean, low, high


# ------------------------------------------------------------------ comparing two groups
def _finite(values) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    return values[np.isfinite(values)]


def _bootstrap_means(values: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` means of resamples (with replacement) of ``values``."""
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
    rng = np.random.default_rng(seed)
    means = _bootstrap_means(x, reps, rng)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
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
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(diffs, [tail, 100 - tail])
    point = float(x.mean() - y.mean())
    return Interval(
        point, min(float(low), point), max(float(high), point), int(min(x.size, y.size))
    )
