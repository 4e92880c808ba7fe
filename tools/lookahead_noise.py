"""What exploration noise can find with one-step knowledge and no learning (docs/decisions.md,
"Progress shaping").

The learnt Q is replaced by the exact one-step reward of each action (the env's own reward
table: collisions, the goal and any shaping included) plus Gaussian noise, and the UAV acts
greedily on it. The noise is drawn

- ``cell``: per (cell, action), held for the whole episode (a network whose noise is held);
- ``global``: one vector of 5, held for the episode (the same bias in every cell);
- ``step``: a fresh vector of 5 every step.

It prints the success rate and the mean max_progress (largest x + y reached) per setting.

    python tools/lookahead_noise.py --r-progress 0,10,20 --sigma 0.05,0.2,0.5,1,3 --maps 400
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import uavnav  # noqa: F401  (registers the env)

MODES = ("cell", "global", "step")


def rollouts(r_progress: float, step_cost: float, sigma: float, mode: str, maps: int, seed: int):
    """``(success rate, mean max_progress)`` of the noisy one-step-greedy policy."""
    env = gym.make("uavnav/UAVNav-v0", r_progress=r_progress, step_cost=step_cost).unwrapped
    rng = np.random.default_rng(seed)
    a = env.config.grid_size
    successes, progress = 0, []
    for _ in range(maps):
        env.reset(seed=int(rng.integers(2**31)))
        reward = env.tables.reward  # [cells, 5]
        if mode == "cell":
            held = sigma * rng.standard_normal(reward.shape)
        elif mode == "global":
            held = np.broadcast_to(sigma * rng.standard_normal(reward.shape[1]), reward.shape)
        else:
            held = None
        done, best, info = False, 0, {}
        while not done:
            x, y = env.position
            cell = x * a + y
            noise = sigma * rng.standard_normal(reward.shape[1]) if held is None else held[cell]
            _, _, terminated, truncated, info = env.step(int(np.argmax(reward[cell] + noise)))
            best = max(best, sum(env.position))
            done = terminated or truncated
        successes += bool(info["is_success"])
        progress.append(best)
    return successes / maps, float(np.mean(progress))


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--r-progress", default="0,10,20", help="env.r_progress values")
    p.add_argument("--step-cost", type=float, default=0.0, help="env.step_cost")
    p.add_argument("--sigma", default="0.05,0.2,0.5,1,3", help="noise standard deviations")
    p.add_argument("--modes", default=",".join(MODES), help="cell, global and/or step")
    p.add_argument("--maps", type=int, default=400, help="random maps per setting")
    p.add_argument("--seed", type=int, default=0, help="seed of the maps and the noise")
    args = p.parse_args()
    sigmas = _floats(args.sigma)
    print("| r_progress | noise | " + " | ".join(f"sigma {s:g}" for s in sigmas) + " |")
    print("|---|---|" + "---|" * len(sigmas))
    for rp in _floats(args.r_progress):
        for mode in args.modes.split(","):
            cells = []
            for s in sigmas:
                rate, prog = rollouts(rp, args.step_cost, s, mode, args.maps, args.seed)
                cells.append(f"{100 * rate:.1f}% ({prog:.1f})")
            print(f"| {rp:g} | {mode} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
