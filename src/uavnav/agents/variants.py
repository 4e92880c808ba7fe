"""The four agents of docs/agents.md as one learner, configured by data
(``uavnav.config.AGENT_DEFAULTS``: network, exploration, target, target sync, loss, lr schedule).
Imports ``agents/`` and ``config`` only.

:class:`Agent` trains ``S`` seeds as one batch (:mod:`.stacked`); one seed is a stack of one.
Member ``i`` learns as the one-seed agent of its seed (to float rounding): its network from
``torch.manual_seed(seed)``, its noise from ``torch.Generator(seed + 1)``, its eps-greedy draws
from ``default_rng(seed + 2)``, its ``alpha(n)`` from its own success rate; epsilon, the lr and
the hard-update clock are shared, since all members take the same env steps and updates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from uavnav.agents.buffer import ReplayBufferSamples
from uavnav.agents.encoders import make_encoder
from uavnav.agents.networks import (
    EncodedQNetwork,
    ImprovedNoisyQNetwork,
    MLPQNetwork,
    NoisyQNetwork,
    QNetwork,
)
from uavnav.agents.noisy import NoisyLinear
from uavnav.agents.schedules import adaptive_alpha, linear_epsilon, lr_scheduler, noise_reset_due
from uavnav.agents.stacked import (
    EnsembleQNetwork,
    check_seeds_apart,
    clip_grad_norm_per_member_,
    load_member_adam_state,
    member_adam_state,
    select_adam_members,
)
from uavnav.agents.targets import (
    SmoothedLoss,
    bootstrap_discount,
    double_q_target,
    hard_update,
    q_learning_target,
    soft_update,
    td_loss,
    trained_pairs,
)
from uavnav.config import NETWORK_NAMES, AgentConfig, is_sb3

#: ``agent.network`` -> ``build(cfg, in_dim, n_actions)``, the body reading ``in_dim`` features
NETWORKS: dict[str, Callable[[AgentConfig, int, int], QNetwork]] = {
    "mlp": lambda cfg, d, a: MLPQNetwork(d, a, (cfg.hidden, cfg.hidden)),
    "noisy": lambda cfg, d, a: NoisyQNetwork(d, a, (cfg.hidden, cfg.hidden), sigma0=cfg.sigma0),
    "improved": lambda cfg, d, a: ImprovedNoisyQNetwork(
        d,
        a,
        hidden_size=cfg.hidden,
        n_residual_blocks=cfg.n_residual_blocks,
        sigma0=cfg.sigma0,
        noisy_head=cfg.noisy_head,
        residual=cfg.residual,
    ),
}


def register_network(name: str, build: Callable[[AgentConfig, int, int], QNetwork]) -> None:
    """Make ``agent.network = name`` build ``build(cfg, in_dim, n_actions)`` for training (single
    and stacked), acting and evaluation (docs/extending.md)."""
    NETWORKS[name] = build
    if name not in NETWORK_NAMES:
        NETWORK_NAMES.append(name)


def make_network(cfg: AgentConfig, obs_dim: int, n_actions: int, grid_size: int = 15) -> QNetwork:
    """The Q-network ``cfg.network``, reading the observation through ``cfg.encoding``."""
    encoder, in_dim = make_encoder(cfg.encoding, grid_size, obs_dim)
    body = NETWORKS[cfg.network](cfg, in_dim, n_actions)
    head = body.net[-1] if isinstance(body, NoisyQNetwork) else getattr(body, "head", None)
    if cfg.head_bias_sigma > 0 and isinstance(head, NoisyLinear):
        with torch.no_grad():
            head.bias_sigma.fill_(cfg.head_bias_sigma)
    if not cfg.learn_sigma:  # the noise scales stay at their init
        for name, param in body.named_parameters():
            if name.rsplit(".", 1)[-1] in ("weight_sigma", "bias_sigma"):
                param.requires_grad_(False)
    return body if cfg.encoding == "raw" else EncodedQNetwork(encoder, body)


class Agent:
    """``S`` seeds of one agent config (member ``i``: ``seeds[i]``), stepped together.

    Per env step the training loop calls :meth:`act`, then :meth:`after_step`, then
    :meth:`learn` on a replay batch once the buffer is warm. A one-seed agent also takes
    unbatched arguments (an observation ``[obs_dim]``, a batch ``[B, ...]``, one success rate)
    and gives unbatched results.
    """

    def __init__(
        self,
        cfg: AgentConfig,
        obs_dim: int,
        n_actions: int,
        total_steps: int,
        seeds: Sequence[int],
        grid_size: int = 15,
    ) -> None:
        if is_sb3(cfg.name):
            raise ValueError(
                f"agent.name: {cfg.name} is trained by Stable-Baselines3 (uavnav.baselines.sb3), "
                "not by this learner"
            )
        self.seeds = [int(s) for s in seeds]
        if not self.seeds:
            raise ValueError("Agent: seeds must not be empty")
        self.cfg, self.obs_dim, self.n_actions = cfg, obs_dim, n_actions
        self.total_steps, self.grid_size = total_steps, grid_size
        singles = []
        with torch.random.fork_rng(devices=[]):
            for seed in self.seeds:
                torch.manual_seed(seed)  # the network initialisation of this seed
                singles.append(make_network(cfg, obs_dim, n_actions, grid_size))
        body = singles[0].body if isinstance(singles[0], EncodedQNetwork) else singles[0]
        check_seeds_apart(body, make_encoder(cfg.encoding, grid_size, obs_dim)[1])
        self.device = torch.device(cfg.device)
        self.online = EnsembleQNetwork(singles).to(self.device)
        self.target = EnsembleQNetwork(singles).to(self.device)
        self.target.train()  # the target's noise is active too (resampled with the online's)
        self.noise_generators = [torch.Generator(self.device).manual_seed(s + 1) for s in seeds]
        self.rngs = [np.random.default_rng(s + 2) for s in seeds]
        # the online parameters the optimiser trains, and their targets for the soft update
        self._soft_target, self.trained_params = trained_pairs(self.target, self.online)
        self.optimizer = torch.optim.Adam(self.trained_params, lr=cfg.lr, fused=True)
        self.scheduler = lr_scheduler(
            self.optimizer, cfg.lr_schedule, cfg.warmup_steps, total_steps
        )
        self.smoothed = SmoothedLoss(cfg.loss_smoothing) if cfg.loss_smoothing < 1.0 else None
        self._owners = self.online.param_owners()
        self.noisy = cfg.exploration == "noise"
        self.updates = 0
        self.alpha = [1.0 if self.noisy else float("nan")] * len(self.seeds)
        self.epsilon = cfg.eps_start if not self.noisy else 0.0
        if self.noisy:
            self._resample_noise()

    @property
    def n_members(self) -> int:
        return len(self.seeds)

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    # ---------------------------------------------------------------- acting
    def act(self, obs: np.ndarray) -> np.ndarray | int:
        """Exploring actions ``[S]`` for ``obs`` ``[S, obs_dim]`` (member ``i`` sees row ``i``):
        eps-greedy, or greedy under the current parameter noise."""
        if obs.ndim == 1:
            return int(self.act(obs[None])[0])
        if self.noisy:
            return self._argmax(obs)
        explore = np.array(  # each member's own draws: explore with probability epsilon
            [
                int(r.integers(self.n_actions)) if r.random() < self.epsilon else -1
                for r in self.rngs
            ],
            dtype=np.int64,
        )
        return explore if explore.min() >= 0 else np.where(explore >= 0, explore, self._argmax(obs))

    def greedy(self, obs: np.ndarray) -> np.ndarray | int:
        """Evaluation actions (mean weights, no noise, no epsilon) of ``[S, obs_dim]``
        observations (``[S]``), or of ``[S, B, obs_dim]`` (``[S, B]``)."""
        if obs.ndim == 1:
            return int(self.greedy(obs[None])[0])
        was_training = self.online.training
        self.online.eval()
        actions = self._argmax(obs)
        self.online.train(was_training)
        return actions

    def greedy_batch(self, obs: np.ndarray) -> np.ndarray:
        """A one-seed agent's evaluation actions of ``[M, obs_dim]``, in one forward pass."""
        return self.greedy(obs[None])[0]

    @torch.no_grad()
    def _argmax(self, obs: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(obs).to(self.device)
        q = self.online(x if x.dim() == 3 else x.unsqueeze(1))
        return q.argmax(dim=2).reshape(obs.shape[:-1]).numpy(force=True)

    @torch.no_grad()
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """The online Q-values ``[S, B, A]`` of ``obs`` ``[S, B, obs_dim]`` (current noise)."""
        if obs.ndim == 2:
            return self.q_values(obs[None])[0]
        return (
            self.online(torch.as_tensor(obs, dtype=torch.float32, device=self.device)).cpu().numpy()
        )

    def after_step(self, step: int, success_rates: Sequence[float] | float) -> None:
        """The exploration schedules after env step ``step`` (1-based): epsilon, alpha(n), noise
        resets; ``success_rates[i]``: member ``i``'s P_n, its recent success rate."""
        cfg = self.cfg
        if not self.noisy:
            self.epsilon = linear_epsilon(step, cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps)
            return
        alpha = [1.0] * self.n_members
        if cfg.adaptive_alpha:
            decay = (cfg.alpha_max, cfg.alpha_min, cfg.alpha_decay_steps)
            gain = cfg.performance_gain  # off: P = 0.5, where g(P) = 1
            rates = [success_rates] if np.ndim(success_rates) == 0 else success_rates
            alpha = [adaptive_alpha(step, p if gain else 0.5, *decay) for p in rates]
        if alpha != self.alpha:
            self.alpha = alpha
            self._set_noise_scale()
        if noise_reset_due(step, cfg.noise_reset_every):
            self._resample_noise()

    def _set_noise_scale(self) -> None:
        self.online.set_noise_scale(self.alpha)
        self.target.set_noise_scale(self.alpha)

    def _resample_noise(self) -> None:
        # per member, the online network's draws, then the target's (docs/agents.md)
        self.online.reset_noise(self.noise_generators)
        self.target.reset_noise(self.noise_generators)

    # ---------------------------------------------------------------- learning
    def learn(self, batch: ReplayBufferSamples) -> tuple[Any, Any]:
        """One gradient step per member on its batch ``[S, B, ...]``; returns per-member (raw
        loss, smoothed loss)."""
        if batch.observations.dim() == 2:  # one seed's [B, ...]
            loss, smoothed = self.learn(ReplayBufferSamples(*(t.unsqueeze(0) for t in batch)))
            return loss[0], smoothed[0]
        cfg = self.cfg
        batch = ReplayBufferSamples(*(t.to(self.device, non_blocking=True) for t in batch))
        loss = self.td_loss(batch)
        objective = self.smoothed(loss) if self.smoothed is not None else loss
        self.optimizer.zero_grad(set_to_none=True)
        objective.sum().backward()  # the members' losses are independent: each its own gradient
        if cfg.grad_clip > 0:
            clip_grad_norm_per_member_(self._owners, self.n_members, cfg.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.updates += 1
        if cfg.target_update == "soft":  # trained parameters only (targets.trained_pairs)
            soft_update(self._soft_target, self.trained_params, cfg.tau)
        elif self.updates % cfg.target_update_every == 0:
            hard_update(self.target, self.online)
        return loss.tolist(), objective.detach().tolist()

    def td_loss(self, batch: ReplayBufferSamples) -> torch.Tensor:
        """Each member's TD loss ``[S]`` on its batch (differentiable in the online network)."""
        obs, actions, rewards, next_obs, terminated = batch
        now, nxt = obs, next_obs
        if self.online.encodes:  # [obs; next_obs] encoded once (parameter-free, row-wise)
            features = self.online.encode(torch.cat((obs, next_obs), dim=1))
            now, nxt = features[:, : obs.shape[1]], features[:, obs.shape[1] :]
        q_tm1 = self.online.from_features(now)
        with torch.no_grad():  # the next state's values are targets: no gradient
            q_t_selector = self.online.from_features(nxt) if self.cfg.double else None
            q_t_target = self.target.from_features(nxt)
            discount_t = bootstrap_discount(terminated, self.cfg.gamma)
            if q_t_selector is None:
                target = q_learning_target(rewards, discount_t, q_t_target)
            else:
                target = double_q_target(rewards, discount_t, q_t_target, q_t_selector)
        return td_loss(q_tm1, actions, target, kind=self.cfg.loss)

    # ---------------------------------------------------------------- members
    def _trained_entries(self, i: int) -> list:
        """Member ``i``'s trained parameters in its own network's order (the optimiser's view)."""
        entries = self.online.member_entries(i)
        template = self.online._template
        return [entries[name] for name, p in template.named_parameters() if p.requires_grad]

    def select_members(self, index: Sequence[int]) -> None:
        """Keep only the members ``index`` (e.g. drop seeds whose runs have ended)."""
        index = list(index)
        self.online.select_members(index)
        self.target.select_members(index)
        select_adam_members(self.optimizer, [p for p, k in self._owners if k is None], index)
        self._owners = self.online.param_owners()
        if self.smoothed is not None:
            self.smoothed.select_members(index)
        for name in ("seeds", "noise_generators", "rngs", "alpha"):
            setattr(self, name, [getattr(self, name)[i] for i in index])

    def state_dict(self, i: int = 0) -> dict[str, Any]:
        """Member ``i``'s state as a one-seed agent's: tensors and plain types only, so it loads
        with ``torch.load(weights_only=True)``."""
        smoothed = None if self.smoothed is None else self.smoothed.value
        return {
            "online": self.online.member_state_dict(i),
            "target": self.target.member_state_dict(i),
            "optimizer": member_adam_state(self.optimizer, self._trained_entries(i)),
            "scheduler": self.scheduler.state_dict(),
            "smoothed_loss": None if smoothed is None else smoothed[i],
            "updates": self.updates,
            "alpha": self.alpha[i],
            "epsilon": self.epsilon,
            "noise_generator": self.noise_generators[i].get_state(),
            "rng": self.rngs[i].bit_generator.state,  # the eps-greedy draws
        }

    def load_state_dict(self, state: dict[str, Any], i: int = 0) -> None:
        """Load a one-seed :meth:`state_dict` into member ``i`` (the shared clocks, updates,
        epsilon and the lr schedule, are the state's)."""
        self.online.load_member(i, state["online"])
        self.target.load_member(i, state["target"])
        load_member_adam_state(self.optimizer, self._trained_entries(i), state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if self.smoothed is not None:
            self.smoothed.load_member(i, self.n_members, state["smoothed_loss"], self.device)
        self.updates = int(state["updates"])
        self.alpha[i] = float(state["alpha"])
        if self.noisy:
            self._set_noise_scale()
        self.epsilon = float(state["epsilon"])
        self.noise_generators[i].set_state(state["noise_generator"])
        if "rng" in state:  # checkpoints from before the eps-greedy state was kept lack it
            self.rngs[i].bit_generator.state = state["rng"]

    def member_agent(self, i: int) -> Agent:
        """Member ``i`` as a one-seed agent (a copy), for checkpoints and evaluation."""
        cfg, seed = self.cfg, self.seeds[i]
        agent = Agent(cfg, self.obs_dim, self.n_actions, self.total_steps, [seed], self.grid_size)
        agent.load_state_dict(self.state_dict(i))
        return agent
