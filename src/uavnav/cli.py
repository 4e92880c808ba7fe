"""The ``uavnav`` command.

Bad input ends in one line on stderr naming the problem and exit code 2, never a traceback
(set ``UAVNAV_DEBUG=1`` to see the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

EXIT_USAGE = 2


class UsageError(ValueError):
    """Bad input from the command line: reported in one line, exit code 2. A ValueError, so
    that ``python -m uavnav.cli`` (this module loaded twice, as ``__main__`` too) reports one
    raised by :mod:`uavnav.cli_policies` alike."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _run_config(args: argparse.Namespace, agent: str | None = None):
    """The RunConfig from ``--config`` (a preset's run tables too) and ``--set`` (and
    ``--agent``), validated."""
    from uavnav import config as C
    from uavnav.api import read_config_file

    data = read_config_file(args.config, agent) if getattr(args, "config", None) else {}
    return C.build(data, list(args.set), agent=agent)


def _make_env(env_config, **kwargs: Any):
    import gymnasium as gym

    import uavnav  # noqa: F401  (registers the env)

    return gym.make("uavnav/UAVNav-v0", config=env_config, **kwargs).unwrapped


def cmd_map(args: argparse.Namespace) -> int:
    """Draw the map of one episode (the paper's Fig. 1) with the oracle's optimal path."""
    from uavnav import oracle

    env = _make_env(_run_config(args).env, render_mode="ansi")
    env.reset(seed=args.seed)
    solution = oracle.solve_env(env, gamma=args.gamma)
    cfg = env.config
    print(
        f"map seed {args.seed}: {cfg.grid_size}x{cfg.grid_size}, "
        f"{len(env.fixed_obstacles)} fixed + {len(env.random_obstacles)} random obstacles "
        f"{env.random_obstacles}"
    )
    print(f"shortest path (BFS): {env.shortest_path} steps")
    outcome = "reaches the goal" if solution.success else "does not reach the goal"
    print(
        f"oracle optimal policy (gamma={args.gamma}): {outcome} in {solution.steps} steps, "
        f"return {solution.episode_return:.3f} (discounted {solution.discounted_return:.3f})"
    )
    if args.ascii:
        from uavnav.env.render import ascii_map

        print(
            ascii_map(
                cfg.grid_size,
                env.fixed_obstacles,
                env.random_obstacles,
                cfg.start,
                cfg.goal,
                uav=None,
                path=solution.path,
            ),
            end="",
        )
    if args.out:
        from uavnav.plots import plot_map, save_figure

        a = cfg.grid_size
        fig = plot_map(
            cfg,
            env.fixed_obstacles,
            env.random_obstacles,
            env.tables.signal.reshape(a, a),
            path=solution.path,
            title=f"UAVNav-v0, map seed {args.seed}: oracle path "
            f"{solution.steps} steps, return {solution.episode_return:.1f}",
        )
        out = save_figure(fig, args.out)
        print(f"figure written to {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="uavnav",
        description=(
            "UAV trajectory optimisation via Improved Noisy DQN: the UAVNav-v0 environment, "
            "its exact oracle, and the agents."
        ),
    )
    from uavnav import __version__
    from uavnav import cli_policies as P  # evaluate, enjoy, export
    from uavnav.experiments.presets import preset_names

    parser.add_argument("--version", action="version", version=f"uavnav {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, parser_class=_Parser, metavar="COMMAND"
    )

    p = sub.add_parser(
        "map",
        help="draw an episode's map (Fig. 1) with the oracle's optimal path",
        description=cmd_map.__doc__,
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the episode whose random obstacles are drawn (default 0)",
    )
    p.add_argument(
        "--out",
        metavar="PNG",
        default=None,
        help="write the figure here (PNG); without it, only text is printed",
    )
    p.add_argument(
        "--ascii", action="store_true", help="also print the text map with the optimal path as '*'"
    )
    p.add_argument(
        "--gamma",
        type=float,
        default=0.99,
        help="discount factor the oracle optimises (default 0.99)",
    )
    _config_options(p)
    p.set_defaults(func=cmd_map)

    p = sub.add_parser(
        "train",
        help="train one agent on UAVNav-v0 and write a run folder",
        description=cmd_train.__doc__,
    )
    p.add_argument(
        "--agent",
        choices=AGENT_CHOICES,
        default=None,
        help="which agent (default: agent.name of --config, else improved_noisy_dqn)",
    )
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
    _config_options(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate",
        help="score a run, an exported policy, an SB3 model or a function on held-out maps "
        "against the oracle",
        description=P.evaluate_command.__doc__,
    )
    p.add_argument(
        "run",
        metavar="DIR",
        nargs="?",
        default=None,
        help="a run folder written by uavnav train, a folder of seed-S run folders "
        "(train --seeds: one table per seed and their mean), a policy file written by "
        "uavnav export, or an SB3 .zip",
    )
    p.add_argument(
        "--policy",
        default=None,
        metavar="MODULE:FUNCTION",
        help="evaluate FUNCTION(obs) -> action of MODULE (imported as python -m would, from "
        "the current folder), or of a file: path/to/file.py:FUNCTION",
    )
    p.add_argument(
        "--sb3",
        default=None,
        metavar="ZIP",
        help="evaluate a Stable-Baselines3 model file's deterministic policy",
    )
    p.add_argument(
        "--algo",
        default=None,
        choices=("ppo", "a2c", "dqn", "qrdqn", "trpo"),
        help="the algorithm of the SB3 model (default: read from the file)",
    )
    p.add_argument("--maps", type=int, default=100, help="held-out maps (default 100)")
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the held-out maps (default: the run's train.eval_seed, else 10000)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="with --policy, --sb3 or a file: change the env, e.g. --set env.n_random=8 "
        "(repeatable; a run folder is evaluated on its own env)",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="PT",
        help="checkpoint to evaluate (default: DIR/checkpoints/final.pt, final.zip for SB3)",
    )
    p.add_argument(
        "--render",
        default=None,
        metavar="PNG",
        help="draw the greedy trajectories on the first held-out maps into this PNG",
    )
    p.add_argument(
        "--n-random",
        default=None,
        metavar="LIST",
        help="generalisation: evaluate on held-out maps with each of these numbers of random "
        "obstacles (e.g. 6,10,14,18; only reachability of the goal is required) and write "
        "DIR/generalisation.json and DIR/generalisation.png; needs a run trained with "
        "env.obs_mode=grid",
    )
    p.set_defaults(func=P.evaluate_command)

    p = sub.add_parser(
        "enjoy",
        help="watch one episode of a run's greedy policy on a held-out map (text or GIF)",
        description=P.enjoy_command.__doc__,
    )
    p.add_argument(
        "run",
        metavar="DIR",
        help="a run folder, a policy file written by uavnav export, or an SB3 .zip",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the map is the first that an env seeded S draws (default: the run's "
        "train.eval_seed, the first map its evaluations score; else 10000)",
    )
    p.add_argument(
        "--gif", default=None, metavar="GIF", help="write an animated GIF here instead of text"
    )
    p.add_argument(
        "--fps", type=float, default=4.0, help="frames per second of the GIF and the terminal (4)"
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="PT",
        help="the checkpoint to watch (default: DIR/checkpoints/final.pt, final.zip for SB3)",
    )
    p.set_defaults(func=P.enjoy_command)

    p = sub.add_parser(
        "export",
        help="write a run's greedy policy to one file that loads without the run folder",
        description=P.export_command.__doc__,
    )
    p.add_argument("run", metavar="DIR", help="a run folder written by uavnav train")
    p.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="the file to write: model.pt for our agents, model.zip for an SB3 baseline",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="PT",
        help="the checkpoint to export (default: DIR/checkpoints/final.pt, final.zip for SB3)",
    )
    p.set_defaults(func=P.export_command)

    p = sub.add_parser(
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
    _backend_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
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
    _backend_options(p)
    _config_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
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

    p = sub.add_parser(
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
    _backend_options(p)
    _config_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser(
        "config",
        help="show an agent's resolved config: every field, its value and what it is",
        description="Inspect configs.",
    )
    config_sub = p.add_subparsers(
        dest="config_command", required=True, parser_class=_Parser, metavar="ACTION"
    )
    p = config_sub.add_parser(
        "show",
        help="every field of every section, its value and its doc line, as TOML",
        description=cmd_config_show.__doc__,
    )
    p.add_argument(
        "--agent",
        choices=AGENT_CHOICES,
        default=None,
        help="which agent (default: agent.name of --config, else improved_noisy_dqn)",
    )
    _config_options(p)
    p.set_defaults(func=cmd_config_show)
    return parser


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Run the groups (agents, or a preset's variants) x seeds x episodes of a preset in
    parallel (local worker processes or Ray tasks) and write DIR/report.md with its figures.
    Rerunning on the same folder skips finished runs."""
    from uavnav.experiments.reproduce import check_plan, load_preset

    _check_backend_options(args)
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes: must be at least 1, got {args.episodes}")
    seeds = _parse_seeds(args.seeds) if args.seeds is not None else None
    agents = None
    if args.agents is not None:
        agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    preset = load_preset(args.preset, seeds=seeds, episodes=args.episodes, agents=agents)
    check_plan(preset, args.set)  # bad overrides fail here, before any work
    return _run_plan(args, preset, _backend(args), "reproduce")


def cmd_sweep(args: argparse.Namespace) -> int:
    """Train one agent on every point of a grid of settings (the Cartesian product of the
    --grid options) x seeds, each point a run group DIR/runs/POINT/seed-S/, on local worker
    processes or Ray tasks, and write DIR/report.md ranking the points. Rerunning on the same
    folder skips finished points and resumes interrupted ones."""
    from uavnav import config as C
    from uavnav.api import read_config_file
    from uavnav.experiments.sweep import parse_grid, sweep_preset

    _check_backend_options(args)
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes: must be at least 1, got {args.episodes}")
    seeds = _parse_seeds(args.seeds)
    sections = read_config_file(args.config, args.agent) if args.config else {}
    episodes = args.episodes
    if episodes is None:
        episodes = (sections.get("train") or {}).get("episodes", C.TrainConfig.episodes)
    axes = parse_grid(args.grid)
    preset = sweep_preset(args.agent, axes, seeds, episodes, sections, args.set)
    backend = _backend(args)
    points, seeds = len(preset.groups), len(preset.seeds)
    print(
        f"sweep: {points} point{'s' * (points != 1)} x {seeds} seed{'s' * (seeds != 1)} x "
        f"{preset.episodes} episodes of {args.agent} on the {backend.name} backend"
    )
    return _run_plan(args, preset, backend, "sweep")


def _run_plan(args: argparse.Namespace, preset, backend, name: str) -> int:
    """Run a reproduction or sweep plan into ``args.out``, then say where its report is."""
    from uavnav.experiments.reproduce import reproduce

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


def _backend_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: worker processes on this machine (default); ray: Ray tasks on the cluster "
        "at --address, or on a local Ray instance (the output folder must be on a filesystem "
        "every node shares, and uavnav installed on every node)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="jobs at once: local worker processes, or the CPUs of a local Ray instance "
        "(default: one per core; on a Ray cluster, its CPUs / --cpus-per-trial)",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: the Ray cluster to join (e.g. ray://head:10001 or auto)",
    )
    p.add_argument(
        "--cpus-per-trial",
        type=float,
        default=None,
        metavar="C",
        help="with --backend ray: CPUs each job (one run, or a batch of seeds) reserves "
        "(default 1)",
    )


def _check_backend_options(args: argparse.Namespace) -> None:
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be at least 1, got {args.workers}")
    if args.cpus_per_trial is not None and not args.cpus_per_trial > 0:
        raise UsageError(f"--cpus-per-trial: must be positive, got {args.cpus_per_trial}")


def _backend(args: argparse.Namespace):
    from uavnav.experiments.backends import make_backend

    return make_backend(args.backend, args.workers, args.address, args.cpus_per_trial)


def _storage_masked(command):
    """``command``'s errors with the password of ``--storage`` masked (a database error as one
    line naming --storage)."""
    import functools

    @functools.wraps(command)
    def run(args: argparse.Namespace) -> int:
        from uavnav.experiments.storage import storage_errors

        with storage_errors(args.storage):
            return command(args)

    return run


@_storage_masked
def cmd_tune(args: argparse.Namespace) -> int:
    """Tune one agent's settings: an Optuna study (seeded TPE, a pruner fed by the held-out
    evaluations) whose every trial trains the sampled config on the tuning seeds for the episode
    budget. Writes DIR/AGENT/best.toml (a config train --config reads) and DIR/report.md with
    every agent's study in the folder. Rerunning continues the study; a killed trial is run
    again."""
    from uavnav.api import read_config_file
    from uavnav.experiments.tune import prepare, tune

    _check_backend_options(args)
    if args.episodes < 1:
        raise UsageError(f"--episodes: must be at least 1, got {args.episodes}")
    study = prepare(
        args.agent,
        args.out,
        trials=args.trials,
        episodes=args.episodes,
        seeds=_parse_seeds(args.seeds),
        space=args.space,
        storage=args.storage,
        eval_every=args.eval_every,
        eval_maps=args.eval_maps,
        pruner=args.pruner,
        startup_trials=args.startup_trials,
        sampler_seed=args.sampler_seed,
        config=read_config_file(args.config, args.agent) if args.config else None,
        overrides=args.set,
        validation_seeds=_parse_seeds(args.validation_seeds) if args.validation_seeds else (),
        min_gain=args.min_gain,
        min_trials=args.min_trials,
    )
    backend = _backend(args) if args.backend == "ray" or args.workers else None
    result = tune(study, backend=backend, progress=not args.no_progress)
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
        print(
            f"best: trial {best.number}, score {best.value:.4f} (success area "
            f"{best.user_attrs['success_auc']:.3f}, final success "
            f"{best.user_attrs['final_success']:.0%}); config: {study.agent_dir / 'best.toml'}"
        )
    print(f"report: {study.folder}/report.md")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Rebuild DIR/report.md and DIR/figures/ from DIR/reproduce.json and DIR/runs/ only (a
    reproduction, sweep or tuning folder); or draw a run folder's learning curves (return,
    steps and success moving averages, held-out success) into DIR/figures/, one line per seed
    for a train --seeds folder."""
    from pathlib import Path

    folder = Path(args.folder)
    if (folder / "study.log").is_file():  # a tuning folder
        from uavnav.experiments.tune_report import write_tuning_report

        print(f"report: {write_tuning_report(folder)}")
        return 0
    if (folder / "reproduce.json").is_file():
        from uavnav.experiments.report import write_report

        print(f"report: {write_report(folder)}")
        return 0
    from uavnav.policies import seed_runs

    runs = [folder] if (folder / "config.toml").is_file() else seed_runs(folder)
    runs = [r for r in runs if (r / "metrics.csv").is_file()]
    if not runs:
        raise UsageError(
            f"{folder}: not a reproduction folder (no reproduce.json), a tuning folder (no "
            "study.log) or a run folder (no config.toml and metrics.csv)"
        )
    from uavnav.plots import write_run_figures

    print(f"learning curves: {write_run_figures(folder, runs)}")
    return 0


#: uavnav.config.AGENT_NAMES, spelt out so that building the parser imports nothing heavy
AGENT_CHOICES = (
    "dqn",
    "double_dqn",
    "noisy_dqn",
    "improved_noisy_dqn",
    "sb3_ppo",
    "sb3_dqn",
    "sb3_qrdqn",
)


def _config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        default=None,
        metavar="TOML",
        help="a config file with [env], [agent] and [train] tables (a reproduce preset's "
        "[reproduce] and [variants.*] are ignored, said on stderr)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one config field, e.g. --set agent.lr=1e-3 or "
        "--set env.n_random=8 (repeatable; VALUE is read as TOML)",
    )


def cmd_train(args: argparse.Namespace) -> int:
    """Train one agent and write its run folder: config.toml, metrics.csv, evaluations.csv,
    TensorBoard events in tb/, checkpoints/ and summary.json."""
    from pathlib import Path

    from uavnav import config as C
    from uavnav.api import prepare_run_folders
    from uavnav.training.runs import train_runs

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
    cfg = _run_config(args, agent=args.agent)
    out = Path(args.out)
    if args.seeds is not None:
        seeds = _parse_seeds(args.seeds)
        outs = [out / f"seed-{s}" for s in seeds]
    else:
        seeds, outs = [cfg.train.seed], [out]
    prepare_run_folders(outs, args.overwrite)
    results = train_runs(
        cfg, seeds, outs, progress=not args.no_progress, tensorboard=not args.no_tensorboard
    )
    from uavnav.cli_policies import gap_text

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
    from pathlib import Path

    from uavnav import config as C
    from uavnav.policies import seed_runs
    from uavnav.training.loop import seed_config
    from uavnav.training.runs import train_runs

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


def _parse_seeds(text: str) -> list[int]:
    """``0,1,2`` or ``0-4`` (inclusive) -> a list of distinct seeds."""
    try:
        if "-" in text and "," not in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            seeds = list(range(lo, hi + 1))
        else:
            seeds = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(
            f"--seeds {text!r}: expected a list like 0,1,2 or a range like 0-4"
        ) from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise UsageError(f"--seeds {text!r}: expected distinct non-negative seeds")
    return seeds


def cmd_config_show(args: argparse.Namespace) -> int:
    """Print an agent's resolved config (defaults, then --config, then --set): every field of
    every section with its value and, above it, what it is; the output is a TOML file that
    --config reads back."""
    from uavnav.config_show import show

    print(show(_run_config(args, agent=args.agent)), end="")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # the reader went away (`uavnav ... | head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (UsageError, ValueError, TypeError, RuntimeError, OSError) as exc:
        if os.environ.get("UAVNAV_DEBUG"):
            raise  # the full traceback, for developers
        print(f"uavnav {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"uavnav {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
