"""The report of a reproduction (README.md, "Reproducing the paper"): figures, results tables
and the paper's claims checked against the recorded runs.

:func:`write_report` reads only a reproduction folder (``reproduce.json`` and the run folders
under ``runs/``) and writes ``report.md`` and ``figures/``. What each number is, how seeds are
aggregated and the rules every verdict follows: docs/reproducing.md, "How a report decides".

Modules
-------
- :mod:`~uavnav.experiments.report.load`: reproduce.json and the run folders.
- :mod:`~uavnav.experiments.report.metrics`: the numbers of one run and aggregates over seeds.
- :mod:`~uavnav.experiments.report.claims`: the paper's claims and their verdicts.
- :mod:`~uavnav.experiments.report.comparisons`: agents compared on the time to solve.
- :mod:`~uavnav.experiments.report.figures`: Fig. 1 and 3 to 6.
- :mod:`~uavnav.experiments.report.architecture`: Fig. 2, the network's layer table.
- :mod:`~uavnav.experiments.report.markdown`: the sections of report.md.
- :mod:`~uavnav.experiments.report.build`: :func:`write_report`, which puts them together.
"""

from __future__ import annotations

from uavnav.experiments.report.build import write_report

__all__ = ["write_report"]
