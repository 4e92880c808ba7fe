"""``uavnav reproduce``: the runs of a preset (agents, or variant groups, x seeds x episodes)
into one folder, then its report.

The preset format, the folder it writes and how a rerun continues (finished runs skipped,
unfinished ones resumed) are in ``docs/reproducing.md``. The runs go to a backend
(:mod:`uavnav.experiments.backends`): local worker processes, or Ray tasks.
"""

from __future__ import annotations

import json
import os
import platform
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from tqdm import tqdm

from uavnav import config as C
from uavnav.api.runs import train_runs
from uavnav.baselines.sb3 import require_sb3, restart_notice
from uavnav.experiments.backends import Backend, LocalBackend, drive
from uavnav.experiments.presets import PRESET_DIR, preset_names
from uavnav.experiments.report import write_report
from uavnav.experiments.report.load import count_rows
from uavnav.files import atomic_write_text, json_text
from uavnav.training.runfolder import RESUME_FILE

SHORT = {
    "dqn": "D",
    "double_dqn": "DD",
    "noisy_dqn": "N",
    "improved_noisy_dqn": "I",
    "sb3_ppo": "SP",
    "sb3_dqn": "SD",
    "sb3_qrdqn": "SQ",
}
RUN_FILES = ("metrics.csv", "evaluations.csv", "summary.json", "config.toml")


KINDS = ("reproduce", "ablation", "sweep")
"""reproduce: the paper's agents, judged by its claims; ablation: variants compared with a
reference group; sweep: variants ranked (or compared with a reference, if one is named)."""
GROUP_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.,=+-]*")
"""A group name is a folder name: letters, digits and ``_ . , = + -``."""
NOT_PER_GROUP = {
    "agent.name": "the group's agent",
    "train.seed": "the plan's seeds",
    "train.episodes": "the plan's episodes",
}
"""Fields a group's own settings may not set, and what sets them instead."""


@dataclass(frozen=True)
class Group:
    """One run group: the folder ``runs/NAME/``, one agent with its own settings."""

    name: str
    agent: str
    """One of the agents (``uavnav.config.AGENT_NAMES``); its defaults fill what the settings
    leave open."""
    set: tuple[str, ...] = ()
    """``section.field=value`` overrides of this group only, applied last."""
    removes: str | None = None
    """For an ablation variant: what it removes from the reference group, in plain words."""

    def to_dict(self) -> dict[str, Any]:
        return {"agent": self.agent, "set": list(self.set), "removes": self.removes}


@dataclass(frozen=True)
class Preset:
    name: str
    groups: tuple[Group, ...]
    seeds: tuple[int, ...]
    episodes: int
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    agent_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    kind: str = "reproduce"
    reference: str | None = None
    """The group the others are compared with (ablations); None: none."""
    agent_configs: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    """Agent -> the ``[agent]``/``[sb3]`` tables of its config file (``reproduce.configs``)."""
    about: str = ""
    """``reproduce.about``: what the plan is, in one line (the heading of the comparison when
    the reproduction is kept inside another's folder)."""

    @property
    def names(self) -> tuple[str, ...]:
        """The group names (the folders under runs/), in the preset's order."""
        return tuple(g.name for g in self.groups)

    @property
    def agents(self) -> tuple[str, ...]:
        """The distinct agents of the groups, in order (an ordinary preset: its groups)."""
        return tuple(dict.fromkeys(g.agent for g in self.groups))

    def group(self, name: str) -> Group:
        for g in self.groups:
            if g.name == name:
                return g
        raise ValueError(f"preset {self.name}: no group {name!r} (groups: {', '.join(self.names)})")

    def config(self, group: str, overrides: Sequence[str] = ()) -> C.RunConfig:
        """The resolved config of one group (train.seed is set per run): the preset's tables,
        its agent's overrides, ``overrides`` (``--set``), then the group's own settings."""
        g = self.group(group)
        data = {k: dict(v) for k, v in self.sections.items()}
        for section, fields in self.agent_configs.get(g.agent, {}).items():
            data.setdefault(section, {}).update(fields)
        data.setdefault("agent", {}).update(self.agent_overrides.get(g.agent, {}))
        data.setdefault("train", {})["episodes"] = self.episodes
        return C.build(data, [*overrides, *g.set], agent=g.agent)


def check_group_name(name: str, where: str) -> None:
    if not isinstance(name, str) or not GROUP_NAME.fullmatch(name) or len(name) > 200:
        raise ValueError(
            f"{where}: {name!r} is not a usable folder name (letters, digits and _ . , = + -, "
            "starting with a letter or digit, at most 200 characters)"
        )


def check_group_settings(items: Any, where: str) -> tuple[str, ...]:
    """A group's ``set`` list, each item a valid ``section.field=value`` it may set."""
    if not isinstance(items, list) or not all(isinstance(i, str) for i in items):
        raise ValueError(f'{where}: expected a list of "section.field=value" strings')
    for item in items:
        section, name, _ = C.parse_override(item)
        key = f"{section}.{name}"
        if key in NOT_PER_GROUP:
            raise ValueError(f"{where}: {key} is set by {NOT_PER_GROUP[key]}, not here")
    return tuple(items)


def _variant_groups(variants: Any, path: Path) -> tuple[Group, ...]:
    if not isinstance(variants, dict) or not variants:
        raise ValueError(f"preset {path}: [variants] needs at least one [variants.NAME] table")
    groups = []
    for name, table in variants.items():
        where = f"variants.{name}"
        check_group_name(name, where)
        if not isinstance(table, dict):
            raise ValueError(f"{where}: expected a table with agent, set, removes")
        unknown = set(table) - {"agent", "set", "removes"}
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
        agent = table.get("agent")
        C.check_agent(agent, f"{where}.agent")
        removes = table.get("removes")
        if removes is not None and not (isinstance(removes, str) and removes.strip()):
            raise ValueError(f"{where}.removes: expected a description, got {removes!r}")
        groups.append(
            Group(name, agent, check_group_settings(table.get("set", []), where), removes)
        )
    return tuple(groups)


def load_preset(
    name: str,
    seeds: Sequence[int] | None = None,
    episodes: int | None = None,
    agents: Sequence[str] | None = None,
) -> Preset:
    """A preset by name (bundled) or path, with optional replacements of its run plan
    (``agents``: the agents of an ordinary preset, or some of a variant preset's groups)."""
    path = Path(name)
    if not (path.suffix == ".toml" and path.is_file()):
        path = PRESET_DIR / f"{name}.toml"
        if not path.is_file():
            raise ValueError(
                f"--preset {name!r}: no such preset (bundled: "
                f"{', '.join(preset_names())}; or give a .toml file)"
            )
    data = C.load_toml(path)
    plan = data.pop("reproduce", None)
    if not isinstance(plan, dict):
        raise ValueError(f"preset {path}: needs a [reproduce] table with agents, seeds, episodes")
    unknown = set(plan) - {"agents", "seeds", "episodes", "reference", "kind", "configs", "about"}
    if unknown:
        raise ValueError(f"preset {path}: unknown reproduce field(s) {', '.join(sorted(unknown))}")
    overrides = data.pop("agent_overrides", {})
    variants = data.pop("variants", None)
    plan_seeds = tuple(int(s) for s in (seeds if seeds is not None else plan.get("seeds", [0])))
    plan_episodes = int(episodes if episodes is not None else plan.get("episodes", 5000))
    reference = plan.get("reference")
    if variants is not None:
        if "agents" in plan:
            raise ValueError(
                f"preset {path}: reproduce.agents and [variants] exclude each other "
                "(a variant names its agent)"
            )
        groups = _variant_groups(variants, path)
        if agents is not None:
            chosen = list(agents)
            for n in chosen:
                if n not in {g.name for g in groups}:
                    raise ValueError(
                        f"--agents: {n!r} is not a group of preset {path.stem} "
                        f"(groups: {', '.join(g.name for g in groups)})"
                    )
            if reference is not None and reference not in chosen:
                raise ValueError(f"--agents: must keep the reference group {reference!r}")
            groups = tuple(g for g in groups if g.name in chosen)
    else:
        plan_agents = tuple(agents if agents is not None else plan.get("agents", C.PAPER_AGENTS))
        for agent in plan_agents:
            C.check_agent(agent, "reproduce.agents")
        if len(set(plan_agents)) != len(plan_agents):
            raise ValueError(f"reproduce.agents: each agent once, got {list(plan_agents)}")
        groups = tuple(Group(a, a) for a in plan_agents)
    for agent in overrides:
        C.check_agent(agent, f"agent_overrides.{agent}")
    if not plan_seeds or len(set(plan_seeds)) != len(plan_seeds) or min(plan_seeds) < 0:
        raise ValueError(
            f"reproduce.seeds: expected distinct non-negative seeds, got {list(plan_seeds)}"
        )
    if plan_episodes < 1:
        raise ValueError(f"reproduce.episodes: must be at least 1, got {plan_episodes}")
    default_kind = "reproduce" if variants is None else ("ablation" if reference else "sweep")
    kind = plan.get("kind", default_kind)
    configs = _agent_configs(plan.get("configs", {}), path)
    about = plan.get("about", "")
    if not isinstance(about, str):
        raise ValueError(f"preset {path}: reproduce.about must be a line of text")
    preset = Preset(
        path.stem,
        groups,
        plan_seeds,
        plan_episodes,
        data,
        overrides,
        kind,
        reference,
        configs,
        about.strip(),
    )
    check_plan(preset, where=f"preset {path}")
    return preset


def _agent_configs(configs: Any, path: Path) -> dict[str, dict[str, dict[str, Any]]]:
    """``reproduce.configs``: agent -> the [agent]/[sb3] tables of its file (relative to the
    preset); a file may hold only those tables (the env and the run are the preset's)."""
    if not isinstance(configs, dict):
        raise ValueError(f'preset {path}: reproduce.configs must be a table {{ dqn = "FILE" }}')
    out = {}
    for agent, file in configs.items():
        where = f"preset {path}: reproduce.configs.{agent}"
        C.check_agent(agent, where)
        if not isinstance(file, str):
            raise ValueError(f"{where}: expected a file name, got {file!r}")
        data = C.load_toml(path.parent / file)
        other = set(data) - {"agent", "sb3"}
        if other:
            raise ValueError(
                f"{where}: {file} may hold only [agent] and [sb3] tables, not "
                f"[{sorted(other)[0]}] (the env and the run are the preset's)"
            )
        tables = {section: dict(fields) for section, fields in data.items()}
        name = tables.get("agent", {}).pop("name", agent)
        if name != agent:
            raise ValueError(f"{where}: {file} is a config of {name!r}, not of {agent!r}")
        out[agent] = tables
    return out


def check_plan(preset: Preset, overrides: Sequence[str] = (), where: str = "") -> None:
    """Every group's config resolves (checked now, not in a worker later); kind and
    reference agree. Errors name the group."""
    prefix = f"{where}: " if where else ""
    if preset.kind not in KINDS:
        raise ValueError(f"{prefix}reproduce.kind: must be one of {', '.join(KINDS)}")
    if preset.kind == "ablation" and preset.reference is None:
        raise ValueError(f"{prefix}reproduce.reference: an ablation needs a reference group")
    if preset.reference is not None and preset.reference not in preset.names:
        raise ValueError(
            f"{prefix}reproduce.reference: {preset.reference!r} is not one of the groups "
            f"({', '.join(preset.names)})"
        )
    if len(set(preset.names)) != len(preset.names):
        raise ValueError(f"{prefix}group names must be distinct, got {list(preset.names)}")
    ordinary = all(g.name == g.agent and not g.set for g in preset.groups)
    for g in preset.groups:
        try:
            preset.config(g.name, overrides)
        except (ValueError, TypeError) as exc:
            if ordinary:
                raise
            raise type(exc)(f"group {g.name}: {exc}") from None


def run_dir(folder: Path, group: str, seed: int) -> Path:
    return folder / "runs" / group / f"seed-{seed}"


def is_finished(run: Path) -> bool:
    return (run / "summary.json").is_file()


@dataclass(frozen=True)
class Job:
    group: str
    """The run group (the folder under runs/)."""
    agent: str
    """The group's agent: the name its config is built with."""
    seeds: tuple[int, ...]
    config: dict[str, Any]
    outs: tuple[str, ...]
    resume: bool = False
    """Continue the runs from their resume checkpoints."""


def is_resumable(run: Path) -> bool:
    return not is_finished(run) and (run / "checkpoints" / RESUME_FILE).is_file()


def check_run_config(run: Path, expected: dict[str, Any], seed: int) -> None:
    """Refuse a finished or resumable run whose ``config.toml`` differs from the plan's (it
    would be skipped, or continued, as if it were this plan's run): one line naming the first
    field that differs. Fields added since the run was made take their defaults."""
    try:
        have = C.build(C.load_toml(run / "config.toml")).to_dict()
    except FileNotFoundError:
        raise ValueError(f"{run}: holds a run without its config.toml; remove it") from None
    want = {section: dict(fields) for section, fields in expected.items()}
    want["train"]["seed"] = seed
    for section, fields in want.items():
        for key, value in fields.items():
            old = have.get(section, {}).get(key)
            if old != value:
                raise ValueError(
                    f"{run}: was run with {section}.{key} = {old!r}, this plan has {value!r}; "
                    "choose another --out (or remove that run)"
                )


#: wall time of an agent's stacked seeds relative to the Improved agent's, from the paper
#: preset's measured per-agent times (bench/README.md, paper preset). ``plan_jobs`` starts the
#: longest first, so that on 2 workers the preset ends after Improved + DQN rather than
#: Improved + Double. Unknown agents count as slowest.
AGENT_COST = {"improved_noisy_dqn": 1.0, "noisy_dqn": 0.88, "double_dqn": 0.54, "dqn": 0.48}


def plan_jobs(
    folder: Path, preset: Preset, workers: int, overrides: Sequence[str] = ()
) -> list[Job]:
    """The unfinished (group, seed) runs as jobs: each group's seeds trained together by the
    batched trainer, split into enough jobs to keep ``workers`` processes busy; an SB3
    baseline's seeds, which gain nothing from sharing a process, one job each. The slowest
    agents' groups first (:data:`AGENT_COST`; longest first, so the last jobs are short)."""
    order = list(preset.groups)
    slow_first = sorted(order, key=lambda g: (-AGENT_COST.get(g.agent, 1.0), order.index(g)))
    jobs: list[Job] = []
    todo: dict[str, list[int]] = {}
    resumed: dict[str, list[int]] = {}
    configs = {g.name: preset.config(g.name, overrides).to_dict() for g in slow_first}
    for g in slow_first:
        todo[g.name] = []
        for seed in preset.seeds:
            run = run_dir(folder, g.name, seed)
            if is_finished(run) or is_resumable(run):
                check_run_config(run, configs[g.name], seed)
            if is_resumable(run):  # interrupted: goes on where it stopped
                resumed.setdefault(g.name, []).append(seed)
            elif not is_finished(run):
                todo[g.name].append(seed)
        if g.name in resumed:  # one job: the seeds of one stack go on together
            seeds = tuple(resumed[g.name])
            outs = tuple(str(run_dir(folder, g.name, s)) for s in seeds)
            jobs.append(Job(g.name, g.agent, seeds, configs[g.name], outs, True))
    n_groups = max(1, sum(1 for seeds in todo.values() if seeds))
    split = max(1, -(-workers // n_groups))
    for g in slow_first:
        seeds = todo[g.name]
        if not seeds:
            continue
        n_chunks = min(split, len(seeds)) if C.stacks_seeds(g.agent) else len(seeds)
        chunks = [seeds[i::n_chunks] for i in range(n_chunks)]
        for chunk in chunks:
            outs = tuple(str(run_dir(folder, g.name, s)) for s in chunk)
            jobs.append(Job(g.name, g.agent, tuple(chunk), configs[g.name], outs))
    return jobs


def _run_job(job: Job) -> str:
    """Worker: train one job's seeds (one process, one torch thread); returns its group."""
    if job.resume:  # the seeds' resume points say which of them go on stacked together
        cfg = C.build(C.load_toml(Path(job.outs[0]) / "config.toml"))
        train_runs(cfg, job.seeds, [Path(o) for o in job.outs], progress=False, resume=True)
        return job.group
    for out in job.outs:  # a run without a resume checkpoint starts again from episode 1
        if C.is_sb3(job.agent) and (Path(out) / "metrics.csv").is_file():
            restart_notice(out)  # an SB3 run never has one
        for name in RUN_FILES:
            (Path(out) / name).unlink(missing_ok=True)
    cfg = C.build(job.config, agent=job.agent)
    train_runs(cfg, job.seeds, [Path(o) for o in job.outs], progress=False)
    return job.group


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in (
        "uavnav",
        "torch",
        "numpy",
        "gymnasium",
        "matplotlib",
        "tensorboard",
        "rliable",
        "ray",
        "stable-baselines3",
        "sb3-contrib",
    ):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": sys.version.split()[0],
    }


def _check_folder(folder: Path, previous: dict[str, Any], preset: Preset) -> None:
    """Refuse a folder that holds another preset's runs, or a group of the same name run
    with other settings (its finished runs would be skipped as if they were this one's)."""
    if previous and previous.get("preset") != preset.name:
        raise ValueError(
            f"{folder}: holds a reproduction of preset {previous.get('preset')!r}, "
            f"not {preset.name!r}; choose another --out"
        )
    before = previous.get("groups") or {}
    for g in preset.groups:
        old = before.get(g.name)
        if old is not None and (old.get("agent"), list(old.get("set", []))) != (
            g.agent,
            list(g.set),
        ):
            raise ValueError(
                f"{folder}: group {g.name} was run as {old.get('agent')} with settings "
                f"{old.get('set', [])}, not {g.agent} with {list(g.set)}; choose another --out"
            )


def reproduce(
    folder: str | os.PathLike,
    preset: Preset,
    workers: int | None = None,
    command: str = "",
    overrides: Sequence[str] = (),
    progress: bool = True,
    report: bool = True,
    on_progress: Callable[[str], None] | None = None,
    backend: Backend | None = None,
) -> Path:
    """Run every unfinished (group, seed) of ``preset`` into ``folder`` on ``backend`` (default:
    ``workers`` local processes, one per core), then write the report."""
    folder = Path(folder)
    backend = backend if backend is not None else LocalBackend(workers)
    folder.mkdir(parents=True, exist_ok=True)
    meta_path = folder / "reproduce.json"
    previous = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    _check_folder(folder, previous, preset)
    for agent in preset.agents:  # before any worker starts
        if C.is_sb3(agent):
            require_sb3(agent)
    started = datetime.now(UTC).isoformat(timespec="seconds")
    meta = {
        "command": command,
        "kind": preset.kind,
        "preset": preset.name,
        "about": preset.about,
        "agents": list(preset.agents),
        "groups": {g.name: g.to_dict() for g in preset.groups},
        "reference": preset.reference,
        "seeds": list(preset.seeds),
        "episodes": preset.episodes,
        "overrides": list(overrides),
        "backend": backend.name,
        "started": previous.get("started", started),
        "finished": None,
        "wall_time_s": float(previous.get("wall_time_s", 0.0)),
        "versions": versions(),
        "machine": machine(),
    }
    atomic_write_text(meta_path, json_text(meta))
    runs = [run_dir(folder, g, s) for g in preset.names for s in preset.seeds]
    t0 = time.perf_counter()
    try:
        if not all(is_finished(r) for r in runs):
            try:
                jobs = plan_jobs(folder, preset, backend.slots, overrides)
            except BaseException:
                backend.close()
                raise
            tick = _Progress(runs, preset.episodes, progress, on_progress, preset.kind)
            try:
                drive(backend, _run_job, jobs, tick)
            finally:
                tick.close()
        meta["finished"] = datetime.now(UTC).isoformat(timespec="seconds")
    finally:
        # an interrupted invocation's time counts too: the next one adds its own to it
        meta["wall_time_s"] += time.perf_counter() - t0
        atomic_write_text(meta_path, json_text(meta))
    if report:
        return write_report(folder)
    return folder


class _Progress:
    """The progress display, called about once a second while the jobs run: a tqdm bar of
    episodes over all runs (and ``on_progress(line)``), read from the run folders."""

    def __init__(
        self,
        runs: list[Path],
        episodes: int,
        bar: bool,
        on_progress: Callable[[str], None] | None,
        desc: str,
    ) -> None:
        self.runs, self.episodes, self.on_progress = runs, episodes, on_progress
        self.total = len(runs) * episodes
        self.bar = None
        if bar:
            self.bar = tqdm(total=self.total, unit="ep", desc=desc, dynamic_ncols=True)

    def __call__(self) -> None:
        runs, episodes = self.runs, self.episodes
        counts = [count_rows(r / "metrics.csv") for r in runs]
        finished = sum(1 for r in runs if is_finished(r))
        running = [(r, c) for r, c in zip(runs, counts, strict=True) if 0 < c < episodes]
        line = f"runs done {finished}/{len(runs)}; " + " ".join(
            f"{r.parent.name}/{r.name}:{c}" for r, c in running
        )
        if self.bar is not None:
            self.bar.n = min(sum(counts), self.total)
            # the episode each running run is at, e.g. "I0:812" = improved, seed 0
            now = " ".join(
                f"{SHORT.get(r.parent.name, r.parent.name)}{r.name.removeprefix('seed-')}:{c}"
                for r, c in running
            )
            self.bar.set_postfix_str(f"runs done {finished}/{len(runs)} {now}", refresh=False)
            self.bar.refresh()
        if self.on_progress is not None:
            self.on_progress(line)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
