"""The training loop of the four DQN agents (Algorithm 1 of the paper) for ``S`` seeds of one
config at once; one seed is a stack of one. Imports ``agents/``, ``env/``, ``config`` and its
own package.

Each seed keeps what is its own: its env (reset with its seed), its replay-buffer row and
generator, its member of the :class:`~uavnav.agents.variants.Agent`, its success window and its
run folder. Seeds step together, so every running seed has taken the same env steps and
updates; a seed whose run is over is finalised at once and leaves the stack.

Resume points: whenever the first running seed ends a periodic-checkpoint episode, and whenever
a seed finishes while others go on, every running seed writes its ``checkpoints/resume.pt``
(member state, buffer row and generator, env mid-episode, the episode's accumulators, the step,
its clock); ``resume=True`` goes on from them exactly (wall times aside), seeds whose resume
points differ as separate stacks. ``wall_time`` is a seed's share of the process's clock (each
stretch split among the seeds running then).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.variants import Agent
from uavnav.config import RunConfig
from uavnav.env.config import EnvConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.training.evaluate import evaluate, held_out_maps
from uavnav.training.runfolder import EvaluationHook, RunFolder, RunResult, metrics_row


def progress_of(position: tuple[int, int], env: EnvConfig) -> int:
    """How far towards the goal a cell is: d(start) - d(position), d the Manhattan distance to
    the goal; its maximum over an episode (``max_progress``) shows how deep exploration reaches."""
    (sx, sy), (gx, gy) = env.start, env.goal
    return abs(gx - sx) + abs(gy - sy) - abs(gx - position[0]) - abs(gy - position[1])


def configure_torch(threads: int) -> None:
    """``threads`` intra-op threads, and subnormal floats flushed to zero: Adam's moments of
    weights that stop getting gradient decay through the subnormal range, slow on a CPU."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


@contextlib.contextmanager
def torch_settings(threads: int) -> Iterator[None]:
    """:func:`configure_torch` for the length of a run, undone afterwards."""
    previous = torch.get_num_threads()
    configure_torch(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
        torch.set_flush_denormal(False)


def seed_everything(seed: int) -> None:
    """The global ``random``, numpy and torch generators (for any library drawing from them)."""
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (the legacy global generator, for any library using it)
    torch.manual_seed(seed)


def seed_config(config: RunConfig, seed: int) -> RunConfig:
    """``config`` with ``train.seed = seed`` (validated)."""
    return dataclasses.replace(config, train=dataclasses.replace(config.train, seed=seed))


def progress_bar(total: int, name: str, enabled: bool, initial: int = 0):
    if not enabled:
        return None
    return tqdm(
        total=total, initial=initial, desc=name, unit="ep", dynamic_ncols=True, mininterval=0.5
    )


@dataclass
class _Seed:
    """One seed's run: its config, run folder, env and the state of its episode in progress."""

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
    clock: float = 0.0  # seconds of the process's clock charged to this seed (its wall_time)
    result: RunResult | None = None

    @property
    def p_success(self) -> float:
        """P_n for g(P): the success rate over the last episodes, fixed within an episode."""
        return sum(self.successes) / len(self.successes) if self.successes else 0.0

    def new_episode(self, info: dict[str, Any]) -> None:
        self.ep_return, self.min_signal, self.max_progress = 0.0, info["signal"], 0
        self.losses, self.smoothed = [], []

    def state(self) -> dict[str, Any]:
        """The episode in progress and the success window, in plain types."""
        return {
            "env": self.env.state_dict(),
            "clock": self.clock,
            "episode_return": self.ep_return,
            "min_signal": self.min_signal,
            "max_progress": self.max_progress,
            "losses": list(self.losses),
            "smoothed": list(self.smoothed),
            "successes": [bool(v) for v in self.successes],
            "recent_return": [float(v) for v in self.recent_return],
            "recent_steps": [int(v) for v in self.recent_steps],
        }

    def restore(self, state: dict[str, Any]) -> np.ndarray:
        """Go on from :meth:`state` (after episode ``state["episode"]``); returns the obs."""
        self.episode = int(state["episode"]) + 1
        self.clock = float(state["clock"])
        self.ep_return, self.min_signal = float(state["episode_return"]), state["min_signal"]
        self.max_progress = int(state["max_progress"])
        self.losses, self.smoothed = list(state["losses"]), list(state["smoothed"])
        self.successes.extend(state["successes"])
        self.recent_return.extend(state["recent_return"])
        self.recent_steps.extend(state["recent_steps"])
        return self.env.load_state_dict(state["env"])


def train_seeds(
    config: RunConfig,
    seeds: Sequence[int],
    out_dirs: Sequence[str | os.PathLike],
    progress: bool = True,
    tensorboard: bool = True,
    on_evaluation: EvaluationHook | None = None,
    resume: bool = False,
) -> list[RunResult]:
    """Train ``config`` once per seed, seed ``seeds[i]`` into ``out_dirs[i]`` (whose
    ``config.toml`` holds that seed); one :class:`RunResult` per seed, in order.

    With ``resume=True`` each folder goes on from its ``checkpoints/resume.pt`` (or starts at
    episode 1 without one); every resume state is checked before anything is written.
    """
    seeds = [int(s) for s in seeds]
    outs = [Path(p) for p in out_dirs]
    if not seeds:
        raise ValueError("train_seeds: seeds must not be empty")
    if len(outs) != len(seeds):
        raise ValueError(f"train_seeds: got {len(seeds)} seeds but {len(outs)} out_dirs")
    if len({p.resolve() for p in outs}) != len(outs):
        raise ValueError("train_seeds: out_dirs must be distinct")
    with torch_settings(config.train.torch_threads):
        folders = [
            RunFolder(
                out, seed_config(config, s), resume=resume, tensorboard=tensorboard,
                on_evaluation=on_evaluation,
            )
            for s, out in zip(seeds, outs, strict=True)
        ]  # fmt: skip
        # the folders that go on together: resume states of the same step and stack (fresh first)
        stacks: dict[tuple, list[int]] = {}
        for i, folder in enumerate(folders):
            saved = folder.resumed
            key = () if saved is None else (int(saved["env_steps"]), tuple(saved["stack"]))
            stacks.setdefault(key, []).append(i)
        results: list[RunResult | None] = [None] * len(seeds)
        for key in sorted(stacks):
            done = _train_stack(config, [folders[i] for i in stacks[key]], progress)
            for i, result in zip(stacks[key], done, strict=True):
                results[i] = result
    return results


def train_run(
    config: RunConfig,
    out: str | os.PathLike,
    progress: bool = True,
    tensorboard: bool = True,
    on_evaluation: EvaluationHook | None = None,
    resume: bool = False,
) -> RunResult:
    """:func:`train_seeds` of the one seed ``config.train.seed`` into ``out``: a stack of one."""
    seed = config.train.seed
    return train_seeds(config, [seed], [out], progress, tensorboard, on_evaluation, resume)[0]


def _train_stack(config: RunConfig, folders: list[RunFolder], progress: bool) -> list[RunResult]:
    tc, ac = config.train, config.agent
    seeds = [f.config.train.seed for f in folders]
    seed_everything(seeds[0])  # nothing draws from the global generators; pinned all the same
    w = tc.success_window  # the windows of successes, returns and steps
    runs = [
        _Seed(f.config, f, UAVNavEnv(config=config.env), *[deque(maxlen=w) for _ in range(3)])
        for f in folders
    ]
    env0 = runs[0].env
    obs_dim, n_actions = env0.observation_space.shape[0], int(env0.action_space.n)
    agent = Agent(ac, obs_dim, n_actions, config.total_steps, seeds, config.env.grid_size)
    buffer = ReplayBuffer((obs_dim,), capacity=ac.buffer_size, rows=len(runs))
    buffer_rngs = [np.random.default_rng(s + 3) for s in seeds]
    obs = np.zeros((len(runs), obs_dim), dtype=np.float32)
    step = 0
    for i, run in enumerate(runs):
        saved = run.folder.resumed
        if saved is None:
            obs[i], info = run.env.reset(seed=run.config.train.seed)
            run.new_episode(info)
            continue
        obs[i] = run.restore(saved)
        agent.load_state_dict(saved["agent"], i)
        buffer.load_row_state(i, saved["buffer"])
        buffer_rngs[i].bit_generator.state = saved["buffer_rng"]
        step = int(saved["env_steps"])
    maps = held_out_maps(config.env, tc.eval_maps, tc.eval_seed, ac.gamma)
    name = ac.name if len(runs) == 1 else f"{ac.name} x{len(runs)}"
    bar = progress_bar(tc.episodes * len(runs), name, progress, sum(r.episode - 1 for r in runs))
    try:
        for run in runs:
            run.folder.open()
        active = list(range(len(runs)))  # the runs still going: member j of the agent is active[j]
        first_step = step  # the steps this call takes, for the progress bar's rate
        start = charged = time.perf_counter()
        next_postfix = start + 0.5  # the postfix summarises every seed: refresh it twice a second
        while active:
            actions = agent.act(obs[active])
            n = len(active)
            next_obs = np.empty((n, obs.shape[1]), dtype=np.float32)
            rewards, terminated = np.empty(n), np.zeros(n, dtype=bool)
            done = np.zeros(n, dtype=bool)
            infos = []
            for j, i in enumerate(active):
                run = runs[i]
                o, reward, term, trunc, info = run.env.step(int(actions[j]))
                next_obs[j], rewards[j], terminated[j], done[j] = o, reward, term, term or trunc
                run.ep_return += reward
                run.min_signal = min(run.min_signal, info["signal"])
                run.max_progress = max(run.max_progress, progress_of(info["position"], config.env))
                infos.append(info)
            buffer.add(obs[active], actions, rewards, next_obs, terminated, rows=active)
            obs[active] = next_obs
            step += 1
            agent.after_step(step, [runs[i].p_success for i in active])
            if buffer.size[active[0]] > ac.learning_starts and step % ac.train_every == 0:
                for _ in range(ac.gradient_steps):
                    batch = buffer.sample(ac.batch_size, [buffer_rngs[i] for i in active], active)
                    losses, smoothed = agent.learn(batch)
                    for j, i in enumerate(active):
                        runs[i].losses.append(losses[j])
                        runs[i].smoothed.append(smoothed[j])
            if not done.any():
                continue

            now = time.perf_counter()  # the clock since the last charge, split among the seeds
            for i in active:
                runs[i].clock += (now - charged) / n
            charged = now
            running = list(range(n))  # members whose runs go on after this step
            resume_now = False
            for j in np.flatnonzero(done).tolist():
                run = runs[active[j]]
                _end_episode(run, agent, j, infos[j], step, maps)
                resume_now |= j == 0 and run.folder.resume_due(run.episode)
                if bar is not None:
                    bar.update(1)
                if run.episode == tc.episodes:
                    run.result = run.folder.finish(agent.member_agent(j), step, run.clock)
                    running.remove(j)
                else:
                    run.episode += 1
                    obs[active[j]], info = run.env.reset()
                    run.new_episode(info)
            if len(running) < n:  # finished seeds leave the stack at once
                active = [active[j] for j in running]
                resume_now = bool(active)
                if active:
                    agent.select_members(running)
            if resume_now:
                _resume_point(runs, active, agent, buffer, buffer_rngs, step)
            if bar is not None and active and now >= next_postfix:
                rate = (step - first_step) / max(now - start, 1e-9)
                bar.set_postfix_str(_postfix([runs[i] for i in active], agent, rate))
                next_postfix = now + 0.5
    finally:
        for run in runs:
            run.folder.close()
        if bar is not None:
            bar.close()
    return [run.result for run in runs]


def _end_episode(run: _Seed, agent: Agent, member: int, info: dict, step: int, maps) -> None:
    """A seed's end of an episode: its metrics row, then any evaluation and checkpoint due."""
    folder, episode = run.folder, run.episode
    run.successes.append(bool(info["is_success"]))
    run.recent_return.append(run.ep_return)
    run.recent_steps.append(info["step"])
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
            wall_time=run.clock,
        )
    )
    evaluate_now, checkpoint_now = folder.evaluation_due(episode), folder.checkpoint_due(episode)
    if evaluate_now or checkpoint_now:
        single = agent.member_agent(member)
        if evaluate_now:
            ev = evaluate(single.greedy_batch, run.config.env, maps, batched=True)
            folder.evaluation(episode, step, ev)
        if checkpoint_now:
            folder.checkpoint(single, episode, step)


def _resume_point(runs, active, agent: Agent, buffer: ReplayBuffer, buffer_rngs, step) -> None:
    """Every running seed's ``resume.pt`` at this step (after its episode ends and resets)."""
    stack = [runs[i].config.train.seed for i in active]
    for j, i in enumerate(active):
        state = {
            "stack": stack,
            "agent": agent.state_dict(j),
            "buffer": buffer.row_state_dict(i),
            "buffer_rng": buffer_rngs[i].bit_generator.state,
            **runs[i].state(),
        }
        runs[i].folder.resume_checkpoint(step, state)


def _postfix(runs: list[_Seed], agent: Agent, rate: float) -> str:
    finished = [r for r in runs if r.successes]  # seeds with at least one episode
    if not finished:
        return ""
    success = np.mean([np.mean(r.successes) for r in finished])
    returns = np.mean([np.mean(r.recent_return) for r in finished])
    steps = np.mean([np.mean(r.recent_steps) for r in finished])
    explore = f"alpha {np.mean(agent.alpha):.2f}" if agent.noisy else f"eps {agent.epsilon:.2f}"
    running = f"{len(runs)} seeds running, " if len(runs) > 1 else ""
    return (
        f"return {returns:7.2f} steps {steps:4.1f} success {success:4.0%} {explore} "
        f"{running}{rate:,.0f} steps/s"
    )
