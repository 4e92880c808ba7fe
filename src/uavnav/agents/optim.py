"""Adam's fused update without its per-call Python bookkeeping (a training-step speed-up).

``torch.optim.Adam(fused=True).step()`` spends about 150 us a call on Python work (step hooks,
a profiler scope, ``_init_group`` walking every parameter's state, grouping the tensors by
device and dtype) around a kernel that updates the SPEC 3 networks' ~80k parameters in about
15 us; with one gradient step per env step that bookkeeping was ~5% of a training run.
:func:`fused_adam_update` issues exactly the two ops ``torch.optim.adam._fused_adam`` issues
for one device's tensors (count the step, then ``torch._fused_adam_``), so the numbers are
Adam's, bit for bit (``tests/test_optim.py`` checks it against ``torch.optim.Adam``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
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
    (:func:`share_steps`): one ``add_`` counts them all (``_foreach_add_`` takes one op per
    tensor on CPU, ~3.5 us each)."""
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
        state["step"] = torch.zeros(step_shape, dtype=torch.float32)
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


@torch.no_grad()
def clip_grad_norm(grads: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``nn.utils.clip_grad_norm_(params, max_norm, foreach=True)`` for the gradients ``grads``
    of one device and dtype: the same four ops (per-tensor norms, their norm, the clamped
    coefficient, one fused multiply), without its per-call grouping of the tensors, and
    without the multiply when the coefficient is 1. Returns the total norm."""
    norms = torch._foreach_norm(grads, 2.0)
    total = torch.linalg.vector_norm(torch.stack(norms), 2.0)
    if total.dtype != torch.float32 or total.device.type != "cpu":  # torch's ops, no sync
        torch._foreach_mul_(grads, torch.clamp(float(max_norm) / (total + 1e-6), max=1.0))
        return total
    # torch's float32 scalar ops as NumPy float32 scalars, without four dispatches:
    # (total + 1e-6).reciprocal() * max_norm (Tensor.__rtruediv__), clamped (NaN stays NaN)
    one = np.float32(1.0)
    coef = np.minimum(
        one / (np.float32(total.item()) + np.float32(1e-6)) * np.float32(max_norm), one
    )
    if coef != 1.0:  # x * 1.0 is x, bit for bit: an unclipped step skips the pass
        torch._foreach_mul_(grads, float(coef))
    return total


def set_grads_to_none(optimizer: torch.optim.Optimizer, set_to_none: bool = True) -> None:
    """``optimizer.zero_grad(set_to_none)``: the same effect, without ``Optimizer.zero_grad``'s
    profiler scope and hook lookups (~40 us a call, once per gradient step)."""
    if not set_to_none:
        torch.optim.Optimizer.zero_grad(optimizer, set_to_none=False)
        return
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None


class LeanAdam(torch.optim.Adam):
    """``torch.optim.Adam(fused=True)`` with :meth:`update`: the same step, minus the overhead.

    :meth:`update` runs Adam's own :meth:`step` the first time (it creates the state) and after
    :meth:`load_state_dict`; from then on it hands the cached per-parameter lists straight to
    :func:`fused_adam_update`. The learning rate is read from ``param_groups[0]`` at every call,
    so schedulers work as with ``step``. ``state_dict``, ``load_state_dict`` and ``step`` are
    Adam's: a checkpoint is an ordinary ``torch.optim.Adam`` checkpoint.

    Supports one parameter group whose parameters all get a gradient every step (otherwise
    :meth:`update` falls back to :meth:`step`, which skips parameters without one).
    """

    def __init__(
        self,
        params,
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__(params, lr=lr, betas=betas, eps=eps, fused=True)
        if len(self.param_groups) != 1:
            raise ValueError("LeanAdam: takes one parameter group")
        self._lists: tuple[list[torch.Tensor], ...] | None = None
        self._counter: torch.Tensor | None = None  # every step count's base (share_steps)

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None  # the state tensors were replaced

    def zero_grad(self, set_to_none: bool = True) -> None:
        set_grads_to_none(self, set_to_none)

    def state_of(self, p: torch.Tensor) -> dict[str, torch.Tensor]:
        """``p``'s state, created (as :meth:`step` creates it) if it has none yet."""
        return init_adam_state(self.state[p], p)

    @torch.no_grad()
    def update(self) -> None:
        """One Adam step on the current gradients (``step()``'s numbers, faster)."""
        group = self.param_groups[0]
        params = group["params"]
        grads = [p.grad for p in params]
        if self._lists is None or any(g is None for g in grads):
            self.step()
            if all(p in self.state for p in params):
                states = [self.state[p] for p in params]
                self._counter = share_steps(states)
                self._lists = tuple(
                    [s[key] for s in states] for key in ("exp_avg", "exp_avg_sq", "step")
                )
            return
        group_update(group, params, grads, *self._lists, self._counter)
