"""The paper's four claims (README.md, "Results") and their verdicts, from the agents'
statistics."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from uavnav.experiments import stats
from uavnav.experiments.report.load import DOUBLE, DQN, IMPROVED, NOISY, PAPER_AGENTS, label
from uavnav.experiments.report.metrics import NEAR_LIMIT_MARGIN, AgentStats, _bound_text, _fmt
from uavnav.experiments.stats import Interval

SIMILAR_RETURN = 0.10
"""'A similar level' (claim 3): final returns within this fraction of the oracle's optimal
return."""
SIGNIFICANCE = 0.05
"""Level of the rank tests on episodes to the bound (Holm-adjusted within a claim)."""
MIN_SEEDS = 2
"""Finished seeds every agent a claim names needs before the claim is judged."""

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE = "reproduced", "not reproduced", "inconclusive"


@dataclass(frozen=True)
class Check:
    status: str
    """holds, contradicted, unsure or missing."""
    note: str
    qualifier: str = ""


@dataclass(frozen=True)
class Verdict:
    number: int
    claim: str
    verdict: str
    """reproduced, not reproduced or inconclusive."""
    qualifier: str
    """Why it is inconclusive (agent not run, CIs overlap, fewer than 2 seeds); else ''."""
    reason: str
    evidence: str
    """The measured numbers the verdict is computed from."""

    @property
    def label(self) -> str:
        return f"{self.verdict} ({self.qualifier})" if self.qualifier else self.verdict


def _combine(
    number: int,
    claim: str,
    checks: Sequence[Check],
    evidence: str,
    agents: Mapping[str, AgentStats] | None = None,
    names: Sequence[str] = (),
) -> Verdict:
    def notes(status: str) -> list[Check]:
        return [c for c in checks if c.status == status]

    few = [a for a in names if agents is not None and a in agents and 0 < agents[a].n < MIN_SEEDS]
    if few:  # below two seeds an agent's spread is unknown: nothing is judged, either way
        qualifier = f"fewer than {MIN_SEEDS} seeds" + (
            ", agent not run" if notes("missing") else ""
        )
        reason = [f"{label(a)} has {_count_seeds(agents[a].n)}" for a in few]
        reason += [c.note for c in notes("missing")]
        return Verdict(number, claim, INCONCLUSIVE, qualifier, "; ".join(reason), evidence)
    for status, verdict, qualifier in (
        ("contradicted", NOT_REPRODUCED, ""),
        ("missing", INCONCLUSIVE, "agent not run"),
        ("unsure", INCONCLUSIVE, None),  # None: the checks' own qualifiers
    ):
        if found := notes(status):
            if qualifier is None:
                qualifier = ", ".join(dict.fromkeys(c.qualifier for c in found))
            reason = [c.note for c in found]
            if status == "missing":  # one note an agent, however many checks name it
                reason = list(dict.fromkeys(reason))
            return Verdict(number, claim, verdict, qualifier, "; ".join(reason), evidence)
    return Verdict(number, claim, REPRODUCED, "", "; ".join(c.note for c in checks), evidence)


def _count_seeds(n: int) -> str:
    return f"{n} finished seed" + ("" if n == 1 else "s")


def _present(agents: Mapping[str, AgentStats], *names: str) -> list[Check]:
    """A 'missing' check for each agent the claim names that has no finished run."""
    return [
        Check(
            "missing",
            f"{label(a)} not run" if a not in agents else f"no finished run of {label(a)}",
        )
        for a in names
        if a not in agents or agents[a].n == 0
    ]


def _order(
    a: Interval | None, b: Interval | None, what: str, name_a: str, name_b: str, digits: int
) -> tuple[int, str, str]:
    """(-1: a's CI wholly below b's, +1: wholly above, 0: unsure), a note and the qualifier."""
    shown = f"{what}: {name_a} {_fmt(a, digits)} vs {name_b} {_fmt(b, digits)}"
    if a is None or b is None:
        return 0, f"{shown} (no value)", "no value"
    if min(a.n, b.n) < 2:
        return 0, f"{shown} (fewer than 2 seeds)", "fewer than 2 seeds"
    if a.high < b.low:
        return -1, shown, ""
    if a.low > b.high:
        return 1, shown, ""
    return 0, f"{shown} (CIs overlap)", "CIs overlap"


def _compare(a, b, what, name_a, name_b, digits, want: int) -> Check:
    """A check that a's CI lies wholly on side ``want`` (-1 below, +1 above) of b's."""
    side, note, qualifier = _order(a, b, what, name_a, name_b, digits)
    if side == 0:
        return Check("unsure", note, qualifier)
    return Check("holds" if side == want else "contradicted", note)


def _improved_against(
    agents: Mapping[str, AgentStats], others, field: str, what: str, digits: int, want: int
) -> list[Check]:
    """Improved's ``field`` compared with each other agent that ran (see :func:`_compare`)."""
    imp = agents[IMPROVED]
    return [
        _compare(
            getattr(imp, field),
            getattr(agents[a], field),
            what,
            label(IMPROVED),
            label(a),
            digits,
            want=want,
        )
        for a in others
        if _has(agents, a)
    ]


def _bound_times(s: AgentStats) -> tuple[list[float], list[bool]]:
    """Each finished seed's episodes to the bound and whether it is censored (never got there:
    counted as ``episodes + 1``, a time known only to lie past that)."""
    return [r.episodes_to_bound for r in s.runs], [r.bound_episode is None for r in s.runs]


def _sooner_checks(
    agents: Mapping[str, AgentStats], first: str, others: Sequence[str], want: int
) -> list[Check]:
    """Gehan's censored rank test of ``first``'s episodes to the bound against each of
    ``others`` (two-sided, Holm-adjusted over them): holds when the adjusted p is below
    SIGNIFICANCE and ``first`` is sooner (``want`` -1) or later (``want`` +1), contradicted
    when it is significant the other way, unsure otherwise."""
    others = [a for a in others if _has(agents, a)]
    tests = []
    for a in others:
        x, xc = _bound_times(agents[first])
        y, yc = _bound_times(agents[a])
        enough = min(len(x), len(y)) >= MIN_SEEDS
        tests.append(stats.gehan_test(x, xc, y, yc) if enough else None)
    adjusted = stats.holm([t.pvalue if t else float("nan") for t in tests])
    checks = []
    for a, test, adj in zip(others, tests, adjusted, strict=True):
        shown = (
            f"episodes to the bound: {label(first)} {_fmt(agents[first].episodes_to_bound, 0)} "
            f"vs {label(a)} {_fmt(agents[a].episodes_to_bound, 0)}"
        )
        if test is None:
            checks.append(Check("unsure", f"{shown} (fewer than 2 seeds)", "fewer than 2 seeds"))
            continue
        shown += f", Gehan p = {test.pvalue:.3g}" + (
            f" (Holm-adjusted {adj:.3g})" if len(others) > 1 else ""
        )
        if adj >= SIGNIFICANCE or test.statistic == 0:
            checks.append(Check("unsure", f"{shown} (not significant)", "not significant"))
            continue
        side = -1 if test.statistic > 0 else 1  # -1: first sooner
        word = "sooner" if side == -1 else "later"
        checks.append(
            Check("holds" if side == want else "contradicted", f"{shown}: {label(first)} {word}")
        )
    return checks


def claim_bound_fastest(agents: Mapping[str, AgentStats], bound: float) -> Verdict:
    """Claim 1: Improved reaches the shortest-path bound fastest."""
    claim = f"{label(IMPROVED)} reaches the {bound:g}-step bound fastest."
    others = [a for a in (DQN, DOUBLE, NOISY)]
    checks = _present(agents, IMPROVED, *others)
    evidence = "episodes to the bound: " + "; ".join(
        f"{label(a)} {_bound_text(agents[a])}" for a in PAPER_AGENTS if _has(agents, a)
    )
    if _has(agents, IMPROVED):
        imp = agents[IMPROVED]
        if imp.reached == 0:
            checks.append(
                Check(
                    "contradicted",
                    f"{label(IMPROVED)} never reaches the bound (0 of {imp.n} seeds)",
                )
            )
        else:
            checks += _sooner_checks(agents, IMPROVED, others, want=-1)
    return _combine(1, claim, checks, evidence, agents, (IMPROVED, *others))


def claim_highest_reward(agents: Mapping[str, AgentStats]) -> Verdict:
    """Claim 2: Improved ends with the highest reward and the smallest variance."""
    claim = f"{label(IMPROVED)} ends with the highest reward and the smallest variance."
    others = [DQN, DOUBLE, NOISY]
    checks = _present(agents, IMPROVED, *others)
    evidence = "; ".join(
        f"{label(a)}: final return {_fmt(agents[a].final_return, 2)}, variance "
        f"{_fmt(agents[a].return_variance, 1)}"
        for a in PAPER_AGENTS
        if _has(agents, a)
    )
    if _has(agents, IMPROVED):
        checks += _improved_against(agents, others, "final_return", "final return", 2, want=1)
        checks += _improved_against(
            agents, others, "return_variance", "return variance", 1, want=-1
        )
    return _combine(2, claim, checks, evidence, agents, (IMPROVED, *others))


def claim_noisy_later(
    agents: Mapping[str, AgentStats], optimal_return: float | None = None
) -> Verdict:
    """Claim 3: NoisyNet reaches a similar level later (than Improved)."""
    claim = f"{label(NOISY)} reaches a similar level later."
    checks = _present(agents, NOISY, IMPROVED)
    evidence = "; ".join(
        f"{label(a)}: final return {_fmt(agents[a].final_return, 2)}, episodes to the bound "
        f"{_bound_text(agents[a])}"
        for a in (NOISY, IMPROVED)
        if _has(agents, a)
    )
    if _has(agents, NOISY) and _has(agents, IMPROVED):
        noisy, imp = agents[NOISY], agents[IMPROVED]
        if noisy.reached == 0:
            checks.append(
                Check(
                    "contradicted", f"{label(NOISY)} never reaches the bound (0 of {noisy.n} seeds)"
                )
            )
        scale = optimal_return if optimal_return is not None else imp.final_return.point
        tolerance = SIMILAR_RETURN * abs(scale)
        source = (
            "the oracle's optimal return"
            if optimal_return is not None
            else (f"{label(IMPROVED)}'s final return")
        )
        checks.append(_similar(noisy.final_return, imp.final_return, tolerance, source))
        checks += _sooner_checks(agents, NOISY, [IMPROVED], want=1)
    return _combine(3, claim, checks, evidence, agents, (NOISY, IMPROVED))


def _similar(a: Interval | None, b: Interval | None, tolerance: float, source: str) -> Check:
    """'A similar level', judged alike in both directions: the range of differences the two
    CIs allow, ``[a.low - b.high, a.high - b.low]``, wholly within +-``tolerance``: holds;
    wholly outside it: contradicted; else unsure."""
    if a is None or b is None:
        return Check("unsure", "final-return difference: no value", "no value")
    low, high = a.low - b.high, a.high - b.low
    note = (
        f"final-return difference {a.point - b.point:+.2f} (range the CIs allow "
        f"[{low:+.2f}, {high:+.2f}]; tolerance +-{tolerance:.2f}, {SIMILAR_RETURN:.0%} of {source})"
    )
    if -tolerance <= low and high <= tolerance:
        return Check("holds", note)
    if high < -tolerance or low > tolerance:
        return Check("contradicted", note + ": not a similar level")
    return Check("unsure", note + " (CIs straddle the tolerance)", "CIs straddle the tolerance")


def claim_near_limit(agents: Mapping[str, AgentStats], max_steps: int) -> Verdict:
    """Claim 4: DQN and Double DQN spend most episodes near T_max (40) steps."""
    near = max_steps - NEAR_LIMIT_MARGIN
    claim = f"{label(DQN)} and {label(DOUBLE)} spend most episodes near {max_steps} steps."
    checks = _present(agents, DQN, DOUBLE)
    shares = []
    for a in (DQN, DOUBLE):
        if not _has(agents, a):
            continue
        share = agents[a].near_limit
        shares.append(f"{label(a)} {_fmt(share, 2, percent=True)}")
        note = f"{label(a)}: share of episodes with >= {near} steps {_fmt(share, 2, percent=True)}"
        if share is None:
            checks.append(Check("unsure", note + " (no value)", "no value"))
        elif agents[a].n < 2:
            checks.append(Check("unsure", note + " (fewer than 2 seeds)", "fewer than 2 seeds"))
        elif share.low > 0.5:
            checks.append(Check("holds", note))
        elif share.high <= 0.5:
            checks.append(Check("contradicted", note + ": not most episodes"))
        else:
            checks.append(Check("unsure", note + " (CI includes 50%)", "CI includes 50%"))
    evidence = f"share of all episodes with >= {near} steps: " + "; ".join(shares) if shares else ""
    return _combine(4, claim, checks, evidence, agents, (DQN, DOUBLE))


def judge_claims(
    agents: Mapping[str, AgentStats],
    bound: float,
    max_steps: int,
    optimal_return: float | None = None,
) -> list[Verdict]:
    """The paper's four claims, each with its verdict."""
    return [
        claim_bound_fastest(agents, bound),
        claim_highest_reward(agents),
        claim_noisy_later(agents, optimal_return),
        claim_near_limit(agents, max_steps),
    ]


def _has(agents: Mapping[str, AgentStats], agent: str) -> bool:
    return agent in agents and agents[agent].n > 0
