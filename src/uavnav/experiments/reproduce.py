"""``uavnav reproduce``: the paper's experiment (agents x seeds x episodes) in one command.

A preset is a TOML file (``uavnav/configs/NAME.toml`` or any path) with a ``[reproduce]``
table (``agents``, ``seeds``, ``episodes``) and optional ``[env]``, ``[agent]``, ``[train]``
tables applied to every agent (each agent's own SPEC defaults fill the rest) and
``[agent_overrides.NAME]`` tables for one agent only.

The folder it writes::

    DIR/reproduce.json              what ran, when, with which versions, on which machine
    DIR/runs/AGENT/seed-S/          one ordinary run folder per (agent, seed)
    DIR/report.md, DIR/figures/     the report, rebuilt by ``uavnav plot DIR`` from the runs

Rerunning the same command on the same folder skips finished runs (those with a
``summary.json``) and continues unfinished ones from their last resume checkpoint
(``checkpoints/resume.pt``; bit-identical to an uninterrupted run); a run killed before its
first checkpoint starts again from episode 1.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from uavnav import config as C
from uavnav.files import atomic_write_text

PRESET_DIR = Path(__file__).resolve().parent.parent / "configs"
SHORT = {"dqn": "D", "double_dqn": "DD", "noisy_dqn": "N", "improved_noisy_dqn": "I"}
RUN_FILES = ("metrics.csv", "evaluations.csv", "summary.json", "config.toml")


@dataclass(frozen=True)
class Preset:
    name: str
    agents: tuple[str, ...]
    seeds: tuple[int, ...]
    episodes: int
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    agent_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)

    def config(self, agent: str, overrides: Sequence[str] = ()) -> C.RunConfig:
        """The resolved config of one agent (train.seed is set per run)."""
        data = {k: dict(v) for k, v in self.sections.items()}
        data.setdefault("agent", {}).update(self.agent_overrides.get(agent, {}))
        data.setdefault("train", {})["episodes"] = self.episodes
        return C.build(data, list(overrides), agent=agent)


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def load_preset(
    name: str,
    seeds: Sequence[int] | None = None,
    episodes: int | None = None,
    agents: Sequence[str] | None = None,
) -> Preset:
    """A preset by name (bundled) or path, with optional replacements of its run plan."""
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
    unknown = set(plan) - {"agents", "seeds", "episodes"}
    if unknown:
        raise ValueError(f"preset {path}: unknown reproduce field(s) {', '.join(sorted(unknown))}")
    overrides = data.pop("agent_overrides", {})
    plan_agents = tuple(agents if agents is not None else plan.get("agents", C.AGENT_NAMES))
    plan_seeds = tuple(int(s) for s in (seeds if seeds is not None else plan.get("seeds", [0])))
    plan_episodes = int(episodes if episodes is not None else plan.get("episodes", 5000))
    for agent in plan_agents:
        if agent not in C.AGENT_NAMES:
            raise ValueError(
                f"reproduce.agents: unknown agent {agent!r} (valid: {', '.join(C.AGENT_NAMES)})"
            )
    for agent in overrides:
        if agent not in C.AGENT_NAMES:
            raise ValueError(f"agent_overrides.{agent}: unknown agent")
    if not plan_seeds or len(set(plan_seeds)) != len(plan_seeds) or min(plan_seeds) < 0:
        raise ValueError(
            f"reproduce.seeds: expected distinct non-negative seeds, got {list(plan_seeds)}"
        )
    if plan_episodes < 1:
        raise ValueError(f"reproduce.episodes: must be at least 1, got {plan_episodes}")
    preset = Preset(path.stem, plan_agents, plan_seeds, plan_episodes, data, overrides)
    for agent in plan_agents:
        preset.config(agent)  # validate every agent's config now, not in a worker later
    return preset


def run_dir(folder: Path, agent: str, seed: int) -> Path:
    return folder / "runs" / agent / f"seed-{seed}"


def is_finished(run: Path) -> bool:
    return (run / "summary.json").is_file()


@dataclass(frozen=True)
class Job:
    agent: str
    seeds: tuple[int, ...]
    config: dict[str, Any]
    outs: tuple[str, ...]
    resume: bool = False
    """Continue one run from its resume checkpoint (single-seed loop)."""


def is_resumable(run: Path) -> bool:
    from uavnav.train import RESUME_FILE

    return not is_finished(run) and (run / "checkpoints" / RESUME_FILE).is_file()


def plan_jobs(
    folder: Path, preset: Preset, workers: int, overrides: Sequence[str] = ()
) -> list[Job]:
    """The unfinished (agent, seed) runs as jobs: each agent's seeds trained together by the
    batched trainer, split into enough jobs to keep ``workers`` processes busy. Slowest
    agents first."""
    slow_first = sorted(preset.agents, key=lambda a: ("noisy" not in a, preset.agents.index(a)))
    jobs: list[Job] = []
    todo: dict[str, list[int]] = {}
    for agent in slow_first:
        cfg = preset.config(agent, overrides).to_dict()
        todo[agent] = []
        for seed in preset.seeds:
            run = run_dir(folder, agent, seed)
            if is_resumable(run):  # interrupted: goes on where it stopped, a job of its own
                jobs.append(Job(agent, (seed,), cfg, (str(run),), resume=True))
            elif not is_finished(run):
                todo[agent].append(seed)
    n_agents = max(1, sum(1 for seeds in todo.values() if seeds))
    split = max(1, -(-workers // n_agents))
    for agent in slow_first:
        seeds = todo[agent]
        if not seeds:
            continue
        cfg = preset.config(agent, overrides).to_dict()
        chunks = [seeds[i::split] for i in range(min(split, len(seeds)))]
        for chunk in chunks:
            outs = tuple(str(run_dir(folder, agent, s)) for s in chunk)
            jobs.append(Job(agent, tuple(chunk), cfg, outs))
    return jobs


def _run_job(job: Job) -> str:
    """Worker: train one job's seeds (one process, one torch thread)."""
    from uavnav.train_batched import train_seeds

    if job.resume:
        from uavnav.train import train

        cfg = C.build(C.load_toml(Path(job.outs[0]) / "config.toml"))
        train(cfg, job.outs[0], progress=False, resume=True)
        return job.agent
    for out in job.outs:  # a run without a resume checkpoint starts again from episode 1
        for name in RUN_FILES:
            (Path(out) / name).unlink(missing_ok=True)
    if len(job.seeds) == 1:
        from uavnav.train import train

        data = {k: dict(v) for k, v in job.config.items()}
        data["train"]["seed"] = job.seeds[0]
        train(C.build(data, agent=job.agent), job.outs[0], progress=False)
    else:
        cfg = C.build(job.config, agent=job.agent)
        train_seeds(cfg, list(job.seeds), [Path(o) for o in job.outs], progress=False)
    return job.agent


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("uavnav", "torch", "numpy", "gymnasium", "matplotlib", "tensorboard", "rliable"):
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


def _episodes_done(run: Path) -> int:
    try:
        with open(run / "metrics.csv", "rb") as fh:
            return max(sum(1 for _ in fh) - 1, 0)
    except FileNotFoundError:
        return 0


def reproduce(
    folder: str | os.PathLike,
    preset: Preset,
    workers: int | None = None,
    command: str = "",
    overrides: Sequence[str] = (),
    progress: bool = True,
    report: bool = True,
    on_progress: Callable[[str], None] | None = None,
) -> Path:
    """Run every unfinished (agent, seed) of ``preset`` into ``folder``, then the report."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"--workers: must be at least 1, got {workers}")
    meta_path = folder / "reproduce.json"
    previous = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    if previous and previous.get("preset") != preset.name:
        raise ValueError(
            f"{folder}: holds a reproduction of preset {previous.get('preset')!r}, "
            f"not {preset.name!r}; choose another --out"
        )
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    meta = {
        "command": command,
        "preset": preset.name,
        "agents": list(preset.agents),
        "seeds": list(preset.seeds),
        "episodes": preset.episodes,
        "overrides": list(overrides),
        "started": previous.get("started", started),
        "finished": None,
        "wall_time_s": float(previous.get("wall_time_s", 0.0)),
        "versions": versions(),
        "machine": machine(),
    }
    atomic_write_text(meta_path, json.dumps(meta, indent=2) + "\n")
    jobs = plan_jobs(folder, preset, workers, overrides)
    runs = [run_dir(folder, a, s) for a in preset.agents for s in preset.seeds]
    total = len(runs) * preset.episodes
    t0 = time.perf_counter()
    if jobs:
        _run_pool(jobs, workers, runs, total, preset.episodes, progress, on_progress)
    meta["wall_time_s"] += time.perf_counter() - t0
    meta["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    atomic_write_text(meta_path, json.dumps(meta, indent=2) + "\n")
    if report:
        from uavnav.experiments.report import write_report

        return write_report(folder)
    return folder


def _run_pool(
    jobs: list[Job],
    workers: int,
    runs: list[Path],
    total: int,
    episodes: int,
    progress: bool,
    on_progress,
) -> None:
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="ep", desc="reproduce", dynamic_ncols=True)
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        pending = {pool.submit(_run_job, job) for job in jobs}
        try:
            while pending:
                done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                for future in done:
                    future.result()  # a failed run stops the reproduction with its error
                counts = [_episodes_done(r) for r in runs]
                finished = sum(1 for r in runs if is_finished(r))
                running = [(r, c) for r, c in zip(runs, counts, strict=True) if 0 < c < episodes]
                line = f"runs done {finished}/{len(runs)}; " + " ".join(
                    f"{r.parent.name}/{r.name}:{c}" for r, c in running
                )
                if bar is not None:
                    bar.n = min(sum(counts), total)
                    # the episode each running run is at, e.g. "I0:812" = improved, seed 0
                    now = " ".join(
                        f"{SHORT.get(r.parent.name, r.parent.name)}"
                        f"{r.name.removeprefix('seed-')}:{c}"
                        for r, c in running
                    )
                    bar.set_postfix_str(f"runs done {finished}/{len(runs)} {now}", refresh=False)
                    bar.refresh()
                if on_progress is not None:
                    on_progress(line)
        except BaseException:
            for future in pending:
                future.cancel()
            raise
        finally:
            if bar is not None:
                bar.close()
