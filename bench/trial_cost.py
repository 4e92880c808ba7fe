"""The cost of one tuning trial-seed: a trial's seeds as single runs against the same seeds
stacked in one run (``uavnav.api.runs.train_runs``, as ``uavnav tune`` trains a trial), all
in this run, in core-seconds (process CPU time) per trial-seed, split into where it goes.

    .venv/bin/python bench/trial_cost.py [--config src/uavnav/configs/tuned/dqn.toml]
        [--episodes 600] [--singles 3] [--stacks 3 6] [--profile PROFILE.txt]

Each run has a tuning trial's settings (a held-out evaluation every 250 episodes on 30 maps of
the tuning maps' seed, no checkpoints, no TensorBoard) and one torch thread. The split times
the calls of the run itself (CPU time inside each): the gradient steps (``learn``, with the
replay batch's sampling), acting (``act``), env stepping, the held-out evaluations, and the
rest (building the agent, the buffer and the held-out maps, the buffer's writes,
``after_step``, the loop's own Python, the run folder). ``--profile`` also
writes cProfile's table (by cumulative time) of one short stacked run.

Last, the floor of the gradient step: ``learn`` on random replay batches of the same config at
each stack size, back to back, its CPU time per seed-step; the time its matrix products take at
their real shapes (``products``: PyTorch profiler's self time of the product ops); and the time
their floating-point operations would take at the rate this core runs a layer-shaped
``baddbmm`` alone (``GEMM``: the arithmetic no exact step can skip).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

from stacked_floor import GEMM_OPS, stacked_batches
from uavnav import config as C
from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.variants import Agent
from uavnav.api.runs import train_runs
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.experiments.tune import TUNING_EVAL_SEED
from uavnav.training import loop

PARTS = ("learn", "act", "env", "evaluate")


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


@contextmanager
def timing_parts(spent: dict[str, float]):
    """Charge the CPU time inside each part's calls to ``spent[part]`` while in the block
    (the outermost call's part: an evaluation's env steps are the evaluation's)."""
    targets = [
        ("learn", Agent, "learn"),
        ("learn", ReplayBuffer, "sample"),
        ("act", Agent, "act"),
        ("env", UAVNavEnv, "step"),
        ("evaluate", loop, "evaluate"),
    ]
    saved = [(owner, name, getattr(owner, name)) for _, owner, name in targets]
    inside = [False]  # a call inside another part's (env steps of an evaluation) is its

    def timed_call(part, fn):
        def call(*args, **kwargs):
            if inside[0]:
                return fn(*args, **kwargs)
            inside[0], start = True, time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[part] += time.process_time() - start
                inside[0] = False

        return call

    for (part, owner, name), (_, _, fn) in zip(targets, saved, strict=True):
        setattr(owner, name, timed_call(part, fn))
    try:
        yield
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)


def timed(config: C.RunConfig, seeds: list[int], root: Path) -> dict[str, float]:
    """Core-seconds of one ``train_runs`` call on ``seeds``: ``total`` and its parts."""
    spent: dict[str, float] = defaultdict(float)
    outs = [root / f"seed-{s}" for s in seeds]
    with timing_parts(spent):
        cpu = time.process_time()
        train_runs(config, seeds, outs, progress=False, tensorboard=False)
        spent["total"] = time.process_time() - cpu
    return spent


def row(label: str, spent: dict[str, float], seeds: int, single: float | None) -> str:
    per = {k: v / seeds for k, v in spent.items()}
    rest = per["total"] - sum(per[p] for p in PARTS)
    ratio = 1.0 if single is None else single / per["total"]
    parts = " ".join(f"{per[p]:>9.1f}" for p in PARTS)
    return f"{label:<18} {per['total']:>9.1f} {parts} {rest:>9.1f} {ratio:>9.2f}x"


def gemm_rate(n: int, rows: int, width: int = 128, calls: int = 2000) -> float:
    """FLOP/s of this core's ``baddbmm`` on ``[n, rows, width] x [n, width, width]``, a layer
    of the step's own shape, timed alone."""
    a, b, c = torch.randn(n, rows, width), torch.randn(n, width, width), torch.randn(n, 1, width)
    for _ in range(50):
        torch.baddbmm(c, a, b)
    start = time.process_time()
    for _ in range(calls):
        torch.baddbmm(c, a, b)
    return 2 * n * rows * width * width * calls / (time.process_time() - start)


def learn_floor(config: C.RunConfig, n: int, steps: int) -> tuple[float, float, float]:
    """(CPU us of ``learn`` per seed-step, us per seed-step its matrix products take at their
    real shapes (the profiler's self time of the product ops), us per seed-step of their FLOPs
    at :func:`gemm_rate`) at ``n`` stacked seeds, after a few untimed steps."""
    batches, n_actions = stacked_batches(config, n, 8)
    dim = batches[0].observations.shape[-1]
    seeds = list(range(n))
    agent = Agent(config.agent, dim, n_actions, config.total_steps, seeds, config.env.grid_size)
    for k in range(10):
        agent.learn(batches[k % 8])
    start = time.process_time()
    for k in range(steps):
        agent.learn(batches[k % 8])
    learn = (time.process_time() - start) / steps / n
    profiled = 40
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        for k in range(profiled):
            agent.learn(batches[k % 8])
    products = [e for e in prof.key_averages() if e.key in GEMM_OPS]
    flops = sum(e.flops for e in products) / profiled / n
    real = sum(e.self_cpu_time_total for e in products) / profiled / n  # us
    return learn * 1e6, real, flops / gemm_rate(n, config.agent.batch_size) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="src/uavnav/configs/tuned/dqn.toml")
    parser.add_argument("--episodes", type=int, default=600)
    parser.add_argument("--singles", type=int, default=3, help="single runs (seeds 0..N-1)")
    parser.add_argument("--stacks", type=int, nargs="+", default=[3, 6], help="stacked sizes")
    parser.add_argument("--profile", default=None, help="write a cProfile table here")
    parser.add_argument("--profile-episodes", type=int, default=150)
    parser.add_argument("--floor-steps", type=int, default=300, help="learn steps per size")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = trial_config(args.config, args.episodes)
    print(f"{config.agent.name}, {args.episodes} episodes, one thread; core-s a trial-seed")
    head = " ".join(f"{p:>9}" for p in (*PARTS, "rest"))
    print(f"{'runs':<18} {'total':>9} {head} {'vs single':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        timed(trial_config(args.config, 20), [0], Path(tmp) / "warm-up")  # one-off set-up costs
        spent: dict[str, float] = defaultdict(float)
        for s in range(args.singles):
            for key, value in timed(config, [s], Path(tmp) / f"single-{s}").items():
                spent[key] += value
        single = spent["total"] / args.singles
        print(row(f"{args.singles} single runs", spent, args.singles, None), flush=True)
        for n in args.stacks:
            stacked = timed(config, list(range(n)), Path(tmp) / f"stack-{n}")
            print(row(f"{n} seeds stacked", stacked, n, single), flush=True)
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
    print(
        f"{'learn, us a seed-step':<22} {'learn':>9} {'products':>9} {'GEMM':>9} {'learn/GEMM':>11}"
    )
    for n in (1, *args.stacks):
        learn, real, gemm = learn_floor(config, n, args.floor_steps)
        print(
            f"{n:>3} seeds{'':<13} {learn:>9.0f} {real:>9.0f} {gemm:>9.0f} {learn / gemm:>10.2f}x",
            flush=True,
        )


if __name__ == "__main__":
    main()
