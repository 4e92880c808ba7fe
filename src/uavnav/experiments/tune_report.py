"""The report of a tuning folder: every agent's study in its storage, side by side.

``DIR/report.md`` opens with the budget each agent spent (trials finished and pruned, seeds,
episodes, pruner, episodes trained, wall time), so an equal budget can be checked at a glance;
then per agent its best trial's settings and three figures drawn by Optuna's matplotlib
plots: the optimisation history, the parameter importances and the trials' score curves.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from uavnav.experiments.tune import RETURN_WEIGHT, TUNING_EVAL_SEED, open_storage, study_summary


def _studies(folder: Path, storage_url: str | None) -> list[Any]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(storage_url, folder)
    names = optuna.study.get_all_study_names(storage)
    return [optuna.load_study(study_name=n, storage=storage) for n in sorted(names)]


def _figures(study, out: Path) -> list[tuple[str, str]]:
    """(caption, relative path) of each figure that has something to show."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    out.mkdir(parents=True, exist_ok=True)
    name = study.study_name
    made = []
    plots = [
        ("history", "score per trial and best so far", ovm.plot_optimization_history),
        ("importance", "parameter importances (PED-ANOVA)", ovm.plot_param_importances),
        ("curves", "score so far at each held-out evaluation", ovm.plot_intermediate_values),
    ]
    complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    for key, caption, plot in plots:
        if key == "importance" and len(complete) < 2:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                ax = plot(study)
            except (ValueError, RuntimeError, ZeroDivisionError):
                continue  # e.g. no varying parameter yet: nothing to draw
        fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
        for loc in ("left", "center", "right"):  # Optuna's own title gives way to ours
            ax.set_title("", loc=loc)
        ax.set_title(f"{name}: {caption}", fontsize=10, loc="left")
        if key == "curves":
            ax.set_xlabel("episode")
            ax.set_ylabel("score so far")
            if ax.get_legend() is not None:
                ax.get_legend().remove()  # one entry per trial: too many to read
        fig.set_size_inches(7, 4)
        fig.tight_layout()
        path = out / f"{name}_{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        made.append((caption, f"figures/{path.name}"))
    return made


def write_tuning_report(folder: str | Path, storage_url: str | None = None) -> Path:
    """Write ``DIR/report.md`` and ``DIR/figures/`` for every study in the folder's storage."""
    from uavnav.files import atomic_write_text

    folder = Path(folder)
    studies = _studies(folder, storage_url)
    rows = [study_summary(s) for s in studies]
    lines = [
        "# Tuning studies",
        "",
        "Each agent's settings sampled by a seeded TPE sampler over its search space "
        "(`uavnav/configs/spaces/`), each trial trained on the tuning seeds and scored by the "
        "area under its held-out greedy success curve over the episode budget (plus "
        f"{RETURN_WEIGHT:g} x the same area for the greedy return as a fraction of the "
        f"oracle's), on held-out maps of seed {TUNING_EVAL_SEED} that the final evaluations do "
        "not use. Hopeless trials are pruned on the same curve. How to read it: `docs/tuning.md`.",
        "",
        "## The budget each agent spent",
        "",
        "| agent | trials finished | of which pruned | failed (re-run) | seeds | episodes | "
        "pruner | episodes trained | wall time | best score | its success area | its final "
        "success |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b, best = r["budget"], r["best"]
        best_cells = (
            "-",
            "-",
            "-",
        )
        if best is not None:
            best_cells = (
                f"{best.value:.3f} (trial {best.number})",
                f"{best.user_attrs.get('success_auc', float('nan')):.3f}",
                f"{best.user_attrs.get('final_success', float('nan')):.0%}",
            )
        lines.append(
            f"| {r['agent']} | {r['finished']} | {r['pruned']} | {r['failed']} | "
            f"{', '.join(map(str, b.get('seeds', [])))} | {b.get('episodes', '-')} | "
            f"{b.get('pruner', '-')} | {r['episodes_trained']:,} | {r['wall_s'] / 3600:.1f} h | "
            + " | ".join(best_cells)
            + " |"
        )
    if any(r["running"] for r in rows):
        running = ", ".join(f"{r['agent']} {r['running']}" for r in rows if r["running"])
        lines += ["", f"Still running or queued: {running}."]
    for study, r in zip(studies, rows, strict=True):
        lines += ["", f"## {r['agent']}", ""]
        best = r["best"]
        if best is None:
            lines.append("No trial has completed yet.")
        else:
            where = (
                f" (`{r['agent']}/best.toml`)"
                if (folder / r["agent"] / "best.toml").is_file()
                else ""
            )
            lines += [
                f"Best trial {best.number}: score {best.value:.4f}; settings{where}:",
                "",
                "| field | value |",
                "|---|---|",
            ]
            lines += [f"| `{k}` | {v!r} |" for k, v in best.params.items()]
        for caption, path in _figures(study, folder / "figures"):
            lines += ["", f"![{r['agent']}: {caption}]({path})", "", f"*{r['agent']}: {caption}.*"]
    path = folder / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
