"""Pure TD-target and loss functions (rlax style), plus the paper's smoothed loss.

Names are time-indexed as in rlax: ``q_tm1``, ``a_tm1`` belong to the state the action was
taken in (``s_n``), ``r_t``, ``discount_t``, ``q_t_*`` to the next state (``s_{n+1}``). ``q_*``
are ``[..., B, n_actions]``, the others ``[..., B]`` (a leading axis: stacked seeds).
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

LossKind = Literal["mse", "huber"]


def bootstrap_discount(terminated: torch.Tensor, gamma: float) -> torch.Tensor:
    """``discount_t = gamma * (1 - terminated)``: the target bootstraps through truncation (the
    step limit) but never through termination (docs/environment.md, "Episode end")."""
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    return gamma * (1.0 - terminated.float())


def q_learning_target(
    r_t: torch.Tensor, discount_t: torch.Tensor, q_t_target: torch.Tensor
) -> torch.Tensor:
    """DQN target ``y = r_t + discount_t * max_a Q_target(s_t, a)`` (paper Eq. for ``y``)."""
    return r_t + discount_t * q_t_target.amax(dim=-1)


def double_q_target(
    r_t: torch.Tensor,
    discount_t: torch.Tensor,
    q_t_target: torch.Tensor,
    q_t_selector: torch.Tensor,
) -> torch.Tensor:
    """Double DQN target ``y = r_t + discount_t * Q_target(s_t, argmax_a Q_selector(s_t, a))``.

    The online network (``q_t_selector``) picks the action, the target network values it
    (van Hasselt et al. 2016; the paper's ``y_n``). Ties go to the lowest action index.
    """
    a_t = q_t_selector.argmax(dim=-1, keepdim=True)
    return r_t + discount_t * q_t_target.gather(-1, a_t).squeeze(-1)


def q_value_at(q_tm1: torch.Tensor, a_tm1: torch.Tensor) -> torch.Tensor:
    """``Q(s_tm1, a_tm1)`` for each batch row: ``q_tm1[i, a_tm1[i]]``."""
    return q_tm1.gather(-1, a_tm1.long().unsqueeze(-1)).squeeze(-1)


def td_loss(
    q_tm1: torch.Tensor,
    a_tm1: torch.Tensor,
    target: torch.Tensor,
    kind: LossKind = "mse",
    huber_delta: float = 1.0,
) -> torch.Tensor:
    """Batch-mean TD loss between ``Q(s_tm1, a_tm1)`` and the detached ``target`` (paper's
    ``L_n``; a semi-gradient, as in DQN): one loss for ``[B, A]``, each seed's ``[S]`` for
    ``[S, B, A]``.

    ``"mse"``: ``mean((y - Q)^2)``, the paper's loss. ``"huber"``: ``F.huber_loss`` with
    ``huber_delta`` (``0.5 x^2`` inside ``|x| <= delta``: half the MSE's gradient there).
    """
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
    """The paper's smoothed loss ``L_hat_n = lam * L_n + (1 - lam) * L_hat_{n-1}``, per seed
    (docs/agents.md, "Targets, losses and target sync").

    The history is detached, so the gradient of ``L_hat_n`` is exactly ``lam * grad L_n``: a
    rescaling Adam is invariant to (up to its ``eps``), though gradient clipping is not.
    ``L_hat_{-1} = 0``, so the first step carries the same ``lam`` scale as the others (a first
    step ``1/lam`` times larger would inflate Adam's second moment for hundreds of steps); the
    logged value is biased low early on, by ``(1 - lam)^(n+1)``.
    """

    def __init__(self, lam: float = 0.1) -> None:
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"SmoothedLoss: lam must lie in (0, 1], got {lam}")
        self.lam = lam
        self._previous: torch.Tensor | None = None

    def __call__(self, loss: torch.Tensor) -> torch.Tensor:
        """Return ``L_hat_n`` (differentiable through ``loss``) and remember it, detached."""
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

    def load_member(
        self, i: int, n_members: int, value: float | None, device: torch.device | str = "cpu"
    ) -> None:
        """Set seed ``i``'s ``L_hat`` of ``n_members`` per-seed losses (None: no history)."""
        if value is None:
            return
        if self._previous is None:  # lam * L + (1 - lam) * 0 is lam * L for the others
            self._previous = torch.zeros(n_members, device=device)
        self._previous[i] = float(value)

    def select_members(self, index: list[int]) -> None:
        """Keep the seeds ``index`` of per-seed losses."""
        if self._previous is not None:
            self._previous = self._previous[list(index)].clone()
