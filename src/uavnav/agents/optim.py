"""The optimiser step and gradient clipping of member-stacked parameters, each written once.

:class:`EnsembleAdam` is ``torch.optim.Adam(fused=True)`` per member: :func:`fused_adam_update`
issues exactly the two ops ``torch.optim.adam._fused_adam`` issues for one device's tensors
(count the step, then ``torch._fused_adam_``), so the numbers are Adam's, bit for bit
(``tests/agents/test_optim.py`` checks it against ``torch.optim.Adam``).
:func:`clip_grad_norm_per_member_` is ``clip_grad_norm_`` for each member separately.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch


@torch.no_grad()
def fused_adam_update(
    params: Sequence[torch.Tensor],
    grads: Sequence[torch.Tensor],
    exp_avgs: Sequence[torch.Tensor],
    exp_avg_sqs: Sequence[torch.Tensor],
    steps: Sequence[torch.Tensor],
    lr: float,
    betas: tuple[float, float],
    eps: float,
    counter: torch.Tensor | None = None,
) -> None:
    """One Adam step (no weight decay, no amsgrad) on tensors of one device and dtype.

    ``counter``, if given, is the tensor every one of ``steps`` is a view of
    (:func:`share_steps`): one ``add_`` counts them all instead of one op per tensor."""
    if counter is None:
        torch._foreach_add_(steps, 1)
    else:
        counter.add_(1)
    torch._fused_adam_(
        params,
        grads,
        exp_avgs,
        exp_avg_sqs,
        [],
        steps,
        amsgrad=False,
        lr=lr,
        beta1=betas[0],
        beta2=betas[1],
        weight_decay=0.0,
        eps=eps,
        maximize=False,
        grad_scale=None,
        found_inf=None,
    )


def group_update(group: dict, params, grads, exp_avgs, exp_avg_sqs, steps, counter=None) -> None:
    """:func:`fused_adam_update` with the parameter group's ``lr``, ``betas`` and ``eps``."""
    fused_adam_update(
        params,
        grads,
        exp_avgs,
        exp_avg_sqs,
        steps,
        group["lr"],
        group["betas"],
        group["eps"],
        counter,
    )


def init_adam_state(
    state: dict[str, torch.Tensor], p: torch.Tensor, step_shape: tuple[int, ...] = ()
) -> dict[str, torch.Tensor]:
    """Fill an empty Adam ``state`` of ``p`` as ``Adam(fused=True)`` creates it (a float32
    ``step`` of ``step_shape``, zero moments); a filled one is left alone. Returns it."""
    if not state:
        state["step"] = torch.zeros(step_shape, dtype=torch.float32, device=p.device)
        state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    return state


def share_steps(states: Sequence[dict[str, torch.Tensor]]) -> torch.Tensor | None:
    """Move the ``"step"`` tensors of Adam ``states`` into one tensor and make each state's
    step a view of it (same shape, same values); returns that tensor, the ``counter`` of
    :func:`fused_adam_update`, or None (nothing changed) unless every step is a float32
    tensor on one device. The counts are exact float32 integers either way."""
    steps = [state["step"] for state in states]
    if not steps or any(t.dtype != torch.float32 or t.device != steps[0].device for t in steps):
        return None
    flat = torch.cat([t.reshape(-1) for t in steps])
    offset = 0
    for state, t in zip(states, steps, strict=True):
        state["step"] = flat[offset : offset + t.numel()].view(t.shape)
        offset += t.numel()
    return flat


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
    # every member slice's norm in one op, as clip_grad_norm_ takes each tensor's
    # [S, tensors]: each member's norms one contiguous row, reduced as clip_grad_norm_ reduces
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(n, -1), dim=1) for g in grads], dim=1)
    total = torch.linalg.vector_norm(norms, dim=1)
    clamped = torch.clamp(float(max_norm) / (total + 1e-6), max=1.0)
    if all(c == 1.0 for c in clamped.tolist()):  # x * 1.0 is x, bit for bit: none is clipped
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

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None

    def member_state_dict(self, i: int) -> dict[str, Any]:
        """Member ``i``'s state as ``torch.optim.Adam(fused=True).state_dict()`` of its own
        network's trained parameters (what a single-seed checkpoint holds)."""
        state: dict[int, dict[str, torch.Tensor]] = {}
        group = self.param_groups[0]
        for index, p in enumerate(group["params"]):
            s = self.state.get(p)
            if s:
                step = s["step"] if s["step"].dim() == 0 else s["step"][i]
                state[index] = {
                    "step": step.clone(),
                    "exp_avg": s["exp_avg"][i].clone(),
                    "exp_avg_sq": s["exp_avg_sq"][i].clone(),
                }
        return {"state": state, "param_groups": [_adam_group(group)]}

    @torch.no_grad()
    def load_member(self, i: int, state_dict: dict[str, Any]) -> None:
        """Load a single network's ``torch.optim.Adam`` state dict into member ``i`` (the
        learning rate too; every member shares it)."""
        params = self.param_groups[0]["params"]
        saved = state_dict["state"]
        if set(saved) - set(range(len(params))):
            raise ValueError("optimizer state: parameter indices do not match the network")
        for index, s in saved.items():
            p = params[index]
            own = self.state_of(p)
            own["exp_avg"][i].copy_(s["exp_avg"])
            own["exp_avg_sq"][i].copy_(s["exp_avg_sq"])
            (own["step"] if own["step"].dim() == 0 else own["step"][i]).copy_(s["step"])
        self.param_groups[0]["lr"] = float(state_dict["param_groups"][0]["lr"])

    def select_members(self, index: Sequence[int]) -> None:
        """Keep the members ``index`` (call after the parameters' ``select_members``)."""
        idx = list(index)
        self._lists = None  # the state tensors are replaced
        for state in self.state.values():
            for key in ("exp_avg", "exp_avg_sq"):
                state[key] = state[key][idx].clone()
            if state["step"].dim() == 1:
                state["step"] = state["step"][idx].clone()


def _adam_group(group: dict[str, Any]) -> dict[str, Any]:
    """``group`` as ``torch.optim.Adam(fused=True).state_dict()`` writes a parameter group."""
    return {
        "lr": group["lr"],
        "betas": tuple(group["betas"]),
        "eps": group["eps"],
        "weight_decay": 0,
        "amsgrad": False,
        "maximize": False,
        "foreach": None,
        "capturable": False,
        "differentiable": False,
        "fused": True,
        "decoupled_weight_decay": False,
        "params": list(range(len(group["params"]))),
    }
