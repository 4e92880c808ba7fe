"""Per-seed views of a stock ``torch.optim.Adam`` over stacked parameters, and per-seed
gradient clipping.

Adam is elementwise, so one Adam over ``[S, ...]`` tensors is ``S`` Adams over their slices (all
seeds take every update, so they share the step count). A member's slice of its state is what
``torch.optim.Adam.state_dict()`` of that seed's own network holds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch

#: a parameter as the optimiser sees it, and the function giving a member's view of it (or of
#: its state tensors, shaped alike): ``EnsembleQNetwork.member_entries``
Entry = tuple[torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]
MOMENTS = ("exp_avg", "exp_avg_sq")


def member_adam_state(optimizer: torch.optim.Adam, entries: Sequence[Entry]) -> dict[str, Any]:
    """A member's state as ``torch.optim.Adam(...).state_dict()`` of its own network, whose
    trained parameters are ``entries`` (the member's, in the network's order)."""
    state = {}
    for index, (p, view) in enumerate(entries):
        if s := optimizer.state.get(p):
            state[index] = {"step": s["step"].clone()}
            for key in MOMENTS:
                state[index][key] = view(s[key]).clone(memory_format=torch.contiguous_format)
    group = {k: v for k, v in optimizer.param_groups[0].items() if k != "params"}
    return {"state": state, "param_groups": [{**group, "params": list(range(len(entries)))}]}


@torch.no_grad()
def load_member_adam_state(
    optimizer: torch.optim.Adam, entries: Sequence[Entry], saved: dict[str, Any]
) -> None:
    """Load a single network's Adam state dict into the member whose ``entries`` these are
    (the lr too: it is shared)."""
    if set(saved["state"]) - set(range(len(entries))):
        raise ValueError("optimizer state: parameter indices do not match the network")
    for index, s in saved["state"].items():
        p, view = entries[index]
        own = optimizer.state[p]
        if not own:  # created as Adam.step creates it
            fused = optimizer.param_groups[0].get("fused")
            device = p.device if fused else torch.device("cpu")
            own["step"] = torch.zeros((), dtype=torch.float32, device=device)
            for key in MOMENTS:
                own[key] = torch.zeros_like(p, memory_format=torch.preserve_format)
        for key in MOMENTS:
            view(own[key]).copy_(s[key])
        own["step"].copy_(s["step"])
    optimizer.param_groups[0]["lr"] = float(saved["param_groups"][0]["lr"])


def select_adam_members(optimizer: torch.optim.Adam, stacked: Sequence[torch.Tensor], index):
    """Keep the members ``index`` of the state of the ``stacked`` parameters."""
    for p in stacked:
        if state := optimizer.state.get(p):
            for key in MOMENTS:
                state[key] = state[key][list(index)].clone()


@torch.no_grad()
def clip_grad_norm_per_member_(
    owners: Sequence[tuple[torch.Tensor, int | None]], n_members: int, max_norm: float
) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` for each member separately; returns the ``[S]`` norms.

    ``owners``: each parameter and its member (None: stacked, member ``i``'s share is ``[i]``).
    Member ``i``'s gradients are scaled by ``min(max_norm / (norm_i + 1e-6), 1)``, ``norm_i``
    the 2-norm of all of them.
    """
    stacked = [p.grad for p, k in owners if k is None and p.grad is not None]
    own = [(p.grad, k) for p, k in owners if k is not None and p.grad is not None]
    if not stacked and not own:
        return torch.zeros(n_members)
    device = (stacked or [g for g, _ in own])[0].device
    square = torch.zeros(n_members, device=device)
    if stacked:
        norms = torch.stack([g.reshape(n_members, -1).norm(dim=1) for g in stacked], dim=1)
        square = square + norms.square().sum(dim=1)
    for g, k in own:
        square[k] += g.square().sum()
    total = square.sqrt()
    scale = (max_norm / (total + 1e-6)).clamp(max=1.0)
    if bool((scale < 1.0).any()):  # multiplying by 1 changes nothing: skip it
        for g in stacked:
            g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
        for g, k in own:
            g.mul_(scale[k])
    return total
