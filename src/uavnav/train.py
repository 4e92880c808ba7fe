"""The one training loop, shared by all four agents (SPEC 5; Algorithm 1 of the paper).

A run folder holds: ``config.toml`` (the resolved config), ``metrics.csv`` (one row per
episode), ``evaluations.csv`` (periodic greedy held-out evaluations), ``tb/`` (TensorBoard
events), ``checkpoints/`` (periodic and final, loadable with ``torch.load(weights_only=True)``)
and ``summary.json`` (written last: its presence marks a finished run).
"""

from __future__ import annotations

import json
import os
import random
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.variants import Agent, make_agent
from uavnav.config import RunConfig, build, to_toml
from uavnav.env.config import EnvConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.evaluate import Evaluation, evaluate, held_out_maps
from uavnav.files import CsvLog, atomic_write_text, load_checkpoint, save_checkpoint

METRICS = (
    "episode",
    "return",
    "steps",
    "success",
    "collision",
    "min_signal",
    "max_progress",
    "alpha",
    "epsilon",
    "lr",
    "loss",
    "smoothed_loss",
    "env_steps",
    "wall_time",
)
#: metrics.csv columns logged to TensorBoard under train/ (the counters are the x axis)
TB_SCALARS = METRICS[1:-2]
EVAL_FIELDS = (
    "episode",
    "env_steps",
    "maps",
    "success_rate",
    "collision_rate",
    "mean_steps",
    "mean_return",
    "optimality_gap",
    "return_gap",
)


@dataclass
class RunResult:
    out: Path
    episodes: int
    env_steps: int
    wall_time: float
    final_evaluation: Evaluation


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
    where x86 arithmetic is ~100x slower: without the flush, the fused Adam kernel took 420 us
    instead of 60 us a step after 300 episodes. A flushed value is below 1.2e-38: the 5000-episode
    Improved run of seed 0 writes the same metrics.csv with and without the flush, row for row."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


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
) -> RunResult:
    """Train ``config.agent`` on ``config.env`` for ``config.train.episodes`` episodes.

    With ``resume=True`` a run folder holding ``checkpoints/resume.pt`` continues from it: the
    rows written after that checkpoint are dropped and recomputed, so the final metrics.csv is
    the one an uninterrupted run writes (wall-time columns aside).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tc, ac = config.train, config.agent
    saved = load_resume_state(out, config) if resume else None
    atomic_write_text(out / "config.toml", to_toml(config))
    configure_torch(tc.torch_threads)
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
    step, first, elapsed = 0, 1, 0.0
    if saved is not None:
        agent.load_state_dict(saved["agent"])
        buffer.load_state_dict(tensors_to_arrays(saved["buffer"]))
        buffer_rng.bit_generator.state = saved["buffer_rng"]
        env.reset(seed=tc.seed)  # creates the env's generator; its state comes next
        env.np_random.bit_generator.state = saved["env_rng"]
        successes.extend(saved["successes"])
        recent_return.extend(saved["recent_return"])
        recent_steps.extend(saved["recent_steps"])
        step, first, elapsed = saved["env_steps"], saved["episode"] + 1, saved["elapsed"]
        keep_rows(out / "metrics.csv", lambda row: int(row["episode"]) < first)
        keep_rows(out / "evaluations.csv", lambda row: int(row["episode"]) < first)
    else:
        for name in ("metrics.csv", "evaluations.csv"):
            (out / name).unlink(missing_ok=True)
    metrics = CsvLog(out / "metrics.csv", METRICS)
    evals = CsvLog(out / "evaluations.csv", EVAL_FIELDS)
    writer = summary_writer(out / "tb", purge_step=first) if tensorboard else None
    bar = progress_bar(tc.episodes, ac.name, progress, initial=first - 1)
    start = time.perf_counter() - elapsed
    last_eval: Evaluation | None = None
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
            row = {
                "episode": episode,
                "return": ep_return,
                "steps": info["step"],
                "success": bool(info["is_success"]),
                "collision": bool(info["collision"]),
                "min_signal": float(min_signal),
                "max_progress": max_progress,
                "alpha": agent.alpha,
                "epsilon": agent.epsilon,
                "lr": agent.lr,
                "loss": float(np.mean(losses)) if losses else float("nan"),
                "smoothed_loss": float(np.mean(smoothed)) if smoothed else float("nan"),
                "env_steps": step,
                "wall_time": time.perf_counter() - start,
            }
            metrics.write(row)
            if writer is not None:
                for key in TB_SCALARS:
                    writer.add_scalar(f"train/{key}", float(row[key]), episode)
            if (tc.eval_every and episode % tc.eval_every == 0) or episode == tc.episodes:
                last_eval = evaluate(agent.greedy, config.env, maps)
                evals.write({"episode": episode, "env_steps": step, **last_eval.to_dict()})
                if writer is not None:
                    for key, value in last_eval.to_dict().items():
                        writer.add_scalar(f"eval/{key}", float(value), episode)
            if tc.checkpoint_every and episode % tc.checkpoint_every == 0:
                write_checkpoint(
                    out / "checkpoints" / f"episode_{episode:06d}.pt", agent, config, episode, step
                )
                if episode < tc.episodes:
                    metrics.sync()  # every row up to this episode on disk before the checkpoint
                    evals.sync()
                    save_checkpoint(
                        out / "checkpoints" / RESUME_FILE,
                        resume_state(
                            agent,
                            config,
                            episode,
                            step,
                            buffer.state_dict(),
                            buffer_rng,
                            env.np_random,
                            successes,
                            recent_return,
                            recent_steps,
                            time.perf_counter() - start,
                        ),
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
        metrics.close()
        evals.close()
        if writer is not None:
            writer.close()
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    write_checkpoint(out / "checkpoints" / "final.pt", agent, config, tc.episodes, step)
    (out / "checkpoints" / RESUME_FILE).unlink(missing_ok=True)  # finished: nothing to resume
    summary = {
        "agent": ac.name,
        "seed": tc.seed,
        "episodes": tc.episodes,
        "env_steps": step,
        "wall_time": wall,
        "env_steps_per_s": step / wall if wall else float("nan"),
        "final_evaluation": last_eval.to_dict(),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return RunResult(out, tc.episodes, step, wall, last_eval)


RESUME_FILE = "resume.pt"
RESUME_FORMAT = "uavnav-resume-1"


def resume_state(
    agent: Agent,
    config: RunConfig,
    episode: int,
    step: int,
    buffer_state: dict[str, Any],
    buffer_rng: np.random.Generator,
    env_rng: np.random.Generator,
    successes,
    recent_return,
    recent_steps,
    elapsed: float,
) -> dict[str, Any]:
    """Everything a run needs to go on exactly after ``episode`` (tensors and plain types
    only, so it loads with ``torch.load(weights_only=True)``)."""
    return {
        "format": RESUME_FORMAT,
        "config": config.to_dict(),
        "episode": episode,
        "env_steps": step,
        "elapsed": elapsed,
        "agent": agent.state_dict(),
        "buffer": arrays_to_tensors(buffer_state),
        "buffer_rng": buffer_rng.bit_generator.state,
        "env_rng": env_rng.bit_generator.state,
        "successes": [bool(v) for v in successes],
        "recent_return": [float(v) for v in recent_return],
        "recent_steps": [int(v) for v in recent_steps],
    }


def load_resume_state(out: Path, config: RunConfig) -> dict[str, Any] | None:
    """The run's resume state, checked against ``config``; None when the run has none yet
    (killed before its first checkpoint: it starts again from episode 1)."""
    path = out / "checkpoints" / RESUME_FILE
    if not path.is_file():
        return None
    state = load_checkpoint(path)
    if not isinstance(state, dict) or state.get("format") != RESUME_FORMAT:
        raise ValueError(f"checkpoint {path}: not a uavnav resume checkpoint")
    try:  # rebuilt, so fields added since the checkpoint was written take their defaults
        saved = build(state["config"]).to_dict()
    except (TypeError, ValueError):
        saved = state["config"]
    if saved != config.to_dict():
        raise ValueError(
            f"checkpoint {path}: was written with another config than "
            f"{out / 'config.toml'}; resume with the run's own config"
        )
    return state


def arrays_to_tensors(state: dict[str, Any]) -> dict[str, Any]:
    return {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in state.items()}


def tensors_to_arrays(state: dict[str, Any]) -> dict[str, Any]:
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in state.items()}


def keep_rows(path: Path, keep) -> None:
    """Rewrite a CSV log atomically with only the rows ``keep(row)`` accepts."""
    import csv

    if not path.is_file():
        return
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        fields = reader.fieldnames or []
        # a kill can cut the last row short: only whole rows count
        rows = [r for r in reader if None not in r.values() and None not in r and keep(r)]
    lines = [",".join(fields)] + [",".join(r[f] for f in fields) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


def write_checkpoint(path: Path, agent: Agent, config: RunConfig, episode: int, step: int) -> None:
    save_checkpoint(
        path,
        {
            "format": "uavnav-checkpoint-1",
            "agent_name": config.agent.name,
            "episode": episode,
            "env_steps": step,
            "config": config.to_dict(),
            "agent": agent.state_dict(),
        },
    )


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


def summary_writer(path: Path, purge_step: int | None = None):
    """TensorBoard writer; ``purge_step`` drops events a resumed run is about to rewrite."""
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(path), purge_step=purge_step)
