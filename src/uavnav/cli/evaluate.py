"""``uavnav evaluate``: a greedy policy (a run, a folder of seeds, an exported file, an SB3
model or a Python function) scored on held-out maps against the oracle; ``--n-random``, the
generalisation table."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import math
import os
import sys
from functools import reduce
from pathlib import Path

from uavnav import config as C
from uavnav.api import env_config
from uavnav.api.policies import Policy, as_policy, load_policy, seed_runs
from uavnav.cli.common import UsageError
from uavnav.config import TrainConfig
from uavnav.experiments.generalisation import evaluate_generalisation, write_generalisation
from uavnav.files import atomic_write_text, json_text
from uavnav.training.evaluate import evaluate, held_out_maps


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav evaluate``."""
    p = subparsers.add_parser(
        "evaluate",
        help="score a run, an exported policy, an SB3 model or a function on held-out maps "
        "against the oracle",
        description=evaluate_command.__doc__,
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
    p.set_defaults(func=evaluate_command)


def evaluate_command(args: argparse.Namespace) -> int:
    """Evaluate a greedy policy (noise off, no epsilon) on held-out maps against the oracle
    and print a table: a run's (any agent; DIR/evaluation.json is written), each seed's of a
    train --seeds folder and their mean, an exported policy file's, an SB3 model file's
    (--sb3) or any Python function's (--policy)."""
    given = [n for n, v in (("DIR", args.run), ("--policy", args.policy), ("--sb3", args.sb3)) if v]
    if len(given) != 1:
        got = f"; got {' and '.join(given)}" if given else ""
        raise UsageError(f"give one of DIR, --policy MODULE:FUNCTION or --sb3 MODEL.zip{got}")
    if args.maps < 1:
        raise UsageError(f"--maps: must be at least 1, got {args.maps}")
    run = Path(args.run) if args.run is not None else None
    folder = run is not None and (run.is_dir() or not run.exists())
    if args.algo is not None and (args.policy or folder):
        raise UsageError("--algo: names the algorithm of an SB3 model file (--sb3 or a .zip)")
    if folder and args.set:
        raise UsageError("--set: a run folder is evaluated on its own env; drop --set")
    if folder and not (run / "config.toml").is_file() and run.is_dir() and seed_runs(run):
        return _evaluate_seeds(args, seed_runs(run))
    if folder:
        if args.n_random is not None:
            return _evaluate_generalisation(args)
        _evaluate(args, load_policy(run, checkpoint=args.checkpoint), run / "evaluation.json")
        return 0
    for flag, value in (("--checkpoint", args.checkpoint), ("--n-random", args.n_random)):
        if value is not None:
            raise UsageError(f"{flag}: needs a run folder")
    _env_sets(args.set)  # refused before a policy is loaded
    if args.policy:
        spec = args.policy
        policy = Policy(as_policy(import_policy(spec)), spec, Path(spec.rpartition(":")[0]))
    else:
        policy = load_policy(args.sb3 or run, algo=args.algo)
    _evaluate(args, policy, None)
    return 0


def _evaluate(args: argparse.Namespace, policy, json_path, prefix: str = "") -> dict:
    """Print one policy's evaluation table; write it to ``json_path`` and draw ``--render``;
    the evaluation as written."""
    cfg = policy.config
    env = env_config(_env_sets(args.set) or None, cfg)  # --set env.FIELD=VALUE, validated
    seed = args.seed if args.seed is not None else eval_seed(cfg)
    maps = held_out_maps(env, args.maps, seed, cfg.agent.gamma if cfg else 0.99)
    trajectories: list = []
    ev = evaluate(policy, env, maps, trajectories)
    print(f"{prefix}{policy.name}, {policy.source}, held-out maps from seed {seed}")
    _print_table(ev)
    payload = {"checkpoint": str(policy.source), "maps_seed": seed, **ev.to_dict()}
    if json_path is not None:
        atomic_write_text(json_path, json_text(payload))
        if not prefix:
            print(f"written to {json_path}")
    if args.render:
        # matplotlib is slow to import: only to draw
        from uavnav.experiments.plots import plot_trajectories, save_figure

        fig = plot_trajectories(
            env,
            maps,
            trajectories,
            title=f"{policy.name}: greedy trajectories on held-out maps (seed {seed})",
        )
        print(f"trajectories drawn to {save_figure(fig, args.render)}")
    return payload


def _evaluate_seeds(args: argparse.Namespace, runs: list) -> int:
    """``uavnav evaluate DIR`` on a ``train --seeds`` folder: each seed's table, then the mean
    over the seeds; each run's evaluation.json and DIR/evaluation.json with all of them."""
    for flag, value in (
        ("--render", args.render),
        ("--checkpoint", args.checkpoint),
        ("--n-random", args.n_random),
    ):
        if value is not None:
            raise UsageError(f"{flag}: works on one run; give one of the seed folders")
    results = {
        run.name: _evaluate(args, load_policy(run), run / "evaluation.json", f"{run.name}: ")
        for run in runs
    }
    mean = {}
    for key, value in results[runs[0].name].items():
        if isinstance(value, float) or key == "maps":
            values = [r[key] for r in results.values() if not math.isnan(r[key])]
            mean[key] = sum(values) / len(values) if values else float("nan")
    print(f"mean over {len(runs)} seeds ({', '.join(results)})")
    _print_table(mean)
    path = Path(args.run) / "evaluation.json"
    atomic_write_text(path, json_text({"seeds": results, "mean": mean}))
    print(f"written to {path} and each seed's evaluation.json")
    return 0


def gap_text(gap: float | None) -> str:
    """The optimality gap for people: over the solved maps, so none when no map was solved."""
    return "none solved" if gap is None or math.isnan(gap) else f"{gap:.2f}"


def _print_table(ev) -> None:
    """The evaluation table: an Evaluation, or a dict of its fields."""
    v = ev if isinstance(ev, dict) else ev.to_dict()
    rows = [
        ("maps", f"{v['maps']:g}"),
        ("success rate", f"{v['success_rate']:.1%}"),
        ("collision rate", f"{v['collision_rate']:.1%}"),
        ("mean steps", f"{v['mean_steps']:.2f}"),
        ("optimality gap (steps)", gap_text(v["optimality_gap"])),
        ("mean return", f"{v['mean_return']:.2f}"),
        ("return gap to oracle", f"{v['return_gap']:.2f}"),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"  {key:<{width}}  {value:>8}")


def eval_seed(cfg) -> int:
    """The run's held-out maps' seed, or TrainConfig's default for a policy without a run."""
    return cfg.train.eval_seed if cfg is not None else TrainConfig.eval_seed


def _env_sets(sets: list[str]) -> dict:
    """The ``--set env.FIELD=VALUE`` overrides as ``{field: value}``; another section is
    refused."""
    values = {}
    for item in sets:
        section, name, value = C.parse_override(item)
        if section != "env":
            raise UsageError(f"--set {item!r}: only env fields can be set here (env.FIELD=VALUE)")
        values[name] = value
    return values


def import_policy(spec: str):
    """The function ``MODULE:FUNCTION`` names (``FUNCTION`` may be dotted, ``MODULE`` a .py
    file): MODULE is imported as ``python -m`` would, with the current folder on the path."""
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise UsageError(
            f"--policy {spec!r}: expected MODULE:FUNCTION, e.g. mypolicies:greedy or "
            "path/to/file.py:policy"
        )
    try:
        if module_name.endswith(".py") or os.sep in module_name or "/" in module_name:
            path = Path(module_name)
            if not path.is_file():
                raise UsageError(f"--policy {spec!r}: {path} not found")
            found = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(found)
            found.loader.exec_module(module)
        else:
            if os.getcwd() not in sys.path and "" not in sys.path:
                sys.path.insert(0, os.getcwd())  # as `python -m` puts the current folder first
            module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UsageError(f"--policy {spec!r}: cannot import {module_name} ({exc})") from None
    try:
        function = reduce(getattr, attr.split("."), module)
    except AttributeError:
        raise UsageError(f"--policy {spec!r}: {module_name} has no {attr!r}") from None
    if not callable(function):
        raise UsageError(f"--policy {spec!r}: {attr} is not callable")
    return function


def _evaluate_generalisation(args: argparse.Namespace) -> int:
    """``uavnav evaluate DIR --n-random 6,10,14``: success and gap to the oracle per count."""
    if args.render:
        raise UsageError("--render: draws the ordinary evaluation; drop it with --n-random")
    counts = _parse_counts(args.n_random)
    run = Path(args.run)
    result = evaluate_generalisation(run, counts, args.maps, args.seed, args.checkpoint)
    print(
        f"{result['agent']}, {result['checkpoint']}: trained with {result['trained_n_random']} "
        f"random obstacles; {result['maps']} held-out maps per count from seed "
        f"{result['maps_seed']} (only reachability of the goal required)"
    )
    header = ("random obstacles", "success", "oracle success", "gap to oracle", "collisions")
    print("  " + "  ".join(f"{h:>16}" for h in header))
    for row in result["results"]:
        cells = (
            f"{row['n_random']}",
            f"{row['success_rate']:.1%}",
            f"{row['oracle_success_rate']:.1%}",
            f"{row['gap_to_oracle']:.2f}",
            f"{row['collision_rate']:.1%}",
        )
        print("  " + "  ".join(f"{c:>16}" for c in cells))
    json_path, png_path = write_generalisation(run, result)
    print(f"written to {json_path} and {png_path}")
    return 0


def _parse_counts(text: str) -> list[int]:
    """``6,10,14`` -> distinct non-negative obstacle counts, ascending."""
    try:
        counts = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--n-random {text!r}: expected counts like 6,10,14,18") from None
    if not counts or len(set(counts)) != len(counts) or min(counts) < 0:
        raise UsageError(f"--n-random {text!r}: expected distinct non-negative counts")
    return sorted(counts)
