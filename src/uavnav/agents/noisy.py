"""Factorised-Gaussian NoisyLinear layer (Fortunato et al. 2018; paper Eq. for ``y``;
docs/agents.md, "Networks").

``y = (mu_w + alpha * sigma_w * eps_w) x + (mu_b + alpha * sigma_b * eps_b)`` with
``eps_w = f(eps_out) f(eps_in)^T``, ``eps_b = f(eps_out)`` and ``f(x) = sign(x) sqrt(|x|)``.

The drawn noise lives in registered buffers, so ``state_dict`` (and therefore a checkpoint)
carries it, and new noise is drawn only through :func:`draw_noise`, from a
``torch.Generator`` the caller owns: noise is reproducible and checkpointable.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def signed_sqrt(x: torch.Tensor) -> torch.Tensor:
    """The factorised-noise transform ``f(x) = sign(x) * sqrt(|x|)`` (paper, Fortunato et al. 3)."""
    return x.sign() * x.abs().sqrt()


def draw_noise(
    in_features: int,
    out_features: int,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One layer's raw draws ``(eps_in, eps_out)`` ~ N(0, 1), in that order, from ``generator``
    (on its device, so a CPU generator drives a GPU layer reproducibly). The one definition of
    a noise draw: every noisy layer, single or stacked, draws through it."""
    eps_in = torch.randn(in_features, generator=generator, device=device)
    eps_out = torch.randn(out_features, generator=generator, device=device)
    return eps_in, eps_out


def factorised_noise(
    eps_in: torch.Tensor, eps_out: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(eps_w, eps_b) = (f(eps_out) f(eps_in)^T, f(eps_out))`` over any leading axes."""
    f_in, f_out = signed_sqrt(eps_in), signed_sqrt(eps_out)
    return f_out.unsqueeze(-1) * f_in.unsqueeze(-2), f_out


class NoisyLinear(nn.Module):
    """A linear layer with learnable, factorised Gaussian weight noise scaled by ``alpha``.

    In train mode (``module.train()``) the forward pass uses the noisy weights; in eval mode
    (``module.eval()``) it uses the mean weights ``mu_w``, ``mu_b`` (docs/agents.md, "Networks":
    evaluation uses the mean weights).

    Args:
        in_features: size ``p`` of each input sample.
        out_features: size of each output sample.
        sigma0: initial noise level; ``sigma_w = sigma_b = sigma0 / sqrt(p)`` at init.

    Buffers:
        eps_in, eps_out: the standard-normal draws of the last :meth:`reset_noise`.
        weight_epsilon, bias_epsilon: ``f(eps_out) f(eps_in)^T`` and ``f(eps_out)``.
        noise_scale: the scalar ``alpha`` (docs/agents.md, "Exploration"); 1.0 by default.
    """

    weight_mu: nn.Parameter
    weight_sigma: nn.Parameter
    bias_mu: nn.Parameter
    bias_sigma: nn.Parameter
    eps_in: torch.Tensor
    eps_out: torch.Tensor
    weight_epsilon: torch.Tensor
    bias_epsilon: torch.Tensor
    noise_scale: torch.Tensor

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        if in_features < 1 or out_features < 1:
            raise ValueError(
                f"NoisyLinear: in_features and out_features must be >= 1, "
                f"got {in_features} and {out_features}"
            )
        if sigma0 < 0:
            raise ValueError(f"NoisyLinear: sigma0 must be >= 0, got {sigma0}")
        self.in_features = in_features
        self.out_features = out_features
        self.sigma0 = sigma0
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features))
        self.weight_sigma = nn.Parameter(torch.empty(out_features, in_features))
        self.bias_mu = nn.Parameter(torch.empty(out_features))
        self.bias_sigma = nn.Parameter(torch.empty(out_features))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.register_buffer("weight_epsilon", torch.zeros(out_features, in_features))
        self.register_buffer("bias_epsilon", torch.zeros(out_features))
        self.register_buffer("noise_scale", torch.tensor(1.0))
        self._alpha = 1.0  # noise_scale as a Python float, for the one-op forward
        self.reset_parameters()
        self.reset_noise()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Factorised-noise init (Fortunato et al., "Initialisation of Noisy Networks"):
        ``mu ~ U(-1/sqrt(p), 1/sqrt(p))``, ``sigma = sigma0 / sqrt(p)``, ``p = in_features``."""
        bound = 1.0 / math.sqrt(self.in_features)
        with torch.no_grad():
            self.weight_mu.uniform_(-bound, bound, generator=generator)
            self.bias_mu.uniform_(-bound, bound, generator=generator)
            self.weight_sigma.fill_(self.sigma0 * bound)
            self.bias_sigma.fill_(self.sigma0 * bound)

    @torch.no_grad()
    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """Draw new ``eps_in``, ``eps_out`` ~ N(0, 1) (:func:`draw_noise`) and refresh the
        factorised noise."""
        device = generator.device if generator is not None else self.eps_in.device
        self.set_noise(*draw_noise(self.in_features, self.out_features, generator, device))

    @torch.no_grad()
    def set_noise(self, eps_in: torch.Tensor, eps_out: torch.Tensor) -> None:
        """Use the given raw draws: ``eps_w = f(eps_out) f(eps_in)^T``, ``eps_b = f(eps_out)``."""
        self.eps_in.copy_(eps_in)
        self.eps_out.copy_(eps_out)
        weight_epsilon, bias_epsilon = factorised_noise(self.eps_in, self.eps_out)
        self.weight_epsilon.copy_(weight_epsilon)
        self.bias_epsilon.copy_(bias_epsilon)

    @property
    def alpha(self) -> float:
        """The noise scale ``alpha`` as a Python float."""
        return float(self.noise_scale)

    @alpha.setter
    def alpha(self, value: float) -> None:
        self.set_noise_scale(value)

    def set_noise_scale(self, alpha: float) -> None:
        """Set the noise scale ``alpha`` (in place, so the buffer keeps its device)."""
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
        # mu + alpha * sigma * eps in one fused op per tensor
        weight = torch.addcmul(
            self.weight_mu, self.weight_sigma, self.weight_epsilon, value=self._alpha
        )
        bias = torch.addcmul(self.bias_mu, self.bias_sigma, self.bias_epsilon, value=self._alpha)
        return F.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, out_features={self.out_features}, "
            f"sigma0={self.sigma0}"
        )


def noisy_layers(module: nn.Module) -> list[NoisyLinear]:
    """Every :class:`NoisyLinear` inside ``module``, in ``module.modules()`` order."""
    return [m for m in module.modules() if isinstance(m, NoisyLinear)]


def freeze_sigmas(module: nn.Module) -> None:
    """Stop training the noise scales ``weight_sigma``/``bias_sigma`` of every noisy layer in
    ``module`` (any layer holding such parameters, stacked ensembles included)."""
    for name, param in module.named_parameters():
        if name.rsplit(".", 1)[-1] in ("weight_sigma", "bias_sigma"):
            param.requires_grad_(False)


def reset_noise(module: nn.Module, generator: torch.Generator | None = None) -> None:
    """Resample the noise of every NoisyLinear in ``module``, in a fixed order (a no-op if none)."""
    for layer in noisy_layers(module):
        layer.reset_noise(generator)


def set_noise_scale(module: nn.Module, alpha: float) -> None:
    """Set ``alpha`` on every NoisyLinear in ``module`` (a no-op if none)."""
    for layer in noisy_layers(module):
        layer.set_noise_scale(alpha)
