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

from uavnav.experiments.report.architecture import (
    Layer,
    figure_architecture,
    layer_table,
)
from uavnav.experiments.report.build import (
    render_markdown,
    write_report,
)
from uavnav.experiments.report.claims import (
    INCONCLUSIVE,
    NOT_REPRODUCED,
    REPRODUCED,
    SIMILAR_RETURN,
    Check,
    Verdict,
    claim_bound_fastest,
    claim_highest_reward,
    claim_near_limit,
    claim_noisy_later,
    judge_claims,
    solve_order,
)
from uavnav.experiments.report.figures import (
    COLOURS,
    FIGURES,
    GENERALISATION_FIGURE,
    MARKER_CYCLE,
    MARKERS,
    figure_curves,
    figure_generalisation_groups,
    figure_heldout,
    figure_map,
    group_colours,
    group_markers,
)
from uavnav.experiments.report.load import (
    DOUBLE,
    DQN,
    IMPROVED,
    LABELS,
    NOISY,
    PAPER_AGENTS,
    Reproduction,
    Run,
    label,
    read_reproduction,
)
from uavnav.experiments.report.markdown import (
    RESULT_COLUMNS,
)
from uavnav.experiments.report.metrics import (
    BOOTSTRAP_REPS,
    CONFIDENCE,
    METRICS,
    NEAR_LIMIT_MARGIN,
    TOLERANCE,
    AgentStats,
    OracleReference,
    RunStats,
    agent_stats,
    oracle_reference,
    run_stats,
)

__all__ = [
    "AgentStats",
    "BOOTSTRAP_REPS",
    "COLOURS",
    "CONFIDENCE",
    "Check",
    "DOUBLE",
    "DQN",
    "FIGURES",
    "GENERALISATION_FIGURE",
    "IMPROVED",
    "INCONCLUSIVE",
    "LABELS",
    "Layer",
    "MARKERS",
    "MARKER_CYCLE",
    "METRICS",
    "NEAR_LIMIT_MARGIN",
    "NOISY",
    "NOT_REPRODUCED",
    "OracleReference",
    "PAPER_AGENTS",
    "REPRODUCED",
    "RESULT_COLUMNS",
    "Reproduction",
    "Run",
    "RunStats",
    "SIMILAR_RETURN",
    "TOLERANCE",
    "Verdict",
    "agent_stats",
    "claim_bound_fastest",
    "claim_highest_reward",
    "claim_near_limit",
    "claim_noisy_later",
    "figure_architecture",
    "figure_curves",
    "figure_generalisation_groups",
    "figure_heldout",
    "figure_map",
    "group_colours",
    "group_markers",
    "judge_claims",
    "label",
    "layer_table",
    "oracle_reference",
    "read_reproduction",
    "render_markdown",
    "run_stats",
    "solve_order",
    "write_report",
]
