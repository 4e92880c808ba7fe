"""TD targets, losses and target sync (docs/agents.md, "Targets, losses and target sync") as pure
functions, rlax style. Imports torch only.

``q_tm1``, ``a_tm1`` belong to the state the action was taken in (``s_n``); ``r_t``,
``discount_t``, ``q_t_*`` to the next state (``s_{n+1}``). ``q_*`` are ``[..., B, n_actions]``,
the others ``[..., B]`` (a leading axis: stacked seeds).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

LossKind = Literal["mse", "huber"]
Params = nn.Module | Iterable[torch.Tensor]


def bootstrap_discount(terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """``discount_t = gamma * (1 - terminated)``: bootstrap through truncation, never through
    termination (docs/environment.md, "Episode end")."""
    return gamma * (1.0 - terminated.float())


def q_learning_target(
    r_t: torch.Tensor, discount_t: torch.Tensor, q_t_target: torch.Tensor
) -> torch.Tensor:
    """DQN target ``y = r_t + discount_t * max_a Q_target(s_t, a)``."""
    return r_t + discount_t * q_t_target.amax(dim=-1)


def double_q_target(
    r_t: torch.Tensor,
    discount_t: torch.Tensor,
    q_t_target: torch.Tensor,
    q_t_selector: torch.Tensor,
) -> torch.Tensor:
    """Double DQN target ``y = r_t + discount_t * Q_target(s_t, argmax_a Q_selector(s_t, a))``
    (van Hasselt et al. 2016); ties go to the lowest action index."""
    a_t = q_t_selector.argmax(dim=-1, keepdim=True)
    return r_t + discount_t * q_t_target.gather(-1, a_t).squeeze(-1)


def q_value_at(q_tm1: torch.Tensor, a_tm1: torch.Tensor) -> torch.Tensor:
    """``Q(s_tm1, a_tm1)`` for each batch row."""
    return q_tm1.gather(-1, a_tm1.long().unsqueeze(-1)).squeeze(-1)


def td_loss(
    q_tm1: torch.Tensor,
    a_tm1: torch.Tensor,
    target: torch.Tensor,
    kind: LossKind = "mse",
    huber_delta: float = 1.0,
) -> torch.Tensor:
    """Batch-mean TD loss (the paper's ``L_n``, a semi-gradient) between ``Q(s_tm1, a_tm1)`` and
    the detached ``target``: one loss for ``[B, A]``, each seed's ``[S]`` for ``[S, B, A]``;
    ``"mse"`` (the paper's) or ``"huber"`` (``F.huber_loss`` with ``huber_delta``)."""
    q_sa = q_value_at(q_tm1, a_tm1)
    target = target.detach()
    reduction = "mean" if q_sa.dim() == 1 else "none"
    if kind == "mse":
        loss = F.mse_loss(q_sa, target, reduction=reduction)
    elif kind == "huber":
        loss = F.huber_loss(q_sa, target, reduction=reduction, delta=huber_delta)
    else:
        raise ValueError(f"td_loss: kind must be 'mse' or 'huber', got {kind!r}")
    return loss if q_sa.dim() == 1 else loss.mean(dim=-1)


class SmoothedLoss:
    """The paper's smoothed loss ``L_hat_n = lam * L_n + (1 - lam) * L_hat_{n-1}``, per seed.

    The history is detached, so the gradient is ``lam * grad L_n``. ``L_hat_{-1} = 0``: a first
    step ``1/lam`` times larger than the others would inflate Adam's second moment for long.
    """

    def __init__(self, lam: float = 0.1) -> None:
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"SmoothedLoss: lam must lie in (0, 1], got {lam}")
        self.lam = lam
        self._previous: torch.Tensor | None = None

    def __call__(self, loss: torch.Tensor) -> torch.Tensor:
        """``L_hat_n``, differentiable through ``loss``; remembered detached."""
        if self._previous is None:
            smoothed = self.lam * loss
        else:
            smoothed = self.lam * loss + (1.0 - self.lam) * self._previous
        self._previous = smoothed.detach()
        return smoothed

    @property
    def value(self) -> float | list[float] | None:
        """The last ``L_hat_n`` (a list for per-seed losses), None before any step."""
        return None if self._previous is None else self._previous.tolist()

    def load_member(self, i: int, n_members: int, value: float | None, device="cpu") -> None:
        """Set seed ``i``'s ``L_hat`` of ``n_members`` per-seed losses (None: no history)."""
        if value is None:
            return
        if self._previous is None:  # lam * L + (1 - lam) * 0 is lam * L for the others
            self._previous = torch.zeros(n_members, device=device)
        self._previous[i] = float(value)

    def select_members(self, index: list[int]) -> None:
        if self._previous is not None:
            self._previous = self._previous[list(index)].clone()


def _pairs(target: Params, online: Params) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Both networks' parameters (a module, or a list of its parameters), paired."""
    ts, ps = (list(n.parameters() if isinstance(n, nn.Module) else n) for n in (target, online))
    if len(ts) != len(ps) or any(t.shape != p.shape for t, p in zip(ts, ps, strict=False)):
        raise ValueError("target and online networks must have the same parameter shapes")
    return list(zip(ts, ps, strict=True))


def trained_pairs(target: Params, online: Params) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``(target's, online's)`` parameters for every trained online parameter: a frozen one (a
    fixed sigma) stays equal in both, so a soft update may skip it, bit for bit."""
    pairs = [(t, o) for t, o in _pairs(target, online) if o.requires_grad]
    return [t for t, _ in pairs], [o for _, o in pairs]


@torch.no_grad()
def soft_update(target: Params, online: Params, tau: float) -> None:
    """Polyak update ``theta_target <- tau * theta + (1 - tau) * theta_target``; parameters only:
    each network keeps its own noise buffers."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"soft_update: tau must lie in [0, 1], got {tau}")
    for t, o in _pairs(target, online):
        t.lerp_(o, tau)


@torch.no_grad()
def hard_update(target: Params, online: Params) -> None:
    """``theta_target <- theta`` in place (DQN's periodic target copy); parameters only."""
    for t, o in _pairs(target, online):
        t.copy_(o)
