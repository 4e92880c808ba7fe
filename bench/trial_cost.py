"""The cost of one tuning trial-seed: a trial's seeds as single runs against the same seeds
stacked in one run (``uavnav.api.runs.train_runs``, as ``uavnav tune`` trains a trial), all
in this run, in core-seconds (process CPU time) and wall seconds per trial-seed.

    .venv/bin/python bench/trial_cost.py [--config src/uavnav/configs/tuned/dqn.toml]
        [--episodes 600] [--stacks 3 6] [--profile PROFILE.txt]

Each run has a tuning trial's settings (a held-out evaluation every 250 episodes on 30 maps of
the tuning maps' seed, no checkpoints, no TensorBoard) and one torch thread. ``--profile``
also writes cProfile's table (by cumulative time) of one short stacked run.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from pathlib import Path

from uavnav import config as C
from uavnav.api.runs import train_runs
from uavnav.experiments.tune import TUNING_EVAL_SEED


def trial_config(path: str, episodes: int) -> C.RunConfig:
    data = C.load_toml(path)
    return C.build(
        data,
        [
            f"train.episodes={episodes}",
            "train.eval_every=250",
            "train.eval_maps=30",
            f"train.eval_seed={TUNING_EVAL_SEED}",
            "train.checkpoint_every=0",
            "train.torch_threads=1",
        ],
    )


def timed(config: C.RunConfig, seeds: list[int], root: Path) -> tuple[float, float]:
    """(core-seconds, wall seconds) of one ``train_runs`` call on ``seeds``."""
    outs = [root / f"seed-{s}" for s in seeds]
    cpu, wall = time.process_time(), time.perf_counter()
    train_runs(config, seeds, outs, progress=False, tensorboard=False)
    return time.process_time() - cpu, time.perf_counter() - wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="src/uavnav/configs/tuned/dqn.toml")
    parser.add_argument("--episodes", type=int, default=600)
    parser.add_argument("--singles", type=int, default=3, help="single runs (seeds 0..N-1)")
    parser.add_argument("--stacks", type=int, nargs="+", default=[3, 6], help="stacked sizes")
    parser.add_argument("--profile", default=None, help="write a cProfile table here")
    parser.add_argument("--profile-episodes", type=int, default=150)
    args = parser.parse_args()
    config = trial_config(args.config, args.episodes)
    print(f"{config.agent.name}, {args.episodes} episodes, one thread")
    print(f"{'runs':<22} {'core-s':>8} {'wall s':>8} {'core-s/seed':>12} {'vs single':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        cpu = wall = 0.0
        for s in range(args.singles):
            c, w = timed(config, [s], Path(tmp) / f"single-{s}")
            cpu, wall = cpu + c, wall + w
        single = cpu / args.singles
        label = f"{args.singles} single runs"
        print(f"{label:<22} {cpu:>8.1f} {wall:>8.1f} {single:>12.1f} {1.0:>9.2f}x", flush=True)
        for n in args.stacks:
            c, w = timed(config, list(range(n)), Path(tmp) / f"stack-{n}")
            label = f"{n} seeds stacked"
            print(f"{label:<22} {c:>8.1f} {w:>8.1f} {c / n:>12.1f} {single / (c / n):>9.2f}x")
        if args.profile:
            short = trial_config(args.config, args.profile_episodes)
            prof = cProfile.Profile()
            prof.enable()
            timed(short, [0, 1, 2], Path(tmp) / "profile")
            prof.disable()
            text = io.StringIO()
            pstats.Stats(prof, stream=text).sort_stats("cumulative").print_stats(45)
            Path(args.profile).write_text(text.getvalue())
            print(f"profile of 3 stacked seeds x {args.profile_episodes} episodes: {args.profile}")


if __name__ == "__main__":
    main()
