"""Finding and reading a reproduction folder: reproduce.json, its run folders and their configs."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavnav import config as C

DQN, DOUBLE, NOISY, IMPROVED = "dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn"
PAPER_AGENTS = (DQN, DOUBLE, NOISY, IMPROVED)
LABELS = {
    DQN: "DQN",
    DOUBLE: "Double DQN",
    NOISY: "NoisyNet DQN",
    IMPROVED: "Improved Noisy DQN",
    "sb3_ppo": "PPO (SB3)",
    "sb3_dqn": "DQN (SB3)",
    "sb3_qrdqn": "QR-DQN (sb3-contrib)",
}


def label(agent: str) -> str:
    return LABELS.get(agent, agent)


@dataclass(frozen=True)
class Run:
    """One (agent, seed) of the plan, as found in its run folder."""

    agent: str
    seed: int
    path: Path
    state: str
    """finished (summary.json present), unfinished (folder without it) or missing."""
    episodes_done: int

    @property
    def finished(self) -> bool:
        return self.state == "finished"


@dataclass(frozen=True)
class Reproduction:
    """What a reproduction folder holds: reproduce.json and the state of every run."""

    folder: Path
    meta: dict[str, Any]
    agents: tuple[str, ...]
    """The run groups (folders under runs/): agent names in an ordinary reproduction."""
    seeds: tuple[int, ...]
    runs: tuple[Run, ...]
    kind: str = "reproduce"
    """reproduce, ablation or sweep (reproduce.json's ``kind``)."""
    reference: str | None = None
    groups: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Group -> its recorded ``agent``, ``set`` and ``removes`` (reproduce.json's ``groups``)."""

    def runs_of(self, agent: str, finished: bool = True) -> list[Run]:
        return [r for r in self.runs if r.agent == agent and (r.finished or not finished)]

    @property
    def variants(self) -> bool:
        """Whether the groups are variants (an ablation or a sweep), not the paper's agents."""
        return self.kind in ("ablation", "sweep")


def read_reproduction(folder: str | os.PathLike) -> Reproduction:
    """The plan from reproduce.json (if any) joined with the run folders under runs/."""
    folder = Path(folder)
    meta_path = folder / "reproduce.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    runs_dir = folder / "runs"
    recorded = meta.get("groups") or {}
    agents = list(recorded) if recorded else list(meta.get("agents", []))
    found = sorted(p.name for p in runs_dir.iterdir() if p.is_dir()) if runs_dir.is_dir() else []
    agents += [a for a in sorted(found, key=_paper_order) if a not in agents]
    seeds = [int(s) for s in meta.get("seeds", [])]
    extra = set()  # seeds found only under runs/: after the planned ones, in numeric order
    for agent in found:
        for p in (runs_dir / agent).glob("seed-*"):
            suffix = p.name.removeprefix("seed-")
            if p.is_dir() and suffix.isdigit() and int(suffix) not in seeds:
                extra.add(int(suffix))
    seeds += sorted(extra)
    runs = []
    for agent in agents:
        for seed in seeds:
            path = runs_dir / agent / f"seed-{seed}"
            if (path / "summary.json").is_file():
                state = "finished"
            elif path.is_dir():
                state = "unfinished"
            else:
                state = "missing"
            runs.append(Run(agent, seed, path, state, count_rows(path / "metrics.csv")))
    kind = meta.get("kind", "reproduce")
    groups = {name: dict(recorded.get(name) or {}) for name in agents}
    for name, info in groups.items():
        info.setdefault("agent", name if name in PAPER_AGENTS else None)
        info.setdefault("set", [])
        info.setdefault("removes", None)
    return Reproduction(
        folder,
        meta,
        tuple(agents),
        tuple(seeds),
        tuple(runs),
        kind if kind in ("reproduce", "ablation", "sweep") else "reproduce",
        meta.get("reference"),
        groups,
    )


def _paper_order(agent: str) -> tuple[int, str]:
    return (PAPER_AGENTS.index(agent) if agent in PAPER_AGENTS else len(PAPER_AGENTS), agent)


def count_rows(path: Path) -> int:
    """The data rows of a CSV file with a header line (0 if it does not exist)."""
    try:
        with open(path, "rb") as fh:
            return max(sum(1 for _ in fh) - 1, 0)
    except FileNotFoundError:
        return 0


def _load_config(run: Path):
    return C.build(C.load_toml(run / "config.toml"))


def flat_config(config: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A config's ``{section: {field: value}}`` as ``{"section.field": value}``."""
    return {f"{sec}.{k}": v for sec, fields in config.items() for k, v in fields.items()}


def _seed_differences(rep: Reproduction, agent: str) -> list[str]:
    """``section.field`` names whose values differ between the agent's recorded configs."""
    flat: list[dict[str, Any]] = []
    for run in rep.runs_of(agent, finished=False):
        if (run.path / "config.toml").is_file():
            flat.append(flat_config(_load_config(run.path).to_dict()))
    keys = sorted({k for f in flat for k in f})
    return [k for k in keys if len({repr(f.get(k)) for f in flat}) > 1]
