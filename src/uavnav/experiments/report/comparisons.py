"""Agents compared with a reference agent on the time to solve: episodes to the first greedy
held-out evaluation at >= SOLVED_AT success, a seed that never gets there censored at
``episodes + 1``.

Per comparison (an agent against the reference):

- ratio of means and ratio of IQMs, reference over agent (above 1: the agent solves sooner),
  each with a 95% percentile-bootstrap CI, the seeds of each side resampled independently;
  with censored seeds in the data a ratio counts them at ``episodes + 1``, so it is a bound
  rather than an estimate;
- the probability that a seed of the agent solves sooner than one of the reference (rliable's
  probability of improvement, a pair of unknown order, e.g. two unsolved seeds, counting 1/2),
  with its bootstrap CI;
- Gehan's generalised Wilcoxon test (a Mann-Whitney test for censored values: a censored seed
  is tied with every seed at or past its censoring point, and with every censored seed), by
  permutation, two-sided;
- Fisher's exact test on the failed (never solved) seeds, two-sided.

Holm's adjustment is applied across the comparisons of a report, separately to the rank tests
and to the Fisher tests (two families: when and whether). An agent is called *sooner* or
*later* only when the Holm-adjusted rank test is below 0.05 and the ratio-of-means CI lies wholly
on the same side of 1; to *fail more or less often* only when the adjusted Fisher test is below
0.05; anything else is inconclusive, and fewer than 2 seeds on either side is too few to say.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from uavnav.experiments import stats
from uavnav.experiments.report.load import label
from uavnav.experiments.report.metrics import CONFIDENCE, AgentStats, _fmt
from uavnav.experiments.stats import Interval, RankTest

SIGNIFICANCE = 0.05
"""Family-wise level of the Holm-adjusted tests."""
MIN_SEEDS = 2

SOONER, LATER, INCONCLUSIVE, TOO_FEW = "sooner", "later", "inconclusive", "too few seeds"


@dataclass(frozen=True)
class SolveComparison:
    agent: str
    reference: str
    n: int
    n_reference: int
    failed: int
    """Seeds of the agent that never solve."""
    failed_reference: int
    mean_ratio: Interval | None
    """mean(reference) / mean(agent) [95% CI]: above 1, the agent solves sooner."""
    iqm_ratio: Interval | None
    sooner: Interval | None
    """P(an agent's seed solves sooner than a reference seed) [95% CI]."""
    rank: RankTest | None
    rank_adjusted: float
    fisher: float
    fisher_adjusted: float

    @property
    def speed(self) -> str:
        """sooner, later, inconclusive or too few seeds (the rule of the module docstring)."""
        if min(self.n, self.n_reference) < MIN_SEEDS:
            return TOO_FEW
        r, ratio = self.rank, self.mean_ratio
        if r is None or ratio is None or not self.rank_adjusted < SIGNIFICANCE:
            return INCONCLUSIVE
        if r.statistic > 0 and ratio.low > 1:
            return SOONER
        if r.statistic < 0 and ratio.high < 1:
            return LATER
        return INCONCLUSIVE

    @property
    def failures(self) -> str:
        """more, fewer, inconclusive or too few seeds."""
        if min(self.n, self.n_reference) < MIN_SEEDS:
            return TOO_FEW
        if not self.fisher_adjusted < SIGNIFICANCE:
            return INCONCLUSIVE
        rate, ref = self.failed / self.n, self.failed_reference / self.n_reference
        return "more" if rate > ref else "fewer"

    @property
    def sentence(self) -> str:
        """The comparison in words, saying only what the adjusted tests and intervals carry."""
        a, ref = label(self.agent), label(self.reference)
        numbers = (
            f"ratio of means {_fmt(self.mean_ratio, 2)}, P(sooner) {_fmt(self.sooner, 2)}, "
            f"Gehan p {p_text(self.rank.pvalue if self.rank else None)} "
            f"(Holm {p_text(self.rank_adjusted)})"
        )
        speed = {
            SOONER: f"{a} solves sooner than {ref}",
            LATER: f"{a} solves later than {ref}"
            + (f" (it never solves in {self.n} seeds)" if self.failed == self.n else ""),
            INCONCLUSIVE: f"{a} against {ref}: inconclusive on the time to solve",
            TOO_FEW: f"{a} against {ref}: too few seeds to compare",
        }[self.speed]
        fails = (
            f"fails on {self.failed} of {self.n} seeds against {self.failed_reference} of "
            f"{self.n_reference} (Fisher p {p_text(self.fisher)}, "
            f"Holm {p_text(self.fisher_adjusted)}"
        )
        fails += {
            "more": "; more often)",
            "fewer": "; less often)",
            INCONCLUSIVE: "; no detectable difference)",
            TOO_FEW: ")",
        }[self.failures]
        return f"{speed} ({numbers}); {fails}"


def p_text(p: float | None) -> str:
    """A p-value as report text ("n/a": none)."""
    return "n/a" if p is None or not np.isfinite(p) else f"{p:.3g}"


def solve_times(s: AgentStats) -> tuple[np.ndarray, np.ndarray]:
    """An agent's episodes to solve per finished seed, and which of them are censored."""
    return (
        np.array([r.solve_episodes for r in s.runs], dtype=np.float64),
        np.array([r.solve_episode is None for r in s.runs], dtype=bool),
    )


def solve_comparisons(
    agents: Mapping[str, AgentStats], reference: str, reps: int = 2000
) -> list[SolveComparison]:
    """Every other agent with finished runs against ``reference``, Holm-adjusted together."""
    if reference not in agents or not agents[reference].runs:
        return []
    y, yc = solve_times(agents[reference])
    rows = []
    for name, s in agents.items():
        if name == reference or not s.runs:
            continue
        x, xc = solve_times(s)
        enough = min(len(x), len(y)) >= MIN_SEEDS
        rows.append(
            dict(
                agent=name,
                reference=reference,
                n=len(x),
                n_reference=len(y),
                failed=int(xc.sum()),
                failed_reference=int(yc.sum()),
                mean_ratio=stats.ratio_interval(x, y, "mean", CONFIDENCE, reps),
                iqm_ratio=stats.ratio_interval(x, y, "iqm", CONFIDENCE, reps),
                sooner=stats.probability_sooner_interval(x, xc, y, yc, CONFIDENCE, reps),
                rank=stats.gehan_test(x, xc, y, yc) if enough else None,
                fisher=stats.fisher_failures(int(xc.sum()), len(x), int(yc.sum()), len(y)),
            )
        )
    ranks = stats.holm([r["rank"].pvalue if r["rank"] else np.nan for r in rows])
    fishers = stats.holm([r["fisher"] for r in rows])
    return [
        SolveComparison(**r, rank_adjusted=float(a), fisher_adjusted=float(f))
        for r, a, f in zip(rows, ranks, fishers, strict=True)
    ]
