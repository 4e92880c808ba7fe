"""``uavnav sweep``: one agent over a grid of settings x seeds (README.md, "Reproducing the paper").

A grid is one or more axes ``section.field=V1,V2,...`` (values read like ``--set`` values: as
TOML, else as a string); the sweep runs the Cartesian product of the axes, each point a run
group named after its values (:func:`point_name`, e.g. ``noise_reset_every=1,lr=0.0001``) with
one ordinary run folder per seed::

    DIR/reproduce.json                  kind "sweep", the points as groups, seeds, episodes
    DIR/runs/POINT/seed-S/              one run folder per (point, seed)
    DIR/report.md, DIR/figures/         the points ranked by held-out success, then return

It is a reproduction whose preset is built from the grid
(:func:`uavnav.experiments.reproduce.reproduce`): rerunning it on the same folder skips
finished points and resumes interrupted ones, and it runs on either backend of
:mod:`uavnav.experiments.backends` (local processes, or Ray tasks on a cluster).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from uavnav import config as C
from uavnav.experiments.reproduce import Group, Preset, check_group_name, check_plan

SWEEP_PRESET = "sweep"
"""The preset name a sweep's reproduce.json records."""
SWEPT_BY_FLAG = {"agent.name": "--agent", "train.seed": "--seeds", "train.episodes": "--episodes"}
"""Fields a grid may not sweep, and the option that sets them."""


@dataclass(frozen=True)
class Axis:
    """One ``--grid`` option: a config field and the values it takes."""

    key: str
    """``section.field``."""
    texts: tuple[str, ...]
    """The values as given (what each point's ``--set`` item holds)."""
    values: tuple[Any, ...]
    """The values as read (TOML, else a string)."""


def parse_grid(items: Sequence[str]) -> list[Axis]:
    """``["agent.lr=1e-4,3e-4", ...]`` -> axes, in the order given. Only the form is checked
    here (distinct keys and values); :func:`sweep_preset` checks each value against the config."""
    if not items:
        raise ValueError("--grid: give at least one, e.g. --grid agent.lr=1e-4,3e-4")
    axes: list[Axis] = []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        section, dot, name = key.partition(".")
        if not sep or not dot or not section or not name:
            raise ValueError(
                f"--grid {item!r}: expected section.field=V1,V2,..., e.g. agent.lr=1e-4,3e-4"
            )
        if key in SWEPT_BY_FLAG:
            raise ValueError(f"--grid {key}: set by {SWEPT_BY_FLAG[key]}, not swept")
        if any(a.key == key for a in axes):
            raise ValueError(f"--grid {key}: given twice; put all its values in one --grid")
        texts = tuple(t.strip() for t in raw.split(","))
        if any(not t for t in texts):
            raise ValueError(f"--grid {key}: empty value in {raw!r}")
        values = tuple(C.parse_override(f"{key}={t}")[2] for t in texts)
        if len({repr(v) for v in values}) != len(values):
            raise ValueError(f"--grid {key}: repeated value in {raw!r}")
        axes.append(Axis(key, texts, values))
    return axes


def _value_text(value: Any) -> str:
    """A value as it appears in a point's name: canonical (1e-4 -> 0.0001) and safe in a
    folder name (other characters become ``_``)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (int, float)):
        text = repr(value)
    else:
        text = str(value)  # a string, or any other TOML value (a date, say) as Python writes it
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text)


def point_name(assignment: Sequence[tuple[str, Any]]) -> str:
    """The group name of one grid point: ``field=value`` joined by commas, in the grid's
    order; a field name two axes share (``env.seed``, ``train.seed``) keeps its section."""
    fields = [key.partition(".")[2] for key, _ in assignment]
    parts = []
    for (key, value), name in zip(assignment, fields, strict=True):
        shown = name if fields.count(name) == 1 else key
        parts.append(f"{shown}={_value_text(value)}")
    return ",".join(parts)


def grid_points(axes: Sequence[Axis]) -> list[tuple[str, tuple[str, ...]]]:
    """``(point name, --set items)`` of every point of the Cartesian product, the last axis
    varying fastest."""
    points = []
    for combo in itertools.product(*(range(len(a.values)) for a in axes)):
        name = point_name([(a.key, a.values[i]) for a, i in zip(axes, combo, strict=True)])
        sets = tuple(f"{a.key}={a.texts[i]}" for a, i in zip(axes, combo, strict=True))
        points.append((name, sets))
    names = [n for n, _ in points]
    if len(set(names)) != len(names):
        raise ValueError(
            "--grid: two points get the same folder name once their values are made "
            "filesystem-safe; choose values that differ in letters, digits or . _ + -"
        )
    return points


def sweep_preset(
    agent: str,
    axes: Sequence[Axis],
    seeds: Sequence[int],
    episodes: int,
    sections: Mapping[str, Mapping[str, Any]] | None = None,
    overrides: Sequence[str] = (),
) -> Preset:
    """The preset of a sweep: one group per grid point. Every value and every point's whole
    config is checked here, before any run; errors name the field."""
    C.check_agent(agent, "--agent")
    data = {k: dict(v) for k, v in (sections or {}).items()}
    for axis in axes:  # one value at a time first: the message names the value at fault
        for text in axis.texts:
            try:
                C.build(data, [*overrides, f"{axis.key}={text}"], agent=agent)
            except (ValueError, TypeError) as exc:
                raise type(exc)(f"--grid {axis.key}={text}: {exc}") from None
    groups = []
    for name, sets in grid_points(axes):
        check_group_name(name, "--grid")
        groups.append(Group(name, agent, sets))
    preset = Preset(
        SWEEP_PRESET,
        tuple(groups),
        tuple(int(s) for s in seeds),
        int(episodes),
        data,
        {},
        kind="sweep",
    )
    if not preset.seeds or len(set(preset.seeds)) != len(preset.seeds) or min(preset.seeds) < 0:
        raise ValueError(f"--seeds: expected distinct non-negative seeds, got {list(seeds)}")
    if preset.episodes < 1:
        raise ValueError(f"--episodes: must be at least 1, got {episodes}")
    check_plan(preset, overrides)
    return preset
