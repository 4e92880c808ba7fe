"""The report of a reproduction (SPEC 6, issue 4): figures, results tables and the paper's
claims checked against the recorded runs.

:func:`write_report` reads only a reproduction folder, as ``uavnav reproduce`` writes it::

    DIR/reproduce.json          command, preset, agents, seeds, episodes, times, versions, machine
    DIR/runs/AGENT/seed-S/      run folders of ``uavnav train`` (config.toml, metrics.csv,
                                evaluations.csv, summary.json once finished)

and writes ``DIR/report.md`` and PNG figures under ``DIR/figures/``: Fig. 1 the first held-out
map with its signal field and the oracle's path, Fig. 2 the Improved Noisy DQN network as a
layer table, Fig. 3 and 4 reward and steps per episode, Fig. 5 the held-out greedy success
rate over training. Every number in them is computed from those files; the oracle's optimum
(the reference lines) is recomputed from a run's ``config.toml``. A run folder without
``summary.json`` is unfinished: the report lists it and leaves it out of every statistic and
figure. Writing it twice from the same folder gives the same bytes of ``report.md``.

Numbers of one run (seed)
-------------------------
- Moving-average window ``w``: 100 episodes, or ``episodes // 5`` for runs shorter than 500
  episodes (:func:`~uavnav.experiments.stats.curve_window`).
- Final window: the last 500 episodes, or the last third for runs shorter than 1500 episodes
  (:func:`~uavnav.experiments.stats.final_window`). Final return, steps, success rate,
  collision rate and the variance of the return (sample variance, ``ddof=1``) are taken
  over it.
- Episodes to the bound: the first episode at which the ``w``-episode moving average of steps
  is at most ``bound + 0.5``, counting full windows only; ``bound`` is the mean BFS shortest
  path on the held-out maps (28 on the paper's map). In this average an episode that misses
  the goal counts as ``T_max`` steps (:func:`~uavnav.experiments.stats.steps_to_goal`): a crash
  ends an episode early, and an agent that crashes within a few steps would otherwise "reach"
  the bound in its first window. A run that never gets there counts as ``episodes + 1`` in the
  aggregate (a censored value: an aggregate that includes one is a lower bound), and the
  report says how many seeds got there.
- Near the step limit: the share of all episodes with ``steps >= T_max - 2`` (38 of 40).
- Held-out: ``final_evaluation`` of ``summary.json`` (success rate, mean steps, optimality
  gap over the successful maps).

Aggregates over seeds: the interquartile mean (IQM) with a 95% stratified-bootstrap CI
(rliable, percentile method, 2000 resamples, seeded). Fig. 3 and 4 show the mean over seeds of
each seed's moving average (full windows only) with a 95% percentile-bootstrap band of that
mean over seeds.

Verdict rules
-------------
A comparison of two agents is decided only when their CIs are disjoint; with overlapping CIs,
or fewer than 2 finished seeds on either side, it is *unsure*. Each claim is a set of checks;
each check holds, is contradicted, is unsure, or lacks an agent (no finished run). The
verdict is, in this order: "not reproduced" if any check is contradicted; "inconclusive
(agent not run)" if an agent the claim names has no finished run; "inconclusive (CIs
overlap / fewer than 2 seeds / ...)" if any check is unsure; else "reproduced".

1. *Improved reaches the bound fastest.* Contradicted if Improved reaches the bound in no
   seed. Otherwise one check against each of DQN, Double DQN and NoisyNet: holds if
   Improved's episodes-to-bound CI lies wholly below the other's, contradicted if wholly
   above.
2. *Improved ends with the highest reward and the smallest variance.* Two checks against each
   of the three others: final return (holds if Improved's CI lies wholly above the other's,
   contradicted if wholly below) and variance of the return over the final window (holds if
   wholly below, contradicted if wholly above).
3. *NoisyNet reaches a similar level later.* (a) Contradicted if NoisyNet reaches the bound in
   no seed. (b) Similar level: holds if the IQM final returns of NoisyNet and Improved differ
   by at most 10% of the oracle's mean optimal return on the held-out maps; a larger
   difference is contradicted when the CIs are disjoint, unsure when they overlap.
   (c) Later: holds if NoisyNet's episodes-to-bound CI lies wholly above Improved's,
   contradicted if wholly below.
4. *DQN and Double DQN spend most episodes near 40 steps.* One check each: holds if the CI of
   its share of episodes with ``steps >= T_max - 2`` lies wholly above 50%, contradicted if
   the CI's upper end is at most 50%, else unsure.

Ablations and sweeps
--------------------
When reproduce.json's ``kind`` is ``ablation`` or ``sweep``, the run groups are variants
(``groups`` in reproduce.json: each one's agent, settings and what it removes), and the
claims section gives way to a comparison (:mod:`uavnav.experiments.compare`): each group's
episodes to the bound, final return and held-out success as means over seeds with 95%
bootstrap CIs, each one's difference from the reference group with the bootstrap CI of the
difference, and a conclusion per component computed from those; a sweep without a reference
is ranked by held-out success, then final return. Fig. 2 shows the reference group's network
when it is an Improved Noisy DQN.

Any finished run with a ``generalisation.json`` (``uavnav evaluate RUN --n-random ...``,
:mod:`uavnav.experiments.generalisation`) adds a generalisation section: success and gap to
the oracle per obstacle count, averaged over each group's seeds, and Fig. 6.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.experiments import stats
from uavnav.experiments.stats import Interval

DQN, DOUBLE, NOISY, IMPROVED = "dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn"
PAPER_AGENTS = (DQN, DOUBLE, NOISY, IMPROVED)
LABELS = {
    DQN: "DQN",
    DOUBLE: "Double DQN",
    NOISY: "NoisyNet DQN",
    IMPROVED: "Improved Noisy DQN",
}
COLOURS = {DQN: "#1f77b4", DOUBLE: "#9467bd", NOISY: "#2ca02c", IMPROVED: "#d62728"}
MARKERS = {DQN: "s", DOUBLE: "D", NOISY: "^", IMPROVED: "o"}

CONFIDENCE = 0.95
BOOTSTRAP_REPS = 2000
TOLERANCE = 0.5
"""Steps above the shortest path that still count as reaching it (SPEC 6: bound + 0.5)."""
NEAR_LIMIT_MARGIN = 2
"""'Near 40 steps' means at least T_max - 2 steps."""
SIMILAR_RETURN = 0.10
"""'A similar level': final returns within this fraction of the oracle's optimal return."""

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE = "reproduced", "not reproduced", "inconclusive"
#: the columns shared by the per-agent and the per-seed results tables
RESULT_COLUMNS = (
    "final return",
    "final steps",
    "episodes to bound",
    "best moving average",
    "success",
    "collision",
    "return variance",
    "near limit",
    "held-out success",
    "held-out steps",
    "held-out optimality gap",
)

FIGURES = {
    "map": "fig1_map.png",
    "architecture": "fig2_architecture.png",
    "reward": "fig3_reward.png",
    "steps": "fig4_steps.png",
    "heldout": "fig5_heldout.png",
}


def label(agent: str) -> str:
    return LABELS.get(agent, agent)


# ====================================================================== reading the folder
@dataclass(frozen=True)
class Run:
    """One (agent, seed) of the plan, as found in its run folder."""

    agent: str
    seed: int
    path: Path
    state: str
    """finished (summary.json present), unfinished (folder without it) or missing."""
    episodes_done: int

    @property
    def finished(self) -> bool:
        return self.state == "finished"


@dataclass(frozen=True)
class Reproduction:
    """What a reproduction folder holds: reproduce.json and the state of every run."""

    folder: Path
    meta: dict[str, Any]
    agents: tuple[str, ...]
    """The run groups (folders under runs/): agent names in an ordinary reproduction."""
    seeds: tuple[int, ...]
    runs: tuple[Run, ...]
    kind: str = "reproduce"
    """reproduce, ablation or sweep (reproduce.json's ``kind``)."""
    reference: str | None = None
    groups: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Group -> its recorded ``agent``, ``set`` and ``removes`` (reproduce.json's ``groups``)."""

    def runs_of(self, agent: str, finished: bool = True) -> list[Run]:
        return [r for r in self.runs if r.agent == agent and (r.finished or not finished)]

    @property
    def variants(self) -> bool:
        """Whether the groups are variants (an ablation or a sweep), not the paper's agents."""
        return self.kind in ("ablation", "sweep")


def read_reproduction(folder: str | os.PathLike) -> Reproduction:
    """The plan from reproduce.json (if any) joined with the run folders under runs/."""
    folder = Path(folder)
    meta_path = folder / "reproduce.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    runs_dir = folder / "runs"
    recorded = meta.get("groups") or {}
    agents = list(recorded) if recorded else list(meta.get("agents", []))
    found = sorted(p.name for p in runs_dir.iterdir() if p.is_dir()) if runs_dir.is_dir() else []
    agents += [a for a in sorted(found, key=_paper_order) if a not in agents]
    seeds = [int(s) for s in meta.get("seeds", [])]
    for agent in found:
        for p in (runs_dir / agent).glob("seed-*"):
            suffix = p.name.removeprefix("seed-")
            if p.is_dir() and suffix.isdigit() and int(suffix) not in seeds:
                seeds.append(int(suffix))
    if not meta.get("seeds"):
        seeds.sort()
    runs = []
    for agent in agents:
        for seed in seeds:
            path = runs_dir / agent / f"seed-{seed}"
            if (path / "summary.json").is_file():
                state = "finished"
            elif path.is_dir():
                state = "unfinished"
            else:
                state = "missing"
            runs.append(Run(agent, seed, path, state, _count_rows(path / "metrics.csv")))
    kind = meta.get("kind", "reproduce")
    groups = {name: dict(recorded.get(name) or {}) for name in agents}
    for name, info in groups.items():
        info.setdefault("agent", name if name in PAPER_AGENTS else None)
        info.setdefault("set", [])
        info.setdefault("removes", None)
    return Reproduction(
        folder,
        meta,
        tuple(agents),
        tuple(seeds),
        tuple(runs),
        kind if kind in ("reproduce", "ablation", "sweep") else "reproduce",
        meta.get("reference"),
        groups,
    )


def _paper_order(agent: str) -> tuple[int, str]:
    return (PAPER_AGENTS.index(agent) if agent in PAPER_AGENTS else len(PAPER_AGENTS), agent)


def _count_rows(path: Path) -> int:
    try:
        with open(path, "rb") as fh:
            return max(sum(1 for _ in fh) - 1, 0)
    except FileNotFoundError:
        return 0


def _load_config(run: Path):
    from uavnav import config as C

    return C.build(C.load_toml(run / "config.toml"))


# ====================================================================== the oracle
@dataclass(frozen=True)
class OracleReference:
    """The oracle's optimum on the held-out maps of a run's config: the reference lines."""

    maps: int
    shortest_path: float
    """Mean BFS shortest path (the steps bound; 28 on the paper's map)."""
    optimal_steps: float
    """Mean steps of the return-optimal policy (can exceed the shortest path)."""
    optimal_return: float
    """Mean undiscounted return of the optimal policy's episode."""
    max_steps: int
    source: str
    """Which run's config it was computed from."""


def oracle_reference(cfg, source: str) -> OracleReference:
    from uavnav.evaluate import held_out_maps

    maps = held_out_maps(cfg.env, cfg.train.eval_maps, cfg.train.eval_seed, cfg.agent.gamma)
    return OracleReference(
        maps=len(maps.random_obstacles),
        shortest_path=float(np.mean(maps.shortest_path)),
        optimal_steps=float(np.mean(maps.oracle_steps)),
        optimal_return=float(np.mean(maps.oracle_return)),
        max_steps=cfg.env.max_steps,
        source=source,
    )


# ====================================================================== statistics
#: per-seed numbers aggregated over seeds, in the order of AgentStats' Interval fields
METRICS = (
    "final_return",
    "final_steps",
    "final_success",
    "final_collision",
    "return_variance",
    "episodes_to_bound",
    "best_average",
    "near_limit",
    "heldout_success",
    "heldout_steps",
    "heldout_gap",
)


@dataclass(frozen=True)
class RunStats:
    """The numbers of one finished run (see the module docstring for each)."""

    seed: int
    episodes: int
    curve_window: int
    final_window: int
    final_return: float
    final_steps: float
    final_success: float
    final_collision: float
    return_variance: float
    bound_episode: int | None
    """First episode whose moving average of steps reaches the bound; None: never."""
    best_average: float
    """Lowest full-window moving average of steps (misses counted as T_max): how close the
    run came to the bound."""
    near_limit: float
    heldout_success: float
    heldout_steps: float
    heldout_gap: float
    wall_time: float

    @property
    def episodes_to_bound(self) -> float:
        """The episode of the bound, censored at ``episodes + 1`` for a run that never got there."""
        return float(self.bound_episode if self.bound_episode is not None else self.episodes + 1)


def run_stats(run: Run, bound: float, max_steps: int) -> RunStats:
    m = stats.read_metrics(run.path)
    summary = stats.read_summary(run.path) or {}
    held = summary.get("final_evaluation", {})
    episodes = len(m.get("episode", []))
    if episodes == 0:
        raise ValueError(f"{run.path}: has summary.json but no episodes in metrics.csv")
    steps, returns = m["steps"], m["return"]
    w, last = stats.curve_window(episodes), stats.final_window(episodes)
    tail = slice(episodes - last, episodes)
    to_goal = stats.steps_to_goal(steps, m["success"], max_steps)
    full = stats.moving_average(to_goal, w)[w - 1 :]
    return RunStats(
        seed=run.seed,
        episodes=episodes,
        curve_window=w,
        final_window=last,
        final_return=float(np.mean(returns[tail])),
        final_steps=float(np.mean(steps[tail])),
        final_success=float(np.mean(m["success"][tail])),
        final_collision=float(np.mean(m["collision"][tail])),
        return_variance=float(np.var(returns[tail], ddof=1)) if last > 1 else float("nan"),
        bound_episode=stats.episodes_to_bound(to_goal, bound, w, TOLERANCE),
        best_average=float(full.min()) if full.size else float("nan"),
        near_limit=stats.near_limit_fraction(steps, max_steps, NEAR_LIMIT_MARGIN),
        heldout_success=_number(held.get("success_rate")),
        heldout_steps=_number(held.get("mean_steps")),
        heldout_gap=_number(held.get("optimality_gap")),
        wall_time=_number(summary.get("wall_time")),
    )


def _number(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) else float("nan")


@dataclass(frozen=True)
class AgentStats:
    """An agent's finished runs and their aggregates over seeds (IQM, 95% stratified CI)."""

    agent: str
    n: int = 0
    """Finished seeds."""
    episodes: int = 0
    """Episodes of its runs (the shortest, if they differ)."""
    reached: int = 0
    """Seeds whose moving average of steps reaches the bound."""
    runs: tuple[RunStats, ...] = ()
    final_return: Interval | None = None
    final_steps: Interval | None = None
    final_success: Interval | None = None
    final_collision: Interval | None = None
    return_variance: Interval | None = None
    episodes_to_bound: Interval | None = None
    best_average: Interval | None = None
    near_limit: Interval | None = None
    heldout_success: Interval | None = None
    heldout_steps: Interval | None = None
    heldout_gap: Interval | None = None


def agent_stats(agent: str, runs: Sequence[RunStats], reps: int = BOOTSTRAP_REPS) -> AgentStats:
    if not runs:
        return AgentStats(agent)
    scores = np.array(
        [[getattr(r, name) for name in METRICS] for r in runs],
        dtype=np.float64,
    )
    intervals = stats.iqm_intervals(scores, CONFIDENCE, reps, seed=0)
    return AgentStats(
        agent=agent,
        n=len(runs),
        episodes=min(r.episodes for r in runs),
        reached=sum(r.bound_episode is not None for r in runs),
        runs=tuple(runs),
        **dict(zip(METRICS, intervals, strict=True)),
    )


# ====================================================================== claims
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
    """The paper's four claims (SPEC 6), each with its verdict."""
    return [
        claim_bound_fastest(agents, bound),
        claim_highest_reward(agents),
        claim_noisy_later(agents, optimal_return),
        claim_near_limit(agents, max_steps),
    ]


def _has(agents: Mapping[str, AgentStats], agent: str) -> bool:
    return agent in agents and agents[agent].n > 0


# ====================================================================== formatting
def _fmt(iv: Interval | None, digits: int = 2, percent: bool = False) -> str:
    """``IQM [low, high]``."""
    if iv is None:
        return "n/a"
    if percent:
        return f"{iv.point:.0%} [{iv.low:.0%}, {iv.high:.0%}]"
    return f"{iv.point:,.{digits}f} [{iv.low:,.{digits}f}, {iv.high:,.{digits}f}]"


def _bound_text(s: AgentStats) -> str:
    if s.reached == 0:
        return f"never (0 of {_count(s.n, 'seed')})"
    text = f"{_fmt(s.episodes_to_bound, 0)} ({s.reached} of {_count(s.n, 'seed')}"
    if s.reached < s.n:
        text += f"; 'never' counted as {s.episodes + 1}"
    return text + ")"


def _value(x: float, digits: int = 2, percent: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.0%}" if percent else f"{x:,.{digits}f}"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "unknown"
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    text = f"{h} h {m:02d} min {s:02d} s" if h else (f"{m} min {s:02d} s" if m else f"{s} s")
    return f"{text} ({seconds:,.0f} s)"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


# ====================================================================== figures
def figure_map(cfg, path: Path, source: str) -> Path:
    """Fig. 1: the first held-out map with its signal field and the oracle's optimal path."""
    from uavnav import oracle
    from uavnav.env.uavnav_env import UAVNavEnv
    from uavnav.evaluate import held_out_maps
    from uavnav.plots import plot_map, save_figure

    maps = held_out_maps(cfg.env, 1, cfg.train.eval_seed, cfg.agent.gamma)
    env = UAVNavEnv(config=cfg.env)
    env.reset(options={"random_obstacles": maps.random_obstacles[0]})
    best = oracle.solve_env(env, cfg.agent.gamma)
    a = cfg.env.grid_size
    fig = plot_map(
        cfg.env,
        env.fixed_obstacles,
        env.random_obstacles,
        env.tables.signal.reshape(a, a),
        path=best.path,
        title=f"Fig. 1: held-out map 0 ({source}); oracle path {best.steps} steps, "
        f"return {best.episode_return:.1f}",
    )
    return save_figure(fig, path)


@dataclass(frozen=True)
class Layer:
    name: str
    kind: str
    shape: str
    params: int | None
    """Learnable parameters of the module itself (None: a container, counted in its rows)."""
    note: str
    depth: int


def layer_table(cfg) -> tuple[list[Layer], int, int]:
    """The rows of Fig. 2 for the agent config ``cfg.agent``: ``(layers, total learnable
    parameters, observation size)``, output shapes found by one forward pass of a batch."""
    import torch
    from torch import nn

    from uavnav.agents.noisy import NoisyLinear
    from uavnav.agents.variants import make_network
    from uavnav.env.uavnav_env import UAVNavEnv

    env = UAVNavEnv(config=cfg.env)
    obs_dim, n_actions = env.observation_space.shape[0], int(env.action_space.n)
    net = make_network(cfg.agent, obs_dim, n_actions, cfg.env.grid_size)
    net.eval()
    shapes: dict[str, tuple[int, ...]] = {}

    def recorder(name: str):
        def hook(_module, _inputs, output) -> None:  # returns None: the output is unchanged
            shapes.setdefault(name, tuple(output.shape))

        return hook

    hooks = [
        module.register_forward_hook(recorder(name)) for name, module in net.named_modules() if name
    ]
    with torch.no_grad():
        net(torch.zeros(1, obs_dim))
    for hook in hooks:
        hook.remove()

    def shape(name: str) -> str:
        s = shapes.get(name)
        return "[B, " + ", ".join(str(d) for d in s[1:]) + "]" if s else ""

    layers = [
        Layer(
            "input",
            "state vector s_n",
            f"[B, {obs_dim}]",
            None,
            f"UAV position, {cfg.env.n_random + _n_fixed(env)} obstacle cells, signal"
            if cfg.env.obs_mode == "paper"
            else f"obs_mode {cfg.env.obs_mode}",
            0,
        )
    ]
    for name, module in net.named_modules():
        if not name or isinstance(module, nn.Sequential):
            continue
        depth = sum(1 for part in name.split(".") if not part.isdigit()) - 1
        own = sum(p.numel() for p in module.parameters(recurse=False) if p.requires_grad)
        leaf = not any(True for _ in module.children())
        kind = type(module).__name__
        if isinstance(module, (nn.Linear, NoisyLinear)):
            kind += f"({module.in_features}, {module.out_features})"
        layers.append(
            Layer(name, kind, shape(name), own if leaf else None, _layer_note(module), depth)
        )
    total = sum(p.numel() for p in net.parameters() if p.requires_grad)
    return layers, total, obs_dim


def _n_fixed(env) -> int:
    return len(env.fixed_obstacles)


def _layer_note(module) -> str:
    from uavnav.agents.networks import NoisyResidualBlock
    from uavnav.agents.noisy import NoisyLinear

    if isinstance(module, NoisyResidualBlock):
        return "h + ReLU(NoisyLinear(h))" if module.residual else "ReLU(NoisyLinear(h))"
    if isinstance(module, NoisyLinear):
        if module.weight_sigma.requires_grad:
            return "learnable μ and σ; noise scaled by α"
        return "learnable μ, fixed σ; noise scaled by α"
    return ""


def figure_architecture(cfg, path: Path, source: str) -> tuple[Path, list[Layer], int]:
    """Fig. 2: the Improved Noisy DQN network as a layer table (shapes, parameter counts)."""
    import matplotlib.pyplot as plt

    from uavnav.plots import save_figure

    layers, total, _ = layer_table(cfg)
    rows = [
        [
            "    " * layer.depth + layer.name,
            layer.kind,
            layer.shape,
            f"{layer.params:,}" if layer.params is not None else "",
            layer.note,
        ]
        for layer in layers
    ]
    rows.append(["total", "", "", f"{total:,}", "learnable parameters"])
    height = 0.3 * (len(rows) + 1)
    fig, ax = plt.subplots(figsize=(11.5, height + 0.5))
    ax.axis("off")
    table = ax.table(
        cellText=rows,
        colLabels=["layer", "type", "output shape", "parameters", "note"],
        cellLoc="left",
        colLoc="left",
        bbox=[0.0, 0.0, 1.0, 1.0],
        colWidths=[0.22, 0.22, 0.12, 0.11, 0.33],
    )
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    for (r, c), cell in table.get_celld().items():
        cell.PAD = 0.03  # of the cell's width: matplotlib's 0.1 pushes text off wide cells
        cell.set_edgecolor("#cccccc")
        if c == 3:
            cell.get_text().set_horizontalalignment("right")
            cell._loc = "right"
        if r == 0 or r == len(rows):
            cell.set_text_props(weight="bold")
            cell.set_facecolor("#eeeeee")
    a = cfg.agent
    ax.set_title(
        f"Fig. 2: {label(a.name)} network ({a.network}, hidden {a.hidden}, "
        f"{a.n_residual_blocks} residual blocks, encoding {a.encoding}; {source})",
        fontsize=10,
        loc="left",
    )
    return save_figure(fig, path), layers, total


def _curves(runs: Sequence[Run], column: str) -> tuple[np.ndarray, np.ndarray, int] | None:
    """``(episodes, [seeds, episodes] moving averages, window)`` of ``column`` of the finished
    runs, cut to the shortest run, over full windows only (episodes ``w`` onwards)."""
    series = [stats.read_metrics(r.path).get(column, np.empty(0)) for r in runs]
    series = [s for s in series if len(s)]
    if not series:
        return None
    n = min(len(s) for s in series)
    w = stats.curve_window(n)
    curves = np.stack([stats.moving_average(s[:n], w)[w - 1 :] for s in series])
    return np.arange(w, n + 1), curves, w


def figure_curves(
    rep: Reproduction,
    column: str,
    path: Path,
    oracle: OracleReference | None,
    title: str,
    ylabel: str,
) -> Path:
    """Fig. 3 (return) and Fig. 4 (steps): moving average per seed, mean over seeds and its
    95% bootstrap band, the oracle's optimum dashed."""
    import matplotlib.pyplot as plt

    from uavnav.plots import save_figure

    fig, ax = plt.subplots(figsize=(8.5, 4.8))
    windows = set()
    colours = group_colours(rep.agents)
    for agent in rep.agents:
        runs = rep.runs_of(agent)
        found = _curves(runs, column) if runs else None
        if found is None:
            continue
        x, curves, w = found
        windows.add(w)
        mean, low, high = stats.bootstrap_band(curves, CONFIDENCE)
        colour = colours[agent]
        ax.plot(
            x,
            mean,
            color=colour,
            linewidth=_width(agent, rep),
            label=_curve_label(agent, rep, curves.shape[0]),
        )
        ax.fill_between(x, low, high, color=colour, alpha=0.2, linewidth=0)
    if oracle is not None:
        if column == "return":
            ax.axhline(
                oracle.optimal_return,
                color="black",
                linestyle="--",
                linewidth=1.2,
                label=f"oracle optimum: mean return {oracle.optimal_return:.1f} "
                f"({oracle.maps} held-out maps)",
            )
        else:
            ax.axhline(
                oracle.shortest_path,
                color="black",
                linestyle="--",
                linewidth=1.2,
                label=f"shortest path ({oracle.shortest_path:g} steps)",
            )
            if abs(oracle.optimal_steps - oracle.shortest_path) > 1e-9:
                ax.axhline(
                    oracle.optimal_steps,
                    color="black",
                    linestyle=":",
                    linewidth=1.0,
                    label=f"oracle optimal policy ({oracle.optimal_steps:.1f} steps)",
                )
            ax.axhline(
                oracle.max_steps,
                color="grey",
                linestyle="-.",
                linewidth=0.9,
                label=f"step limit T_max = {oracle.max_steps}",
            )
    if not windows:
        _no_runs_note(ax)
    w = "/".join(str(v) for v in sorted(windows)) or "-"
    ax.set_title(
        f"{title} ({w}-episode moving average; mean over seeds, 95% bootstrap CI)", fontsize=10
    )
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    _legend_below(ax)
    return save_figure(fig, path)


def _width(agent: str, rep: Reproduction | None = None) -> float:
    """DQN's line is drawn wider, under the others: with the same seeds, DQN and Double DQN act
    alike while epsilon is near 1, and identical curves should still show both colours. Among
    variants, the reference group's line is the wide one."""
    if rep is not None and rep.variants:
        return 2.8 if agent == rep.reference else 1.4
    return 3.0 if agent == DQN else 1.6


def _curve_label(group: str, rep: Reproduction, n: int) -> str:
    text = f"{label(group)} ({_count(n, 'seed')})"
    return text + ", reference" if rep.variants and group == rep.reference else text


#: markers of groups that are not the paper's agents, in group order
MARKER_CYCLE = ("o", "s", "D", "^", "v", "<", ">", "P", "X", "*", "h", "p")


def group_colours(groups: Sequence[str]) -> dict[str, str]:
    """A colour per group: the paper's colours when every group is one of its agents, else a
    qualitative palette in group order (tab10, or tab20 beyond 10 groups)."""
    if all(g in COLOURS for g in groups):
        return {g: COLOURS[g] for g in groups}
    import matplotlib
    from matplotlib.colors import to_hex

    cmap = matplotlib.colormaps["tab10" if len(groups) <= 10 else "tab20"]
    return {g: to_hex(cmap(i % cmap.N)) for i, g in enumerate(groups)}


def group_markers(groups: Sequence[str]) -> dict[str, str]:
    if all(g in MARKERS for g in groups):
        return {g: MARKERS[g] for g in groups}
    return {g: MARKER_CYCLE[i % len(MARKER_CYCLE)] for i, g in enumerate(groups)}


def _no_runs_note(ax) -> None:
    """An empty figure's only content: say why it is empty."""
    ax.text(
        0.5,
        0.5,
        "no finished runs",
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize=12,
        color="grey",
    )


def _legend_below(ax) -> None:
    """The legend under the axes, where it hides no curve: 3 columns, 2 for long labels (a
    sweep's point names), 4 for many short ones (an ablation's dozen groups)."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    longest = max(len(t) for t in labels)
    ncol = 2 if longest > 40 else (4 if len(labels) > 9 and longest <= 28 else 3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=ncol, frameon=False)


def figure_heldout(rep: Reproduction, path: Path) -> Path:
    """Fig. 5: greedy success rate on the held-out maps over training (evaluations.csv)."""
    import matplotlib.pyplot as plt

    from uavnav.plots import save_figure

    fig, ax = plt.subplots(figsize=(8.5, 4.0))
    drawn = False
    colours, markers = group_colours(rep.agents), group_markers(rep.agents)
    for agent in rep.agents:
        evals = [stats.read_evaluations(r.path) for r in rep.runs_of(agent)]
        evals = [e for e in evals if e]
        if not evals:
            continue
        common = sorted(set.intersection(*(set(e["episode"].tolist()) for e in evals)))
        if not common:
            continue
        curves = np.stack([e["success_rate"][np.searchsorted(e["episode"], common)] for e in evals])
        mean, low, high = stats.bootstrap_band(curves, CONFIDENCE)
        colour = colours[agent]
        width = _width(agent, rep)
        ax.plot(
            common,
            mean,
            color=colour,
            marker=markers[agent],
            markersize=2 + 1.5 * width,
            linewidth=width,
            label=_curve_label(agent, rep, len(evals)),
        )
        ax.fill_between(common, low, high, color=colour, alpha=0.2, linewidth=0)
        drawn = True
    if not drawn:
        _no_runs_note(ax)
    _legend_below(ax)
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(
        "Fig. 5: greedy success rate on the held-out maps during training "
        "(mean over seeds, 95% bootstrap CI)",
        fontsize=10,
    )
    ax.set_xlabel("episode")
    ax.set_ylabel("held-out success rate")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


GENERALISATION_FIGURE = "fig6_generalisation.png"
"""Written only when some run holds a generalisation.json."""


def figure_generalisation_groups(
    rep: Reproduction, general: Mapping[str, list[dict[str, Any]]], path: Path
) -> Path:
    """Fig. 6: held-out greedy success (mean over seeds, 95% CI) and gap to the oracle against
    the number of random obstacles, per group with generalisation runs."""
    from uavnav.experiments.generalisation import figure_generalisation

    colours = group_colours(rep.agents)
    curves = []
    for group, rows in general.items():
        n = max(r["seeds"] for r in rows)
        success = [r["success"] for r in rows]
        curves.append(
            {
                "label": _curve_label(group, rep, n),
                "colour": colours.get(group),
                "n_random": [r["n_random"] for r in rows],
                "success_rate": [iv.point if iv else float("nan") for iv in success],
                "success_low": [iv.low if iv else float("nan") for iv in success],
                "success_high": [iv.high if iv else float("nan") for iv in success],
                "gap_to_oracle": [
                    r["gap_to_oracle"].point if r["gap_to_oracle"] else float("nan") for r in rows
                ],
            }
        )
    first = next(iter(general.values()))
    trained = {r["trained_n_random"] for rows in general.values() for r in rows}
    return figure_generalisation(
        curves,
        path,
        "Fig. 6: greedy success and steps above the oracle on held-out maps with more random "
        "obstacles (mean over seeds, 95% bootstrap CI)",
        trained=trained.pop() if len(trained) == 1 else None,
        oracle=[(r["n_random"], r["oracle_success"]) for r in first],
    )


# ====================================================================== the report
@dataclass
class _Context:
    rep: Reproduction
    agents: dict[str, AgentStats]
    oracle: OracleReference | None
    bound: float
    max_steps: int
    verdicts: list[Verdict]
    layers: list[Layer]
    total_params: int
    arch_source: str
    notes: list[str] = field(default_factory=list)
    comparisons: list[Any] = field(default_factory=list)
    """:class:`uavnav.experiments.compare.GroupComparison` per group (ablations, sweeps)."""
    generalisation: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Group -> per obstacle count, the seeds' generalisation numbers (see _generalisation)."""


def _reference_group(rep: Reproduction, configs: Mapping[str, tuple[Any, Run]]) -> str | None:
    """Whose config gives the oracle reference and Fig. 1: the reference group, else Improved
    (the paper's agent), else the first group with a config."""
    if rep.reference in configs:
        return rep.reference
    return _improved_group(rep, configs) or next(iter(configs), None)


def _improved_group(rep: Reproduction, configs: Mapping[str, tuple[Any, Run]]) -> str | None:
    """The group whose network Fig. 2 shows: an Improved Noisy DQN group, the reference one
    first; None if no group is one."""
    candidates = [rep.reference, IMPROVED, *configs]
    for group in candidates:
        if group in configs and configs[group][0].agent.name == IMPROVED:
            return group
    return None


def _generalisation(rep: Reproduction, reps: int) -> dict[str, list[dict[str, Any]]]:
    """Group -> one row per obstacle count over the group's finished runs that hold a
    generalisation.json: seeds, mean success [95% CI], mean gap to the oracle, oracle
    success."""
    from uavnav.experiments.generalisation import read_generalisation

    out: dict[str, list[dict[str, Any]]] = {}
    for group in rep.agents:
        found = [g for g in (read_generalisation(r.path) for r in rep.runs_of(group)) if g]
        if not found:
            continue
        per_count: dict[int, list[dict[str, Any]]] = {}
        for g in found:
            for row in g.get("results", []):
                per_count.setdefault(int(row["n_random"]), []).append(row)
        rows = []
        for k in sorted(per_count):
            seeds = per_count[k]

            def column(name: str, rows_of_k=seeds) -> list[float]:
                return [_number(r.get(name)) for r in rows_of_k]

            rows.append(
                {
                    "n_random": k,
                    "seeds": len(seeds),
                    "trained_n_random": found[0].get("trained_n_random"),
                    "maps": seeds[0].get("maps"),
                    "success": stats.mean_interval(column("success_rate"), CONFIDENCE, reps),
                    "gap_to_oracle": stats.mean_interval(column("gap_to_oracle"), CONFIDENCE, reps),
                    "oracle_success": float(np.nanmean(column("oracle_success_rate"))),
                    "collision": float(np.nanmean(column("collision_rate"))),
                }
            )
        out[group] = rows
    return out


def write_report(folder: str | os.PathLike, reps: int = BOOTSTRAP_REPS) -> Path:
    """Write ``folder/report.md`` and its figures under ``folder/figures/`` from the folder's
    reproduce.json and run folders alone; returns the report's path."""
    from uavnav import config as C
    from uavnav.files import atomic_write_text

    rep = read_reproduction(folder)
    figures = rep.folder / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []

    configs = {}  # agent -> (config, the run folder it came from)
    for run in rep.runs:
        if run.agent not in configs and (run.path / "config.toml").is_file():
            configs[run.agent] = (_load_config(run.path), run)
    for group, (cfg, _) in configs.items():
        if rep.groups.get(group, {}).get("agent") is None:
            rep.groups.setdefault(group, {})["agent"] = cfg.agent.name
    ref_agent = _reference_group(rep, configs)
    if ref_agent is not None:
        ref_cfg, ref_run = configs[ref_agent]
        ref_source = f"config of runs/{ref_run.agent}/{ref_run.path.name}"
    else:
        ref_cfg, ref_source = C.build({}), "default config: no run config found"
        notes.append(
            "No run folder holds a config.toml: Fig. 1 and 2 show the default config, "
            "and there is no oracle reference."
        )
    envs = {
        json.dumps(cfg.env.to_dict(), sort_keys=True, default=str) for cfg, _ in configs.values()
    }
    if len(envs) > 1:
        notes.append(
            f"The agents' env configs differ: the oracle reference is that of {ref_source}."
        )
    oracle = oracle_reference(ref_cfg, ref_source) if ref_agent is not None else None
    bound = oracle.shortest_path if oracle else float(ref_cfg.env.layout_shortest_path)
    max_steps = ref_cfg.env.max_steps

    agents = {}
    for agent in rep.agents:
        runs = [run_stats(r, bound, max_steps) for r in rep.runs_of(agent)]
        agents[agent] = agent_stats(agent, runs, reps)
        lengths = {r.episodes for r in runs}
        if len(lengths) > 1:
            notes.append(
                f"{label(agent)}'s runs differ in length ({sorted(lengths)} episodes): "
                "its curves are cut to the shortest."
            )
    verdicts, comparisons = [], []
    if rep.variants:
        from uavnav.experiments.compare import compare_groups

        comparisons = compare_groups(
            {g: s.runs for g, s in agents.items()},
            rep.reference,
            {g: info.get("removes") for g, info in rep.groups.items()},
            CONFIDENCE,
            reps,
        )
    else:
        verdicts = judge_claims(agents, bound, max_steps, oracle.optimal_return if oracle else None)

    arch_group = _improved_group(rep, configs)
    if arch_group is not None:
        improved_cfg, improved_run = configs[arch_group]
        arch_cfg = improved_cfg
        arch_source = f"config of runs/{arch_group}/{improved_run.path.name}"
    else:
        # the agent's defaults on the recorded env (the env sets the observation size)
        env_data = C.load_toml(ref_run.path / "config.toml").get("env", {}) if ref_agent else {}
        arch_cfg = C.build({"env": env_data}, agent=IMPROVED)
        arch_source = "default Improved Noisy DQN config: no Improved run recorded"

    figure_map(ref_cfg, figures / FIGURES["map"], ref_source)
    _, layers, total = figure_architecture(arch_cfg, figures / FIGURES["architecture"], arch_source)
    figure_curves(
        rep,
        "return",
        figures / FIGURES["reward"],
        oracle,
        "Fig. 3: reward per episode",
        "episode return",
    )
    figure_curves(
        rep, "steps", figures / FIGURES["steps"], oracle, "Fig. 4: steps per episode", "steps"
    )
    figure_heldout(rep, figures / FIGURES["heldout"])
    general = _generalisation(rep, reps)
    if general:
        figure_generalisation_groups(rep, general, figures / GENERALISATION_FIGURE)
    else:
        (figures / GENERALISATION_FIGURE).unlink(missing_ok=True)  # none left: no stale figure

    ctx = _Context(
        rep,
        agents,
        oracle,
        bound,
        max_steps,
        verdicts,
        layers,
        total,
        arch_source,
        notes,
        comparisons,
        general,
    )
    out = rep.folder / "report.md"
    atomic_write_text(out, render_markdown(ctx, configs))
    return out


def render_markdown(ctx: _Context, configs: Mapping[str, tuple[Any, Run]]) -> str:
    rep, meta = ctx.rep, ctx.rep.meta
    done = sum(r.finished for r in rep.runs)
    episodes = meta.get("episodes")
    title = {"reproduce": "Reproduction", "ablation": "Ablation", "sweep": "Sweep"}[rep.kind]
    unit = "group" if rep.variants else "agent"
    lines = [f"# {title} report: preset `{meta.get('preset', 'unknown')}`", ""]
    lines += [
        f"{_count(len(rep.agents), unit)} x {_count(len(rep.seeds), 'seed')} x "
        f"{episodes if episodes is not None else '?'} episodes; {done} of {len(rep.runs)} runs "
        f"finished. Wall time {_duration(meta.get('wall_time_s'))}.",
        "",
    ]
    if rep.variants:
        lines += _summary_comparison(ctx)
    else:
        lines += [
            "Claims: " + "; ".join(f"({v.number}) {v.label}" for v in ctx.verdicts) + ".",
            "",
        ]
    lines += [
        "Every number below is computed from the run folders under `runs/` by "
        "`uavnav.experiments.report`; `uavnav plot` rebuilds this file from them.",
        "",
    ]
    lines += _section_figures(ctx)
    lines += _section_results(ctx)
    lines += _section_comparison(ctx) if rep.variants else _section_claims(ctx)
    lines += _section_generalisation(ctx)
    lines += _section_unfinished(ctx)
    lines += _section_reproduce(ctx, configs)
    return "\n".join(lines).rstrip() + "\n"


def _summary_comparison(ctx: _Context) -> list[str]:
    """The line under the title: each variant's verdict, or the best point of a sweep."""
    from uavnav.experiments.compare import ranked

    judged = [c for c in ctx.comparisons if c.verdict is not None]
    if judged:
        return [
            "Against the reference `"
            + str(ctx.rep.reference)
            + "`: "
            + "; ".join(f"`{c.group}` {c.verdict}" for c in judged)
            + ".",
            "",
        ]
    best = [c for c in ranked(ctx.comparisons) if c.n]
    if best:
        return [f"Best by held-out success, then final return: `{best[0].group}`.", ""]
    return ["No finished runs yet.", ""]


def _section_comparison(ctx: _Context) -> list[str]:
    from uavnav.experiments.compare import BOOTSTRAP_REPS as REPS
    from uavnav.experiments.compare import COMPARED, fmt, ranked

    rep = ctx.rep
    comparisons = ctx.comparisons
    has_reference = any(c.verdict is not None for c in comparisons) or (
        rep.reference is not None and rep.reference in rep.agents
    )
    heading = "## Ablation" if rep.kind == "ablation" else "## Comparison"
    lines = [heading, ""]
    lines += [
        "Per group: mean over its finished seeds [95% percentile-bootstrap CI, seeds "
        "resampled, seeded]; episodes to the bound as in the results table (fewer is better; "
        "a seed that never gets there counts as episodes + 1, so such a mean is a lower "
        "bound); final return and held-out success: more is better.",
        "",
    ]
    if not has_reference:
        lines += ["Ranked by held-out success, then final return (means):", ""]
        rows = []
        for i, c in enumerate(ranked(comparisons), 1):
            rows.append(
                [str(i), f"`{c.group}`", str(c.n)]
                + [fmt(c.metric(m.name).value, m) for m in COMPARED]
                + [f"{c.reached} of {c.n}"]
            )
        lines += _table(
            ["rank", "group", "seeds", *(m.label for m in COMPARED), "reached the bound"], rows
        )
        return lines + [""]
    lines += [
        f"Δ: the group minus the reference `{rep.reference}`, with the 95% bootstrap CI of the "
        f"difference (each group's seeds resampled independently, {REPS} resamples, seeded). "
        "An effect is called only when that CI excludes 0; the conclusion follows the rules of "
        "`uavnav.experiments.compare`.",
        "",
    ]
    header = ["group", "removes", "seeds"]
    for m in COMPARED:
        header += [m.label, "Δ"]
    header.append("conclusion")
    rows = []
    for c in comparisons:
        info = rep.groups.get(c.group, {})
        row = [
            f"`{c.group}`",
            info.get("removes") or ("reference" if c.group == rep.reference else ""),
            str(c.n),
        ]
        for mc in c.metrics:
            value = fmt(mc.value, mc.metric)
            if mc.metric.name == "episodes_to_bound":
                value += f" ({c.reached} of {c.n} reached)"
            row += [value, fmt(mc.difference, mc.metric, signed=True) if mc.difference else ""]
        row.append(
            f"**{c.verdict}**" if c.verdict else ("reference" if c.group == rep.reference else "")
        )
        rows.append(row)
    lines += _table(header, rows)
    lines.append("")
    judged = [c for c in comparisons if c.conclusion]
    if judged:
        lines += ["Conclusions:", ""]
        lines += [f"- `{c.group}`: {c.conclusion}" for c in judged]
        lines.append("")
    return lines


def _section_generalisation(ctx: _Context) -> list[str]:
    if not ctx.generalisation:
        return []
    lines = [
        "## Generalisation to more obstacles",
        "",
        f"![Fig. 6: generalisation](figures/{GENERALISATION_FIGURE})",
        "",
        "Fig. 6 and the table: the finished runs' `generalisation.json` (written by "
        "`uavnav evaluate RUN --n-random ...`): greedy success on held-out maps with each "
        "number of random obstacles (only reachability of the goal required), mean over "
        "seeds [95% bootstrap CI]; gap to the oracle = agent steps minus the oracle's steps on "
        "the same map, over the maps both solve; oracle success = share of maps the oracle's "
        "optimal policy solves within the step limit.",
        "",
    ]
    rows = []
    for group, per_count in ctx.generalisation.items():
        for r in per_count:
            trained = r["trained_n_random"]
            rows.append(
                [
                    label(group),
                    f"{r['n_random']}" + (" (trained)" if r["n_random"] == trained else ""),
                    str(r["seeds"]),
                    str(r["maps"]),
                    _fmt(r["success"], percent=True),
                    _fmt(r["gap_to_oracle"], 2),
                    _value(r["oracle_success"], percent=True),
                    _value(r["collision"], percent=True),
                ]
            )
    lines += _table(
        [
            "group",
            "random obstacles",
            "seeds",
            "maps",
            "success",
            "gap to oracle (steps)",
            "oracle success",
            "collisions",
        ],
        rows,
    )
    return lines + [""]


def _section_figures(ctx: _Context) -> list[str]:
    o = ctx.oracle
    lines = ["## Figures", ""]
    lines += [
        f"![Fig. 1: map and signal field](figures/{FIGURES['map']})",
        "",
        "Fig. 1: the first held-out map: signal field, fixed and random obstacles, start, "
        "goal, base station and the oracle's optimal path.",
        "",
    ]
    lines += [
        f"![Fig. 2: network](figures/{FIGURES['architecture']})",
        "",
        f"Fig. 2: the Improved Noisy DQN network ({ctx.arch_source}), "
        f"{ctx.total_params:,} learnable parameters (B: batch size):",
        "",
    ]
    lines += _table(
        ["layer", "type", "output shape", "parameters", "note"],
        [
            [
                ("&nbsp;" * 4 * layer.depth) + f"`{layer.name}`",
                layer.kind,
                layer.shape,
                f"{layer.params:,}" if layer.params is not None else "",
                layer.note,
            ]
            for layer in ctx.layers
        ]
        + [["**total**", "", "", f"**{ctx.total_params:,}**", "learnable parameters"]],
    )
    lines.append("")
    ref = (
        f"the oracle's mean optimal return on the {o.maps} held-out maps ({o.optimal_return:.2f})"
        if o
        else "no oracle reference"
    )
    lines += [
        f"![Fig. 3: reward per episode](figures/{FIGURES['reward']})",
        "",
        f"Fig. 3: reward per episode, moving average (full windows), mean over seeds with "
        f"a 95% bootstrap band; dashed: {ref}.",
        "",
    ]
    ref = (
        f"the shortest path ({o.shortest_path:g} steps); dash-dotted: the step limit "
        f"({o.max_steps})"
        if o
        else "no oracle reference"
    )
    lines += [
        f"![Fig. 4: steps per episode](figures/{FIGURES['steps']})",
        "",
        f"Fig. 4: steps per episode, as Fig. 3; dashed: {ref}. These are the recorded "
        f"steps: a crash ends an episode early, so a curve below the shortest path means "
        f"crashes, not shorter paths (episodes to the bound count every episode that "
        f"misses the goal as {ctx.max_steps} steps).",
        "",
    ]
    lines += [
        f"![Fig. 5: held-out success](figures/{FIGURES['heldout']})",
        "",
        "Fig. 5: greedy success rate on the held-out maps at each periodic evaluation "
        "(`evaluations.csv`).",
        "",
    ]
    return lines


def _section_results(ctx: _Context) -> list[str]:
    o = ctx.oracle
    runs = [r for s in ctx.agents.values() for r in s.runs]
    lines = ["## Results", ""]
    if o:
        lines += [
            f"Oracle on the {o.maps} held-out maps ({o.source}): shortest path "
            f"{o.shortest_path:g} steps; the return-optimal policy takes "
            f"{o.optimal_steps:.2f} steps for a return of {o.optimal_return:.2f} (means).",
            "",
        ]
    if runs:
        finals = sorted({r.final_window for r in runs})
        windows = sorted({r.curve_window for r in runs})
        lines += [
            f"Per seed: final values over the last {'/'.join(map(str, finals))} episodes; "
            f"episodes to the bound = first episode at which the "
            f"{'/'.join(map(str, windows))}-episode moving average of steps is at most "
            f"{ctx.bound:g} + {TOLERANCE:g} (full windows only; an episode that misses the "
            f"goal counts as {ctx.max_steps} steps); best moving average = the lowest such "
            f"moving average (how close a run came); near the limit = share of all "
            f"episodes with at least {ctx.max_steps - NEAR_LIMIT_MARGIN} steps; held-out = the "
            f"final greedy evaluation of `summary.json`. Across seeds: interquartile mean "
            f"[95% stratified bootstrap CI] (rliable).",
            "",
        ]
    rows = []
    for agent, s in ctx.agents.items():
        if s.n == 0:
            rows.append([label(agent), "0"] + ["n/a"] * 11)
            continue
        rows.append(
            [
                label(agent),
                str(s.n),
                _fmt(s.final_return, 2),
                _fmt(s.final_steps, 1),
                _bound_text(s),
                _fmt(s.best_average, 1),
                _fmt(s.final_success, percent=True),
                _fmt(s.final_collision, percent=True),
                _fmt(s.return_variance, 1),
                _fmt(s.near_limit, percent=True),
                _fmt(s.heldout_success, percent=True),
                _fmt(s.heldout_steps, 1),
                _fmt(s.heldout_gap, 2),
            ]
        )
    lines += _table(
        ["group" if ctx.rep.variants else "agent", "seeds", *RESULT_COLUMNS],
        rows,
    )
    lines.append("")
    for agent, s in ctx.agents.items():
        if not s.runs:
            continue
        lines += [f"### {label(agent)}: per seed", ""]
        lines += _table(
            ["seed", "episodes", *RESULT_COLUMNS, "wall time (s)"],
            [
                [
                    str(r.seed),
                    str(r.episodes),
                    _value(r.final_return),
                    _value(r.final_steps, 1),
                    str(r.bound_episode) if r.bound_episode is not None else "never",
                    _value(r.best_average, 1),
                    _value(r.final_success, percent=True),
                    _value(r.final_collision, percent=True),
                    _value(r.return_variance, 1),
                    _value(r.near_limit, percent=True),
                    _value(r.heldout_success, percent=True),
                    _value(r.heldout_steps, 1),
                    _value(r.heldout_gap),
                    _value(r.wall_time, 0),
                ]
                for r in s.runs
            ],
        )
        lines.append("")
    if ctx.notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in ctx.notes] + [""]
    return lines


def _section_claims(ctx: _Context) -> list[str]:
    lines = [
        "## Claims",
        "",
        "The paper's four claims (SPEC 6), each checked against the runs with the rules "
        "of `uavnav.experiments.report` (its docstring): a claim is *reproduced* when every "
        "comparison it makes holds with disjoint 95% CIs, *not reproduced* when the data "
        "contradict it, *inconclusive* otherwise (CIs overlap, fewer than 2 seeds, or an "
        "agent not run).",
        "",
    ]
    lines += _table(
        ["#", "claim", "verdict"],
        [[str(v.number), v.claim, f"**{v.label}**"] for v in ctx.verdicts],
    )
    lines.append("")
    for v in ctx.verdicts:
        lines += [
            f"### Claim {v.number}: {v.claim}",
            "",
            f"- Verdict: **{v.label}**",
            f"- Measured: {v.evidence or 'no finished runs of the agents it needs'}",
            f"- Why: {v.reason}",
            "",
        ]
        if v.number == 1:
            never = [label(a) for a, s in ctx.agents.items() if s.n and s.reached == 0]
            if never:
                lines += [f"- Never reach the bound in any seed: {', '.join(never)}.", ""]
    return lines


def _section_unfinished(ctx: _Context) -> list[str]:
    rep = ctx.rep
    pending = [r for r in rep.runs if not r.finished]
    if not pending:
        return []
    episodes = rep.meta.get("episodes")
    lines = [
        "## Unfinished runs",
        "",
        "Left out of every statistic and figure above (no `summary.json`):",
        "",
    ]
    lines += _table(
        ["group" if rep.variants else "agent", "seed", "state", "episodes recorded"],
        [
            [
                label(r.agent),
                str(r.seed),
                "not started" if r.state == "missing" else r.state,
                f"{r.episodes_done}" + (f" of {episodes}" if episodes is not None else ""),
            ]
            for r in pending
        ],
    )
    return lines + [""]


def _section_reproduce(ctx: _Context, configs: Mapping[str, tuple[Any, Run]]) -> list[str]:
    meta = ctx.rep.meta
    lines = ["## How this was produced", ""]
    command = meta.get("command") or "(not recorded)"
    lines += ["Command:", "", "```sh", command, "```", ""]
    lines += [
        f"- Preset: `{meta.get('preset', 'unknown')}`; "
        f"{'groups' if ctx.rep.variants else 'agents'}: "
        f"{', '.join(ctx.rep.agents) or 'none'}; seeds: "
        f"{', '.join(map(str, ctx.rep.seeds)) or 'none'}; episodes: "
        f"{meta.get('episodes', 'unknown')}",
    ]
    if meta.get("overrides"):
        lines.append("- Overrides: " + ", ".join(f"`{o}`" for o in meta["overrides"]))
    if ctx.rep.variants:
        lines.append(
            f"- Kind: {ctx.rep.kind}; reference group: "
            + (f"`{ctx.rep.reference}`" if ctx.rep.reference else "none")
            + f"; backend: {meta.get('backend', 'local')}"
        )
    run_time = sum(
        r.wall_time for s in ctx.agents.values() for r in s.runs if math.isfinite(r.wall_time)
    )
    lines += [
        f"- Started: {meta.get('started') or 'unknown'}; finished: "
        f"{meta.get('finished') or 'not finished'}",
        f"- Wall time: {_duration(meta.get('wall_time_s'))}; training time summed over the "
        f"finished runs' `summary.json`: {_duration(run_time)}",
        "",
    ]
    machine = meta.get("machine") or {}
    if machine:
        lines += ["Machine:", ""]
        lines += _table(["field", "value"], [[k, str(v)] for k, v in machine.items()])
        lines.append("")
    versions = meta.get("versions") or {}
    if versions:
        lines += ["Package versions:", ""]
        lines += _table(["package", "version"], [[k, str(v)] for k, v in versions.items()])
        lines.append("")
    if ctx.rep.variants:
        lines += ["Groups (each one's own settings are applied after every other):", ""]
        lines += _table(
            ["group", "agent", "settings", "removes"],
            [
                [
                    f"`{g}`",
                    str(info.get("agent") or "unknown"),
                    ", ".join(f"`{x}`" for x in info.get("set") or []) or "none",
                    info.get("removes") or "",
                ]
                for g, info in ctx.rep.groups.items()
            ],
        )
        lines.append("")
    lines += [
        "### Resolved configs",
        "",
        f"One per {'group' if ctx.rep.variants else 'agent'}: the `config.toml` of its first "
        "seed, and how its other seeds' configs differ from it.",
        "",
    ]
    for agent in ctx.rep.agents:
        if agent not in configs:
            lines += [f"#### {label(agent)}", "", "No config.toml recorded.", ""]
            continue
        _, run = configs[agent]
        rel = run.path.relative_to(ctx.rep.folder)
        differ = _seed_differences(ctx.rep, agent)
        lines += [
            f"#### {label(agent)} (`{rel}/config.toml`)",
            "",
            "Other seeds differ in: " + (", ".join(f"`{k}`" for k in differ) or "nothing") + ".",
            "",
            "```toml",
            (run.path / "config.toml").read_text().rstrip(),
            "```",
            "",
        ]
    return lines


def _seed_differences(rep: Reproduction, agent: str) -> list[str]:
    """``section.field`` names whose values differ between the agent's recorded configs."""
    flat: list[dict[str, Any]] = []
    for run in rep.runs_of(agent, finished=False):
        if (run.path / "config.toml").is_file():
            data = _load_config(run.path).to_dict()
            flat.append(
                {f"{sec}.{k}": v for sec, fields in data.items() for k, v in fields.items()}
            )
    keys = sorted({k for f in flat for k in f})
    return [k for k in keys if len({repr(f.get(k)) for f in flat}) > 1]
