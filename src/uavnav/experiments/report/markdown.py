"""The sections of report.md, each rendered as lines of Markdown from the report's content."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from uavnav.experiments.compare import COMPARED, fmt, ranked
from uavnav.experiments.report.architecture import Layer
from uavnav.experiments.report.claims import Verdict
from uavnav.experiments.report.comparisons import SIGNIFICANCE, p_text
from uavnav.experiments.report.figures import FIGURES, GENERALISATION_FIGURE, PROFILE_FIGURE
from uavnav.experiments.report.load import (
    IMPROVED,
    Reproduction,
    Run,
    _seed_differences,
    label,
)
from uavnav.experiments.report.metrics import (
    COLLAPSED_BELOW,
    NEAR_LIMIT_MARGIN,
    SOLVED_AT,
    TOLERANCE,
    AgentStats,
    OracleReference,
    _bound_text,
    _duration,
    _fmt,
    _value,
)

#: the columns shared by the per-agent and the per-seed results tables: (heading, field, its
#: digits or "%"); the field None is the episodes to the bound
RESULTS = (
    ("final return", "final_return", 2),
    ("final steps", "final_steps", 1),
    ("episodes to bound", None, 0),
    ("best moving average", "best_average", 1),
    ("success", "final_success", "%"),
    ("collision", "final_collision", "%"),
    ("return variance", "return_variance", 1),
    ("near limit", "near_limit", "%"),
    ("held-out success", "heldout_success", "%"),
    ("held-out steps", "heldout_steps", 1),
    ("held-out optimality gap", "heldout_gap", 2),
)
RESULT_COLUMNS = tuple(heading for heading, _, _ in RESULTS)


def _result_cells(x, bound: str, cell) -> list[str]:
    """The RESULT_COLUMNS cells of an agent's stats (``cell``: :func:`_fmt` of its intervals)
    or of one run's (:func:`_value` of its numbers); ``bound``: the episodes to the bound."""
    cells = []
    for _, name, digits in RESULTS:
        if name is None:
            cells.append(bound)
        elif digits == "%":
            cells.append(cell(getattr(x, name), percent=True))
        else:
            cells.append(cell(getattr(x, name), digits))
    return cells


@dataclass
class _Context:
    rep: Reproduction
    agents: dict[str, AgentStats]
    oracle: OracleReference | None
    bound: float
    max_steps: int
    verdicts: list[Verdict]
    layers: list[Layer] | None
    """Fig. 2's rows; None when no group trained one of our networks."""
    total_params: int
    arch_source: str
    notes: list[str] = field(default_factory=list)
    comparisons: list[Any] = field(default_factory=list)
    """:class:`uavnav.experiments.compare.GroupComparison` per group (ablations, sweeps)."""
    generalisation: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Group -> per obstacle count, the seeds' generalisation numbers (see _generalisation)."""
    solve: list[Any] = field(default_factory=list)
    """:class:`uavnav.experiments.report.comparisons.SolveComparison` per compared agent."""
    solve_reference: str | None = None
    """The agent the others are compared with on the time to solve."""
    provenance: dict[str, str] = field(default_factory=dict)
    """``command`` that wrote this report and the ``commit`` of the code that ran it."""


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _summary_comparison(ctx: _Context) -> list[str]:
    """The line under the title: each variant's verdict, or the best point of a sweep."""
    judged = [c for c in ctx.comparisons if c.verdict is not None]
    if judged:
        return [
            "Against the reference `"
            + str(ctx.rep.reference)
            + "`: "
            + "; ".join(f"`{c.group}` {c.verdict}" for c in judged)
            + ".",
            "",
        ]
    best = [c for c in ranked(ctx.comparisons) if c.n]
    if best:
        return [f"Best by held-out success, then final return: `{best[0].group}`.", ""]
    return ["No finished runs yet.", ""]


def _section_comparison(ctx: _Context) -> list[str]:
    rep = ctx.rep
    comparisons = ctx.comparisons
    has_reference = any(c.verdict is not None for c in comparisons) or (
        rep.reference is not None and rep.reference in rep.agents
    )
    heading = "## Ablation" if rep.kind == "ablation" else "## Comparison"
    lines = [heading, ""]
    lines += [
        "Per group: mean over its finished seeds [95% percentile-bootstrap CI, seeds "
        "resampled, seeded]; episodes to the bound as in the results table (fewer is better; "
        "a seed that never gets there counts as episodes + 1, so such a mean is a lower "
        "bound); final return and held-out success: more is better.",
        "",
    ]
    if not has_reference:
        lines += ["Ranked by held-out success, then final return (means):", ""]
        rows = []
        for i, c in enumerate(ranked(comparisons), 1):
            rows.append(
                [str(i), f"`{c.group}`", str(c.n)]
                + [fmt(c.metric(m.name).value, m) for m in COMPARED]
                + [f"{c.reached} of {c.n}"]
            )
        lines += _table(
            ["rank", "group", "seeds", *(m.label for m in COMPARED), "reached the bound"], rows
        )
        return lines + [""]
    n_diff = (len(comparisons) - 1) * len(COMPARED)
    first = comparisons[0]
    lines += [
        f"Δ: the group minus the reference `{rep.reference}`, with the {first.level:.2%} bootstrap "
        f"CI of the difference (each group's seeds resampled independently, {first.reps} "
        f"resamples, seeded): the {n_diff} differences covered together with "
        f"{first.confidence:.0%} "
        "(Bonferroni). "
        "An effect is called only when that CI excludes 0; the conclusion follows the rules of "
        "`uavnav.experiments.compare`.",
        "",
    ]
    header = ["group", "removes", "seeds"]
    for m in COMPARED:
        header += [m.label, "Δ"]
    header.append("conclusion")
    rows = []
    for c in comparisons:
        info = rep.groups.get(c.group, {})
        row = [
            f"`{c.group}`",
            info.get("removes") or ("reference" if c.group == rep.reference else ""),
            str(c.n),
        ]
        for mc in c.metrics:
            value = fmt(mc.value, mc.metric)
            if mc.metric.name == "episodes_to_bound":
                value += f" ({c.reached} of {c.n} reached)"
            row += [value, fmt(mc.difference, mc.metric, signed=True) if mc.difference else ""]
        row.append(
            f"**{c.verdict}**" if c.verdict else ("reference" if c.group == rep.reference else "")
        )
        rows.append(row)
    lines += _table(header, rows)
    lines.append("")
    judged = [c for c in comparisons if c.conclusion]
    if judged:
        lines += ["Conclusions:", ""]
        lines += [f"- `{c.group}`: {c.conclusion}" for c in judged]
        lines.append("")
    return lines


def _section_generalisation(ctx: _Context) -> list[str]:
    if not ctx.generalisation:
        return []
    lines = [
        "## Generalisation to more obstacles",
        "",
        f"![Fig. 6: generalisation](figures/{GENERALISATION_FIGURE})",
        "",
        "Fig. 6 and the table: the finished runs' `generalisation.json` (written by "
        "`uavnav evaluate RUN --n-random ...`): greedy success on held-out maps with each "
        "number of random obstacles (only reachability of the goal required), mean over "
        "seeds [95% bootstrap CI]; gap to the oracle = agent steps minus the oracle's steps on "
        "the same map, over the maps both solve; oracle success = share of maps the oracle's "
        "optimal policy solves within the step limit.",
        "",
    ]
    rows = []
    for group, per_count in ctx.generalisation.items():
        for r in per_count:
            trained = r["trained_n_random"]
            rows.append(
                [
                    label(group),
                    f"{r['n_random']}" + (" (trained)" if r["n_random"] == trained else ""),
                    str(r["seeds"]),
                    str(r["maps"]),
                    _fmt(r["success"], percent=True),
                    _fmt(r["gap_to_oracle"], 2),
                    _value(r["oracle_success"], percent=True),
                    _value(r["collision"], percent=True),
                ]
            )
    lines += _table(
        [
            "group",
            "random obstacles",
            "seeds",
            "maps",
            "success",
            "gap to oracle (steps)",
            "oracle success",
            "collisions",
        ],
        rows,
    )
    return lines + [""]


def _section_network(ctx: _Context) -> list[str]:
    """Fig. 2 and its layer table."""
    lines = [
        f"![Fig. 2: network](figures/{FIGURES['architecture']})",
        "",
        f"Fig. 2: the {ctx.arch_source}, {ctx.total_params:,} learnable parameters "
        "(B: batch size):",
        "",
    ]
    lines += _table(
        ["layer", "type", "output shape", "parameters", "note"],
        [
            [
                ("&nbsp;" * 4 * layer.depth) + f"`{layer.name}`",
                layer.kind,
                layer.shape,
                f"{layer.params:,}" if layer.params is not None else "",
                layer.note,
            ]
            for layer in ctx.layers
        ]
        + [["**total**", "", "", f"**{ctx.total_params:,}**", "learnable parameters"]],
    )
    lines.append("")
    return lines


def _section_figures(ctx: _Context) -> list[str]:
    o = ctx.oracle
    lines = ["## Figures", ""]
    lines += [
        f"![Fig. 1: map and signal field](figures/{FIGURES['map']})",
        "",
        "Fig. 1: the first held-out map: signal field, fixed and random obstacles, start, "
        "goal, base station and the oracle's optimal path.",
        "",
    ]
    if ctx.layers is not None:
        lines += _section_network(ctx)
    ref = (
        f"the oracle's mean optimal return on the {o.maps} held-out maps ({o.optimal_return:.2f})"
        if o
        else "no oracle reference"
    )
    lines += [
        f"![Fig. 3: reward per episode](figures/{FIGURES['reward']})",
        "",
        f"Fig. 3: reward per episode, moving average (full windows), mean over seeds with "
        f"a 95% bootstrap band; dashed: {ref}.",
        "",
    ]
    ref = (
        f"the shortest path ({o.shortest_path:g} steps); dash-dotted: the step limit "
        f"({o.max_steps})"
        if o
        else "no oracle reference"
    )
    lines += [
        f"![Fig. 4: steps per episode](figures/{FIGURES['steps']})",
        "",
        f"Fig. 4: steps per episode, as Fig. 3; dashed: {ref}. These are the recorded "
        f"steps: a crash ends an episode early, so a curve below the shortest path means "
        f"crashes, not shorter paths (episodes to the bound count every episode that "
        f"misses the goal as {ctx.max_steps} steps).",
        "",
    ]
    lines += [
        f"![Fig. 5: held-out success](figures/{FIGURES['heldout']})",
        "",
        "Fig. 5: greedy success rate on the held-out maps at each periodic evaluation "
        "(`evaluations.csv`).",
        "",
    ]
    return lines


def _section_time_to_solve(ctx: _Context) -> list[str]:
    """Per agent: seeds solved, failed and collapsed; episodes to solve as mean and IQM; env
    steps and wall seconds; then the comparisons with the reference agent."""
    done = {a: s for a, s in ctx.agents.items() if s.n}
    if not done:
        return []
    lines = [
        "### Time to solve",
        "",
        f"Until the first held-out greedy evaluation at >= {SOLVED_AT:.0%} success: its episode, "
        "the env steps and the run's own wall time then (one torch thread; a seed trained "
        "stacked with others is charged its share of their process's time). A seed that never "
        "got there (failed) counts with its whole run (episodes + 1, all its env steps and "
        "seconds): a censored value, so a mean or IQM that includes one is a lower bound. "
        f"Collapsed: solved, then a later evaluation below {COLLAPSED_BELOW:.0%}. Mean and IQM "
        "over seeds [95% percentile-bootstrap CI over seeds].",
        "",
    ]
    rows = []
    for agent, s in done.items():
        collapsed = "n/a" if s.collapsed is None else f"{s.collapsed} of {s.solved}"
        numbers = (
            [
                _fmt(s.solve_mean, 0),
                _fmt(s.solve_episodes, 0),
                _fmt(s.solve_env_steps, 0),
                _fmt(s.solve_wall, 0),
            ]
            if s.solved
            else ["never"] * 4
        )
        rows.append(
            [label(agent), f"{s.solved} of {s.n}", f"{s.n - s.solved}", collapsed, *numbers]
        )
    lines += _table(
        [
            "group" if ctx.rep.variants else "agent",
            "solved",
            "failed",
            "collapsed",
            "episodes (mean)",
            "episodes (IQM)",
            "env steps (IQM)",
            "wall s (IQM)",
        ],
        rows,
    )
    lines += [
        "",
        f"![Fig. 7: performance profiles](figures/{PROFILE_FIGURE})",
        "",
        "Fig. 7: performance profiles over seeds: the share of each agent's seeds that have "
        "solved by each episode, with a 95% percentile-bootstrap band over seeds (rliable); a "
        "failed seed never counts.",
        "",
    ]
    return lines + _section_solve_comparisons(ctx)


def _section_solve_comparisons(ctx: _Context) -> list[str]:
    if not ctx.solve:
        return []
    ref = label(ctx.solve_reference)
    lines = [
        f"### Time to solve against {ref}",
        "",
        f"Each agent against {ref}. Ratios: {ref}'s episodes to solve over the agent's (above 1: "
        "the agent solves sooner), of means and of IQMs, [95% percentile-bootstrap CI, the seeds "
        "of each side resampled independently]; failed seeds count at episodes + 1, so with "
        "failed seeds a ratio is a bound. P(sooner): the probability that a seed of the agent "
        f"solves sooner than one of {ref} (rliable's probability of improvement; a pair of "
        "unknown order, such as two failed seeds, counts 1/2) [95% CI]. Rank test: Gehan's "
        "generalised Wilcoxon (Mann-Whitney for censored times: a failed seed ties with every "
        "seed at or past its censoring point), two-sided, by permutation. Fisher: Fisher's "
        "exact test on failed seeds, two-sided. Holm: each p-value adjusted by Holm's method "
        "across the comparisons of this table (the rank tests as one family, the Fisher tests "
        f"as another). An agent is called sooner or later only when the adjusted rank test is "
        f"below {SIGNIFICANCE:g} and the ratio-of-means CI lies wholly on that side of 1; "
        "failing more or less often only when the adjusted Fisher test is below "
        f"{SIGNIFICANCE:g}.",
        "",
    ]
    rows = []
    for c in ctx.solve:
        rank = c.rank
        rows.append(
            [
                label(c.agent),
                _fmt(c.mean_ratio, 2),
                _fmt(c.iqm_ratio, 2),
                _fmt(c.sooner, 2),
                p_text(rank.pvalue if rank else None),
                p_text(c.rank_adjusted),
                f"{c.failed} of {c.n} vs {c.failed_reference} of {c.n_reference}",
                p_text(c.fisher),
                p_text(c.fisher_adjusted),
            ]
        )
    lines += _table(
        [
            "agent",
            "ratio of means",
            "ratio of IQMs",
            "P(sooner)",
            "rank p",
            "rank p (Holm)",
            "failed",
            "Fisher p",
            "Fisher p (Holm)",
        ],
        rows,
    )
    lines += [""] + [f"- {c.sentence}." for c in ctx.solve] + [""]
    return lines


def _section_results(ctx: _Context) -> list[str]:
    o = ctx.oracle
    runs = [r for s in ctx.agents.values() for r in s.runs]
    lines = ["## Results", ""]
    if o:
        lines += [
            f"Oracle on the {o.maps} held-out maps ({o.source}): shortest path "
            f"{o.shortest_path:g} steps; the return-optimal policy takes "
            f"{o.optimal_steps:.2f} steps for a return of {o.optimal_return:.2f} (means).",
            "",
        ]
    if runs:
        finals = sorted({r.final_window for r in runs})
        windows = sorted({r.curve_window for r in runs})
        lines += [
            f"Per seed: final values over the last {'/'.join(map(str, finals))} episodes; "
            f"episodes to the bound = first episode at which the "
            f"{'/'.join(map(str, windows))}-episode moving average of steps is at most "
            f"{ctx.bound:g} + {TOLERANCE:g} (full windows only; an episode that misses the "
            f"goal counts as {ctx.max_steps} steps); best moving average = the lowest such "
            f"moving average (how close a run came); near the limit = share of all "
            f"episodes with at least {ctx.max_steps - NEAR_LIMIT_MARGIN} steps; held-out = the "
            f"final greedy evaluation of `summary.json`. Across seeds: interquartile mean "
            f"[95% percentile-bootstrap CI over seeds] (rliable).",
            "",
        ]
    rows = []
    for agent, s in ctx.agents.items():
        if s.n == 0:
            rows.append([label(agent), "0"] + ["n/a"] * 11)
            continue
        rows.append([label(agent), str(s.n), *_result_cells(s, _bound_text(s), _fmt)])
    lines += _table(
        ["group" if ctx.rep.variants else "agent", "seeds", *RESULT_COLUMNS],
        rows,
    )
    lines.append("")
    lines += _section_time_to_solve(ctx)
    for agent, s in ctx.agents.items():
        if not s.runs:
            continue
        lines += [f"### {label(agent)}: per seed", ""]
        lines += _table(
            ["seed", "episodes", *RESULT_COLUMNS, "wall time (s)"],
            [
                [
                    str(r.seed),
                    str(r.episodes),
                    *_result_cells(
                        r, "never" if r.bound_episode is None else str(r.bound_episode), _value
                    ),
                    _value(r.wall_time, 0),
                ]
                for r in s.runs
            ],
        )
        lines.append("")
    if ctx.notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in ctx.notes] + [""]
    return lines


def _section_claims(ctx: _Context) -> list[str]:
    lines = [
        "## Claims",
        "",
        "The paper's four claims, each checked against the runs with the rules in "
        'docs/reproducing.md, "How a report decides": a claim is *reproduced* when every '
        "comparison it makes holds (episodes to the bound: Gehan's censored rank test, "
        "Holm-adjusted, p < 0.05; other numbers: disjoint 95% CIs), *not reproduced* when the "
        "data contradict it, *inconclusive* otherwise (not significant, CIs overlap, fewer "
        "than 2 seeds of an agent it names, or an agent not run).",
        "",
    ]
    lines += _table(
        ["#", "claim", "verdict"],
        [[str(v.number), v.claim, f"**{v.label}**"] for v in ctx.verdicts],
    )
    lines.append("")
    for v in ctx.verdicts:
        lines += [
            f"### Claim {v.number}: {v.claim}",
            "",
            f"- Verdict: **{v.label}**",
            f"- Measured: {v.evidence or 'no finished runs of the agents it needs'}",
            f"- Why: {v.reason}",
            "",
        ]
        if v.number == 1:
            never = [label(a) for a, s in ctx.agents.items() if s.n and s.reached == 0]
            if never:
                lines += [f"- Never reach the bound in any seed: {', '.join(never)}.", ""]
            order = [c.sentence for c in ctx.solve] if ctx.solve_reference == IMPROVED else []
            if order:
                lines += [
                    "- The same question on the time to solve (episodes to the first greedy "
                    f'held-out evaluation at >= {SOLVED_AT:.0%} success, "Time to solve"; not '
                    "the paper's measure, which reads the training episodes and so counts an "
                    "epsilon-greedy agent's exploration against it): " + "; ".join(order) + ".",
                    "",
                ]
    return lines


def _section_unfinished(ctx: _Context) -> list[str]:
    rep = ctx.rep
    pending = [r for r in rep.runs if not r.finished]
    if not pending:
        return []
    episodes = rep.meta.get("episodes")
    lines = [
        "## Unfinished runs",
        "",
        "Left out of every statistic and figure above (no `summary.json`):",
        "",
    ]
    lines += _table(
        ["group" if rep.variants else "agent", "seed", "state", "episodes recorded"],
        [
            [
                label(r.agent),
                str(r.seed),
                "not started" if r.state == "missing" else r.state,
                f"{r.episodes_done}" + (f" of {episodes}" if episodes is not None else ""),
            ]
            for r in pending
        ],
    )
    return lines + [""]


def _section_reproduce(ctx: _Context, configs: Mapping[str, tuple[Any, Run]]) -> list[str]:
    meta = ctx.rep.meta
    lines = ["## How this was produced", ""]
    command = meta.get("command") or "(not recorded)"
    made = meta.get("git_commit") or "not recorded"
    lines += [f"Runs made by (git commit: {made}):", "", "```sh", command, "```", ""]
    prov = ctx.provenance
    if prov:
        lines += [
            f"This report written by (git commit: {prov.get('commit', 'unknown')}):",
            "",
            "```sh",
            prov.get("command", "(not recorded)"),
            "```",
            "",
        ]
    lines += [
        f"- Preset: `{meta.get('preset', 'unknown')}`; "
        f"{'groups' if ctx.rep.variants else 'agents'}: "
        f"{', '.join(ctx.rep.agents) or 'none'}; seeds: "
        f"{', '.join(map(str, ctx.rep.seeds)) or 'none'}; episodes: "
        f"{meta.get('episodes', 'unknown')}",
    ]
    if meta.get("overrides"):
        lines.append("- Overrides: " + ", ".join(f"`{o}`" for o in meta["overrides"]))
    if ctx.rep.variants:
        lines.append(
            f"- Kind: {ctx.rep.kind}; reference group: "
            + (f"`{ctx.rep.reference}`" if ctx.rep.reference else "none")
            + f"; backend: {meta.get('backend', 'local')}"
        )
    run_time = sum(
        r.wall_time for s in ctx.agents.values() for r in s.runs if math.isfinite(r.wall_time)
    )
    lines += [
        f"- Started: {meta.get('started') or 'unknown'}; finished: "
        f"{meta.get('finished') or 'not finished'}",
        f"- Wall time: {_duration(meta.get('wall_time_s'))}; training time summed over the "
        f"finished runs' `summary.json`: {_duration(run_time)}",
        "",
    ]
    machine = meta.get("machine") or {}
    if machine:
        lines += ["Machine:", ""]
        lines += _table(["field", "value"], [[k, str(v)] for k, v in machine.items()])
        lines.append("")
    versions = meta.get("versions") or {}
    if versions:
        lines += ["Package versions:", ""]
        lines += _table(["package", "version"], [[k, str(v)] for k, v in versions.items()])
        lines.append("")
    if ctx.rep.variants:
        lines += ["Groups (each one's own settings are applied after every other):", ""]
        lines += _table(
            ["group", "agent", "settings", "removes"],
            [
                [
                    f"`{g}`",
                    str(info.get("agent") or "unknown"),
                    ", ".join(f"`{x}`" for x in info.get("set") or []) or "none",
                    info.get("removes") or "",
                ]
                for g, info in ctx.rep.groups.items()
            ],
        )
        lines.append("")
    lines += [
        "### Resolved configs",
        "",
        f"One per {'group' if ctx.rep.variants else 'agent'}: the `config.toml` of its first "
        "seed, and how its other seeds' configs differ from it.",
        "",
    ]
    for agent in ctx.rep.agents:
        if agent not in configs:
            lines += [f"#### {label(agent)}", "", "No config.toml recorded.", ""]
            continue
        _, run = configs[agent]
        rel = run.path.relative_to(ctx.rep.folder)
        differ = _seed_differences(ctx.rep, agent)
        lines += [
            f"#### {label(agent)} (`{rel}/config.toml`)",
            "",
            "Other seeds differ in: " + (", ".join(f"`{k}`" for k in differ) or "nothing") + ".",
            "",
            "```toml",
            (run.path / "config.toml").read_text().rstrip(),
            "```",
            "",
        ]
    return lines
