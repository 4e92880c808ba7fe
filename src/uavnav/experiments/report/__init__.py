"""The report of a reproduction (README.md, "Reproducing the paper"): figures, results tables
and the paper's claims checked against the recorded runs.

:func:`write_report` reads only a reproduction folder, as ``uavnav reproduce`` writes it::

    DIR/reproduce.json          command, preset, agents, seeds, episodes, times, versions, machine
    DIR/runs/AGENT/seed-S/      run folders of ``uavnav train`` (config.toml, metrics.csv,
                                evaluations.csv, summary.json once finished)

and writes ``DIR/report.md`` and PNG figures under ``DIR/figures/``: Fig. 1 the first held-out
map with its signal field and the oracle's path, Fig. 2 the Improved Noisy DQN network as a
layer table, Fig. 3 and 4 reward and steps per episode, Fig. 5 the held-out greedy success
rate over training, Fig. 7 performance profiles of the time to solve. Every number in them is
computed from those files; the oracle's optimum (the reference lines) is recomputed from a
run's ``config.toml``. A run folder without ``summary.json`` is unfinished: the report lists it
and leaves it out of every statistic and figure. Writing it twice from the same folder gives the
same bytes of ``report.md``.

Numbers of one run (seed)
-------------------------
- Moving-average window ``w``: 100 episodes, or ``episodes // 5`` for runs shorter than 500
  episodes (:func:`~uavnav.experiments.stats.curve_window`).
- Final window: the last 500 episodes, or the last third for runs shorter than 1500 episodes
  (:func:`~uavnav.experiments.stats.final_window`). Final return, steps, success rate,
  collision rate and the variance of the return (sample variance, ``ddof=1``) are taken
  over it.
- Episodes to the bound: the first episode at which the ``w``-episode moving average of steps
  is at most ``bound + 0.5``, counting full windows only; ``bound`` is the mean BFS shortest
  path on the held-out maps (28 on the paper's map). In this average an episode that misses
  the goal counts as ``T_max`` steps (:func:`~uavnav.experiments.stats.steps_to_goal`): a crash
  ends an episode early, and an agent that crashes within a few steps would otherwise "reach"
  the bound in its first window. A run that never gets there counts as ``episodes + 1`` in the
  aggregate (a censored value: an aggregate that includes one is a lower bound), and the
  report says how many seeds got there.
- Near the step limit: the share of all episodes with ``steps >= T_max - 2`` (38 of 40).
- Held-out: ``final_evaluation`` of ``summary.json`` (success rate, mean steps, optimality
  gap over the successful maps).
- Time to solve: the episode, env steps and wall seconds of the first held-out evaluation at
  >= 95% success (``evaluations.csv``, and ``metrics.csv``'s wall time then); a run that never
  gets there counts with its whole run, censored like the bound.

Aggregates over seeds: the interquartile mean (IQM) with a 95% percentile-bootstrap CI over
seeds (rliable's ``get_interval_estimates``, 2000 resamples, seeded; rliable calls it stratified,
but each metric is one task, so it resamples the seeds of that metric alone). Fig. 3 and 4 show
the mean over seeds of each seed's moving average (full windows only) with a 95%
percentile-bootstrap band of that mean over seeds. The time to solve is also shown as a mean,
with the failed (never solving) and collapsed seeds counted, as performance profiles (Fig. 7),
and compared with Improved's (or a variant report's reference group's) by ratio intervals,
probability of improvement, Gehan's censored rank test and Fisher's test on failures, Holm-
adjusted (:mod:`~uavnav.experiments.report.comparisons`).

Verdict rules
-------------
Every claim is *inconclusive (fewer than 2 seeds)* while an agent it names has a single finished
seed: one seed says nothing about the spread. Episodes to the bound are censored: a seed that
never gets there counts as ``episodes + 1``, a time known only to lie past that, and two agents
are compared on them by Gehan's generalised Wilcoxon test (two-sided, by permutation; a censored
seed ties with every seed at or past its censoring point and with every censored seed),
Holm-adjusted over a claim's comparisons: decided when the adjusted p is below 0.05, else
*unsure (not significant)*. Other numbers are compared by their CIs: decided only when disjoint,
else *unsure (CIs overlap)*. Each claim is a set of checks; each check holds, is contradicted,
is unsure, or lacks an agent (no finished run). The verdict is, in this order: "inconclusive
(fewer than 2 seeds)"; "not reproduced" if any check is contradicted; "inconclusive (agent not
run)" if an agent the claim names has no finished run; "inconclusive (...)" if any check is
unsure; else "reproduced".

1. *Improved reaches the bound fastest.* Contradicted if Improved reaches the bound in no
   seed. Otherwise one rank test against each of DQN, Double DQN and NoisyNet: holds if
   Improved is significantly sooner, contradicted if significantly later.
2. *Improved ends with the highest reward and the smallest variance.* Two checks against each
   of the three others: final return (holds if Improved's CI lies wholly above the other's,
   contradicted if wholly below) and variance of the return over the final window (holds if
   wholly below, contradicted if wholly above).
3. *NoisyNet reaches a similar level later.* (a) Contradicted if NoisyNet reaches the bound in
   no seed. (b) Similar level, judged alike in both directions: the range of IQM final-return
   differences the two CIs allow lies wholly within +-10% (``SIMILAR_RETURN``) of the oracle's
   mean optimal return on the held-out maps: holds; wholly outside it: contradicted; else
   unsure. (c) Later: holds if NoisyNet's episodes to the bound are significantly later than
   Improved's (rank test), contradicted if significantly sooner.
4. *DQN and Double DQN spend most episodes near 40 steps.* One check each: holds if the CI of
   its share of episodes with ``steps >= T_max - 2`` lies wholly above 50%, contradicted if
   the CI's upper end is at most 50%, else unsure.

Ablations and sweeps
--------------------
When reproduce.json's ``kind`` is ``ablation`` or ``sweep``, the run groups are variants
(``groups`` in reproduce.json: each one's agent, settings and what it removes), and the
claims section gives way to a comparison (:mod:`uavnav.experiments.compare`): each group's
episodes to the bound, final return and held-out success as means over seeds with 95%
bootstrap CIs, each one's difference from the reference group with the bootstrap CI of the
difference, and a conclusion per component computed from those; a sweep without a reference
is ranked by held-out success, then final return. Fig. 2 shows the reference group's network
when it is an Improved Noisy DQN.

Any finished run with a ``generalisation.json`` (``uavnav evaluate RUN --n-random ...``,
:mod:`uavnav.experiments.generalisation`) adds a generalisation section: success and gap to
the oracle per obstacle count, averaged over each group's seeds, and Fig. 6.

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
