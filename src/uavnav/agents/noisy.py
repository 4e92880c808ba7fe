"""Factorised-Gaussian NoisyLinear layer (Fortunato et al. 2018; docs/agents.md, "Networks").

``y = (mu_w + alpha * sigma_w * eps_w) x + (mu_b + alpha * sigma_b * eps_b)`` with
``eps_w = f(eps_out) f(eps_in)^T``, ``eps_b = f(eps_out)``, ``f(x) = sign(x) sqrt(|x|)``. The
draws live in buffers (a checkpoint carries them) and come from a ``torch.Generator`` the caller
owns. Imports torch only.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def signed_sqrt(x: torch.Tensor) -> torch.Tensor:
    """The factorised-noise transform ``f(x) = sign(x) * sqrt(|x|)``."""
    return x.sign() * x.abs().sqrt()


def draw_noise(in_features: int, out_features: int, generator=None, device=None):
    """One layer's draws ``(eps_in, eps_out)`` ~ N(0, 1), in that order (single and stacked)."""
    eps_in = torch.randn(in_features, generator=generator, device=device)
    return eps_in, torch.randn(out_features, generator=generator, device=device)


def factorised_noise(eps_in: torch.Tensor, eps_out: torch.Tensor):
    """``(eps_w, eps_b) = (f(eps_out) f(eps_in)^T, f(eps_out))`` over any leading axes."""
    f_in, f_out = signed_sqrt(eps_in), signed_sqrt(eps_out)
    return f_out.unsqueeze(-1) * f_in.unsqueeze(-2), f_out


class NoisyLinear(nn.Module):
    """A linear layer with learnable factorised Gaussian weight noise scaled by ``alpha``
    (buffer ``noise_scale``); eval mode uses the mean weights. At init ``mu ~ U(-1/sqrt(p),
    1/sqrt(p))`` and ``sigma = sigma0 / sqrt(p)``, ``p = in_features``."""

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        if in_features < 1 or out_features < 1:
            raise ValueError(
                f"NoisyLinear: in_features and out_features must be >= 1, "
                f"got {in_features} and {out_features}"
            )
        if sigma0 < 0:
            raise ValueError(f"NoisyLinear: sigma0 must be >= 0, got {sigma0}")
        self.in_features, self.out_features, self.sigma0 = in_features, out_features, sigma0
        bound = 1.0 / math.sqrt(in_features)
        weight = (out_features, in_features)
        self.weight_mu = nn.Parameter(torch.empty(weight).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full(weight, sigma0 * bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.register_buffer("weight_epsilon", torch.zeros(weight))
        self.register_buffer("bias_epsilon", torch.zeros(out_features))
        self.register_buffer("noise_scale", torch.tensor(1.0))
        self._alpha = 1.0  # noise_scale as a Python float, for the one-op forward
        self.reset_noise()

    @torch.no_grad()
    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """Draw new ``eps_in``, ``eps_out`` from ``generator`` (on its device)."""
        device = generator.device if generator is not None else self.eps_in.device
        self.set_noise(*draw_noise(self.in_features, self.out_features, generator, device))

    @torch.no_grad()
    def set_noise(self, eps_in: torch.Tensor, eps_out: torch.Tensor) -> None:
        """Use the given raw draws."""
        self.eps_in.copy_(eps_in)
        self.eps_out.copy_(eps_out)
        weight_epsilon, bias_epsilon = factorised_noise(self.eps_in, self.eps_out)
        self.weight_epsilon.copy_(weight_epsilon)
        self.bias_epsilon.copy_(bias_epsilon)

    @property
    def alpha(self) -> float:
        return float(self.noise_scale)

    def set_noise_scale(self, alpha: float) -> None:
        if alpha < 0:
            raise ValueError(f"NoisyLinear: noise scale alpha must be >= 0, got {alpha}")
        self.noise_scale.fill_(alpha)
        self._alpha = float(alpha)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._alpha = float(self.noise_scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        a = self._alpha
        weight = torch.addcmul(self.weight_mu, self.weight_sigma, self.weight_epsilon, value=a)
        bias = torch.addcmul(self.bias_mu, self.bias_sigma, self.bias_epsilon, value=a)
        return F.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return f"{self.in_features} -> {self.out_features}, sigma0={self.sigma0}"


def noisy_layers(module: nn.Module) -> list[NoisyLinear]:
    """Every :class:`NoisyLinear` inside ``module``, in ``module.modules()`` order."""
    return [m for m in module.modules() if isinstance(m, NoisyLinear)]
