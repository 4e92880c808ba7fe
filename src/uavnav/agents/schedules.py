"""Schedules (docs/agents.md): epsilon, the adaptive noise scale alpha(n), noise resampling, lr;
each a pure function of the step count (the ranges are checked by ``uavnav.config``). Imports
torch only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.optim.lr_scheduler import LambdaLR


def linear_epsilon(
    step: int, start: float = 1.0, end: float = 0.05, duration: int = 50_000
) -> float:
    """``start`` to ``end`` linearly over ``duration`` steps, then ``end``."""
    return start + min(step / duration, 1.0) * (end - start)


def performance_gain(p_success: float) -> float:
    """The paper's ``g(P) = 1.2 if P < 0.3, 0.9 if P > 0.8, else 1.0`` (both strict)."""
    return 1.2 if p_success < 0.3 else 0.9 if p_success > 0.8 else 1.0


def adaptive_alpha(
    n: int, p_success: float, alpha_max: float = 1.0, alpha_min: float = 0.1, t_decay=50_000
) -> float:
    """``alpha(n) = [a_min + (a_max - a_min)(1 - min(n / T_decay, 1))] * g(P_n)``: the paper's,
    with ``n / T_decay`` clamped at 1 so that alpha stays positive; ``g`` may lift it above
    ``alpha_max``."""
    decayed = alpha_min + (alpha_max - alpha_min) * (1.0 - min(n / t_decay, 1.0))
    return decayed * performance_gain(p_success)


def noise_reset_due(step: int, k: int) -> bool:
    """``n mod k == 0``: resample the noise every ``k`` steps."""
    return step % k == 0


def warmup_cosine(step: int, warmup: int, total: int) -> float:
    """The paper's lr multiplier ``eta_n / eta_0``: ``n / T_warmup`` up to ``T_warmup``, then
    ``(1 + cos(pi (n - T_warmup) / (T_total - T_warmup))) / 2``, held at 0 after ``T_total``."""
    if not 0 <= warmup < total:
        raise ValueError(f"warmup_cosine: need 0 <= warmup < total, got {warmup}, {total}")
    if step <= warmup and warmup > 0:
        return step / warmup
    progress = min((step - warmup) / (total - warmup), 1.0)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


@dataclass
class WarmupCosine:
    """:func:`warmup_cosine` of update ``n = i + 1`` for ``LambdaLR``'s call ``i`` (the first
    update gets ``1 / warmup``); a dataclass, so ``LambdaLR.state_dict`` keeps its fields."""

    warmup: int
    total: int

    def __call__(self, i: int) -> float:
        return warmup_cosine(i + 1, self.warmup, self.total)


def lr_scheduler(
    optimizer: torch.optim.Optimizer, kind: str = "constant", warmup: int = 0, total: int = 1
) -> LambdaLR:
    """``agent.lr_schedule`` as a ``LambdaLR`` stepped after each update: ``"constant"``, or
    ``"warmup_cosine"`` over ``total`` = ``T_total`` updates."""
    if kind == "constant":
        return LambdaLR(optimizer, lr_lambda=lambda i: 1.0)
    warmup_cosine(0, warmup, total)  # checks the arguments now, not at the first step
    return LambdaLR(optimizer, lr_lambda=WarmupCosine(warmup, total))
