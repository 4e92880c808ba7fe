"""The one training loop, shared by all four agents (Algorithm 1 of the paper; README.md,
"Training and evaluating").

:func:`train` runs the algorithm; every file of the run folder (config.toml, metrics.csv,
evaluations.csv, tb/, checkpoints/, summary.json) is written by a
:class:`~uavnav.runfolder.RunFolder`, the same writer the stacked multi-seed loop uses.
"""

from __future__ import annotations

import contextlib
import os
import random
import sys
import time
import types
from collections import deque
from collections.abc import Iterator

import numpy as np
import torch

from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.variants import Agent, make_agent
from uavnav.config import RunConfig
from uavnav.env.config import EnvConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.evaluate import evaluate, held_out_maps

# the run-folder names other modules have imported from here
from uavnav.files import atomic_write_text
from uavnav.runfolder import (
    EVAL_FIELDS,
    METRICS,
    RESUME_FILE,
    RESUME_FORMAT,
    TB_SCALARS,
    EvaluationHook,
    RunFolder,
    RunResult,
    arrays_to_tensors,
    keep_rows,
    load_resume_state,
    metrics_row,
    resume_state,
    summary_writer,
    tensors_to_arrays,
    write_checkpoint,
)


def progress_of(position: tuple[int, int], env: EnvConfig) -> int:
    """How far towards the goal a cell is: d(start) - d(position), d the Manhattan distance to
    the goal (0 at the start, the shortest-path bound at the goal on a free grid). Its maximum
    over an episode (``max_progress``) shows how deep exploration reaches."""
    (sx, sy), (gx, gy) = env.start, env.goal
    return abs(gx - sx) + abs(gy - sy) - abs(gx - position[0]) - abs(gy - position[1])


def configure_torch(threads: int) -> None:
    """The process-wide torch settings of a training run: ``threads`` intra-op threads, and
    subnormal floats flushed to zero. Adam's moments of weights that stop getting gradient (the
    one-hot columns of cells a policy no longer visits) decay through the subnormal range,
    where CPU arithmetic is much slower, and Adam's step slows several-fold within a few hundred
    episodes. A flushed value is below 1.2e-38: seed 0's 5000-episode Improved run writes the
    same metrics.csv with and without the flush, row for row."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


@contextlib.contextmanager
def torch_settings(threads: int) -> Iterator[None]:
    """:func:`configure_torch` for the length of a run: afterwards the thread count is restored
    and the flush is off again (torch's default), so nothing else in the process inherits it."""
    previous = torch.get_num_threads()
    configure_torch(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
        torch.set_flush_denormal(False)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (the legacy global generator, for any library using it)
    torch.manual_seed(seed)


def train(
    config: RunConfig,
    out: str | os.PathLike,
    progress: bool = True,
    tensorboard: bool = True,
    resume: bool = False,
    on_evaluation: EvaluationHook | None = None,
) -> RunResult:
    """Train ``config.agent`` on ``config.env`` for ``config.train.episodes`` episodes.

    With ``resume=True`` a run folder holding ``checkpoints/resume.pt`` continues from it: the
    rows written after that checkpoint are dropped and recomputed, so the final metrics.csv is
    the one an uninterrupted run writes (wall-time columns aside). ``on_evaluation`` is called
    after every held-out evaluation (:data:`~uavnav.runfolder.EvaluationHook`).
    """
    with torch_settings(config.train.torch_threads):
        return _train(config, out, progress, tensorboard, resume, on_evaluation)


def _train(
    config: RunConfig, out, progress: bool, tensorboard: bool, resume: bool, on_evaluation
) -> RunResult:
    tc, ac = config.train, config.agent
    folder = RunFolder(
        out, config, resume=resume, tensorboard=tensorboard, on_evaluation=on_evaluation
    )
    seed_everything(tc.seed)

    env = UAVNavEnv(config=config.env)
    obs_dim = env.observation_space.shape[0]
    agent = make_agent(
        ac, obs_dim, env.action_space.n, config.total_steps, tc.seed, config.env.grid_size
    )
    buffer = ReplayBuffer((obs_dim,), capacity=ac.buffer_size)
    buffer_rng = np.random.default_rng(tc.seed + 3)
    maps = held_out_maps(config.env, tc.eval_maps, tc.eval_seed, ac.gamma)

    successes: deque[bool] = deque(maxlen=tc.success_window)
    recent_return: deque[float] = deque(maxlen=tc.success_window)
    recent_steps: deque[int] = deque(maxlen=tc.success_window)
    step, elapsed = 0, 0.0
    saved = folder.resumed
    if saved is not None:
        agent.load_state_dict(saved["agent"])
        buffer.load_state_dict(tensors_to_arrays(saved["buffer"]))
        buffer_rng.bit_generator.state = saved["buffer_rng"]
        env.reset(seed=tc.seed)  # creates the env's generator; its state comes next
        env.np_random.bit_generator.state = saved["env_rng"]
        successes.extend(saved["successes"])
        recent_return.extend(saved["recent_return"])
        recent_steps.extend(saved["recent_steps"])
        step, elapsed = saved["env_steps"], saved["elapsed"]
    first = folder.first_episode
    folder.open()
    bar = progress_bar(tc.episodes, ac.name, progress, initial=first - 1)
    start = time.perf_counter() - elapsed
    try:
        for episode in range(first, tc.episodes + 1):
            obs, info = env.reset(seed=tc.seed if episode == 1 else None)
            ep_return, min_signal, losses, smoothed = 0.0, info["signal"], [], []
            max_progress = 0
            done = False
            # P_n for g(P): the success rate over the last episodes, fixed within an episode
            p_success = sum(successes) / len(successes) if successes else 0.0
            while not done:
                action = agent.act(obs)
                next_obs, reward, terminated, truncated, info = env.step(action)
                buffer.add(obs, action, reward, next_obs, terminated)
                obs = next_obs
                step += 1
                ep_return += reward
                min_signal = min(min_signal, info["signal"])
                max_progress = max(max_progress, progress_of(info["position"], config.env))
                done = terminated or truncated
                agent.after_step(step, p_success)
                if len(buffer) > ac.learning_starts and step % ac.train_every == 0:
                    for _ in range(ac.gradient_steps):
                        loss, smooth = agent.learn(buffer.sample(ac.batch_size, buffer_rng))
                        losses.append(loss)
                        smoothed.append(smooth)
            successes.append(bool(info["is_success"]))
            recent_return.append(ep_return)
            recent_steps.append(info["step"])
            folder.episode(
                metrics_row(
                    episode=episode,
                    ep_return=ep_return,
                    steps=info["step"],
                    success=info["is_success"],
                    collision=info["collision"],
                    min_signal=min_signal,
                    max_progress=max_progress,
                    alpha=agent.alpha,
                    epsilon=agent.epsilon,
                    lr=agent.lr,
                    losses=losses,
                    smoothed=smoothed,
                    env_steps=step,
                    wall_time=time.perf_counter() - start,
                )
            )
            if folder.evaluation_due(episode):
                folder.evaluation(episode, step, evaluate(agent.greedy, config.env, maps))
            if folder.checkpoint_due(episode):
                folder.checkpoint(agent, episode, step)
            if folder.resume_due(episode):
                folder.resume_checkpoint(
                    agent,
                    episode,
                    step,
                    buffer.state_dict(),
                    buffer_rng,
                    env.np_random,
                    successes,
                    recent_return,
                    recent_steps,
                    time.perf_counter() - start,
                )
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(
                    _postfix(
                        agent,
                        recent_return,
                        recent_steps,
                        successes,
                        step,
                        time.perf_counter() - start,
                    ),
                    refresh=False,
                )
    finally:
        folder.close()
        if bar is not None:
            bar.close()
    return folder.finish(agent, step, time.perf_counter() - start)


def _postfix(agent: Agent, returns, steps, successes, step: int, elapsed: float) -> str:
    explore = f"alpha {agent.alpha:.2f}" if agent.noisy else f"eps {agent.epsilon:.2f}"
    rate = step / elapsed if elapsed > 0 else 0.0
    return (
        f"return {np.mean(returns):7.2f} steps {np.mean(steps):4.1f} "
        f"success {np.mean(successes):4.0%} {explore} {rate:,.0f} steps/s"
    )


def progress_bar(total: int, name: str, enabled: bool, initial: int = 0):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, desc=name, unit="ep", dynamic_ncols=True, mininterval=0.5
    )


__all__ = [
    "EVAL_FIELDS",
    "METRICS",
    "RESUME_FILE",
    "RESUME_FORMAT",
    "TB_SCALARS",
    "RunFolder",
    "RunResult",
    "arrays_to_tensors",
    "atomic_write_text",
    "configure_torch",
    "torch_settings",
    "keep_rows",
    "load_resume_state",
    "metrics_row",
    "progress_bar",
    "progress_of",
    "resume_state",
    "seed_everything",
    "summary_writer",
    "tensors_to_arrays",
    "train",
    "write_checkpoint",
]


class _CallableModule(types.ModuleType):
    """``uavnav.train(...)`` is the Python API's :func:`uavnav.api.train`, while
    ``uavnav.train.train`` stays this loop: the import system makes the package attribute
    ``uavnav.train`` this module, so the module itself is made callable."""

    def __call__(self, *args, **kwargs):
        from uavnav.api import train as api_train

        return api_train(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
