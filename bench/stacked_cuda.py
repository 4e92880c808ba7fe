"""Stacked training throughput on a CUDA device at S = 1, 8 and 64 members, against the CPU at
S = 1 and 8, in agent-steps/s (members x loop iterations / s).

    .venv/bin/python bench/stacked_cuda.py [--agents dqn improved_noisy_dqn] [--steps 2000]
        [--cpu-only]

Per agent (its shipped config, ``agent.device`` set) and S: an ``Agent`` and a
``ReplayBuffer`` (one row per member) filled first with random env transitions; ``--steps``
iterations of act + after_step + sample + learn (no env: acting reads the stored observations),
timed after a warm-up, from the step where epsilon reaches its floor. Ratios are to S = 1 on the
same device. Without a CUDA device it says so and runs the CPU rows only.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
import torch

from uavnav import config as C
from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.variants import Agent
from uavnav.env import UAVNavEnv
from uavnav.training.loop import configure_torch

TRANSITIONS = 1000  # per member's buffer
WARM_UP = 20  # untimed iterations first
ROWS = {"cuda": (1, 8, 64), "cpu": (1, 8)}


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def random_transitions(config: C.RunConfig) -> tuple[list[np.ndarray], int]:
    """(``TRANSITIONS`` random-action transitions as arrays, the number of actions)."""
    env = UAVNavEnv(config=config.env)
    rng = np.random.default_rng(0)
    rows = []
    obs, _ = env.reset(seed=0)
    while len(rows) < TRANSITIONS:
        action = int(rng.integers(env.action_space.n))
        nxt, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, reward, nxt, float(terminated)))
        obs = env.reset()[0] if terminated or truncated else nxt
    return [np.asarray(column) for column in zip(*rows, strict=True)], int(env.action_space.n)


def agent_steps(config: C.RunConfig, device: str, members: int, steps: int) -> float:
    """Agent-steps/s of ``steps`` iterations of ``members`` members on ``device``."""
    (obs, actions, rewards, nxt, term), n_actions = random_transitions(config)
    cfg, dim = dataclasses.replace(config.agent, device=device), obs.shape[1]
    seeds = list(range(members))  # also the members' rows of the buffer
    agent = Agent(cfg, dim, n_actions, config.total_steps, seeds, config.env.grid_size)
    buffer = ReplayBuffer((dim,), capacity=TRANSITIONS, rows=members)
    arrays = (obs, actions, rewards, nxt, term)
    for k in range(TRANSITIONS):  # every member's buffer holds the same transitions
        buffer.add(*(np.broadcast_to(a[k], (members, *a.shape[1:])) for a in arrays))
    rngs = [np.random.default_rng(s + 3) for s in seeds]
    rates, offsets = [0.5] * members, 7 * np.arange(members)
    first = cfg.eps_decay_steps  # epsilon at its floor: eps-greedy agents act through the net
    start = 0.0
    for k in range(WARM_UP + steps):
        if k == WARM_UP:
            if agent.device.type == "cuda":
                torch.cuda.synchronize(agent.device)
            start = time.perf_counter()
        agent.act(obs[(k + offsets) % TRANSITIONS])
        agent.after_step(first + k, rates)
        agent.learn(buffer.sample(cfg.batch_size, rngs))  # its .tolist() syncs
    return members * steps / (time.perf_counter() - start)


def main() -> None:
    parser = Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=list(C.PAPER_AGENTS), help="agents")
    parser.add_argument("--steps", type=int, default=2000, help="timed iterations per row")
    parser.add_argument("--cpu-only", action="store_true", help="only the CPU rows")
    args = parser.parse_args()
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    unknown = [a for a in args.agents if a not in C.PAPER_AGENTS]
    if unknown:
        parser.error(f"unknown agent(s) {', '.join(unknown)} (valid: {', '.join(C.PAPER_AGENTS)})")
    devices = ["cuda", "cpu"]
    if not torch.cuda.is_available():
        print("no CUDA device (torch.cuda.is_available() is false): the CPU rows only")
        devices = ["cpu"]
    elif args.cpu_only:
        devices = ["cpu"]
    else:
        print(f"CUDA device: {torch.cuda.get_device_name()}")
    configure_torch(1)
    print(f"{'agent':<20} {'device':>6} {'S':>3} {'agent-steps/s':>14} {'x S=1':>7}", flush=True)
    for name in args.agents:
        config = C.build({}, [], agent=name)
        for device in devices:
            base = None
            for members in ROWS[device]:
                rate = agent_steps(config, device, members, args.steps)
                base = base or rate
                print(
                    f"{name:<20} {device:>6} {members:>3} {rate:>14,.0f} {rate / base:>6.2f}x",
                    flush=True,
                )


if __name__ == "__main__":
    main()
