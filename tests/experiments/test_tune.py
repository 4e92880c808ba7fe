"""``uavnav tune``: the objective against hand-computed values, search spaces, pruning, resume
of a killed study, two workers on one storage, and one-line errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tomllib

import optuna
import pytest
from optuna.trial import TrialState

from uavnav import config as C
from uavnav.cli import main
from uavnav.experiments import tune as T
from uavnav.experiments.spaces import as_sections, load_space
from uavnav.training.evaluate import Evaluation

# a smoke budget: 8 episodes x 2 seeds per trial, evaluated every 4 episodes on 3 maps
TINY = [
    "--agent", "dqn", "--episodes", "8", "--eval-every", "4", "--eval-maps", "3",
    "--set", "agent.learning_starts=16", "--no-progress",
]  # fmt: skip


def ev(success: float, ret: float = 0.0, gap: float = 100.0) -> Evaluation:
    return Evaluation(
        maps=3, success_rate=success, collision_rate=0.0, mean_steps=30.0, mean_return=ret,
        optimality_gap=float("nan"), return_gap=gap,
    )  # fmt: skip


def load(folder, name="dqn"):
    storage = T.open_storage(None, folder)
    return optuna.load_study(study_name=name, storage=storage)


# ---------------------------------------------------------------------------------- objective
def test_curve_area_is_the_trapezoid_from_the_origin():
    # (0,0) -> (2,0.5) -> (4,1): areas 0.5 and 1.5 over 4 episodes
    assert T.curve_area([(2, 0.5), (4, 1.0)], 4) == pytest.approx(0.5)
    # up to episode 3: 0.5, then 0.5 held for one episode, over 3
    assert T.curve_area([(2, 0.5), (4, 1.0)], 3) == pytest.approx(1.0 / 3)
    assert T.curve_area([(5, 1.0), (10, 1.0)], 10) == pytest.approx(0.75)
    assert T.curve_area([], 10) == 0.0


def test_return_fraction_is_the_share_of_the_oracle_return():
    assert T.return_fraction(ev(0.0, ret=25.0, gap=75.0)) == pytest.approx(0.25)
    assert T.return_fraction(ev(0.0, ret=-24.0, gap=130.0)) == pytest.approx(-24.0 / 106.0)
    assert T.return_fraction(ev(0.0, ret=-500.0, gap=520.0)) == -1.0  # clipped
    assert T.return_fraction(ev(0.0, ret=-5.0, gap=5.0)) == 0.0  # oracle return 0


def test_score_averages_seeds_and_adds_a_hundredth_of_the_return_area():
    curves = {
        0: [(2, ev(0.5, ret=50.0, gap=50.0)), (4, ev(1.0, ret=100.0, gap=0.0))],
        1: [(2, ev(0.0, ret=0.0, gap=100.0)), (4, ev(0.0, ret=0.0, gap=100.0))],
    }
    s = T.score(curves, 4)
    # seed 0: success area 0.5, return-fraction area (0.5*2/2 + (0.5+1)*2/2)/4 = 0.5; seed 1: 0
    assert s["success_auc"] == pytest.approx(0.25)
    assert s["value"] == pytest.approx(0.25 + 0.01 * 0.25)
    assert s["final_success"] == pytest.approx(0.5)
    assert T.score(curves, 2)["final_success"] == pytest.approx(0.25)


def test_pruning_hook_reports_once_all_seeds_have_evaluated_and_stops_when_told():
    class FakeTrial:
        def __init__(self):
            self.reports, self.attrs, self.prune = [], {}, False

        def report(self, value, step):
            self.reports.append((step, value))

        def should_prune(self):
            return self.prune

        def set_user_attr(self, key, value):
            self.attrs[key] = value

    study = T.Study("dqn", "x", None, None, T.Budget(12, (0, 1), 4, 3, "median", 8, 0), 4, {})
    trial = FakeTrial()
    hook = T._Pruning(trial, study)
    hook(0, 4, 100, ev(1.0))
    assert trial.reports == []  # seed 1 has not evaluated episode 4 yet
    hook(1, 4, 100, ev(0.0))
    assert [s for s, _ in trial.reports] == [4]
    assert trial.reports[0][1] == pytest.approx(T.score(hook.curves, 4)["value"])
    trial.prune = True
    hook(0, 8, 200, ev(1.0))
    with pytest.raises(optuna.TrialPruned):
        hook(1, 8, 200, ev(0.0))
    assert trial.attrs["episodes"] == 8
    assert trial.attrs["success_auc"] == pytest.approx(T.score(hook.curves, 8)["success_auc"])
    # the budget's last evaluation is never pruned: it is the trial's score
    hook(0, 12, 300, ev(1.0))
    hook(1, 12, 300, ev(1.0))
    assert [s for s, _ in trial.reports] == [4, 8, 12]


# ---------------------------------------------------------------------------------- spaces
def test_every_packaged_space_loads_and_samples_valid_configs():
    for agent in C.AGENT_NAMES:
        space = load_space(None, agent)
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
        for _ in range(20):
            trial = study.ask()
            values = space.sample(trial)
            C.build(as_sections(values), agent=agent)
            if "agent.train_every" in values and agent.startswith("sb3_"):  # replay ratio <= 1
                gradient_steps = values.get("agent.gradient_steps", 1)
                assert gradient_steps <= values["agent.train_every"]
                assert ("agent.gradient_steps" in values) == (values["agent.train_every"] >= 8)
            if "agent.target_update" in values:  # the sampled sync knob is the one used
                hard = values["agent.target_update"] == "hard"
                assert ("agent.target_update_every" in values) == hard
                assert ("agent.tau" in values) != hard
            study.tell(trial, 0.0)


def test_every_packaged_tuned_config_is_its_studys_best_and_builds():
    """configs/tuned/AGENT.toml (tools/tuned_configs.sh) is a finished study's best.toml and a
    config of that agent."""
    import re

    from uavnav.experiments.presets import PRESET_DIR

    files = sorted((PRESET_DIR / "tuned").glob("*.toml"))
    assert files
    for path in files:
        first = path.read_text().splitlines()[0]
        head = rf"# (The best of|Chosen from) \d+ trials of `uavnav tune --agent {path.stem}`"
        assert re.match(head, first) and "so far" not in first, first
        assert C.build(C.load_toml(path)).agent.name == path.stem


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('["agent.lrr"]\nfloat = [1e-4, 1e-3]\n', "did you mean 'lr'"),
        ('["env.kappa"]\nfloat = [0.1, 0.2]\n', "the env and the run stay fixed"),
        ('["agent.lr"]\nfloat = [1e-3, 1e-4]\n', "low must be below high"),
        ('["agent.lr"]\nfloat = [0.0, 1e-4]\nlog = true\n', "a log range must start above 0"),
        ('["agent.lr"]\nfloat = [1e-4, 1e-3]\nint = [1, 2]\n', "exactly one of"),
        ('["agent.gamma"]\nchoices = [0.9, 1.5]\n', "agent.gamma = 1.5 is refused"),
        ('["agent.tau"]\nfloat = [0.001, 0.01]\nwhen = { "agent.double" = true }\n', "not sampled"),
        ('agent = "noisy_dqn"\n["agent.lr"]\nfloat = [1e-4, 1e-3]\n', "not of 'dqn'"),
        (
            '["agent.train_every"]\nchoices = [1, 2]\n["agent.gradient_steps"]\nchoices = [1, 2]\n'
            'when = { "agent.train_every" = [2, 3] }\n',
            "agent.train_every never takes 3",
        ),
        ('["agent.lr"]\nfloat = [1e-4, 1e-3]\nspread = 2\n', "unknown option 'spread'"),
        ('["agent.batch_size"]\nint = [true, 64]\n', "int must be [low, high] of int numbers"),
        ('["agent.batch_size"]\nint = [16.5, 64]\n', "int must be [low, high] of int numbers"),
        ('["agent.lr"]\nfloat = [1e-4, 1e-3, 1e-2]\n', "float must be [low, high] of float"),
        ('["agent.batch_size"]\nint = [16, 64]\nstep = 0\n', "step must be a positive int"),
        ('["agent.lr"]\nfloat = [1e-4, 1e-3]\nlog = true\nstep = 1e-4\n', "cannot be combined"),
        ('["agent.gamma"]\nchoices = [0.9, 0.9]\n', "a non-empty list of distinct values"),
        ('["agent.name"]\nchoices = ["dqn", "double_dqn"]\n', "agent.name: the agent stays fixed"),
        (
            '["agent.target_update"]\nchoices = ["hard", "soft"]\n["agent.tau"]\n'
            'float = [0.001, 0.01]\nwhen = { "agent.target_update" = [] }\n',
            "when agent.target_update = [] never holds",
        ),
    ],
)
def test_bad_space_is_one_line_and_exit_2(tmp_path, capsys, text, message):
    space = tmp_path / "space.toml"
    space.write_text(text)
    assert (
        main(["tune", *TINY, "--trials", "1", "--out", str(tmp_path / "t"), "--space", str(space)])
        == 2
    )
    err = _error(capsys)
    assert message in err and err.startswith("uavnav tune: error:")
    assert not (tmp_path / "t" / "dqn" / "trials").exists()


class Answers:
    """A trial that answers each suggestion from ``values`` (else the low end) and records what
    it was asked."""

    def __init__(self, values):
        self.values, self.asked = values, {}

    def suggest_categorical(self, key, choices):
        self.asked[key] = choices
        return self.values[key]

    def suggest_int(self, key, low, high, step=1, log=False):
        self.asked[key] = (low, high, step, log)
        return low

    def suggest_float(self, key, low, high, step=None, log=False):
        self.asked[key] = (low, high, step, log)
        return low


def test_a_space_samples_a_field_when_all_its_conditions_hold_as_its_table_says(tmp_path):
    path = tmp_path / "space.toml"
    path.write_text(
        '["agent.target_update"]\nchoices = ["hard", "soft"]\n'
        '["agent.double"]\nchoices = [true, false]\n'
        '["agent.target_update_every"]\nint = [500, 10000]\nstep = 500\n'
        'when = { "agent.target_update" = "hard", "agent.double" = true }\n'
        '["agent.lr"]\nfloat = [1e-5, 1e-2]\nlog = true\n'
    )
    space = load_space(path, "dqn")
    trial = Answers({"agent.target_update": "hard", "agent.double": False})
    assert "agent.target_update_every" not in space.sample(trial), "sampled with one of two"
    assert trial.asked["agent.lr"] == (1e-5, 1e-2, None, True)
    trial = Answers({"agent.target_update": "hard", "agent.double": True})
    assert space.sample(trial)["agent.target_update_every"] == 500
    assert trial.asked["agent.target_update_every"] == (500, 10000, 500, False)


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("redis://localhost", "expected a database URL"),
        ("/tmp/study.db", "expected a database URL"),
        ("sqlite:////no/such/folder/x.db", "cannot open the database"),
    ],
)
def test_bad_storage_url_is_one_line_and_exit_2(tmp_path, capsys, url, message):
    argv = ["tune", *TINY, "--trials", "1", "--out", str(tmp_path / "t"), "--storage", url]
    assert main(argv) == 2
    assert message in _error(capsys)


def _error(capsys) -> str:
    """The one error line (a short run's warm-up note may come before it)."""
    lines = [x for x in capsys.readouterr().err.splitlines() if not x.startswith("note:")]
    assert len(lines) == 1, lines
    return lines[0]


# ---------------------------------------------------------------------------------- studies
def test_tiny_study_writes_best_config_report_and_continues(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["tune", *TINY, "--trials", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "2 of 2 trials finished" in printed
    study = load(out)
    done = study.get_trials(states=(TrialState.COMPLETE,))
    assert [t.number for t in done] == [0, 1]
    for t in done:  # the score is the objective of the trial's own evaluations.csv
        assert t.value == pytest.approx(
            _score_from_folders(out / "dqn" / "trials" / f"{t.number:04d}", 8)
        )
        assert sorted(t.intermediate_values) == [4, 8]  # the score so far at each evaluation
    best = max(done, key=lambda t: (t.value, t.user_attrs["final_success"]))
    assert (  # no validation seeds: chosen on the tuning seeds, and the line says so
        f"chosen: trial {best.number}, score {best.value:.4f} on the tuning seeds (success area "
        f"{best.user_attrs['success_auc']:.3f}, final success "
        f"{best.user_attrs['final_success']:.0%}); config: "
    ) in printed
    text = (out / "dqn" / "best.toml").read_text()
    assert text.startswith(
        f"# The best of 2 trials of `uavnav tune --agent dqn`: trial {best.number}"
    )
    cfg = C.build(tomllib.loads(text))
    assert cfg.agent.lr == pytest.approx(best.params["agent.lr"])
    assert cfg.agent.learning_starts == 16  # the study's own --set is part of the config
    report = (out / "report.md").read_text()
    assert "| dqn | 2 | 0 |" in report
    assert f"{best.user_attrs['final_success']:.0%} | - |" in report  # no validation score
    assert f"Chosen trial {best.number}: score {best.value:.4f}; settings" in report
    assert not (out / "dqn" / "trials" / "0000" / "seed-0" / "checkpoints").exists()
    # train --config reads best.toml
    run = tmp_path / "run"
    assert main(["train", "--config", str(out / "dqn" / "best.toml"), "--episodes", "4",
                 "--out", str(run), "--no-progress", "--no-tensorboard"]) == 0  # fmt: skip
    assert C.build(C.load_toml(run / "config.toml")).agent.lr == cfg.agent.lr
    # more trials continue the study; the finished ones stay as they were
    assert main(["tune", *TINY, "--trials", "3", "--out", str(out)]) == 0
    again = load(out).get_trials(states=(TrialState.COMPLETE,))
    assert [t.number for t in again] == [0, 1, 2]
    assert [t.params for t in again[:2]] == [t.params for t in done]
    # another budget on the same study is refused
    capsys.readouterr()
    argv = ["tune", *TINY, "--trials", "3", "--out", str(out)]
    argv[argv.index("8")] = "12"
    assert main(argv) == 2
    assert "was run with episodes = 8" in capsys.readouterr().err


def test_best_toml_of_an_unfinished_study_says_so():
    from types import SimpleNamespace

    study = SimpleNamespace(
        trials=24, agent="dqn", base={}, budget=SimpleNamespace(episodes=5000, seeds=(0, 1))
    )
    trial = SimpleNamespace(number=3, value=0.5, params={"agent.lr": 1e-3}, user_attrs={})
    assert T.best_toml(study, trial, 7).startswith("# The best of 7 of 24 trials so far of")
    assert T.best_toml(study, trial, 24).startswith("# The best of 24 trials of")


def _score_from_folders(trial_dir, episodes):
    import csv

    curves = {}
    for seed_dir in sorted(trial_dir.iterdir()):
        with (seed_dir / "evaluations.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        curves[seed_dir.name] = [
            (
                int(r["episode"]),
                ev(*(float(r[k]) for k in ("success_rate", "mean_return", "return_gap"))),
            )
            for r in rows
        ]
    return T.score(curves, episodes)["value"]


def test_pruned_trials_stop_early_and_count_toward_the_budget(tmp_path, monkeypatch):
    out = tmp_path / "t"
    # the pruner's verdict is Optuna's; here every trial after the first two is told to stop
    monkeypatch.setattr(optuna.trial.Trial, "should_prune", lambda self: self.number >= 2)
    argv = ["tune", *TINY, "--trials", "4", "--out", str(out)]
    argv[argv.index("8")] = "12"
    assert main(argv) == 0
    trials = load(out).get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2 + [TrialState.PRUNED] * 2
    for t in trials[2:]:
        assert t.last_step == 4 and t.user_attrs["episodes"] == 4
        rows = (out / "dqn" / "trials" / f"{t.number:04d}" / "seed-0" / "metrics.csv").read_text()
        assert len(rows.strip().splitlines()) - 1 < 12  # stopped before the budget
    assert "| dqn | 4 | 2 |" in (out / "report.md").read_text()


def _tune_cmd(out, trials, *extra):
    return [sys.executable, "-m", "uavnav.cli", "tune", *TINY, "--trials", str(trials),
            "--out", str(out), *extra]  # fmt: skip


def _stop_mid_trial(out, sig):
    """Start a 3-trial study of 40-episode trials and send ``sig`` to its process once a trial
    has finished and the next one has reported an evaluation; returns its command and process."""
    argv = _tune_cmd(out, 3)
    argv[argv.index("8")] = "40"
    log = (out.parent / "stderr.log").open("w")  # what the process said, for a failure's message
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # kill it mid-trial, after one has finished
            time.sleep(0.5)
            if not (out / "study.log").is_file():
                continue
            try:  # the journal's file is made a moment before the study is written into it
                trials = load(out).get_trials()
            except KeyError:
                continue
            last = trials[-1] if trials else None
            if (
                any(t.state == TrialState.COMPLETE for t in trials)
                and last.state == TrialState.RUNNING
                and last.intermediate_values  # training, past its first evaluation
            ):
                break
        else:
            pytest.fail("the study did not start a second trial in time")
        os.kill(proc.pid, sig)
    finally:
        proc.wait(timeout=120)
        log.close()
    return argv, proc


def test_a_killed_study_reruns_the_interrupted_trial_and_loses_nothing_else(tmp_path):
    out = tmp_path / "t"
    argv, proc = _stop_mid_trial(out, signal.SIGKILL)
    before = load(out).get_trials()
    killed = before[-1]
    assert killed.state == TrialState.RUNNING
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    after = load(out).get_trials()
    assert after[killed.number].state == TrialState.FAIL
    assert after[killed.number].user_attrs["failed"] == "interrupted"
    retry = [t for t in after if t.user_attrs.get("retry_of") == killed.number]
    assert len(retry) == 1 and retry[0].params == killed.params
    assert retry[0].state == TrialState.COMPLETE
    finished = [t for t in after if t.state == TrialState.COMPLETE]
    assert len(finished) == 3
    for t in before:  # the finished trials are untouched
        if t.state == TrialState.COMPLETE:
            assert after[t.number].value == t.value


@pytest.mark.parametrize("storage", ["journal", "sqlite"])
def test_two_workers_share_one_study_and_spend_exactly_the_budget(tmp_path, storage):
    out = tmp_path / "t"
    extra = [] if storage == "journal" else ["--storage", f"sqlite:///{tmp_path / 'study.db'}"]
    procs = [
        subprocess.Popen(
            _tune_cmd(out, 4, *extra), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        for _ in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err.decode()
    url = None if storage == "journal" else f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.load_study(study_name="dqn", storage=T.open_storage(url, out))
    trials = study.get_trials()
    finished = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 4
    assert len({t.user_attrs["worker"] for t in finished}) == 2  # both processes ran trials
    assert len({tuple(sorted(t.params.items())) for t in finished}) == 4


def test_ray_backend_runs_workers_as_tasks_on_one_study(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "t"
    argv = ["tune", *TINY, "--trials", "3", "--out", str(out), "--backend", "ray", "--workers", "2"]
    assert main(argv) == 0
    finished = [t for t in load(out).get_trials() if t.state == TrialState.COMPLETE]
    assert len(finished) == 3
    assert (out / "dqn" / "best.toml").is_file()


def test_plot_rebuilds_a_tuning_report(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["tune", *TINY, "--trials", "1", "--out", str(out)]) == 0
    (out / "report.md").unlink()
    assert main(["plot", str(out)]) == 0
    assert (out / "report.md").read_text().startswith("# Tuning studies")


def test_an_sb3_baseline_is_tuned_by_the_same_study_machinery(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "t"
    argv = ["tune", *TINY, "--trials", "2", "--out", str(out)]
    argv[argv.index("dqn")] = "sb3_dqn"
    assert main(argv) == 0
    finished = [t for t in load(out, "sb3_dqn").get_trials() if t.state == TrialState.COMPLETE]
    assert len(finished) == 2
    for t in finished:
        assert sorted(t.intermediate_values) == [4, 8]
        folder = out / "sb3_dqn" / "trials" / f"{t.number:04d}"
        assert t.value == pytest.approx(_score_from_folders(folder, 8))
    cfg = C.build(tomllib.loads((out / "sb3_dqn" / "best.toml").read_text()))
    assert cfg.agent.name == "sb3_dqn"


def test_recover_fails_only_the_trials_whose_worker_is_gone(tmp_path, monkeypatch):
    import socket

    study = optuna.create_study(storage=T.open_storage(None, tmp_path), study_name="dqn")
    host = socket.gethostname()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    # trials 0-3: this live process, an ended one, a worker elsewhere, and none named
    for worker in (f"{host}:{os.getpid()}", f"{host}:{dead}", "elsewhere:1", None):
        trial = study.ask()
        trial.suggest_float("agent.lr", 1e-4, 1e-3)
        if worker is not None:
            trial.set_user_attr("worker", worker)
            trial.set_user_attr("heartbeat", time.time())
    assert T.recover(study, tmp_path) == [1]  # its process has ended
    later = time.time() + 120  # two minutes on: the unnamed trial was killed while asking
    monkeypatch.setattr(T.time, "time", lambda: later)
    assert T.recover(study, tmp_path) == [3]
    assert study.get_trials()[0].state == TrialState.RUNNING  # its worker is alive
    # silent for too long: the worker elsewhere, and even a live process id (it may be recycled)
    monkeypatch.setattr(T.time, "time", lambda: later + T.STALE_AFTER_S)
    assert T.recover(study, tmp_path) == [0, 2]
    trials = study.get_trials()
    assert [t.state for t in trials[:4]] == [TrialState.FAIL] * 4
    retries = {t.user_attrs["retry_of"]: t for t in trials[4:]}
    assert sorted(retries) == [0, 1, 2, 3]
    assert all(t.state == TrialState.WAITING for t in trials[4:])
    assert retries[1].system_attrs["fixed_params"] == trials[1].params  # the same settings


def test_the_re_run_of_an_interrupted_defaults_trial_is_the_defaults_trial(tmp_path):
    study = optuna.create_study(storage=T.open_storage(None, tmp_path), study_name="dqn")
    moved = {"agent.learning_starts": 100}
    study.enqueue_trial({"agent.lr": 3e-4}, user_attrs={"defaults": True, "moved": moved})
    first = study.ask()
    first.suggest_float("agent.lr", 1e-4, 1e-3)
    assert T._fail(study, first, "interrupted")
    retry = study.get_trials()[-1]
    assert retry.state == TrialState.WAITING and retry.user_attrs["retry_of"] == first.number
    assert retry.user_attrs["defaults"] is True and retry.user_attrs["moved"] == moved
    other = study.ask()  # the re-run itself, then an ordinary trial: only the first is marked
    assert other.user_attrs.get("defaults") is True
    plain = study.ask()
    plain.suggest_float("agent.lr", 1e-4, 1e-3)
    assert T._fail(study, plain, "interrupted")
    assert "defaults" not in study.get_trials()[-1].user_attrs


def test_sigterm_marks_the_trial_interrupted_and_queues_it_again(tmp_path):
    out = tmp_path / "t"
    argv, proc = _stop_mid_trial(out, signal.SIGTERM)
    said = (tmp_path / "stderr.log").read_text()
    assert proc.returncode == 130, said  # stopped as Ctrl-C stops it
    trials = load(out).get_trials()
    stopped = [t for t in trials if t.state == TrialState.FAIL]
    assert len(stopped) == 1 and stopped[0].user_attrs["failed"] == "interrupted"
    queued = [t for t in trials if t.state == TrialState.WAITING]
    assert [t.user_attrs["retry_of"] for t in queued] == [stopped[0].number]
