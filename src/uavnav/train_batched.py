"""The training loop of :mod:`uavnav.train` for ``S`` seeds of one config in one process.

:func:`train_seeds` trains every seed exactly as ``train.train`` would train it alone, but
with the ``S`` networks stacked (:mod:`uavnav.agents.ensemble`), so each op of a gradient step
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
batch, the others go on. With ``agent.compile`` a finished seed may stay in the ensemble a
while, acting and learning unseen: dropping it changes the member count, which compiles the
graphs again (tens of seconds with a cold cache), so it leaves only when the rest of the run
saves more than that (:func:`_drop_pays`). A kept seed changes no other seed's arithmetic
(each member's is its own; tested bit for bit on the eager step), though a compiled graph for
another member count may round in its own order.

Where it differs from running ``train.train`` once per seed (the numbers do not):

- ``wall_time`` in ``metrics.csv`` and ``summary.json`` is time since the batch started, shared
  by all seeds, and ``env_steps_per_s`` is the seed's steps over that time;
- the global ``random`` / ``numpy`` / ``torch`` generators are not reseeded (``train.train``
  seeds them with its seed; neither loop draws from them);
- one process holds all ``S`` replay buffers (``S`` x about 39 MB at the defaults), one
  progress bar counts every seed's episodes, and an error in any seed stops them all;
- member ``i`` reproduces ``train.train`` of its seed bit for bit on CPU with
  ``train.torch_threads = 1`` (the default; tested); with more threads, kernels split work at
  different points and the last bits can differ. The ops that compute it differently yet
  equally are listed in :mod:`uavnav.agents.ensemble`.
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

from uavnav.agents.ensemble import EnsembleAgent, EnsembleReplayBuffer
from uavnav.config import RunConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.evaluate import evaluate, held_out_maps
from uavnav.runfolder import RunFolder, RunResult, metrics_row
from uavnav.train import configure_torch, progress_bar, progress_of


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
) -> list[RunResult]:
    """Train ``config`` once per seed in ``seeds``, seed ``seeds[i]`` into ``out_dirs[i]``.

    ``config.train.seed`` is ignored; each run folder's ``config.toml`` holds its own seed.
    Returns one :class:`~uavnav.runfolder.RunResult` per seed, in order.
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
    tc, ac = config.train, config.agent
    folders = [
        RunFolder(out, cfg, tensorboard=tensorboard) for out, cfg in zip(outs, configs, strict=True)
    ]
    configure_torch(tc.torch_threads)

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
    # the ensemble's members, as run indices in member order, and which of them still run: a
    # finished seed leaves the ensemble at once unless its compiled graphs would have to be
    # compiled again for the new member count and the rest of the run would not repay it
    # (_drop_pays); until then it stays a member, acting and learning unseen
    members = list(range(len(runs)))
    running = [True] * len(runs)
    live, active = list(range(len(runs))), list(range(len(runs)))  # running members: j, run i
    step = 0
    start = time.perf_counter()
    next_postfix = start + 0.5  # the postfix summarises every seed: refresh it twice a second
    iteration = _IterationTimes()
    while live:
        actions = agent.act(obs[members])
        n = len(live)
        next_obs = np.empty((n, obs.shape[1]), dtype=np.float32)
        rewards = np.empty(n)
        terminated = np.zeros(n, dtype=bool)
        done = np.zeros(n, dtype=bool)
        infos = []
        for k, (j, i) in enumerate(zip(live, active, strict=True)):
            o, reward, term, trunc, info = runs[i].env.step(int(actions[j]))
            next_obs[k], rewards[k], terminated[k], done[k] = o, reward, term, term or trunc
            run = runs[i]
            run.ep_return += reward
            run.min_signal = min(run.min_signal, info["signal"])
            run.max_progress = max(run.max_progress, progress_of(info["position"], config.env))
            infos.append(info)
        buffer.add(active, obs[active], actions[live], rewards, next_obs, terminated)
        obs[active] = next_obs
        step += 1
        agent.after_step(step, [runs[i].p_success for i in members])
        if buffer.size[active[0]] > ac.learning_starts and step % ac.train_every == 0:
            for _ in range(ac.gradient_steps):
                batch = buffer.sample(members, ac.batch_size, [buffer_rngs[i] for i in members])
                losses, smoothed = agent.learn(batch)
                for j, i in zip(live, active, strict=True):
                    runs[i].losses.append(losses[j])
                    runs[i].smoothed.append(smoothed[j])

        finished = False
        for k, (j, i) in enumerate(zip(live, active, strict=True)):
            if not done[k]:
                continue
            run = runs[i]
            _end_episode(
                run,
                agent,
                j,
                infos[k],
                step,
                time.perf_counter() - start,
                maps,
                (buffer, i, buffer_rngs[i]),
            )
            if bar is not None:
                bar.update(1)
            if run.episode == tc.episodes:
                _finish(run, agent, j, step, time.perf_counter() - start)
                running[j] = False
                finished = True
            else:
                run.episode += 1
                obs[i], info = run.env.reset()
                run.ep_return, run.min_signal, run.max_progress = 0.0, info["signal"], 0
                run.losses, run.smoothed = [], []
        if finished:
            live = [j for j, r in enumerate(running) if r]
            active = [members[j] for j in live]
            remaining = [runs[i] for i in active]
            if live and _drop_pays(agent, remaining, len(members), iteration.typical()):
                agent.select_members(live)
                members, running = active, [True] * len(active)
                live = list(range(len(active)))
        now = time.perf_counter()
        iteration.add(now)
        if bar is not None and live and now >= next_postfix:
            seeds = [runs[i] for i in active]
            bar.set_postfix_str(_postfix(seeds, agent, step, now - start), refresh=False)
            next_postfix = now + 0.5


class _IterationTimes:
    """The loop's recent iteration times (one env step of every seed, and its update)."""

    def __init__(self, window: int = 256) -> None:
        self._times = np.full(window, np.nan)
        self._count = 0
        self._last: float | None = None

    def add(self, now: float) -> None:
        if self._last is not None:
            self._times[self._count % len(self._times)] = now - self._last
            self._count += 1
        self._last = now

    def typical(self) -> float:
        """The median of the window (the evaluations and compiles are rare outliers), 0 before
        any iteration."""
        return float(np.nanmedian(self._times)) if self._count else 0.0


def _drop_pays(
    agent: EnsembleAgent, remaining: list[_Seed], n_members: int, per_step: float
) -> bool:
    """Whether to drop the finished members of an ensemble of ``n_members``, leaving the
    ``remaining`` seeds: always for an eager agent; for a compiled one, when the time saved
    over the rest of the run, the longest remaining seed's steps (its episodes left times its
    recent steps per episode) at ``per_step`` less the share of the finished members, exceeds
    :meth:`~uavnav.agents.compiled.CompiledLearn.compile_cost` for the new count. (The
    ensemble's work is taken to scale with its members; the envs' does not, which overstates
    the saving, so members tend to leave early rather than late.)"""
    compiled = agent._compiled
    if compiled is None:
        return True
    cost = compiled.compile_cost(len(remaining))
    if cost == 0.0:
        return True
    steps_left = max(
        (r.config.train.episodes - r.episode) * float(np.mean(r.recent_steps or [0]))
        for r in remaining
    )
    saved = steps_left * per_step * (n_members - len(remaining)) / n_members
    return saved > cost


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
