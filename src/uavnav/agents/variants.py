"""The four agents as compositions of the parts in this package (SPEC 3).

Standard DQN, Double DQN, NoisyNet DQN and Improved Noisy DQN differ only in the fields of
their :class:`~uavnav.config.AgentConfig` (see ``uavnav.config.AGENT_DEFAULTS``): which network,
which exploration, which target, which target sync, which loss and which learning-rate
schedule. :class:`Agent` wires those parts together once; there is no per-agent subclass.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from uavnav.agents.buffer import ReplayBufferSamples
from uavnav.agents.encoders import make_encoder
from uavnav.agents.handgrad import HandGrad, encode_pair, td_gradients
from uavnav.agents.networks import (
    EncodedQNetwork,
    ImprovedNoisyQNetwork,
    MLPQNetwork,
    NoisyQNetwork,
    QNetwork,
)
from uavnav.agents.noisy import NoisyLinear, freeze_sigmas, redraw_noise
from uavnav.agents.optim import LeanAdam, clip_grad_norm
from uavnav.agents.schedules import (
    adaptive_alpha,
    constant_scheduler,
    linear_epsilon,
    noise_reset_due,
    warmup_cosine_scheduler,
)
from uavnav.agents.targets import (
    SmoothedLoss,
    bootstrap_discount,
    double_q_target,
    q_learning_target,
    td_loss,
)
from uavnav.agents.updates import hard_update, soft_update, trained_pairs
from uavnav.config import AGENT_NAMES, AgentConfig


def make_network(cfg: AgentConfig, obs_dim: int, n_actions: int, grid_size: int = 15) -> QNetwork:
    """The Q-network the config names (SPEC 3's 'network' row), reading the observation
    through ``cfg.encoding``."""
    encoder, in_dim = make_encoder(cfg.encoding, grid_size, obs_dim)
    hidden = (cfg.hidden, cfg.hidden)
    if cfg.network == "mlp":
        body: QNetwork = MLPQNetwork(in_dim, n_actions, hidden)
    elif cfg.network == "noisy":
        body = NoisyQNetwork(in_dim, n_actions, hidden, sigma0=cfg.sigma0)
    else:
        body = ImprovedNoisyQNetwork(
            in_dim,
            n_actions,
            hidden_size=cfg.hidden,
            n_residual_blocks=cfg.n_residual_blocks,
            sigma0=cfg.sigma0,
            noisy_head=cfg.noisy_head,
            residual=cfg.residual,
        )
    head = body.net[-1] if isinstance(body, NoisyQNetwork) else getattr(body, "head", None)
    if cfg.head_bias_sigma > 0 and isinstance(head, NoisyLinear):
        with torch.no_grad():
            head.bias_sigma.fill_(cfg.head_bias_sigma)
    if not cfg.learn_sigma:
        freeze_sigmas(body)
    return body if cfg.encoding == "raw" else EncodedQNetwork(encoder, body)


class Agent:
    """One DQN-family agent: online and target networks, optimiser, schedules, exploration.

    The training loop calls, per env step: :meth:`act`, then :meth:`after_step` (noise scale,
    noise resampling), then :meth:`learn` on a replay batch once the buffer is warm.
    """

    def __init__(
        self,
        cfg: AgentConfig,
        obs_dim: int,
        n_actions: int,
        total_steps: int,
        seed: int,
        grid_size: int = 15,
    ) -> None:
        self.cfg = cfg
        self.n_actions = n_actions
        torch.manual_seed(seed)  # network initialisation
        self.online = make_network(cfg, obs_dim, n_actions, grid_size)
        self.target = make_network(cfg, obs_dim, n_actions, grid_size)
        hard_update(self.target, self.online)
        self.target.train()  # the target's noise is active too (resampled with the online's)
        self.noise_generator = torch.Generator().manual_seed(seed + 1)
        self.rng = np.random.default_rng(seed + 2)  # eps-greedy draws
        # parameter lists kept once: the hot path would otherwise walk the module tree per step
        self._online_params = list(self.online.parameters())
        self._target_params = list(self.target.parameters())
        self._soft_target, self._trained_params = trained_pairs(
            self._target_params, self._online_params
        )
        # Adam(fused=True): one kernel for all parameters; LeanAdam.update skips its bookkeeping
        self.optimizer = LeanAdam(self._trained_params, lr=cfg.lr)
        if cfg.lr_schedule == "warmup_cosine":
            self.scheduler = warmup_cosine_scheduler(self.optimizer, cfg.warmup_steps, total_steps)
        else:
            self.scheduler = constant_scheduler(self.optimizer)
        self.smoothed = SmoothedLoss(cfg.loss_smoothing) if cfg.loss_smoothing < 1.0 else None
        self._hand = HandGrad.pair(self.online, self.target)
        self._use_hand = True
        self.noisy = cfg.exploration == "noise"
        self._compiled = None
        if cfg.compile:
            from uavnav.agents.compiled import CompiledLearn  # imports torch's compiler stack

            self._compiled = CompiledLearn(self)
        self.updates = 0
        self.alpha = 1.0 if self.noisy else float("nan")
        self.epsilon = cfg.eps_start if not self.noisy else 0.0
        if self.noisy:
            self._resample_noise()

    # ---------------------------------------------------------------- acting
    def act(self, obs: np.ndarray) -> int:
        """The exploring action: eps-greedy, or greedy under the current parameter noise."""
        if not self.noisy and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        with torch.no_grad():
            q = self._q_online(torch.from_numpy(obs).unsqueeze(0))
        return int(q.argmax(dim=1).item())

    def _q_online(self, obs: torch.Tensor) -> torch.Tensor:
        """``self.online(obs)`` (no autograd), through the hand-written chain where there is one."""
        if not self.hand_grad:
            return self.online(obs)
        if self._compiled is not None and self._compiled.acts:
            return self._compiled.q_values(obs)
        online = self._hand[0]
        return online.forward(self.online.encode(obs), online.weights())

    def greedy(self, obs: np.ndarray) -> int:
        """The evaluation action: mean weights, no noise, no epsilon."""
        was_training = self.online.training
        self.online.eval()
        with torch.no_grad():
            q = self.online(torch.from_numpy(obs).unsqueeze(0))
        self.online.train(was_training)
        return int(q.argmax(dim=1).item())

    def after_step(self, step: int, success_rate: float) -> None:
        """Exploration schedules after env step ``step`` (1-based): epsilon, alpha(n), resets.

        ``success_rate`` is P_n, the success rate over the last episodes, for g(P).
        """
        cfg = self.cfg
        if not self.noisy:
            self.epsilon = linear_epsilon(step, cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps)
            return
        if cfg.adaptive_alpha:
            alpha = adaptive_alpha(
                step,
                success_rate if cfg.performance_gain else 0.5,
                cfg.alpha_max,
                cfg.alpha_min,
                cfg.alpha_decay_steps,
            )
        else:
            alpha = 1.0
        if alpha != self.alpha:
            self.alpha = alpha
            self.online.set_noise_scale(alpha)
            self.target.set_noise_scale(alpha)
        if noise_reset_due(step, cfg.noise_reset_every):
            self._resample_noise()

    def _resample_noise(self) -> None:
        # SPEC 3: the target network's noise is resampled whenever the online network's is
        redraw_noise(self.online.noisy_layers + self.target.noisy_layers, self.noise_generator)

    # ---------------------------------------------------------------- learning
    def learn(self, batch: ReplayBufferSamples) -> tuple[float, float]:
        """One gradient step on a replay batch; returns (raw loss, smoothed loss)."""
        cfg = self.cfg
        obs, actions, rewards, next_obs, terminated = batch
        # [obs; next_obs] encoded once; the online and the target network read the same features
        now, nxt = encode_pair(self.online, obs, next_obs)
        eager = self._compiled is None
        if not eager:
            # one compiled call: the gradients, clipping, Adam and the soft update
            loss = self._compiled(now, nxt, batch)
            objective = self.smoothed(loss) if self.smoothed is not None else loss
        elif self.hand_grad:
            loss, objective = td_gradients(
                self._hand, now, nxt, batch, self._td_target, self.smoothed, cfg
            )
        else:
            q_tm1 = self.online.from_features(now)
            with torch.no_grad():
                # the online net (same noise, same weights) only selects the next actions: a
                # pass without autograd, so the backward pass skips these rows
                q_t_selector = self.online.from_features(nxt) if cfg.double else None
                q_t_target = self.target.from_features(nxt)
                target = self._td_target(rewards, terminated, q_t_target, q_t_selector)
            loss = td_loss(q_tm1, actions, target, kind=cfg.loss)
            objective = self.smoothed(loss) if self.smoothed is not None else loss
            self.optimizer.zero_grad(set_to_none=True)
            objective.backward()
        if eager:
            if cfg.grad_clip > 0:
                clip_grad_norm([p.grad for p in self._trained_params], cfg.grad_clip)
            self.optimizer.update()
        self.scheduler.step()
        self.updates += 1
        if cfg.target_update == "soft":
            if eager:
                soft_update(self._soft_target, self._trained_params, cfg.tau)
        elif self.updates % cfg.target_update_every == 0:
            hard_update(self._target_params, self._online_params)
        # the Adam kernel and the target updates (on .data) leave the version counters alone
        self._drop_kept_weights()
        return loss.item(), objective.item()

    def _td_target(self, rewards, terminated, q_t_target, q_t_selector) -> torch.Tensor:
        discount_t = bootstrap_discount(terminated, self.cfg.gamma)
        if self.cfg.double:
            return double_q_target(rewards, discount_t, q_t_target, q_t_selector)
        return q_learning_target(rewards, discount_t, q_t_target)

    def _drop_kept_weights(self) -> None:
        """Forget the noisy weights :meth:`HandGrad.weights` keeps (they may be stale now)."""
        if self._hand is not None:
            for hand in self._hand:
                hand.clear()

    @property
    def hand_grad(self) -> bool:
        """Whether :meth:`learn` computes its gradients with :mod:`uavnav.agents.handgrad`
        (the default wherever both networks are its affine chains; the same numbers as
        autograd). Set it to False to run autograd."""
        return self._hand is not None and self._use_hand

    @hand_grad.setter
    def hand_grad(self, value: bool) -> None:
        self._use_hand = bool(value)

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.online(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain types only, so it loads with ``torch.load(weights_only=True)``."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "smoothed_loss": None if self.smoothed is None else self.smoothed.value,
            "updates": self.updates,
            "alpha": self.alpha,
            "epsilon": self.epsilon,
            "noise_generator": self.noise_generator.get_state(),
            "rng": self.rng.bit_generator.state,  # the eps-greedy draws
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self._drop_kept_weights()  # new weights, whatever their version counters say
        self.optimizer.load_state_dict(state["optimizer"])
        if self._compiled is not None:
            self._compiled.reset()  # the optimiser's state tensors were replaced
        self.scheduler.load_state_dict(state["scheduler"])
        if self.smoothed is not None and state["smoothed_loss"] is not None:
            self.smoothed.load_state_dict(
                {"lam": self.cfg.loss_smoothing, "init": "zero", "value": state["smoothed_loss"]}
            )
        self.updates = int(state["updates"])
        self.alpha = float(state["alpha"])
        self.epsilon = float(state["epsilon"])
        self.noise_generator.set_state(state["noise_generator"])
        if "rng" in state:  # checkpoints from before the eps-greedy state was kept lack it
            self.rng.bit_generator.state = state["rng"]


def make_agent(
    cfg: AgentConfig,
    obs_dim: int,
    n_actions: int,
    total_steps: int,
    seed: int = 0,
    grid_size: int = 15,
) -> Agent:
    """``uavnav.agents.make_agent``: the agent ``cfg.name`` with ``cfg``'s settings."""
    if cfg.name not in AGENT_NAMES:
        raise ValueError(
            f"agent.name: unknown agent {cfg.name!r} (valid: {', '.join(AGENT_NAMES)})"
        )
    return Agent(cfg, obs_dim, n_actions, total_steps, seed, grid_size)
