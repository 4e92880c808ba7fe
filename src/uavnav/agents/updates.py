"""Target-network synchronisation (docs/agents.md, "Targets, losses and target sync"): hard copy
every C steps, or Polyak averaging.

Both act on ``parameters()`` only. Buffers stay each network's own: for the noisy networks
they are the noise samples and the noise scale, which the training loop resamples and sets on
the online and the target network alike (docs/agents.md, "Exploration": the target's noise is
resampled whenever the online network's is), rather than copying the online network's draw.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

Params = nn.Module | Sequence[torch.Tensor]


def _params(net: Params) -> list[torch.Tensor]:
    tensors = net.parameters() if isinstance(net, nn.Module) else net
    return [p.data for p in tensors]


def _paired_parameters(
    target: Params, online: Params
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Both networks' parameters; a module or a list of its parameters (a training loop keeps
    the list, so the hot path does not walk the module tree on every update)."""
    target_params = _params(target)
    online_params = _params(online)
    if len(target_params) != len(online_params) or any(
        t.shape != o.shape for t, o in zip(target_params, online_params, strict=False)
    ):
        raise ValueError("target and online networks must have the same parameter shapes")
    return target_params, online_params


def trained_pairs(target: Params, online: Params) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """The parameters a soft update has to move: ``(target's, online's)`` for every online
    parameter that is trained. A frozen one (a fixed sigma, ``learn_sigma = false``) holds the
    same value in both networks for the whole run, so lerping it changes nothing, bit for bit,
    and costs as much as lerping its mean."""
    targets = list(target.parameters()) if isinstance(target, nn.Module) else list(target)
    onlines = list(online.parameters()) if isinstance(online, nn.Module) else list(online)
    pairs = [(t, o) for t, o in zip(targets, onlines, strict=True) if o.requires_grad]
    return [t for t, _ in pairs], [o for _, o in pairs]


@torch.no_grad()
def soft_update(target: Params, online: Params, tau: float) -> None:
    """Polyak update ``theta_target <- tau * theta + (1 - tau) * theta_target``, in place
    (paper's soft update, ``tau = 0.005``)."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"soft_update: tau must lie in [0, 1], got {tau}")
    for t, o in zip(*_paired_parameters(target, online), strict=True):
        t.lerp_(o, tau)


@torch.no_grad()
def hard_update(target: Params, online: Params) -> None:
    """``theta_target <- theta``, in place (DQN's periodic target replacement)."""
    for t, o in zip(*_paired_parameters(target, online), strict=True):
        t.copy_(o)
