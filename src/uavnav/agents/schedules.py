"""Schedules (docs/agents.md): epsilon, the adaptive noise scale alpha(n), noise resampling, lr.

Each is a pure function of the step count; the learning rate's is also a
``torch.optim.lr_scheduler.LambdaLR`` (:func:`lr_scheduler`) whose state round-trips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.optim.lr_scheduler import LambdaLR


def linear_epsilon(
    step: int, start: float = 1.0, end: float = 0.05, duration: int = 50_000
) -> float:
    """Epsilon-greedy's epsilon: ``start`` to ``end`` linearly over ``duration`` steps, then
    ``end`` (CleanRL's ``linear_schedule``)."""
    if duration < 1 or step < 0:
        raise ValueError(f"linear_epsilon: need duration >= 1, step >= 0; got {duration}, {step}")
    return start + min(step / duration, 1.0) * (end - start)


def performance_gain(p_success: float) -> float:
    """The paper's feedback ``g(P) = 1.2 if P < 0.3, 0.9 if P > 0.8, else 1.0`` (both strict)."""
    if not 0.0 <= p_success <= 1.0:
        raise ValueError(f"performance_gain: p_success must lie in [0, 1], got {p_success}")
    return 1.2 if p_success < 0.3 else 0.9 if p_success > 0.8 else 1.0


def adaptive_alpha(
    n: int,
    p_success: float,
    alpha_max: float = 1.0,
    alpha_min: float = 0.1,
    t_decay: int = 50_000,
) -> float:
    """Noise scale ``alpha(n) = [a_min + (a_max - a_min)(1 - min(n / T_decay, 1))] * g(P_n)``.

    docs/agents.md, "Exploration": the paper's formula with ``n / T_decay`` clamped at 1, so
    ``alpha`` does not go negative; ``g`` (:func:`performance_gain`) may lift it above
    ``alpha_max``, as the formula says.
    """
    if t_decay < 1 or n < 0:
        raise ValueError(f"adaptive_alpha: need t_decay >= 1, n >= 0; got {t_decay}, {n}")
    if not 0.0 <= alpha_min <= alpha_max:
        raise ValueError(
            f"adaptive_alpha: need 0 <= alpha_min <= alpha_max, got {alpha_min}, {alpha_max}"
        )
    decayed = alpha_min + (alpha_max - alpha_min) * (1.0 - min(n / t_decay, 1.0))
    return decayed * performance_gain(p_success)


def noise_reset_due(step: int, k: int) -> bool:
    """``n mod k == 0``: resample the noise every ``k`` steps (paper; ``k = 1`` every step)."""
    if k < 1:
        raise ValueError(f"noise_reset_due: k must be >= 1, got {k}")
    return step % k == 0


def warmup_cosine(step: int, warmup: int, total: int) -> float:
    """Learning-rate multiplier ``eta_n / eta_0`` of the paper's warm-up + cosine schedule.

    ``n / T_warmup`` for ``n <= T_warmup``, then
    ``(1 + cos(pi (n - T_warmup) / (T_total - T_warmup))) / 2``, reaching 0 at ``T_total``
    and held at 0 after it. ``warmup = 0`` is pure cosine annealing (1 at ``n = 0``).
    """
    if not 0 <= warmup < total:
        raise ValueError(f"warmup_cosine: need 0 <= warmup < total, got {warmup}, {total}")
    if step < 0:
        raise ValueError(f"warmup_cosine: step must be >= 0, got {step}")
    if step <= warmup and warmup > 0:
        return step / warmup
    progress = min((step - warmup) / (total - warmup), 1.0)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


@dataclass
class WarmupCosine:
    """:func:`warmup_cosine` of update ``n = i + 1`` for ``LambdaLR``'s call ``i`` (the paper
    counts from 1: the first update gets ``1 / warmup``, not a wasted zero); a dataclass so
    that ``LambdaLR.state_dict`` stores ``warmup`` and ``total``."""

    warmup: int
    total: int

    def __call__(self, i: int) -> float:
        return warmup_cosine(i + 1, self.warmup, self.total)


def lr_scheduler(
    optimizer: torch.optim.Optimizer, kind: str = "constant", warmup: int = 0, total: int = 1
) -> LambdaLR:
    """``agent.lr_schedule`` as a ``LambdaLR`` to step after each ``optimizer.step()``:
    ``"constant"`` (the baselines'), or ``"warmup_cosine"`` over ``total`` = ``T_total``
    updates (the Improved agent's; docs/agents.md, "Learning-rate schedule")."""
    if kind == "constant":
        return LambdaLR(optimizer, lr_lambda=lambda i: 1.0)
    warmup_cosine(0, warmup, total)  # validates the arguments now, not at the first step
    return LambdaLR(optimizer, lr_lambda=WarmupCosine(warmup, total))
