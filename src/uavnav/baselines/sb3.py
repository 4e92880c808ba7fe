"""The Stable-Baselines3 baselines ``sb3_ppo``, ``sb3_dqn`` and ``sb3_qrdqn``: SB3's PPO and DQN
and sb3-contrib's QR-DQN, trained on the same env, for the same number of episodes, into the
same run folder as our agents (:class:`~uavnav.training.runfolder.RunFolder`; the checkpoints
are SB3 model files, ``checkpoints/final.zip`` loads with ``DQN.load``/``PPO.load``/``QRDQN.load``).

SB3 runs its own loop over a ``DummyVecEnv`` of ``UAVNavEnv(config=config.env)``: the env's own
``truncated`` at ``max_steps`` reaches SB3 as ``TimeLimit.truncated`` with the
``terminal_observation``, so DQN's replay buffer bootstraps through a truncation
(``handle_timeout_termination``) and PPO adds ``gamma V(terminal_observation)`` to the reward,
whatever ``env.spec`` says. :class:`EpisodeStats` puts each finished episode's values in its
last info; after every step :class:`_Episodes` logs those episodes, evaluates the deterministic
policy on the held-out maps at the run folder's cadence, and ends ``learn`` after
``train.episodes`` episodes (counted over all envs).

Several seeds watched by one evaluation hook (a tuning trial's pruner) train side by side
(:func:`train_sb3_seeds`): each seed in its own thread, one thread at a time, taking turns at
every held-out evaluation, so that the hook sees every seed at an episode before any goes on.

SB3 runs cannot resume exactly: an interrupted run starts again from episode 1.

Stable-Baselines3 is an optional dependency: it is imported inside the functions that train,
with :mod:`.sb3_parts` (our subclasses of its classes), so this module imports without it.
"""

from __future__ import annotations

import importlib.util
import math
import os
import random
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from uavnav.config import SB3_AGENTS, RunConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.files import atomic_write
from uavnav.training.evaluate import evaluate, held_out_maps
from uavnav.training.loop import progress_bar, progress_of, seed_everything, torch_settings
from uavnav.training.runfolder import EvaluationHook, RunFolder, RunResult, metrics_row

#: the info key under which :class:`EpisodeStats` hands over a finished episode
STATS_KEY = "uavnav_episode"


def require_sb3(name: str) -> None:
    """Stop with one line unless the packages that train agent ``name`` are installed."""
    if importlib.util.find_spec("stable_baselines3") is None:
        raise ValueError(f'agent.name: {name} needs Stable-Baselines3: pip install "uavnav[sb3]"')
    if name == "sb3_qrdqn" and importlib.util.find_spec("sb3_contrib") is None:
        raise ValueError(f'agent.name: {name} needs sb3-contrib: pip install "uavnav[sb3]"')


def restart_notice(out: str | os.PathLike) -> None:
    """Say on stderr that an SB3 run in ``out`` starts again from episode 1."""
    print(
        f"{out}: an SB3 run cannot resume exactly; starting it again from episode 1",
        file=sys.stderr,
    )


class EpisodeStats(gym.Wrapper):
    """Adds a finished episode's metrics.csv values to the info of its last step (under
    :data:`STATS_KEY`): the VecEnv resets the env right after, so that info is where they
    survive."""

    def __init__(self, env: UAVNavEnv) -> None:
        super().__init__(env)
        self._env_config = env.config
        self._return, self._min_signal, self._max_progress = 0.0, 1.0, 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._return, self._min_signal, self._max_progress = 0.0, info["signal"], 0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += float(reward)
        self._min_signal = min(self._min_signal, info["signal"])
        self._max_progress = max(
            self._max_progress, progress_of(info["position"], self._env_config)
        )
        if terminated or truncated:
            info[STATS_KEY] = {
                "ep_return": self._return,
                "steps": info["step"],
                "success": info["is_success"],
                "collision": info["collision"],
                "min_signal": self._min_signal,
                "max_progress": self._max_progress,
            }
        return obs, reward, terminated, truncated, info


class Sb3RunFolder(RunFolder):
    """The run folder of an SB3 run: every file as for our agents, but the checkpoints are SB3
    model files (``model.save``, written atomically)."""

    checkpoint_suffix = ".zip"

    def save_model(self, agent, path: Path, episode: int, env_steps: int) -> None:
        atomic_write(path, agent.save)


def n_envs(config: RunConfig) -> int:
    """The envs the baseline steps: ``sb3.ppo_n_envs`` for PPO, one for DQN and QR-DQN."""
    return config.sb3.ppo_n_envs if config.agent.name == "sb3_ppo" else 1


def make_vec_env(config: RunConfig):
    """The training envs: ``n_envs(config)`` UAVNav envs in a DummyVecEnv (stepped in turn)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv(
        [lambda: EpisodeStats(UAVNavEnv(config=config.env)) for _ in range(n_envs(config))]
    )


def build_model(config: RunConfig, env):
    """The SB3 model of ``config.agent.name`` on ``env``, our fields mapped onto SB3's
    arguments (:data:`uavnav.config.SB3_READS` lists the fields read)."""
    ac, sc, name = config.agent, config.sb3, config.agent.name
    if name not in SB3_AGENTS:
        raise ValueError(f"agent.name: {name} is not a Stable-Baselines3 baseline")
    require_sb3(name)
    from uavnav.baselines.sb3_parts import EncoderExtractor

    policy_kwargs: dict[str, Any] = dict(
        features_extractor_class=EncoderExtractor,
        features_extractor_kwargs=dict(encoding=ac.encoding, grid_size=config.env.grid_size),
        net_arch=[ac.hidden, ac.hidden],
    )
    common = dict(
        learning_rate=ac.lr,
        gamma=ac.gamma,
        batch_size=ac.batch_size,
        seed=config.train.seed,
        device=ac.device,
        verbose=0,
    )
    if name == "sb3_ppo":
        from stable_baselines3 import PPO

        return PPO(
            "MlpPolicy",
            env,
            n_steps=sc.n_steps,
            n_epochs=sc.n_epochs,
            ent_coef=sc.ent_coef,
            clip_range=sc.clip_range,
            gae_lambda=sc.gae_lambda,
            vf_coef=sc.vf_coef,
            max_grad_norm=ac.grad_clip or math.inf,  # PPO always clips: inf is off
            policy_kwargs=policy_kwargs,
            **common,
        )
    hard = ac.target_update == "hard"
    replay = dict(
        buffer_size=ac.buffer_size,
        learning_starts=ac.learning_starts,
        train_freq=ac.train_every,
        gradient_steps=ac.gradient_steps,
        # hard: copy every target_update_every env steps; soft: Polyak tau after every env step
        tau=1.0 if hard else ac.tau,
        target_update_interval=ac.target_update_every if hard else 1,
        exploration_initial_eps=ac.eps_start,
        exploration_final_eps=ac.eps_end,
        # SB3 decays over a fraction of learn's total_timesteps (T_total); above 1 for a run
        # shorter than the decay, so that epsilon is ours at every step
        exploration_fraction=ac.eps_decay_steps / config.total_steps,
    )
    if name == "sb3_dqn":
        from stable_baselines3 import DQN

        return DQN(
            "MlpPolicy",
            env,
            max_grad_norm=ac.grad_clip or math.inf,  # DQN always clips: inf is off
            policy_kwargs=policy_kwargs,
            **replay,
            **common,
        )
    from sb3_contrib import QRDQN

    return QRDQN(
        "MlpPolicy",
        env,
        max_grad_norm=ac.grad_clip or None,  # QR-DQN's None is off
        policy_kwargs={**policy_kwargs, "n_quantiles": sc.n_quantiles},
        **replay,
        **common,
    )


def timestep_bound(config: RunConfig) -> int:
    """``total_timesteps`` for ``learn``: enough for ``train.episodes`` episodes whatever their
    lengths. One env: T_total = episodes x max_steps. Several, stepped together: each env may
    waste up to max_steps on an episode left unfinished, so each gets ceil(episodes / n_envs)
    full-length episodes."""
    n, tc = n_envs(config), config.train
    return n * config.env.max_steps * -(-tc.episodes // n)


def train_sb3(
    config: RunConfig,
    out: str | os.PathLike,
    progress: bool = True,
    tensorboard: bool = True,
    on_evaluation: EvaluationHook | None = None,
    resume: bool = False,
) -> RunResult:
    """Train the SB3 baseline ``config.agent.name`` for ``config.train.episodes`` episodes into
    the run folder ``out``; ``on_evaluation`` as in :func:`uavnav.training.loop.train_seeds`.
    ``resume`` only says (on stderr) that the run starts again from episode 1."""
    require_sb3(config.agent.name)
    if resume:
        restart_notice(out)
    with torch_settings(config.train.torch_threads):
        return _train_sb3(config, Path(out), progress, tensorboard, on_evaluation)


def train_sb3_seeds(
    configs: Sequence[RunConfig],
    outs: Sequence[str | os.PathLike],
    on_evaluation: EvaluationHook,
    tensorboard: bool = True,
) -> list[RunResult]:
    """Train ``configs[i]`` (one seed each) into ``outs[i]`` side by side: one thread per seed,
    one running at a time, in turn from one held-out evaluation to the next, so that
    ``on_evaluation`` sees every seed's evaluation of an episode before any seed goes further.
    Each seed keeps its own global RNG state across the turns, so its run is the run
    :func:`train_sb3` makes of it alone. An exception in any seed (the hook's
    ``optuna.TrialPruned``, Ctrl-C) stops them all and is raised here."""
    for config in configs:
        require_sb3(config.agent.name)
    turns = _Turns(len(configs))
    results: list[RunResult | None] = [None] * len(configs)

    def run(i: int) -> None:
        seat = _Seat(turns, i)

        def hook(seed: int, episode: int, env_steps: int, ev) -> None:
            on_evaluation(seed, episode, env_steps, ev)
            seat.pass_turn()

        try:
            seat.take_turn()
            results[i] = _train_sb3(configs[i], Path(outs[i]), False, tensorboard, hook, seat)
            turns.finish(i)
        except _Stopped:
            pass
        except BaseException as exc:  # noqa: BLE001  (re-raised by the caller's thread)
            turns.fail(exc)

    threads = [threading.Thread(target=run, args=(i,), daemon=True) for i in range(len(configs))]
    # started within the settings: a thread takes the denormal flush of the one that starts it
    with torch_settings(configs[0].train.torch_threads):
        try:
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
        except BaseException as exc:  # Ctrl-C while waiting: stop the seeds, then raise it
            turns.fail(exc)
            for thread in threads:
                thread.join()
            raise
    if turns.error is not None:
        raise turns.error
    return [r for r in results if r is not None]


class _Stopped(Exception):
    """Ends a seed's thread because another seed failed."""


class _Turns:
    """Threads that run one at a time, in a fixed rotation over those not finished; the first
    exception of any ends them all."""

    def __init__(self, n: int) -> None:
        self.lock = threading.Condition()
        self.turn: int | None = 0
        self.live = list(range(n))
        self.error: BaseException | None = None

    def wait_for(self, i: int) -> None:
        with self.lock:
            self.lock.wait_for(lambda: self.turn == i or self.error is not None)
        if self.error is not None:
            raise _Stopped

    def pass_on(self, i: int) -> None:
        """The turn goes from ``i`` to the next live seat (``i`` itself when it is the last)."""
        with self.lock:
            after = [j for j in self.live if j > i] + [j for j in self.live if j <= i]
            self.turn = after[0] if after else None
            self.lock.notify_all()

    def finish(self, i: int) -> None:
        with self.lock:
            self.live.remove(i)
        self.pass_on(i)

    def fail(self, exc: BaseException) -> None:
        with self.lock:
            if self.error is None:
                self.error = exc
            self.lock.notify_all()


class _Seat:
    """One seed's place in :class:`_Turns`: its global RNG state while others run, and the time
    it spent waiting (not counted in its wall time)."""

    def __init__(self, turns: _Turns, i: int) -> None:
        self.turns, self.i = turns, i
        self.rng: tuple | None = None
        self.waited = 0.0

    def take_turn(self) -> None:
        self.turns.wait_for(self.i)
        if self.rng is not None:
            random.setstate(self.rng[0])
            np.random.set_state(self.rng[1])  # noqa: NPY002  (SB3's exploration draws from it)
            torch.set_rng_state(self.rng[2])

    def pass_turn(self) -> None:
        self.rng = (random.getstate(), np.random.get_state(), torch.get_rng_state())  # noqa: NPY002
        start = time.perf_counter()
        self.turns.pass_on(self.i)
        self.take_turn()
        self.waited += time.perf_counter() - start

    def check(self) -> None:
        """Stop this seed at once when another has failed."""
        if self.turns.error is not None:
            raise _Stopped


def _train_sb3(
    config: RunConfig,
    out: Path,
    progress: bool,
    tensorboard: bool,
    on_evaluation,
    seat: _Seat | None = None,
) -> RunResult:
    from uavnav.baselines.sb3_parts import StepCallback

    tc = config.train
    folder = Sb3RunFolder(out, config, tensorboard=tensorboard, on_evaluation=on_evaluation)
    seed_everything(tc.seed)
    env = make_vec_env(config)
    model = build_model(config, env)
    maps = held_out_maps(config.env, tc.eval_maps, tc.eval_seed, config.agent.gamma)
    folder.open()
    bar = progress_bar(tc.episodes, config.agent.name, progress)
    episodes = _Episodes(config, folder, model, maps, bar, seat)
    try:
        model.learn(
            total_timesteps=timestep_bound(config),
            callback=StepCallback(episodes.after_step),
            log_interval=None,
            progress_bar=False,
        )
    finally:
        folder.close()
        env.close()
        if bar is not None:
            bar.close()
    if episodes.done != tc.episodes:
        raise RuntimeError(f"{out}: SB3 stopped after {episodes.done} of {tc.episodes} episodes")
    return folder.finish(model, episodes.env_steps, episodes.elapsed())


class _Episodes:
    """The end of each training episode: its metrics.csv row, the held-out evaluation and the
    checkpoint when due, the progress bar; :meth:`after_step` is False once the budget is done."""

    def __init__(
        self, config: RunConfig, folder: Sb3RunFolder, model, maps, bar, seat: _Seat | None
    ) -> None:
        self.config, self.folder, self.model, self.maps, self.bar = config, folder, model, maps, bar
        self.seat = seat
        self.done = 0
        self.env_steps = 0
        self.updates = 0
        self.losses: list[float] = []
        window = config.train.success_window
        self.recent_return: deque[float] = deque(maxlen=window)
        self.successes: deque[bool] = deque(maxlen=window)
        self.start = time.perf_counter()

    def elapsed(self) -> float:
        """Seconds this run has trained (a seed's waits for its turn not counted)."""
        return time.perf_counter() - self.start - (self.seat.waited if self.seat else 0.0)

    def greedy_batch(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic actions of ``[M, obs_dim]`` observations, in one call."""
        return self.model.predict(obs, deterministic=True)[0]

    def after_step(self, infos: list[dict[str, Any]], env_steps: int) -> bool:
        self.env_steps = env_steps
        if self.seat is not None:
            self.seat.check()
        self._collect_loss()
        for info in infos:
            stats = info.get(STATS_KEY)
            if stats is not None:
                self._episode(stats)
                if self.done == self.config.train.episodes:
                    return False
        return True

    def _collect_loss(self) -> None:
        """The loss SB3 logged for the gradient steps since the last env step, if any."""
        n = self.model._n_updates
        if n != self.updates:
            self.updates = n
            loss = self.model.logger.name_to_value.get("train/loss")
            if loss is not None:
                self.losses.append(float(loss))

    def _episode(self, stats: dict[str, Any]) -> None:
        self.done = episode = self.done + 1
        folder, model = self.folder, self.model
        epsilon = getattr(model, "exploration_rate", float("nan"))
        folder.episode(
            metrics_row(
                episode=episode,
                **stats,
                alpha=float("nan"),
                epsilon=float(epsilon),
                lr=float(model.policy.optimizer.param_groups[0]["lr"]),
                losses=self.losses,
                smoothed=self.losses,  # loss_smoothing 1: L_hat = L
                env_steps=self.env_steps,
                wall_time=self.elapsed(),
            )
        )
        self.losses = []
        self.recent_return.append(stats["ep_return"])
        self.successes.append(bool(stats["success"]))
        if folder.evaluation_due(episode):
            ev = evaluate(self.greedy_batch, self.config.env, self.maps, batched=True)
            folder.evaluation(episode, self.env_steps, ev)
        if folder.checkpoint_due(episode):
            folder.checkpoint(model, episode, self.env_steps)
        if self.bar is not None:
            elapsed = self.elapsed()
            rate = self.env_steps / elapsed if elapsed > 0 else 0.0
            explore = "" if math.isnan(epsilon) else f" eps {epsilon:.2f}"
            self.bar.update(1)
            self.bar.set_postfix_str(
                f"return {np.mean(self.recent_return):7.2f} success "
                f"{np.mean(self.successes):4.0%}{explore} {rate:,.0f} steps/s",
                refresh=False,
            )


__all__ = [
    "STATS_KEY",
    "EpisodeStats",
    "Sb3RunFolder",
    "build_model",
    "make_vec_env",
    "n_envs",
    "require_sb3",
    "restart_notice",
    "timestep_bound",
    "train_sb3",
    "train_sb3_seeds",
]
