"""Greedy policies as callables ``obs -> int``, loaded from a run folder, an exported policy file
or a Stable-Baselines3 model file; and the exported file itself (``uavnav export``).

An exported file is one ``torch.save`` archive of plain data that loads with
``torch.load(..., weights_only=True)``: :data:`EXPORT_FORMAT`, the uavnav version, the resolved
config (``RunConfig.to_dict``), the observation and action sizes, and the greedy network's
``state_dict``. The network is rebuilt from the config with
:func:`uavnav.agents.variants.make_network`, its one definition, so no code travels in the file.
An SB3 run is exported as a copy of its SB3 model file (``checkpoints/final.zip``).

torch, and what loads it, is imported inside the functions that use it: :mod:`uavnav.api`
loads this module, and ``uavnav.load_policy`` is reached through ``import uavnav``.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavnav import config as C
from uavnav._version import __version__
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.files import atomic_write_bytes, load_checkpoint, save_checkpoint

#: the ``format`` key of an exported policy file
EXPORT_FORMAT = "uavnav-policy-1"
#: SB3 algorithms a model file may hold: name -> (package, class)
SB3_ALGORITHMS = {
    "ppo": ("stable_baselines3", "PPO"),
    "a2c": ("stable_baselines3", "A2C"),
    "dqn": ("stable_baselines3", "DQN"),
    "qrdqn": ("sb3_contrib", "QRDQN"),
    "trpo": ("sb3_contrib", "TRPO"),
}
#: the algorithm of each SB3 baseline's model files
AGENT_ALGORITHMS = {"sb3_ppo": "ppo", "sb3_dqn": "dqn", "sb3_qrdqn": "qrdqn"}


@dataclass(frozen=True)
class Policy:
    """A greedy policy: ``policy(obs)`` is the action (an int) for one observation.

    ``config`` is the :class:`~uavnav.config.RunConfig` it was trained with (None for an SB3
    model file, which does not record it); ``model`` the object behind it (our ``Agent``, the
    Q-network of an exported file, or the SB3 model)."""

    act: Callable[[np.ndarray], int]
    name: str
    source: Path
    config: Any = None
    model: Any = None

    def __call__(self, obs: np.ndarray) -> int:
        return self.act(obs)

    def __repr__(self) -> str:
        return f"Policy({self.name!r} from {str(self.source)!r})"


class GreedyNetwork:
    """``argmax_a Q(obs, a)`` of a Q-network in eval mode: mean weights, no parameter noise
    (ties go to the lowest action, as ``torch.argmax`` and the agents' greedy action)."""

    def __init__(self, network) -> None:
        self.network = network.eval()

    def __call__(self, obs: np.ndarray) -> int:
        import torch

        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).unsqueeze(0)
            return int(self.network(x).argmax(dim=-1)[0])


class Sb3Greedy:
    """An SB3 model's deterministic action: ``model.predict(obs, deterministic=True)``."""

    def __init__(self, model) -> None:
        self.model = model

    def __call__(self, obs: np.ndarray) -> int:
        action, _ = self.model.predict(obs, deterministic=True)
        return int(np.asarray(action).reshape(-1)[0])


def is_sb3_model(obj: Any) -> bool:
    """Whether ``obj`` is a Stable-Baselines3 model (an algorithm with ``predict`` and a policy)."""
    return hasattr(obj, "predict") and hasattr(obj, "policy") and not isinstance(obj, Policy)


def as_policy(policy: Any) -> Callable[[np.ndarray], int]:
    """``policy`` as a callable ``obs -> int``: a callable as it is (its action made an int), an
    SB3 model through ``predict(obs, deterministic=True)``."""
    if isinstance(policy, Policy):
        return policy
    if is_sb3_model(policy):
        return Sb3Greedy(policy)
    if not callable(policy):
        raise TypeError(
            "policy: expected a callable obs -> action or a Stable-Baselines3 model, got "
            f"{type(policy).__name__}"
        )
    return lambda obs: _action(policy(obs))


def _action(value: Any) -> Any:
    """An int for a one-element array or numpy scalar; anything else as it is (the env says
    what is wrong with it)."""
    a = np.asarray(value)
    return int(a.reshape(-1)[0]) if a.size == 1 and a.dtype.kind in "iub" else value


# ------------------------------------------------------------------ loading
def seed_runs(folder: Path) -> list[Path]:
    """The ``seed-S`` run folders that ``uavnav train --seeds`` wrote into ``folder``, by seed."""
    runs = [
        p
        for p in folder.glob("seed-*")
        if p.name.removeprefix("seed-").isdigit() and (p / "config.toml").is_file()
    ]
    return sorted(runs, key=lambda p: int(p.name.removeprefix("seed-")))


def load_policy(
    source: str | os.PathLike, checkpoint: str | os.PathLike | None = None, algo: str | None = None
) -> Policy:
    """The greedy policy of a run folder (its final checkpoint, or ``checkpoint``), an exported
    policy file (``uavnav export``) or an SB3 ``.zip`` (its algorithm read from the file, or
    ``algo``: ppo, a2c, dqn, qrdqn, trpo)."""
    path = Path(source)
    if not path.exists() and path.suffix in (".pt", ".zip"):
        raise ValueError(f"{path}: not found")
    if path.is_dir() or not path.exists():
        if not (path / "config.toml").is_file():
            runs = seed_runs(path) if path.is_dir() else []
            if runs:
                raise ValueError(
                    f"{path}: holds the runs {', '.join(p.name for p in runs)}; load one of "
                    f"them, e.g. {runs[0]}"
                )
            raise ValueError(f"{path}: not a run folder (no config.toml)")
        return run_policy(path, checkpoint, algo)
    if checkpoint is not None:
        raise ValueError(f"checkpoint: only a run folder has checkpoints; {path} is a file")
    if is_sb3_file(path):
        return sb3_policy(path, algo)
    if algo is not None:
        raise ValueError(f"algo: only for an SB3 model file; {path} is not one")
    return exported_policy(path)


def run_policy(
    run: Path, checkpoint: str | os.PathLike | None = None, algo: str | None = None
) -> Policy:
    """The greedy policy of a run folder written by ``uavnav train`` (any agent)."""
    from uavnav.training.evaluate import load_run_agent

    cfg = C.build(C.load_toml(run / "config.toml"))
    name = cfg.agent.name
    if C.is_sb3(name):
        path = Path(checkpoint) if checkpoint is not None else final_checkpoint(run, ".zip")
        policy = sb3_policy(path, algo or AGENT_ALGORITHMS[name])
        return Policy(policy.act, name, path, cfg, policy.model)
    if algo is not None:
        raise ValueError(f"algo: only for an SB3 model; {run} is a {name} run")
    default = None if checkpoint is not None else final_checkpoint(run, ".pt")
    cfg, agent, path = load_run_agent(run, checkpoint if checkpoint is not None else default)
    return Policy(agent.greedy, name, path, cfg, agent)


def final_checkpoint(run: Path, suffix: str) -> Path:
    """``run/checkpoints/final{suffix}``; an unfinished run's error names its latest checkpoint."""
    path = run / "checkpoints" / f"final{suffix}"
    if path.is_file():
        return path
    found = sorted((run / "checkpoints").glob(f"episode_*{suffix}"))
    if found:
        raise ValueError(
            f"{path}: not found (the run is unfinished); its latest checkpoint is "
            f"{found[-1].name}: pass it as the checkpoint (--checkpoint {found[-1]})"
        )
    raise ValueError(f"{path}: not found (the run has written no checkpoint yet)")


def is_sb3_file(path: Path) -> bool:
    """Whether ``path`` is an SB3 model file: a zip with SB3's ``data`` and ``policy.pth``."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError):
        return False
    return {"data", "policy.pth"} <= names


def sb3_algorithm(path: Path) -> str:
    """The algorithm that saved an SB3 model file, from its ``data`` entry: the policy class's
    module for the Q-learners, the hyperparameters it records for the actor-critics."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError):
        raise ValueError(f"{path}: not a Stable-Baselines3 model file") from None
    policy = data.get("policy_class")
    module = policy.get("__module__", "") if isinstance(policy, dict) else ""
    if module.startswith("sb3_contrib.qrdqn"):
        return "qrdqn"
    if module.startswith("stable_baselines3.dqn"):
        return "dqn"
    if "cg_max_steps" in data:
        return "trpo"
    if "clip_range" in data:
        return "ppo"
    if "vf_coef" in data:
        return "a2c"
    raise ValueError(
        f"{path}: cannot tell which algorithm saved it (policy module {module or 'unknown'}); "
        f"name it with algo= (--algo): {', '.join(SB3_ALGORITHMS)}"
    )


def load_sb3_model(path: str | os.PathLike, algo: str | None = None):
    """The SB3 model in ``path`` (on the CPU), of algorithm ``algo`` (default: read from it)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: not found")
    algo = sb3_algorithm(path) if algo is None else algo.lower()
    if algo not in SB3_ALGORITHMS:
        raise ValueError(f"algo: {algo!r} is not one of {', '.join(SB3_ALGORITHMS)}")
    package, cls = SB3_ALGORITHMS[algo]
    if importlib.util.find_spec(package) is None:
        wanted = "Stable-Baselines3" if package == "stable_baselines3" else "sb3-contrib"
        raise ValueError(f'{path}: loading a {cls} model needs {wanted}: pip install "uavnav[sb3]"')
    algorithm = getattr(importlib.import_module(package), cls)
    try:
        return algorithm.load(path, device="cpu")
    except Exception as exc:  # SB3 raises whatever unpickling or shapes raise
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path}: cannot be loaded as a {cls} model ({first})") from None


def sb3_policy(path: Path, algo: str | None = None) -> Policy:
    model = load_sb3_model(path, algo)
    return Policy(Sb3Greedy(model), type(model).__name__, path, None, model)


def exported_policy(path: Path) -> Policy:
    """The greedy policy of a file written by :func:`export_policy`."""
    import torch

    from uavnav.agents.variants import make_network
    from uavnav.training.runfolder import CHECKPOINT_FORMAT

    with path.open("rb") as fh:
        zipped = fh.read(4) == b"PK\x03\x04"
    if not zipped:
        raise ValueError(
            f"{path}: not a policy file (uavnav export writes one; an SB3 model is a .zip)"
        )
    state = load_checkpoint(path)
    fmt = state.get("format") if isinstance(state, dict) else None
    if fmt == CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path}: a training checkpoint; load its run folder with this checkpoint, or export "
            "it (uavnav export RUN --checkpoint FILE --out model.pt)"
        )
    if fmt != EXPORT_FORMAT:
        raise ValueError(f"{path}: not a uavnav policy file (format {fmt!r}, want {EXPORT_FORMAT})")
    cfg = C.build(state["config"])
    with torch.random.fork_rng(devices=[]):  # building draws initial weights: keep the caller's RNG
        network = make_network(cfg.agent, state["obs_dim"], state["n_actions"], cfg.env.grid_size)
    try:
        network.load_state_dict(state["network"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise ValueError(f"{path}: the network does not match its config ({first})") from None
    return Policy(GreedyNetwork(network), cfg.agent.name, path, cfg, network)


# ------------------------------------------------------------------ export
def export_policy(
    run: str | os.PathLike, out: str | os.PathLike, checkpoint: str | os.PathLike | None = None
) -> Path:
    """Write the greedy policy of a run folder into one file ``out`` that
    :func:`load_policy` reads without the run folder: for our agents a ``.pt`` file (the
    network's ``state_dict`` and the resolved config, :data:`EXPORT_FORMAT`), for an SB3 run a
    copy of its SB3 model file (``.zip``)."""
    run, out = Path(run), Path(out)
    policy = load_policy(run, checkpoint)
    cfg = policy.config
    if C.is_sb3(cfg.agent.name):
        if out.suffix != ".zip":
            raise ValueError(
                f"{out}: {cfg.agent.name} is exported as its SB3 model file; give a .zip path"
            )
        return atomic_write_bytes(out, Path(policy.source).read_bytes())
    if out.suffix == ".zip":
        raise ValueError(f"{out}: a {cfg.agent.name} policy is a .pt file; give a .pt path")
    env = UAVNavEnv(config=cfg.env)
    return save_checkpoint(
        out,
        {
            "format": EXPORT_FORMAT,
            "uavnav_version": __version__,
            "agent_name": cfg.agent.name,
            "config": cfg.to_dict(),
            "obs_dim": int(env.observation_space.shape[0]),
            "n_actions": int(env.action_space.n),
            "network": policy.model.online.member(0).state_dict(),
        },
    )


__all__ = [
    "AGENT_ALGORITHMS",
    "EXPORT_FORMAT",
    "SB3_ALGORITHMS",
    "GreedyNetwork",
    "Policy",
    "Sb3Greedy",
    "as_policy",
    "export_policy",
    "exported_policy",
    "is_sb3_file",
    "is_sb3_model",
    "load_policy",
    "load_sb3_model",
    "run_policy",
    "sb3_algorithm",
    "seed_runs",
]
