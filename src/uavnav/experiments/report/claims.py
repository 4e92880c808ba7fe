"""The paper's four claims (README.md, "Results") and their verdicts, from the agents'
statistics."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from uavnav.experiments.report.load import DOUBLE, DQN, IMPROVED, NOISY, PAPER_AGENTS, label
from uavnav.experiments.report.metrics import NEAR_LIMIT_MARGIN, AgentStats, _bound_text, _fmt
from uavnav.experiments.stats import Interval

SIMILAR_RETURN = 0.10
"""'A similar level': final returns within this fraction of the oracle's optimal return."""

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


def _combine(number: int, claim: str, checks: Sequence[Check], evidence: str) -> Verdict:
    def notes(status: str) -> list[Check]:
        return [c for c in checks if c.status == status]

    if notes("contradicted"):
        return Verdict(
            number,
            claim,
            NOT_REPRODUCED,
            "",
            "; ".join(c.note for c in notes("contradicted")),
            evidence,
        )
    if notes("missing"):
        return Verdict(
            number,
            claim,
            INCONCLUSIVE,
            "agent not run",
            "; ".join(dict.fromkeys(c.note for c in notes("missing"))),
            evidence,
        )
    if notes("unsure"):
        qualifier = ", ".join(dict.fromkeys(c.qualifier for c in notes("unsure")))
        return Verdict(
            number,
            claim,
            INCONCLUSIVE,
            qualifier,
            "; ".join(c.note for c in notes("unsure")),
            evidence,
        )
    return Verdict(number, claim, REPRODUCED, "", "; ".join(c.note for c in checks), evidence)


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
            checks += _improved_against(
                agents, others, "episodes_to_bound", "episodes to the bound", 0, want=-1
            )
    return _combine(1, claim, checks, evidence)


def solve_order(agents: Mapping[str, AgentStats]) -> list[str]:
    """Claim 1 read on the time to solve (episodes to the first greedy held-out evaluation at
    >= SOLVED_AT success) instead of the training curve: Improved against every other agent
    that ran, each note saying whether Improved is faster, slower or the CIs overlap."""
    if not _has(agents, IMPROVED):
        return []
    others = [a for a in agents if a != IMPROVED]
    checks = _improved_against(agents, others, "solve_episodes", "episodes", 0, want=-1)
    word = {"holds": " (Improved faster)", "contradicted": " (Improved slower)"}
    return [c.note + word.get(c.status, "") for c in checks]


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
    return _combine(2, claim, checks, evidence)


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
        gap = noisy.final_return.point - imp.final_return.point
        note = (
            f"final-return difference {gap:+.2f} (tolerance {tolerance:.2f}, "
            f"{SIMILAR_RETURN:.0%} of {source})"
        )
        if abs(gap) <= tolerance:
            checks.append(Check("holds", note))
        elif min(noisy.n, imp.n) < 2:
            checks.append(Check("unsure", note + " (fewer than 2 seeds)", "fewer than 2 seeds"))
        elif noisy.final_return.overlaps(imp.final_return):
            checks.append(Check("unsure", note + " (CIs overlap)", "CIs overlap"))
        else:
            checks.append(Check("contradicted", note + ": not a similar level"))
        checks.append(
            _compare(
                noisy.episodes_to_bound,
                imp.episodes_to_bound,
                "episodes to the bound",
                label(NOISY),
                label(IMPROVED),
                0,
                want=1,
            )
        )
    return _combine(3, claim, checks, evidence)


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
    return _combine(4, claim, checks, evidence)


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
