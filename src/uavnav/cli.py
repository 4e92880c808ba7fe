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

import tomllib

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the command line: reported in one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parse_env_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``env.FIELD=VALUE`` pairs to keyword arguments; VALUE is read as TOML (``0.5``,
    ``true``, ``[[3, 4], [5, 6]]``, ``"grid"``), or as a plain string if it is not TOML."""
    from uavnav.env.config import field_names

    out: dict[str, Any] = {}
    names = field_names()
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep:
            raise UsageError(f"--set {item!r}: expected section.field=value")
        section, _, name = key.strip().rpartition(".")
        if section not in ("", "env"):
            raise UsageError(f"--set {key}: this command takes env.* fields only")
        if name not in names:
            raise UsageError(f"--set {key}: unknown env field (valid: {', '.join(names)})")
        try:
            out[name] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[name] = raw
    return out


def _make_env(overrides: dict[str, Any], **kwargs: Any):
    import gymnasium as gym

    import uavnav  # noqa: F401  (registers the env)

    return gym.make("uavnav/UAVNav-v0", **overrides, **kwargs).unwrapped


def cmd_map(args: argparse.Namespace) -> int:
    """Draw the map of one episode (the paper's Fig. 1) with the oracle's optimal path."""
    from uavnav import oracle

    env = _make_env(parse_env_overrides(args.set), render_mode="ansi")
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
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="override an environment field, e.g. --set env.n_random=8 (repeatable)",
    )
    p.set_defaults(func=cmd_map)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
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
