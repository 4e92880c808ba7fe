"""A gradient step's backward pass written out for chains of affine layers: autograd's numbers
without autograd's machinery (a fast path, checked against autograd when an agent is built).

A network whose body is a chain of affine layers (:class:`~uavnav.agents.stacked.EnsembleLinear`
and :class:`~uavnav.agents.stacked.EnsembleNoisyLinear`), each optionally followed by a ReLU and
a residual add, is read by :func:`affine_chain` from its modules. At batch 64 such a chain's
arithmetic is small, and autograd's per-op work costs more than the products; :class:`HandGrad`
runs its forward keeping only what the backward needs, and the backward as the very ops
autograd's derivative formulas issue:

- ``baddbmm(b, x, W^T)``: ``dW = g^T @ x``, ``db = g.sum(1)``, ``dx = g @ W``;
- ``relu``: ``threshold_backward(g, relu_output, 0)``; a residual add passes ``g`` to both sides;
- a noisy weight ``mu + alpha * sigma * eps``: ``dmu = dW``, ``dsigma = dW * (eps * alpha)``;
- the TD loss: the loss's own backward kernel and gather's ``scatter_add_`` into zeros.

:func:`affine_chain` reads the layers, not ``forward``: an edited ``forward`` leaves the chain
as it was. So the agent compares the two on a probe batch when it is built (``_hand_pair``),
and a mismatch stops the run with one line naming the module (``agent.fast_path = false``
trains such a network through autograd).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import nn

from uavnav.agents.networks import (
    EncodedQNetwork,
    ImprovedNoisyQNetwork,
    MLPQNetwork,
    NoisyQNetwork,
    NoisyResidualBlock,
)
from uavnav.agents.stacked import STACKED_LAYERS, EnsembleQNetwork
from uavnav.config import AgentConfig

_NONE = 0  # torch's Reduction::None


@dataclass
class Affine:
    """One affine layer of a chain: ``out = [h +] [relu](layer(h))``."""

    layer: nn.Module
    relu: bool = False
    residual: bool = False
    noisy: bool = field(init=False)

    def __post_init__(self) -> None:
        self.noisy = hasattr(self.layer, "weight_mu")


def affine_chain(net: EnsembleQNetwork) -> list[Affine] | None:
    """``net``'s body as a list of :class:`Affine` layers in forward order, or None when it is
    not built of the networks of :mod:`uavnav.agents.networks` (exact classes)."""
    module = net.module
    body = module.body if type(module) is EncodedQNetwork else module
    if type(body) in (MLPQNetwork, NoisyQNetwork):
        modules = list(body.net)
    elif type(body) is ImprovedNoisyQNetwork:
        modules = [*body.features, *body.blocks, body.head]
    else:
        return None
    chain: list[Affine] = []
    for m in modules:
        if type(m) in STACKED_LAYERS:
            chain.append(Affine(m))
        elif type(m) is nn.ReLU and chain and not chain[-1].relu and not m.inplace:
            chain[-1].relu = True
        elif type(m) is NoisyResidualBlock and type(m.noisy) in STACKED_LAYERS:
            chain.append(Affine(m.noisy, relu=True, residual=m.residual))
        else:
            return None
    return chain


class HandGrad:
    """Forward and backward passes of one stacked network's :func:`affine_chain`.

    :meth:`weights` gives each layer's effective ``(weight, bias, noise)``, :meth:`forward`
    runs the chain on features (``net.encode``'s output), and :meth:`backward` turns the
    gradient of the Q-values into each parameter's ``.grad``. Everything runs without autograd.
    """

    def __init__(self, chain: list[Affine]) -> None:
        self.chain = chain
        self._noisy = [a.layer for a in chain if a.noisy]
        self._cache: tuple | None = None  # (key, weights) of the last weights() call
        self._kept_views: list[tuple | None] = [None] * len(chain)

    @classmethod
    def of(cls, net: EnsembleQNetwork) -> HandGrad | None:
        chain = affine_chain(net)
        return None if chain is None else cls(chain)

    # ---------------------------------------------------------------- forward
    def weights(self) -> list[tuple[torch.Tensor, torch.Tensor, object]]:
        """Per layer ``(weight, bias, noise)``: ``noise`` is what the sigma gradients need
        (``(eps_w, eps_b, alpha_w, alpha_b)``), or None for a plain or an eval-mode layer.

        The noisy weights are kept while nothing they are computed from changes (each
        tensor's identity, storage and in-place version counter, alpha, the train/eval
        mode): an act and the learn step after it share them. In-place changes that leave the
        version counters alone (``torch._fused_adam_``, any op on ``param.data``) need a
        :meth:`clear`, which the agent calls after each gradient step.
        """
        key = self._key()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        out = self.compute_weights()
        self._cache = (key, out)
        return out

    def clear(self) -> None:
        """Forget the kept weights (:meth:`weights` recomputes them)."""
        self._cache = None

    def _key(self) -> tuple:
        key: list = []
        for m in self._noisy:
            key += (m.training, m.shared_alpha)
            for t in (
                m.weight_mu,
                m.weight_sigma,
                m.weight_epsilon,
                m.bias_mu,
                m.bias_sigma,
                m.bias_epsilon,
                m.noise_scale,
            ):
                key += (id(t), t.data_ptr(), t._version)
        return tuple(key)

    def compute_weights(self) -> list[tuple[torch.Tensor, torch.Tensor, object]]:
        """:meth:`weights`, computed now and not kept (for a network whose weights change
        between any two uses, as the target's do). One member's are 2-D (its products are)."""
        out = []
        for k, a in enumerate(self.chain):
            m = a.layer
            single = m.n_members == 1
            if not a.noisy or not m.training:
                w, b = (m.weight, m.bias) if not a.noisy else (m.weight_mu, m.bias_mu)
                w, b = self._member_views(k, w, b) if single else (w, b)
                out.append((w, b, None))
                continue
            w, b = m.noisy_weights()
            if m.shared_alpha is not None:
                noise = (m.weight_epsilon, m.bias_epsilon, m.shared_alpha, m.shared_alpha)
            else:
                alpha = m.noise_scale.view(-1, 1, 1)
                noise = (m.weight_epsilon, m.bias_epsilon, alpha, alpha[:, 0])
            out.append((w[0], b[0], noise) if single else (w, b, noise))
        return out

    def _member_views(self, k: int, w: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(w[0], b[0])`` of layer ``k``'s parameters, made once and kept while their storage
        holds (the optimiser and target updates write in place; ``select_members`` replaces
        ``.data``)."""
        key = (w, w.data_ptr(), b.data_ptr())
        kept = self._kept_views[k]
        if kept is None or kept[0][0] is not w or kept[0][1:] != key[1:]:
            kept = self._kept_views[k] = (key, (w[0], b[0]))
        return kept[1]

    def forward(
        self, h: torch.Tensor, weights: Sequence[tuple], tape: list | None = None
    ) -> torch.Tensor:
        """Q-values of ``h`` ``[S, B, F]``; with ``tape`` (a list) it records each layer's
        input and ReLU output for :meth:`backward`. One member (single-seed training) runs the
        2-D products, F.linear's kernels: the same numbers without the batched kernels' cost."""
        single = h.shape[0] == 1
        if single:
            h = h[0]
        for a, (w, b, _) in zip(self.chain, weights, strict=True):
            if single:
                z = torch.addmm(b, h, w.t())
            else:
                z = torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))
            out = torch.relu_(z) if a.relu else z  # z itself is not needed again
            if tape is not None:
                tape.append((h, out))
            h = h + out if a.residual else out
        return h.unsqueeze(0) if single else h

    # ---------------------------------------------------------------- backward
    def backward(self, tape: list, weights: Sequence[tuple], grad: torch.Tensor) -> None:
        """Set ``.grad`` of every parameter of the chain from ``grad`` = dObjective/dQ (the
        parameters that do not require a gradient, and sigmas unused in eval mode, get None)."""
        single = grad.shape[0] == 1
        if single:
            grad = grad[0]
        for k in range(len(self.chain) - 1, -1, -1):
            a = self.chain[k]
            w, _, noise = weights[k]
            h, out = tape[k]
            g = torch.ops.aten.threshold_backward(grad, out, 0) if a.relu else grad
            if single:
                grad_w, grad_b = g.t().mm(h).unsqueeze(0), g.sum(0).unsqueeze(0)
            else:
                grad_w, grad_b = g.transpose(1, 2).bmm(h), g.sum(1)
            if k > 0:  # the first layer's input (the features) needs no gradient
                grad_h = g.mm(w) if single else g.bmm(w)
                grad = grad + grad_h if a.residual else grad_h
            _assign(a, grad_w, grad_b, noise)


def _assign(a: Affine, grad_w: torch.Tensor, grad_b: torch.Tensor, noise: object) -> None:
    m = a.layer
    if not a.noisy:
        m.weight.grad = grad_w if m.weight.requires_grad else None
        m.bias.grad = grad_b if m.bias.requires_grad else None
        return
    m.weight_mu.grad = grad_w if m.weight_mu.requires_grad else None
    m.bias_mu.grad = grad_b if m.bias_mu.requires_grad else None
    if noise is None:  # eval mode: sigma took no part
        m.weight_sigma.grad = m.bias_sigma.grad = None
        return
    eps_w, eps_b, alpha_w, alpha_b = noise
    m.weight_sigma.grad = grad_w * _scaled(eps_w, alpha_w) if m.weight_sigma.requires_grad else None
    m.bias_sigma.grad = grad_b * _scaled(eps_b, alpha_b) if m.bias_sigma.requires_grad else None


def _scaled(eps: torch.Tensor, alpha: float | torch.Tensor) -> torch.Tensor:
    """``eps * alpha`` (the addcmul derivative's factor); ``eps`` itself for alpha 1.0, which
    is the same product bit for bit, without a pass over the noise."""
    return eps if isinstance(alpha, float) and alpha == 1.0 else eps * alpha


def td_loss_grad(
    q_tm1: torch.Tensor,
    a_tm1: torch.Tensor,
    target: torch.Tensor,
    scale: torch.Tensor,
    kind: str,
    huber_delta: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss [S], dObjective/dq_tm1)`` for ``targets.td_loss`` of ``q_tm1`` ``[S, B, A]``,
    where ``scale`` ``[S]`` is dObjective/dloss: autograd's backward of it, op for op."""
    index = a_tm1.long().unsqueeze(-1)
    q_sa = q_tm1.gather(-1, index).squeeze(-1)
    # the per-member mean of the elementwise loss: mean's backward, then reduction none
    grad_out = scale.unsqueeze(-1).expand(q_sa.shape) / q_sa.shape[-1]
    if kind == "mse":
        elementwise = torch.ops.aten.mse_loss(q_sa, target, _NONE)
        grad_sa = torch.ops.aten.mse_loss_backward(grad_out, q_sa, target, _NONE)
    elif kind == "huber":
        elementwise = torch.ops.aten.huber_loss(q_sa, target, _NONE, huber_delta)
        grad_sa = torch.ops.aten.huber_loss_backward(grad_out, q_sa, target, _NONE, huber_delta)
    else:
        raise ValueError(f"td_loss_grad: kind must be 'mse' or 'huber', got {kind!r}")
    grad_q = torch.zeros_like(q_tm1).scatter_add_(-1, index, grad_sa.unsqueeze(-1))
    return elementwise.mean(dim=-1), grad_q


@torch.no_grad()
def td_gradients(
    nets: tuple[HandGrad, HandGrad],
    now: torch.Tensor,
    nxt: torch.Tensor,
    batch: Sequence[torch.Tensor],
    td_target: Callable[..., torch.Tensor],
    grad_scale: float,
    cfg: AgentConfig,
) -> torch.Tensor:
    """The autograd gradients of ``EnsembleAgent.learn`` by hand: every online parameter's
    ``.grad`` set for the objective ``grad_scale * loss``; returns the raw loss ``[S]``.

    ``now`` and ``nxt`` are the features of the replay ``batch``'s ``obs`` and ``next_obs``;
    ``td_target(rewards, terminated, q_t_target, q_t_selector)`` is the agent's target."""
    _, actions, rewards, _, terminated = batch
    online, target_net = nets
    weights = online.weights()
    tape: list = []
    # two passes: one over [obs; next_obs] can round differently (MKL picks its kernel by the
    # row count)
    q_tm1 = online.forward(now, weights, tape)
    q_t_selector = online.forward(nxt, weights) if cfg.double else None
    q_t_target = target_net.forward(nxt, target_net.compute_weights())
    target = td_target(rewards, terminated, q_t_target, q_t_selector)
    scale = torch.full(q_tm1.shape[:-2], grad_scale, device=q_tm1.device)
    loss, grad_q = td_loss_grad(q_tm1, actions, target, scale, cfg.loss)
    online.backward(tape, weights, grad_q)
    return loss
