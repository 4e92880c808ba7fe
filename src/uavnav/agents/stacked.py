"""``S`` seeds of one Q-network as one module, derived from the network's own definition.

:class:`EnsembleQNetwork` takes ``S`` ordinary networks (:mod:`uavnav.agents.networks`, or any
module built the same way), deep-copies the first and swaps each of its two parameterised
layer types for a member-stacked form: ``nn.Linear`` becomes :class:`EnsembleLinear` and
:class:`~uavnav.agents.noisy.NoisyLinear` :class:`EnsembleNoisyLinear`, whose tensors carry a
leading member axis (a weight ``[S, out, in]``, its forward one ``baddbmm``). Every other
module, and so every ``forward`` (ReLUs, residual adds, heads, encoders), is the network's own
and runs on ``[S, B, ...]`` tensors as it runs on ``[B, ...]``: an edit to a network's module
reaches the stacked network too. :func:`check_stacked` runs both on a probe batch at build time
and stops with one line if a ``forward`` does not act row-wise on the last axis.

Member ``i``'s slice of the state dict is an ordinary network's state dict, and member ``i``
rounds as the network of its seed: ``baddbmm`` / ``bmm`` per member give ``F.linear``'s numbers
forward and backward, and a per-member ``alpha`` goes through :class:`_NoisyParameter`, which
rounds as NoisyLinear's ``addcmul(..., value=alpha)`` both ways.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from uavnav.agents.networks import QNetwork
from uavnav.agents.noisy import NoisyLinear, signed_sqrt


def _check_members(n_members: int) -> None:
    if n_members < 1:
        raise ValueError(f"n_members must be >= 1, got {n_members}")


# ---------------------------------------------------------------------------- the layer kit


class _BatchedLinear(torch.autograd.Function):
    """``x @ weight^T + bias`` per member, with F.linear's backward for the weight.

    Autograd's own ``baddbmm`` backward yields the weight gradient as ``(x^T @ grad)^T``;
    this computes ``grad^T @ x`` in the parameter's layout, as ``F.linear``'s backward does
    (MKL may add the two products in different orders, so this keeps a member's gradient
    equal to its single network's)."""

    @staticmethod
    def forward(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: torch.Tensor) -> None:
        ctx.save_for_backward(inputs[0], inputs[1])

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        need_x, need_w, need_b = ctx.needs_input_grad
        grad_x = grad.bmm(weight) if need_x else None
        grad_w = grad.transpose(1, 2).bmm(x) if need_w else None
        grad_b = grad.sum(1) if need_b else None
        return grad_x, grad_w, grad_b


def batched_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``[S, B, in] -> [S, B, out]``: member ``i``'s ``F.linear(x[i], weight[i], bias[i])``."""
    if torch.is_grad_enabled() and (weight.requires_grad or bias.requires_grad or x.requires_grad):
        return _BatchedLinear.apply(x, weight, bias)
    return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))


class EnsembleLinear(nn.Module):
    """``S`` independent ``nn.Linear`` layers: ``x [S, B, in] -> [S, B, out]``; member ``i``'s
    slices of ``weight`` ``[S, out, in]`` and ``bias`` ``[S, out]`` are an ``nn.Linear``'s.
    Uninitialised: :class:`EnsembleQNetwork` loads every member from its network."""

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        _check_members(n_members)
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        self.weight = nn.Parameter(torch.zeros(n_members, out_features, in_features))
        self.bias = nn.Parameter(torch.zeros(n_members, out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return batched_linear(x, self.weight, self.bias)

    def extra_repr(self) -> str:
        return (
            f"n_members={self.n_members}, in_features={self.in_features}, "
            f"out_features={self.out_features}"
        )


class _NoisyParameter(torch.autograd.Function):
    """``mu + alpha * sigma * eps`` with a per-member ``alpha``, rounded as NoisyLinear rounds.

    NoisyLinear computes ``addcmul(mu, sigma, eps, value=alpha)``, whose forward rounds
    ``(alpha * sigma) * eps`` and whose backward gives ``grad * (eps * alpha)`` for ``sigma``.
    A tensor ``alpha`` cannot be addcmul's ``value``, and no one autograd expression rounds like
    that both ways, hence this function.
    """

    @staticmethod
    def forward(
        mu: torch.Tensor, sigma: torch.Tensor, eps: torch.Tensor, alpha: torch.Tensor
    ) -> torch.Tensor:
        return torch.addcmul(mu, sigma * alpha, eps)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: torch.Tensor) -> None:
        ctx.save_for_backward(inputs[2], inputs[3])

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor):
        eps, alpha = ctx.saved_tensors
        return grad, grad * (eps * alpha), None, None


def noisy_parameter(
    mu: torch.Tensor, sigma: torch.Tensor, eps: torch.Tensor, alpha: torch.Tensor
) -> torch.Tensor:
    """``mu + alpha * sigma * eps`` with per-member ``alpha`` (shaped to broadcast)."""
    if torch.is_grad_enabled() and (mu.requires_grad or sigma.requires_grad):
        return _NoisyParameter.apply(mu, sigma, eps, alpha)
    return torch.addcmul(mu, sigma * alpha, eps)


class EnsembleNoisyLinear(nn.Module):
    """``S`` independent :class:`~uavnav.agents.noisy.NoisyLinear` layers (factorised noise).

    Parameters ``weight_mu``, ``weight_sigma`` ``[S, out, in]``, ``bias_mu``, ``bias_sigma``
    ``[S, out]``; buffers ``eps_in`` ``[S, in]``, ``eps_out`` ``[S, out]``,
    ``weight_epsilon`` ``[S, out, in]``, ``bias_epsilon`` ``[S, out]`` and ``noise_scale``
    ``[S]`` (each member's ``alpha``). Member ``i``'s slices are a NoisyLinear's state dict.
    Train mode uses the noisy weights, eval mode the mean weights, as NoisyLinear.
    """

    def __init__(
        self, n_members: int, in_features: int, out_features: int, sigma0: float = 0.5
    ) -> None:
        super().__init__()
        _check_members(n_members)
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        self.sigma0 = sigma0
        s = n_members
        self.weight_mu = nn.Parameter(torch.zeros(s, out_features, in_features))
        self.weight_sigma = nn.Parameter(torch.zeros(s, out_features, in_features))
        self.bias_mu = nn.Parameter(torch.zeros(s, out_features))
        self.bias_sigma = nn.Parameter(torch.zeros(s, out_features))
        self.register_buffer("eps_in", torch.zeros(s, in_features))
        self.register_buffer("eps_out", torch.zeros(s, out_features))
        self.register_buffer("weight_epsilon", torch.zeros(s, out_features, in_features))
        self.register_buffer("bias_epsilon", torch.zeros(s, out_features))
        self.register_buffer("noise_scale", torch.ones(s))
        self.shared_alpha: float | None = 1.0  # alpha when every member has the same one

    def set_noise_scale(self, alpha: torch.Tensor, shared: float | None) -> None:
        """Each member's ``alpha`` (``[S]`` float32, checked by the caller) and ``shared``, the
        one value they all have (None if they differ)."""
        self.noise_scale.copy_(alpha)
        self.shared_alpha = shared

    def sync_noise_scale(self) -> None:
        """Re-read ``noise_scale`` (after it was replaced or loaded)."""
        self.shared_alpha = _shared_scale(self.noise_scale.tolist())

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self.sync_noise_scale()

    def noisy_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The training-mode ``(weight, bias)``: ``mu + alpha * sigma * eps`` per member."""
        if self.shared_alpha is not None:  # NoisyLinear's own op (the common case)
            a = self.shared_alpha
            weight = torch.addcmul(self.weight_mu, self.weight_sigma, self.weight_epsilon, value=a)
            bias = torch.addcmul(self.bias_mu, self.bias_sigma, self.bias_epsilon, value=a)
            return weight, bias
        alpha = self.noise_scale.view(-1, 1, 1)
        weight = noisy_parameter(self.weight_mu, self.weight_sigma, self.weight_epsilon, alpha)
        bias = noisy_parameter(self.bias_mu, self.bias_sigma, self.bias_epsilon, alpha[:, 0])
        return weight, bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return batched_linear(x, self.weight_mu, self.bias_mu)
        return batched_linear(x, *self.noisy_weights())

    def extra_repr(self) -> str:
        return (
            f"n_members={self.n_members}, in_features={self.in_features}, "
            f"out_features={self.out_features}, sigma0={self.sigma0}"
        )


STACKED_LAYERS = (EnsembleLinear, EnsembleNoisyLinear)


def _shared_scale(values: list[float]) -> float | None:
    """``values[0]`` when every member has that scale, else None."""
    return values[0] if all(a == values[0] for a in values) else None


class NoiseRows:
    """Each member's rows of a list of noisy layers' ``eps_in`` / ``eps_out`` buffers, in the
    draw order, kept until the buffers are replaced (``select_members``): indexing ``[S, n]``
    buffers for every draw costs more than the draw."""

    def __init__(self) -> None:
        self._raw: list[torch.Tensor] = []
        self._rows: list[list[torch.Tensor]] = []

    def __call__(self, raw: list[torch.Tensor]) -> list[list[torch.Tensor]]:
        """``rows[i][k]`` is ``raw[k][i]``."""
        if len(raw) != len(self._raw) or any(
            a is not b for a, b in zip(raw, self._raw, strict=True)
        ):
            self._raw = list(raw)
            self._rows = [list(rows) for rows in zip(*(t.unbind(0) for t in raw), strict=True)]
        return self._rows


@torch.no_grad()
def redraw_members(
    layers: Sequence[EnsembleNoisyLinear],
    generators: Sequence[torch.Generator | None],
    rows: NoiseRows | None = None,
) -> None:
    """Member ``i``'s ``NoisyLinear.reset_noise(generators[i])`` on each of ``layers`` in order,
    bit for bit (``noisy.redraw_noise`` stacked): the draws go straight into each member's rows
    and ``f`` runs once over all of the layers' draws."""
    layers = list(layers)
    if not layers:
        return
    raw = [t for m in layers for t in (m.eps_in, m.eps_out)]
    for generator, member_rows in zip(generators, (rows or NoiseRows())(raw), strict=True):
        for row in member_rows:  # randn(n, out=row) is row.normal_(): the same stream
            row.normal_(generator=generator)
    f = signed_sqrt(torch.cat(raw, dim=1)).split([t.shape[1] for t in raw], dim=1)
    for k, m in enumerate(layers):
        f_in, f_out = f[2 * k], f[2 * k + 1]
        torch.mul(f_out.unsqueeze(2), f_in.unsqueeze(1), out=m.weight_epsilon)
        m.bias_epsilon.copy_(f_out)


# ---------------------------------------------------------------------------- the network


def _check_stackable(module: nn.Module) -> None:
    """Only the layers :func:`_stack_layers` swaps may hold parameters or saved buffers."""
    if any("." not in key for key in module.state_dict(keep_vars=True)):
        raise ValueError(
            f"stacking {type(module).__name__}: a stacked network holds parameters and saved "
            "buffers only in nn.Linear (with bias) and NoisyLinear layers"
        )


def _stack_layers(module: nn.Module, n_members: int) -> None:
    """Swap, in place, every ``nn.Linear`` / ``NoisyLinear`` under ``module`` for its stacked
    form; any other module holding its own parameters or saved buffers cannot be stacked."""
    for name, child in module.named_children():
        if type(child) is nn.Linear and child.bias is not None:
            stacked = EnsembleLinear(n_members, child.in_features, child.out_features)
        elif type(child) is NoisyLinear:
            stacked = EnsembleNoisyLinear(
                n_members, child.in_features, child.out_features, child.sigma0
            )
        else:
            _check_stackable(child)
            _stack_layers(child, n_members)
            continue
        stacked.train(child.training)
        setattr(module, name, stacked)


class EnsembleQNetwork(nn.Module):
    """``S`` networks of one architecture as one module: ``[S, B, obs_dim] -> [S, B, A]``.

    Built from the networks themselves (member ``i`` starts as a copy of ``networks[i]``), so
    the architecture is whatever their module defines. :attr:`module` is that module with its
    layers stacked; :meth:`member_state_dict` and :meth:`load_member` read and write member
    ``i`` as an ordinary network's state dict.
    """

    def __init__(self, networks: Sequence[QNetwork]) -> None:
        super().__init__()
        _check_members(len(networks))
        self.n_members = len(networks)
        # a single network for member(), kept out of the module tree (no parameters of ours)
        self.__dict__["_template"] = copy.deepcopy(networks[0]).cpu()
        self.module = copy.deepcopy(networks[0])
        _check_stackable(self.module)
        _stack_layers(self.module, self.n_members)
        own = self.module.state_dict(keep_vars=True)
        for key, value in self._template.state_dict(keep_vars=True).items():
            if isinstance(value, nn.Parameter):
                own[key].requires_grad_(value.requires_grad)  # frozen sigmas stay frozen
        for i, net in enumerate(networks):
            self.load_member(i, net)
        self.train(networks[0].training)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The features the layers read (``[S, B, F]``): the network's own ``encode``."""
        return self.module.encode(obs)

    @property
    def encodes(self) -> bool:
        """Whether :meth:`encode` is more than the identity (the network has an encoder)."""
        return type(self.module).encode is not QNetwork.encode

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return self.module.from_features(features)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.module(obs)

    @property
    def noisy_layers(self) -> list[EnsembleNoisyLinear]:
        """The noisy layers in module order (the order a single network draws noise in)."""
        cached = self.__dict__.get("_noisy_layers")
        if cached is None:
            cached = [m for m in self.modules() if isinstance(m, EnsembleNoisyLinear)]
            self.__dict__["_noisy_layers"] = cached
        return cached

    def reset_noise(self, generators: Sequence[torch.Generator | None]) -> None:
        """Resample every member's noise, member ``i`` from ``generators[i]``."""
        if len(generators) != self.n_members:
            raise ValueError(
                f"reset_noise: need {self.n_members} generators, got {len(generators)}"
            )
        redraw_members(self.noisy_layers, generators)

    def set_noise_scale(self, alpha: torch.Tensor | Sequence[float]) -> None:
        """Member ``i``'s noise scale ``alpha[i]`` on every noisy layer."""
        alpha = torch.as_tensor(alpha, dtype=torch.float32)
        if alpha.shape != (self.n_members,):
            raise ValueError(
                f"set_noise_scale: expected {self.n_members} alphas, got {tuple(alpha.shape)}"
            )
        values = alpha.tolist()  # checked in Python: after_step calls this every step
        if any(a < 0 for a in values):
            raise ValueError(f"set_noise_scale: noise scale alpha must be >= 0, got {values}")
        shared = _shared_scale(values)
        for layer in self.noisy_layers:
            layer.set_noise_scale(alpha, shared)

    # ------------------------------------------------------------ members
    def member_state_dict(self, i: int) -> dict[str, torch.Tensor]:
        """Member ``i``'s slice of the state dict: its network's state dict."""
        if not -self.n_members <= i < self.n_members:
            raise IndexError(f"member {i} out of range for {self.n_members} members")
        return {key: value[i].clone() for key, value in self.module.state_dict().items()}

    def member(self, i: int) -> QNetwork:
        """Member ``i`` as an ordinary network (a copy), in this ensemble's train/eval mode."""
        net = copy.deepcopy(self._template)
        net.load_state_dict(self.member_state_dict(i))
        net.train(self.training)
        return net

    @torch.no_grad()
    def load_member(self, i: int, net: nn.Module | dict[str, torch.Tensor]) -> None:
        """Copy an ordinary network (or its state dict) into member ``i``'s slice."""
        state = net.state_dict() if isinstance(net, nn.Module) else net
        own = self.module.state_dict(keep_vars=True)
        if set(state) != set(own):
            missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
            raise ValueError(
                f"load_member: state dict keys differ (missing {missing}, unexpected {extra})"
            )
        for key, value in state.items():
            if own[key].shape[1:] != value.shape:
                raise ValueError(
                    f"load_member: {key} has shape {tuple(value.shape)}, "
                    f"expected {tuple(own[key].shape[1:])}"
                )
        for key, value in state.items():
            own[key][i].copy_(value)
        for layer in self.noisy_layers:
            layer.sync_noise_scale()

    @torch.no_grad()
    def select_members(self, index: Sequence[int]) -> None:
        """Keep only the members ``index`` (in that order), in place; parameters stay the same
        objects (so an optimiser keeps them) with new data."""
        idx = torch.as_tensor(list(index), dtype=torch.long)
        if len(idx) == 0:
            raise ValueError("select_members: keep at least one member")
        for module in self.modules():
            if not isinstance(module, STACKED_LAYERS):
                continue
            for param in module.parameters(recurse=False):
                param.data = param.data[idx].clone()
                param.grad = None
            for name, buf in list(module.named_buffers(recurse=False)):
                setattr(module, name, buf[idx].clone())
            module.n_members = len(idx)
            if isinstance(module, EnsembleNoisyLinear):
                module.sync_noise_scale()
        self.n_members = len(idx)


def first_layer(net: nn.Module) -> nn.Module:
    """The first parameterised layer in module order (its ``in_features`` is the features')."""
    return next(
        m for m in net.modules() if isinstance(m, (*STACKED_LAYERS, nn.Linear, NoisyLinear))
    )


def probe_features(shape: Sequence[int]) -> torch.Tensor:
    """A fixed input for the build-time checks: varied values in [-1, 1], no random draws."""
    n = 1
    for d in shape:
        n *= d
    return torch.sin(torch.arange(n, dtype=torch.float32) * 0.7853).reshape(*shape)


@torch.no_grad()
def check_stacked(stacked: EnsembleQNetwork, networks: Sequence[QNetwork]) -> None:
    """Stop with one line unless the stacked network's Q-values on a probe batch equal each
    member network's own (a ``forward`` that mixes rows or reads a fixed axis breaks this)."""
    in_dim = first_layer(stacked).in_features
    probe = probe_features((stacked.n_members, 4, in_dim))
    got = stacked.from_features(probe)
    for i, net in enumerate(networks):
        want = net.from_features(probe[i])
        if got.shape[1:] != want.shape or not torch.allclose(got[i], want, rtol=1e-5, atol=1e-6):
            raise ValueError(
                f"agent: the stacked form of {type(getattr(net, 'body', net)).__name__} disagrees "
                "with the module "
                "(its forward must act on the last axis of [S, B, F] as on [B, F])"
            )
