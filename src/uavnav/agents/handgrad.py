"""A gradient step's backward pass written out for the SPEC 3 networks: autograd's numbers,
without autograd's machinery (a training-speed measure; issue 5).

Every Q-network here is a chain of affine layers (``nn.Linear``, ``NoisyLinear`` and their
member-stacked forms in :mod:`uavnav.agents.ensemble`), each optionally followed by a ReLU and a
residual add. At batch 64 the arithmetic of such a chain is small, and autograd's per-op work
(recording the graph, the engine walking it node by node, ``AccumulateGrad``) and the modules'
Python calls cost more than the GEMMs. :class:`HandGrad` runs the forward pass of such a chain
keeping only what its backward needs, and the backward pass as the very ops autograd's
derivative formulas issue for it:

- ``addmm(b, x, W^T)`` (``F.linear``): ``dW = g^T @ x`` (``mm_mat2_backward``'s branch for a
  transposed weight), ``db = g.sum(0)``, ``dx = g @ W``; the stacked ``baddbmm`` alike with
  ``bmm`` and ``sum(1)`` (``ensemble._BatchedLinear``'s backward);
- ``relu``: ``threshold_backward(g, relu_output, 0)``; a residual add passes ``g`` to both sides;
- a noisy weight ``mu + alpha * sigma * eps`` (``addcmul``): ``dmu = dW``,
  ``dsigma = dW * (eps * alpha)``;
- the TD loss: the loss's own backward kernel (``aten::mse_loss_backward`` or
  ``huber_loss_backward``) and gather's ``scatter_add_`` into zeros.

So each gradient equals autograd's bit for bit (``tests/test_handgrad.py`` checks the
gradients of every network family, and whole training runs, against the autograd path). One
exception, by CPU: for a stacked layer below ``ensemble.BATCHED_LINEAR_MIN_NUMEL`` autograd's
``baddbmm`` formula is ``(x^T @ g)^T``, and on an AMD EPYC (Zen 4) MKL adds that product in
another order than ``g^T @ x`` for the 5-action head (~1e-9 apart; they agree on the Intel cores
of this project's other runs). The hand path keeps ``g^T @ x``, the single-seed path's product,
so that a stacked member still reproduces its single-seed run bit for bit there (tested).
A network that is not such a chain (:func:`affine_chain` returns None) keeps autograd.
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
    QNetwork,
)
from uavnav.agents.noisy import NoisyLinear
from uavnav.config import AgentConfig

_MEAN = 1  # torch's Reduction::Mean
_NONE = 0  # Reduction::None


@dataclass
class Affine:
    """One affine layer of a chain: ``out = [h +] [relu](layer(h))``."""

    layer: nn.Module
    relu: bool = False
    residual: bool = False
    noisy: bool = field(init=False)

    def __post_init__(self) -> None:
        self.noisy = hasattr(self.layer, "weight_mu")


def _classes() -> dict[str, tuple[type, ...]]:
    # imported here: uavnav.agents.ensemble imports the agents that import this module
    from uavnav.agents import ensemble as E

    return dict(
        affine=(nn.Linear, NoisyLinear, E.EnsembleLinear, E.EnsembleNoisyLinear),
        blocks=(NoisyResidualBlock, E.EnsembleNoisyResidualBlock),
        encoded=(EncodedQNetwork, E.EnsembleEncodedQNetwork),
        mlp=(MLPQNetwork, NoisyQNetwork, E.EnsembleMLPQNetwork, E.EnsembleNoisyQNetwork),
        improved=(ImprovedNoisyQNetwork, E.EnsembleImprovedNoisyQNetwork),
        stacked=(E.EnsembleLinear, E.EnsembleNoisyLinear),
    )


def affine_chain(net: nn.Module) -> list[Affine] | None:
    """``net``'s body as a list of :class:`Affine` layers in forward order, or None when it is
    not one of the SPEC 3 networks (exact classes: a subclass may change ``forward``)."""
    classes = _classes()
    body = net.body if type(net) in classes["encoded"] else net
    if type(body) in classes["mlp"]:
        modules = list(body.net)
    elif type(body) in classes["improved"]:
        modules = [*body.features, *body.blocks, body.head]
    else:
        return None
    chain: list[Affine] = []
    for m in modules:
        if type(m) in classes["affine"]:
            chain.append(Affine(m))
        elif type(m) is nn.ReLU and chain and not chain[-1].relu and not m.inplace:
            chain[-1].relu = True
        elif type(m) in classes["blocks"] and type(m.noisy) in classes["affine"]:
            chain.append(Affine(m.noisy, relu=True, residual=m.residual))
        else:
            return None
    return chain


class HandGrad:
    """Forward and backward passes of one network's :func:`affine_chain`, single or stacked.

    ``weights()`` gives each layer's effective ``(weight, bias)`` (the noisy ones drawn from
    the current noise and ``alpha``), :meth:`forward` runs the chain on features
    (``net.encode``'s output), and :meth:`backward` turns the gradient of the Q-values into
    each parameter's ``.grad``. Everything runs without autograd.
    """

    def __init__(self, chain: list[Affine]) -> None:
        self.chain = chain
        self.stacked = isinstance(chain[0].layer, _classes()["stacked"])
        self._noisy = [a.layer for a in chain if a.noisy]
        self._cache: tuple | None = None  # (key, weights) of the last weights() call
        # per layer (parameter, its data_ptr, its transposed view): a plain weight's view is
        # made once, not at every forward (aten::t is ~2 us a call, 9 calls an env step)
        self._transposed: list[tuple | None] = [None] * len(chain)

    @classmethod
    def of(cls, net: nn.Module) -> HandGrad | None:
        chain = affine_chain(net)
        return None if chain is None else cls(chain)

    @classmethod
    def pair(cls, online: nn.Module, target: nn.Module) -> tuple[HandGrad, HandGrad] | None:
        """``(HandGrad.of(online), HandGrad.of(target))``, or None unless both are chains."""
        pair = cls.of(online), cls.of(target)
        return None if None in pair else pair

    # ---------------------------------------------------------------- forward
    def weights(self) -> list[tuple[torch.Tensor, torch.Tensor, object]]:
        """Per layer ``(weight, bias, noise)``: ``noise`` is what the sigma gradients need
        (``(eps_w, eps_b, alpha)``), or None for a plain or an eval-mode layer.

        The noisy weights are kept while nothing they are computed from changes (each
        tensor's identity, storage and in-place version counter, alpha, the train/eval
        mode): an act and the learn step after it share them when alpha and the noise held.
        In-place changes that leave the version counters alone (``torch._fused_adam_``, any op
        on ``param.data``, as the target updates make) need a :meth:`clear`: ``Agent.learn``
        and ``EnsembleAgent.learn`` clear both networks' weights after each gradient step.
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
            key += (m.training, m._shared_alpha if self.stacked else m._alpha)
            # the modules' own dicts: what attribute access would return, without
            # nn.Module.__getattr__ (this runs twice per env step)
            params, buffers = m._parameters, m._buffers
            for t in (
                params["weight_mu"],
                params["weight_sigma"],
                buffers["weight_epsilon"],
                params["bias_mu"],
                params["bias_sigma"],
                buffers["bias_epsilon"],
                buffers["noise_scale"],
            ):
                key += (id(t), t.data_ptr(), t._version)
        return tuple(key)

    def compute_weights(self) -> list[tuple[torch.Tensor, torch.Tensor, object]]:
        """:meth:`weights`, computed now and not kept (for a network whose weights change
        between any two uses, as the target's do)."""
        out = []
        for a in self.chain:
            m = a.layer
            if not a.noisy:
                out.append((m.weight, m.bias, None))
            elif not m.training:
                out.append((m.weight_mu, m.bias_mu, None))
            else:
                out.append(_noisy_weights(m, self.stacked))
        return out

    def forward(
        self, h: torch.Tensor, weights: Sequence[tuple], tape: list | None = None
    ) -> torch.Tensor:
        """Q-values of ``h``; with ``tape`` (a list) it records each layer's input and ReLU
        output for :meth:`backward`."""
        stacked = self.stacked
        for k, (a, (w, b, _)) in enumerate(zip(self.chain, weights, strict=True)):
            if stacked:
                z = torch.baddbmm(b.unsqueeze(1), h, self._transpose(k, w))
            else:
                z = torch.addmm(b, h, self._transpose(k, w))
            out = torch.relu_(z) if a.relu else z  # z itself is not needed again
            if tape is not None:
                tape.append((h, out))
            h = h + out if a.residual else out
        return h

    def _transpose(self, k: int, w: torch.Tensor) -> torch.Tensor:
        """``w``'s last two axes swapped (a view): kept for a parameter while its storage holds
        (the optimiser and the target updates write in place; ``select_members`` replaces
        ``.data``, which moves ``data_ptr``); a computed noisy weight gets a new view, and so
        does any weight under autograd (a view kept from a no-grad pass would not track it)."""
        if torch.is_grad_enabled():
            return w.transpose(-2, -1)
        kept = self._transposed[k]
        if kept is not None and kept[0] is w and kept[1] == w.data_ptr():
            return kept[2]
        wt = w.transpose(-2, -1)
        if isinstance(w, nn.Parameter):
            self._transposed[k] = (w, w.data_ptr(), wt)
        return wt

    # ---------------------------------------------------------------- backward
    def backward(self, tape: list, weights: Sequence[tuple], grad: torch.Tensor) -> None:
        """Set ``.grad`` of every parameter of the chain from ``grad`` = dObjective/dQ (the
        parameters that do not require a gradient, and sigmas unused in eval mode, get None)."""
        stacked = self.stacked
        last = len(self.chain) - 1
        for k in range(last, -1, -1):
            a = self.chain[k]
            w, _, noise = weights[k]
            h, out = tape[k]
            g = torch.ops.aten.threshold_backward(grad, out, 0) if a.relu else grad
            if stacked:
                grad_w = g.transpose(1, 2).bmm(h)
                grad_b = g.sum(1)
            else:
                grad_w = g.t().mm(h)
                grad_b = g.sum(0)
            if k > 0:  # the first layer's input (the features) needs no gradient
                grad_h = g.bmm(w) if stacked else g.mm(w)
                grad = grad + grad_h if a.residual else grad_h
            _assign(a, grad_w, grad_b, noise)


def _noisy_weights(m: nn.Module, stacked: bool) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """A training-mode noisy layer's weights, as its ``forward`` computes them."""
    if stacked and m._shared_alpha is None:  # per-member alpha: ensemble._NoisyParameter
        alpha = m.noise_scale.view(-1, 1, 1)
        w = torch.addcmul(m.weight_mu, m.weight_sigma * alpha, m.weight_epsilon)
        b = torch.addcmul(m.bias_mu, m.bias_sigma * alpha[:, 0], m.bias_epsilon)
        return w, b, (m.weight_epsilon, m.bias_epsilon, alpha, alpha[:, 0])
    value = m._shared_alpha if stacked else m._alpha
    w = torch.addcmul(m.weight_mu, m.weight_sigma, m.weight_epsilon, value=value)
    b = torch.addcmul(m.bias_mu, m.bias_sigma, m.bias_epsilon, value=value)
    return w, b, (m.weight_epsilon, m.bias_epsilon, value, value)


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
    is the same product bit for bit, without a pass over the noise (NoisyNet's alpha is 1)."""
    return eps if isinstance(alpha, float) and alpha == 1.0 else eps * alpha


def td_loss_grad(
    q_tm1: torch.Tensor,
    a_tm1: torch.Tensor,
    target: torch.Tensor,
    scale: torch.Tensor,
    kind: str,
    huber_delta: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss, dObjective/dq_tm1)`` for ``targets.td_loss`` (``q_tm1`` ``[B, A]``) or
    ``ensemble.td_loss_per_member`` (``[S, B, A]``, one loss per member), where
    ``scale`` is dObjective/dloss (a 0-dim tensor, or ``[S]``): autograd's backward of those
    functions, op for op."""
    index = a_tm1.long().unsqueeze(-1)
    q_sa = q_tm1.gather(-1, index).squeeze(-1)
    stacked = q_tm1.dim() == 3
    if stacked:  # per-member mean of the elementwise loss: mean's backward, then reduction none
        grad_out = scale.unsqueeze(-1).expand(q_sa.shape) / q_sa.shape[-1]
        reduction = _NONE
    else:
        grad_out, reduction = scale, _MEAN
    if kind == "mse":
        elementwise = torch.ops.aten.mse_loss(q_sa, target, reduction)
        grad_sa = torch.ops.aten.mse_loss_backward(grad_out, q_sa, target, reduction)
    elif kind == "huber":
        elementwise = torch.ops.aten.huber_loss(q_sa, target, reduction, huber_delta)
        grad_sa = torch.ops.aten.huber_loss_backward(grad_out, q_sa, target, reduction, huber_delta)
    else:
        raise ValueError(f"td_loss_grad: kind must be 'mse' or 'huber', got {kind!r}")
    loss = elementwise.mean(dim=-1) if stacked else elementwise
    grad_q = torch.zeros_like(q_tm1).scatter_add_(-1, index, grad_sa.unsqueeze(-1))
    return loss, grad_q


def encode_pair(
    net: nn.Module, obs: torch.Tensor, next_obs: torch.Tensor, dim: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(net.encode(obs), net.encode(next_obs))`` from one encoder call over both, joined
    along the batch axis ``dim`` (the encoders are parameter-free and row-wise); a network
    whose ``encode`` is the base classes' identity gets the two batches back as they are."""
    from uavnav.agents.ensemble import EnsembleQNetwork  # here: see _classes

    if type(net).encode in (QNetwork.encode, EnsembleQNetwork.encode):
        return obs, next_obs
    features = net.encode(torch.cat((obs, next_obs), dim=dim))
    n = obs.shape[dim]
    return features.narrow(dim, 0, n), features.narrow(dim, n, features.shape[dim] - n)


@torch.no_grad()
def td_gradients(
    nets: tuple[HandGrad, HandGrad],
    now: torch.Tensor,
    nxt: torch.Tensor,
    batch: Sequence[torch.Tensor],
    td_target: Callable[..., torch.Tensor],
    smoothed: Callable[[torch.Tensor], torch.Tensor] | None,
    cfg: AgentConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The autograd branch of ``Agent.learn`` / ``EnsembleAgent.learn`` by hand: ``(loss,
    objective)``, and every online parameter's ``.grad`` set, bit for bit as autograd's.

    ``now`` and ``nxt`` are the features of the replay ``batch``'s ``obs`` and ``next_obs``
    (:func:`encode_pair`); ``td_target(rewards, terminated, q_t_target, q_t_selector)`` is
    the agent's target, ``smoothed`` its smoothed loss (or None), ``cfg`` its config (``loss``,
    ``double``)."""
    _, actions, rewards, _, terminated = batch
    online, target_net = nets
    weights = online.weights()
    tape: list = []
    # two passes: one over [obs; next_obs] can round differently (MKL picks its kernel by the
    # row count: 16 rows against 8 differ for a 251-wide input)
    q_tm1 = online.forward(now, weights, tape)
    q_t_selector = online.forward(nxt, weights) if cfg.double else None
    q_t_target = target_net.forward(nxt, target_net.compute_weights())
    target = td_target(rewards, terminated, q_t_target, q_t_selector)
    scale = torch.full(q_tm1.shape[:-2], 1.0 if smoothed is None else smoothed.grad_scale)
    loss, grad_q = td_loss_grad(q_tm1, actions, target, scale, cfg.loss)
    objective = smoothed(loss) if smoothed is not None else loss
    online.backward(tape, weights, grad_q)
    return loss, objective
