"""Where a training step's time goes: the single-seed loop of one agent split into its calls,
then PyTorch's profiler over the gradient steps.

    .venv/bin/python bench/train_step_profile.py [--agent improved_noisy_dqn] [--episodes 300]
        [--skip 20] [--bench2] [--set agent.lr=1e-3 ...]

Runs the training loop's body (act, env step, buffer add, schedules, sample, learn) with a
timer around each call, on the default env and the agent's shipped config (``--bench2``:
benchmark 2's settings; ``--set``: any override), one torch thread. The first ``--skip``
episodes run untimed (the warm-up).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict, deque

import numpy as np
import torch

from uavnav import config as C
from uavnav.agents import Agent
from uavnav.agents.buffer import ReplayBuffer
from uavnav.env import UAVNavEnv
from uavnav.training.loop import configure_torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="improved_noisy_dqn", help="agent name")
    parser.add_argument("--episodes", type=int, default=300, help="episodes to time")
    parser.add_argument("--profile-steps", type=int, default=300, help="learn calls profiled")
    parser.add_argument(
        "--skip", type=int, default=20, help="first episodes left out of the timings (warm-up)"
    )
    parser.add_argument(
        "--bench2",
        action="store_true",
        help="benchmark 2's settings (bench/train_throughput.py: raw encoding, MLP 2 x 128 ...)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override, as for uavnav train (repeat it), e.g. agent.lr=1e-3",
    )
    args = parser.parse_args()
    if args.episodes < 1 or args.profile_steps < 1 or args.skip < 0:
        parser.error("--episodes and --profile-steps must be >= 1 and --skip >= 0")

    configure_torch(1)  # as train(): one thread, subnormals flushed
    if args.bench2:
        from train_throughput import bench_sets

        cfg = C.build({}, bench_sets(args.episodes) + args.set, agent=args.agent)
    else:
        cfg = C.build({}, args.set, agent=args.agent)
    ac = cfg.agent
    env = UAVNavEnv(config=cfg.env)
    obs_dim = env.observation_space.shape[0]
    agent = Agent(ac, obs_dim, env.action_space.n, cfg.total_steps, [0], cfg.env.grid_size)
    buffer = ReplayBuffer((obs_dim,), capacity=ac.buffer_size)
    rng = np.random.default_rng(3)
    spent: dict[str, float] = defaultdict(float)
    clock = time.perf_counter

    def timed(name, fn, *a):
        t = clock()
        out = fn(*a)
        spent[name] += clock() - t
        return out

    successes: deque[bool] = deque(maxlen=100)
    step = first = 0
    start = clock()
    for episode in range(args.skip + args.episodes):
        if episode == args.skip:  # the timed part starts
            spent.clear()
            first, start = step, clock()
        obs, info = env.reset(seed=0 if episode == 0 else None)
        done = False
        while not done:
            action = timed("act", agent.act, obs)
            next_obs, reward, terminated, truncated, info = timed("env step", env.step, action)
            timed("buffer add", buffer.add, obs, action, reward, next_obs, terminated)
            obs, step, done = next_obs, step + 1, terminated or truncated
            rate = sum(successes) / len(successes) if successes else 0.0
            timed("after_step", agent.after_step, step, rate)
            if len(buffer) > ac.learning_starts:
                batch = timed("sample", buffer.sample, ac.batch_size, rng)
                timed("learn", agent.learn, batch)
        successes.append(bool(info["is_success"]))
    total, timed_steps = clock() - start, step - first
    print(f"{args.agent}: {timed_steps:,} env steps, {total / timed_steps * 1e6:,.0f} us per step")
    for name, seconds in spent.items():
        print(f"  {name:>11}: {seconds / timed_steps * 1e6:7.1f} us per step")
    rest = total - sum(spent.values())
    print(f"  {'the rest':>11}: {rest / timed_steps * 1e6:7.1f} us per step")

    batches = [buffer.sample(ac.batch_size, rng) for _ in range(50)]
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        for i in range(args.profile_steps):
            agent.learn(batches[i % len(batches)])
    print(f"\nlearn(), {args.profile_steps} calls, by op (self CPU time, profiler overhead in):")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))


if __name__ == "__main__":
    main()
