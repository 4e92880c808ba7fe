"""Generalisation to more obstacles (README.md, "Results"): a trained run's greedy policy on
held-out maps with more random obstacles than it was trained with.

Only a run trained with ``env.obs_mode = "grid"`` can be evaluated this way: its observation
(the occupancy grid, position and signal) has the same length for any obstacle count, while
the paper's vector lists every obstacle's coordinates.

For each count ``k`` the held-out maps are drawn as in training (from the seed
``train.eval_seed`` unless another is given, outside the start and goal safe zones) with
``n_random = k`` and ``require_shortest_path = False``: with many obstacles a draw rarely keeps
the 28-step path, so only reachability of the goal is required, and every count (the trained
one too) follows that one rule. The oracle is solved on the same maps. Per count,
``DIR/generalisation.json`` holds:

- ``success_rate``, ``collision_rate``, ``mean_steps``: the greedy agent's;
- ``oracle_success_rate``: the share of maps on which the oracle's return-optimal policy
  reaches the goal (a map whose shortest path exceeds ``T_max`` cannot be solved by anyone);
- ``gap_to_oracle``: mean (agent steps - oracle steps) on the same map, over the maps both
  reach the goal on (can be negative: the return-optimal path may be longer than the shortest);
- ``gap_to_shortest_path``: mean (agent steps - BFS shortest path) over the maps the agent
  solves (the optimality gap, docs/environment.md, "The oracle");
- ``mean_shortest_path``, ``mean_oracle_steps``: over all maps;

and ``DIR/generalisation.png`` draws success and gap against the count (matplotlib is
imported when it is drawn: the command line loads this module).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.files import atomic_write_text, json_text
from uavnav.training.evaluate import evaluate, held_out_maps, load_run_agent

FILE = "generalisation.json"
FIGURE = "generalisation.png"


def evaluate_generalisation(
    run: str | os.PathLike,
    counts: Sequence[int],
    maps: int = 100,
    seed: int | None = None,
    checkpoint: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """The greedy policy of ``run`` on ``maps`` held-out maps per random-obstacle count."""
    run = Path(run)
    cfg, agent, path = load_run_agent(run, checkpoint)
    if cfg.env.obs_mode != "grid":
        raise ValueError(
            f"{run}: trained with env.obs_mode={cfg.env.obs_mode!r}, whose observation length "
            "depends on the number of obstacles; --n-random needs a run trained with "
            "env.obs_mode=grid"
        )
    seed = cfg.train.eval_seed if seed is None else int(seed)
    results = []
    for k in counts:
        env_cfg = dataclasses.replace(cfg.env, n_random=int(k), require_shortest_path=False)
        held = held_out_maps(env_cfg, maps, seed, cfg.agent.gamma)
        trajectories: list = []
        ev = evaluate(agent.greedy, env_cfg, held, trajectories)
        steps = np.array([len(t) - 1 for t in trajectories], dtype=np.float64)
        success = np.array([tuple(t[-1]) == tuple(env_cfg.goal) for t in trajectories])
        oracle_ok = np.asarray(held.oracle_success, dtype=bool)
        both = success & oracle_ok
        results.append(
            {
                "n_random": int(k),
                "maps": ev.maps,
                "success_rate": ev.success_rate,
                "collision_rate": ev.collision_rate,
                "mean_steps": ev.mean_steps,
                "oracle_success_rate": float(oracle_ok.mean()),
                "gap_to_oracle": _mean((steps - held.oracle_steps)[both]),
                "gap_to_shortest_path": ev.optimality_gap,
                "mean_shortest_path": float(np.mean(held.shortest_path)),
                "mean_oracle_steps": float(np.mean(held.oracle_steps)),
                "mean_return": ev.mean_return,
                "return_gap": ev.return_gap,
            }
        )
    return {
        "run": str(run),
        "checkpoint": str(path),
        "agent": cfg.agent.name,
        "trained_n_random": cfg.env.n_random,
        "trained_require_shortest_path": cfg.env.require_shortest_path,
        "maps": int(maps),
        "maps_seed": seed,
        "require_shortest_path": False,
        "results": results,
    }


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else float("nan")


def write_generalisation(run: str | os.PathLike, result: dict[str, Any]) -> tuple[Path, Path]:
    """``run/generalisation.json`` and ``run/generalisation.png``."""
    run = Path(run)
    json_path = run / FILE
    atomic_write_text(json_path, json_text(result))
    curve = {
        "label": f"{result['agent']} ({Path(result['run']).name})",
        "n_random": [r["n_random"] for r in result["results"]],
        "success_rate": [r["success_rate"] for r in result["results"]],
        "gap_to_oracle": [r["gap_to_oracle"] for r in result["results"]],
    }
    png = figure_generalisation(
        [curve],
        run / FIGURE,
        f"greedy policy of {run.parent.name}/{run.name} on {result['maps']} held-out maps "
        "per count of random obstacles (only reachability of the goal required)",
        trained=result["trained_n_random"],
        oracle=[(r["n_random"], r["oracle_success_rate"]) for r in result["results"]],
    )
    return json_path, png


def read_generalisation(run: str | os.PathLike) -> dict[str, Any] | None:
    path = Path(run) / FILE
    return json.loads(path.read_text()) if path.is_file() else None


def figure_generalisation(
    curves: Sequence[dict[str, Any]],
    path: str | os.PathLike,
    title: str,
    trained: int | None = None,
    oracle: Sequence[tuple[int, float]] | None = None,
) -> Path:
    """Success rate (left) and gap to the oracle in steps (right) against the number of
    random obstacles. A curve: ``label``, ``n_random``, ``success_rate``, ``gap_to_oracle``,
    optional ``colour`` and ``success_low``/``success_high`` (a band)."""
    import matplotlib.pyplot as plt

    from uavnav.experiments.plots import save_figure

    fig, (left, right) = plt.subplots(1, 2, figsize=(10.5, 4.0), sharex=True, layout="constrained")
    any_gap = False
    for c in curves:
        x = c["n_random"]
        (line,) = left.plot(
            x, c["success_rate"], marker="o", label=c["label"], color=c.get("colour")
        )
        if c.get("success_low") is not None:
            left.fill_between(
                x, c["success_low"], c["success_high"], color=line.get_color(), alpha=0.2, lw=0
            )
        gap = np.asarray(c["gap_to_oracle"], dtype=np.float64)
        right.plot(x, gap, marker="o", color=line.get_color())
        any_gap = any_gap or bool(np.isfinite(gap).any())
    if oracle:
        xs, ys = zip(*oracle, strict=True)
        left.plot(xs, ys, color="black", linestyle="--", linewidth=1.2, label="oracle")
    for ax in (left, right):
        if trained is not None:
            ax.axvline(trained, color="grey", linestyle=":", linewidth=1.0)
        ax.set_xlabel("random obstacles per map (dotted: trained with)")
        ax.grid(alpha=0.3)
    left.set_ylim(-0.03, 1.03)
    left.set_ylabel("greedy success rate")
    right.set_ylabel("steps above the oracle")
    right.set_title("on the maps both the agent and the oracle solve", fontsize=9)
    right.axhline(0.0, color="black", linestyle="--", linewidth=1.0)
    if not any_gap:
        right.text(
            0.5,
            0.6,
            "no map solved by the agent",
            transform=right.transAxes,
            ha="center",
            color="grey",
        )
    fig.suptitle(title, fontsize=10)
    if left.get_legend_handles_labels()[0]:
        ncol = 3 if len(curves) > 4 else 2
        fig.legend(fontsize=8, loc="outside lower center", ncol=ncol, frameon=False)
    return save_figure(fig, path)
