"""The report's matplotlib figures: the map (Fig. 1), learning curves (Fig. 3, 4), held-out
success (Fig. 5) and generalisation (Fig. 6).

matplotlib (and :mod:`uavnav.experiments.plots`, which loads it) is imported inside the figure
functions: the command line loads this module, and starts faster without it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavnav.env import oracle
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.experiments import stats
from uavnav.experiments.generalisation import figure_generalisation
from uavnav.experiments.report.comparisons import solve_times
from uavnav.experiments.report.load import DOUBLE, DQN, IMPROVED, NOISY, Reproduction, Run, label
from uavnav.experiments.report.metrics import CONFIDENCE, OracleReference, _count
from uavnav.training.evaluate import held_out_maps

COLOURS = {DQN: "#1f77b4", DOUBLE: "#9467bd", NOISY: "#2ca02c", IMPROVED: "#d62728"}
MARKERS = {DQN: "s", DOUBLE: "D", NOISY: "^", IMPROVED: "o"}

FIGURES = {
    "map": "fig1_map.png",
    "architecture": "fig2_architecture.png",
    "reward": "fig3_reward.png",
    "steps": "fig4_steps.png",
    "heldout": "fig5_heldout.png",
}


def figure_map(cfg, path: Path, source: str) -> Path:
    """Fig. 1: the first held-out map with its signal field and the oracle's optimal path."""
    from uavnav.experiments.plots import plot_map, save_figure

    maps = held_out_maps(cfg.env, 1, cfg.train.eval_seed, cfg.agent.gamma)
    env = UAVNavEnv(config=cfg.env)
    env.reset(options={"random_obstacles": maps.random_obstacles[0]})
    best = oracle.solve_env(env, cfg.agent.gamma)
    a = cfg.env.grid_size
    fig = plot_map(
        cfg.env,
        env.fixed_obstacles,
        env.random_obstacles,
        env.tables.signal.reshape(a, a),
        path=best.path,
        title=f"Fig. 1: held-out map 0 ({source}); oracle path {best.steps} steps, "
        f"return {best.episode_return:.1f}",
    )
    return save_figure(fig, path)


def _curves(runs: Sequence[Run], column: str) -> tuple[np.ndarray, np.ndarray, int] | None:
    """``(episodes, [seeds, episodes] moving averages, window)`` of ``column`` of the finished
    runs, cut to the shortest run, over full windows only (episodes ``w`` onwards)."""
    series = [stats.read_metrics(r.path).get(column, np.empty(0)) for r in runs]
    series = [s for s in series if len(s)]
    if not series:
        return None
    n = min(len(s) for s in series)
    w = stats.curve_window(n)
    curves = np.stack([stats.moving_average(s[:n], w)[w - 1 :] for s in series])
    return np.arange(w, n + 1), curves, w


def figure_curves(
    rep: Reproduction,
    column: str,
    path: Path,
    oracle: OracleReference | None,
    title: str,
    ylabel: str,
) -> Path:
    """Fig. 3 (return) and Fig. 4 (steps): moving average per seed, mean over seeds and its
    95% bootstrap band, the oracle's optimum dashed."""
    from uavnav.experiments.plots import hline

    fig, ax = _axes(4.8)
    windows = set()
    colours = group_colours(rep.agents)
    for agent in rep.agents:
        runs = rep.runs_of(agent)
        found = _curves(runs, column) if runs else None
        if found is None:
            continue
        x, curves, w = found
        windows.add(w)
        mean, low, high = stats.bootstrap_band(curves, CONFIDENCE)
        colour = colours[agent]
        ax.plot(
            x,
            mean,
            color=colour,
            linewidth=_width(agent, rep),
            label=_curve_label(agent, rep, curves.shape[0]),
        )
        ax.fill_between(x, low, high, color=colour, alpha=0.2, linewidth=0)
    if oracle is not None and column == "return":
        hline(
            ax,
            oracle.optimal_return,
            f"oracle optimum: mean return {oracle.optimal_return:.1f} "
            f"({oracle.maps} held-out maps)",
            width=1.2,
        )
    elif oracle is not None:
        hline(
            ax, oracle.shortest_path, f"shortest path ({oracle.shortest_path:g} steps)", width=1.2
        )
        if abs(oracle.optimal_steps - oracle.shortest_path) > 1e-9:
            label = f"oracle optimal policy ({oracle.optimal_steps:.1f} steps)"
            hline(ax, oracle.optimal_steps, label, style=":")
        label = f"step limit T_max = {oracle.max_steps}"
        hline(ax, oracle.max_steps, label, style="-.", width=0.9, colour="grey")
    w = "/".join(str(v) for v in sorted(windows)) or "-"
    title = f"{title} ({w}-episode moving average; mean over seeds, 95% bootstrap CI)"
    return _save(fig, ax, path, bool(windows), title, ylabel)


def _width(agent: str, rep: Reproduction | None = None) -> float:
    """DQN's line is drawn wider, under the others: with the same seeds, DQN and Double DQN act
    alike while epsilon is near 1, and identical curves should still show both colours. Among
    variants, the reference group's line is the wide one."""
    if rep is not None and rep.variants:
        return 2.8 if agent == rep.reference else 1.4
    return 3.0 if agent == DQN else 1.6


def _curve_label(group: str, rep: Reproduction, n: int) -> str:
    text = f"{label(group)} ({_count(n, 'seed')})"
    return text + ", reference" if rep.variants and group == rep.reference else text


#: markers of groups that are not the paper's agents, in group order
MARKER_CYCLE = ("o", "s", "D", "^", "v", "<", ">", "P", "X", "*", "h", "p")


def group_colours(groups: Sequence[str]) -> dict[str, str]:
    """A colour per group: the paper's colours when every group is one of its agents, else a
    qualitative palette in group order (tab10, or tab20 beyond 10 groups)."""
    if all(g in COLOURS for g in groups):
        return {g: COLOURS[g] for g in groups}
    import matplotlib
    from matplotlib.colors import to_hex

    cmap = matplotlib.colormaps["tab10" if len(groups) <= 10 else "tab20"]
    return {g: to_hex(cmap(i % cmap.N)) for i, g in enumerate(groups)}


def group_markers(groups: Sequence[str]) -> dict[str, str]:
    if all(g in MARKERS for g in groups):
        return {g: MARKERS[g] for g in groups}
    return {g: MARKER_CYCLE[i % len(MARKER_CYCLE)] for i, g in enumerate(groups)}


def _axes(height: float):
    """A report figure of one axes, ``height`` inches tall (matplotlib imported on first use)."""
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(8.5, height))


def _save(fig, ax, path: Path, drawn: bool, title: str, ylabel: str, share=False) -> Path:
    """A report figure's end: a note if nothing was drawn, the legend, the labels; saved."""
    from uavnav.experiments.plots import save_figure

    if not drawn:
        _no_runs_note(ax)
    _legend_below(ax)
    if share:  # a share of maps or seeds
        ax.set_ylim(-0.03, 1.03)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def _no_runs_note(ax) -> None:
    """An empty figure's only content: say why it is empty."""
    ax.text(
        0.5,
        0.5,
        "no finished runs",
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize=12,
        color="grey",
    )


def _legend_below(ax) -> None:
    """The legend under the axes, where it hides no curve: 3 columns, 2 for long labels (a
    sweep's point names), 4 for many short ones (an ablation's dozen groups)."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    longest = max(len(t) for t in labels)
    ncol = 2 if longest > 40 else (4 if len(labels) > 9 and longest <= 28 else 3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=ncol, frameon=False)


def figure_heldout(rep: Reproduction, path: Path) -> Path:
    """Fig. 5: greedy success rate on the held-out maps over training (evaluations.csv)."""
    fig, ax = _axes(4.0)
    drawn = False
    colours, markers = group_colours(rep.agents), group_markers(rep.agents)
    for agent in rep.agents:
        evals = [stats.read_evaluations(r.path) for r in rep.runs_of(agent)]
        evals = [e for e in evals if e]
        if not evals:
            continue
        common = sorted(set.intersection(*(set(e["episode"].tolist()) for e in evals)))
        if not common:
            continue
        curves = np.stack([e["success_rate"][np.searchsorted(e["episode"], common)] for e in evals])
        mean, low, high = stats.bootstrap_band(curves, CONFIDENCE)
        colour = colours[agent]
        width = _width(agent, rep)
        ax.plot(
            common,
            mean,
            color=colour,
            marker=markers[agent],
            markersize=2 + 1.5 * width,
            linewidth=width,
            label=_curve_label(agent, rep, len(evals)),
        )
        ax.fill_between(common, low, high, color=colour, alpha=0.2, linewidth=0)
        drawn = True
    title = (
        "Fig. 5: greedy success rate on the held-out maps during training "
        "(mean over seeds, 95% bootstrap CI)"
    )
    return _save(fig, ax, path, drawn, title, "held-out success rate", share=True)


GENERALISATION_FIGURE = "fig6_generalisation.png"
"""Written only when some run holds a generalisation.json."""


def figure_generalisation_groups(
    rep: Reproduction, general: Mapping[str, list[dict[str, Any]]], path: Path
) -> Path:
    """Fig. 6: held-out greedy success (mean over seeds, 95% CI) and gap to the oracle against
    the number of random obstacles, per group with generalisation runs."""
    colours = group_colours(rep.agents)
    curves = []
    for group, rows in general.items():
        n = max(r["seeds"] for r in rows)
        success = [r["success"] for r in rows]
        curves.append(
            {
                "label": _curve_label(group, rep, n),
                "colour": colours.get(group),
                "n_random": [r["n_random"] for r in rows],
                "success_rate": [iv.point if iv else float("nan") for iv in success],
                "success_low": [iv.low if iv else float("nan") for iv in success],
                "success_high": [iv.high if iv else float("nan") for iv in success],
                "gap_to_oracle": [
                    r["gap_to_oracle"].point if r["gap_to_oracle"] else float("nan") for r in rows
                ],
            }
        )
    first = next(iter(general.values()))
    trained = {r["trained_n_random"] for rows in general.values() for r in rows}
    return figure_generalisation(
        curves,
        path,
        "Fig. 6: greedy success and steps above the oracle on held-out maps with more random "
        "obstacles (mean over seeds, 95% bootstrap CI)",
        trained=trained.pop() if len(trained) == 1 else None,
        oracle=[(r["n_random"], r["oracle_success"]) for r in first],
    )


PROFILE_FIGURE = "fig7_profiles.png"
"""Performance profiles of the time to solve; written when some agent has finished runs."""


def figure_profiles(
    rep: Reproduction, agents: Mapping[str, Any], path: Path, reps: int = 2000
) -> Path:
    """Fig. 7: per agent, the share of its seeds solved by each episode (a failed seed,
    censored at episodes + 1, never counts) with rliable's 95% bootstrap band over seeds."""
    fig, ax = _axes(4.0)
    colours = group_colours(rep.agents)
    done = {a: s for a, s in agents.items() if s.runs}
    last = max((s.episodes for s in done.values()), default=1)
    thresholds = np.linspace(0, last, 201)
    solves = {a: solve_times(s) for a, s in done.items()}  # (episodes to solve, censored)
    times = {a: t for a, (t, _) in solves.items()}
    censored = {a: c for a, (_, c) in solves.items()}
    profiles = stats.performance_profile(times, thresholds, CONFIDENCE, reps, censored=censored)
    for agent, (share, low, high) in profiles.items():
        colour = colours[agent]
        ax.step(
            thresholds,
            share,
            where="post",
            color=colour,
            linewidth=_width(agent, rep),
            label=_curve_label(agent, rep, len(times[agent])),
        )
        ax.fill_between(thresholds, low, high, step="post", color=colour, alpha=0.15, linewidth=0)
    title = (
        "Fig. 7: share of seeds solved (held-out success >= 95%) by each episode "
        "(95% bootstrap CI over seeds)"
    )
    return _save(fig, ax, path, bool(profiles), title, "share of seeds solved", share=True)
