"""``results.json``, the numbers of every finished run of a report, and the comparison of a
reproduction with the reproductions kept inside its folder.

A reproduction ``DIR`` may hold others of the same agents in subfolders, each made by
``uavnav reproduce --preset OTHER --out DIR/NAME`` (e.g. ``DIR/defaults/``: the agents at their
defaults; ``DIR/paper-reward/``: the same configs on the paper's reward). ``DIR``'s report
compares them agent by agent, read from ``DIR/NAME/results.json`` alone, so a companion made
in another session (its run folders gone) still counts as long as that file is kept.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavnav.experiments.report.load import Reproduction, flat_config, label
from uavnav.experiments.report.markdown import _table
from uavnav.experiments.report.metrics import (
    BOOTSTRAP_REPS,
    SOLVED_AT,
    AgentStats,
    RunStats,
    _bound_text,
    _fmt,
    agent_stats,
)

RESULTS_FILE = "results.json"
#: fields of a run that a companion's config may differ in without it being worth saying
_SAME_RUN = {"train.seed"}


def results_dict(
    rep: Reproduction, agents: Mapping[str, AgentStats], configs: Mapping[str, dict[str, Any]]
) -> dict[str, Any]:
    """What ``results.json`` holds: the plan, and per group its agent, its config (that of its
    first run with one) and the numbers of each finished run."""
    meta = rep.meta
    return {
        "preset": meta.get("preset"),
        "about": meta.get("about", ""),
        "kind": rep.kind,
        "seeds": list(rep.seeds),
        "episodes": meta.get("episodes"),
        "solved_at": SOLVED_AT,
        "groups": {
            group: {
                "agent": rep.groups.get(group, {}).get("agent"),
                "config": configs.get(group),
                "runs": [dataclasses.asdict(r) for r in s.runs],
            }
            for group, s in agents.items()
        },
    }


@dataclass(frozen=True)
class Companion:
    """A reproduction inside another's folder, as its ``results.json`` records it."""

    name: str
    """Its subfolder."""
    about: str
    preset: str
    agents: dict[str, AgentStats]
    configs: dict[str, dict[str, Any]]


def _run_stats(row: Mapping[str, Any]) -> RunStats:
    """A :class:`RunStats` back from JSON (``null`` is NaN in a float field)."""
    values = {}
    for f in dataclasses.fields(RunStats):
        value = row.get(f.name)
        values[f.name] = math.nan if value is None and f.type == "float" else value
    return RunStats(**values)


def read_companions(folder: Path, reps: int = BOOTSTRAP_REPS) -> list[Companion]:
    """The reproductions in ``folder``'s subfolders (those with a results.json), by name."""
    found = []
    for path in sorted(folder.glob(f"*/{RESULTS_FILE}")):
        try:
            data = json.loads(path.read_text())
            groups = data["groups"]
            rows = {g: [_run_stats(r) for r in info.get("runs", [])] for g, info in groups.items()}
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(
                f"{path}: not a results.json that uavnav wrote ({type(exc).__name__}: {exc}); "
                "rebuild it with uavnav plot on its folder, or remove it"
            ) from None
        found.append(
            Companion(
                path.parent.name,
                data.get("about") or "",
                data.get("preset") or "?",
                {g: agent_stats(g, runs, reps) for g, runs in rows.items()},
                {g: info.get("config") or {} for g, info in groups.items()},
            )
        )
    return found


def _differences(ours: Mapping[str, Any] | None, theirs: Mapping[str, Any] | None) -> list[str]:
    if not ours or not theirs:
        return []
    a, b = flat_config(ours), flat_config(theirs)
    keys = sorted((set(a) | set(b)) - _SAME_RUN)
    return [k for k in keys if a.get(k) != b.get(k)]


def _row(agent: str, runs: str, s: AgentStats) -> list[str]:
    if not s.n:
        return [label(agent), runs, "0"] + ["n/a"] * 5
    solve = [_fmt(s.solve_env_steps, 0), _fmt(s.solve_wall, 0)] if s.solved else ["never", "never"]
    return [
        label(agent),
        runs,
        str(s.n),
        _fmt(s.heldout_success, percent=True),
        _bound_text(s),
        f"{s.solved} of {s.n}",
        *solve,
    ]


def section_companions(
    agents: Mapping[str, AgentStats],
    configs: Mapping[str, dict[str, Any]],
    companions: list[Companion],
) -> list[str]:
    """One section per companion: each agent's runs here against its runs there."""
    lines: list[str] = []
    for c in companions:
        heading = f"## Compared with `{c.name}/`" + (f": {c.about}" if c.about else "")
        lines += [
            heading,
            "",
            f"The runs of preset `{c.preset}` in `{c.name}/` (read from its `{RESULTS_FILE}`) "
            f"against this report's runs, agent by agent: final held-out success, episodes to "
            f"the bound, and the seeds whose held-out success reached {SOLVED_AT:.0%} with the "
            "env steps and wall seconds until then (never-solving seeds counted with their whole "
            "run). IQM [95% percentile-bootstrap CI over seeds].",
            "",
        ]
        rows, notes = [], []
        shared = [a for a in agents if a in c.agents]
        for agent in shared + [a for a in c.agents if a not in agents]:
            if agent in agents:
                rows.append(_row(agent, "this report", agents[agent]))
            if agent in c.agents:
                rows.append(_row(agent, f"`{c.name}/`", c.agents[agent]))
            diff = _differences(configs.get(agent), c.configs.get(agent))
            if diff:
                shown = ", ".join(f"`{k}`" for k in diff[:8])
                more = f" and {len(diff) - 8} more" if len(diff) > 8 else ""
                notes.append(f"{label(agent)}: the configs differ in {shown}{more}.")
        lines += _table(
            [
                "agent",
                "runs",
                "seeds",
                "held-out success",
                "episodes to bound",
                f"solved (>= {SOLVED_AT:.0%})",
                "env steps to solve",
                "wall s to solve",
            ],
            rows,
        )
        lines.append("")
        if notes:
            lines += [f"- {n}" for n in notes] + [""]
    return lines
