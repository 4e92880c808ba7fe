"""``uavnav tune``: an Optuna study of one agent's settings, the same budget for every agent.

A seeded TPE sampler draws the agent's search space (:mod:`uavnav.experiments.spaces`), its
first trial the shipped defaults; each trial trains on the tuning seeds for the episode budget
and is scored by the area under its held-out success curve (:func:`score`). The search stops
at ``--max-trials`` or once the expected best score gains less than ``--min-gain``; its top
trials are then re-scored on the validation seeds. The protocol, the folder it writes and how
workers share and recover a study are in ``docs/tuning.md``.

Optuna is imported inside the functions that use it (it is slow to import and the command line
loads this module); so is Ray, by :mod:`uavnav.experiments.backends`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
import socket
import sys
import threading
import time
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uavnav import config as C
from uavnav.api.runs import train_runs
from uavnav.experiments.backends import LocalBackend, drive
from uavnav.experiments.expected_max import stop_decision
from uavnav.experiments.spaces import Space, as_sections, load_space
from uavnav.experiments.storage import check_storage_url, interrupt, open_storage, scrub
from uavnav.files import atomic_write_text
from uavnav.training.evaluate import Evaluation

#: held-out maps of the tuning evaluations: a seed of their own, so the tuned preset's final
#: judgement (train.eval_seed's maps) is on maps no trial was scored on
TUNING_EVAL_SEED = 20_000
#: weight of the return term in :func:`score`: it orders trials that never reach the goal by
#: how far their greedy policy gets, and moves a score by at most 1%
RETURN_WEIGHT = 0.01
PRUNERS = ("late", "median", "halving", "none")
#: a running trial whose worker has not reported for this long is taken for dead (workers
#: report at every held-out evaluation, a minute or two apart at the default cadence)
STALE_AFTER_S = 30 * 60.0
#: seconds between looks at a re-scoring another worker is running
WAIT_FOR_OTHERS_S = 30.0


# ---------------------------------------------------------------------------------- objective
def return_fraction(ev: Evaluation) -> float:
    """The greedy policy's mean held-out return as a fraction of the oracle's, in [-1, 1]
    (1: the oracle's; below 0: worse than standing still would be on a reward that pays
    nothing for it)."""
    oracle = ev.mean_return + ev.return_gap
    if not oracle > 0:
        return 0.0
    return min(1.0, max(-1.0, ev.mean_return / oracle))


def curve_area(points: Sequence[tuple[int, float]], until: int) -> float:
    """Area under the curve through (0, 0) and ``points`` (episode, value), by the trapezoid
    rule up to episode ``until``, over ``until``: 1 for a value of 1 from the start on."""
    area, last_e, last_v = 0.0, 0, 0.0
    for e, v in sorted(points):
        if e > until:
            break
        area += (e - last_e) * (last_v + v) / 2
        last_e, last_v = e, v
    area += (until - last_e) * last_v  # held at the last value (only before the last point)
    return area / until


def score(curves: Mapping[int, Sequence[tuple[int, Evaluation]]], until: int) -> dict[str, float]:
    """The objective over the tuning seeds' evaluations up to episode ``until``.

    ``value``, the mean over seeds of the success curve's area plus
    ``RETURN_WEIGHT`` x the return-fraction curve's area; ``success_auc``, the success term
    alone; ``final_success``, the mean success at each seed's last evaluation.
    """
    success, ret, final = [], [], []
    for evals in curves.values():
        kept = [(e, ev) for e, ev in evals if e <= until]
        success.append(curve_area([(e, ev.success_rate) for e, ev in kept], until))
        ret.append(curve_area([(e, return_fraction(ev)) for e, ev in kept], until))
        final.append(kept[-1][1].success_rate if kept else 0.0)
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    return {
        "value": mean(success) + RETURN_WEIGHT * mean(ret),
        "success_auc": mean(success),
        "final_success": mean(final),
    }


# ---------------------------------------------------------------------------------- the study
@dataclass(frozen=True)
class Budget:
    """What every agent's study spends: fixed when a study starts, checked when it continues."""

    episodes: int
    seeds: tuple[int, ...]
    eval_every: int
    eval_maps: int
    pruner: str
    startup_trials: int
    sampler_seed: int
    overrides: tuple[str, ...] = ()
    validation_seeds: tuple[int, ...] = ()
    """Seeds no trial trains on: the top :data:`VALIDATED` trials are re-scored on them."""
    min_gain: float = 0.0
    """The stopping rule's least gain of the expected best score over the last doubling of
    trials (0: the study runs to its trial count)."""
    min_trials: int = 16
    """Finished trials before the stopping rule may stop a study."""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["seeds"], d["overrides"] = list(self.seeds), list(self.overrides)
        d["validation_seeds"] = list(self.validation_seeds)
        return d


#: what a budget recorded before a field existed had (a study of then continues as it was)
LEGACY_BUDGET = {"validation_seeds": [], "min_gain": 0.0, "min_trials": 16}
#: the top trials of the search that are re-scored on the validation seeds
VALIDATED = 3


class LatePruner:
    """Stop a trial whose score so far is clearly below the ``percentile``-th of the completed
    trials' at the same episode: below it by more than ``margin``, once ``n_startup_trials``
    have completed and from episode ``n_warmup_steps`` on. With ``margin`` twice the return
    term's weight, two trials with the same success area are a tie, and a tie is not worse: the
    return term, and so the trials' order, never decides a pruning."""

    def __init__(
        self, percentile: float, n_startup_trials: int, n_warmup_steps: int, margin: float
    ) -> None:
        self.percentile, self.margin = percentile, margin
        self.n_startup_trials, self.n_warmup_steps = n_startup_trials, n_warmup_steps

    def threshold(self, study_obj, step: int) -> float | None:
        """The value a trial at ``step`` must reach not to be pruned; None: no pruning."""
        from optuna.trial import TrialState

        done = study_obj.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        values = [t.intermediate_values[step] for t in done if step in t.intermediate_values]
        if step < self.n_warmup_steps or len(values) < self.n_startup_trials:
            return None
        return float(np.percentile(values, self.percentile)) - self.margin

    def prune(self, study_obj, trial) -> bool:
        step = trial.last_step
        if step is None:
            return False
        limit = self.threshold(study_obj, step)
        return limit is not None and trial.intermediate_values[step] < limit


def late_pruner(episodes: int) -> LatePruner:
    """``--pruner late`` (``docs/tuning.md``, "Pruning"): from the second half of the budget on,
    below the 25th percentile of at least 8 completed trials by more than a tie."""
    return LatePruner(25.0, 8, episodes // 2, 2 * RETURN_WEIGHT)


def make_pruner(budget: Budget):
    import optuna

    if budget.pruner == "late":
        return _optuna_pruner(late_pruner(budget.episodes))
    if budget.pruner == "median":
        # no pruning in the first fifth of the budget, nor before 5 trials have finished
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=budget.episodes // 5)
    if budget.pruner == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(
            min_resource=max(1, budget.episodes // 10), reduction_factor=3
        )
    return optuna.pruners.NopPruner()


def _optuna_pruner(rule):
    """``rule`` (a :class:`LatePruner`) as an Optuna pruner (made here: Optuna is imported on
    first use)."""
    import optuna

    class Pruner(optuna.pruners.BasePruner):
        def prune(self, study, trial) -> bool:
            return rule.prune(study, trial)

    return Pruner()


def make_sampler(budget: Budget, n_trials: int):
    """TPE, seeded by the sampler seed and the number of trials so far: the same history gives
    the same next trial, and workers asking at once draw different ones."""
    import optuna

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna.samplers.TPESampler(
        seed=budget.sampler_seed + n_trials,
        n_startup_trials=budget.startup_trials,
        multivariate=True,
        group=True,
        constant_liar=True,
    )


@dataclass(frozen=True)
class Study:
    """One agent's study: where it is stored, what it samples and what it spends."""

    agent: str
    folder: str
    storage_url: str | None
    space: Space | None
    budget: Budget
    trials: int
    base: dict[str, Any]
    """The config every trial starts from (the agent's defaults, ``--config``, ``--set``)."""

    @property
    def agent_dir(self) -> Path:
        return Path(self.folder) / self.agent

    def load(self):
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        storage = open_storage(self.storage_url, Path(self.folder))
        study = optuna.create_study(
            study_name=self.agent,
            storage=storage,
            direction="maximize",
            load_if_exists=True,
            pruner=make_pruner(self.budget),
        )
        return study

    def config(self, values: Mapping[str, Any]) -> C.RunConfig:
        """The trial's config: the base with the budget's run settings and ``values``."""
        data = {s: dict(v) for s, v in self.base.items()}
        train = data.setdefault("train", {})
        train.update(
            episodes=self.budget.episodes,
            eval_every=self.budget.eval_every,
            eval_maps=self.budget.eval_maps,
            eval_seed=TUNING_EVAL_SEED,
            checkpoint_every=0,
        )
        return C.build(as_sections(values, data), agent=self.agent)


def prepare(
    agent: str,
    folder: str | Path,
    *,
    trials: int,
    episodes: int,
    seeds: Sequence[int],
    space: str | Path | None = None,
    storage: str | None = None,
    eval_every: int = 250,
    eval_maps: int = 30,
    pruner: str = "none",
    startup_trials: int = 8,
    sampler_seed: int = 0,
    config: Mapping[str, Any] | None = None,
    overrides: Sequence[str] = (),
    validation_seeds: Sequence[int] = (),
    min_gain: float = 0.0,
    min_trials: int = 16,
) -> Study:
    """Check everything a study needs and record its budget (refusing a different budget for a
    study that exists): every error here is one line, before any trial runs."""
    C.check_agent(agent, "--agent")
    if trials < 1:
        raise ValueError(f"--trials: must be at least 1, got {trials}")
    if not seeds:
        raise ValueError("--seeds: give at least one tuning seed")
    if pruner not in PRUNERS:
        raise ValueError(f"--pruner: must be one of {', '.join(PRUNERS)}; got {pruner!r}")
    if episodes < 1:
        raise ValueError(f"--episodes: must be at least 1, got {episodes}")
    if eval_every < 1:
        raise ValueError(f"--eval-every: must be at least 1, got {eval_every}")
    if eval_maps < 1:
        raise ValueError(f"--eval-maps: must be at least 1, got {eval_maps}")
    if startup_trials < 0:
        raise ValueError(f"--startup-trials: must be at least 0, got {startup_trials}")
    if eval_every > episodes:  # a short study: one evaluation, at the end of each trial
        print(
            f"note: --eval-every = {episodes}, the episodes of a trial ({eval_every} is more "
            "than a trial trains)",
            file=sys.stderr,
        )
        eval_every = episodes
    if storage is not None:
        check_storage_url(storage)
    both = sorted(set(map(int, seeds)) & set(map(int, validation_seeds)))
    if both:
        raise ValueError(f"--validation-seeds: seed {both[0]} is a tuning seed (--seeds)")
    if not 0.0 <= min_gain < 1.0:
        raise ValueError(f"--min-gain: must be in [0, 1), got {min_gain}")
    if min_trials < 2:
        raise ValueError(f"--min-trials: must be at least 2, got {min_trials}")
    budget = Budget(
        episodes, tuple(int(s) for s in seeds), eval_every, eval_maps, pruner,
        startup_trials, sampler_seed, tuple(overrides), tuple(int(s) for s in validation_seeds),
        float(min_gain), int(min_trials),
    )  # fmt: skip
    data = C.merge({k: dict(v) for k, v in (config or {}).items()}, list(overrides))
    data.pop("reproduce", None)  # a preset's table: its runs are not a study's
    study = Study(agent, str(folder), storage, None, budget, trials, data)
    study.config({})  # the budget's run settings are valid for this agent
    study = dataclasses.replace(study, space=load_space(space, agent, study.config))
    _record_budget(study)
    return study


def default_values(study: Study, moved: dict[str, Any] | None = None) -> dict[str, Any]:
    """The study's base config (the agent's shipped defaults, ``--config``, ``--set``) as the
    values of its space: the first trial of every study. A number outside its range is moved to
    the nearest value the space holds (``moved`` collects those fields' defaults)."""
    base = study.config({})
    values: dict[str, Any] = {}
    for p in study.space.params:
        if p.active(values):
            section, name = p.key.split(".", 1)
            default = getattr(getattr(base, section), name)
            values[p.key] = _nearest(p, default)
            if moved is not None and values[p.key] != default:
                moved[p.key] = default
    return values


def _nearest(p, value: Any) -> Any:
    if p.kind == "choices":
        if value in p.choices:
            return value
        numbers = [c for c in p.choices if isinstance(c, (int, float)) and not isinstance(c, bool)]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not numbers:
            raise ValueError(f"space: {p.key}: the default {value!r} is none of its choices")
        return min(numbers, key=lambda c: (abs(c - value), c))
    return type(value)(min(max(value, p.low), p.high))


def _record_budget(study: Study) -> None:
    s = study.load()
    want = {**study.budget.to_dict(), "space": study.space.digest()}
    have = s.user_attrs.get("budget")
    if have is None:
        moved: dict[str, Any] = {}
        defaults = default_values(study, moved)  # checked before anything is written
        s.set_user_attr("budget", want)
        s.set_user_attr("space", study.space.to_dict())
        if not s.get_trials(deepcopy=False):
            attrs = {"defaults": True, "moved": moved}
            s.enqueue_trial(defaults, user_attrs=attrs, skip_if_exists=True)
        return
    for key, value in want.items():
        if have.get(key, LEGACY_BUDGET.get(key)) != value:
            raise ValueError(
                f"{study.folder}: the study of {study.agent} was run with {key} = "
                f"{have.get(key)!r}; this command gives {value!r} (an equal budget needs the "
                "same settings: use them, or another --out)"
            )


# ---------------------------------------------------------------------------------- workers
def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _alive(worker: str | None) -> bool | None:
    """Whether the worker ``host:pid`` is running; None when it is on another host."""
    if not worker:
        return None
    host, _, pid = worker.rpartition(":")
    if host != socket.gethostname():
        return None
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError):
        return True
    return True


def recover(study_obj, agent_dir: Path) -> list[int]:
    """Fail every running trial whose worker is gone and queue its settings again; returns
    the numbers failed."""
    from optuna.trial import TrialState

    failed = []
    now = time.time()
    for t in study_obj.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        worker = t.user_attrs.get("worker")
        beat = t.user_attrs.get("heartbeat", t.datetime_start.timestamp())
        # gone: its process has ended (same host), it has not reported for too long (a worker
        # elsewhere, or a recycled process id), or it never said who runs it (killed between
        # asking for the trial and naming itself, a moment's work)
        unnamed = worker is None and now - beat > 60
        if not unnamed and _alive(worker) is not False and now - beat < STALE_AFTER_S:
            continue
        if _fail(study_obj, t, "interrupted"):
            failed.append(t.number)
            shutil.rmtree(agent_dir / "trials" / f"{t.number:04d}", ignore_errors=True)
    return failed


def _fail(study_obj, trial, why: str, requeue: bool = True) -> bool:
    """Mark ``trial`` failed (``why`` in its attributes) and queue its settings again unless
    ``requeue`` is False; False if another worker got there first."""
    from optuna.trial import TrialState

    storage = study_obj._storage
    try:
        storage.set_trial_user_attr(trial._trial_id, "failed", why)
        storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
    except Exception:  # already finished by another worker
        return False
    if not requeue:
        return True
    # a re-run of the defaults trial is the defaults trial
    kept = {k: trial.user_attrs[k] for k in ("defaults", "moved") if k in trial.user_attrs}
    study_obj.enqueue_trial(
        dict(trial.params), user_attrs={**kept, "retry_of": trial.number}, skip_if_exists=False
    )
    return True


def _counts(study_obj) -> dict[str, int]:
    out = {"complete": 0, "pruned": 0, "running": 0, "waiting": 0, "fail": 0}
    for t in study_obj.get_trials(deepcopy=False):
        out[t.state.name.lower()] = out.get(t.state.name.lower(), 0) + 1
    out["finished"] = out["complete"] + out["pruned"]
    return out


def work(study: Study, max_trials: int | None = None) -> int:
    """One worker: run trials until the study has ``study.trials`` finished ones (or this
    worker has run ``max_trials``); returns the number it ran."""
    with _terminate_as_interrupt():
        return _work(study, max_trials)


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (a scheduler's, or ``kill``) stops a worker as Ctrl-C does: its trial is marked
    interrupted and queued again, instead of waiting to be found stale. Either waits for a
    journal write under way (:func:`uavnav.experiments.storage.interrupt`)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _work(study: Study, max_trials: int | None) -> int:
    import optuna
    from optuna.trial import TrialState

    s = study.load()
    ran, salt = 0, 0
    wait = _Waiter()
    while max_trials is None or ran < max_trials:
        recover(s, study.agent_dir)
        n = _counts(s)
        if n["waiting"] == 0 and n["finished"] + n["running"] >= study.trials:
            break
        if n["waiting"] == 0 and stopped(study, s) is not None:
            if n["running"] == 0:
                break
            # a trial still running may raise the gain again and so reopen the search
            wait(f"the {n['running']} trial(s) other workers are running in the study of "
                 f"{study.agent}, which may reopen its search")  # fmt: skip
            continue
        s.sampler = make_sampler(study.budget, len(s.get_trials(deepcopy=False)) + salt)
        trial = s.ask()
        # what is drawn after asking (the random start-up trials, every independent draw) is
        # seeded by the trial's own number, which no other worker's trial has
        s.sampler = make_sampler(study.budget, trial.number + salt)
        trial.set_user_attr("worker", _worker_id())
        trial.set_user_attr("heartbeat", time.time())
        values = study.space.sample(trial)
        # workers asking at once may overshoot the budget or, from the same history, draw the
        # same settings: the later trial gives way, once every trial asked with it has drawn
        if trial.user_attrs.get("retry_of") is None and _others_running(s, trial):
            time.sleep(1.0)
        why = _give_way(s, trial, values, study.trials)
        if why:
            s._storage.set_trial_user_attr(trial._trial_id, "failed", why)
            s.tell(trial, state=TrialState.FAIL)
            salt = salt + 1 + os.getpid() % 9973
            continue
        try:
            result = run_trial(study, trial, values)
        except optuna.TrialPruned:
            s.tell(trial, state=TrialState.PRUNED)
        except KeyboardInterrupt:
            _fail(s, trial, "interrupted")  # queued again: the next run trains it
            raise
        except BaseException as exc:
            _fail(s, trial, f"error: {scrub(str(exc), study.storage_url)}", requeue=False)
            raise
        else:
            s.tell(trial, result)
        ran += 1
    return ran


def trial_score(trial, episodes: int) -> float:
    """A finished trial's score over the whole budget: a completed trial's value; a pruned one's
    area so far over the budget (no area after it stopped, a lower bound of what it would have
    scored)."""
    if trial.state.name == "COMPLETE":
        return float(trial.value)
    if not trial.intermediate_values:
        return 0.0
    step = max(trial.intermediate_values)
    return float(trial.intermediate_values[step]) * step / episodes


def finished_scores(study_obj, episodes: int) -> list[float]:
    """:func:`trial_score` of every finished trial, in trial order."""
    return [trial_score(t, episodes) for t in finished_trials(study_obj)]


def finished_trials(study_obj) -> list:
    """The completed and pruned trials, in trial order."""
    trials = study_obj.get_trials(deepcopy=False)
    return [t for t in trials if t.state.name in ("COMPLETE", "PRUNED")]


def stopped(study: Study, study_obj) -> dict[str, Any] | None:
    """The stopping rule's verdict on the finished trials (``docs/tuning.md``, "Protocol"):
    recorded in the study as ``stopped`` (rule, trials, gain) once it stops it; None while it
    goes on."""
    b = study.budget
    decision = stop_decision(
        finished_scores(study_obj, b.episodes),
        max_trials=study.trials,
        min_gain=b.min_gain,
        min_trials=b.min_trials,
    )
    record = decision.to_dict() if decision.stop else None
    if study_obj.user_attrs.get("stopped") != record:
        study_obj.set_user_attr("stopped", record)
    return record


def _others_running(study_obj, trial) -> bool:
    from optuna.trial import TrialState

    running = study_obj.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    return any(t.number != trial.number for t in running)


def _give_way(study_obj, trial, values: Mapping[str, Any], budget: int) -> str | None:
    """Why ``trial`` should not run: ``budget`` trials ahead of it already count, or an earlier
    live trial has the same settings; None when it runs."""
    from optuna.trial import TrialState

    live = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)
    ahead = [
        t for t in study_obj.get_trials(deepcopy=False)
        if t.number < trial.number and t.state in live
    ]  # fmt: skip
    if len(ahead) >= budget:
        return "surplus"
    if trial.user_attrs.get("retry_of") is None:
        for t in ahead:
            if t.params == dict(values):
                return f"duplicate of trial {t.number}"
    return None


class _Pruning:
    """The evaluation hook of a trial: collects every seed's evaluations, reports the score so
    far once all seeds have evaluated an episode, and stops the trial when the pruner says."""

    def __init__(self, trial, study: Study) -> None:
        self.trial, self.study = trial, study
        self.curves: dict[int, list[tuple[int, Evaluation]]] = {s: [] for s in study.budget.seeds}
        self.reported: set[int] = set()

    def __call__(self, seed: int, episode: int, env_steps: int, ev: Evaluation) -> None:
        import optuna

        self.curves[seed].append((episode, ev))
        self.trial.set_user_attr("heartbeat", time.time())
        if episode in self.reported or not all(
            any(e == episode for e, _ in c) for c in self.curves.values()
        ):
            return
        self.reported.add(episode)
        now = score(self.curves, episode)
        self.trial.report(now["value"], episode)
        if episode < self.study.budget.episodes and self.trial.should_prune():
            self._record(episode)
            raise optuna.TrialPruned(f"pruned at episode {episode}")

    def _record(self, until: int) -> dict[str, float]:
        result = score(self.curves, until)
        for key in ("success_auc", "final_success"):
            self.trial.set_user_attr(key, result[key])
        self.trial.set_user_attr("episodes", until)
        return result


def run_trial(study: Study, trial, values: Mapping[str, Any]) -> float:
    """Train the config of one trial's ``values`` on the tuning seeds; its score over the whole
    budget."""
    folder = study.agent_dir / "trials" / f"{trial.number:04d}"
    hook = _Pruning(trial, study)
    start = _core_seconds()
    try:
        _train(study.config(values), study.budget.seeds, folder, hook)
    finally:
        trial.set_user_attr("core_s", _core_seconds() - start)
    return hook._record(study.budget.episodes)["value"]


def _train(config: C.RunConfig, seeds: Sequence[int], folder: Path, hook) -> None:
    """Train ``config`` on ``seeds`` into ``folder/seed-S`` without TensorBoard; the logs stay,
    the checkpoints go (comparing trials needs no weights)."""
    outs = [folder / f"seed-{s}" for s in seeds]
    try:
        train_runs(config, seeds, outs, progress=False, tensorboard=False, on_evaluation=hook)
    finally:
        for out in outs:
            shutil.rmtree(out / "checkpoints", ignore_errors=True)


def _core_seconds() -> float:
    """CPU time of this process's threads and its waited-for children so far."""
    import resource  # POSIX only: imported where the core clock runs

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


# ---------------------------------------------------------------------------------- validation
def top_trials(study_obj, n: int = VALIDATED) -> list:
    """The ``n`` best completed trials of the search, best first (ties by final held-out
    success, then the earlier trial)."""
    from optuna.trial import TrialState

    done = study_obj.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    key = lambda t: (t.value, t.user_attrs.get("final_success", 0.0), -t.number)  # noqa: E731
    return sorted(done, key=key, reverse=True)[:n]


def validation_key(number: int) -> str:
    return f"validation:{number:04d}"


def validations(study_obj) -> dict[int, dict[str, Any]]:
    """Every trial re-scored on the validation seeds so far: ``{trial number: result}``."""
    return {
        int(k.split(":", 1)[1]): v
        for k, v in study_obj.user_attrs.items()
        if k.startswith("validation:")
    }


def _rescored_elsewhere(study_obj, number: int) -> bool:
    """Whether another live worker holds trial ``number``'s re-scoring (``validating:NNNN``,
    renewed at each of its evaluations)."""
    claim = study_obj.user_attrs.get(f"validating:{number:04d}")
    return bool(
        claim
        and claim["worker"] != _worker_id()
        and _alive(claim["worker"]) is not False
        and time.time() - claim["at"] < STALE_AFTER_S
    )


def validate_trial(study: Study, number: int) -> dict[str, Any] | None:
    """Train trial ``number``'s settings on the validation seeds for the budget, score it as a
    trial is scored, and record the result in the study (``validation:NNNN``); a trial already
    re-scored is not trained again, and one another live worker is re-scoring (its claim,
    ``validating:NNNN``, renewed at every evaluation) is left to it (None)."""
    s = study.load()
    done = validations(s)
    if number in done:
        return done[number]
    claim_key = f"validating:{number:04d}"
    if _rescored_elsewhere(s, number):
        return None

    def beat() -> None:
        s.set_user_attr(claim_key, {"worker": _worker_id(), "at": time.time()})

    beat()

    trial = s.get_trials(deepcopy=False)[number]
    seeds = study.budget.validation_seeds
    folder = study.agent_dir / "validation" / f"{number:04d}"
    shutil.rmtree(folder, ignore_errors=True)  # an interrupted re-scoring starts again
    curves: dict[int, list[tuple[int, Evaluation]]] = {x: [] for x in seeds}
    start = _core_seconds()

    def hook(seed: int, episode: int, env_steps: int, ev: Evaluation) -> None:
        curves[seed].append((episode, ev))
        beat()

    try:
        _train(study.config(trial.params), seeds, folder, hook)
    except BaseException:
        s.set_user_attr(claim_key, {"worker": _worker_id(), "at": 0.0})  # free for another
        raise
    result = {
        **score(curves, study.budget.episodes),
        "seeds": list(seeds),
        "core_s": _core_seconds() - start,
        "search_value": trial.value,
    }
    s.set_user_attr(validation_key(number), result)
    return result


def validate(study: Study, backend=None) -> dict[int, dict[str, Any]]:
    """Re-score the search's top :data:`VALIDATED` trials on the validation seeds (on
    ``backend``'s workers when given, side by side), waiting for those other live workers are
    re-scoring, so that the best a command reports is the final one; ``{trial number:
    result}``."""
    if not study.budget.validation_seeds:
        return {}
    wait = _Waiter()
    while True:
        s = study.load()
        missing = [t.number for t in top_trials(s) if t.number not in validations(s)]
        if not missing:
            return dict(validations(s))
        todo = [n for n in missing if not _rescored_elsewhere(s, n)]
        if backend is not None and len(todo) > 1:
            drive(backend, _validate_job, [(study, n) for n in todo])
        elif todo:
            for n in todo:
                validate_trial(study, n)
        else:  # other workers': their claims are renewed, or go stale when they die
            wait(f"the re-scoring of trial(s) {missing} of {study.agent}, run by other workers")


class _Waiter:
    """Sleeps :data:`WAIT_FOR_OTHERS_S` a call, saying what it waits for the first time."""

    def __init__(self) -> None:
        self.said = False

    def __call__(self, what: str) -> None:
        if not self.said:
            print(f"note: waiting for {what}", file=sys.stderr)
            self.said = True
        time.sleep(WAIT_FOR_OTHERS_S)


def _validate_job(job: tuple[Study, int]) -> dict[str, Any] | None:
    return validate_trial(*job)


# ---------------------------------------------------------------------------------- results
def best_trial(study_obj):
    """The chosen trial: of the search's top :data:`VALIDATED` trials, the best re-scored on
    the validation seeds once all of them are (ties by their search score); until then, or
    without validation seeds, the best of the search (ties by final held-out success)."""
    return _chosen(top_trials(study_obj), validations(study_obj))


def _chosen(top, checked: Mapping[int, Any]):
    """:func:`best_trial` of the search's top trials and the re-scorings so far."""
    if not top:
        return None
    if _rescored(top, checked):
        return max(top, key=lambda t: (checked[t.number]["value"], t.value, -t.number))
    return top[0]


def _rescored(top, checked: Mapping[int, Any]) -> bool:
    """Whether the choice is made on the validation seeds: every one of the top trials has
    been re-scored."""
    return bool(checked) and all(t.number in checked for t in top)


def best_toml(
    study: Study,
    trial,
    finished: int | None = None,
    validated: Mapping[str, Any] | None = None,
    study_stopped: bool = False,
) -> str:
    """``best.toml``: the chosen trial's settings as a config ``uavnav train --config`` reads;
    ``finished``: the trials finished so far (the header says when the study is not done,
    unless ``study_stopped`` by its stopping rule); ``validated``: the trial's re-scoring."""
    sections: dict[str, dict[str, Any]] = {"agent": {"name": study.agent}}
    for section, fields in study.base.items():
        if section in ("agent", "sb3", "env"):
            sections.setdefault(section, {}).update(fields)
    as_sections(trial.params, sections)
    done = study.trials if finished is None else finished
    whole = study_stopped or done >= study.trials
    of = f"{done} trials" if whole else f"{done} of {study.trials} trials so far"
    head = "Chosen from" if validated is not None else "The best of"
    lines = [
        f"# {head} {of} of `uavnav tune --agent {study.agent}`: trial "
        f"{trial.number}, score {trial.value:.4f}",
        f"# (held-out success area {trial.user_attrs.get('success_auc', float('nan')):.3f}, "
        f"final success {trial.user_attrs.get('final_success', float('nan')):.0%}; "
        f"{study.budget.episodes} episodes, seeds {list(study.budget.seeds)})",
    ]
    if validated is not None:
        lines.append(
            f"# chosen of the top {VALIDATED} by its score on validation seeds "
            f"{validated['seeds']}: {validated['value']:.4f} (success area "
            f"{validated['success_auc']:.3f}, final success {validated['final_success']:.0%})"
        )
    lines.append("")
    for section, fields in sections.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {C.toml_value(v)}" for k, v in fields.items()]
        lines.append("")
    return "\n".join(lines)


def write_best(study: Study, study_obj) -> Path | None:
    """Write ``AGENT/best.toml`` from the best finished trial of ``study_obj`` (the loaded
    study); None while no trial has completed."""
    trial = best_trial(study_obj)
    if trial is None:
        return None
    text = best_toml(
        study,
        trial,
        _counts(study_obj)["finished"],
        validations(study_obj).get(trial.number),
        study_obj.user_attrs.get("stopped") is not None,
    )
    C.build(tomllib.loads(text))  # what train --config will read
    path = study.agent_dir / "best.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
    return path


def study_summary(study_obj) -> dict[str, Any]:
    """An Optuna study's budget and results as plain values (the CLI, the progress bar and the
    report all read this): trials by state, episodes trained (each finished trial's last
    evaluated episode x the seeds), its trials' wall time, and the best trial."""
    n = _counts(study_obj)
    finished = finished_trials(study_obj)
    budget = study_obj.user_attrs.get("budget", {})
    top, checked = top_trials(study_obj), validations(study_obj)
    return {
        "agent": study_obj.study_name,
        "budget": budget,
        "finished": n["finished"],
        "complete": n["complete"],
        "pruned": n["pruned"],
        "failed": n["fail"],
        "running": n["running"] + n["waiting"],
        "episodes_trained": sum(t.last_step or 0 for t in finished)
        * (len(budget.get("seeds", [])) or 1),
        "wall_s": sum(
            (t.datetime_complete - t.datetime_start).total_seconds()
            for t in finished
            if t.datetime_complete and t.datetime_start
        ),
        "best": _chosen(top, checked),
        "core_s": sum(t.user_attrs.get("core_s", 0.0) for t in finished),
        "stopped": study_obj.user_attrs.get("stopped"),
        "validations": checked,
        "chosen_on_validation": _rescored(top, checked),
    }


def tune(study: Study, workers: int = 1, backend=None, progress: bool = True) -> dict[str, Any]:
    """Run ``study`` to its trial count on ``workers`` local processes (or ``backend``'s
    tasks), then write best.toml; returns :func:`study_summary`. The report of the folder is
    :func:`uavnav.experiments.tune_report.write_tuning_report`, which reads what this wrote."""
    backend = backend or LocalBackend(workers)
    s = study.load()  # one storage for the bar and the results (a journal is read on opening)
    bar = _Bar(study, s, progress)

    def run_workers() -> None:
        if backend.name == "local" and backend.slots == 1:
            _in_process(study, bar)
        else:
            drive(backend, work, [study] * backend.slots, on_tick=bar, interval=5.0)

    try:
        run_workers()
        wait = _Waiter()
        while True:  # the trials other workers still run end the search too: wait for them
            s = study.load()
            recover(s, study.agent_dir)  # a gone worker's trial: failed and queued again
            n = _counts(s)
            open_slots = n["finished"] + n["running"] < study.trials
            if n["waiting"] or (open_slots and stopped(study, s) is None):
                run_workers()  # trials queued again, or a search a late trial reopened
            elif n["running"]:
                bar(force=True)
                wait(
                    f"the {n['running']} trial(s) other workers are running in the study of "
                    f"{study.agent}"
                )
            else:
                break
    finally:
        bar.close()
    if stopped(study, s) is not None:  # the search is done
        validate(study, backend if backend.slots > 1 else None)
        s = study.load()  # the re-scorings were written by other workers or connections
    write_best(study, s)
    return study_summary(s)


def _in_process(study: Study, bar) -> None:
    while work(study, max_trials=1):
        bar()


class _Bar:
    """Finished trials of the study out of its budget, with the best score so far."""

    def __init__(self, study: Study, study_obj, enabled: bool) -> None:
        self.trials, self.study_obj = study.trials, study_obj
        self.bar = None
        self.last = 0.0
        if enabled:
            self.bar = tqdm(total=study.trials, desc=f"tune {study.agent}", unit="trial")
            self(force=True)

    def __call__(self, force: bool = False) -> None:
        if self.bar is None or (not force and time.monotonic() - self.last < 10):
            return
        self.last = time.monotonic()
        n = study_summary(self.study_obj)
        self.bar.n = min(n["finished"], self.trials)
        text = f"running {n['running']}, pruned {n['pruned']}"
        if n["best"] is not None:
            text += f", best {n['best'].value:.3f} (trial {n['best'].number})"
        self.bar.set_postfix_str(text, refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self(force=True)
            self.bar.close()


__all__ = [
    "Budget",
    "LatePruner",
    "default_values",
    "finished_scores",
    "finished_trials",
    "stopped",
    "top_trials",
    "trial_score",
    "validate",
    "validations",
    "RETURN_WEIGHT",
    "Study",
    "TUNING_EVAL_SEED",
    "best_trial",
    "curve_area",
    "prepare",
    "recover",
    "return_fraction",
    "run_trial",
    "score",
    "study_summary",
    "tune",
    "work",
]
