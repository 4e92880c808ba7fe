"""Compress the per-episode metrics of committed run folders (docs/results/README.md).

Each ``metrics.csv`` under the given folders becomes ``metrics.csv.xz``, which
``uavnav.experiments.stats.read_metrics`` reads in its place, so ``uavnav plot`` rebuilds the
reports from it. The columns a report reads keep their exact text (``episode``, ``return``,
``steps``, ``success``, ``collision``, ``max_progress``, ``env_steps``); ``wall_time`` is kept
to the microsecond; the training diagnostics no report reads (``min_signal``, ``alpha``,
``epsilon``, ``lr``, ``loss``, ``smoothed_loss``) to 4 significant digits.

    python tools/compact_metrics.py docs/results/tuned
"""

from __future__ import annotations

import argparse
import csv
import io
import lzma
import os
import sys
from pathlib import Path

EXACT = {"episode", "return", "steps", "success", "collision", "max_progress", "env_steps"}


def compact_value(column: str, text: str) -> str:
    """One cell as it is written compressed: exact, to the microsecond, or 4 digits."""
    if column in EXACT or text in ("", "nan"):
        return text
    if column == "wall_time":
        return f"{float(text):.6f}"
    return f"{float(text):.4g}"


def compact(path: Path) -> int:
    """Write ``path`` (a metrics.csv) as ``path.xz`` and remove it; the bytes written."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(rows[0])
    for row in rows[1:]:
        writer.writerow([compact_value(c, v) for c, v in zip(rows[0], row, strict=True)])
    data = lzma.compress(out.getvalue().encode(), preset=9)
    target = path.with_name(path.name + ".xz")
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, target)
    path.unlink()
    return len(data)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="results folders to compact")
    args = parser.parse_args(argv)
    files = sorted(p for folder in args.folders for p in folder.rglob("metrics.csv"))
    if not files:
        print("no metrics.csv under " + ", ".join(map(str, args.folders)), file=sys.stderr)
        return 2
    total = sum(compact(p) for p in files)
    print(f"{len(files)} metrics.csv compressed to {total / 1e6:.1f} MB of metrics.csv.xz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
