"""The training loop of :mod:`uavnav.train` for ``S`` seeds of one config in one process.

:func:`train_seeds` trains every seed exactly as ``train.train`` would train it alone, but
with the ``S`` networks stacked (:mod:`uavnav.agents.stacked`), so each op of a gradient step
runs once for all seeds. Each seed keeps everything that is its own in ``train.train``: its env
(a :class:`~uavnav.env.uavnav_env.UAVNavEnv` reset with its seed), its replay buffer and buffer
generator, its network initialisation, noise and eps-greedy generators, its success window and
``alpha(n)``, its smoothed loss, its gradient clipping, and its run folder, written by the
same :class:`~uavnav.runfolder.RunFolder` as ``train.train``'s: the same ``config.toml`` (with
its seed), ``metrics.csv``, ``evaluations.csv``, ``tb/``, ``checkpoints/`` (``Agent.state_dict``
of the member) and ``summary.json``.

Seeds step together, one env step each per iteration, so every seed that is still running has
taken the same number of env steps and updates. A seed's episodes end whenever its own do; a
seed whose run is over (``train.episodes`` episodes) is finalised at once and dropped from the
batch, the others go on.

Where it differs from running ``train.train`` once per seed (the numbers do not):

- ``wall_time`` in ``metrics.csv`` and ``summary.json`` is the seed's share of the process's
  clock (each stretch of it split evenly among the seeds running then), so that the seeds'
  times add up to the process's and compare with a run trained alone on one core; and
  ``env_steps_per_s`` is the seed's steps over that share;
- the global ``random`` / ``numpy`` / ``torch`` generators are not reseeded (``train.train``
  seeds them with its seed; neither loop draws from them);
- one process holds all ``S`` replay buffers (``S`` x about 39 MB at the defaults), one
  progress bar counts every seed's episodes, and an error in any seed stops them all;
- member ``i`` reproduces ``train.train`` of its seed bit for bit on CPU with
  ``train.torch_threads = 1`` (the default; tested); with more threads, kernels split work at
  different points and the last bits can differ (:mod:`uavnav.agents.stacked` says why the
  stacked ops round as the single-seed ones).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.agents.buffer import EnsembleReplayBuffer
from uavnav.agents.variants import EnsembleAgent
from uavnav.config import RunConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.evaluate import evaluate, held_out_maps
from uavnav.runfolder import EvaluationHook, RunFolder, RunResult, metrics_row
from uavnav.train import progress_bar, progress_of, torch_settings


@dataclass
class _Seed:
    """One seed's run: its config, run folder, env and per-episode state."""

    config: RunConfig
    folder: RunFolder
    env: UAVNavEnv
    successes: deque
    recent_return: deque
    recent_steps: deque
    episode: int = 1
    ep_return: float = 0.0
    min_signal: float = 0.0
    max_progress: int = 0
    losses: list[float] = field(default_factory=list)
    smoothed: list[float] = field(default_factory=list)
    p_success: float = 0.0
    clock: float = 0.0
    """Seconds of the process's clock charged to this seed (its ``wall_time``)."""
    result: RunResult | None = None


def seed_config(config: RunConfig, seed: int) -> RunConfig:
    """``config`` with ``train.seed = seed`` (validated)."""
    return dataclasses.replace(config, train=dataclasses.replace(config.train, seed=seed))


def train_seeds(
    config: RunConfig,
    seeds: Sequence[int],
    out_dirs: Sequence[str | os.PathLike],
    progress: bool = True,
    tensorboard: bool = True,
    on_evaluation: EvaluationHook | None = None,
) -> list[RunResult]:
    """Train ``config`` once per seed in ``seeds``, seed ``seeds[i]`` into ``out_dirs[i]``.

    ``config.train.seed`` is ignored; each run folder's ``config.toml`` holds its own seed.
    Returns one :class:`~uavnav.runfolder.RunResult` per seed, in order. ``on_evaluation`` is
    called after every seed's held-out evaluations (:data:`~uavnav.runfolder.EvaluationHook`).
    """
    seeds = [int(s) for s in seeds]
    outs = [Path(p) for p in out_dirs]
    if not seeds:
        raise ValueError("train_seeds: seeds must not be empty")
    if len(outs) != len(seeds):
        raise ValueError(f"train_seeds: got {len(seeds)} seeds but {len(outs)} out_dirs")
    if len({p.resolve() for p in outs}) != len(outs):
        raise ValueError("train_seeds: out_dirs must be distinct")
    configs = [seed_config(config, s) for s in seeds]
    with torch_settings(config.train.torch_threads):
        return _train_seeds(config, seeds, outs, configs, progress, tensorboard, on_evaluation)


def _train_seeds(
    config: RunConfig,
    seeds: list[int],
    outs: list[Path],
    configs: list[RunConfig],
    progress: bool,
    tensorboard: bool,
    on_evaluation: EvaluationHook | None,
) -> list[RunResult]:
    tc, ac = config.train, config.agent
    folders = [
        RunFolder(out, cfg, tensorboard=tensorboard, on_evaluation=on_evaluation)
        for out, cfg in zip(outs, configs, strict=True)
    ]

    runs: list[_Seed] = []
    bar = None
    try:
        for folder, cfg in zip(folders, configs, strict=True):
            runs.append(
                _Seed(
                    config=cfg,
                    env=UAVNavEnv(config=config.env),
                    folder=folder.open(),
                    successes=deque(maxlen=tc.success_window),
                    recent_return=deque(maxlen=tc.success_window),
                    recent_steps=deque(maxlen=tc.success_window),
                )
            )
        env0 = runs[0].env
        obs_dim, n_actions = env0.observation_space.shape[0], int(env0.action_space.n)
        agent = EnsembleAgent(
            ac, obs_dim, n_actions, config.total_steps, seeds, config.env.grid_size
        )
        buffer = EnsembleReplayBuffer(len(seeds), (obs_dim,), capacity=ac.buffer_size)
        buffer_rngs = [np.random.default_rng(s + 3) for s in seeds]
        maps = held_out_maps(config.env, tc.eval_maps, tc.eval_seed, ac.gamma)
        bar = progress_bar(tc.episodes * len(seeds), f"{ac.name} x{len(seeds)}", progress)
        _loop(runs, agent, buffer, buffer_rngs, maps, bar)
    finally:
        for folder in folders:
            folder.close()
        if bar is not None:
            bar.close()
    return [run.result for run in runs]


def _loop(
    runs: list[_Seed],
    agent: EnsembleAgent,
    buffer: EnsembleReplayBuffer,
    buffer_rngs: list[np.random.Generator],
    maps,
    bar,
) -> None:
    config = runs[0].config
    tc, ac = config.train, config.agent
    obs = np.zeros((len(runs), buffer.obs_shape[0]), dtype=np.float32)
    for i, run in enumerate(runs):
        obs[i], info = run.env.reset(seed=run.config.train.seed)
        run.min_signal = info["signal"]
    # the runs still going, in member order: member j of the ensemble is run active[j]
    active = list(range(len(runs)))
    step = 0
    start = charged = time.perf_counter()
    next_postfix = start + 0.5  # the postfix summarises every seed: refresh it twice a second
    while active:
        actions = agent.act(obs[active])
        n = len(active)
        next_obs = np.empty((n, obs.shape[1]), dtype=np.float32)
        rewards = np.empty(n)
        terminated = np.zeros(n, dtype=bool)
        done = np.zeros(n, dtype=bool)
        infos = []
        for k, i in enumerate(active):
            o, reward, term, trunc, info = runs[i].env.step(int(actions[k]))
            next_obs[k], rewards[k], terminated[k], done[k] = o, reward, term, term or trunc
            run = runs[i]
            run.ep_return += reward
            run.min_signal = min(run.min_signal, info["signal"])
            run.max_progress = max(run.max_progress, progress_of(info["position"], config.env))
            infos.append(info)
        buffer.add(active, obs[active], actions, rewards, next_obs, terminated)
        obs[active] = next_obs
        step += 1
        agent.after_step(step, [runs[i].p_success for i in active])
        if buffer.size[active[0]] > ac.learning_starts and step % ac.train_every == 0:
            for _ in range(ac.gradient_steps):
                batch = buffer.sample(active, ac.batch_size, [buffer_rngs[i] for i in active])
                losses, smoothed = agent.learn(batch)
                for j, i in enumerate(active):
                    runs[i].losses.append(losses[j])
                    runs[i].smoothed.append(smoothed[j])

        running = list(range(n))  # members whose runs go on after this step
        if done.any():  # the clock since the last charge, split among the seeds that ran
            now = time.perf_counter()
            for i in active:
                runs[i].clock += (now - charged) / n
            charged = now
        for j, i in enumerate(active):
            if not done[j]:
                continue
            run = runs[i]
            _end_episode(
                run,
                agent,
                j,
                infos[j],
                step,
                run.clock,
                maps,
                (buffer, i, buffer_rngs[i]),
            )
            if bar is not None:
                bar.update(1)
            if run.episode == tc.episodes:
                _finish(run, agent, j, step, run.clock)
                running.remove(j)
            else:
                run.episode += 1
                obs[i], info = run.env.reset()
                run.ep_return, run.min_signal, run.max_progress = 0.0, info["signal"], 0
                run.losses, run.smoothed = [], []
        if len(running) < n:  # finished seeds leave the ensemble at once
            active = [active[j] for j in running]
            if active:
                agent.select_members(running)
        now = time.perf_counter()
        if bar is not None and active and now >= next_postfix:
            seeds = [runs[i] for i in active]
            bar.set_postfix_str(_postfix(seeds, agent, step, now - start), refresh=False)
            next_postfix = now + 0.5


def _end_episode(
    run: _Seed,
    agent: EnsembleAgent,
    member: int,
    info: dict[str, Any],
    step: int,
    elapsed: float,
    maps,
    replay: tuple[EnsembleReplayBuffer, int, np.random.Generator],
) -> None:
    """``train.train``'s end of an episode, for one seed: metrics row, evaluation, checkpoint
    (and the same resume state ``train.train`` writes, so ``uavnav train --resume`` goes on
    from it exactly)."""
    folder, episode = run.folder, run.episode
    run.successes.append(bool(info["is_success"]))
    run.recent_return.append(run.ep_return)
    run.recent_steps.append(info["step"])
    run.p_success = sum(run.successes) / len(run.successes)
    folder.episode(
        metrics_row(
            episode=episode,
            ep_return=run.ep_return,
            steps=info["step"],
            success=info["is_success"],
            collision=info["collision"],
            min_signal=run.min_signal,
            max_progress=run.max_progress,
            alpha=agent.alpha[member],
            epsilon=agent.epsilon,
            lr=agent.lr,
            losses=run.losses,
            smoothed=run.smoothed,
            env_steps=step,
            wall_time=elapsed,
        )
    )
    evaluate_now, checkpoint_now = folder.evaluation_due(episode), folder.checkpoint_due(episode)
    if not (evaluate_now or checkpoint_now):
        return
    single = agent.member_agent(member)
    if evaluate_now:
        folder.evaluation(episode, step, evaluate(single.greedy, run.config.env, maps))
    if checkpoint_now:
        folder.checkpoint(single, episode, step)
    if folder.resume_due(episode):
        buffer, index, buffer_rng = replay
        folder.resume_checkpoint(
            single,
            episode,
            step,
            buffer.member_state_dict(index),
            buffer_rng,
            run.env.np_random,
            run.successes,
            run.recent_return,
            run.recent_steps,
            elapsed,
        )


def _finish(run: _Seed, agent: EnsembleAgent, member: int, step: int, wall: float) -> None:
    """``train.train``'s end of a run, for one seed: final checkpoint, summary.json."""
    run.result = run.folder.finish(agent.member_agent(member), step, wall)


def _postfix(runs: list[_Seed], agent: EnsembleAgent, step: int, elapsed: float) -> str:
    finished = [r for r in runs if r.successes]  # seeds with at least one episode
    if not finished:
        return ""
    success = np.mean([np.mean(r.successes) for r in finished])
    returns = np.mean([np.mean(r.recent_return) for r in finished])
    steps = np.mean([np.mean(r.recent_steps) for r in finished])
    explore = f"alpha {np.mean(agent.alpha):.2f}" if agent.noisy else f"eps {agent.epsilon:.2f}"
    rate = step / elapsed if elapsed > 0 else 0.0
    return (
        f"return {returns:7.2f} steps {steps:4.1f} success {success:4.0%} {explore} "
        f"{len(runs)} seeds running, {rate:,.0f} steps/s each"
    )


__all__ = ["seed_config", "train_seeds"]
