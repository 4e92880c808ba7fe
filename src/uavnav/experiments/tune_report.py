"""The report of a tuning folder: every agent's study in its storage, side by side.

``DIR/report.md`` opens with the budget each agent spent (trials finished and pruned, seeds,
episodes, pruner, episodes trained, core-hours, the rule that stopped its search), so an equal
budget can be checked at a glance; then the expected best score of k trials (Dodge et al.
2019) per agent, at equal trial counts and at equal core-hours, as a table and a figure; then
per agent the shipped defaults' trial and its rank, its top trials re-scored on the validation
seeds, the chosen trial's settings and three figures drawn by Optuna's matplotlib plots: the
optimisation history, the parameter importances and the trials' score curves.

Optuna and matplotlib are imported inside the functions that use them: the command line loads
this module.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from uavnav.experiments.expected_max import expected_max, expected_max_curve
from uavnav.experiments.storage import open_storage
from uavnav.experiments.tune import (
    RETURN_WEIGHT,
    TUNING_EVAL_SEED,
    VALIDATED,
    finished_scores,
    finished_trials,
    study_summary,
    top_trials,
    trial_score,
)
from uavnav.files import atomic_write_text

#: trial counts of the expected-best table
KS = (1, 2, 4, 8, 16, 24, 32, 48, 72)


def _studies(folder: Path, storage_url: str | None) -> list[Any]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(storage_url, folder)
    names = optuna.study.get_all_study_names(storage)
    return [optuna.load_study(study_name=n, storage=storage) for n in sorted(names)]


def _figures(study, out: Path) -> list[tuple[str, str]]:
    """(caption, relative path) of each figure that has something to show."""
    from optuna.visualization import matplotlib as ovm

    from uavnav.experiments.plots import save_figure  # matplotlib on a file-only backend

    out.mkdir(parents=True, exist_ok=True)
    name = study.study_name
    made = []
    plots = [
        ("history", "score per trial and best so far", ovm.plot_optimization_history),
        ("importance", "parameter importances (PED-ANOVA)", plot_importances),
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
        save_figure(fig, path, dpi=110, tight=False)
        made.append((caption, f"figures/{path.name}"))
    return made


def plot_importances(study):
    """Optuna's importance plot, its parameters named in sorted order: tied importances then
    keep that order, not the order of a set of names, which changes from process to process."""
    from optuna.importance import get_param_importances
    from optuna.visualization import matplotlib as ovm

    return ovm.plot_param_importances(study, params=sorted(get_param_importances(study)))


def trial_core_s(trial) -> float:
    """A finished trial's core-seconds: recorded by the study, else (a study from before it
    recorded them, whose trials ran on one thread) its wall time."""
    if "core_s" in trial.user_attrs:
        return float(trial.user_attrs["core_s"])
    if trial.datetime_complete and trial.datetime_start:
        return (trial.datetime_complete - trial.datetime_start).total_seconds()
    return 0.0


def expected_best(study) -> dict[str, Any]:
    """The expected-best curve of one study: scores of its finished trials, the curve over
    k = 1..n, and the mean core-hours of a trial."""
    episodes = study.user_attrs.get("budget", {}).get("episodes", 1)
    scores = finished_scores(study, episodes)
    core_h = sum(trial_core_s(t) for t in finished_trials(study)) / 3600
    return {
        "agent": study.study_name,
        "scores": scores,
        "curve": expected_max_curve(scores) if scores else [],
        "core_h": core_h,
        "per_trial_h": core_h / len(scores) if scores else 0.0,
    }


def equal_compute(curves: list[dict[str, Any]]) -> tuple[float, dict[str, int]]:
    """The smallest agent's core-hours, and per agent the trials it affords in them at its mean
    cost per trial (at least 1, at most its finished trials)."""
    spent = [c["core_h"] for c in curves if c["scores"]]
    if not spent:
        return 0.0, {}
    hours = min(spent)
    # a relative 1e-9: the agent that spent least affords its n trials (hours / (hours / n) < n)
    return hours, {
        c["agent"]: max(1, min(len(c["scores"]), int(hours / c["per_trial_h"] * (1 + 1e-9))))
        for c in curves
        if c["scores"] and c["per_trial_h"] > 0
    }


def _expected_best_figure(curves: list[dict[str, Any]], out: Path) -> str | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavnav.experiments.plots import save_figure

    shown = [c for c in curves if c["scores"]]
    if not shown:
        return None
    out.mkdir(parents=True, exist_ok=True)
    fig, (by_k, by_h) = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for c in shown:
        k = range(1, len(c["curve"]) + 1)
        by_k.plot(k, c["curve"], label=c["agent"])
        by_h.plot([x * c["per_trial_h"] for x in k], c["curve"], label=c["agent"])
    by_k.set_xscale("log", base=2)
    by_h.set_xscale("log")
    by_k.set_xlabel("trials k")
    by_h.set_xlabel("core-hours (k x the mean trial's)")
    by_k.set_ylabel("expected best score of k trials")
    by_k.set_title("at equal trial counts", fontsize=10, loc="left")
    by_h.set_title("at equal core-hours", fontsize=10, loc="left")
    by_h.legend(fontsize=8)
    fig.tight_layout()
    path = out / "expected_best.png"
    save_figure(fig, path, dpi=110, tight=False)
    return f"figures/{path.name}"


def _validation_score(row: dict[str, Any]) -> float | None:
    """The chosen trial's score on the validation seeds; None until the choice is made on
    them."""
    if not row["chosen_on_validation"]:
        return None
    return row["validations"][row["best"].number]["value"]


def _stop_cell(stopped: dict[str, Any] | None) -> str:
    if not stopped:
        return "-"
    gain = "" if stopped.get("gain") is None else f", gain {stopped['gain']:.3f}"
    rule = "gain < min" if stopped["rule"] == "gain" else "trial count"
    return f"{rule} at {stopped['trials']}{gain}"


def write_tuning_report(folder: str | Path, storage_url: str | None = None) -> Path:
    """Write ``DIR/report.md`` and ``DIR/figures/`` for every study in the folder's storage."""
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
        "not use. Where a study has a pruner (the `pruner` column), hopeless trials are pruned "
        "on the same curve. How to read it: `docs/tuning.md`.",
        "",
        "## The budget each agent spent",
        "",
        "| agent | trials finished | of which pruned | failed (re-run) | seeds | episodes | "
        "pruner | episodes trained | wall time | core-hours | stopped by | chosen trial's score | "
        "its success area | its final success | its validation score |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves = [expected_best(s) for s in studies]
    for r, c in zip(rows, curves, strict=True):
        b, best = r["budget"], r["best"]
        best_cells = ("-", "-", "-", "-")
        if best is not None:
            v = _validation_score(r)
            best_cells = (
                f"{best.value:.3f} (trial {best.number})",
                f"{best.user_attrs.get('success_auc', float('nan')):.3f}",
                f"{best.user_attrs.get('final_success', float('nan')):.0%}",
                "-" if v is None else f"{v:.3f}",
            )
        lines.append(
            f"| {r['agent']} | {r['finished']} | {r['pruned']} | {r['failed']} | "
            f"{', '.join(map(str, b.get('seeds', [])))} | {b.get('episodes', '-')} | "
            f"{b.get('pruner', '-')} | {r['episodes_trained']:,} | {r['wall_s'] / 3600:.1f} h | "
            f"{c['core_h']:.1f} | {_stop_cell(r['stopped'])} | " + " | ".join(best_cells) + " |"
        )
    if any(r["running"] for r in rows):
        running = ", ".join(f"{r['agent']} {r['running']}" for r in rows if r["running"])
        lines += ["", f"Still running or queued: {running}."]
    lines += _expected_best_section(curves, folder)
    for study, r in zip(studies, rows, strict=True):
        lines += ["", f"## {r['agent']}", ""]
        best = r["best"]
        if best is None:
            lines.append("No trial has completed yet.")
        else:
            lines += _defaults_line(study) + _validation_lines(study, r)
            where = (
                f" (`{r['agent']}/best.toml`)"
                if (folder / r["agent"] / "best.toml").is_file()
                else ""
            )
            v = _validation_score(r)
            rescored = "" if v is None else f" ({v:.4f} on the validation seeds)"
            lines += [
                f"Chosen trial {best.number}: score {best.value:.4f}{rescored}; settings{where}:",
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


def _expected_best_section(curves: list[dict[str, Any]], folder: Path) -> list[str]:
    """The expected best score of k trials per agent, at equal trial counts and equal
    core-hours."""
    shown = [c for c in curves if c["scores"]]
    if not shown:
        return []
    n_max = max(len(c["scores"]) for c in shown)
    ks = [k for k in KS if k <= n_max]
    hours, afford = equal_compute(shown)
    lines = [
        "",
        "## The expected best score of k trials",
        "",
        "The expected maximum score of k of an agent's finished trials drawn without "
        "replacement (Dodge et al. 2019; a pruned trial counts with its area so far over the "
        "budget). Equal core-hours: the trials each agent affords, at its mean cost per trial, "
        f"in the {hours:.1f} core-hours of the agent that spent least.",
        "",
        "| agent | " + " | ".join(f"k = {k}" for k in ks)
        + " | core-hours per trial | at equal core-hours |",
        "|---|" + "---|" * (len(ks) + 2),
    ]  # fmt: skip
    for c in shown:
        n = len(c["scores"])
        cells = [f"{c['curve'][k - 1]:.3f}" if k <= n else "-" for k in ks]
        k_h = afford.get(c["agent"])
        at_h = f"{expected_max(c['scores'], k_h):.3f} (k = {k_h})" if k_h else "-"
        lines.append(
            f"| {c['agent']} | " + " | ".join(cells) + f" | {c['per_trial_h']:.2f} | {at_h} |"
        )
    path = _expected_best_figure(shown, folder / "figures")
    if path:
        caption = "expected best score of k trials, by trials and by core-hours"
        lines += ["", f"![{caption}]({path})", "", f"*{caption[0].upper()}{caption[1:]}.*"]
    return lines


def defaults_trial(study) -> tuple[Any, list[int]] | None:
    """The finished trial of the shipped defaults and the numbers of its interrupted runs
    before it (a re-run of the defaults trial carries its ``defaults`` record, and older
    studies' re-runs its number in ``retry_of``); None while it has not finished."""
    trials = study.get_trials(deepcopy=False)
    first = next((t for t in trials if t.user_attrs.get("defaults")), None)
    before: list[int] = []
    while first is not None and first.state.name not in ("COMPLETE", "PRUNED"):
        before.append(first.number)
        first = next((t for t in trials if t.user_attrs.get("retry_of") == first.number), None)
    return None if first is None else (first, before)


def _defaults_line(study) -> list[str]:
    found = defaults_trial(study)
    if found is None:
        return []
    trial, before = found
    episodes = study.user_attrs.get("budget", {}).get("episodes", 1)
    value = trial_score(trial, episodes)
    scores = sorted(finished_scores(study, episodes), reverse=True)
    again = f", run again after trial {before[-1]} was interrupted" if before else ""
    until = trial.user_attrs.get("episodes", episodes)
    span = f"; pruned at episode {until}, its success area up to there" if until < episodes else ""
    return [
        f"The shipped defaults: trial {trial.number}{again}; score {value:.4f} (success area "
        f"{trial.user_attrs.get('success_auc', float('nan')):.3f}, final success "
        f"{trial.user_attrs.get('final_success', float('nan')):.0%}{span}), "
        f"rank {scores.index(value) + 1} of the {len(scores)} finished trials.",
        "",
    ]


def _validation_lines(study, r: dict[str, Any]) -> list[str]:
    """The search's top trials and their scores on the validation seeds, when re-scored."""
    checked = r["validations"]
    if not checked:
        return []
    lines = [
        f"The search's top {VALIDATED} trials re-scored on validation seeds "
        f"{next(iter(checked.values()))['seeds']} (the chosen one is the best there):",
        "",
        "| trial | search score | validation score | its success area | its final success |",
        "|---|---|---|---|---|",
    ]
    for t in top_trials(study):
        v = checked.get(t.number)
        cells = (
            (f"{v['value']:.4f}", f"{v['success_auc']:.3f}", f"{v['final_success']:.0%}")
            if v
            else ("not yet", "-", "-")
        )
        lines.append(f"| {t.number} | {t.value:.4f} | " + " | ".join(cells) + " |")
    return lines + [""]
