"""An ablation's comparison recomputed from its committed numbers: ``results.json`` (each
finished run's numbers) and ``reproduce.json`` (the groups and the reference), by the rules of
``uavnav.experiments.compare`` at this commit, for folders whose run folders are not committed.

    .venv/bin/python tools/compare_results.py docs/results/ablation-ours
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from uavnav.experiments.compare import COMPARED, compare_groups, fmt
from uavnav.experiments.report.metrics import RunStats

FIELDS = {f.name for f in dataclasses.fields(RunStats)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a reproduction folder of kind ablation")
    args = parser.parse_args(argv)
    try:
        results = json.loads((args.folder / "results.json").read_text())
        plan = json.loads((args.folder / "reproduce.json").read_text())
    except (OSError, ValueError) as exc:
        print(f"compare_results: {args.folder}: {exc}", file=sys.stderr)
        return 2
    if plan.get("kind") != "ablation" or not plan.get("reference"):
        print(f"compare_results: {args.folder}: not an ablation with a reference", file=sys.stderr)
        return 2
    runs = {
        group: [RunStats(**{k: v for k, v in r.items() if k in FIELDS}) for r in g["runs"]]
        for group, g in results["groups"].items()
    }
    removes = {g: info.get("removes") for g, info in plan["groups"].items()}
    out = compare_groups(runs, plan["reference"], removes)
    print(
        f"{args.folder}: differences from `{plan['reference']}` at {out[0].level:.2%} each "
        f"({len(runs) - 1} variants x {len(COMPARED)} metrics together at "
        f"{out[0].confidence:.0%})"
    )
    for c in out[1:]:
        diffs = "; ".join(
            f"{m.metric.label} {fmt(m.difference, m.metric, signed=True)}" for m in c.metrics
        )
        print(f"- {c.group} ({c.n} seeds): {c.verdict}. {diffs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
