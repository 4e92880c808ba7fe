"""docs/results/equivalence/README.md: does the autograd-only learner learn as the old one did?

Reads the runs of ``bash tools/equivalence.sh`` (tuned DQN, tuned Improved Noisy DQN and the
shipped Improved Noisy DQN on fresh seeds 200-204) and the committed runs of the same configs
made by the old learner (docs/results/tuned/runs: seeds 100-109; the shipped agent:
docs/results/tuned/defaults/runs, seeds 100-102), and compares them on the tuned preset's
measures: the time to solve (the first held-out greedy evaluation at >= 95% success, an unsolved
seed censored at episodes + 1) and the final held-out success, each as IQM [95% percentile-
bootstrap CI over seeds], with Gehan's censored rank test on the time to solve and the
Mann-Whitney test (SciPy) on the final success, both two-sided.

    .venv/bin/python tools/equivalence_report.py
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy import stats as sps

from uavnav.api.policies import seed_runs
from uavnav.experiments import stats
from uavnav.experiments.report.metrics import SOLVED_AT
from uavnav.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
#: name -> (label, new runs, old runs)
AGENTS = {
    "tuned_dqn": ("tuned DQN", "equivalence/runs/tuned_dqn", "tuned/runs/dqn"),
    "tuned_improved": (
        "tuned Improved Noisy DQN",
        "equivalence/runs/tuned_improved",
        "tuned/runs/improved_noisy_dqn",
    ),
    "shipped_improved": (
        "shipped Improved Noisy DQN",
        "equivalence/runs/shipped_improved",
        "tuned/defaults/runs/improved_noisy_dqn",
    ),
}


def finished_runs(folder: Path) -> list[Path]:
    """The finished seed-S runs of a folder, in seed order."""
    return [run for run in seed_runs(folder) if (run / "summary.json").is_file()]


def measures(run: Path) -> tuple[float, bool, float, float]:
    """(time to solve, censored, final held-out success, wall seconds) of one finished run."""
    ev = stats.read_evaluations(run)
    summary = stats.read_summary(run)
    episodes = int(summary["episodes"])
    hit = np.flatnonzero(ev["success_rate"] >= SOLVED_AT)
    solved = hit.size > 0
    time = float(ev["episode"][hit[0]]) if solved else float(episodes + 1)
    return time, not solved, float(ev["success_rate"][-1]), float(summary["wall_time"])


def interval_text(iv: stats.Interval | None, fmt: str) -> str:
    if iv is None:
        return "-"
    return f"{iv.point:{fmt}} [{iv.low:{fmt}}, {iv.high:{fmt}}]"


def side(runs: list[Path]) -> dict:
    m = np.array([measures(r) for r in runs], dtype=np.float64).reshape(-1, 4)
    return {
        "seeds": [int(r.name.split("-")[1]) for r in runs],
        "time": m[:, 0],
        "censored": m[:, 1] > 0,
        "final": m[:, 2],
        "wall": m[:, 3],
    }


def same_seed_lines() -> list[str]:
    """Seed 100 trained by the new learner (cut short) against the old learner's committed
    seed 100: the episodes that are identical step for step, and how close the losses are."""
    lines = []
    for name, (label, _, old_dir) in AGENTS.items():
        new_run = RESULTS / "equivalence" / "same-seed" / name
        old_run = RESULTS / old_dir / "seed-100"
        if not any(new_run.glob("metrics.csv*")) or not old_run.is_dir():
            continue
        old, new = stats.read_metrics(old_run), stats.read_metrics(new_run)
        n = len(new["episode"])
        same = (old["steps"][:n] == new["steps"]) & np.isclose(old["return"][:n], new["return"])
        until = int(np.argmin(same)) if not same.all() else n
        learning = np.flatnonzero(np.isfinite(old["loss"][:n]) & np.isfinite(new["loss"]))
        first = learning[learning < until][:10]
        rel = np.abs(old["loss"][first] - new["loss"][first]) / np.abs(old["loss"][first])
        lines.append(
            f"- {label}: episodes 1-{until} of the {n} trained are identical in steps and "
            f"return; the mean loss of its first {first.size} learning episodes agrees within "
            f"{rel.max():.1e} (relative; the committed files keep 4 significant digits)."
        )
    return lines


def git_commit() -> str:
    out = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    )
    return out.stdout.strip() or "unknown"


def report() -> str:
    rows, notes = [], []
    for label, new_dir, old_dir in AGENTS.values():
        new_runs, old_runs = finished_runs(RESULTS / new_dir), finished_runs(RESULTS / old_dir)
        if not new_runs or not old_runs:
            notes.append(f"- {label}: no finished runs yet in `{new_dir}`" if old_runs else "")
            continue
        new, old = side(new_runs), side(old_runs)
        gehan = stats.gehan_test(new["time"], new["censored"], old["time"], old["censored"])
        mw = sps.mannwhitneyu(new["final"], old["final"], alternative="two-sided")
        fisher = stats.fisher_failures(
            int(new["censored"].sum()), len(new_runs), int(old["censored"].sum()), len(old_runs)
        )
        for name, s in (("old", old), ("new", new)):
            solved = int((~s["censored"]).sum())
            rows.append(
                f"| {label} | {name} | {', '.join(map(str, s['seeds']))} | "
                f"{solved} of {len(s['seeds'])} | "
                f"{interval_text(stats.iqm_interval(s['time']), ',.0f')} | "
                f"{interval_text(stats.iqm_interval(100 * s['final']), '.0f')}% | "
                f"{np.median(s['wall']):.0f} | "
                + (
                    f"{gehan.pvalue:.3g} | {fisher:.3g} | {mw.pvalue:.3g} |"
                    if name == "new"
                    else "| | |"
                )
            )
    table = "\n".join(
        [
            "| agent | learner | seeds | solved | time to solve, episodes (IQM) | "
            "final held-out success (IQM) | wall s a seed (median) | Gehan p | Fisher p | "
            "Mann-Whitney p |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )
    return "\n".join(
        [
            "# The autograd-only learner against the old one",
            "",
            "Made by `bash tools/equivalence.sh` (the new learner: every gradient from "
            "`backward()`, `torch.optim.Adam`) and `.venv/bin/python tools/equivalence_report.py`"
            f" at git commit {git_commit()}. The old learner's runs are the committed ones "
            "(hand-written gradients, a private fused Adam): `docs/results/tuned/runs` (tuned "
            "configs, seeds 100-109) and `docs/results/tuned/defaults/runs` (the shipped Improved "
            "agent, seeds 100-102). Both sides train 5000 episodes and are judged the same way: "
            "a greedy evaluation every 250 episodes on the 50 held-out maps of seed 10000.",
            "",
            "Time to solve: the episode of the first evaluation at >= 95% success, an unsolved "
            "seed censored at 5,001. IQM [95% percentile-bootstrap CI over seeds]. Gehan p: "
            "Gehan's censored rank test (Mann-Whitney with unsolved seeds tied at the end) of the "
            "time to solve, new against old, two-sided, by permutation. Fisher p: Fisher's exact "
            "test of the unsolved seeds' share, two-sided. Mann-Whitney p: SciPy's "
            "two-sided test of the final held-out success. Wall time: one torch thread, each "
            "stacked seed charged its share of its process (the machines differ, and the old "
            "runs shared theirs with other jobs: not a speed comparison; bench/README.md has "
            "that).",
            "",
            table,
            "",
            *[n for n in notes if n],
            "",
            "## The same seed",
            "",
            "`bash tools/equivalence.sh same_seed`: seed 100 of each config trained by the new "
            "learner for 60 s (a 5000-episode run, cut), against the old learner's committed "
            "seed 100. The two learners compute the same updates to float rounding; once a "
            "rounding difference changes one greedy action the runs part, as two seeds do.",
            "",
            *same_seed_lines(),
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--out", default=str(RESULTS / "equivalence" / "README.md"), help="the page to write"
    )
    args = parser.parse_args(argv)
    text = report()
    atomic_write_text(Path(args.out), text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
