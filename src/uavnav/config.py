"""Typed, frozen, validated configuration: ``[env]``, ``[agent]``, ``[train]`` and ``[sb3]``.

A run's configuration is a :class:`RunConfig`; it is built from defaults, then a TOML file
(``--config``), then ``--set section.field=value`` overrides, and every run folder holds the
resolved result as ``config.toml``. Unknown sections or fields are rejected with the closest
valid name suggested; bad values raise ``ValueError``/``TypeError`` naming the field.

The agent section's defaults depend on the agent (the table in docs/agents.md): they are filled in
from :data:`AGENT_DEFAULTS` for the chosen ``agent.name`` before the overrides apply.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import math
import re
import sys
import textwrap
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavnav.env.config import EnvConfig, as_float, is_int, is_real

#: the paper's four agents (docs/agents.md), trained by uavnav.training.loop
PAPER_AGENTS = ("dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn")
#: external baselines, trained by Stable-Baselines3 / sb3-contrib (uavnav.baselines.sb3)
SB3_AGENTS = ("sb3_ppo", "sb3_dqn", "sb3_qrdqn")
AGENT_NAMES = PAPER_AGENTS + SB3_AGENTS


def is_sb3(name: str) -> bool:
    """Whether agent ``name`` is a Stable-Baselines3 baseline."""
    return name in SB3_AGENTS


def stacks_seeds(agent: str) -> bool:
    """Whether several seeds of ``agent`` train stacked in one process (our agents) rather than
    one after another (the SB3 baselines): :func:`uavnav.api.runs.train_runs` and
    reproduce's plan."""
    return not is_sb3(agent)


#: the values of agent.network (uavnav.agents.variants.register_network adds to them)
NETWORK_NAMES = ["mlp", "noisy", "improved"]
_DEVICE = re.compile(r"cpu|mps|cuda(:\d+)?")


def setting(
    default: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    choices: Sequence[str] | None = None,
) -> Any:
    """A config field's default and the values it may take: inclusive bounds ``low``/``high``
    for a number, ``choices`` for a string (read when checked, so a list that grows, such as
    :data:`NETWORK_NAMES`, is seen whole). The field's annotation gives its type."""
    return field(default=default, metadata={"low": low, "high": high, "choices": choices})


#: the annotations :func:`_check_fields` knows (strings: the module has postponed annotations)
_KINDS = {"bool": bool, "int": int, "float": float, "str": str}


def _check_fields(obj: Any, section: str) -> None:
    """Type-coerce and range-check every field of the dataclass ``obj`` by its annotation and
    its :func:`setting`: a bool must be a bool, an int an integer, a float a finite number (both
    within ``low``/``high``), a str one of ``choices``. A str field without choices is left to
    its class to check."""
    for f in dataclasses.fields(obj):
        kind = _KINDS[f.type]
        low, high, choices = (f.metadata.get(k) for k in ("low", "high", "choices"))
        value = getattr(obj, f.name)
        where = f"{section}.{f.name}"
        if kind is bool:
            if not isinstance(value, bool):
                raise TypeError(f"{where}: expected true or false, got {value!r}")
            continue
        if kind is str:
            if choices is not None and value not in choices:
                raise ValueError(f"{where}: must be one of {', '.join(choices)}; got {value!r}")
            continue
        if kind is int:
            if not is_int(value):
                raise TypeError(f"{where}: expected an integer, got {value!r}")
            value = int(value)
        else:
            if not is_real(value):
                raise TypeError(f"{where}: expected a number, got {value!r}")
            value = as_float(value)
            if not math.isfinite(value):
                raise ValueError(f"{where}: must be finite, got {value}")
        if low is not None and value < low:
            raise ValueError(f"{where}: must be at least {low}, got {value}")
        if high is not None and value > high:
            raise ValueError(f"{where}: must be at most {high}, got {value}")
        object.__setattr__(obj, f.name, value)


@dataclass(frozen=True)
class AgentConfig:
    """The agent: network, exploration, target, target sync, loss, optimiser (docs/agents.md)."""

    name: str = setting("improved_noisy_dqn", choices=AGENT_NAMES)
    """One of dqn, double_dqn, noisy_dqn, improved_noisy_dqn, or a Stable-Baselines3 baseline:
    sb3_ppo, sb3_dqn, sb3_qrdqn."""
    network: str = setting("improved", choices=NETWORK_NAMES)
    """mlp (2 hidden ReLU layers), noisy (every layer NoisyLinear) or improved (feature
    extractor, residual NoisyLinear blocks, value head)."""
    encoding: str = setting("local", choices=("raw", "onehot", "local", "raw_window"))
    """How the network reads the paper's vector: raw; onehot (UAV x and y one-hot, the
    obstacle coordinates as an occupancy image); local (UAV cell one-hot and the 5x5 obstacle
    window around it); raw_window (the raw vector followed by that window); see
    uavnav.agents.encoders."""
    hidden: int = setting(128, low=1)
    """Width of every hidden layer."""
    n_residual_blocks: int = setting(2, low=0)
    """Residual NoisyLinear blocks of the improved network."""
    residual: bool = True
    """h = h + relu(noisy(h)) in the improved network's blocks (False: h = relu(noisy(h)))."""
    noisy_head: bool = False
    """Make the improved network's value head NoisyLinear too."""
    learn_sigma: bool = True
    """Train the NoisyLinear sigmas with the rest of the network (NoisyNet). False: they stay
    at their initial values, so the noise is exactly sigma x alpha(n), the schedule's."""
    head_bias_sigma: float = setting(0.0, low=0.0)
    """Initial sigma of the noisy value head's bias noise (the improved network with
    noisy_head, or the NoisyNet head); one draw shifts each action's Q by the same amount in
    every state, a consistent per-action bias while the noise is held. 0: the NoisyLinear
    default, sigma0 / sqrt(hidden)."""
    exploration: str = setting("noise", choices=("epsilon", "noise"))
    """epsilon (eps-greedy) or noise (parameter noise of the NoisyLinear layers)."""
    eps_start: float = setting(1.0, low=0.0, high=1.0)
    """Epsilon at step 0 of the eps-greedy schedule."""
    eps_end: float = setting(0.05, low=0.0, high=1.0)
    """Final epsilon."""
    eps_decay_steps: int = setting(50_000, low=1)
    """Steps over which epsilon decays linearly."""
    sigma0: float = setting(0.5, low=0.0)
    """NoisyLinear initial noise sigma0 (sigma = sigma0 / sqrt(fan_in))."""
    adaptive_alpha: bool = True
    """Scale the noise by alpha(n) (else alpha = 1)."""
    alpha_max: float = setting(1.0, low=0.0)
    """alpha at step 0."""
    alpha_min: float = setting(0.1, low=0.0)
    """alpha after alpha_decay_steps."""
    alpha_decay_steps: int = setting(50_000, low=1)
    """T_decay of alpha(n)."""
    performance_gain: bool = True
    """Multiply alpha by g(P): 1.2 if P < 0.3, 0.9 if P > 0.8, else 1.0."""
    noise_reset_every: int = setting(10, low=1)
    """k: resample the noise every k environment steps."""
    double: bool = True
    """Double-DQN target (select with the online network, evaluate with the target)."""
    target_update: str = setting("soft", choices=("hard", "soft"))
    """hard (copy every target_update_every steps) or soft (Polyak tau every update)."""
    target_update_every: int = setting(1000, low=1)
    """C: steps between hard target copies."""
    tau: float = setting(0.005, low=0.0, high=1.0)
    """Soft-update rate."""
    loss: str = setting("mse", choices=("mse", "huber"))
    """mse or huber."""
    loss_smoothing: float = setting(0.1, low=0.0, high=1.0)
    """lambda of the smoothed loss L_hat = lambda L + (1 - lambda) L_hat_prev (1: off)."""
    lr: float = setting(3e-4, low=0.0)
    """Adam learning rate."""
    lr_schedule: str = setting("warmup_cosine", choices=("constant", "warmup_cosine"))
    """constant, or warmup_cosine (linear warm-up, cosine to 0 at T_total)."""
    warmup_steps: int = setting(1000, low=0)
    """Linear warm-up steps of the warmup_cosine schedule."""
    gamma: float = setting(0.99, low=0.0, high=1.0)
    """Discount factor."""
    batch_size: int = setting(64, low=1)
    """Minibatch size."""
    buffer_size: int = setting(50_000, low=1)
    """Replay capacity."""
    learning_starts: int = setting(64, low=0)
    """Gradient steps begin once the buffer holds more than this many transitions."""
    train_every: int = setting(1, low=1)
    """Env steps between gradient updates."""
    gradient_steps: int = setting(1, low=1)
    """Gradient steps per update."""
    grad_clip: float = setting(10.0, low=0.0)
    """Gradient-norm clip (0: off)."""
    device: str = "cpu"
    """Where the agent's tensors live: cpu, cuda, cuda:N or mps (the env and the replay buffer
    stay NumPy; runs on another device round differently from CPU runs)."""

    def __post_init__(self) -> None:
        _check_fields(self, "agent")
        if not isinstance(self.device, str) or not _DEVICE.fullmatch(self.device):
            raise ValueError(f"agent.device: must be cpu, cuda, cuda:N or mps; got {self.device!r}")
        if is_sb3(self.name):  # before the checks of fields it does not read
            _check_sb3_fields(self)
        if self.alpha_min > self.alpha_max:
            raise ValueError(
                f"agent.alpha_min: must not exceed alpha_max={self.alpha_max}, got {self.alpha_min}"
            )
        if self.eps_end > self.eps_start:
            raise ValueError(
                f"agent.eps_end: must not exceed eps_start={self.eps_start}, got {self.eps_end}"
            )
        if self.loss_smoothing == 0.0:
            raise ValueError("agent.loss_smoothing: must be in (0, 1]; 0 would never learn")
        if self.lr == 0.0:
            raise ValueError("agent.lr: must be positive")
        if self.exploration == "noise" and self.network == "mlp":
            raise ValueError(
                "agent.exploration: noise needs a noisy network (agent.network = noisy or improved)"
            )
        if self.buffer_size < self.batch_size:
            raise ValueError(
                f"agent.buffer_size: must hold at least one batch "
                f"(batch_size={self.batch_size}), got {self.buffer_size}"
            )


#: the paper's DQN (Double DQN: the same with double = true)
_DQN = dict(
    network="mlp",
    exploration="epsilon",
    double=False,
    target_update="hard",
    loss_smoothing=1.0,
    lr_schedule="constant",
)
#: SB3's DQN defaults in our field names (see the SB3 baselines below)
_SB3_DQN = dict(
    network="mlp",
    exploration="epsilon",
    double=False,
    loss="huber",
    loss_smoothing=1.0,
    lr_schedule="constant",
    lr=1e-4,
    gamma=0.99,
    buffer_size=1_000_000,
    learning_starts=100,
    batch_size=32,
    train_every=4,
    gradient_steps=1,
    target_update="hard",
    target_update_every=10_000,
    eps_start=1.0,
    eps_end=0.05,
    eps_decay_steps=20_000,  # exploration_fraction 0.1
    grad_clip=10.0,
)
#: What each agent is, as overrides of AgentConfig's fields (the table of docs/agents.md,
#: "Each agent's defaults", is generated from it).
AGENT_DEFAULTS: dict[str, dict[str, Any]] = {
    "dqn": _DQN,
    "double_dqn": {**_DQN, "double": True},
    "noisy_dqn": dict(
        network="noisy",
        exploration="noise",
        adaptive_alpha=False,
        performance_gain=False,
        noise_reset_every=1,
        double=False,
        target_update="hard",
        loss_smoothing=1.0,
        lr_schedule="constant",
    ),
    "improved_noisy_dqn": dict(
        network="improved",
        exploration="noise",
        adaptive_alpha=True,
        performance_gain=True,
        # ours (docs/decisions.md): a noisy head whose bias noise (a per-action bias
        # in every state) is held for a whole episode, with fixed sigmas so that alpha(n)
        # alone sets the noise, decaying over 150,000 steps
        noisy_head=True,
        head_bias_sigma=0.5,
        learn_sigma=False,
        noise_reset_every=40,
        alpha_decay_steps=150_000,
        double=True,
        target_update="soft",
        loss_smoothing=0.1,
        lr_schedule="warmup_cosine",
    ),
    # The SB3 baselines: each algorithm's own SB3 defaults in our field names (an
    # exploration_fraction f is eps_decay_steps = f x T_total of a 5000-episode run, 200,000
    # steps), except the network: it reads the observation through our `encoding` with 2 x
    # `hidden` (128) layers, the inputs and width of our MLP, so that a comparison is about the
    # algorithm. Fields an algorithm does not read (SB3_READS) are set to what it does, or left.
    "sb3_ppo": dict(
        network="mlp",
        exploration="epsilon",
        double=False,
        loss_smoothing=1.0,
        lr_schedule="constant",
        lr=3e-4,
        gamma=0.99,
        batch_size=64,
        grad_clip=0.5,
    ),
    "sb3_dqn": _SB3_DQN,
    # sb3-contrib's QR-DQN: DQN's defaults but these (its loss: the quantile Huber loss)
    "sb3_qrdqn": {
        **_SB3_DQN,
        "lr": 5e-5,
        "eps_end": 0.01,
        "eps_decay_steps": 1_000,  # exploration_fraction 0.005
        "grad_clip": 0.0,  # max_grad_norm None
    },
}

_SB3_SHARED = ("name", "encoding", "hidden", "lr", "gamma", "batch_size", "grad_clip", "device")
_SB3_REPLAY = (
    *_SB3_SHARED,
    "buffer_size",
    "learning_starts",
    "train_every",
    "gradient_steps",
    "target_update",
    "target_update_every",
    "tau",
    "eps_start",
    "eps_end",
    "eps_decay_steps",
)
#: the [agent] fields each SB3 baseline reads (uavnav.baselines.sb3 maps them onto SB3's
#: arguments); every other [agent] field must keep the agent's default
SB3_READS: dict[str, tuple[str, ...]] = {
    "sb3_ppo": _SB3_SHARED,
    "sb3_dqn": _SB3_REPLAY,
    "sb3_qrdqn": _SB3_REPLAY,
}
#: what trains each SB3 baseline, for messages
SB3_ALGORITHMS = {
    "sb3_ppo": "SB3's PPO",
    "sb3_dqn": "SB3's DQN",
    "sb3_qrdqn": "sb3-contrib's QR-DQN",
}


def _check_sb3_fields(agent: AgentConfig) -> None:
    """Refuse an [agent] field an SB3 baseline does not read that is not at its default."""
    name, reads = agent.name, SB3_READS[agent.name]
    for f in dataclasses.fields(agent):
        default = AGENT_DEFAULTS[name].get(f.name, f.default)
        if f.name not in reads and getattr(agent, f.name) != default:
            raise ValueError(
                f"agent.{f.name}: {name} does not read this field ({SB3_ALGORITHMS[name]}); "
                "leave it at its default"
            )
    if name == "sb3_ppo" and agent.batch_size < 2:
        raise ValueError(
            f"agent.batch_size: sb3_ppo normalises advantages per minibatch, so it needs at "
            f"least 2, got {agent.batch_size}"
        )


@dataclass(frozen=True)
class TrainConfig:
    """The run: length, seed, evaluation and checkpoint cadence (README.md, "Training and
    evaluating")."""

    episodes: int = setting(5000, low=1)
    """Training episodes (T_total = episodes * max_steps for the learning-rate schedule)."""
    seed: int = setting(0, low=0)
    """One seed drives numpy, torch, the env and the buffer."""
    eval_every: int = setting(250, low=0)
    """Episodes between greedy evaluations on the held-out maps (0: only at the end)."""
    eval_maps: int = setting(50, low=1)
    """Held-out maps per evaluation."""
    eval_seed: int = setting(10_000, low=0)
    """Seed of the held-out maps, disjoint from training seeds."""
    checkpoint_every: int = setting(500, low=0)
    """Episodes between checkpoints (0: only the final one)."""
    success_window: int = setting(100, low=1)
    """Episodes in the success rate P_n of g(P) and in the progress display."""
    torch_threads: int = setting(1, low=1)
    """torch.set_num_threads for the run."""

    def __post_init__(self) -> None:
        _check_fields(self, "train")


@dataclass(frozen=True)
class Sb3Config:
    """Knobs only the Stable-Baselines3 baselines have, at SB3's defaults (the knobs they share
    with our agents are [agent] fields). Each field names the baseline that reads it; the other
    agents ignore it, so that one preset's [sb3] table can serve several agents."""

    ppo_n_envs: int = setting(8, low=1)
    """sb3_ppo: envs stepped in turn (a DummyVecEnv; rl-zoo's usual 8, SB3 takes what it is
    given). sb3_dqn and sb3_qrdqn step one env."""
    n_steps: int = setting(2048, low=2)
    """sb3_ppo: steps per env in each rollout (a rollout is n_steps x ppo_n_envs steps)."""
    n_epochs: int = setting(10, low=1)
    """sb3_ppo: passes over each rollout."""
    ent_coef: float = setting(0.0, low=0.0)
    """sb3_ppo: weight of the entropy bonus."""
    clip_range: float = setting(0.2, low=0.0)
    """sb3_ppo: clip of the probability ratio."""
    gae_lambda: float = setting(0.95, low=0.0, high=1.0)
    """sb3_ppo: lambda of the generalised advantage estimate."""
    vf_coef: float = setting(0.5, low=0.0)
    """sb3_ppo: weight of the value loss."""
    n_quantiles: int = setting(200, low=1)
    """sb3_qrdqn: quantiles of the return distribution."""

    def __post_init__(self) -> None:
        _check_fields(self, "sb3")
        if self.clip_range == 0.0:
            raise ValueError("sb3.clip_range: must be positive (0 would never move the policy)")


@dataclass(frozen=True)
class RunConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    sb3: Sb3Config = field(default_factory=Sb3Config)

    def __post_init__(self) -> None:
        # The env accepts any max_steps (a short horizon is useful in tests); training on a
        # task whose goal can never be reached in time is a mistake worth stopping.
        if self.env.max_steps < self.env.layout_shortest_path:
            raise ValueError(
                f"env.max_steps: {self.env.max_steps} is below the shortest path "
                f"({self.env.layout_shortest_path} steps): the goal could never be reached"
            )
        if (
            self.agent.lr_schedule == "warmup_cosine"
            and self.agent.warmup_steps >= self.total_steps
        ):
            raise ValueError(
                f"agent.warmup_steps: must be below T_total = train.episodes x env.max_steps "
                f"= {self.total_steps}, got {self.agent.warmup_steps}"
            )

    @property
    def total_steps(self) -> int:
        """T_total of the learning-rate schedule: episodes * T_max."""
        return self.train.episodes * self.env.max_steps

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The sections as plain data; ``sb3`` only for the SB3 agents (the only ones that
        read it)."""
        out = {
            "env": self.env.to_dict(),
            "agent": dataclasses.asdict(self.agent),
            "train": dataclasses.asdict(self.train),
        }
        if is_sb3(self.agent.name):
            out["sb3"] = dataclasses.asdict(self.sb3)
        return out


SECTIONS: dict[str, type] = {
    "env": EnvConfig,
    "agent": AgentConfig,
    "train": TrainConfig,
    "sb3": Sb3Config,
}


#: names other libraries (Stable-Baselines3, rl-zoo3, CleanRL, Gymnasium) give our fields, so that
#: an unknown field is answered by meaning where spelling alone would mislead
ALIASES = {
    "learning_rate": "lr",
    "lr_rate": "lr",
    "discount": "gamma",
    "discount_factor": "gamma",
    "buffer": "buffer_size",
    "replay_size": "buffer_size",
    "replay_buffer_size": "buffer_size",
    "memory_size": "buffer_size",
    "train_freq": "train_every",
    "update_every": "train_every",
    "target_update_interval": "target_update_every",
    "target_network_frequency": "target_update_every",
    "target_update_freq": "target_update_every",
    "max_grad_norm": "grad_clip",
    "exploration_final_eps": "eps_end",
    "exploration_initial_eps": "eps_start",
    "end_e": "eps_end",
    "start_e": "eps_start",
    "exploration_fraction": "eps_decay_steps",
    "sigma": "sigma0",
    "std_init": "sigma0",
    "k": "noise_reset_every",
    "hidden_size": "hidden",
    "net_arch": "hidden",
    "n_episodes": "episodes",
    "num_episodes": "episodes",
    "total_timesteps": "episodes",
    "max_episode_steps": "max_steps",
}


def check_agent(name: Any, where: str) -> None:
    """Refuse an agent name that is none of :data:`AGENT_NAMES`, in one line naming ``where``."""
    if name not in AGENT_NAMES:
        raise ValueError(f"{where}: unknown agent {name!r}{suggest(str(name), list(AGENT_NAMES))}")


def suggest(name: str, valid: list[str]) -> str:
    """`` (did you mean 'x'?)`` for an unknown ``name``: its alias, else the closest spelling,
    else the list of valid names."""
    if ALIASES.get(name) in valid:
        return f" (did you mean {ALIASES[name]!r}?)"
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f" (valid: {', '.join(valid)})"


def _check_keys(data: Mapping[str, Any]) -> None:
    for section, values in data.items():
        if section not in SECTIONS:
            raise ValueError(
                f"unknown config section {section!r}{suggest(section, list(SECTIONS))}"
            )
        if not isinstance(values, Mapping):
            raise TypeError(f"{section}: expected a table of fields, got {values!r}")
        valid = [f.name for f in dataclasses.fields(SECTIONS[section])]
        for key in values:
            if key not in valid:
                raise ValueError(f"unknown field {section}.{key}{suggest(key, valid)}")


def parse_override(item: str) -> tuple[str, str, Any]:
    """``section.field=value`` -> (section, field, value); value read as TOML, else a string."""
    key, sep, raw = item.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not name:
        raise ValueError(f"--set {item!r}: expected section.field=value, e.g. agent.lr=1e-3")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, name, value


def merge(data: dict[str, dict[str, Any]], overrides: list[str]) -> dict[str, dict[str, Any]]:
    out = {k: dict(v) for k, v in data.items()}
    for item in overrides:
        section, name, value = parse_override(item)
        out.setdefault(section, {})[name] = value
    return out


#: fields of removed speed machinery: old configs and run folders still hold them
REMOVED_FIELDS = {
    "fast_path": "the hand-written gradients were removed; every network trains through autograd",
    "compile": "the compiled gradient step was removed; every network trains through autograd",
}
_NOTED: set[str] = set()


def _drop_removed(agent: dict[str, Any]) -> None:
    """Accept and ignore :data:`REMOVED_FIELDS` (a one-line note, once per field), so old
    configs and old run folders' config.toml keep loading."""
    for key, why in REMOVED_FIELDS.items():
        if key not in agent:
            continue
        value = agent.pop(key)
        if not isinstance(value, bool):
            raise TypeError(f"agent.{key}: expected true or false, got {value!r}")
        if key not in _NOTED:
            _NOTED.add(key)
            print(f"note: agent.{key} is ignored ({why})", file=sys.stderr)


def build(
    data: Mapping[str, Mapping[str, Any]] | None = None,
    overrides: list[str] = (),
    agent: str | None = None,
) -> RunConfig:
    """A validated RunConfig from a dict of sections (as read from TOML) and overrides.

    The agent's name comes from ``agent`` (e.g. ``--agent``), else ``agent.name`` in the data,
    else the default; that agent's defaults (:data:`AGENT_DEFAULTS`, docs/agents.md) fill the
    fields the data does not set.
    """
    for section, values in (data or {}).items():  # before they are copied as tables
        if not isinstance(values, Mapping):
            _check_keys({section: values})  # an unknown section, else not a table
    data = merge({k: dict(v) for k, v in (data or {}).items()}, list(overrides))
    _drop_removed(data.get("agent", {}))
    _check_keys(data)
    agent_data = data.get("agent", {})
    name = agent or agent_data.get("name", AgentConfig.name)
    check_agent(name, "agent.name")
    agent_fields = {**AGENT_DEFAULTS[name], **agent_data, "name": name}
    env_data = {
        k: tuple(map(tuple, v)) if k == "fixed_obstacles" and v is not None else v
        for k, v in data.get("env", {}).items()
    }
    env, train = EnvConfig(**env_data), TrainConfig(**data.get("train", {}))
    if "warmup_steps" not in agent_data and not is_sb3(name):  # SB3's lr has no warm-up
        agent_fields["warmup_steps"] = _short_run_warmup(
            agent_fields, train.episodes * env.max_steps
        )
    return RunConfig(
        env=env,
        agent=AgentConfig(**agent_fields),
        train=train,
        sb3=Sb3Config(**data.get("sb3", {})),
    )


_WARNED: set[tuple[int, int]] = set()


def _short_run_warmup(fields: Mapping[str, Any], total_steps: int) -> Any:
    """The default warm-up, clipped to a tenth of T_total for a run too short for it (said
    once on stderr); the value used is what config.toml records."""
    default = fields.get("warmup_steps", AgentConfig.warmup_steps)
    if fields.get("lr_schedule", AgentConfig.lr_schedule) != "warmup_cosine":
        return default
    limit = total_steps // 10
    if not is_int(default) or default <= limit:
        return default
    if (default, limit) not in _WARNED:
        _WARNED.add((default, limit))
        print(
            f"note: agent.warmup_steps = {limit} (a tenth of this run's T_total = {total_steps}; "
            f"the default {default} is for longer runs)",
            file=sys.stderr,
        )
    return limit


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML config file; errors name the file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"config file {path}: not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {path}: malformed TOML ({exc})") from None
    except OSError as exc:
        raise ValueError(f"config file {path}: cannot be read ({exc.strerror})") from None


def to_toml(config: RunConfig) -> str:
    """The resolved config as TOML text (written as a run's config.toml)."""
    lines: list[str] = []
    for section, values in config.to_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            if value is None:
                continue  # TOML has no null: a missing key means the default (None)
            lines.append(f"{key} = {toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def toml_value(value: Any) -> str:
    """One value as TOML text (booleans, numbers, strings, lists of them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstring of each dataclass field of ``cls``: the string literal right
    under the field, whitespace collapsed (empty for a field without one)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs: dict[str, str] = {}
    for node, after in zip(body, [*body[1:], None], strict=True):
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        text = ""
        if (
            isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            text = " ".join(after.value.value.split())
        docs[node.target.id] = text
    missing = {f.name for f in dataclasses.fields(cls)} - docs.keys()
    if missing:
        raise RuntimeError(f"{cls.__name__}: fields not found in its source: {sorted(missing)}")
    return docs
