"""``S`` seeds of one Q-network as one module, derived from the network's own definition, and each
seed's view of a stock ``torch.optim.Adam`` over it. Imports :mod:`.networks`, :mod:`.noisy`.

:class:`EnsembleQNetwork` deep-copies the user's module and swaps its layers for stacked forms
with a leading seed axis: ``nn.Linear`` -> :class:`StackedLinear` (one ``baddbmm``),
``NoisyLinear`` -> :class:`StackedNoisyLinear`, any other module holding its own tensors ->
:class:`PerMember` (``S`` copies, each run on its seed's slice). Every other ``forward`` is the
user's, run on ``[S, B, ...]``; autograd differentiates it all, and :func:`check_seeds_apart`
refuses a forward that mixes the seeds. Member ``i``'s slice of the state is an ordinary
network's state dict. Weights are stored ``[S, in, out]`` (names ending ``_t``), so autograd's
gradient of ``x @ w_t`` comes in the parameter's own layout.

Adam is elementwise, so one Adam over ``[S, ...]`` tensors is ``S`` Adams over their slices (all
seeds take every update and share the step count); gradient clipping is per seed.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

from uavnav.agents.networks import QNetwork
from uavnav.agents.noisy import NoisyLinear, draw_noise, factorised_noise, noisy_layers

#: a tensor holding a member's value, and the function giving the member's view of it (or of a
#: tensor shaped like it, such as its Adam moments)
Entry = tuple[torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]
MOMENTS = ("exp_avg", "exp_avg_sq")


def stacked_linear(x: torch.Tensor, weight_t: torch.Tensor, bias: torch.Tensor | None):
    """``F.linear(x[i], weight_t[i].T, bias[i])`` for every member ``i``, one product."""
    flat = x.reshape(x.shape[0], -1, x.shape[-1])  # [S, rows, in]
    if bias is None:
        out = torch.bmm(flat, weight_t)
    else:
        out = torch.baddbmm(bias.unsqueeze(1), flat, weight_t)
    return out.reshape(*x.shape[:-1], weight_t.shape[2])


class StackedLinear(nn.Module):
    """``S`` independent ``nn.Linear`` layers: ``x [S, ..., in] -> [S, ..., out]``."""

    def __init__(self, n_members: int, in_features: int, out_features: int, bias: bool = True):
        super().__init__()
        self.weight_t = nn.Parameter(torch.zeros(n_members, in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(n_members, out_features)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return stacked_linear(x, self.weight_t, self.bias)


class StackedNoisyLinear(nn.Module):
    """``S`` independent :class:`NoisyLinear` layers (``noise_scale[i]``: member ``i``'s alpha)."""

    def __init__(self, n_members: int, in_features: int, out_features: int):
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        s, weight = n_members, (n_members, in_features, out_features)
        self.weight_mu_t = nn.Parameter(torch.zeros(weight))
        self.weight_sigma_t = nn.Parameter(torch.zeros(weight))
        self.bias_mu = nn.Parameter(torch.zeros(s, out_features))
        self.bias_sigma = nn.Parameter(torch.zeros(s, out_features))
        self.register_buffer("eps_in", torch.zeros(s, in_features))
        self.register_buffer("eps_out", torch.zeros(s, out_features))
        self.register_buffer("weight_epsilon_t", torch.zeros(weight))
        self.register_buffer("bias_epsilon", torch.zeros(s, out_features))
        self.register_buffer("noise_scale", torch.ones(s))
        # alpha * eps, recomputed by the first forward after the noise or alpha changed
        self.register_buffer("weight_noise_t", torch.zeros(weight), persistent=False)
        self.register_buffer("bias_noise", torch.zeros(s, out_features), persistent=False)
        self.stale = True

    @torch.no_grad()
    def reset_noise(self, generators: Sequence[torch.Generator | None]) -> None:
        """Member ``i``'s ``NoisyLinear.reset_noise(generators[i])``."""
        for i, generator in enumerate(generators):
            device = generator.device if generator is not None else self.eps_in.device
            eps_in, eps_out = draw_noise(self.in_features, self.out_features, generator, device)
            self.eps_in[i], self.eps_out[i] = eps_in, eps_out
        weight_epsilon, self.bias_epsilon[:] = factorised_noise(self.eps_in, self.eps_out)
        self.weight_epsilon_t.copy_(weight_epsilon.transpose(1, 2))
        self.stale = True

    @torch.no_grad()
    def set_noise_scale(self, alpha: Sequence[float]) -> None:
        self.noise_scale.copy_(torch.tensor([float(a) for a in alpha]))
        self.stale = True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return stacked_linear(x, self.weight_mu_t, self.bias_mu)
        if self.stale:
            with torch.no_grad():
                scale = self.noise_scale.view(-1, 1, 1)
                torch.mul(self.weight_epsilon_t, scale, out=self.weight_noise_t)
                torch.mul(self.bias_epsilon, scale[:, 0], out=self.bias_noise)
            self.stale = False
        weight = torch.addcmul(self.weight_mu_t, self.weight_sigma_t, self.weight_noise_t)
        bias = torch.addcmul(self.bias_mu, self.bias_sigma, self.bias_noise)
        return stacked_linear(x, weight, bias)


class PerMember(nn.Module):
    """A module the stacker does not know, as ``S`` copies each run on its own seed's slice."""

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def _each(self, method: str, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([getattr(m, method)(x[i]) for i, m in enumerate(self.members)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._each("forward", x)

    def encode(self, x: torch.Tensor) -> torch.Tensor:  # a whole network wrapped
        return self._each("encode", x)

    def from_features(self, x: torch.Tensor) -> torch.Tensor:
        return self._each("from_features", x)

    def reset_noise(self, generators: Sequence[torch.Generator | None]) -> None:
        for member, generator in zip(self.members, generators, strict=True):
            for layer in noisy_layers(member):  # in the single network's order
                layer.reset_noise(generator)

    def set_noise_scale(self, alpha: Sequence[float]) -> None:
        for member, a in zip(self.members, alpha, strict=True):
            for layer in noisy_layers(member):
                layer.set_noise_scale(a)


STACKED = (StackedLinear, StackedNoisyLinear)


def _stacked_form(module: nn.Module, n_members: int) -> nn.Module:
    """``module`` (changed in place) with every layer swapped for its stacked form."""
    if type(module) is nn.Linear:
        bias = module.bias is not None
        layer = StackedLinear(n_members, module.in_features, module.out_features, bias)
    elif type(module) is NoisyLinear:
        layer = StackedNoisyLinear(n_members, module.in_features, module.out_features)
    elif any("." not in key for key in module.state_dict(keep_vars=True)):  # its own state
        layer = PerMember([copy.deepcopy(module) for _ in range(n_members)])
    else:
        for name, child in module.named_children():
            setattr(module, name, _stacked_form(child, n_members))
        return module
    return layer.train(module.training)


class EnsembleQNetwork(nn.Module):
    """``S`` networks of one architecture as one module: ``[S, B, obs_dim] -> [S, B, A]``;
    member ``i`` starts as a copy of ``networks[i]``."""

    def __init__(self, networks: Sequence[QNetwork]) -> None:
        super().__init__()
        self.n_members = len(networks)
        # a single network for member(), kept out of the module tree (no parameters of ours)
        self.__dict__["_template"] = copy.deepcopy(networks[0]).cpu()
        self.module = _stacked_form(copy.deepcopy(networks[0]), self.n_members)
        entries = self.member_entries(0)
        for name, param in self._template.named_parameters():
            entries[name][0].requires_grad_(param.requires_grad)  # frozen sigmas stay frozen
        for i, net in enumerate(networks):
            self.load_member(i, net.state_dict())

    @property
    def encodes(self) -> bool:
        """Whether :meth:`encode` is more than the identity."""
        return type(self._template).encode is not QNetwork.encode

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.module.encode(obs)

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        return self.module.from_features(features)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.module(obs)

    def _noisy(self) -> list[StackedNoisyLinear | PerMember]:
        """The modules holding noise, in the single network's order."""
        return [
            m
            for m in self.module.modules()
            if isinstance(m, StackedNoisyLinear) or (isinstance(m, PerMember) and noisy_layers(m))
        ]

    def reset_noise(self, generators: Sequence[torch.Generator | None]) -> None:
        """Resample member ``i``'s noise from ``generators[i]`` in the single network's order."""
        for module in self._noisy():
            module.reset_noise(generators)

    def set_noise_scale(self, alpha: Sequence[float]) -> None:
        for module in self._noisy():
            module.set_noise_scale(alpha)

    def member_entries(self, i: int) -> dict[str, Entry]:
        """Each key of a single network's state dict -> member ``i``'s :data:`Entry`."""
        entries = {}
        for name, module in self.module.named_modules():
            prefix = f"{name}." if name else ""
            if isinstance(module, STACKED):
                for key, value in module.state_dict(keep_vars=True).items():
                    if key.endswith("_t"):  # stored [S, in, out]
                        entries[prefix + key[:-2]] = (value, lambda t, i=i: t[i].t())
                    else:
                        entries[prefix + key] = (value, lambda t, i=i: t[i])
            elif isinstance(module, PerMember):
                for key, value in module.members[i].state_dict(keep_vars=True).items():
                    entries[prefix + key] = (value, lambda t: t)
        return entries

    def member_views(self, i: int) -> dict[str, torch.Tensor]:
        """Member ``i``'s state dict as views of this network's tensors."""
        return {key: view(t) for key, (t, view) in self.member_entries(i).items()}

    def member_state_dict(self, i: int) -> dict[str, torch.Tensor]:
        """Member ``i``'s state dict: an ordinary network's (contiguous copies)."""
        views = self.member_views(i).items()
        return {k: v.detach().clone(memory_format=torch.contiguous_format) for k, v in views}

    def member(self, i: int) -> QNetwork:
        """Member ``i`` as an ordinary network (a copy), in this ensemble's train/eval mode."""
        net = copy.deepcopy(self._template)
        net.load_state_dict(self.member_state_dict(i))
        return net.train(self.training)

    @torch.no_grad()
    def load_member(self, i: int, state: dict[str, torch.Tensor]) -> None:
        """Copy an ordinary network's state dict into member ``i``."""
        views = self.member_views(i)
        if set(state) != set(views):
            missing, extra = sorted(set(views) - set(state)), sorted(set(state) - set(views))
            raise ValueError(f"load_member: keys differ (missing {missing}, unexpected {extra})")
        for key, value in state.items():
            if views[key].shape != value.shape:
                raise ValueError(
                    f"load_member: {key} has shape {tuple(value.shape)}, "
                    f"expected {tuple(views[key].shape)}"
                )
            views[key].copy_(value)
        self._mark_stale()

    def _mark_stale(self) -> None:
        for module in self.module.modules():
            if isinstance(module, StackedNoisyLinear):
                module.stale = True

    def param_owners(self) -> list[tuple[nn.Parameter, int | None]]:
        """Each parameter and its member (None: stacked, member ``i``'s share is ``[i]``)."""
        owners: list[tuple[nn.Parameter, int | None]] = []
        for module in self.module.modules():
            if isinstance(module, STACKED):
                owners += [(p, None) for p in module.parameters()]
            elif isinstance(module, PerMember):
                for i, member in enumerate(module.members):
                    owners += [(p, i) for p in member.parameters()]
        return owners

    @torch.no_grad()
    def select_members(self, index: Sequence[int]) -> None:
        """Keep only the members ``index`` (in that order); stacked parameters stay the same
        objects (so an optimiser keeps them) with new data."""
        idx = [int(i) for i in index]
        rows = torch.tensor(idx, dtype=torch.long)
        for module in list(self.module.modules()):
            if isinstance(module, STACKED):
                for param in module.parameters(recurse=False):
                    param.data = param.data[rows.to(param.device)].clone()
                    param.grad = None
                for name, buf in list(module.named_buffers(recurse=False)):
                    setattr(module, name, buf[rows.to(buf.device)].clone())
            elif isinstance(module, PerMember):
                module.members = nn.ModuleList([module.members[i] for i in idx])
        self.n_members = len(idx)
        self._mark_stale()


def member_adam_state(optimizer: torch.optim.Adam, entries: Sequence[Entry]) -> dict[str, Any]:
    """A member's state as ``torch.optim.Adam(...).state_dict()`` of its own network, whose
    trained parameters are ``entries`` (in the network's order)."""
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
    """Load a single network's Adam state dict into the member of ``entries`` (and the shared
    lr)."""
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
    """``torch.nn.utils.clip_grad_norm_`` for each member alone (``owners``: as
    :meth:`EnsembleQNetwork.param_owners`); returns the ``[S]`` norms. Member ``i``'s gradients
    are scaled by ``min(max_norm / (norm_i + 1e-6), 1)``."""
    stacked = [p.grad for p, k in owners if k is None and p.grad is not None]
    own = [(p.grad, k) for p, k in owners if k is not None and p.grad is not None]
    if not stacked and not own:
        return torch.zeros(n_members)
    square = torch.zeros(n_members, device=(stacked or [g for g, _ in own])[0].device)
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


def _record(net: nn.Module, run) -> tuple[list[tuple[str, object]], str | None, Exception | None]:
    """``run()`` with every submodule's output recorded in call order; on an error, the
    innermost module running when it was raised."""
    calls: list[tuple[str, object]] = []
    active: list[str] = []
    hooks = []

    def done(name: str, out: object) -> None:  # a forward hook returning None keeps the output
        active.pop()
        calls.append((name, out))

    for name, module in net.named_modules():
        label = name or type(module).__name__
        hooks.append(module.register_forward_pre_hook(lambda m, a, n=label: active.append(n)))
        hooks.append(module.register_forward_hook(lambda m, a, out, n=label: done(n, out)))
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)  # the same dropout masks (say) in every run
            run()
        return calls, None, None
    except Exception as exc:  # noqa: BLE001  (any failure of the user's forward is reported)
        return calls, active[-1] if active else type(net).__name__, exc
    finally:
        for hook in hooks:
            hook.remove()


@torch.no_grad()
def check_seeds_apart(network: QNetwork, in_dim: int) -> None:
    """Stop with one line naming the module unless every module of a 2-seed stack of
    ``network`` computes for seed 0 what it computes on seed 0's ``[B, F]`` alone (``in_dim``:
    the width ``from_features`` reads)."""
    stack = EnsembleQNetwork([network, network]).train(network.training)
    # a fixed input, different for each seed: varied values in [-1, 1], no random draws
    x = torch.sin(torch.arange(2 * 4 * in_dim, dtype=torch.float32) * 0.7853).reshape(2, 4, -1)
    single, failed, exc = _record(network, lambda: network.from_features(x[0]))
    if exc is not None:
        raise ValueError(f"agent.network: {failed} fails on a batch [B, {in_dim}]: {exc}")
    stacked, failed, exc = _record(stack.module, lambda: stack.from_features(x))
    want = dict(reversed(single))  # each module's first call
    why = f"it fails on [S, B, F]: {type(exc).__name__}" if exc is not None else None
    for name, out in stacked:
        ref = want.get(name)
        if isinstance(out, torch.Tensor) and isinstance(ref, torch.Tensor):
            if out[0].shape != ref.shape or not torch.allclose(out[0], ref, rtol=1e-4, atol=1e-5):
                failed, why = name, "seed 0's output is not its [B, F] output"
                break
    if why is not None:
        raise ValueError(
            f"agent.network: {failed} mixes the stacked seeds ({why}); its forward must act on "
            "each row [..., F] alone, as on [B, F]"
        )
