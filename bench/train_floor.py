"""What bounds a training step: each agent's env step against the arithmetic it cannot skip
and against the budget its goal leaves, in one run.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/train_floor.py [--episodes 300] [--repeats 2000]

Benchmark 2's settings (``train_throughput.py``: raw paper vector, batch 64, one gradient step
per env step, one torch thread). Per agent:

- ``step``: one env step of ``train()`` (act, env step, buffer add, schedules, sample, learn),
  from the same run ``train_throughput.py`` makes;
- ``GEMMs``: the step's matrix products alone, on tensors of its shapes, back to back: acting
  (one row through every layer; noisy agents only, eps-greedy ones often skip it), the learn
  step's forward chains over the batch (the online network, the Double target's online
  selector where the agent has one, the target network) and its backward pass (every layer's
  weight gradient, every layer's but the first's input gradient);
- ``Adam``: the fused Adam kernel alone on the agent's trained parameters;
- ``env``: the single env's step alone (random actions, resets included);
- ``floor``: their sum, what the step takes if everything else (the small ops, the replay
  sample, Python) took no time;
- ``budget``: ``1 / (goal x SB3's env-steps/s)``, SB3 ``DQN`` measured in the same run.

It prints each agent's floor as a share of its budget last: a share near or over 100% means
the goal needs less arithmetic than the algorithm does, not less overhead.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

from train_throughput import GOALS, ours, sb3
from uavnav import config as C
from uavnav.agents import make_agent
from uavnav.agents.optim import fused_adam_update
from uavnav.env import UAVNavEnv
from uavnav.training.loop import configure_torch

BATCH = 64


def per_call_us(fn: Callable[[], object], repeats: int) -> float:
    """Median over 5 rounds of ``fn``'s time per call (us), after a warm-up round."""
    rounds = []
    for r in range(6):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        if r:
            rounds.append((time.perf_counter() - start) / repeats * 1e6)
    return float(np.median(rounds))


def layer_shapes(agent) -> list[tuple[int, int]]:
    """``(out, in)`` of each affine layer of the agent's online network, input to output."""
    if agent.core.hand is None:
        raise ValueError(f"{agent.cfg.name}: its network is not an affine chain")
    shapes = []
    for a in agent.core.hand[0].chain:
        w = a.layer.weight_mu if a.noisy else a.layer.weight
        shapes.append(tuple(w.shape[-2:]))  # [members, out, in]
    return shapes


def gemm_step(shapes: list[tuple[int, int]], double: bool, acts: bool) -> Callable[[], None]:
    """One env step's matrix products for layers ``shapes``, as ``HandGrad`` issues them;
    ``acts``: with the one-row forward of acting (an eps-greedy agent skips it when it explores,
    so it is left out for those: the floor stays a lower bound)."""
    g = torch.Generator().manual_seed(0)
    weights = [torch.randn(o, i, generator=g) * 0.05 for o, i in shapes]
    biases = [torch.randn(o, generator=g) for o, _ in shapes]
    inputs = {rows: [torch.rand(rows, i, generator=g) for _, i in shapes] for rows in (1, BATCH)}
    grads = [torch.randn(BATCH, o, generator=g) for o, _ in shapes]
    forwards = [1] * acts + [BATCH] * (3 if double else 2)  # act, online, [selector], target

    def step() -> None:
        for rows in forwards:
            for w, b, x in zip(weights, biases, inputs[rows], strict=True):
                torch.addmm(b, x, w.t())
        for k, (w, x, gk) in enumerate(zip(weights, inputs[BATCH], grads, strict=True)):
            gk.t().mm(x)
            if k:
                gk.mm(w)

    return step


def adam_step(agent) -> Callable[[], None]:
    """The fused Adam kernel on copies of the agent's trained parameters."""
    params = [p.detach().clone() for p in agent.core.trained_params]
    grads = [torch.randn_like(p) * 1e-3 for p in params]
    avgs = [torch.zeros_like(p) for p in params]
    sqs = [torch.zeros_like(p) for p in params]
    steps = [torch.zeros((), dtype=torch.float32) for _ in params]
    lr = agent.cfg.lr
    return lambda: fused_adam_update(params, grads, avgs, sqs, steps, lr, (0.9, 0.999), 1e-8)


def env_step(cfg) -> Callable[[], None]:
    env = UAVNavEnv(config=cfg.env)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def step() -> None:
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            env.reset()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300, help="episodes of each of our runs")
    parser.add_argument("--repeats", type=int, default=2000, help="calls per timing round")
    args = parser.parse_args()
    if args.episodes < 1 or args.repeats < 1:
        parser.error("--episodes and --repeats must be >= 1")
    configure_torch(1)
    rows, dqn_steps = {}, 0
    for name in GOALS:
        rate, n = ours(name, args.episodes)
        dqn_steps = dqn_steps or n
        cfg = C.build({}, ["agent.encoding=raw"], agent=name)
        agent = make_agent(cfg.agent, 97, 5, cfg.total_steps, 0, cfg.env.grid_size)
        rows[name] = {
            "step": 1e6 / rate,
            "GEMMs": per_call_us(
                gemm_step(layer_shapes(agent), cfg.agent.double, agent.noisy), args.repeats
            ),
            "Adam": per_call_us(adam_step(agent), args.repeats),
            "env": per_call_us(env_step(cfg), args.repeats),
        }
        rows[name]["floor"] = rows[name]["GEMMs"] + rows[name]["Adam"] + rows[name]["env"]
    peer = sb3(dqn_steps)
    print(f"SB3 DQN: {peer:,.0f} env-steps/s ({dqn_steps:,} steps), {1e6 / peer:,.0f} us a step")
    columns = ("step", "GEMMs", "Adam", "env", "floor", "budget")
    print(f"{'us per env step':>20}" + "".join(f"{c:>9}" for c in columns))
    for name, row in rows.items():
        row["budget"] = 1e6 / (GOALS[name] * peer)
        print(f"{name:>20}" + "".join(f"{row[c]:9,.0f}" for c in columns))
    print(
        "floor / budget: "
        + "; ".join(
            f"{name} {row['floor'] / row['budget']:.0%} (step {row['step'] / row['budget']:.0%},"
            f" goal {GOALS[name]}x)"
            for name, row in rows.items()
        )
    )


if __name__ == "__main__":
    main()
