"""Member-stacked agents: ``S`` independent seeds of one agent config trained as one batch.

Every parameter, buffer and optimiser state carries a leading member dimension ``S``
(a linear layer's weight is ``[S, out, in]``, its forward one ``torch.baddbmm``), so the
per-op overhead that dominates the tiny SPEC 3 networks is paid once for all ``S`` seeds.
Nothing mixes members: each op is a per-member matmul, an elementwise op or a reduction over
one member's rows, so member ``i`` follows exactly its own algorithm.

The parts mirror their single-seed counterparts and are checked against them in
``tests/test_train_batched.py``:

- :class:`EnsembleLinear`, :class:`EnsembleNoisyLinear` and the three ``Ensemble*QNetwork``
  classes have the module names of :mod:`uavnav.agents.networks`, so a member's slice of the
  state dict is an ordinary network's state dict (:meth:`EnsembleQNetwork.member`,
  :meth:`EnsembleQNetwork.load_member`);
- :func:`clip_grad_norm_per_member_` clips each member's gradient norm separately;
- :class:`EnsembleAdam` is ``torch.optim.Adam(fused=True)`` per member;
- :class:`EnsembleReplayBuffer` holds one ring buffer per member;
- :class:`EnsembleAgent` is :class:`uavnav.agents.variants.Agent` for ``S`` seeds, and
  :meth:`EnsembleAgent.member_agent` hands back member ``i`` as such an ``Agent``.

With ``torch.set_num_threads(1)`` (``train.torch_threads``, the default) on CPU, member ``i``
is bit for bit the single-seed agent of its seed (measured, and tested end to end). Where the
computation is arranged differently from ``Agent``'s, it was chosen to round identically:

- ``baddbmm`` / ``bmm`` per member give ``F.linear``'s numbers, forward and backward;
- a noisy weight with per-member ``alpha`` goes through :class:`_NoisyParameter`, which rounds
  as ``addcmul(..., value=alpha)`` does both ways (when all members share ``alpha``, the
  layer calls that very op);
- the loss is a per-member batch mean, and ``sum`` over members seeds each gradient with 1;
- gradient norms are per-member rows reduced as ``clip_grad_norm_`` reduces them;
- Adam runs the same fused kernel, slice by slice for parameters whose member slices do not
  fill whole SIMD blocks (the fused kernel's scalar tail rounds differently);
- Double DQN's online pass over ``next_obs`` runs separately without autograd instead of
  inside one concatenated pass (same numbers, less backward work).

With more threads, kernels split work at different points and the last bits can differ.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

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
from uavnav.agents.noisy import freeze_sigmas, signed_sqrt
from uavnav.agents.optim import group_update, init_adam_state, set_grads_to_none, share_steps
from uavnav.agents.schedules import (
    adaptive_alpha,
    constant_scheduler,
    linear_epsilon,
    noise_reset_due,
    warmup_cosine_scheduler,
)
from uavnav.agents.targets import (
    q_value_at,
)
from uavnav.agents.updates import hard_update, soft_update, trained_pairs
from uavnav.agents.variants import Agent, make_network
from uavnav.config import AgentConfig

# ---------------------------------------------------------------------------- layers


def _check_members(n_members: int) -> None:
    if n_members < 1:
        raise ValueError(f"n_members must be >= 1, got {n_members}")


class _BatchedLinear(torch.autograd.Function):
    """``x @ weight^T + bias`` per member, with F.linear's backward for the weight.

    Autograd's own ``baddbmm`` backward yields the weight gradient as ``x^T @ grad``
    transposed, which then costs a transposing copy into the ``[S, out, in]`` parameter. Like
    ``F.linear``'s backward, this computes ``grad^T @ x`` directly in the parameter's layout:
    about 5% faster per layer for large weights, slower for small ones (Python overhead), so
    :func:`batched_linear` uses it from :data:`BATCHED_LINEAR_MIN_NUMEL` weights on. Both
    give the same numbers, bit for bit (tested).
    """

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


#: stacked weights from this size on take :class:`_BatchedLinear`'s backward (measured:
#: about S = 8 members of a 128 x 128 layer)
BATCHED_LINEAR_MIN_NUMEL = 1 << 17


def batched_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``[S, B, in] -> [S, B, out]``: member ``i``'s ``F.linear(x[i], weight[i], bias[i])``."""
    if (
        weight.numel() >= BATCHED_LINEAR_MIN_NUMEL
        and torch.is_grad_enabled()
        and (weight.requires_grad or bias.requires_grad or x.requires_grad)
    ):
        return _BatchedLinear.apply(x, weight, bias)
    return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))


class EnsembleLinear(nn.Module):
    """``S`` independent ``nn.Linear`` layers: ``x [S, B, in] -> [S, B, out]``.

    ``weight`` is ``[S, out, in]`` and ``bias`` ``[S, out]``; member ``i``'s slices are an
    ``nn.Linear``'s ``weight`` and ``bias``.
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        _check_members(n_members)
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        self.weight = nn.Parameter(torch.empty(n_members, out_features, in_features))
        self.bias = nn.Parameter(torch.empty(n_members, out_features))
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """``nn.Linear``'s default init per member: weight and bias ~ U(-1/sqrt(in), 1/sqrt(in))."""
        bound = 1.0 / math.sqrt(self.in_features)
        with torch.no_grad():
            self.weight.uniform_(-bound, bound, generator=generator)
            self.bias.uniform_(-bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return batched_linear(x, self.weight, self.bias)

    def extra_repr(self) -> str:
        return (
            f"n_members={self.n_members}, in_features={self.in_features}, "
            f"out_features={self.out_features}"
        )


class _NoisyParameter(torch.autograd.Function):
    """``mu + alpha * sigma * eps`` with a per-member ``alpha``, rounded as NoisyLinear rounds.

    :class:`~uavnav.agents.noisy.NoisyLinear` computes ``addcmul(mu, sigma, eps, value=alpha)``,
    whose forward rounds ``(alpha * sigma) * eps`` and whose backward gives
    ``grad * (eps * alpha)`` for ``sigma``. A tensor ``alpha`` cannot be addcmul's ``value``,
    and no one autograd expression rounds like that both ways, hence this function.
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


def _noisy_parameter(
    mu: torch.Tensor, sigma: torch.Tensor, eps: torch.Tensor, alpha: torch.Tensor
) -> torch.Tensor:
    if torch.is_grad_enabled() and (mu.requires_grad or sigma.requires_grad):
        return _NoisyParameter.apply(mu, sigma, eps, alpha)
    return torch.addcmul(mu, sigma * alpha, eps)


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
    """Member ``i``'s ``draw_noise(i, generators[i])`` on each of ``layers`` in order, then
    every layer's ``refresh_noise``, bit for bit, in fewer ops (``noisy.redraw_noise``
    stacked): the draws go straight into each member's rows and ``f`` runs once over all of
    the layers' draws."""
    layers = list(layers)
    if not layers:
        return
    raw = [m._buffers[name] for m in layers for name in ("eps_in", "eps_out")]
    for generator, member_rows in zip(generators, (rows or NoiseRows())(raw), strict=True):
        for row in member_rows:  # randn(n, out=row) is row.normal_(): the same stream
            row.normal_(generator=generator)
    f = signed_sqrt(torch.cat(raw, dim=1)).split([t.shape[1] for t in raw], dim=1)
    for k, m in enumerate(layers):
        f_in, f_out = f[2 * k], f[2 * k + 1]
        torch.mul(f_out.unsqueeze(2), f_in.unsqueeze(1), out=m.weight_epsilon)
        m.bias_epsilon.copy_(f_out)


def _check_noise_scale(alpha: torch.Tensor) -> list[float]:
    """``alpha``'s values, checked to be >= 0 (in Python: ``after_step`` sets them every step,
    and a few small tensor ops per check cost more than the whole list)."""
    values = alpha.tolist()
    if any(a < 0 for a in values):
        raise ValueError(f"EnsembleNoisyLinear: noise scale alpha must be >= 0, got {alpha}")
    return values


def _shared_scale(values: list[float]) -> float | None:
    """``values[0]`` when every member has that scale, else None."""
    return values[0] if all(a == values[0] for a in values) else None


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
        if sigma0 < 0:
            raise ValueError(f"EnsembleNoisyLinear: sigma0 must be >= 0, got {sigma0}")
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        self.sigma0 = sigma0
        s = n_members
        self.weight_mu = nn.Parameter(torch.empty(s, out_features, in_features))
        self.weight_sigma = nn.Parameter(torch.empty(s, out_features, in_features))
        self.bias_mu = nn.Parameter(torch.empty(s, out_features))
        self.bias_sigma = nn.Parameter(torch.empty(s, out_features))
        self.register_buffer("eps_in", torch.zeros(s, in_features))
        self.register_buffer("eps_out", torch.zeros(s, out_features))
        self.register_buffer("weight_epsilon", torch.zeros(s, out_features, in_features))
        self.register_buffer("bias_epsilon", torch.zeros(s, out_features))
        self.register_buffer("noise_scale", torch.ones(s))
        self._shared_alpha: float | None = 1.0  # alpha when every member has the same one
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """NoisyLinear's init per member: ``mu ~ U(-1/sqrt(p), 1/sqrt(p))``,
        ``sigma = sigma0 / sqrt(p)``."""
        bound = 1.0 / math.sqrt(self.in_features)
        with torch.no_grad():
            self.weight_mu.uniform_(-bound, bound, generator=generator)
            self.bias_mu.uniform_(-bound, bound, generator=generator)
            self.weight_sigma.fill_(self.sigma0 * bound)
            self.bias_sigma.fill_(self.sigma0 * bound)

    @torch.no_grad()
    def draw_noise(self, member: int, generator: torch.Generator | None = None) -> None:
        """Member ``member``'s raw draws ``eps_in``, ``eps_out`` ~ N(0, 1), in NoisyLinear's order.

        Call :meth:`refresh_noise` afterwards (once, after drawing for every member).
        """
        torch.randn(self.in_features, generator=generator, out=self.eps_in[member])
        torch.randn(self.out_features, generator=generator, out=self.eps_out[member])

    @torch.no_grad()
    def refresh_noise(self) -> None:
        """``eps_w = f(eps_out) f(eps_in)^T``, ``eps_b = f(eps_out)`` for every member at once."""
        f_in, f_out = signed_sqrt(self.eps_in), signed_sqrt(self.eps_out)
        torch.mul(f_out.unsqueeze(2), f_in.unsqueeze(1), out=self.weight_epsilon)
        self.bias_epsilon.copy_(f_out)

    def set_noise_scale(self, alpha: torch.Tensor) -> None:
        """Each member's noise scale ``alpha`` (``[S]``, in place)."""
        _check_noise_scale(alpha)
        self.noise_scale.copy_(alpha)
        self.sync_noise_scale()

    def _assign_noise_scale(self, alpha: torch.Tensor, shared: float | None) -> None:
        """For a caller that sets many layers: ``alpha`` (float32, checked) and ``shared``, its
        :func:`_shared_scale`, computed once."""
        self.noise_scale.copy_(alpha)
        self._shared_alpha = shared

    def sync_noise_scale(self) -> None:
        """Re-read ``noise_scale`` (after it was replaced or loaded)."""
        self._shared_alpha = _shared_scale(self.noise_scale.tolist())

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self.sync_noise_scale()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return batched_linear(x, self.weight_mu, self.bias_mu)
        if self._shared_alpha is not None:  # NoisyLinear's own op (the common case)
            weight = torch.addcmul(
                self.weight_mu, self.weight_sigma, self.weight_epsilon, value=self._shared_alpha
            )
            bias = torch.addcmul(
                self.bias_mu, self.bias_sigma, self.bias_epsilon, value=self._shared_alpha
            )
        else:
            alpha = self.noise_scale.view(-1, 1, 1)
            weight = _noisy_parameter(self.weight_mu, self.weight_sigma, self.weight_epsilon, alpha)
            bias = _noisy_parameter(self.bias_mu, self.bias_sigma, self.bias_epsilon, alpha[:, 0])
        return batched_linear(x, weight, bias)

    def extra_repr(self) -> str:
        return (
            f"n_members={self.n_members}, in_features={self.in_features}, "
            f"out_features={self.out_features}, sigma0={self.sigma0}"
        )


# ---------------------------------------------------------------------------- networks


class EnsembleQNetwork(nn.Module):
    """Base of the member-stacked Q-networks: ``[S, B, obs_dim] -> [S, B, n_actions]``.

    Subclasses set ``single_class`` (the :mod:`uavnav.agents.networks` class they stack) and
    ``single_kwargs`` (its constructor arguments), and use the same module names, so that
    member ``i``'s slice of the state dict is a ``single_class`` state dict.
    """

    single_class: type[QNetwork]
    single_kwargs: dict[str, Any]

    def __init__(self, n_members: int) -> None:
        super().__init__()
        _check_members(n_members)
        self.n_members = n_members

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The features the body reads (``[S, B, F]``); the identity without an encoder."""
        return obs

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        """``Q`` from :meth:`encode`'s features: ``net.from_features(net.encode(obs))`` is
        ``net(obs)``."""
        return self(features)

    @property
    def noisy_layers(self) -> list[EnsembleNoisyLinear]:
        """The noisy layers in module order (the order a single network draws noise in)."""
        cached = self.__dict__.get("_noisy_layers")
        if cached is None:
            cached = [m for m in self.modules() if isinstance(m, EnsembleNoisyLinear)]
            self.__dict__["_noisy_layers"] = cached
        return cached

    # ------------------------------------------------------------ noise
    def draw_noise(self, member: int, generator: torch.Generator | None = None) -> None:
        """Member ``member``'s draws for every noisy layer, in ``QNetwork.reset_noise``'s order."""
        for layer in self.noisy_layers:
            layer.draw_noise(member, generator)

    def refresh_noise(self) -> None:
        for layer in self.noisy_layers:
            layer.refresh_noise()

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
        # once for all layers, on the float32 values (after_step calls this every step)
        shared = _shared_scale(_check_noise_scale(alpha))
        for layer in self.noisy_layers:
            layer._assign_noise_scale(alpha, shared)

    # ------------------------------------------------------------ members
    def single(self) -> QNetwork:
        """A fresh single network of this architecture (its init draws from the global RNG)."""
        return self.single_class(**self.single_kwargs)

    def member_state_dict(self, i: int) -> dict[str, torch.Tensor]:
        """Member ``i``'s slice of the state dict: a ``single_class`` state dict."""
        if not -self.n_members <= i < self.n_members:
            raise IndexError(f"member {i} out of range for {self.n_members} members")
        return {key: value[i].clone() for key, value in self.state_dict().items()}

    def member(self, i: int) -> QNetwork:
        """Member ``i`` as an ordinary network (a copy), in this ensemble's train/eval mode."""
        net = self.single()
        net.load_state_dict(self.member_state_dict(i))
        net.train(self.training)
        return net

    @torch.no_grad()
    def load_member(self, i: int, net: QNetwork | dict[str, torch.Tensor]) -> None:
        """Copy an ordinary network (or its state dict) into member ``i``'s slice."""
        state = net.state_dict() if isinstance(net, nn.Module) else net
        own = self.state_dict(keep_vars=True)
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

    @torch.no_grad()
    def select_members(self, index: Sequence[int]) -> None:
        """Keep only the members ``index`` (in that order), in place; parameters stay the same
        objects (so an optimiser keeps them) with new data."""
        idx = torch.as_tensor(list(index), dtype=torch.long)
        if len(idx) == 0:
            raise ValueError("select_members: keep at least one member")
        for module in self.modules():
            if isinstance(module, EnsembleQNetwork):
                module.n_members = len(idx)
            if not isinstance(module, (EnsembleLinear, EnsembleNoisyLinear)):
                continue  # only these hold member-stacked tensors (not, e.g., an encoder)
            for param in module.parameters(recurse=False):
                param.data = param.data[idx].clone()
                param.grad = None
            for name, buf in module.named_buffers(recurse=False):
                module._buffers[name] = buf[idx].clone()
            module.n_members = len(idx)
            if isinstance(module, EnsembleNoisyLinear):
                module.sync_noise_scale()


class EnsembleMLPQNetwork(EnsembleQNetwork):
    """``S`` x :class:`~uavnav.agents.networks.MLPQNetwork` (Standard / Double DQN)."""

    single_class = MLPQNetwork

    def __init__(
        self, n_members: int, obs_dim: int, n_actions: int, hidden_sizes: Sequence[int] = (128, 128)
    ) -> None:
        super().__init__(n_members)
        self.single_kwargs = dict(
            obs_dim=obs_dim, n_actions=n_actions, hidden_sizes=tuple(hidden_sizes)
        )
        layers: list[nn.Module] = []
        in_size = obs_dim
        for size in hidden_sizes:
            layers += [EnsembleLinear(n_members, in_size, size), nn.ReLU()]
            in_size = size
        layers.append(EnsembleLinear(n_members, in_size, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class EnsembleNoisyQNetwork(EnsembleQNetwork):
    """``S`` x :class:`~uavnav.agents.networks.NoisyQNetwork` (every layer NoisyLinear)."""

    single_class = NoisyQNetwork

    def __init__(
        self,
        n_members: int,
        obs_dim: int,
        n_actions: int,
        hidden_sizes: Sequence[int] = (128, 128),
        sigma0: float = 0.5,
    ) -> None:
        super().__init__(n_members)
        self.single_kwargs = dict(
            obs_dim=obs_dim, n_actions=n_actions, hidden_sizes=tuple(hidden_sizes), sigma0=sigma0
        )
        layers: list[nn.Module] = []
        in_size = obs_dim
        for size in hidden_sizes:
            layers += [EnsembleNoisyLinear(n_members, in_size, size, sigma0), nn.ReLU()]
            in_size = size
        layers.append(EnsembleNoisyLinear(n_members, in_size, n_actions, sigma0))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class EnsembleNoisyResidualBlock(nn.Module):
    """``h + relu(noisy(h))`` per member (``residual=False``: ``relu(noisy(h))``)."""

    def __init__(
        self, n_members: int, size: int, sigma0: float = 0.5, residual: bool = True
    ) -> None:
        super().__init__()
        self.noisy = EnsembleNoisyLinear(n_members, size, size, sigma0)
        self.residual = residual

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.noisy(h))
        return h + out if self.residual else out


class EnsembleImprovedNoisyQNetwork(EnsembleQNetwork):
    """``S`` x :class:`~uavnav.agents.networks.ImprovedNoisyQNetwork`."""

    single_class = ImprovedNoisyQNetwork

    def __init__(
        self,
        n_members: int,
        obs_dim: int,
        n_actions: int,
        hidden_size: int = 128,
        n_feature_layers: int = 2,
        n_residual_blocks: int = 2,
        sigma0: float = 0.5,
        noisy_head: bool = False,
        residual: bool = True,
    ) -> None:
        super().__init__(n_members)
        self.single_kwargs = dict(
            obs_dim=obs_dim,
            n_actions=n_actions,
            hidden_size=hidden_size,
            n_feature_layers=n_feature_layers,
            n_residual_blocks=n_residual_blocks,
            sigma0=sigma0,
            noisy_head=noisy_head,
            residual=residual,
        )
        self.single()  # validates the sizes with the single network's messages
        layers: list[nn.Module] = []
        in_size = obs_dim
        for _ in range(n_feature_layers):
            layers += [EnsembleLinear(n_members, in_size, hidden_size), nn.ReLU()]
            in_size = hidden_size
        self.features = nn.Sequential(*layers)
        self.blocks = nn.Sequential(
            *(
                EnsembleNoisyResidualBlock(n_members, hidden_size, sigma0, residual)
                for _ in range(n_residual_blocks)
            )
        )
        self.head: nn.Module = (
            EnsembleNoisyLinear(n_members, hidden_size, n_actions, sigma0)
            if noisy_head
            else EnsembleLinear(n_members, hidden_size, n_actions)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.blocks(self.features(obs)))


class EnsembleEncodedQNetwork(EnsembleQNetwork):
    """``S`` x :class:`~uavnav.agents.networks.EncodedQNetwork`: one parameter-free encoder
    (:mod:`uavnav.agents.encoders`) applied to every member's rows, then the stacked body."""

    def __init__(self, encoder: nn.Module, body: EnsembleQNetwork) -> None:
        super().__init__(body.n_members)
        if any(True for _ in encoder.parameters()) or encoder.state_dict():
            raise ValueError(
                "EnsembleEncodedQNetwork: the encoder must have no parameters or saved "
                "buffers (one encoder serves every member)"
            )
        self.encoder = encoder
        self.body = body

    def single(self) -> QNetwork:
        return EncodedQNetwork(copy.deepcopy(self.encoder), self.body.single())

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        s, b = obs.shape[:2]
        return self.encoder(obs.reshape(s * b, *obs.shape[2:])).reshape(s, b, -1)

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return self.body(features)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.encode(obs))


def make_ensemble_network(
    cfg: AgentConfig, n_members: int, obs_dim: int, n_actions: int, grid_size: int = 15
) -> EnsembleQNetwork:
    """``n_members`` x the network ``variants.make_network(cfg, ...)`` builds."""
    encoder, in_dim = make_encoder(cfg.encoding, grid_size, obs_dim)
    hidden = (cfg.hidden, cfg.hidden)
    if cfg.network == "mlp":
        body: EnsembleQNetwork = EnsembleMLPQNetwork(n_members, in_dim, n_actions, hidden)
    elif cfg.network == "noisy":
        body = EnsembleNoisyQNetwork(n_members, in_dim, n_actions, hidden, sigma0=cfg.sigma0)
    else:
        body = EnsembleImprovedNoisyQNetwork(
            n_members,
            in_dim,
            n_actions,
            hidden_size=cfg.hidden,
            n_residual_blocks=cfg.n_residual_blocks,
            sigma0=cfg.sigma0,
            noisy_head=cfg.noisy_head,
            residual=cfg.residual,
        )
    if not cfg.learn_sigma:
        freeze_sigmas(body)
    return body if cfg.encoding == "raw" else EnsembleEncodedQNetwork(encoder, body)


def stack_networks(
    cfg: AgentConfig,
    networks: Sequence[QNetwork],
    obs_dim: int,
    n_actions: int,
    grid_size: int = 15,
) -> EnsembleQNetwork:
    """The ensemble whose member ``i`` is a copy of ``networks[i]``."""
    ensemble = make_ensemble_network(cfg, len(networks), obs_dim, n_actions, grid_size)
    for i, net in enumerate(networks):
        ensemble.load_member(i, net)
    return ensemble


# ---------------------------------------------------------------------------- learning parts


def td_loss_per_member(
    q_tm1: torch.Tensor,
    a_tm1: torch.Tensor,
    target: torch.Tensor,
    kind: str = "mse",
    huber_delta: float = 1.0,
) -> torch.Tensor:
    """``[S]``: :func:`uavnav.agents.targets.td_loss` of each member's batch (``[S, B]``)."""
    q_sa = q_value_at(q_tm1, a_tm1)
    target = target.detach()
    if kind == "mse":
        return F.mse_loss(q_sa, target, reduction="none").mean(dim=-1)
    if kind == "huber":
        return F.huber_loss(q_sa, target, reduction="none", delta=huber_delta).mean(dim=-1)
    raise ValueError(f"td_loss_per_member: kind must be 'mse' or 'huber', got {kind!r}")


class EnsembleSmoothedLoss:
    """:class:`uavnav.agents.targets.SmoothedLoss` (``init="zero"``) for ``[S]`` losses."""

    def __init__(self, lam: float = 0.1) -> None:
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"EnsembleSmoothedLoss: lam must lie in (0, 1], got {lam}")
        self.lam = lam
        self._previous: torch.Tensor | None = None

    def __call__(self, loss: torch.Tensor) -> torch.Tensor:
        if self._previous is None:
            smoothed = self.lam * loss
        else:
            smoothed = self.lam * loss + (1.0 - self.lam) * self._previous
        self._previous = smoothed.detach()
        return smoothed

    @property
    def grad_scale(self) -> float:
        """``dL_hat_n / dL_n`` of every member: ``lam``."""
        return self.lam

    def value(self, i: int) -> float | None:
        """Member ``i``'s last ``L_hat_n`` (``None`` before the first step)."""
        return None if self._previous is None else float(self._previous[i])

    def select_members(self, index: Sequence[int]) -> None:
        if self._previous is not None:
            self._previous = self._previous[list(index)].clone()


def clip_grad_norm_per_member_(parameters: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``clip_grad_norm_`` for each member separately; returns the ``[S]`` total norms.

    Member ``i``'s norm is over the ``[i]`` slices of every gradient, computed as
    ``torch.nn.utils.clip_grad_norm_`` computes it (per-tensor 2-norms, then their 2-norm), and
    its slices are scaled by ``min(max_norm / (norm + 1e-6), 1)``.
    """
    grads = [p.grad for p in parameters if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    n = grads[0].shape[0]
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(n, -1), dim=1) for g in grads], dim=1)
    total = torch.linalg.vector_norm(norms, dim=1)
    clip_coef = float(max_norm) / (total + 1e-6)
    clamped = torch.clamp(clip_coef, max=1.0)
    if bool((clamped == 1.0).all()):  # x * 1.0 is x, bit for bit: no member is clipped
        return total
    # one fused multiply (a loop of broadcasting mul_ took ~9x longer); products are exact
    torch._foreach_mul_(grads, [clamped.view(n, *([1] * (g.dim() - 1))) for g in grads])
    return total


def _member_aligned(p: torch.Tensor) -> bool:
    """Whether a member's slice spans whole SIMD blocks (then a stacked fused-Adam step rounds
    each member as a separate tensor would; otherwise the kernel's vector/scalar split differs)."""
    return p[0].numel() % 64 == 0


class EnsembleAdam(torch.optim.Optimizer):
    """Adam over member-stacked parameters: per member, ``torch.optim.Adam(fused=True)``.

    Adam is elementwise, so one fused step on a ``[S, ...]`` tensor is ``S`` steps on its
    slices; a parameter whose member slices do not span whole SIMD blocks (the head bias of 5
    actions) is passed to the fused kernel slice by slice, so every member rounds exactly as a
    lone ``[...]`` tensor does. Every member shares the step count (all take every update).
    """

    def __init__(
        self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps))
        self._lists: tuple[list, ...] | None = None  # update()'s tensors, built by its first call
        self._counter: torch.Tensor | None = None  # every step count's base (share_steps)

    def state_of(self, p: torch.Tensor) -> dict[str, torch.Tensor]:
        """``p``'s state, created (as :meth:`step` creates it) if it has none yet; unaligned
        parameters get one step count per member slice."""
        return init_adam_state(self.state[p], p, () if _member_aligned(p) else (p.shape[0],))

    def _group_lists(self, group: dict) -> tuple[list, ...]:
        """The fused kernel's tensors for ``group``'s parameters that have a gradient, and
        ``(parameter, member or None)`` to fetch each one's gradient."""
        params, exp_avgs, exp_avg_sqs, steps, grad_of = [], [], [], [], []
        for p in group["params"]:
            if p.grad is None:
                continue
            state = self.state_of(p)
            if state["step"].dim() == 0:
                params.append(p)
                exp_avgs.append(state["exp_avg"])
                exp_avg_sqs.append(state["exp_avg_sq"])
                steps.append(state["step"])
                grad_of.append((p, None))
            else:
                for i in range(p.shape[0]):
                    params.append(p[i])
                    exp_avgs.append(state["exp_avg"][i])
                    exp_avg_sqs.append(state["exp_avg_sq"][i])
                    steps.append(state["step"][i])
                    grad_of.append((p, i))
        return params, exp_avgs, exp_avg_sqs, steps, grad_of

    @staticmethod
    def _apply(group: dict, lists: tuple[list, ...], counter: torch.Tensor | None = None) -> None:
        params, exp_avgs, exp_avg_sqs, steps, grad_of = lists
        grads = [p.grad if i is None else p.grad[i] for p, i in grad_of]
        group_update(group, params, grads, exp_avgs, exp_avg_sqs, steps, counter)

    @torch.no_grad()
    def step(self, closure=None):
        if closure is not None:
            raise ValueError("EnsembleAdam.step: closures are not supported")
        for group in self.param_groups:
            self._apply(group, self._group_lists(group))
        return None

    @torch.no_grad()
    def update(self) -> None:
        """:meth:`step`, bit for bit, without its per-call wrappers (the lr scheduler's and the
        optimiser hooks') and without rebuilding its tensor lists: they are built by the first
        call (a plain :meth:`step`) and kept while every parameter gets a gradient."""
        group = self.param_groups[0]
        if len(self.param_groups) != 1 or any(p.grad is None for p in group["params"]):
            self._lists = None
            self.step()
            return
        if self._lists is None:
            self.step()
            self._counter = share_steps([self.state[p] for p in group["params"]])
            self._lists = self._group_lists(group)
            return
        self._apply(group, self._lists, self._counter)

    def zero_grad(self, set_to_none: bool = True) -> None:
        set_grads_to_none(self, set_to_none)

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None

    def member_state(self, i: int) -> dict[int, dict[str, torch.Tensor]]:
        """Member ``i``'s state in ``torch.optim.Adam(fused=True).state_dict()["state"]`` form."""
        out: dict[int, dict[str, torch.Tensor]] = {}
        index = 0
        for group in self.param_groups:
            for p in group["params"]:
                state = self.state.get(p)
                if state:
                    step = state["step"] if state["step"].dim() == 0 else state["step"][i]
                    out[index] = {
                        "step": step.clone(),
                        "exp_avg": state["exp_avg"][i].clone(),
                        "exp_avg_sq": state["exp_avg_sq"][i].clone(),
                    }
                index += 1
        return out

    def select_members(self, index: Sequence[int]) -> None:
        """Keep the members ``index`` (call after the parameters' ``select_members``)."""
        idx = list(index)
        self._lists = None  # the state tensors are replaced
        for state in self.state.values():
            for key in ("exp_avg", "exp_avg_sq"):
                state[key] = state[key][idx].clone()
            if state["step"].dim() == 1:
                state["step"] = state["step"][idx].clone()


class EnsembleReplayBuffer:
    """One :class:`~uavnav.agents.buffer.ReplayBuffer` per member, stored as stacked arrays.

    Member ``m``'s ring buffer is row ``m`` of every array; :meth:`add` and :meth:`sample`
    take the members they act on, so members that stopped leave their rows alone. Sampling
    draws each member's indices from that member's own generator, exactly as
    ``ReplayBuffer.sample`` does, and returns ``[len(members), B, ...]`` tensors.
    """

    def __init__(self, n_members: int, obs_shape: Sequence[int], capacity: int = 50_000) -> None:
        _check_members(n_members)
        if capacity < 1:
            raise ValueError(f"EnsembleReplayBuffer: capacity must be >= 1, got {capacity}")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.capacity = capacity
        s = n_members
        self.observations = np.zeros((s, capacity, *self.obs_shape), dtype=np.float32)
        self.actions = np.zeros((s, capacity), dtype=np.int64)
        self.rewards = np.zeros((s, capacity), dtype=np.float32)
        self.next_observations = np.zeros((s, capacity, *self.obs_shape), dtype=np.float32)
        self.terminated = np.zeros((s, capacity), dtype=np.float32)
        self.pos = np.zeros(s, dtype=np.int64)
        self.size = np.zeros(s, dtype=np.int64)

    def member_state_dict(self, i: int) -> dict[str, Any]:
        """Member ``i``'s buffer in :meth:`ReplayBuffer.state_dict`'s format (a copy)."""
        state: dict[str, Any] = {
            name: getattr(self, name)[i].copy()
            for name in ("observations", "actions", "rewards", "next_observations", "terminated")
        }
        state.update(capacity=self.capacity, pos=int(self.pos[i]), size=int(self.size[i]))
        return state

    def add(
        self,
        members: Sequence[int],
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """One transition for each of ``members`` (row ``j`` of the arrays is ``members[j]``'s)."""
        rows = np.asarray(members, dtype=np.int64)
        cols = self.pos[rows]
        self.observations[rows, cols] = obs
        self.actions[rows, cols] = actions
        self.rewards[rows, cols] = rewards
        self.next_observations[rows, cols] = next_obs
        self.terminated[rows, cols] = terminated
        self.pos[rows] = (cols + 1) % self.capacity
        self.size[rows] = np.minimum(self.size[rows] + 1, self.capacity)

    def sample(
        self, members: Sequence[int], batch_size: int, rngs: Sequence[np.random.Generator]
    ) -> ReplayBufferSamples:
        """``batch_size`` transitions per member, uniform with replacement from ``rngs[j]``."""
        rows = np.asarray(members, dtype=np.int64)
        if (self.size[rows] == 0).any():
            raise ValueError("EnsembleReplayBuffer.sample: a member's buffer is empty")
        idx = np.stack(
            [
                rng.integers(0, self.size[m], size=batch_size)
                for m, rng in zip(rows.tolist(), rngs, strict=True)
            ]
        )
        # row m, slot k is flat row m * capacity + k: one take per array (2-D fancy indexing
        # of the same rows costs ~2x)
        flat = rows[:, None] * self.capacity + idx
        n = self.observations.shape[0] * self.capacity

        return ReplayBufferSamples(
            *(
                torch.from_numpy(array.reshape(n, *array.shape[2:]).take(flat, axis=0))
                for array in (getattr(self, name) for name in ReplayBufferSamples._fields)
            )
        )


# ---------------------------------------------------------------------------- the agent


class EnsembleAgent:
    """:class:`uavnav.agents.variants.Agent` for ``S`` seeds at once (member ``i``: ``seeds[i]``).

    Member ``i`` is initialised, explores, draws noise and learns exactly as
    ``Agent(cfg, ..., seed=seeds[i])``: its online network comes from ``torch.manual_seed``
    with its seed, its noise from its own ``torch.Generator(seed + 1)``, its eps-greedy draws
    from its own ``numpy`` generator ``(seed + 2)``, its ``alpha(n)`` from its own success rate.
    All members take the same env-step count and updates (the caller steps them together), so
    epsilon, the lr schedule and the hard-update clock are shared.
    """

    def __init__(
        self,
        cfg: AgentConfig,
        obs_dim: int,
        n_actions: int,
        total_steps: int,
        seeds: Sequence[int],
        grid_size: int = 15,
    ) -> None:
        seeds = [int(s) for s in seeds]
        _check_members(len(seeds))
        self.cfg = cfg
        self.obs_dim, self.n_actions, self.total_steps = obs_dim, n_actions, total_steps
        self.grid_size = grid_size
        self.seeds = seeds
        singles = []
        with torch.random.fork_rng(devices=[]):
            for seed in seeds:
                torch.manual_seed(seed)  # as Agent: the network initialisation of this seed
                singles.append(make_network(cfg, obs_dim, n_actions, grid_size))
            self.online = stack_networks(cfg, singles, obs_dim, n_actions, grid_size)
            self.target = make_ensemble_network(cfg, len(seeds), obs_dim, n_actions, grid_size)
        hard_update(self.target, self.online)
        self.target.train()
        self.noise_generators = [torch.Generator().manual_seed(s + 1) for s in seeds]
        self.rngs = [np.random.default_rng(s + 2) for s in seeds]
        self._soft_target, self._trained_params = trained_pairs(self.target, self.online)
        self._online_params = list(self.online.parameters())  # the same objects for the run
        self.optimizer = EnsembleAdam(self._trained_params, lr=cfg.lr)
        if cfg.lr_schedule == "warmup_cosine":
            self.scheduler = warmup_cosine_scheduler(self.optimizer, cfg.warmup_steps, total_steps)
        else:
            self.scheduler = constant_scheduler(self.optimizer)
        self.smoothed = (
            EnsembleSmoothedLoss(cfg.loss_smoothing) if cfg.loss_smoothing < 1.0 else None
        )
        self._hand = HandGrad.pair(self.online, self.target)
        self._use_hand = True
        self.noisy = cfg.exploration == "noise"
        self._compiled = None
        if cfg.compile:
            from uavnav.agents.compiled import CompiledLearn  # imports torch's compiler stack

            self._compiled = CompiledLearn(self)
        self.updates = 0
        self.alpha = [1.0 if self.noisy else float("nan")] * len(seeds)
        self._noise_rows = NoiseRows()
        self.epsilon = cfg.eps_start if not self.noisy else 0.0
        if self.noisy:
            self._resample_noise()

    @property
    def n_members(self) -> int:
        return len(self.seeds)

    # ---------------------------------------------------------------- acting
    def act(self, obs: np.ndarray) -> np.ndarray:
        """``[S]`` exploring actions for ``obs`` ``[S, obs_dim]`` (member ``i`` sees row ``i``)."""
        actions = None
        if not self.noisy:
            actions = np.full(self.n_members, -1, dtype=np.int64)
            for i, rng in enumerate(self.rngs):  # Agent.act's draws, member by member
                if rng.random() < self.epsilon:
                    actions[i] = int(rng.integers(self.n_actions))
            if (actions >= 0).all():
                return actions
        with torch.no_grad():
            q = self._q_online(torch.from_numpy(obs).unsqueeze(1))
        greedy = q.argmax(dim=2).squeeze(1).numpy()
        return greedy if actions is None else np.where(actions >= 0, actions, greedy)

    def after_step(self, step: int, success_rates: Sequence[float]) -> None:
        """``Agent.after_step`` for every member; ``success_rates[i]`` is member ``i``'s P_n."""
        cfg = self.cfg
        if not self.noisy:
            self.epsilon = linear_epsilon(step, cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps)
            return
        if cfg.adaptive_alpha:
            alpha = [
                adaptive_alpha(
                    step,
                    p if cfg.performance_gain else 0.5,
                    cfg.alpha_max,
                    cfg.alpha_min,
                    cfg.alpha_decay_steps,
                )
                for p in success_rates
            ]
        else:
            alpha = [1.0] * self.n_members
        if alpha != self.alpha:
            self.alpha = alpha
            scale = torch.tensor(alpha, dtype=torch.float32)
            self.online.set_noise_scale(scale)
            self.target.set_noise_scale(scale)
        if noise_reset_due(step, cfg.noise_reset_every):
            self._resample_noise()

    def _resample_noise(self) -> None:
        # per member, as Agent: the online network's draws, then the target's, from its generator
        layers = self.online.noisy_layers + self.target.noisy_layers
        redraw_members(layers, self.noise_generators, self._noise_rows)

    # ---------------------------------------------------------------- learning
    def learn(self, batch: ReplayBufferSamples) -> tuple[list[float], list[float]]:
        """One gradient step per member on its batch (``[S, B, ...]``); returns per-member
        (raw loss, smoothed loss)."""
        cfg = self.cfg
        obs, actions, rewards, next_obs, terminated = batch
        eager = self._compiled is None
        if eager or not self._compiled.encodes:
            # [obs; next_obs] encoded once (parameter-free, row-wise), read by both networks
            now, nxt = encode_pair(self.online, obs, next_obs, dim=1)
        else:
            now = nxt = None  # the compiled step reads the features off the observations
        if not eager:
            # the compiled step: the gradients, per-member clipping, Adam and the soft update
            loss = self._compiled(now, nxt, batch)
            objective = self.smoothed(loss) if self.smoothed is not None else loss
        elif self.hand_grad:
            loss, objective = td_gradients(
                self._hand, now, nxt, batch, self._td_target, self.smoothed, cfg
            )
        else:
            # the selector's pass runs without autograd, so the backward skips its rows
            q_tm1 = self.online.from_features(now)
            with torch.no_grad():
                q_t_selector = self.online.from_features(nxt) if cfg.double else None
                q_t_target = self.target.from_features(nxt)
                target = self._td_target(rewards, terminated, q_t_target, q_t_selector)
            loss = td_loss_per_member(q_tm1, actions, target, kind=cfg.loss)
            objective = self.smoothed(loss) if self.smoothed is not None else loss
            self.optimizer.zero_grad(set_to_none=True)
            objective.sum().backward()  # member i's gradient is that of its own objective
        if eager:
            if cfg.grad_clip > 0:
                clip_grad_norm_per_member_(self._online_params, cfg.grad_clip)
            self.optimizer.update()
        self.scheduler.step()
        self.updates += 1
        if cfg.target_update == "soft":
            if eager:  # trained parameters only (updates.trained_pairs)
                soft_update(self._soft_target, self._trained_params, cfg.tau)
        elif self.updates % cfg.target_update_every == 0:
            hard_update(self.target, self.online)
        # the Adam kernel and the target updates (on .data) leave the version counters alone
        self._drop_kept_weights()
        return loss.tolist(), objective.detach().tolist()

    _q_online = Agent._q_online
    _td_target = Agent._td_target
    _drop_kept_weights = Agent._drop_kept_weights
    hand_grad = Agent.hand_grad

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    # ---------------------------------------------------------------- members
    def select_members(self, index: Sequence[int]) -> None:
        """Keep only the members ``index`` (e.g. drop seeds whose runs have ended)."""
        index = list(index)
        self.online.select_members(index)
        self.target.select_members(index)
        self._drop_kept_weights()  # new tensors; the kept noisy weights belong to the old
        self.optimizer.select_members(index)
        if self._compiled is not None:
            self._compiled.reset()  # the members' tensors and optimiser state were replaced
        if self.smoothed is not None:
            self.smoothed.select_members(index)
        self.seeds = [self.seeds[i] for i in index]
        self.noise_generators = [self.noise_generators[i] for i in index]
        self.rngs = [self.rngs[i] for i in index]
        self.alpha = [self.alpha[i] for i in index]

    def member_state_dict(self, i: int, template: dict[str, Any]) -> dict[str, Any]:
        """Member ``i``'s state in :meth:`Agent.state_dict` form; ``template`` is a fresh
        ``Agent.state_dict()`` of the same config (for the optimiser's param groups)."""
        optimizer = {
            "state": self.optimizer.member_state(i),
            "param_groups": [dict(g) for g in template["optimizer"]["param_groups"]],
        }
        optimizer["param_groups"][0]["lr"] = self.lr
        return {
            "online": self.online.member_state_dict(i),
            "target": self.target.member_state_dict(i),
            "optimizer": optimizer,
            "scheduler": self.scheduler.state_dict(),
            "smoothed_loss": None if self.smoothed is None else self.smoothed.value(i),
            "updates": self.updates,
            "alpha": self.alpha[i],
            "epsilon": self.epsilon,
            "noise_generator": self.noise_generators[i].get_state(),
        }

    def member_agent(self, i: int) -> Agent:
        """Member ``i`` as an ordinary :class:`~uavnav.agents.variants.Agent` (a copy): for
        checkpoints (``Agent.state_dict``) and greedy evaluation (``Agent.greedy``)."""
        with torch.random.fork_rng(devices=[]):  # Agent() reseeds the global RNG
            agent = Agent(
                self.cfg,
                self.obs_dim,
                self.n_actions,
                self.total_steps,
                seed=self.seeds[i],
                grid_size=self.grid_size,
            )
        agent.load_state_dict(self.member_state_dict(i, agent.state_dict()))
        agent.rng = np.random.default_rng()  # numpy generators are not part of Agent's state
        agent.rng.bit_generator.state = self.rngs[i].bit_generator.state
        return agent


__all__ = [
    "EnsembleAdam",
    "EnsembleAgent",
    "EnsembleEncodedQNetwork",
    "EnsembleImprovedNoisyQNetwork",
    "EnsembleLinear",
    "EnsembleMLPQNetwork",
    "EnsembleNoisyLinear",
    "EnsembleNoisyQNetwork",
    "EnsembleNoisyResidualBlock",
    "EnsembleQNetwork",
    "EnsembleReplayBuffer",
    "EnsembleSmoothedLoss",
    "clip_grad_norm_per_member_",
    "make_ensemble_network",
    "stack_networks",
    "td_loss_per_member",
]
