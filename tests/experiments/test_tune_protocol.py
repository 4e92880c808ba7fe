"""Protocol v2 of ``uavnav tune``: the expected best score of k trials and the stopping rule
against hand-computed cases, the defaults as trial 0, the late pruner's ties, the top trials
re-scored on validation seeds, and studies that stop and resume."""

from __future__ import annotations

import csv
import tomllib

import optuna
import pytest
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial

from uavnav import config as C
from uavnav.cli import main
from uavnav.experiments import tune as T
from uavnav.experiments.expected_max import expected_max, expected_max_curve, stop_decision
from uavnav.training.evaluate import Evaluation

TINY = [
    "--agent", "dqn", "--episodes", "8", "--eval-every", "4", "--eval-maps", "3",
    "--set", "agent.learning_starts=16", "--no-progress",
]  # fmt: skip


def load(folder, name="dqn"):
    return optuna.load_study(study_name=name, storage=T.open_storage(None, folder))


# ---------------------------------------------------------------------------------- expected max
def test_expected_max_of_k_trials_is_drawn_without_replacement():
    # [1, 2, 3], k = 2: the pairs {1,2}, {1,3}, {2,3} have maxima 2, 3, 3: (2 + 3 + 3) / 3
    assert expected_max([1, 2, 3], 2) == pytest.approx(8 / 3), "k=2 of 3 is the mean pair max"
    assert expected_max([3, 1, 2], 1) == pytest.approx(2.0), "k=1 is the mean"
    assert expected_max([1, 2, 3], 3) == pytest.approx(3.0), "k=n is the best"
    # [0.1, 0.5, 0.2, 0.9], k = 2: six pairs, maxima .5 .2 .9 .5 .9 .9, sum 3.9
    assert expected_max([0.1, 0.5, 0.2, 0.9], 2) == pytest.approx(0.65)
    assert expected_max_curve([1, 2, 3]) == pytest.approx([2.0, 8 / 3, 3.0])
    with pytest.raises(ValueError, match="k must be in"):
        expected_max([1, 2], 3)


def test_the_stopping_rule_flips_when_a_new_trial_raises_the_expected_best():
    flat = [0.50, 0.50, 0.50, 0.51]
    # n = 4: E[max of 4] = 0.51; E[max of 2] = (0.5*1 + 0.5*2 + 0.51*3) / C(4,2) = 3.03/6 = 0.505
    d = stop_decision(flat, max_trials=72, min_gain=0.02, min_trials=4)
    assert d.stop and d.rule == "gain", "a gain of 0.005 over the last doubling stops the search"
    assert d.gain == pytest.approx(0.005)
    # a fifth trial of 0.6: E[max of 5] = 0.6; E[max of 2] = (.5 + 1 + 1.53 + 2.4) / 10 = 0.543
    d = stop_decision([*flat, 0.6], max_trials=72, min_gain=0.02, min_trials=4)
    assert not d.stop and d.rule is None, "a gain of 0.057 keeps the search going"
    assert d.gain == pytest.approx(0.057)
    d = stop_decision([*flat, 0.6], max_trials=5, min_gain=0.02, min_trials=4)
    assert d.stop and d.rule == "max-trials", "the trial count stops it whatever the gain"
    d = stop_decision(flat, max_trials=72, min_gain=0.02, min_trials=5)
    assert not d.stop and d.gain is None, "no rule on gain before min_trials"
    d = stop_decision(flat, max_trials=72, min_gain=0.0, min_trials=4)
    assert not d.stop, "min_gain 0 never stops on gain"
    nothing = [0.0, 0.01, 0.0, 0.02]  # gain 0.02 - (0.01*2 + 0.02*3)/6 = 0.0067, best < 0.05
    d = stop_decision(nothing, max_trials=72, min_gain=0.02, min_trials=4)
    assert not d.stop and d.gain == pytest.approx(0.02 - 0.08 / 6), "nothing learnt: go on"
    assert stop_decision(nothing, max_trials=72, min_gain=0.02, min_trials=4, learnt=0.0).stop


def test_the_stopping_rule_asks_that_the_best_trial_learnt_and_the_gain_fell_below_the_minimum():
    # one trial learnt (0.05, exactly LEARNT), three nothing: E[max of 4] = 0.05, E[max of 2]
    # = 0.05 * C(3, 1) / C(4, 2) = 0.025: gain 0.025 < 0.1, best 0.05 >= 0.05: stops on gain
    # (the mean, 0.0125, is below 0.05: the best trial decides, not the average one)
    one = [0.0, 0.0, 0.0, 0.05]
    d = stop_decision(one, max_trials=72, min_gain=0.1, min_trials=4)
    assert d.stop and d.rule == "gain", f"the best trial has learnt: {d}"
    # [0, 0, 0, 0.5]: E[max of 4] = 0.5, E[max of 2] = 0.5 * 3 / 6 = 0.25: a gain of exactly
    # min_gain is not less than it: the search goes on
    d = stop_decision([0.0, 0.0, 0.0, 0.5], max_trials=72, min_gain=0.25, min_trials=4)
    assert d.gain == 0.25 and not d.stop, f"a gain equal to the minimum does not stop: {d}"


# ---------------------------------------------------------------------------------- pruner
def _study_with(values_at_500: list[float]):
    study = optuna.create_study(direction="maximize")
    dist = {"x": FloatDistribution(0.0, 1.0)}
    for v in values_at_500:
        study.add_trial(
            create_trial(
                params={"x": 0.5}, distributions=dist, value=v, intermediate_values={500: v}
            )
        )
    return study


def _pruned(pruner, study, step: int, value: float) -> bool:
    trial = create_trial(
        state=TrialState.RUNNING,
        params={"x": 0.5},
        distributions={"x": FloatDistribution(0.0, 1.0)},
        intermediate_values={step: value},
    )
    return pruner.prune(study, trial)


def test_late_pruner_treats_a_tie_as_not_worse_and_waits_for_half_the_budget():
    pruner = T.late_pruner(1000)  # the 25th percentile from episode 500, of 8 completed trials
    study = _study_with([0.0] * 8)  # eight trials that learnt nothing by episode 500
    assert not _pruned(pruner, study, 500, -0.015), "0.015 below a tie at 0 is not worse"
    assert _pruned(pruner, study, 500, -0.03), "0.03 below the 25th percentile is pruned"
    assert not _pruned(pruner, study, 250, -0.5), "nothing is pruned in the first half"
    assert not _pruned(pruner, _study_with([0.0] * 7), 500, -0.5), "nor before 8 completed"
    # the 25th percentile of 0.1 .. 0.8 (linear): 0.1 + 0.25 * 7 * 0.1 = 0.275; less 0.02
    spread = _study_with([0.1 * i for i in range(1, 9)])
    assert pruner.threshold(spread, 500) == pytest.approx(0.255)
    assert not _pruned(pruner, spread, 500, 0.26) and _pruned(pruner, spread, 500, 0.25)


def test_late_pruner_keeps_a_trial_a_whole_return_term_below_a_tie():
    # eight trials with success area 0 and return area +1 score 0.01; a trial with success
    # area 0 and return area -1 scores -0.01: the threshold is 0.01 - 0.02 = -0.01, and the
    # trial, which ties on success, sits on it: not below it, not pruned
    pruner = T.late_pruner(1000)
    study = _study_with([0.01] * 8)
    assert pruner.threshold(study, 500) == pytest.approx(-0.01)
    assert not _pruned(pruner, study, 500, -0.01), "a tie on success is never pruned"
    assert _pruned(pruner, study, 500, -0.011), "below the tie: pruned"


# ---------------------------------------------------------------------------------- trial 0
def test_every_study_starts_with_the_agents_shipped_defaults(tmp_path):
    out = tmp_path / "t"
    assert main(["tune", *TINY, "--max-trials", "2", "--out", str(out)]) == 0
    trials = load(out).get_trials()
    # dqn's shipped defaults (docs/agents.md) for every field of its space
    assert trials[0].params == {
        "agent.lr": 3e-4, "agent.lr_schedule": "constant", "agent.batch_size": 64,
        "agent.buffer_size": 50_000, "agent.train_every": 1, "agent.gamma": 0.99,
        "agent.target_update": "hard", "agent.target_update_every": 1000,
        "agent.eps_end": 0.05, "agent.eps_decay_steps": 50_000,
    }, "trial 0 is the shipped defaults"  # fmt: skip
    assert trials[0].user_attrs["defaults"] is True and trials[0].user_attrs["moved"] == {}
    assert "defaults" not in trials[1].user_attrs and trials[1].params != trials[0].params
    assert all(t.user_attrs["core_s"] > 0 for t in trials), "each trial records its core-seconds"
    # resumed with more trials: the defaults are not queued again, the finished trials stay
    assert main(["tune", *TINY, "--max-trials", "3", "--out", str(out)]) == 0
    again = load(out).get_trials()
    assert [t.state for t in again] == [TrialState.COMPLETE] * 3
    assert [t.params for t in again[:2]] == [t.params for t in trials]
    assert sum(bool(t.user_attrs.get("defaults")) for t in again) == 1
    assert load(out).user_attrs["stopped"] == {"rule": "max-trials", "trials": 3, "gain": None}


def test_a_default_outside_its_space_moves_to_the_nearest_value_it_holds(tmp_path):
    pytest.importorskip("stable_baselines3")
    study = T.prepare("sb3_dqn", tmp_path, trials=1, episodes=8, seeds=[0], eval_every=4)
    waiting = load(tmp_path, "sb3_dqn").get_trials()[0]
    # SB3 DQN's learning_starts 100 is none of the space's choices 0, 1000, ...: 0 is nearest
    assert waiting.system_attrs["fixed_params"]["agent.learning_starts"] == 0
    assert waiting.user_attrs["moved"] == {"agent.learning_starts": 100}
    assert T.default_values(study)["agent.buffer_size"] == 1_000_000


# ---------------------------------------------------------------------------------- validation
def test_best_trial_is_the_best_of_the_top_three_on_the_validation_seeds():
    study = optuna.create_study(direction="maximize")
    dist = {"x": FloatDistribution(0.0, 1.0)}
    for v in (0.9, 0.8, 0.7, 0.1):
        study.add_trial(create_trial(params={"x": v}, distributions=dist, value=v))
    assert [t.number for t in T.top_trials(study)] == [0, 1, 2]
    study.set_user_attr(T.validation_key(0), {"value": 0.2, "seeds": [9]})
    study.set_user_attr(T.validation_key(1), {"value": 0.6, "seeds": [9]})
    assert T.best_trial(study).number == 0, "until all three are re-scored: the search's best"
    study.set_user_attr(T.validation_key(2), {"value": 0.5, "seeds": [9]})
    assert T.best_trial(study).number == 1, "the best validation score of the top 3 is chosen"


def test_top_trials_break_ties_by_final_success_then_by_the_earlier_trial():
    study = optuna.create_study(direction="maximize")
    dist = {"x": FloatDistribution(0.0, 1.0)}
    # values 0.5, 0.5, 0.5, 0.5 with final success 0.2, 0.9, 0.2, 0.2: trial 1 first (final
    # success 0.9), then the earliest of the rest, 0 then 2
    for final in (0.2, 0.9, 0.2, 0.2):
        study.add_trial(
            create_trial(params={"x": 0.5}, distributions=dist, value=0.5,
                         user_attrs={"final_success": final})
        )  # fmt: skip
    assert [t.number for t in T.top_trials(study)] == [1, 0, 2]


def test_best_trial_breaks_a_validation_tie_by_the_search_score():
    study = optuna.create_study(direction="maximize")
    dist = {"x": FloatDistribution(0.0, 1.0)}
    for v in (0.8, 0.7, 0.9):  # the top three by search score: trials 2, 0, 1
        study.add_trial(create_trial(params={"x": v}, distributions=dist, value=v))
    for number in (0, 1, 2):  # all three re-score 0.6: the search's best, trial 2, is chosen
        study.set_user_attr(T.validation_key(number), {"value": 0.6, "seeds": [9]})
    assert T.best_trial(study).number == 2, "a validation tie goes to the better search score"


def test_a_pruned_trials_score_is_its_last_reported_value_over_the_whole_budget():
    dist = {"x": FloatDistribution(0.0, 1.0)}
    # reported 0.2 at episode 25 and 0.4 at 50 of 100, then pruned: 0.4 * 50 / 100 = 0.2
    pruned = create_trial(params={"x": 0.5}, distributions=dist, state=TrialState.PRUNED,
                          intermediate_values={25: 0.2, 50: 0.4})  # fmt: skip
    assert T.trial_score(pruned, 100) == pytest.approx(0.2), "the last report, not the first"
    done = create_trial(params={"x": 0.5}, distributions=dist, value=0.7,
                        intermediate_values={50: 0.4})  # fmt: skip
    assert T.trial_score(done, 100) == pytest.approx(0.7), "a completed trial: its value"


def test_the_report_finds_the_defaults_trial_through_its_interrupted_runs():
    from uavnav.experiments.tune_report import _defaults_line, defaults_trial

    study = optuna.create_study(direction="maximize")
    study.set_user_attr("budget", {"episodes": 100})
    dist = {"x": FloatDistribution(0.0, 1.0)}
    fail = TrialState.FAIL
    attrs = {"defaults": True, "success_auc": 0.4, "final_success": 0.5}
    study.add_trial(create_trial(params={"x": 0.5}, distributions=dist, state=fail,
                                 user_attrs={"defaults": True}))  # fmt: skip
    study.add_trial(create_trial(params={"x": 0.9}, distributions=dist, value=0.9))
    # a re-run queued before re-runs kept the defaults record: found through retry_of
    study.add_trial(create_trial(params={"x": 0.5}, distributions=dist, state=fail,
                                 user_attrs={"retry_of": 0}))  # fmt: skip
    study.add_trial(create_trial(params={"x": 0.5}, distributions=dist, value=0.45,
                                 user_attrs={**attrs, "retry_of": 2}))  # fmt: skip
    study.add_trial(create_trial(params={"x": 0.1}, distributions=dist, value=0.1))
    trial, before = defaults_trial(study)
    assert (trial.number, before) == (3, [0, 2])
    assert _defaults_line(study)[0] == (
        "The shipped defaults: trial 3, run again after trial 2 was interrupted; score 0.4500 "
        "(success area 0.400, final success 50%), rank 2 of the 3 finished trials."
    )
    pruned = optuna.create_study(direction="maximize")
    pruned.set_user_attr("budget", {"episodes": 100})
    pruned.add_trial(create_trial(params={"x": 0.5}, distributions=dist, state=TrialState.PRUNED,
                                  intermediate_values={50: 0.4},
                                  user_attrs={**attrs, "episodes": 50}))  # fmt: skip
    pruned.add_trial(create_trial(params={"x": 0.9}, distributions=dist, value=0.1))
    assert _defaults_line(pruned)[0] == (
        "The shipped defaults: trial 0; score 0.2000 (success area 0.400, final success 50%; "
        "pruned at episode 50, its success area up to there), rank 1 of the 2 finished trials."
    ), "a pruned trial's score is its area so far over the whole budget"
    running = optuna.create_study()
    running.enqueue_trial({"x": 0.5}, user_attrs={"defaults": True})
    running.ask()
    assert defaults_trial(running) is None and _defaults_line(running) == []


def _validation_score(folder, episodes):
    curves = {}
    for seed_dir in sorted(folder.iterdir()):
        with (seed_dir / "evaluations.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        curves[seed_dir.name] = [
            (int(r["episode"]), Evaluation(
                maps=3, success_rate=float(r["success_rate"]), collision_rate=0.0,
                mean_steps=0.0, mean_return=float(r["mean_return"]),
                optimality_gap=float("nan"), return_gap=float(r["return_gap"]),
            ))
            for r in rows
        ]  # fmt: skip
    return T.score(curves, episodes)["value"]


def test_a_study_rescores_its_top_three_on_validation_seeds_and_chooses_among_them(
    tmp_path, capsys
):
    out = tmp_path / "t"
    argv = ["tune", *TINY, "--max-trials", "4", "--validation-seeds", "7,8", "--out", str(out)]
    assert main(argv) == 0
    said = capsys.readouterr().out
    study = load(out)
    top = [t.number for t in T.top_trials(study)]
    checked = T.validations(study)
    assert sorted(checked) == sorted(top), "exactly the top 3 are re-scored"
    for n, v in checked.items():
        assert v["seeds"] == [7, 8]
        assert v["value"] == pytest.approx(
            _validation_score(out / "dqn" / "validation" / f"{n:04d}", 8)
        ), "the validation score is the objective of the validation runs' own evaluations"
    chosen = max(top, key=lambda n: (checked[n]["value"], study.trials[n].value, -n))
    text = (out / "dqn" / "best.toml").read_text()
    assert text.startswith(f"# Chosen from 4 trials of `uavnav tune --agent dqn`: trial {chosen}")
    assert "validation seeds [7, 8]" in text
    # the line names the score the choice rests on, the search's beside it
    v = checked[chosen]
    assert (
        f"chosen: trial {chosen}, score {v['value']:.4f} on the validation seeds (success area "
        f"{v['success_auc']:.3f}, final success {v['final_success']:.0%}; "
        f"{study.trials[chosen].value:.4f} on the tuning seeds)"
    ) in said
    cfg = C.build(tomllib.loads(text))
    assert cfg.agent.lr == pytest.approx(study.trials[chosen].params["agent.lr"])
    report = (out / "report.md").read_text()
    assert "## The expected best score of k trials" in report
    assert "re-scored on validation" in report
    # the budget table's last cell and the chosen trial's line give its validation score
    assert (
        f"| {study.trials[chosen].user_attrs['final_success']:.0%} | {v['value']:.3f} |" in report
    )
    assert (
        f"Chosen trial {chosen}: score {study.trials[chosen].value:.4f} "
        f"({v['value']:.4f} on the validation seeds)" in report
    )
    assert (out / "figures" / "expected_best.png").is_file()
    # rerun: nothing is trained again
    stamp = {n: (out / "dqn" / "validation" / f"{n:04d}").stat().st_mtime_ns for n in top}
    assert main(argv) == 0
    assert {n: (out / "dqn" / "validation" / f"{n:04d}").stat().st_mtime_ns for n in top} == stamp


def test_validation_seeds_must_be_new_seeds(tmp_path, capsys):
    argv = ["tune", *TINY, "--seeds", "0,1", "--validation-seeds", "1,2", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "--validation-seeds: seed 1 is a tuning seed" in capsys.readouterr().err
    assert not (tmp_path / "dqn").exists()


# ---------------------------------------------------------------------------------- stopping
def test_a_search_that_stops_gaining_stops_and_says_why(tmp_path, capsys, monkeypatch):
    out = tmp_path / "t"
    # 8-episode trials learn nothing: the expected best of 2 gains far less than 0.5 over 1
    # (and with nothing learnt the rule would wait for the trial count: here the bar is lowered)
    monkeypatch.setattr("uavnav.experiments.expected_max.LEARNT", -1.0)
    argv = ["tune", *TINY, "--max-trials", "6", "--min-gain", "0.5", "--min-trials", "2",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "stopped by the expected best's gain at 2 trials" in capsys.readouterr().out
    study = load(out)
    assert len(study.get_trials(states=(TrialState.COMPLETE,))) == 2
    stopped = study.user_attrs["stopped"]
    assert stopped["rule"] == "gain" and stopped["trials"] == 2
    values = [t.value for t in study.trials]
    assert stopped["gain"] == pytest.approx(max(values) - sum(values) / 2)  # E[max of 2] - mean
    # resumed with the same budget: still stopped, nothing more trained
    assert main(argv) == 0
    assert len(load(out).get_trials()) == 2
    # the rule is part of the budget
    capsys.readouterr()
    argv[argv.index("0.5")] = "0.1"
    assert main(argv) == 2
    assert "was run with min_gain = 0.5" in capsys.readouterr().err


def test_a_study_recorded_before_the_protocol_fields_continues(tmp_path):
    T.prepare("dqn", tmp_path, trials=1, episodes=8, seeds=[0], eval_every=4)
    s = load(tmp_path)
    old = {k: v for k, v in s.user_attrs["budget"].items() if k not in T.LEGACY_BUDGET}
    s.set_user_attr("budget", old)
    T.prepare("dqn", tmp_path, trials=2, episodes=8, seeds=[0], eval_every=4)  # no error
    with pytest.raises(ValueError, match="min_gain"):
        T.prepare("dqn", tmp_path, trials=2, episodes=8, seeds=[0], eval_every=4, min_gain=0.02)


def test_a_trial_another_live_worker_is_rescoring_is_left_to_it(tmp_path):
    import os
    import socket
    import time

    study = T.prepare(
        "dqn", tmp_path, trials=1, episodes=8, seeds=[0], eval_every=4, validation_seeds=[5]
    )
    other = f"{socket.gethostname()}:{os.getppid()}"  # a live process that is not this one
    load(tmp_path).set_user_attr("validating:0000", {"worker": other, "at": time.time()})
    assert T.validate_trial(study, 0) is None, "a live worker's claim is respected"
    assert not (tmp_path / "dqn" / "validation").exists(), "nothing trained twice"


def test_validate_waits_for_a_rescoring_another_live_worker_runs(tmp_path, monkeypatch):
    # the best a command reports is the final one: it waits for the other worker's result
    import os
    import socket
    import threading
    import time

    study = T.prepare(
        "dqn", tmp_path, trials=1, episodes=8, seeds=[0], eval_every=4, validation_seeds=[5]
    )
    s = load(tmp_path)
    trial = s.ask()
    s.tell(trial, 0.5)
    other = f"{socket.gethostname()}:{os.getppid()}"  # a live process that is not this one
    s.set_user_attr("validating:0000", {"worker": other, "at": time.time()})
    monkeypatch.setattr(T, "WAIT_FOR_OTHERS_S", 0.2)
    monkeypatch.setattr(T, "STALE_AFTER_S", 20.0)  # broken, it fails (trains) instead of hanging
    result = {"value": 0.4, "seeds": [5]}
    later = threading.Timer(1.0, lambda: s.set_user_attr(T.validation_key(0), result))
    later.start()
    try:
        assert T.validate(study) == {0: result}, "returned before the other worker's result"
    finally:
        later.cancel()
    assert not (tmp_path / "dqn" / "validation").exists(), "nothing trained twice"


def test_a_worker_waits_for_the_trials_other_live_workers_run(tmp_path, monkeypatch, capsys):
    # the search ends when every trial has: a worker whose share is done waits for the others
    import os
    import socket
    import threading
    import time

    study = T.prepare("dqn", tmp_path, trials=2, episodes=8, seeds=[0], eval_every=4)
    s = load(tmp_path)
    other = s.ask()  # trial 0, run by another live worker
    other.set_user_attr("worker", f"{socket.gethostname()}:{os.getppid()}")
    other.set_user_attr("heartbeat", time.time())
    monkeypatch.setattr(T, "WAIT_FOR_OTHERS_S", 0.2)

    def finish_when_ours_has() -> None:  # trial 0 ends 1 s after this worker's trial 1
        for _ in range(600):
            if any(t.state == TrialState.COMPLETE for t in load(tmp_path).get_trials()):
                time.sleep(1.0)
                break
            time.sleep(0.1)
        s.tell(other, -1.0)

    later = threading.Thread(target=finish_when_ours_has, daemon=True)
    later.start()
    summary = T.tune(study, progress=False)
    later.join()
    assert summary["finished"] == 2 and summary["running"] == 0, "returned before trial 0 ended"
    assert summary["best"].number == 1
    assert "note: waiting for the 1 trial(s) other workers are running" in capsys.readouterr().err


def test_a_late_trial_that_reopens_the_search_brings_the_waiting_worker_back(tmp_path, monkeypatch):
    # the rule holds when this worker's trial ends, but the trial another worker was running
    # then raises the gain again: the search goes on, on this worker too, while the other
    # worker is already running its next trial
    import os
    import socket
    import threading
    import time

    study = T.prepare("dqn", tmp_path, trials=4, episodes=8, seeds=[0], eval_every=4)
    s = load(tmp_path)
    worker = f"{socket.gethostname()}:{os.getppid()}"  # another live worker
    other = s.ask()  # trial 0
    other.set_user_attr("worker", worker)
    other.set_user_attr("heartbeat", time.time())
    monkeypatch.setattr(T, "WAIT_FOR_OTHERS_S", 0.2)

    def rule(study_, study_obj):  # stopped at 1 finished, reopened from 2, the count at 4
        n = len(study_obj.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
        return {1: {"rule": "gain", "trials": 1, "gain": 0.0}, 4: {"rule": "max-trials"}}.get(n)

    monkeypatch.setattr(T, "stopped", rule)

    def the_other_worker() -> None:
        def first(state):
            return next((t for t in load(tmp_path).get_trials() if t.state == state), None)

        for _ in range(600):  # trial 0 ends 1 s after this worker's trial 1
            if first(TrialState.COMPLETE) is not None:
                time.sleep(1.0)
                break
            time.sleep(0.1)
        s.tell(other, 0.5)
        nxt = s.ask()  # its next trial, held until this worker has started one (or 30 s)
        nxt.set_user_attr("worker", worker)
        nxt.set_user_attr("heartbeat", time.time())
        for _ in range(300):
            if any(t.number > nxt.number for t in load(tmp_path).get_trials()):
                break
            time.sleep(0.1)
        s.tell(nxt, 0.1)

    later = threading.Thread(target=the_other_worker, daemon=True)
    later.start()
    summary = T.tune(study, progress=False)
    later.join()
    trials = {t.number: t for t in load(tmp_path).get_trials()}
    assert summary["finished"] == 4
    assert trials[3].datetime_start < trials[2].datetime_complete, (
        "this worker waited out the other's next trial instead of going back to the search"
    )


def test_trial_cost_is_summed_over_the_finished_trials_only():
    from uavnav.experiments.tune_report import expected_best

    study = optuna.create_study(study_name="dqn", direction="maximize")
    study.set_user_attr("budget", {"episodes": 100})
    dist = {"x": FloatDistribution(0.0, 1.0)}
    for state, value, steps, core_s in (
        (TrialState.COMPLETE, 0.6, {}, 3600.0),
        (TrialState.PRUNED, None, {50: 0.4}, 1800.0),  # scores 0.4 * 50 / 100 = 0.2
        (TrialState.FAIL, None, {}, 7200.0),  # its hours are not a finished trial's
        (TrialState.COMPLETE, 0.8, {}, 5400.0),
    ):
        study.add_trial(create_trial(params={"x": 0.5}, distributions=dist, state=state,
                                     value=value, intermediate_values=steps,
                                     user_attrs={"core_s": core_s}))  # fmt: skip
    c = expected_best(study)
    assert c["scores"] == pytest.approx([0.6, 0.2, 0.8])
    # (3600 + 1800 + 5400) s = 3 core-hours over 3 finished trials
    assert c["core_h"] == pytest.approx(3.0) and c["per_trial_h"] == pytest.approx(1.0)
    assert c["curve"][-1] == pytest.approx(0.8)


def test_trial_core_seconds_fall_back_to_the_wall_time():
    from datetime import datetime, timedelta
    from types import SimpleNamespace

    from uavnav.experiments.tune_report import trial_core_s

    start = datetime(2024, 1, 1)
    recorded = SimpleNamespace(user_attrs={"core_s": 90.0}, datetime_start=start,
                               datetime_complete=start + timedelta(seconds=30))  # fmt: skip
    old = SimpleNamespace(user_attrs={}, datetime_start=start,
                          datetime_complete=start + timedelta(seconds=30))  # fmt: skip
    assert (trial_core_s(recorded), trial_core_s(old)) == (90.0, 30.0)


def test_equal_compute_affords_each_agent_the_cheapest_agents_hours():
    from uavnav.experiments.tune_report import equal_compute

    def curve(agent, n, core_h):
        return {"agent": agent, "scores": [0.5] * n, "core_h": core_h, "per_trial_h": core_h / n}

    curves = [curve("a", 4, 2.0), curve("b", 3, 6.0), curve("c", 2, 5.0), curve("d", 3, 9.0)]
    hours, afford = equal_compute(curves)
    # a's 2 core-hours: a 2 // 0.5 = 4; b 2 // 2 = 1; c 2 // 2.5 and d 2 // 3 are 0, at least 1
    assert hours == 2.0 and afford == {"a": 4, "b": 1, "c": 1, "d": 1}
    # 3 trials of 3480 core-seconds: 2.9 core-hours, 0.9667 a trial, and 2.9 // 0.9667 is 2.0
    # in floats: the agent that spent least still affords its own 3 trials
    cheapest = {"agent": "a", "scores": [0.5] * 3, "core_h": 3 * 3480 / 3600}
    cheapest["per_trial_h"] = cheapest["core_h"] / 3
    assert equal_compute([cheapest, curve("b", 3, 6.0)])[1] == {"a": 3, "b": 1}


def test_expected_best_table_row_is_hand_computed(tmp_path):
    from uavnav.experiments.tune_report import _expected_best_section

    scores = [0.2, 0.4, 0.6, 0.8]
    curve = {"agent": "dqn", "scores": scores, "curve": expected_max_curve(scores),
             "core_h": 4.0, "per_trial_h": 1.0}  # fmt: skip
    lines = _expected_best_section([curve], tmp_path)
    # k = 1: the mean 0.5; k = 2: the 6 pairs' maxima (0.4 + 0.6 + 0.8 + 0.6 + 0.8 + 0.8) / 6;
    # k = 4: the best of all 4; in its own 4 core-hours it affords all 4 trials
    assert "| dqn | 0.500 | 0.667 | 0.800 | 1.00 | 0.800 (k = 4) |" in lines
    assert "| agent | k = 1 | k = 2 | k = 4 | core-hours per trial | at equal core-hours |" in lines


def test_the_importance_figure_orders_tied_parameters_the_same_in_every_process(tmp_path):
    """Parameters of equal importance (here the two that never vary) keep their sorted order:
    Optuna's own order for them follows a set of names, which differs with PYTHONHASHSEED."""
    import os
    import subprocess
    import sys

    dists = {n: FloatDistribution(0.0, 1.0) for n in ("a", "b", "c", "d", "e")}
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 's.db'}", study_name="x")
    for i in range(12):  # "a" decides the value; the others hold one value each
        params = {"a": i / 11, "b": 0.5, "c": 0.5, "d": 0.5, "e": 0.5}
        study.add_trial(create_trial(params=params, distributions=dists, value=i / 11))
    code = (
        "import optuna, sys; from uavnav.experiments.tune_report import plot_importances\n"
        "optuna.logging.set_verbosity(optuna.logging.WARNING)\n"
        f"s = optuna.load_study(study_name='x', storage='sqlite:///{tmp_path / 's.db'}')\n"
        "print([t.get_text() for t in plot_importances(s).get_yticklabels()])\n"
    )
    orders = {
        subprocess.run(
            [sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True,
            check=True, env={**os.environ, "PYTHONHASHSEED": str(h), "MPLBACKEND": "Agg"},
        ).stdout
        for h in (1, 2, 3, 4)
    }  # fmt: skip
    assert len(orders) == 1, f"the tied parameters' order changed between processes: {orders}"
