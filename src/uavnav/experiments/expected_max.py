"""The expected best score of k trials (Dodge et al. 2019, *Show Your Work*), and the stopping
rule of a study built on it.

From n finished trials' scores, the expected maximum of k of them drawn without replacement
is the sum over the sorted scores v_(1) <= ... <= v_(n) of v_(i) times the chance that the
i-th is the largest of the k drawn, C(i-1, k-1) / C(n, k). At k = n it is the best score; at
k = 1 the mean. A search has stopped gaining when the expected best of its n trials is less
than ``min_gain`` above that of n // 2 (its last doubling), and its best trial has learnt
something: a search whose every trial scores below :data:`LEARNT` gains nothing because it has
found nothing yet, and goes on to its trial count.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import comb

#: the best score below which a search has found nothing, and is not stopped for not gaining
#: (a success area of 0.05: every held-out map solved over the last twentieth of the budget)
LEARNT = 0.05


def expected_max(scores: Sequence[float], k: int) -> float:
    """The expected maximum of ``k`` of ``scores`` drawn without replacement."""
    n = len(scores)
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, {n}], got {k}")
    ordered = sorted(scores)
    total = comb(n, k)
    return sum(v * comb(i, k - 1) for i, v in enumerate(ordered) if i >= k - 1) / total


def expected_max_curve(scores: Sequence[float]) -> list[float]:
    """:func:`expected_max` for k = 1 .. n."""
    return [expected_max(scores, k) for k in range(1, len(scores) + 1)]


@dataclass(frozen=True)
class StopDecision:
    """Whether a search of ``n`` finished trials stops, and which rule says so."""

    stop: bool
    rule: str | None
    """``"gain"`` (the expected best gained less than the minimum over the last doubling),
    ``"max-trials"``, or None while the search goes on."""
    n: int
    gain: float | None
    """The expected best of n trials less that of n // 2 (None before ``min_trials``)."""

    def to_dict(self) -> dict[str, object]:
        return {"rule": self.rule, "trials": self.n, "gain": self.gain}


def stop_decision(
    scores: Sequence[float],
    *,
    max_trials: int,
    min_gain: float,
    min_trials: int,
    learnt: float | None = None,
) -> StopDecision:
    """The stopping rule over the finished trials' ``scores``: stop at ``max_trials``, or once
    at least ``min_trials`` have finished, the best scores at least ``learnt`` (default
    :data:`LEARNT`) and the expected best gained less than ``min_gain`` over the last doubling
    of trials (``min_gain`` 0: never on gain)."""
    learnt = LEARNT if learnt is None else learnt
    n = len(scores)
    gain = None
    if n >= max(2, min_trials):
        gain = expected_max(scores, n) - expected_max(scores, n // 2)
    if n >= max_trials:
        return StopDecision(True, "max-trials", n, gain)
    if gain is not None and min_gain > 0 and gain < min_gain and max(scores) >= learnt:
        return StopDecision(True, "gain", n, gain)
    return StopDecision(False, None, n, gain)


__all__ = ["LEARNT", "StopDecision", "expected_max", "expected_max_curve", "stop_decision"]
