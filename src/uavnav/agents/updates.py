"""Target-network sync (docs/agents.md, "Targets, losses and target sync"): hard copy every C
updates, or Polyak averaging.

Both move parameters only: the buffers (the noise draws and ``alpha``) stay each network's own,
resampled on the online and the target network alike (docs/agents.md, "Exploration").
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

Params = nn.Module | Iterable[torch.Tensor]


def _pairs(target: Params, online: Params) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Both networks' parameters, paired (a module, or a list of its parameters)."""
    ts, ps = (list(n.parameters() if isinstance(n, nn.Module) else n) for n in (target, online))
    if len(ts) != len(ps) or any(t.shape != p.shape for t, p in zip(ts, ps, strict=False)):
        raise ValueError("target and online networks must have the same parameter shapes")
    return list(zip(ts, ps, strict=True))


def trained_pairs(target: Params, online: Params) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``(target's, online's)`` parameters for every trained online parameter: a frozen one (a
    fixed sigma) is equal in both networks all run, so a soft update may skip it, bit for bit."""
    pairs = [(t, o) for t, o in _pairs(target, online) if o.requires_grad]
    return [t for t, _ in pairs], [o for _, o in pairs]


@torch.no_grad()
def soft_update(target: Params, online: Params, tau: float) -> None:
    """Polyak update ``theta_target <- tau * theta + (1 - tau) * theta_target`` (paper, 0.005)."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"soft_update: tau must lie in [0, 1], got {tau}")
    for t, o in _pairs(target, online):
        t.lerp_(o, tau)


@torch.no_grad()
def hard_update(target: Params, online: Params) -> None:
    """``theta_target <- theta``, in place (DQN's periodic target replacement)."""
    for t, o in _pairs(target, online):
        t.copy_(o)
