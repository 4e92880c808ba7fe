"""``uavnav tune``: an Optuna study of one agent's settings under a fixed budget."""

from __future__ import annotations

import argparse

from uavnav.api import read_config_file
from uavnav.cli.common import (
    check_job_options,
    chosen_backend,
    job_options,
    parse_seeds,
)
from uavnav.experiments.storage import storage_errors
from uavnav.experiments.tune import prepare, tune
from uavnav.experiments.tune_report import write_tuning_report


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav tune``."""
    p = subparsers.add_parser(
        "tune",
        help="tune one agent's settings with Optuna (the same budget for every agent)",
        description=cmd_tune.__doc__,
    )
    p.add_argument(
        "--agent",
        required=True,
        metavar="AGENT",
        help="the agent to tune (dqn, double_dqn, noisy_dqn, improved_noisy_dqn, sb3_ppo, "
        "sb3_dqn, sb3_qrdqn)",
    )
    p.add_argument(
        "--max-trials",
        "--trials",
        dest="trials",
        type=int,
        default=24,
        help="finished (completed or pruned) trials the study runs to at most (default 24; "
        "protocol v2: 72, cut to 32 by its compute budget, docs/tuning.md); rerun with more to "
        "extend it",
    )
    p.add_argument(
        "--min-gain",
        type=float,
        default=0.0,
        metavar="G",
        help="stop the search once the expected best score of its trials (Dodge et al. 2019) "
        "gains less than G over the last doubling of trials (default 0: run to --max-trials; "
        "protocol v2: 0.02)",
    )
    p.add_argument(
        "--min-trials",
        type=int,
        default=16,
        metavar="N",
        help="finished trials before --min-gain may stop the search (default 16)",
    )
    p.add_argument(
        "--validation-seeds",
        default="",
        metavar="LIST",
        help="seeds no trial trains on: the search's top 3 trials are re-scored on them and "
        "best.toml is the best of those (default: none, best.toml is the search's best; "
        "protocol v2: 3 seeds)",
    )
    p.add_argument(
        "--episodes", type=int, default=5000, help="the episode budget of a trial (default 5000)"
    )
    p.add_argument(
        "--seeds", default="0,1", metavar="LIST", help="tuning seeds of every trial (default 0,1)"
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="the tuning folder: study.log, AGENT/best.toml, AGENT/trials/, report.md",
    )
    p.add_argument(
        "--space",
        default=None,
        metavar="TOML",
        help="the search space (default: the agent's packaged one, uavnav/configs/spaces/)",
    )
    p.add_argument(
        "--storage",
        default=None,
        metavar="URL",
        help="where the study lives (default DIR/study.log, Optuna's journal file): "
        'sqlite:///FILE, postgresql://USER:PASS@HOST:PORT/DB (pip install "uavnav[database]") '
        "or mysql+pymysql://... (every worker given the same URL joins the study), or "
        "journal:FILE; the password is shown as ***",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=250,
        metavar="N",
        help="episodes between the held-out evaluations that score and prune (default 250; "
        "a study of fewer episodes evaluates once, at the end of each trial)",
    )
    p.add_argument(
        "--eval-maps", type=int, default=30, help="held-out maps per evaluation (default 30)"
    )
    p.add_argument(
        "--pruner",
        choices=("none", "late", "median", "halving"),
        default="none",
        help="none: every trial runs to the end (default: the replay of the study of record in "
        "docs/tuning.md found no pruner that is safe and saves anything); late: stop a trial "
        "clearly below the 25th percentile of the completed trials at the same episode, in the "
        "second half of the budget, a tie not being worse; median: below the median after the "
        "first fifth; halving: successive halving",
    )
    p.add_argument(
        "--startup-trials",
        type=int,
        default=8,
        metavar="N",
        help="random trials before TPE starts modelling (default 8)",
    )
    p.add_argument(
        "--sampler-seed", type=int, default=0, metavar="S", help="seed of the sampler (default 0)"
    )
    job_options(p)
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    """Tune one agent's settings: an Optuna study (seeded TPE, a pruner fed by the held-out
    evaluations) whose every trial trains the sampled config on the tuning seeds for the episode
    budget. Writes DIR/AGENT/best.toml (a config train --config reads) and DIR/report.md with
    every agent's study in the folder. Rerunning continues the study; a killed trial is run
    again."""
    with storage_errors(args.storage):  # the password of --storage masked in every error
        return _tune(args)


def _tune(args: argparse.Namespace) -> int:
    check_job_options(args)
    study = prepare(
        args.agent,
        args.out,
        trials=args.trials,
        episodes=args.episodes,
        seeds=parse_seeds(args.seeds),
        space=args.space,
        storage=args.storage,
        eval_every=args.eval_every,
        eval_maps=args.eval_maps,
        pruner=args.pruner,
        startup_trials=args.startup_trials,
        sampler_seed=args.sampler_seed,
        config=read_config_file(args.config, args.agent) if args.config else None,
        overrides=args.set,
        validation_seeds=parse_seeds(args.validation_seeds) if args.validation_seeds else (),
        min_gain=args.min_gain,
        min_trials=args.min_trials,
    )
    backend = chosen_backend(args) if args.backend == "ray" or args.workers else None
    result = tune(study, backend=backend, progress=not args.no_progress)
    report = write_tuning_report(study.folder, study.storage_url)
    best = result["best"]
    print(
        f"tune {args.agent}: {result['finished']} of {args.trials} trials finished "
        f"({result['pruned']} pruned), {result['episodes_trained']:,} episodes trained"
    )
    if result["stopped"] is not None:
        rule = result["stopped"]
        why = "the trial count" if rule["rule"] == "max-trials" else "the expected best's gain"
        gain = "" if rule["gain"] is None else f" (gain over the last doubling {rule['gain']:.3f})"
        print(f"stopped by {why} at {rule['trials']} trials{gain}")
    if best is not None:
        if not result["chosen_on_validation"]:  # its score on the tuning seeds
            shown, on, also = {**best.user_attrs, "value": best.value}, "the tuning seeds", ""
        else:  # chosen on the validation seeds: their score, the search's beside it
            shown, on = result["validations"][best.number], "the validation seeds"
            also = f"; {best.value:.4f} on the tuning seeds"
        print(
            f"chosen: trial {best.number}, score {shown['value']:.4f} on {on} (success area "
            f"{shown['success_auc']:.3f}, final success {shown['final_success']:.0%}{also}); "
            f"config: {study.agent_dir / 'best.toml'}"
        )
    print(f"report: {report}")
    return 0
