"""Training throughput (issue 5, benchmark 2): env-steps/s of our four agents against
Stable-Baselines3's ``DQN`` on UAVNav-v0, same settings, measured in the same run.

    .venv/bin/pip install -e ".[bench]"      # stable-baselines3
    .venv/bin/python bench/train_throughput.py [--episodes 300] [--rounds 3] [--no-compiled]

Shared settings: MLP 2 x 128 on the raw paper vector (``agent.encoding=raw``, as SB3's
``MlpPolicy`` reads it), batch 64, one gradient step per env step, buffer 50,000, learning
starts after 64 transitions, hard target copy every 1000 steps (SB3), one torch thread, no
evaluation, checkpoints or TensorBoard. Our agents run ``--episodes`` episodes; SB3 runs as many
env steps as our DQN took. Goals: our ``dqn`` >= 3x SB3's env-steps/s, the others >= 2.5x.

This machine's speed drifts by 10-50% within minutes, so one run's ratio is a draw: each of
``--rounds`` rounds runs everything once, SB3 twice (after our eager runs and after the
compiled ones), and divides each of our rates by the mean of that round's SB3 rates; the last
line is each ratio's median over the rounds.

Then (unless ``--no-compiled``) the same runs with ``agent.compile = true``, the opt-in compiled
gradient step (other float rounding than the default eager step): each agent's step is compiled
once in this process before its run, and the time that took is printed beside the rate.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

from uavnav import config as C
from uavnav.agents import make_agent
from uavnav.agents.buffer import ReplayBuffer
from uavnav.env import ENV_ID, UAVNavEnv
from uavnav.train import train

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


def bench_config(agent: str, episodes: int, compiled: bool = False) -> C.RunConfig:
    """Benchmark 2's settings for our ``agent`` (``compiled``: with ``agent.compile``)."""
    return C.build({}, bench_sets(episodes) + ["agent.compile=true"] * compiled, agent=agent)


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


def compile_once(cfg: C.RunConfig) -> float:
    """Compile ``cfg``'s gradient step and act in this process (a throwaway agent's first step
    on random transitions and its first act; ``train()``'s agent then finds the compiled code);
    seconds it took."""
    (batch,), n_actions = random_batches(cfg, 1, transitions=cfg.agent.batch_size)
    dim = batch.observations.shape[-1]
    agent = make_agent(cfg.agent, dim, n_actions, cfg.total_steps, 0, cfg.env.grid_size)
    start = time.perf_counter()
    agent.learn(batch)
    agent.epsilon = 0.0  # act through the network
    agent.act(batch.observations[0].numpy())
    return time.perf_counter() - start


def ours(agent: str, episodes: int, compiled: bool = False) -> tuple[float, int]:
    """(env-steps/s, env steps) of one run of our ``agent`` (``compiled``: ``agent.compile``,
    compiled before the run by :func:`compile_once`)."""
    cfg = bench_config(agent, episodes, compiled)
    with tempfile.TemporaryDirectory() as out:
        result = train(cfg, out, progress=False, tensorboard=False)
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


def run_round(episodes: int, compiled_too: bool) -> tuple[dict[str, float], float]:
    """One round: each agent eager, SB3, each agent with ``agent.compile``, SB3 again.
    Returns (env-steps/s of each run, keyed ``agent`` or ``agent compiled``; SB3's rate, the
    mean of its two runs, which bracket the compiled runs)."""
    rates: dict[str, float] = {}
    steps = 0
    for agent in GOALS:
        rates[agent], n = ours(agent, episodes)
        steps = steps or n  # SB3 runs as many env steps as our dqn took
        print(f"{agent:>29}: {rates[agent]:8,.0f} env-steps/s ({n:,} steps)", flush=True)
    peers = [sb3(steps)]
    print(f"{'SB3 DQN':>29}: {peers[-1]:8,.0f} env-steps/s ({steps:,} steps)", flush=True)
    if compiled_too:
        for agent in GOALS:
            seconds = compile_once(bench_config(agent, episodes, compiled=True))
            key = f"{agent} compiled"
            rates[key], n = ours(agent, episodes, compiled=True)
            print(
                f"{key:>29}: {rates[key]:8,.0f} env-steps/s ({n:,} steps;"
                f" compiling took {seconds:.1f} s before the run)",
                flush=True,
            )
        peers.append(sb3(steps))
        print(f"{'SB3 DQN':>29}: {peers[-1]:8,.0f} env-steps/s ({steps:,} steps)", flush=True)
    return rates, float(np.mean(peers))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300, help="episodes of each of our runs")
    parser.add_argument(
        "--no-compiled",
        action="store_true",
        help="skip the runs with agent.compile (the opt-in compiled gradient step)",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="rounds of all the runs; each ratio is ours over SB3's rate in the same round, and "
        "the last line gives each ratio's median over the rounds (default 3)",
    )
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    torch.set_num_threads(1)
    ratios: dict[str, list[float]] = {}
    for r in range(1, args.rounds + 1):
        print(f"round {r} of {args.rounds}", flush=True)
        rates, peer = run_round(args.episodes, not args.no_compiled)
        for key, rate in rates.items():
            ratios.setdefault(key, []).append(rate / peer)
        print(
            f"round {r} ratio (SB3 {peer:,.0f} env-steps/s, the mean of its runs): "
            + "; ".join(f"{key} {rate / peer:.2f}x" for key, rate in rates.items()),
            flush=True,
        )
    median = {key: float(np.median(values)) for key, values in ratios.items()}
    line = f"ratio, median of {args.rounds} round(s): " + "; ".join(
        f"{a} {median[a]:.2f}x (goal {g}x)" for a, g in GOALS.items()
    )
    if not args.no_compiled:
        line += "; with agent.compile: " + "; ".join(
            f"{a} {median[a + ' compiled']:.2f}x" for a in GOALS
        )
    print(line)


if __name__ == "__main__":
    main()
