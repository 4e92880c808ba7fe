"""``uavnav reproduce`` (the paper's experiment from a preset), ``uavnav sweep`` (a grid of
settings x seeds) and ``uavnav plot`` (their reports and figures, or a run's curves)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavnav import config as C
from uavnav.api import read_config_file
from uavnav.api.policies import seed_runs
from uavnav.cli.common import (
    AGENT_CHOICES,
    UsageError,
    check_job_options,
    chosen_backend,
    job_options,
    parse_seeds,
)
from uavnav.experiments.presets import preset_names
from uavnav.experiments.report import write_report
from uavnav.experiments.reproduce import check_plan, load_preset, reproduce
from uavnav.experiments.sweep import parse_grid, sweep_preset
from uavnav.experiments.tune_report import write_tuning_report


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav reproduce``, ``uavnav sweep`` and ``uavnav plot``."""
    p = subparsers.add_parser(
        "reproduce",
        help="run the paper's experiment (agents x seeds x episodes) and write its report",
        description=cmd_reproduce.__doc__,
    )
    p.add_argument(
        "--preset",
        default="quick",
        metavar="NAME",
        help=f"a bundled preset ({', '.join(preset_names())}) or a preset .toml file "
        "(default quick)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="the reproduction folder")
    p.add_argument(
        "--seeds", default=None, metavar="LIST", help="replace the preset's seeds (0,1,2 or 0-4)"
    )
    p.add_argument(
        "--episodes", type=int, default=None, help="replace the preset's episodes per run"
    )
    p.add_argument(
        "--agents",
        default=None,
        metavar="LIST",
        help="replace the preset's agents (comma-separated names); for a preset with "
        "[variants] (ablation), run only these of its groups",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override a config field for every group (repeatable; a variant's own settings win)",
    )
    job_options(p, config=False)
    p.set_defaults(func=cmd_reproduce)

    p = subparsers.add_parser(
        "sweep",
        help="train one agent over a grid of settings x seeds, locally or on a Ray cluster",
        description=cmd_sweep.__doc__,
    )
    p.add_argument("--agent", choices=AGENT_CHOICES, required=True, help="the agent to sweep")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        required=True,
        metavar="SECTION.FIELD=V1,V2,...",
        help="a config field and its values (repeatable: the sweep is the Cartesian product; "
        "values read like --set values, split at commas), e.g. "
        "--grid agent.noise_reset_every=1,10,40 --grid agent.lr=1e-4,3e-4",
    )
    p.add_argument(
        "--seeds",
        default="0",
        metavar="LIST",
        help="seeds of every point (0,1,2 or 0-4; default 0)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per run (default: train.episodes of --config, else 5000)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="the sweep folder")
    job_options(p)
    p.set_defaults(func=cmd_sweep)

    p = subparsers.add_parser(
        "plot",
        help="draw a run's learning curves, or rebuild a reproduction's figures and report",
        description=cmd_plot.__doc__,
    )
    p.add_argument(
        "folder",
        metavar="DIR",
        help="a folder written by uavnav reproduce, sweep or tune, or a run folder (or the "
        "seed-S folders) written by uavnav train",
    )
    p.set_defaults(func=cmd_plot)


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Run the groups (agents, or a preset's variants) x seeds x episodes of a preset in
    parallel (local worker processes or Ray tasks) and write DIR/report.md with its figures.
    Rerunning on the same folder skips finished runs."""
    check_job_options(args)
    seeds = parse_seeds(args.seeds) if args.seeds is not None else None
    agents = None
    if args.agents is not None:
        agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    preset = load_preset(args.preset, seeds=seeds, episodes=args.episodes, agents=agents)
    check_plan(preset, args.set)  # bad overrides fail here, before any work
    return _run_plan(args, preset, chosen_backend(args), "reproduce")


def cmd_sweep(args: argparse.Namespace) -> int:
    """Train one agent on every point of a grid of settings (the Cartesian product of the
    --grid options) x seeds, each point a run group DIR/runs/POINT/seed-S/, on local worker
    processes or Ray tasks, and write DIR/report.md ranking the points. Rerunning on the same
    folder skips finished points and resumes interrupted ones."""
    check_job_options(args)
    seeds = parse_seeds(args.seeds)
    sections = read_config_file(args.config, args.agent) if args.config else {}
    episodes = args.episodes
    if episodes is None:
        episodes = (sections.get("train") or {}).get("episodes", C.TrainConfig.episodes)
    axes = parse_grid(args.grid)
    preset = sweep_preset(args.agent, axes, seeds, episodes, sections, args.set)
    backend = chosen_backend(args)
    points, seeds = len(preset.groups), len(preset.seeds)
    print(
        f"sweep: {points} point{'s' * (points != 1)} x {seeds} seed{'s' * (seeds != 1)} x "
        f"{preset.episodes} episodes of {args.agent} on the {backend.name} backend"
    )
    return _run_plan(args, preset, backend, "sweep")


def _run_plan(args: argparse.Namespace, preset, backend, name: str) -> int:
    """Run a reproduction or sweep plan into ``args.out``, then say where its report is."""
    command = "uavnav " + " ".join(sys.argv[1:]) if sys.argv[1:] else f"uavnav {name}"
    report = reproduce(
        args.out,
        preset,
        command=command,
        overrides=args.set,
        progress=not args.no_progress,
        backend=backend,
    )
    print(f"report: {report}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Rebuild DIR/report.md and DIR/figures/ from DIR/reproduce.json and DIR/runs/ only (a
    reproduction, sweep or tuning folder); or draw a run folder's learning curves (return,
    steps and success moving averages, held-out success) into DIR/figures/, one line per seed
    for a train --seeds folder."""
    folder = Path(args.folder)
    if (folder / "study.log").is_file():  # a tuning folder
        print(f"report: {write_tuning_report(folder)}")
        return 0
    if (folder / "reproduce.json").is_file():
        print(f"report: {write_report(folder)}")
        return 0
    runs = [folder] if (folder / "config.toml").is_file() else seed_runs(folder)
    runs = [r for r in runs if (r / "metrics.csv").is_file()]
    if not runs:
        raise UsageError(
            f"{folder}: not a reproduction folder (no reproduce.json), a tuning folder (no "
            "study.log) or a run folder (no config.toml and metrics.csv)"
        )
    # matplotlib is slow to import: only to draw
    from uavnav.experiments.plots import write_run_figures

    print(f"learning curves: {write_run_figures(folder, runs)}")
    return 0
