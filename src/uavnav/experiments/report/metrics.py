"""Per-run statistics from the run folders' CSV and JSON files, their aggregates over seeds,
and the numbers written as text."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavnav.experiments import stats
from uavnav.experiments.compare import BOOTSTRAP_REPS, CONFIDENCE
from uavnav.experiments.generalisation import read_generalisation
from uavnav.experiments.report.load import Reproduction, Run
from uavnav.experiments.stats import Interval
from uavnav.training.evaluate import held_out_maps

TOLERANCE = 0.5
"""Steps above the shortest path that still count as reaching it (the bound + 0.5)."""
NEAR_LIMIT_MARGIN = 2
"""'Near 40 steps' means at least T_max - 2 steps."""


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
    "solve_episodes",
    "solve_env_steps",
    "solve_wall",
)
#: the held-out success rate at which a run counts as solving the task (time to solve)
SOLVED_AT = 0.95
#: a run that solved and later falls below this held-out success rate has collapsed
COLLAPSED_BELOW = 0.5


@dataclass(frozen=True)
class RunStats:
    """The numbers of one finished run (see :mod:`uavnav.experiments.report` for each)."""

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
    solve_episode: int | None = None
    """First held-out evaluation at >= SOLVED_AT success: its episode; None: never."""
    solve_env_steps: float = float("nan")
    """Env steps at that evaluation; the run's total for a run that never got there."""
    solve_wall: float = float("nan")
    """The run's wall time at that evaluation (metrics.csv); its total for a run that never got
    there."""
    collapsed: bool | None = None
    """Solved, then a later held-out evaluation below COLLAPSED_BELOW success; None: unknown
    (a results.json written before this was recorded)."""

    @property
    def episodes_to_bound(self) -> float:
        """The episode of the bound, censored at ``episodes + 1`` for a run that never got there."""
        return float(self.bound_episode if self.bound_episode is not None else self.episodes + 1)

    @property
    def solve_episodes(self) -> float:
        """The episode of the first solving evaluation, censored at ``episodes + 1``."""
        return float(self.solve_episode if self.solve_episode is not None else self.episodes + 1)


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
        **_time_to_solve(run, m),
    )


def _time_to_solve(run: Run, m: dict[str, np.ndarray]) -> dict[str, Any]:
    """The first held-out evaluation at >= SOLVED_AT success: episode, env steps, wall time
    (the run's end for a run that never got there)."""
    ev = stats.read_evaluations(run.path)
    rates = ev.get("success_rate", np.zeros(0))
    hit = np.nonzero(rates >= SOLVED_AT)[0]
    if not hit.size:
        return {
            "solve_env_steps": float(m["env_steps"][-1]),
            "solve_wall": float(m["wall_time"][-1]),
            "collapsed": False,
        }
    episode = int(ev["episode"][hit[0]])
    row = np.nonzero(m["episode"] == episode)[0]
    return {
        "solve_episode": episode,
        "solve_env_steps": float(ev["env_steps"][hit[0]]),
        "solve_wall": float(m["wall_time"][row[0]]) if row.size else float("nan"),
        "collapsed": stats.collapsed(rates, SOLVED_AT, COLLAPSED_BELOW),
    }


def _number(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) else float("nan")


@dataclass(frozen=True)
class AgentStats:
    """An agent's finished runs and their aggregates over seeds (IQM, 95% percentile-bootstrap
    CI over seeds)."""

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
    solve_episodes: Interval | None = None
    solve_env_steps: Interval | None = None
    solve_wall: Interval | None = None
    solved: int = 0
    """Seeds with a held-out evaluation at >= SOLVED_AT success."""
    solve_mean: Interval | None = None
    """Mean episodes to solve (censored seeds at episodes + 1) [95% bootstrap CI]."""
    collapsed: int | None = None
    """Seeds that solved and later fell below COLLAPSED_BELOW held-out success; None: unknown
    for some seed."""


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
        solved=sum(r.solve_episode is not None for r in runs),
        solve_mean=stats.mean_interval([r.solve_episodes for r in runs], CONFIDENCE, reps),
        collapsed=(
            None if any(r.collapsed is None for r in runs) else sum(bool(r.collapsed) for r in runs)
        ),
        runs=tuple(runs),
        **dict(zip(METRICS, intervals, strict=True)),
    )


# ====================================================================== generalisation
def _generalisation(rep: Reproduction, reps: int) -> dict[str, list[dict[str, Any]]]:
    """Group -> one row per obstacle count over the group's finished runs that hold a
    generalisation.json: seeds, mean success [95% CI], mean gap to the oracle, oracle
    success."""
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


# ====================================================================== the numbers as text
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
