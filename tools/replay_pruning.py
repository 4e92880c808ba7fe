"""Replay a committed tuning study's trials through candidate pruners and early stops.

    python tools/replay_pruning.py [docs/results/tuning/study.log] [--orders 50]

Every finished trial of each agent's study is fed again, in trial order, to a fresh Optuna
study with the candidate pruner: its score so far at each held-out evaluation, as it was
reported, and the pruner asked after each one but the last (as ``uavnav tune`` asks). A trial
the study pruned has no scores after its pruning; the replay stops there too, and it counts as
pruned (the completed trials, the ones the pruners compare with, are the same). For each agent
and candidate it prints:

- whether a trial of the final top 3 (the three best completed trials) is pruned, replayed in
  trial order and in ``--orders`` random orders (how often, over those);
- how many prunings were decided on a tie: the pruned trial's score within twice the return
  term's weight (0.02) of the percentile it was compared with, so that their success areas
  may be equal and the return term, or which trials came first, decided it;
- the episodes trained as a share of every trial run to the end.

Then the stop-once-solved rule: a trial stops once the held-out success (the mean over its
seeds) has been >= 95% at 3 evaluations in a row, and is scored as if it held its last value.
Each evaluation's success is recovered from the reported scores (the trapezoid's increments)
up to the return term, which moves it by at most 0.01: the rule is replayed at both ends of
that band, and the final top 3 (set and order) compared with the study's.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
from pathlib import Path

import numpy as np
import optuna
from optuna.trial import TrialState

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from uavnav.experiments.tune import (  # noqa: E402
    RETURN_WEIGHT,
    LatePruner,
    _optuna_pruner,
    open_storage,
    top_trials,
)

TIE = 2 * RETURN_WEIGHT


def candidates(episodes: int) -> dict[str, tuple]:
    """name -> (make the pruner, the percentile it compares with or None, its warm-up, its
    margin, whether it compares the trial's best score so far)."""
    return {
        "median from 1/5 (old default)": (
            lambda: optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=episodes // 5),
            50.0, episodes // 5, 0.0, True,
        ),
        "halving from 1/10, eta 3": (
            lambda: optuna.pruners.SuccessiveHalvingPruner(
                min_resource=max(1, episodes // 10), reduction_factor=3
            ),
            None, 0, 0.0, False,
        ),
        "median from 1/5, ties not worse": (
            lambda: _optuna_pruner(LatePruner(50.0, 5, episodes // 5, TIE)),
            50.0, episodes // 5, TIE, False,
        ),
        "p25 from 1/5, ties not worse": (
            lambda: _optuna_pruner(LatePruner(25.0, 8, episodes // 5, TIE)),
            25.0, episodes // 5, TIE, False,
        ),
        "median from 1/2, ties not worse": (
            lambda: _optuna_pruner(LatePruner(50.0, 8, episodes // 2, TIE)),
            50.0, episodes // 2, TIE, False,
        ),
        "p25 from 1/2, ties not worse (late)": (
            lambda: _optuna_pruner(LatePruner(25.0, 8, episodes // 2, TIE)),
            25.0, episodes // 2, TIE, False,
        ),
        "none": (lambda: optuna.pruners.NopPruner(), None, 0, 0.0, False),
    }  # fmt: skip


def replay(trials, episodes: int, spec) -> dict:
    make, percentile, warmup, margin, best_so_far = spec
    study = optuna.create_study(direction="maximize", pruner=make())
    pruned, ties, cost = {}, 0, 0
    for t in trials:
        live = study.ask()
        steps = sorted(t.intermediate_values)
        stop = None
        for step in steps:
            live.report(t.intermediate_values[step], step)
            if step < episodes and live.should_prune():
                stop = step
                break
        if stop is not None:
            pruned[t.number] = stop
            cost += stop
            if percentile is not None:
                done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                values = [
                    d.intermediate_values[stop] for d in done if stop in d.intermediate_values
                ]
                mine = [t.intermediate_values[s] for s in steps if s <= stop]
                value = max(mine) if best_so_far else mine[-1]
                ties += abs(value - float(np.percentile(values, percentile))) < TIE
            study.tell(live, state=TrialState.PRUNED)
        elif t.state == TrialState.PRUNED:  # kept longer than the study did: its cost unknown
            cost += episodes
            study.tell(live, state=TrialState.PRUNED)
        else:
            cost += episodes
            study.tell(live, t.value)
    return {"pruned": pruned, "ties": ties, "cost": cost / (len(trials) * episodes)}


def success_bounds(t, episodes: int, grain: float) -> list[tuple[int, float, float, float]]:
    """(episode, value, lowest, highest success) at each evaluation: ``value`` is the mean
    success plus the return term, recovered from the reported scores so far."""
    out, last_e, last_s, last_v = [], 0, 0.0, 0.0
    for e in sorted(t.intermediate_values):
        s = t.intermediate_values[e]
        v = 2 * (e * s - last_e * last_s) / (e - last_e) - last_v
        lo = math.ceil((v - RETURN_WEIGHT) / grain - 1e-9) * grain
        hi = math.floor((v + RETURN_WEIGHT) / grain + 1e-9) * grain
        out.append((e, v, lo, hi))
        last_e, last_s, last_v = e, s, v
    return out


def stop_when_solved(t, episodes: int, grain: float, end: int) -> tuple[float, int]:
    """(score, episodes trained) of trial ``t`` with the stop-once-solved rule, success taken
    at the band's ``end`` (2: lowest, 3: highest)."""
    run = 0
    for e, v, *band in success_bounds(t, episodes, grain):
        run = run + 1 if band[end - 2] >= 0.95 - 1e-9 else 0
        if run == 3 and e < episodes:
            return (e * t.intermediate_values[e] + (episodes - e) * v) / episodes, e
    return float(t.value), episodes


def _by(scored: dict[int, tuple[float, int]]):
    """The order of the final top 3 (as ``uavnav tune``'s), on the replayed scores."""
    return lambda t: (scored[t.number][0], t.user_attrs.get("final_success", 0.0), -t.number)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("journal", nargs="?", default="docs/results/tuning/study.log")
    parser.add_argument("--orders", type=int, default=50, help="random trial orders replayed")
    args = parser.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    path = Path(args.journal)
    storage = open_storage(f"journal:{path}", path.parent)
    rng = random.Random(0)
    rows, solved_rows = [], []
    for name in sorted(optuna.study.get_all_study_names(storage)):
        s = optuna.load_study(study_name=name, storage=storage)
        budget = s.user_attrs["budget"]
        episodes, grain = budget["episodes"], 1 / (len(budget["seeds"]) * budget["eval_maps"])
        trials = [t for t in s.get_trials() if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
        top = [t.number for t in top_trials(s)]
        orders = [rng.sample(trials, len(trials)) for _ in range(args.orders)]
        for label, spec in candidates(episodes).items():
            first = replay(trials, episodes, spec)
            hit = [n for n in top if n in first["pruned"]]
            bad = sum(any(n in replay(o, episodes, spec)["pruned"] for n in top) for o in orders)
            ties = "-" if spec[1] is None else str(first["ties"])
            rows.append(
                f"| {name} | {label} | {len(first['pruned'])} | "
                + (", ".join(f"{n} (ep {first['pruned'][n]})" for n in hit) or "none")
                + f" | {bad} of {args.orders} | {ties} | {first['cost']:.0%} |"
            )
        done = [t for t in trials if t.state == TrialState.COMPLETE]
        for end, band in ((2, "lowest"), (3, "highest")):
            scored = {t.number: stop_when_solved(t, episodes, grain, end) for t in done}
            new_top = [t.number for t in sorted(done, key=_by(scored), reverse=True)[:3]]
            saved = sum(episodes - e for _, e in scored.values())
            total = sum(min(episodes, max(t.intermediate_values)) for t in trials)
            same = "same" if new_top == top else ("same set" if set(new_top) == set(top) else "no")
            solved_rows.append(
                f"| {name} | {band} | {sum(e < episodes for _, e in scored.values())} | "
                f"{saved / total:.0%} | {top} | {new_top} | {same} |"
            )
    print(f"Pruners replayed on {path} (trial order, and {args.orders} random orders)\n")
    print("| agent | pruner | pruned | top-3 trials pruned (trial order) | orders pruning a "
          "top-3 trial | prunings on a tie | episodes trained |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\nStop once the held-out success is >= 95% at 3 evaluations in a row\n")
    print("| agent | success at the band's | trials stopped | trial-episodes saved | top 3 | "
          "top 3 with the stop | top 3 kept |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    print("\n".join(solved_rows))


if __name__ == "__main__":
    main()
