"""Training throughput (benchmark 2): env-steps/s of our four agents against
Stable-Baselines3's ``DQN`` on UAVNav-v0, same settings, measured in the same run.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/train_throughput.py [--episodes 300] [--rounds 3]

Shared settings: MLP 2 x 128 on the raw paper vector (``agent.encoding=raw``, as SB3's
``MlpPolicy`` reads it), batch 64, one gradient step per env step, buffer 50,000, learning
starts after 64 transitions, hard target copy every 1000 steps (SB3), one torch thread, no
evaluation but the final one, no checkpoints or TensorBoard. Our agents run ``--episodes``
episodes; SB3 runs as many env steps as our DQN took. Goals: our ``dqn`` >= 3x SB3's
env-steps/s, the others >= 2.5x.

Each of ``--rounds`` rounds runs every agent, then SB3, and divides each of our rates by that
round's SB3 rate; the last line is each ratio's median over the rounds.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from uavnav import config as C
from uavnav.agents.buffer import ReplayBuffer
from uavnav.env import ENV_ID, UAVNavEnv
from uavnav.training.loop import configure_torch, train_run

GOALS = {"dqn": 3.0, "double_dqn": 2.5, "noisy_dqn": 2.5, "improved_noisy_dqn": 2.5}


def bench_sets(episodes: int) -> list[str]:
    """Benchmark 2's settings, as ``--set`` overrides of an agent's shipped config."""
    return [
        f"train.episodes={episodes}",
        "train.eval_every=0",
        "train.eval_maps=1",
        "train.checkpoint_every=0",
        "agent.encoding=raw",
        "agent.learning_starts=64",
    ]


def bench_config(agent: str, episodes: int) -> C.RunConfig:
    """Benchmark 2's settings for our ``agent``."""
    return C.build({}, bench_sets(episodes), agent=agent)


def random_batches(cfg: C.RunConfig, n: int, transitions: int = 5000) -> tuple[list, int]:
    """(``n`` replay batches drawn from ``transitions`` random-action transitions of ``cfg``'s
    env, its number of actions)."""
    env = UAVNavEnv(config=cfg.env)
    buffer = ReplayBuffer(env.observation_space.shape, capacity=transitions)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    while len(buffer) < transitions:
        action = int(rng.integers(env.action_space.n))
        nxt, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, nxt, terminated)
        obs = env.reset()[0] if terminated or truncated else nxt
    return [buffer.sample(cfg.agent.batch_size, rng) for _ in range(n)], int(env.action_space.n)


def ours(agent: str, episodes: int) -> tuple[float, int]:
    """(env-steps/s, env steps) of one run of our ``agent``."""
    cfg = bench_config(agent, episodes)
    with tempfile.TemporaryDirectory() as out:
        result = train_run(cfg, out, progress=False, tensorboard=False)
    return result.env_steps / result.wall_time, result.env_steps


def sb3(steps: int, seed: int = 0) -> float:
    """env-steps/s of SB3 DQN for ``steps`` env steps."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    env = gym.make(ENV_ID)
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=3e-4,
        buffer_size=50_000,
        learning_starts=64,
        batch_size=64,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=1000,
        exploration_fraction=0.25,
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - start)


def run_round(episodes: int) -> tuple[dict[str, float], float]:
    """One round: each agent, then SB3 for as many env steps as our dqn took.
    Returns (env-steps/s of each agent's run, SB3's env-steps/s)."""
    rates: dict[str, float] = {}
    steps = 0
    for agent in GOALS:
        rates[agent], n = ours(agent, episodes)
        steps = steps or n
        print(f"{agent:>20}: {rates[agent]:8,.0f} env-steps/s ({n:,} steps)", flush=True)
    peer = sb3(steps)
    print(f"{'SB3 DQN':>20}: {peer:8,.0f} env-steps/s ({steps:,} steps)", flush=True)
    return rates, peer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300, help="episodes of each of our runs")
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="rounds of all the runs; each ratio is ours over SB3's rate in the same round, and "
        "the last line gives each ratio's median over the rounds (default 3)",
    )
    args = parser.parse_args()
    if args.rounds < 1 or args.episodes < 1:
        parser.error("--rounds and --episodes must be >= 1")
    configure_torch(1)
    ratios: dict[str, list[float]] = {}
    for r in range(1, args.rounds + 1):
        print(f"round {r} of {args.rounds}", flush=True)
        rates, peer = run_round(args.episodes)
        for key, rate in rates.items():
            ratios.setdefault(key, []).append(rate / peer)
        print(
            f"round {r} ratio (SB3 {peer:,.0f} env-steps/s): "
            + "; ".join(f"{key} {rate / peer:.2f}x" for key, rate in rates.items()),
            flush=True,
        )
    median = {key: float(np.median(values)) for key, values in ratios.items()}
    print(
        f"ratio, median of {args.rounds} round(s): "
        + "; ".join(f"{a} {median[a]:.2f}x (goal {g}x)" for a, g in GOALS.items())
    )


if __name__ == "__main__":
    main()
