"""``uavnav train``: one agent, one seed or several, into a run folder; ``--resume``."""

from __future__ import annotations

import argparse
from pathlib import Path

from uavnav import config as C
from uavnav.api import prepare_run_folders
from uavnav.api.policies import seed_runs
from uavnav.api.runs import train_runs
from uavnav.cli.common import (
    UsageError,
    agent_option,
    config_options,
    parse_seeds,
    run_config,
)
from uavnav.cli.evaluate import gap_text
from uavnav.training.loop import seed_config


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav train``."""
    p = subparsers.add_parser(
        "train",
        help="train one agent on UAVNav-v0 and write a run folder",
        description=cmd_train.__doc__,
    )
    agent_option(p)
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="training episodes (train.episodes, default 5000)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the one seed of numpy, torch, the env and the buffer (train.seed, default 0)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="the run folder to write")
    p.add_argument(
        "--seeds",
        default=None,
        metavar="LIST",
        help="train these seeds (0,1,2 or 0-4) of the same config in one process, each "
        "bit-identical to its own single-seed run, into DIR/seed-S (overrides --seed)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="E",
        help="episodes between checkpoints (train.checkpoint_every, default 500; 0: final only)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        metavar="E",
        help="episodes between greedy held-out evaluations (train.eval_every, "
        "default 250; 0: final only)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace a run folder that already holds a run"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out (or the unfinished seed-S runs of --seeds in it) from "
        "its last resume point with its own config.toml; the result equals an uninterrupted run",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")
    config_options(p)
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    """Train one agent and write its run folder: config.toml, metrics.csv, evaluations.csv,
    TensorBoard events in tb/, checkpoints/ and summary.json."""
    if args.resume:
        return _resume_train(args)
    sets = list(args.set)
    for flag, key in (
        (args.episodes, "train.episodes"),
        (args.seed, "train.seed"),
        (args.checkpoint_every, "train.checkpoint_every"),
        (args.eval_every, "train.eval_every"),
    ):
        if flag is not None:
            sets.append(f"{key}={flag}")
    args.set = sets
    cfg = run_config(args, agent=args.agent)
    out = Path(args.out)
    if args.seeds is not None:
        seeds = parse_seeds(args.seeds)
        outs = [out / f"seed-{s}" for s in seeds]
    else:
        seeds, outs = [cfg.train.seed], [out]
    prepare_run_folders(outs, args.overwrite)
    results = train_runs(
        cfg, seeds, outs, progress=not args.no_progress, tensorboard=not args.no_tensorboard
    )
    stacked = len(seeds) > 1 and C.stacks_seeds(cfg.agent.name)  # a share of one process's time
    for seed, folder, result in zip(seeds, outs, results, strict=True):
        ev = result.final_evaluation
        print(
            f"{cfg.agent.name} seed {seed}: {result.episodes} episodes, "
            f"{result.env_steps} env steps in {result.wall_time:.0f} s"
            f"{' (its share of the stacked seeds)' if stacked else ''} "
            f"({result.env_steps / max(result.wall_time, 1e-9):,.0f} steps/s); held-out greedy: "
            f"success {ev.success_rate:.0%}, mean steps {ev.mean_steps:.1f}, "
            f"optimality gap {gap_text(ev.optimality_gap)}, collisions {ev.collision_rate:.0%}"
        )
        print(f"run folder: {folder}")
    return 0


def _resume_train(args: argparse.Namespace) -> int:
    """``uavnav train --resume --out DIR``: go on from the last resume point of the run in DIR,
    or of the unfinished ``seed-S`` runs in it (``--seeds``), stacked again."""
    given = [
        flag
        for flag, value in (
            ("--agent", args.agent),
            ("--episodes", args.episodes),
            ("--seed", args.seed),
            ("--seeds", args.seeds),
            ("--config", args.config),
            ("--set", args.set or None),
            ("--checkpoint-every", args.checkpoint_every),
            ("--eval-every", args.eval_every),
        )
        if value
    ]
    if given:
        raise UsageError(
            f"--resume continues with the run's own config.toml; drop {', '.join(given)}"
        )
    out = Path(args.out)
    runs = [out] if (out / "config.toml").is_file() else seed_runs(out) if out.is_dir() else []
    if not runs:
        raise UsageError(f"--resume: {out} holds no run (no config.toml)")
    unfinished = [run for run in runs if not (run / "summary.json").is_file()]
    if not unfinished:
        print(f"{out}: the run is finished; nothing to resume")
        return 0
    configs = [C.build(C.load_toml(run / "config.toml")) for run in unfinished]
    first = configs[0]
    for run, cfg in zip(unfinished, configs, strict=True):
        if seed_config(cfg, 0) != seed_config(first, 0):
            raise UsageError(
                f"--resume: {run} was run with another config than {unfinished[0]}; resume "
                "each with --resume --out on its own folder"
            )
    seeds = [cfg.train.seed for cfg in configs]
    results = train_runs(
        first,
        seeds,
        unfinished,
        progress=not args.no_progress,
        tensorboard=not args.no_tensorboard,
        resume=True,
    )
    for seed, run, result in zip(seeds, unfinished, results, strict=True):
        went_on = (
            f"resumed after episode {result.first_episode - 1}"
            if result.first_episode > 1
            else "no resume point yet, trained again from episode 1"
        )
        print(
            f"{first.agent.name} seed {seed}: {went_on}; {result.episodes} episodes done; "
            f"run folder: {run}"
        )
    return 0
