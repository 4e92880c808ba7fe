"""Figures. The map figure (the paper's Fig. 1 equivalent) is drawn from a map and the
oracle's solution on it; learning-curve figures read run folders only."""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no screen on the machines this runs on

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402
from PIL import Image  # noqa: E402

from uavnav import config as C  # noqa: E402
from uavnav.env import oracle  # noqa: E402
from uavnav.env.config import EnvConfig  # noqa: E402
from uavnav.env.grid import Cell  # noqa: E402
from uavnav.env.uavnav_env import UAVNavEnv  # noqa: E402
from uavnav.experiments import stats  # noqa: E402
from uavnav.files import atomic_write, atomic_write_bytes  # noqa: E402
from uavnav.training.evaluate import held_out_maps  # noqa: E402


def save_figure(
    fig: plt.Figure, out: str | os.PathLike, dpi: int = 150, tight: bool = True
) -> Path:
    """Write ``fig`` atomically (see :func:`uavnav.files.atomic_write`) and close it; a PNG
    as a 256-colour one (:func:`palette_png`)."""
    out = Path(out)
    fmt = out.suffix.lstrip(".") or "png"
    box = "tight" if tight else None
    try:
        if fmt != "png":
            return atomic_write(
                out, lambda fh: fig.savefig(fh, dpi=dpi, bbox_inches=box, format=fmt)
            )
        buf = io.BytesIO()
        fig.savefig(buf, dpi=dpi, bbox_inches=box, format="png")
        return atomic_write_bytes(out, palette_png(buf.getvalue()))
    finally:
        plt.close(fig)


def palette_png(data: bytes) -> bytes:
    """A PNG re-encoded with a palette of 256 colours: about a third of matplotlib's RGBA
    file, its lines, text and fills the same to the eye (a colour bar shows faint steps)."""
    image = Image.open(io.BytesIO(data))
    if image.mode == "P":  # already one: kept as it is
        return data
    if "A" in image.getbands() and image.getchannel("A").getextrema()[0] < 255:
        return data  # a transparent figure: a palette without alpha would lose it
    image = image.convert("RGB").quantize(256)
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    return out.getvalue()


def hline(ax: plt.Axes, y: float, label: str, style="--", width=1.0, colour="black") -> None:
    """A horizontal reference line (an optimum, a limit) with its legend label."""
    ax.axhline(y, color=colour, linestyle=style, linewidth=width, label=label)


FIXED_COLOUR, RANDOM_COLOUR = "#2b2b2b", "#d62728"


def draw_map(ax: plt.Axes, a: int, signal: np.ndarray, fixed: list[Cell], random: list[Cell]):
    """The signal field (``[A, A]``, indexed ``[x, y]``, ``y = A-1`` at the top) and the fixed
    and random obstacles in distinct colours; returns the heat map's image."""
    image = ax.imshow(
        np.asarray(signal).T,
        origin="lower",
        cmap="viridis",
        vmin=0.0,
        vmax=1.0,
        extent=(-0.5, a - 0.5, -0.5, a - 0.5),
        interpolation="nearest",
    )
    for cells, colour in ((fixed, FIXED_COLOUR), (random, RANDOM_COLOUR)):
        for x, y in cells:
            ax.add_patch(
                Rectangle(
                    (x - 0.5, y - 0.5), 1, 1, facecolor=colour, edgecolor="white", linewidth=0.4
                )
            )
    ax.set_xlim(-0.5, a - 0.5)
    ax.set_ylim(-0.5, a - 0.5)
    ax.set_aspect("equal")
    return image


def plot_map(
    config: EnvConfig,
    fixed: list[Cell],
    random: list[Cell],
    signal: np.ndarray,
    path: list[Cell] | None = None,
    title: str | None = None,
    ax: plt.Axes | None = None,
) -> plt.Figure:
    """Fig. 1: the signal field as a heat map, fixed and random obstacles in distinct colours,
    start, goal, base station and (if given) the oracle's optimal path.

    ``signal`` is sigma on the ``[A, A]`` grid indexed ``[x, y]``; ``y = A-1`` is drawn at the top.
    """
    a = config.grid_size
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 5.6))
    else:
        fig = ax.figure
    image = draw_map(ax, a, signal, fixed, random)
    cbar = fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    cbar.set_label(r"signal strength $\sigma(p)$")
    handles = [
        Patch(facecolor=FIXED_COLOUR, label=f"fixed obstacles ({len(fixed)})"),
        Patch(facecolor=RANDOM_COLOUR, label=f"random obstacles ({len(random)})"),
    ]
    if path:
        xs, ys = zip(*path, strict=True)
        (line,) = ax.plot(
            xs,
            ys,
            color="white",
            linewidth=2.2,
            marker="o",
            markersize=3,
            label=f"oracle optimal path ({len(path) - 1} steps)",
            path_effects=[patheffects.withStroke(linewidth=3.6, foreground="black")],
        )
        handles.append(line)
    for cell, size, marker, colour, zorder, name in (
        (config.start, 160, "s", "#2ca02c", 5, "start"),
        (config.goal, 260, "*", "#ff7f0e", 5, "goal"),
        (config.base_station, 70, "^", "#17becf", 6, "base station"),
    ):
        handles.append(
            ax.scatter(
                [cell[0]],
                [cell[1]],
                s=size,
                marker=marker,
                color=colour,
                edgecolor="black",
                zorder=zorder,
                label=f"{name} {cell}",
            )
        )
    ax.set_xticks(range(a))
    ax.set_yticks(range(a))
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title or f"UAVNav-v0 map ({a}x{a})", fontsize=10)
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.1),
        ncol=2,
        fontsize=8,
        frameon=False,
    )
    return fig


def plot_trajectories(
    config: EnvConfig, maps, trajectories: list[list[Cell]], title: str = "", max_maps: int = 6
) -> plt.Figure:
    """Greedy trajectories on the first held-out maps, each over its map and signal field,
    with the oracle's optimal path dashed for reference."""
    n = min(max_maps, len(trajectories))
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.7 * rows), squeeze=False)
    env = UAVNavEnv(config=config)
    a = config.grid_size
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        env.reset(options={"random_obstacles": maps.random_obstacles[i]})
        best = oracle.solve_env(env)
        draw_map(ax, a, env.tables.signal.reshape(a, a), env.fixed_obstacles, env.random_obstacles)
        ox, oy = zip(*best.path, strict=True)
        ax.plot(ox, oy, color="white", linestyle="--", linewidth=1.2, label="oracle")
        tx, ty = zip(*trajectories[i], strict=True)
        ax.plot(tx, ty, color="#ff7f0e", linewidth=2.0, marker="o", markersize=2.5, label="agent")
        steps = len(trajectories[i]) - 1
        end = (
            "goal"
            if trajectories[i][-1] == config.goal
            else ("crash" if trajectories[i][-1] in env.obstacles else "time out")
        )
        ax.set_title(f"map {i}: {steps} steps, {end} (oracle {best.steps})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        if i == 0:
            ax.legend(loc="lower right", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def plot_run_curves(runs: list[Path], title: str = "") -> plt.Figure:
    """Learning curves of a run folder, or of several seeds' run folders (a line each), from
    their metrics.csv and evaluations.csv: episode return, steps and success as moving averages
    (the report's window, :func:`uavnav.experiments.stats.curve_window`), and the greedy
    held-out success; the oracle's optimum on the run's held-out maps dashed."""
    cfg = C.build(C.load_toml(runs[0] / "config.toml"))
    tc = cfg.train
    maps = held_out_maps(cfg.env, tc.eval_maps, tc.eval_seed, cfg.agent.gamma)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    ax_return, ax_steps, ax_success, ax_heldout = axes.flat
    windows = set()
    for run in runs:
        label = run.name if len(runs) > 1 else None
        metrics = stats.read_metrics(run)
        if metrics:
            episodes, w = metrics["episode"], stats.curve_window(len(metrics["episode"]))
            windows.add(w)
            for ax, column in ((ax_return, "return"), (ax_steps, "steps"), (ax_success, "success")):
                ax.plot(episodes, stats.moving_average(metrics[column], w), label=label)
        evaluations = stats.read_evaluations(run)
        if evaluations:
            ax_heldout.plot(
                evaluations["episode"], evaluations["success_rate"], marker="o", label=label
            )
    w = "/".join(str(v) for v in sorted(windows)) or "-"
    label = f"oracle optimum ({tc.eval_maps} held-out maps)"
    hline(ax_return, float(np.mean(maps.oracle_return)), label)
    label = f"shortest path ({cfg.env.layout_shortest_path} steps)"
    hline(ax_steps, cfg.env.layout_shortest_path, label)
    hline(ax_steps, cfg.env.max_steps, "step limit", style="-.", width=0.9, colour="grey")
    hline(ax_heldout, float(np.mean(maps.oracle_success)), "oracle")
    for ax, name in (
        (ax_return, f"episode return ({w}-episode moving average)"),
        (ax_steps, f"steps per episode ({w}-episode moving average)"),
        (ax_success, f"training success rate ({w}-episode moving average)"),
        (ax_heldout, f"greedy success on {tc.eval_maps} held-out maps"),
    ):
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=7)
    for ax in (ax_success, ax_heldout):
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("episode")
    seeds = f"{len(runs)} seeds" if len(runs) > 1 else f"seed {tc.seed}"
    fig.suptitle(title or f"{cfg.agent.name}, {seeds}: learning curves", fontsize=11)
    fig.tight_layout()
    return fig


def write_run_figures(folder: Path, runs: list[Path]) -> Path:
    """``folder/figures/learning_curves.png`` of ``runs`` (the run folder itself, or its seeds)."""
    fig = plot_run_curves(runs)
    return save_figure(fig, folder / "figures" / "learning_curves.png")
