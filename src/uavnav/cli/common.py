"""What every ``uavnav`` command shares: the usage error and its exit code, the parser class,
the config options (``--config``, ``--set``, ``--agent``), seed lists and the backend options."""

from __future__ import annotations

import argparse
from typing import NoReturn

from uavnav import config as C
from uavnav.api import read_config_file
from uavnav.experiments.backends import make_backend

EXIT_USAGE = 2


class UsageError(ValueError):
    """Bad input from the command line: reported in one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """A parser whose usage errors end in exit code 2 and point to ``--help``."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: the values of --agent
AGENT_CHOICES = C.AGENT_NAMES


def config_options(p: argparse.ArgumentParser) -> None:
    """``--config TOML`` and ``--set SECTION.FIELD=VALUE``, read by :func:`run_config`."""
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


def agent_option(p: argparse.ArgumentParser) -> None:
    """``--agent``, optional: the agent whose config ``--config`` and ``--set`` change."""
    p.add_argument(
        "--agent",
        choices=AGENT_CHOICES,
        default=None,
        help="which agent (default: agent.name of --config, else improved_noisy_dqn)",
    )


def run_config(args: argparse.Namespace, agent: str | None = None):
    """The RunConfig from ``--config`` (a preset's run tables too) and ``--set`` (and
    ``--agent``), validated."""
    data = read_config_file(args.config, agent) if getattr(args, "config", None) else {}
    return C.build(data, list(args.set), agent=agent)


def parse_seeds(text: str) -> list[int]:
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


def backend_options(p: argparse.ArgumentParser) -> None:
    """Where the jobs of reproduce, sweep and tune run: ``--backend``, ``--workers``,
    ``--address``, ``--cpus-per-trial``."""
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


def job_options(p: argparse.ArgumentParser, config: bool = True) -> None:
    """The closing options of reproduce, sweep and tune: :func:`backend_options`, then
    :func:`config_options` (unless not ``config``) and ``--no-progress``."""
    backend_options(p)
    if config:
        config_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress display")


def check_job_options(args: argparse.Namespace) -> None:
    """Refuse a non-positive ``--workers``, ``--cpus-per-trial`` or ``--episodes``."""
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be at least 1, got {args.workers}")
    if args.cpus_per_trial is not None and not args.cpus_per_trial > 0:
        raise UsageError(f"--cpus-per-trial: must be positive, got {args.cpus_per_trial}")
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes: must be at least 1, got {args.episodes}")


def chosen_backend(args: argparse.Namespace):
    """The backend the ``backend_options`` name."""
    return make_backend(args.backend, args.workers, args.address, args.cpus_per_trial)
