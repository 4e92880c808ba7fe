"""Run groups compared with a reference group (an ablation) or ranked (a sweep).

Three numbers per seed, those of :class:`uavnav.experiments.report.metrics.RunStats`: episodes
to the bound (fewer is better; a seed that never gets there counts as ``episodes + 1``, so a
mean that includes one is a lower bound), final return and held-out greedy success (more is
better). Per group: the mean over its seeds with a 95% percentile-bootstrap CI
(:func:`~uavnav.experiments.stats.mean_interval`). Per variant: its difference from the
reference group (variant minus reference) with a bootstrap CI of the difference, the seeds of
each group resampled independently (:func:`~uavnav.experiments.stats.difference_interval`), at
the level that covers all ``m`` differences of the comparison at once with 95% (Bonferroni: each
at ``1 - 0.05 / m``, ``m`` = the variants x the 3 metrics), so that calling an effect on any of
them is a 5% risk in all, not 5% each. Every bootstrap is seeded: the same runs give the same
numbers.

Conclusion per variant, from the data (at least 2 finished seeds on each side, else "too few
seeds"): an effect on a metric is called only when the (adjusted) CI of the difference
excludes 0, and
is *worse* when it points the bad way for that metric (more episodes, less return, less
success), *better* otherwise. Then, for a variant that removes component X:

- "removing X hurts" (X helps): worse on some metric, better on none;
- "removing X helps" (X hurts): better on some metric, worse on none;
- "mixed": worse on some and better on others;
- "no measurable effect": every difference's CI contains 0.

A sweep without a reference is only ranked: by held-out success, then final return (means).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from uavnav.experiments import stats
from uavnav.experiments.stats import Interval

CONFIDENCE = 0.95
BOOTSTRAP_REPS = 2000
MIN_SEEDS = 2
"""Finished seeds each side needs before a difference is judged."""

HURTS, HELPS, MIXED, NO_EFFECT, TOO_FEW = (
    "hurts",
    "helps",
    "mixed",
    "no measurable effect",
    "too few seeds",
)


@dataclass(frozen=True)
class Metric:
    name: str
    """The attribute of a run's stats (RunStats)."""
    label: str
    better: int
    """+1: more is better; -1: less is better."""
    digits: int = 2
    percent: bool = False


COMPARED = (
    Metric("episodes_to_bound", "episodes to the bound", -1, digits=0),
    Metric("final_return", "final return", +1, digits=2),
    Metric("heldout_success", "held-out success", +1, percent=True),
)


@dataclass(frozen=True)
class MetricComparison:
    metric: Metric
    value: Interval | None
    """The group's mean over seeds [95% CI]; None: no value."""
    difference: Interval | None
    """Group minus reference [95% CI]; None for the reference itself, or without one."""
    effect: int
    """+1: better than the reference (CI excludes 0), -1: worse, 0: not measurable."""


@dataclass(frozen=True)
class GroupComparison:
    group: str
    n: int
    """Finished seeds."""
    reached: int
    """Seeds that reach the bound."""
    metrics: tuple[MetricComparison, ...]
    verdict: str | None
    """hurts, helps, mixed, no measurable effect or too few seeds; None for the reference
    group, or when there is no reference to compare with."""
    conclusion: str
    """The verdict in plain words, with the numbers it rests on."""
    confidence: float
    """The level at which all the differences are covered together."""
    level: float
    """The level of each difference's CI (:func:`family_level`)."""
    reps: int
    """Bootstrap resamples of each CI."""

    def metric(self, name: str) -> MetricComparison:
        return next(m for m in self.metrics if m.metric.name == name)


def family_level(confidence: float, variants: int) -> float:
    """The level of each difference's CI so that the ``variants`` x :data:`COMPARED` of them
    cover together with ``confidence`` (Bonferroni)."""
    return 1.0 - (1.0 - confidence) / max(1, variants * len(COMPARED))


def _values(runs: Sequence[Any], name: str) -> list[float]:
    return [float(getattr(r, name)) for r in runs]


def _effect(diff: Interval | None, better: int) -> int:
    if diff is None or diff.low <= 0.0 <= diff.high:
        return 0
    return better if diff.point > 0 else -better


def fmt(iv: Interval | None, metric: Metric, signed: bool = False) -> str:
    """``mean [low, high]`` in the metric's units."""
    if iv is None:
        return "n/a"
    sign = "+" if signed else ""
    if metric.percent:  # a difference of shares is in percentage points
        if signed:
            return f"{iv.point:+.0%}"[:-1] + f" pp [{100 * iv.low:+.0f}, {100 * iv.high:+.0f}]"
        return f"{iv.point:.0%} [{iv.low:.0%}, {iv.high:.0%}]"
    d = metric.digits
    return f"{iv.point:{sign},.{d}f} [{iv.low:{sign},.{d}f}, {iv.high:{sign},.{d}f}]"


def compare_groups(
    runs: Mapping[str, Sequence[Any]],
    reference: str | None = None,
    removes: Mapping[str, str | None] | None = None,
    confidence: float = CONFIDENCE,
    reps: int = BOOTSTRAP_REPS,
    seed: int = 0,
) -> list[GroupComparison]:
    """Every group's means and, given a ``reference`` with finished runs, each other group's
    differences from it and its conclusion. ``runs``: group -> its runs' stats (objects with
    the attributes of :data:`COMPARED` and ``bound_episode``), in the order to report."""
    removes = removes or {}
    ref_runs = list(runs.get(reference, ())) if reference is not None else []
    level = family_level(confidence, len(runs) - 1) if reference in runs else confidence
    out = []
    for group, group_runs in runs.items():
        group_runs = list(group_runs)
        compared = reference is not None and group != reference and bool(ref_runs)
        enough = min(len(group_runs), len(ref_runs)) >= MIN_SEEDS
        metrics = []
        for m in COMPARED:
            value = stats.mean_interval(_values(group_runs, m.name), confidence, reps, seed)
            diff = None
            if compared:
                diff = stats.difference_interval(
                    _values(group_runs, m.name), _values(ref_runs, m.name), level, reps, seed
                )
            effect = _effect(diff, m.better) if compared and enough else 0
            metrics.append(MetricComparison(m, value, diff, effect))
        verdict, conclusion = None, ""
        if reference is not None and group != reference:
            verdict, conclusion = _conclude(
                group,
                reference,
                removes.get(group),
                metrics,
                compared,
                enough,
                group_runs,
                ref_runs,
            )
        out.append(
            GroupComparison(
                group,
                len(group_runs),
                sum(getattr(r, "bound_episode", None) is not None for r in group_runs),
                tuple(metrics),
                verdict,
                conclusion,
                confidence,
                level,
                reps,
            )
        )
    return out


def _conclude(
    group: str,
    reference: str,
    removes: str | None,
    metrics: Sequence[MetricComparison],
    compared: bool,
    enough: bool,
    group_runs: Sequence[Any],
    ref_runs: Sequence[Any],
) -> tuple[str | None, str]:
    if not compared:
        return None, f"No finished run of the reference group `{reference}` to compare with."
    if not enough:
        return TOO_FEW, (
            f"Too few seeds to tell ({len(group_runs)} finished here, {len(ref_runs)} in "
            f"`{reference}`; at least {MIN_SEEDS} each)."
        )
    worse = [c for c in metrics if c.effect < 0]
    better = [c for c in metrics if c.effect > 0]

    def shown(items: Sequence[MetricComparison]) -> str:
        return "; ".join(
            f"{c.metric.label} {fmt(c.difference, c.metric, signed=True)}" for c in items
        )

    subject = f"Removing {removes}" if removes else f"`{group}` instead of `{reference}`"
    if worse and better:
        return MIXED, f"{subject}: mixed, worse in {shown(worse)}, better in {shown(better)}."
    if worse:
        tail = " (the component helps)" if removes else ""
        return HURTS, f"{subject} hurts: {shown(worse)}{tail}."
    if better:
        tail = " (the component hurts)" if removes else ""
        return HELPS, f"{subject} helps: {shown(better)}{tail}."
    return NO_EFFECT, f"{subject}: no measurable effect (the CI of every difference contains 0)."


def ranked(comparisons: Sequence[GroupComparison]) -> list[GroupComparison]:
    """Best first: by mean held-out success, then mean final return (no value: last)."""

    def key(c: GroupComparison) -> tuple[float, float, str]:
        def point(name: str) -> float:
            iv = c.metric(name).value
            return iv.point if iv is not None and math.isfinite(iv.point) else -math.inf

        return (-point("heldout_success"), -point("final_return"), c.group)

    return sorted(comparisons, key=key)
