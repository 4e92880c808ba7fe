"""The ``uavnav`` command: one module per command (``map`` in :mod:`~uavnav.cli.env`, ``train``,
``evaluate``, ``enjoy``, ``export``, ``reproduce``/``sweep``/``plot``, ``tune``, ``config``),
each with ``add_parser(subparsers)`` and its handler; :mod:`~uavnav.cli.common` holds what they
share and :mod:`~uavnav.cli.docs` writes docs/cli.md from the parser. It may import every other
part of uavnav; only ``python -m uavnav`` imports it.

Bad input ends in one line on stderr naming the problem and exit code 2, never a traceback
(set ``UAVNAV_DEBUG=1`` to see the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from uavnav._version import __version__
from uavnav.cli import config, enjoy, env, evaluate, export, reproduce, train, tune
from uavnav.cli.common import AGENT_CHOICES, EXIT_USAGE, Parser, UsageError

#: the command modules, in the order ``uavnav --help`` lists their commands
COMMANDS = (env, train, evaluate, enjoy, export, reproduce, tune, config)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``uavnav`` and every subcommand."""
    parser = Parser(
        prog="uavnav",
        description=(
            "UAV trajectory optimisation via Improved Noisy DQN: the UAVNav-v0 environment, "
            "its exact oracle, and the agents."
        ),
    )
    parser.add_argument("--version", action="version", version=f"uavnav {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, parser_class=Parser, metavar="COMMAND"
    )
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``uavnav ARGV``; the exit code (2 for bad input, said in one line on stderr)."""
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


__all__ = ["AGENT_CHOICES", "EXIT_USAGE", "UsageError", "build_parser", "main"]
