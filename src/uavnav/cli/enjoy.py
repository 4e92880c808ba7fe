"""``uavnav enjoy``: one episode of a greedy policy on a held-out map, watched: text frames in
a terminal or an animated GIF. Frames are the env's own renders (:mod:`uavnav.env.render`)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from uavnav.api import env_config
from uavnav.api.policies import load_policy
from uavnav.cli.common import UsageError
from uavnav.cli.evaluate import eval_seed
from uavnav.env.config import Cell, EnvConfig
from uavnav.env.grid import ACTION_NAMES
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.files import atomic_write
from uavnav.training.evaluate import held_out_maps


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """``uavnav enjoy``."""
    p = subparsers.add_parser(
        "enjoy",
        help="watch one episode of a run's greedy policy on a held-out map (text or GIF)",
        description=enjoy_command.__doc__,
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
    p.set_defaults(func=enjoy_command)


def enjoy_command(args: argparse.Namespace) -> int:
    """Watch one episode of a greedy policy on a held-out map: the text map after every step
    (one frame every 1/FPS seconds in a terminal, all at once into a pipe or file), or an
    animated GIF of the rendered frames with --gif. The last line says how the episode ended."""
    if not args.fps > 0:
        raise UsageError(f"--fps: must be positive, got {args.fps}")
    policy = load_policy(args.run, checkpoint=args.checkpoint)
    cfg = policy.config
    env = env_config(None, cfg)
    seed = args.seed if args.seed is not None else eval_seed(cfg)
    maps = held_out_maps(env, 1, seed, cfg.agent.gamma if cfg else 0.99)
    episode = play(policy, env, maps.random_obstacles[0], "rgb_array" if args.gif else "ansi")
    print(
        f"{policy.name}, {policy.source}: held-out map of seed {seed} (the oracle's optimal "
        f"policy takes {int(maps.oracle_steps[0])} steps)"
    )
    if args.gif:
        frames = with_step_bar(episode.frames, env.max_steps)
        path = write_gif(frames, args.gif, args.fps)
        print(f"{len(frames)} frames (the start and {episode.steps} steps) written to {path}")
        print(episode.outcome)
    else:
        print_frames(episode, args.fps)
    return 0


@dataclass
class Episode:
    """What one episode showed: a frame after the reset and after every step, and each step's
    action, reward and info."""

    frames: list[Any]
    actions: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    infos: list[dict[str, Any]] = field(default_factory=list)
    shortest_path: int = 0

    @property
    def steps(self) -> int:
        return len(self.actions)

    @property
    def episode_return(self) -> float:
        return float(sum(self.rewards))

    @property
    def outcome(self) -> str:
        """How the episode ended, in one line."""
        last = self.infos[-1]
        if last["is_success"]:
            end = f"reached the goal in {self.steps} steps (shortest path {self.shortest_path})"
        elif last["collision"]:
            end = f"crashed into an obstacle at {tuple(last['position'])} after {self.steps} steps"
        else:
            end = f"timed out after {self.steps} steps at {tuple(last['position'])}"
        return f"outcome: {end}, return {self.episode_return:.2f}"


def play(
    policy: Callable[[np.ndarray], int],
    config: EnvConfig,
    random_obstacles: list[Cell],
    render_mode: str = "ansi",
) -> Episode:
    """Run ``policy`` for one episode on the map with ``random_obstacles``, rendering every
    state in ``render_mode`` (``ansi`` text or ``rgb_array`` frames)."""
    env = UAVNavEnv(config=config, render_mode=render_mode)
    obs, info = env.reset(options={"random_obstacles": random_obstacles})
    episode = Episode([env.render()], shortest_path=int(info["shortest_path"]))
    done = False
    while not done:
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        episode.actions.append(int(action))
        episode.rewards.append(float(reward))
        episode.infos.append(info)
        episode.frames.append(env.render())
        done = terminated or truncated
    return episode


def print_frames(episode: Episode, fps: float, out: TextIO | None = None) -> None:
    """Each text frame under a line saying the step, to ``out`` (stdout); in a terminal, one
    frame every ``1/fps`` seconds over the last, else all at once. The last line is the
    outcome."""
    out = sys.stdout if out is None else out
    live = out.isatty()
    total = len(episode.frames) - 1
    for i, frame in enumerate(episode.frames):
        if i:
            info = episode.infos[i - 1]
            head = (
                f"step {i}/{total}: {ACTION_NAMES[episode.actions[i - 1]]}, reward "
                f"{episode.rewards[i - 1]:+.2f}, signal {info['signal']:.2f}"
            )
        else:
            head = f"step 0/{total}: start"
        if live:
            out.write("\x1b[H\x1b[2J")  # clear the screen: the frames replace each other
        out.write(f"{head}\n{frame}\n")
        out.flush()
        if live and i < total:
            time.sleep(1.0 / fps)
    out.write(episode.outcome + "\n")


def with_step_bar(frames: list[np.ndarray], max_steps: int) -> list[np.ndarray]:
    """The frames with a bar below each that fills with the step count. It also keeps every
    frame distinct: a GIF writer merges equal consecutive frames (a hover, a move off the
    grid), and the GIF must hold one frame per state."""
    height, width = frames[0].shape[:2]
    scale = -(-max_steps // width)  # at least one pixel of bar per step
    bar_h = max(height // 30, 4)
    out = []
    for step, frame in enumerate(frames):
        big = np.repeat(np.repeat(frame, scale, axis=0), scale, axis=1)
        bar = np.full((bar_h * scale, big.shape[1], 3), 40, dtype=np.uint8)
        bar[:, : -(-step * big.shape[1] // max_steps)] = 230
        out.append(np.concatenate([big, bar], axis=0))
    return out


def write_gif(frames: list[np.ndarray], path: str | os.PathLike, fps: float) -> Path:
    """An animated GIF of ``frames`` (RGB arrays), one every ``1/fps`` seconds, the last held
    for a second more; written atomically."""
    # Pillow (with matplotlib), slow to import: only for a GIF
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    frame_ms = max(round(100 / fps), 2) * 10  # GIF timing is in 10 ms units, 20 ms the least
    durations = [frame_ms] * (len(images) - 1) + [frame_ms + 1000]
    return atomic_write(
        path,
        lambda fh: images[0].save(
            fh,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=durations,
            loop=0,
        ),
    )
