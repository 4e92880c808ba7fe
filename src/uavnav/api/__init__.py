"""The Python API (docs/api.md): train runs, load a trained policy, score any policy against
the oracle, export a policy to one file; and the one entry point that trains any agent
(:mod:`.runs`), with the policies it loads and exports (:mod:`.policies`).

May import ``baselines/``, ``training/``, ``agents/``, ``env/``, ``config`` and ``files``; never
``cli`` or ``experiments``.

``uavnav.train``, ``uavnav.load_policy``, ``uavnav.evaluate_policy`` and
``uavnav.export_policy`` are these functions. What loads torch (training, evaluation, the
networks) is imported inside the functions that use it, so that reaching them through
``import uavnav`` stays light.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uavnav import config as C
from uavnav.api.policies import Policy, as_policy, export_policy, load_policy
from uavnav.config import RunConfig
from uavnav.env.config import EnvConfig

if TYPE_CHECKING:  # these load torch
    from uavnav.training.evaluate import Evaluation
    from uavnav.training.runfolder import RunResult

#: the tables of a reproduce preset that only ``uavnav reproduce`` reads
PRESET_TABLES = ("reproduce", "variants")


def train(
    config: RunConfig | Mapping[str, Any] | str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    *,
    agent: str | None = None,
    seeds: Sequence[int] | None = None,
    progress: bool = False,
    tensorboard: bool = True,
    overwrite: bool = False,
    **fields: Any,
) -> RunResult | list[RunResult]:
    """Train one agent into the run folder ``out``, as ``uavnav train`` does.

    ``config`` is a :class:`~uavnav.config.RunConfig`, a dict of sections
    (``{"agent": {"lr": 1e-3}}``), a TOML file (a preset's ``[reproduce]`` and
    ``[variants.*]`` tables are ignored, with a note on stderr) or None (the defaults).
    ``agent`` names the agent; ``fields`` set single config fields by name, e.g.
    ``episodes=10`` (``train.episodes``) or ``lr=1e-3`` (``agent.lr``), or
    ``**{"env.n_random": 8}``. With ``seeds`` (e.g. ``[0, 1, 2]``) each seed trains into
    ``out/seed-S`` and a list of results is returned; otherwise one
    :class:`~uavnav.training.runfolder.RunResult`. A folder that already holds a run is refused
    unless ``overwrite``.
    """
    from uavnav.api.runs import train_runs

    cfg = resolve_config(config, agent=agent, fields=fields)
    if out is None:
        raise ValueError("out: name the run folder to write, e.g. uavnav.train(out='runs/dqn')")
    out = Path(out)
    if seeds is None:
        seed_list, outs = [cfg.train.seed], [out]
    else:
        seed_list = _seed_list(seeds)
        outs = [out / f"seed-{s}" for s in seed_list]
    prepare_run_folders(outs, overwrite)
    results = train_runs(cfg, seed_list, outs, progress=progress, tensorboard=tensorboard)
    return results if seeds is not None else results[0]


def evaluate_policy(
    policy: Any,
    n_maps: int = 50,
    seed: int = 10_000,
    env_kwargs: EnvConfig | Mapping[str, Any] | None = None,
    gamma: float = 0.99,
) -> Evaluation:
    """Run ``policy`` once on each of ``n_maps`` held-out maps (drawn by an env seeded ``seed``)
    and compare it with the oracle's optimum on each: an
    :class:`~uavnav.training.evaluate.Evaluation` (success and collision rates, mean steps and
    return, the gaps to the oracle).

    ``policy`` is any callable ``obs -> action`` (a :class:`~uavnav.api.policies.Policy` from
    :func:`load_policy` too) or a Stable-Baselines3 model (its
    ``predict(obs, deterministic=True)``). The env is the policy's own (a loaded policy knows
    its config) or the default one, with ``env_kwargs`` (EnvConfig fields, or an EnvConfig)
    applied; ``gamma`` is the discount the oracle's optimal policy maximises.
    """
    from uavnav.training.evaluate import evaluate, held_out_maps

    if isinstance(n_maps, bool) or not isinstance(n_maps, int) or n_maps < 1:
        raise ValueError(f"n_maps: must be a positive integer, got {n_maps!r}")
    act = as_policy(policy)
    env = env_config(env_kwargs, getattr(policy, "config", None))
    return evaluate(act, env, held_out_maps(env, n_maps, seed, gamma))


# ------------------------------------------------------------------ configs
def resolve_config(
    config: Any = None, *, agent: str | None = None, fields: Mapping[str, Any] | None = None
) -> RunConfig:
    """The validated RunConfig of :func:`train`'s ``config``, ``agent`` and ``fields``."""
    fields = dict(fields or {})
    if isinstance(config, C.RunConfig):
        if agent is not None and agent != config.agent.name:
            raise ValueError(
                f"agent: {agent!r} differs from the RunConfig's agent.name "
                f"{config.agent.name!r}; build a config of {agent} with "
                f"uavnav.config.build(agent={agent!r})"
            )
        if not fields:
            return config
        data = config.to_dict()
    elif config is None:
        data = {}
    elif isinstance(config, (str, os.PathLike)):
        data = read_config_file(config, agent)
    elif isinstance(config, Mapping):
        data = {k: dict(v) if isinstance(v, Mapping) else v for k, v in config.items()}
    else:
        raise TypeError(
            "config: expected a RunConfig, a dict of sections or a TOML file, got "
            f"{type(config).__name__}"
        )
    for key, value in fields.items():
        section, name = field_section(key)
        data.setdefault(section, {})[name] = value
    return C.build(data, agent=agent)


def field_section(key: str) -> tuple[str, str]:
    """``"lr"`` -> ``("agent", "lr")``; ``"env.n_random"`` -> ``("env", "n_random")``. A name
    no section has, or more than one has, is refused naming it."""
    if "." in key:
        section, _, name = key.partition(".")
        return section, name
    owners = [s for s, cls in C.SECTIONS.items() if key in _names(cls)]
    if len(owners) > 1:
        raise ValueError(
            f"{key}: a field of {' and '.join(owners)}; say which, e.g. "
            f"**{{'{owners[0]}.{key}': ...}}"
        )
    if not owners:
        every = sorted({n for cls in C.SECTIONS.values() for n in _names(cls)})
        raise ValueError(f"unknown config field {key!r}{C.suggest(key, every)}")
    return owners[0], key


def _names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def read_config_file(path: str | os.PathLike, agent: str | None = None) -> dict[str, Any]:
    """A config file's sections for one run. A reproduce preset's ``[reproduce]`` and
    ``[variants.*]`` are dropped (said once on stderr) and its ``[agent_overrides.NAME]`` for
    the run's agent applied, as ``uavnav reproduce`` builds that agent's config."""
    data = C.load_toml(path)
    ignored = [t for t in PRESET_TABLES if t in data]
    plan = data.get("reproduce") if isinstance(data.get("reproduce"), Mapping) else {}
    for table in ignored:
        del data[table]
    overrides = data.pop("agent_overrides", None)
    if overrides is not None:
        agent_data = data.get("agent", {})
        name = agent or (agent_data.get("name") if isinstance(agent_data, Mapping) else None)
        mine = overrides.get(name or C.AgentConfig.name) if isinstance(overrides, Mapping) else {}
        if mine:
            if not isinstance(mine, Mapping):
                raise TypeError(f"agent_overrides.{name}: expected a table of fields")
            data.setdefault("agent", {}).update(mine)
    if ignored:
        tables = " and ".join(f"[{t}]" if t == "reproduce" else f"[{t}.*]" for t in ignored)
        given = ", ".join(f"{k} = {plan[k]}" for k in ("episodes", "seeds") if k in plan)
        print(
            f"note: {path}: train uses the preset's [env], [agent] and [train] tables and ignores "
            f"{tables}{f' ({given})' if given else ''}; run the whole plan with "
            f"uavnav reproduce --preset {path}",
            file=sys.stderr,
        )
    return data


def env_config(
    env_kwargs: EnvConfig | Mapping[str, Any] | None, run_config: Any = None
) -> EnvConfig:
    """The env of an evaluation: ``env_kwargs`` as an EnvConfig, or its fields applied to the
    run's env (``run_config.env``) or the default one."""
    if isinstance(env_kwargs, EnvConfig):
        return env_kwargs
    base = run_config.env if isinstance(run_config, C.RunConfig) else EnvConfig()
    if env_kwargs is None:
        return base
    if not isinstance(env_kwargs, Mapping):
        raise TypeError(
            f"env_kwargs: expected a dict of EnvConfig fields or an EnvConfig, got "
            f"{type(env_kwargs).__name__}"
        )
    return C.build({"env": {**base.to_dict(), **env_kwargs}}).env


def _seed_list(seeds: Sequence[int] | int) -> list[int]:
    values = [seeds] if isinstance(seeds, int) else list(seeds)
    if (
        not values
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in values)
        or len(set(values)) != len(values)
        or min(values) < 0
    ):
        raise ValueError(f"seeds: expected distinct non-negative integers, got {seeds!r}")
    return values


def prepare_run_folders(outs: Sequence[Path], overwrite: bool) -> None:
    """Refuse a run folder that is a file, or that holds a run unless ``overwrite`` (whose
    logs are then removed, so the new run starts them afresh)."""
    for folder in outs:
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"--out {folder}: exists and is not a folder")
        if (folder / "metrics.csv").exists() and not overwrite:
            raise ValueError(
                f"--out {folder}: already holds a run; pass --overwrite (overwrite=True) to "
                "replace it"
            )
        if overwrite:
            for name in ("metrics.csv", "evaluations.csv", "summary.json"):
                (folder / name).unlink(missing_ok=True)


__all__ = [
    "Policy",
    "evaluate_policy",
    "export_policy",
    "field_section",
    "load_policy",
    "prepare_run_folders",
    "read_config_file",
    "resolve_config",
    "train",
]
