"""Learner speed of two source trees side by side: ``Agent.learn`` calls per second on
replay batches, and acting steps (``act`` + ``after_step``) per second, at 1 seed and at 5
stacked seeds, for the tuned DQN (``configs/tuned/dqn.toml``) and the shipped Improved Noisy
DQN.

    .venv/bin/python bench/learner_speed.py --before /path/to/old/src [--rounds 5]
    .venv/bin/python bench/learner_speed.py --before-rev 93a2b3c    # a temporary git worktree

Each side runs in its own subprocess (``PYTHONPATH`` = its ``src``, one torch thread), A B A B
for ``--rounds`` rounds; a worker times every case in blocks after a warm-up and reports its
median block, in process CPU time (one thread: the time its ops took, not the time other
processes on shared cores held the CPU). The table gives, per case, each side's min and
median over the rounds and the ratio of the medians (new / old per second: under 1 means the
new tree is slower).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()
NEW_SRC = HERE.parents[1] / "src"
TUNED_DQN = NEW_SRC / "uavnav" / "configs" / "tuned" / "dqn.toml"
#: the process's CPU time: on shared cores, wall time mostly measures who else ran
CLOCK = time.process_time
CASES = [(agent, members) for agent in ("tuned_dqn", "improved_noisy_dqn") for members in (1, 5)]


# ---------------------------------------------------------------------------- worker
def replay(env_config, members: int, steps: int = 2_000):
    """``members`` seeds' random-policy transitions: numpy arrays ``[S, steps, ...]``."""
    import numpy as np

    from uavnav.env import UAVNavEnv

    fields = [[] for _ in range(5)]
    for m in range(members):
        env, rows = UAVNavEnv(config=env_config), [[] for _ in range(5)]
        rng = np.random.default_rng(m)
        obs, _ = env.reset(seed=m)
        for _ in range(steps):
            action = int(rng.integers(env.action_space.n))
            nxt, reward, terminated, truncated, _ = env.step(action)
            for row, value in zip(rows, (obs, action, reward, nxt, terminated), strict=True):
                row.append(value)
            obs = env.reset()[0] if terminated or truncated else nxt
        for field, row in zip(fields, rows, strict=True):
            field.append(np.asarray(row))
    return [np.stack(f) for f in fields], env


def worker(agent_name: str, members: int, blocks: int, calls: int) -> dict[str, float]:
    """Median seconds per ``learn`` and per acting step of one case, in this tree."""
    import numpy as np
    import torch

    from uavnav import config as C
    from uavnav.agents import ReplayBufferSamples, variants

    torch.set_num_threads(1)
    if agent_name == "tuned_dqn":
        cfg = C.build(C.load_toml(TUNED_DQN))
    else:
        cfg = C.build({}, [], agent=agent_name)
    (obs, actions, rewards, nxt, terminated), env = replay(cfg.env, members)
    learner = getattr(variants, "EnsembleAgent", variants.Agent)  # older trees: EnsembleAgent
    agent = learner(
        cfg.agent,
        obs.shape[-1],
        int(env.action_space.n),
        cfg.total_steps,
        list(range(members)),
        cfg.env.grid_size,
    )
    rng = np.random.default_rng(0)
    batch_size = cfg.agent.batch_size

    def batch():
        idx = rng.integers(obs.shape[1], size=(members, batch_size))
        take = [
            np.take_along_axis(a, idx.reshape(*idx.shape, *[1] * (a.ndim - 2)), 1)
            for a in (obs, actions, rewards, nxt, terminated)
        ]
        return ReplayBufferSamples(
            torch.from_numpy(take[0].astype(np.float32)),
            torch.from_numpy(take[1].astype(np.int64)),
            torch.from_numpy(take[2].astype(np.float32)),
            torch.from_numpy(take[3].astype(np.float32)),
            torch.from_numpy(take[4].astype(np.float32)),
        )

    batches = [batch() for _ in range(16)]
    states = [np.ascontiguousarray(obs[:, i].astype(np.float32)) for i in range(16)]
    rates = [0.5] * members

    def learn_block() -> float:
        start = CLOCK()
        for i in range(calls):
            agent.learn(batches[i % 16])
        return (CLOCK() - start) / calls

    step = [cfg.total_steps // 4]  # past the exploration decays: acting runs the network

    def act_block() -> float:
        start = CLOCK()
        for i in range(calls):
            step[0] += 1
            agent.act(states[i % 16])
            agent.after_step(step[0], rates)
        return (CLOCK() - start) / calls

    learn_block(), act_block()  # warm-up
    learn = [learn_block() for _ in range(blocks)]
    act = [act_block() for _ in range(blocks)]
    return {"learn": statistics.median(learn), "act": statistics.median(act)}


# ---------------------------------------------------------------------------- driver
def run_side(src: Path, blocks: int, calls: int) -> dict[str, dict[str, float]]:
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    out = {}
    for agent, members in CASES:
        cmd = [sys.executable, str(HERE), "--worker", agent, str(members), str(blocks), str(calls)]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            sys.exit(f"worker {agent} x{members} in {src} failed:\n{done.stderr}")
        out[f"{agent} x{members}"] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


def old_tree(args) -> tuple[Path, tempfile.TemporaryDirectory | None]:
    if args.before:
        return Path(args.before).resolve(), None
    tmp = tempfile.TemporaryDirectory()
    subprocess.run(
        [
            "git",
            "-C",
            str(HERE.parents[1]),
            "worktree",
            "add",
            "--detach",
            tmp.name,
            args.before_rev,
        ],
        check=True,
        capture_output=True,
    )
    return Path(tmp.name) / "src", tmp


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        agent, members, blocks, calls = sys.argv[2], *map(int, sys.argv[3:6])
        print(json.dumps(worker(agent, members, blocks, calls)))
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    side = parser.add_mutually_exclusive_group(required=True)
    side.add_argument("--before", help="the old tree's src folder")
    side.add_argument("--before-rev", help="a git rev, checked out into a temporary worktree")
    parser.add_argument("--after", default=str(NEW_SRC), help="the new tree's src folder")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--blocks", type=int, default=5, help="timed blocks per worker")
    parser.add_argument("--calls", type=int, default=100, help="calls per block")
    args = parser.parse_args()
    before, tmp = old_tree(args)
    sides = {"old": before, "new": Path(args.after).resolve()}
    results: dict[str, list] = {"old": [], "new": []}
    try:
        for r in range(args.rounds):
            for name, src in sides.items():  # A B A B
                results[name].append(run_side(src, args.blocks, args.calls))
                print(f"round {r + 1}/{args.rounds} {name} done", file=sys.stderr)
    finally:
        if tmp is not None:
            subprocess.run(
                ["git", "-C", str(HERE.parents[1]), "worktree", "remove", "--force", tmp.name],
                check=False,
                capture_output=True,
            )
            tmp.cleanup()
    print(f"{args.rounds} rounds, old = {before}, new = {sides['new']}; per second, min / median")
    print(
        f"{'case':<24} {'what':<6} {'old min':>9} {'old med':>9} {'new min':>9} {'new med':>9}"
        f" {'new/old':>8}"
    )
    for case in results["old"][0]:
        for what in ("learn", "act"):
            rates = {n: [1.0 / res[case][what] for res in results[n]] for n in results}
            old, new = rates["old"], rates["new"]
            print(
                f"{case:<24} {what:<6} {min(old):9,.0f} {statistics.median(old):9,.0f} "
                f"{min(new):9,.0f} {statistics.median(new):9,.0f} "
                f"{statistics.median(new) / statistics.median(old):7.2f}x"
            )


if __name__ == "__main__":
    main()
