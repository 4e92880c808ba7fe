"""``uavnav map``: one episode's map (the paper's Fig. 1) with the oracle's optimal path."""

from __future__ import annotations

import argparse

import gymnasium as gym

from uavnav.cli.common import config_options, run_config
from uavnav.env import oracle
from uavnav.env.render import ascii_map


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav map``."""
    p = subparsers.add_parser(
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
    config_options(p)
    p.set_defaults(func=cmd_map)


def cmd_map(args: argparse.Namespace) -> int:
    """Draw the map of one episode (the paper's Fig. 1) with the oracle's optimal path."""
    env = gym.make("uavnav/UAVNav-v0", config=run_config(args).env, render_mode="ansi").unwrapped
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
        # matplotlib is slow to import: only to draw
        from uavnav.experiments.plots import plot_map, save_figure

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
