"""Greedy evaluation on held-out maps, against the oracle (docs/environment.md, "The oracle").

Held-out maps are the random obstacles that a separately seeded env draws; they are pinned
with ``reset(options={"random_obstacles": ...})`` so every evaluation sees the same maps.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from uavnav import config as C
from uavnav.agents.variants import Agent
from uavnav.env import oracle
from uavnav.env.config import Cell, EnvConfig
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.files import load_checkpoint

Policy = Callable[[np.ndarray], int]
BatchPolicy = Callable[[np.ndarray], Sequence[int]]
"""A policy of ``[M, obs]`` observations: ``M`` actions."""


@dataclass(frozen=True)
class HeldOutMaps:
    """Random-obstacle sets of the held-out maps and the oracle's optimum on each."""

    random_obstacles: list[list[Cell]]
    shortest_path: np.ndarray
    oracle_steps: np.ndarray
    oracle_return: np.ndarray
    oracle_success: np.ndarray | None = None
    """Whether the oracle's optimal policy reaches the goal on each map (within T_max)."""


def held_out_maps(config: EnvConfig, n_maps: int, seed: int, gamma: float = 0.99) -> HeldOutMaps:
    """``n_maps`` maps drawn by an env seeded ``seed`` (disjoint from training seeds)."""
    env = UAVNavEnv(config=config)
    env.reset(seed=seed)
    cells, occs = [], []
    for i in range(n_maps):
        if i:
            env.reset()
        cells.append(list(env.random_obstacles))
        occs.append(env.tables.occupancy)
    best = oracle.solve(np.stack(occs), config, gamma)
    return HeldOutMaps(
        cells,
        np.asarray(best.shortest_path),
        np.asarray(best.steps),
        np.asarray(best.episode_return),
        np.asarray(best.success, dtype=bool),
    )


@dataclass(frozen=True)
class Evaluation:
    maps: int
    success_rate: float
    collision_rate: float
    mean_steps: float
    mean_return: float
    optimality_gap: float
    """Mean (agent steps - shortest path) over the successful episodes (nan if none)."""
    return_gap: float
    """Mean (oracle return - agent return) over all maps."""

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def evaluate(
    policy: Policy | BatchPolicy,
    config: EnvConfig,
    maps: HeldOutMaps,
    trajectories: list | None = None,
    *,
    batched: bool = False,
) -> Evaluation:
    """Run ``policy`` once on every held-out map; ``trajectories`` collects the visited cells.

    ``batched``: ``policy`` maps ``[M, obs]`` observations to ``M`` actions, and the maps still
    going step together (one call a step for all of them); otherwise one map after another."""
    n = len(maps.random_obstacles)
    if batched:
        envs = [UAVNavEnv(config=config) for _ in range(n)]
        played = _play(policy, envs, maps.random_obstacles)
    else:  # one env, one map after another
        env = UAVNavEnv(config=config)
        one = lambda obs: [policy(obs[0])]  # noqa: E731 (a single-map batch of a per-obs policy)
        played = [p for cells in maps.random_obstacles for p in _play(one, [env], [cells])]
    steps_a = np.array([p.steps for p in played])
    returns = np.array([p.ret for p in played])
    success_a = np.array([p.success for p in played], dtype=bool)
    if trajectories is not None:
        trajectories.extend(p.trajectory for p in played)
    gap = (steps_a - maps.shortest_path)[success_a]
    return Evaluation(
        maps=n,
        success_rate=float(success_a.mean()),
        collision_rate=float(np.mean([p.collision for p in played])),
        mean_steps=float(steps_a.mean()),
        mean_return=float(returns.mean()),
        optimality_gap=float(gap.mean()) if gap.size else float("nan"),
        return_gap=float(np.mean(maps.oracle_return - returns)),
    )


class _Played(NamedTuple):
    """One greedy episode's outcome."""

    steps: int
    ret: float
    success: bool
    collision: bool
    trajectory: list[Cell]


def _play(policy: BatchPolicy, envs: list[UAVNavEnv], maps: list[list[Cell]]) -> list[_Played]:
    """One greedy episode of ``envs[i]`` on ``maps[i]`` for every ``i``, all in lockstep."""
    obs = np.stack(
        [
            env.reset(options={"random_obstacles": cells})[0]
            for env, cells in zip(envs, maps, strict=True)
        ]
    )
    totals = [0.0] * len(envs)
    ends: list[_Played | None] = [None] * len(envs)
    active = list(range(len(envs)))
    while active:
        actions = policy(obs[active])
        going = []
        for i, action in zip(active, actions, strict=True):
            o, reward, terminated, truncated, info = envs[i].step(int(action))
            totals[i] += reward
            if terminated or truncated:
                ends[i] = _Played(
                    info["step"],
                    totals[i],
                    info["is_success"],
                    info["collision"],
                    envs[i].trajectory,
                )
            else:
                obs[i] = o
                going.append(i)
        active = going
    return ends


def load_run_agent(
    run: str | os.PathLike, checkpoint: str | os.PathLike | None = None
) -> tuple[C.RunConfig, Agent, Path]:
    """``(RunConfig, Agent, checkpoint path)`` of a run folder written by ``uavnav train``.

    The agent's networks come from the checkpoint; where the rest of its training state (the
    optimiser's, the schedules') is of an older uavnav, the networks alone are loaded, which is
    all a greedy policy reads."""
    run = Path(run)
    if not (run / "config.toml").is_file():
        raise ValueError(f"{run}: not a run folder (no config.toml)")
    cfg = C.build(C.load_toml(run / "config.toml"))
    path = Path(checkpoint) if checkpoint is not None else run / "checkpoints" / "final.pt"
    state = load_checkpoint(path)
    if not isinstance(state, dict) or not isinstance(state.get("agent"), dict):
        raise ValueError(f"checkpoint {path}: not a uavnav checkpoint (no agent state)")
    env = UAVNavEnv(config=cfg.env)
    obs_dim, n_actions = env.observation_space.shape[0], env.action_space.n
    agent = Agent(
        cfg.agent, obs_dim, n_actions, cfg.total_steps, [cfg.train.seed], cfg.env.grid_size
    )
    saved = state["agent"]
    try:
        agent.load_state_dict(saved)
    except (KeyError, RuntimeError, TypeError, ValueError):
        networks = {k: saved[k] for k in ("online", "target") if k in saved}
        try:
            agent.load_state_dict({**agent.state_dict(), **networks})
        except (KeyError, RuntimeError, TypeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(
                f"checkpoint {path}: does not match the run's config ({first})"
            ) from None
    return cfg, agent, path
