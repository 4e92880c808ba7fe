"""What bounds a stacked learn step (benchmark 3's goal): the matrix products each agent's
learn step cannot skip, against the budget the goal leaves, in one run.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/stacked_floor.py [--agents dqn improved_noisy_dqn] [--seeds 8]
        [--encoding raw] [--steps 50] [--no-sb3]

Benchmark 3's settings (``train_throughput_batched.run_config``: the raw paper vector by
default, batch 64, one torch thread). Per agent, an ``Agent`` of ``--seeds`` members
takes ``--steps`` learn steps on random replay batches under PyTorch's profiler, which counts
each matrix product's floating-point operations and times it (its own time; the profiler adds
its own overhead per call). Printed per agent:

- ``MFLOP/member``: the GEMM arithmetic of one member's step (the online network over the
  batch, the Double target's online selector where the agent has one, the target network, and
  the backward pass), the same at any S;
- ``GEMM GFLOP/s``: the rate the products ran at here;
- ``GEMM floor``: the most agent-steps/s the products alone allow at that rate, S over their
  time per step: a step with nothing else in it;
- ``budget``: what the goal asks, ``6 x`` SB3's env-steps/s, SB3 ``DQN`` measured in this run
  (benchmark 2's configuration, ``--sb3-steps`` env steps; ``--no-sb3`` leaves it out).

The last line gives each agent's budget as a share of its floor: over 100% means that no exact
step can meet the goal here, since the products alone take longer than the goal allows.
"""

from __future__ import annotations

import argparse

import torch
from torch.profiler import ProfilerActivity, profile

from train_throughput import random_batches, sb3
from train_throughput_batched import GOAL, run_config
from uavnav.agents.buffer import ReplayBufferSamples
from uavnav.agents.variants import Agent
from uavnav.training.loop import configure_torch

GEMM_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def stacked_batches(config, n_members: int, n: int) -> tuple[list[ReplayBufferSamples], int]:
    """(``n`` replay batches of ``[n_members, B, ...]`` tensors, each member's rows its own
    draw from random-action transitions of ``config``'s env; the number of actions)."""
    singles, n_actions = random_batches(config, n * n_members)
    batches = []
    for k in range(n):
        members = singles[k * n_members : (k + 1) * n_members]
        batches.append(ReplayBufferSamples(*map(torch.stack, zip(*members, strict=True))))
    return batches, n_actions


def gemm_profile(agent_name: str, n_members: int, encoding: str, steps: int):
    """(GEMM FLOPs per member-step, GEMM seconds per step) of ``agent_name``'s learn step at
    ``n_members`` members, after a few untimed steps."""
    config = run_config(agent_name, 50, 1, encoding)
    batches, n_actions = stacked_batches(config, n_members, 8)
    dim = batches[0].observations.shape[-1]
    seeds = list(range(n_members))
    agent = Agent(config.agent, dim, n_actions, config.total_steps, seeds, config.env.grid_size)
    for k in range(5):
        agent.learn(batches[k % len(batches)])
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        for k in range(steps):
            agent.learn(batches[k % len(batches)])
    events = [e for e in prof.key_averages() if e.key in GEMM_OPS]
    flops = sum(e.flops for e in events)
    seconds = sum(e.self_cpu_time_total for e in events) * 1e-6
    if not flops:
        raise SystemExit(f"error: the profiler counted no GEMM FLOPs for {agent_name}")
    return flops / steps / n_members, seconds / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--agents",
        nargs="+",
        default=["dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn"],
        help="agents to measure",
    )
    parser.add_argument("--seeds", type=int, default=8, help="members S (benchmark 3: 8)")
    parser.add_argument(
        "--encoding", default="raw", help="agent.encoding (raw: as benchmark 3 and SB3)"
    )
    parser.add_argument("--steps", type=int, default=50, help="learn steps profiled per agent")
    parser.add_argument("--no-sb3", action="store_true", help="skip the SB3 peer")
    parser.add_argument("--sb3-steps", type=int, default=7000, help="SB3's env steps")
    args = parser.parse_args()
    if min(args.seeds, args.steps, args.sb3_steps) < 1:
        parser.error("--seeds, --steps and --sb3-steps must be >= 1")
    configure_torch(1)  # as the trainers: one thread, subnormals flushed

    peer = None if args.no_sb3 else sb3(args.sb3_steps)
    budget = None if peer is None else GOAL * peer
    if peer is not None:
        print(f"SB3 DQN: {peer:,.0f} env-steps/s; budget {GOAL:g}x = {budget:,.0f} agent-steps/s")
    header = f"{'agent':>20} {'S':>3} {'MFLOP/member':>13} {'GEMM GFLOP/s':>13} {'GEMM floor':>11}"
    print(header + ("" if budget is None else f" {'budget':>8}"))
    shares = []
    for name in args.agents:
        flops, seconds = gemm_profile(name, args.seeds, args.encoding, args.steps)
        floor = args.seeds / seconds
        rate = flops * args.seeds / seconds / 1e9
        line = f"{name:>20} {args.seeds:>3} {flops / 1e6:>13.2f} {rate:>13.1f} {floor:>11,.0f}"
        if budget is not None:
            line += f" {budget:>8,.0f}"
            shares.append(f"{name} {budget / floor:.0%}")
        print(line, flush=True)
    if shares:
        print(
            "budget / GEMM floor (over 100%: the products alone take longer than the goal "
            "allows): " + "; ".join(shares)
        )


if __name__ == "__main__":
    main()
