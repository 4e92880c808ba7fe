"""The report put together: read a reproduction folder, compute its statistics and verdicts,
draw the figures and write report.md from the sections."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uavnav import config as C
from uavnav.experiments.compare import compare_groups
from uavnav.experiments.report.architecture import figure_architecture
from uavnav.experiments.report.claims import judge_claims
from uavnav.experiments.report.companions import (
    RESULTS_FILE,
    read_companions,
    results_dict,
    section_companions,
)
from uavnav.experiments.report.comparisons import solve_comparisons
from uavnav.experiments.report.figures import (
    FIGURES,
    GENERALISATION_FIGURE,
    PROFILE_FIGURE,
    figure_curves,
    figure_generalisation_groups,
    figure_heldout,
    figure_map,
    figure_profiles,
)
from uavnav.experiments.report.load import (
    IMPROVED,
    Reproduction,
    Run,
    _load_config,
    label,
    read_reproduction,
)
from uavnav.experiments.report.markdown import (
    _Context,
    _section_claims,
    _section_comparison,
    _section_figures,
    _section_generalisation,
    _section_reproduce,
    _section_results,
    _section_unfinished,
    _summary_comparison,
)
from uavnav.experiments.report.metrics import (
    BOOTSTRAP_REPS,
    CONFIDENCE,
    _count,
    _duration,
    _generalisation,
    agent_stats,
    oracle_reference,
    run_stats,
)
from uavnav.files import atomic_write_text, json_text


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


def git_commit() -> str:
    """The git commit of the uavnav sources that run this, ``+ local changes`` when its
    tracked sources differ from it; ``unknown`` outside a git checkout."""
    import subprocess

    src = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "-C", str(src), "diff", "--quiet", "HEAD", "--", "."],
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head.stdout.strip() + (" + local changes" if dirty.returncode == 1 else "")


def write_report(
    folder: str | os.PathLike, reps: int = BOOTSTRAP_REPS, command: str | None = None
) -> Path:
    """Write ``folder/report.md`` and its figures under ``folder/figures/`` from the folder's
    reproduce.json and run folders alone; returns the report's path. ``command``: the command
    that wrote it, as the report records it (default ``uavnav plot FOLDER``)."""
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
    group_configs = {g: cfg.to_dict() for g, (cfg, _) in configs.items()}
    atomic_write_text(
        rep.folder / RESULTS_FILE, json_text(results_dict(rep, agents, group_configs))
    )
    companions = read_companions(rep.folder, reps)
    verdicts, comparisons = [], []
    if rep.variants:
        comparisons = compare_groups(
            {g: s.runs for g, s in agents.items()},
            rep.reference,
            {g: info.get("removes") for g, info in rep.groups.items()},
            CONFIDENCE,
            reps,
        )
    else:
        verdicts = judge_claims(agents, bound, max_steps, oracle.optimal_return if oracle else None)

    # Fig. 2: the Improved network if a group trained it, else the network the reference group
    # trained; none for a report of external baselines only (their networks are SB3's)
    arch_group = _improved_group(rep, configs)
    if arch_group is None and ref_agent is not None and not C.is_sb3(ref_cfg.agent.name):
        arch_group = ref_agent
    figure_map(ref_cfg, figures / FIGURES["map"], ref_source)
    if arch_group is not None:
        arch_cfg, arch_run = configs[arch_group]
        arch_source = f"config of runs/{arch_group}/{arch_run.path.name}"
        _, layers, total = figure_architecture(
            arch_cfg, figures / FIGURES["architecture"], arch_source
        )
        arch_source = f"{label(arch_cfg.agent.name)} network ({arch_source})"
    else:
        (figures / FIGURES["architecture"]).unlink(missing_ok=True)
        layers, total, arch_source = None, 0, ""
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
    figure_profiles(rep, agents, figures / PROFILE_FIGURE, reps)
    solve_reference = rep.reference if rep.variants else IMPROVED
    solve = solve_comparisons(agents, solve_reference, reps) if solve_reference else []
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
        solve,
        solve_reference,
        {"command": command or f"uavnav plot {folder}", "commit": git_commit()},
    )
    companion_lines = section_companions(agents, group_configs, companions)
    out = rep.folder / "report.md"
    atomic_write_text(out, render_markdown(ctx, configs, companion_lines))
    return out


def render_markdown(
    ctx: _Context, configs: Mapping[str, tuple[Any, Run]], companions: Sequence[str] = ()
) -> str:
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
    lines += companions
    lines += _section_unfinished(ctx)
    lines += _section_reproduce(ctx, configs)
    return "\n".join(lines).rstrip() + "\n"
