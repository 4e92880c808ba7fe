"""Search spaces of ``uavnav tune``: one TOML file per agent (``uavnav/configs/spaces/``).

A space names the config fields a study samples, one table per field::

    # Search space of dqn for `uavnav tune`
    agent = "dqn"

    ["agent.lr"]
    float = [1e-5, 1e-2]
    log = true

    ["agent.target_update_every"]
    int = [500, 10000]
    log = true
    when = { "agent.target_update" = "hard" }

Each table gives exactly one of ``float = [low, high]``, ``int = [low, high]`` or
``choices = [...]``, optionally ``log = true`` or ``step = S``, and ``when``: sample the field
only when each named field sampled before it took the given value (or one of a list of values,
``when = { "agent.train_every" = [8, 16] }``); otherwise the field keeps its default. The env,
the run (``train``) and the agent's name stay fixed: a study compares settings of one agent on
the shipped task.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from uavnav import config as C

TUNABLE_SECTIONS = ("agent", "sb3")
DISTRIBUTIONS = ("float", "int", "choices")


@dataclass(frozen=True)
class Param:
    """One sampled field."""

    key: str
    """``section.field``."""
    kind: str
    """float, int or choices."""
    low: float | int | None = None
    high: float | int | None = None
    choices: tuple[Any, ...] = ()
    log: bool = False
    step: float | int | None = None
    when: tuple[tuple[str, Any], ...] = ()
    """``(key, value)`` pairs that must all hold among the fields sampled before this one; a
    tuple value holds when the field took any of its values."""

    def active(self, values: dict[str, Any]) -> bool:
        return all(k in values and _holds(values[k], v) for k, v in self.when)

    def suggest(self, trial) -> Any:
        """This field's value for an Optuna ``trial``."""
        if self.kind == "choices":
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.kind == "int":
            return trial.suggest_int(
                self.key, int(self.low), int(self.high), step=int(self.step or 1), log=self.log
            )
        return trial.suggest_float(self.key, self.low, self.high, step=self.step, log=self.log)

    def extremes(self) -> list[Any]:
        """The values that bound the field (its ends, or every choice)."""
        return list(self.choices) if self.kind == "choices" else [self.low, self.high]


def _holds(value: Any, condition: Any) -> bool:
    return value in condition if isinstance(condition, tuple) else value == condition


@dataclass(frozen=True)
class Space:
    """A search space: the fields a study samples, in order."""

    agent: str
    params: tuple[Param, ...]
    source: str = field(default="", compare=False)
    """Where it was read from (for messages)."""

    def sample(self, trial) -> dict[str, Any]:
        """``{section.field: value}`` for one trial: every field whose ``when`` holds."""
        values: dict[str, Any] = {}
        for p in self.params:
            if p.active(values):
                values[p.key] = p.suggest(trial)
        return values

    def to_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent,
            "params": [
                {
                    "key": p.key,
                    "kind": p.kind,
                    "low": p.low,
                    "high": p.high,
                    "choices": list(p.choices),
                    "log": p.log,
                    "step": p.step,
                    "when": [[k, list(v) if isinstance(v, tuple) else v] for k, v in p.when],
                }
                for p in self.params
            ],
        }

    def digest(self) -> str:
        """A short hash of the space (a study refuses to continue with another space)."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_space_path(agent: str) -> Path:
    """The packaged space of ``agent``."""
    return Path(str(resources.files("uavnav") / "configs" / "spaces" / f"{agent}.toml"))


def load_space(
    path: str | Path | None,
    agent: str,
    build: Callable[[dict[str, Any]], Any] | None = None,
) -> Space:
    """Read and check a space for ``agent`` (the packaged one when ``path`` is None).

    Every error is one line naming the file and the field. Each bound and choice is also built
    into a config by ``build({section.field: value})`` (default: the agent's defaults with
    it), so a value the config refuses fails here, before any trial runs.
    """
    if path is None:
        path = default_space_path(agent)
        if not path.is_file():
            raise ValueError(f"--space: no packaged search space for {agent}; give --space FILE")
    where = f"space {path}"
    data = C.load_toml(path)
    named = data.pop("agent", agent)
    if named != agent:
        raise ValueError(f"{where}: is the space of {named!r}, not of {agent!r}")
    params: list[Param] = []
    for key, table in data.items():
        params.append(_param(key, table, params, where))
    if not params:
        raise ValueError(f'{where}: samples no field; add a table such as ["agent.lr"]')
    space = Space(agent, tuple(params), str(path))
    if build is None:
        build = lambda values: C.build(as_sections(values), agent=agent)  # noqa: E731
    _check_values(space, build, where)
    return space


def _param(key: str, table: Any, earlier: list[Param], where: str) -> Param:
    section, dot, name = key.partition(".")
    if not dot or not isinstance(table, dict):
        raise ValueError(f'{where}: {key!r}: expected a table ["section.field"], e.g. ["agent.lr"]')
    if section not in TUNABLE_SECTIONS:
        raise ValueError(
            f"{where}: {key}: only {' and '.join(TUNABLE_SECTIONS)} fields are tuned "
            "(the env and the run stay fixed)"
        )
    if key == "agent.name":
        raise ValueError(f"{where}: agent.name: the agent stays fixed (--agent), it is not tuned")
    fields = [f.name for f in dataclasses.fields(C.SECTIONS[section]) if f.name != "name"]
    if name not in fields:
        raise ValueError(f"{where}: unknown field {key}{C.suggest(name, fields)}")
    unknown = set(table) - {*DISTRIBUTIONS, "log", "step", "when"}
    if unknown:
        raise ValueError(f"{where}: {key}: unknown option {sorted(unknown)[0]!r}")
    given = [d for d in DISTRIBUTIONS if d in table]
    if len(given) != 1:
        raise ValueError(f"{where}: {key}: give exactly one of float, int or choices")
    kind = given[0]
    log, step = table.get("log", False), table.get("step")
    if not isinstance(log, bool):
        raise ValueError(f"{where}: {key}: log must be true or false")
    when = _when(key, table.get("when", {}), earlier, where)
    if kind == "choices":
        choices = table["choices"]
        if (
            not isinstance(choices, list)
            or not choices
            or len(set(map(repr, choices))) != len(choices)
        ):
            raise ValueError(f"{where}: {key}: choices must be a non-empty list of distinct values")
        if not all(isinstance(c, (bool, int, float, str)) for c in choices):
            raise ValueError(f"{where}: {key}: choices must be numbers, strings or booleans")
        if log or step is not None:
            raise ValueError(f"{where}: {key}: log and step apply to float and int only")
        return Param(key, kind, choices=tuple(choices), when=when)
    bounds = table[kind]
    number = int if kind == "int" else (int, float)
    if (
        not isinstance(bounds, list)
        or len(bounds) != 2
        or not all(isinstance(b, number) and not isinstance(b, bool) for b in bounds)
    ):
        raise ValueError(f"{where}: {key}: {kind} must be [low, high] of {kind} numbers")
    low, high = bounds
    if not low < high:
        raise ValueError(f"{where}: {key}: low must be below high, got [{low}, {high}]")
    if log and low <= 0:
        raise ValueError(f"{where}: {key}: a log range must start above 0, got {low}")
    if log and step is not None:
        raise ValueError(f"{where}: {key}: log and step cannot be combined")
    if step is not None and not (isinstance(step, number) and step > 0):
        raise ValueError(f"{where}: {key}: step must be a positive {kind}")
    return Param(key, kind, low=low, high=high, log=log, step=step, when=when)


def _when(key: str, when: Any, earlier: list[Param], where: str) -> tuple[tuple[str, Any], ...]:
    if not isinstance(when, dict):
        raise ValueError(f'{where}: {key}: when must be a table, e.g. {{ "agent.double" = true }}')
    before = {p.key: p for p in earlier}
    pairs = []
    for other, value in when.items():
        if other not in before:
            raise ValueError(f"{where}: {key}: when names {other}, which is not sampled before it")
        values = value if isinstance(value, list) else [value]
        if not values:
            raise ValueError(f"{where}: {key}: when {other} = [] never holds")
        for v in values:
            if before[other].kind == "choices" and v not in before[other].choices:
                raise ValueError(f"{where}: {key}: {other} never takes {v!r}")
        pairs.append((other, tuple(value) if isinstance(value, list) else value))
    return tuple(pairs)


def _check_values(space: Space, build: Callable[[dict[str, Any]], Any], where: str) -> None:
    for p in space.params:
        for value in p.extremes():
            when = {k: v[0] if isinstance(v, tuple) else v for k, v in p.when}
            try:
                build({**when, p.key: value})
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{where}: {p.key} = {value!r} is refused: {exc}") from None


def as_sections(values: Mapping[str, Any], into: dict[str, dict[str, Any]] | None = None):
    """``{section.field: value}`` as config sections ``{section: {field: value}}``, added to
    ``into`` (a dict of sections, changed in place) when given."""
    out = into if into is not None else {}
    for key, value in values.items():
        section, name = key.split(".", 1)
        out.setdefault(section, {})[name] = value
    return out
