"""What compiling the gradient step saves (issue 5, "what limits the remaining gap"): each
agent's ``learn()`` alone, eager against ``agent.compile = true``, in one run.

    .venv/bin/python bench/compile_probe.py [--steps 1000]

Benchmark 2's settings (``train_throughput.py``: raw paper vector, batch 64, one torch thread).
For each agent, two agents of the same seed, the default (eager) one and one with
``agent.compile`` (``uavnav.agents.compiled``: the update, clipping, Adam and the soft update as
one ``torch.compile``'d function, in other float rounding), take the same replay batches drawn
from random env transitions: the first call's time (the compile, or Inductor's cache) is
printed, then ``after_step`` + ``learn`` per call (median of 5 rounds, eager and compiled
rounds alternating), and the ratios last.
Acting, the env and sampling are not in it: ``train_throughput.py`` has the whole loop.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from train_throughput import GOALS, bench_config, random_batches
from uavnav.agents import make_agent
from uavnav.train import configure_torch


def time_learn(configs: list, batches: list, n_actions: int, steps: int) -> list[tuple]:
    """Per config: (seconds of its agent's first ``learn``, us per ``after_step`` + ``learn``
    afterwards: the median of 5 rounds, the configs' rounds alternating so that this machine's
    drift falls on all of them alike)."""
    dim = batches[0].observations.shape[-1]
    agents, firsts = [], []
    for cfg in configs:
        agent = make_agent(cfg.agent, dim, n_actions, cfg.total_steps, 0, cfg.env.grid_size)
        start = time.perf_counter()
        agent.learn(batches[0])
        firsts.append(time.perf_counter() - start)
        agents.append(agent)
    rounds: list[list[float]] = [[] for _ in agents]
    for r in range(6):  # round 0 warms up
        for agent, times in zip(agents, rounds, strict=True):
            start = time.perf_counter()
            for k in range(steps):
                agent.after_step(r * steps + k + 1, 0.5)
                agent.learn(batches[k % len(batches)])
            if r:
                times.append((time.perf_counter() - start) / steps * 1e6)
    return [(f, float(np.median(t))) for f, t in zip(firsts, rounds, strict=True)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500, help="learn calls per timing round")
    args = parser.parse_args()
    configure_torch(1)
    ratios = []
    for name in GOALS:
        cfg = bench_config(name, episodes=300)
        batches, n_actions = random_batches(cfg, 64)
        compiled_cfg = bench_config(name, 300, compiled=True)
        (_, eager), (first, compiled) = time_learn(
            [cfg, compiled_cfg], batches, n_actions, args.steps
        )
        print(
            f"{name:>20}: eager {eager:6,.0f} us/learn, compiled {compiled:6,.0f} us/learn"
            f" (first call, compiling included: {first:.1f} s)",
            flush=True,
        )
        ratios.append(f"{name} {eager / compiled:.2f}x")
    print("learn() time, eager over agent.compile: " + "; ".join(ratios))


if __name__ == "__main__":
    main()
