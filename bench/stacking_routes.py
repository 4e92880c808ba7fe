"""Two ways to train ``S`` seeds of one network as one: the layer swap the learner uses
(:class:`uavnav.agents.stacked.EnsembleQNetwork`) against ``torch.func`` (``stack_module_state``
+ ``functional_call`` + ``vmap``), in one run.

    .venv/bin/python bench/stacking_routes.py [--seeds 1 3 6] [--steps 300] [--rounds 2]

Per agent (the tuned DQN, ``configs/tuned/dqn.toml``, and the shipped Improved Noisy DQN) and
stack size: the same ``S`` networks (``make_network``, seeds 0..S-1) stacked both ways, checked
to give the same Q-values, then one step each on the same encoded replay batch (batch 128):
the forward over the features, a squared TD-style loss, ``backward()`` and
``torch.optim.Adam(fused=True)``. Printed: CPU us per step of each route, A B per round, and
torch.func's time over the layer swap's. One torch thread.
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import torch
from torch.func import functional_call, stack_module_state, vmap

from uavnav import config as C
from uavnav.agents.networks import EncodedQNetwork
from uavnav.agents.stacked import EnsembleQNetwork
from uavnav.agents.variants import make_network
from uavnav.training.loop import configure_torch

TUNED_DQN = Path(__file__).resolve().parents[1] / "src/uavnav/configs/tuned/dqn.toml"
OBS_DIM, N_ACTIONS, BATCH = 97, 5, 128  # the paper observation of the default 15 x 15 map


def per_step_us(step, n: int) -> float:
    for _ in range(20):
        step()
    start = time.process_time()
    for _ in range(n):
        step()
    return (time.process_time() - start) / n * 1e6


def routes(cfg: C.AgentConfig, n_members: int):
    """(layer-swap step, torch.func step, max |Q difference|) for ``n_members`` seeds."""
    nets = []
    for seed in range(n_members):
        torch.manual_seed(seed)
        nets.append(make_network(cfg, OBS_DIM, N_ACTIONS))
    bodies = [n.body if isinstance(n, EncodedQNetwork) else n for n in nets]
    obs = torch.rand(n_members, BATCH, OBS_DIM)
    with torch.no_grad():  # the learner encodes once and feeds the features to both networks
        features = torch.stack([nets[0].encode(obs[i]) for i in range(n_members)])
    actions = torch.randint(0, N_ACTIONS, (n_members, BATCH, 1))
    target = torch.randn(n_members, BATCH)

    swap = EnsembleQNetwork(bodies)
    opt_swap = torch.optim.Adam([p for p in swap.parameters() if p.requires_grad], fused=True)

    params, buffers = stack_module_state(bodies)
    trained = dict(bodies[0].named_parameters())
    params = {k: v.detach().requires_grad_(trained[k].requires_grad) for k, v in params.items()}
    base = copy.deepcopy(bodies[0]).to("meta")
    q_func = vmap(lambda p, b, x: functional_call(base, (p, b), (x,)))
    opt_func = torch.optim.Adam([p for p in params.values() if p.requires_grad], fused=True)

    def step(q_of, optimizer):
        def run():
            q = q_of().gather(2, actions).squeeze(2)
            loss = (q - target).square().mean(dim=1).sum()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        return run

    with torch.no_grad():
        diff = (swap.from_features(features) - q_func(params, buffers, features)).abs().max()
    return (
        step(lambda: swap.from_features(features), opt_swap),
        step(lambda: q_func(params, buffers, features), opt_func),
        float(diff),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 3, 6], help="stack sizes")
    parser.add_argument("--steps", type=int, default=300, help="timed steps per route and round")
    parser.add_argument("--rounds", type=int, default=2, help="A B rounds per stack size")
    args = parser.parse_args()
    if min(args.seeds + [args.steps, args.rounds]) < 1:
        parser.error("--seeds, --steps and --rounds must be >= 1")
    configure_torch(1)
    agents = {
        "tuned dqn": C.build(C.load_toml(str(TUNED_DQN))).agent,
        "improved_noisy_dqn": C.build({"agent": {"name": "improved_noisy_dqn"}}).agent,
    }
    print(f"{'agent':>20} {'S':>2} {'max |dQ|':>9}   us a step: layer swap / torch.func (ratio)")
    for name, cfg in agents.items():
        for n in args.seeds:
            swap, func, diff = routes(cfg, n)
            cells = []
            for _ in range(args.rounds):
                a, b = per_step_us(swap, args.steps), per_step_us(func, args.steps)
                cells.append(f"{a:,.0f} / {b:,.0f} ({b / a:.2f}x)")
            print(f"{name:>20} {n:>2} {diff:>9.1e}   " + "; ".join(cells), flush=True)


if __name__ == "__main__":
    main()
