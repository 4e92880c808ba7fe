"""Compact committed results (docs/results/README.md): per-episode metrics and figures.

Each finished run's ``metrics.csv`` (or an earlier ``metrics.csv.xz``) under the given folders
(a run folder holding ``summary.json``; a cut-short run keeps its plain file) becomes
``metrics.csv.xz``, which ``uavnav.experiments.stats.read_metrics`` reads in its place, so
``uavnav plot`` rebuilds the reports from it. The counts a report reads keep their exact text
(``episode``, ``steps``, ``success``, ``collision``, ``max_progress``, ``env_steps``);
``return`` is kept to 6 significant digits, ``wall_time`` to the millisecond, and the training
diagnostics no report reads (``min_signal``, ``alpha``, ``epsilon``, ``lr``, ``loss``,
``smoothed_loss``) to 4 significant digits. Each ``.png`` is re-encoded with 256 colours, as
``uavnav`` now writes its figures (``uavnav.experiments.plots.palette_png``). Compacting
compacted results changes nothing.

    python tools/compact_results.py docs/results
"""

from __future__ import annotations

import argparse
import csv
import io
import lzma
import sys
from pathlib import Path

from uavnav.experiments.plots import palette_png
from uavnav.files import atomic_write_bytes

EXACT = {"episode", "steps", "success", "collision", "max_progress", "env_steps"}
FORMAT = {"return": ".6g", "wall_time": ".3f"}  # every other column: 4 significant digits


def compact_value(column: str, text: str) -> str:
    """One cell as it is written compressed: exact, or rounded as ``FORMAT`` says."""
    if column in EXACT or text in ("", "nan"):
        return text
    return format(float(text), FORMAT.get(column, ".4g"))


def compact(path: Path) -> int:
    """Write ``path`` (a metrics.csv or metrics.csv.xz) compacted as metrics.csv.xz, removing
    a plain one; the bytes written."""
    if path.suffix == ".xz":
        text = lzma.decompress(path.read_bytes()).decode()
        target = path
    else:
        text = path.read_text()
        target = path.with_name(path.name + ".xz")
    rows = list(csv.reader(io.StringIO(text, newline="")))
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(rows[0])
    for row in rows[1:]:
        writer.writerow([compact_value(c, v) for c, v in zip(rows[0], row, strict=True)])
    data = lzma.compress(out.getvalue().encode(), preset=9)
    atomic_write_bytes(target, data)
    if path != target:
        path.unlink()
    return len(data)


def finished(run: Path) -> bool:
    """Whether ``run`` is a finished run's folder (``summary.json`` is written at its end)."""
    return (run / "summary.json").is_file()


def compact_figure(path: Path) -> int:
    """Re-encode ``path`` (a PNG) with 256 colours, in place; the bytes it holds after."""
    data = path.read_bytes()
    packed = palette_png(data)
    if packed != data:
        atomic_write_bytes(path, packed)
    return len(packed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="results folders to compact")
    args = parser.parse_args(argv)

    def under(*names: str) -> list[Path]:
        return sorted(p for folder in args.folders for n in names for p in folder.rglob(n))

    metrics = [p for p in under("metrics.csv", "metrics.csv.xz") if finished(p.parent)]
    figures = under("*.png")
    if not metrics and not figures:
        folders = ", ".join(map(str, args.folders))
        print(f"no metrics.csv, metrics.csv.xz or .png under {folders}", file=sys.stderr)
        return 2
    packed = sum(compact(p) for p in metrics)
    drawn = sum(compact_figure(p) for p in figures)
    print(
        f"{len(metrics)} metrics files: {packed / 1e6:.1f} MB; "
        f"{len(figures)} figures: {drawn / 1e6:.1f} MB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
