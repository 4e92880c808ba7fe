"""Per-run learning statistics, computed from a run folder's metrics.csv (SPEC 6)."""

from __future__ import annotations

import csv
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


def read_metrics(run: str | os.PathLike) -> dict[str, np.ndarray]:
    """metrics.csv as columns of floats."""
    with open(Path(run) / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {key: np.array([float(r[key]) for r in rows]) for key in rows[0]}


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    x = np.asarray(x, dtype=np.float64)
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.arange(1, len(x) + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


def episodes_to_bound(steps: np.ndarray, bound: float, window: int = 100,
                      tolerance: float = 0.5) -> int | None:
    """First episode (1-based) at which the ``window``-episode moving average of steps is at
    most ``bound + tolerance``, counting only full windows; None if never."""
    steps = np.asarray(steps, dtype=np.float64)
    if len(steps) < window:
        return None
    ma = moving_average(steps, window)[window - 1:]
    hit = np.nonzero(ma <= bound + tolerance)[0]
    return int(hit[0]) + window if hit.size else None


@dataclass(frozen=True)
class RunSummary:
    run: str
    episodes: int
    episodes_to_bound: int | None
    final_success: float
    final_steps: float
    final_return: float
    heldout_success: float | None
    heldout_gap: float | None


def summarize(run: str | os.PathLike, bound: float = 28, window: int = 100,
              last: int = 100) -> RunSummary:
    m = read_metrics(run)
    summary_path = Path(run) / "summary.json"
    held = json.loads(summary_path.read_text())["final_evaluation"] if summary_path.exists() else {}
    return RunSummary(
        run=str(run),
        episodes=len(m.get("episode", [])),
        episodes_to_bound=episodes_to_bound(m["steps"], bound, window) if m else None,
        final_success=float(np.mean(m["success"][-last:])) if m else float("nan"),
        final_steps=float(np.mean(m["steps"][-last:])) if m else float("nan"),
        final_return=float(np.mean(m["return"][-last:])) if m else float("nan"),
        heldout_success=held.get("success_rate"),
        heldout_gap=held.get("optimality_gap"),
    )


def as_row(s: RunSummary) -> dict:
    return asdict(s)
