"""``S`` seeds of one Q-network as one module, derived from the network's own definition.

:class:`EnsembleQNetwork` deep-copies the user's module and swaps its layers for stacked forms
whose tensors carry a leading seed axis: ``nn.Linear`` becomes :class:`StackedLinear` (one
``baddbmm``), ``NoisyLinear`` :class:`StackedNoisyLinear` (``mu + alpha[s] * sigma * eps``), and
any other module holding parameters or buffers :class:`PerMember` (``S`` copies, each run on its
seed's slice: slow but right). Every other ``forward`` is the user's own, run on ``[S, B, ...]``
as on ``[B, ...]``; autograd differentiates it all. :func:`check_seeds_apart` refuses, in one
line naming the module, a forward that mixes the seeds.

Member ``i``'s slice of the state dict is an ordinary network's state dict. Weights are stored
transposed, ``[S, in, out]`` (names ending ``_t``), so autograd's gradient of ``x @ w_t`` comes
in the parameter's own layout, with no copy per step.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import torch
from torch import nn

from uavnav.agents.networks import QNetwork
from uavnav.agents.noisy import NoisyLinear, draw_noise, factorised_noise, noisy_layers


def stacked_linear(x: torch.Tensor, weight_t: torch.Tensor, bias: torch.Tensor | None):
    """Member ``i``'s ``F.linear(x[i], weight_t[i].T, bias[i])`` for every ``i``, one product."""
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
    """``S`` independent :class:`~uavnav.agents.noisy.NoisyLinear` layers: each of its tensors
    with a leading seed axis (``noise_scale`` ``[S]``: each member's ``alpha``)."""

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
        # alpha * eps, computed by the first forward after the noise or alpha changed (derived)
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
    """``S`` networks of one architecture as one module: ``[S, B, obs_dim] -> [S, B, A]``.

    Member ``i`` starts as a copy of ``networks[i]``; :meth:`member_state_dict` and
    :meth:`load_member` read and write it as an ordinary network's state dict.
    """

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
        """Whether :meth:`encode` is more than the identity (the network has an encoder)."""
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
        """Resample member ``i``'s noise from ``generators[i]``, layer by layer in the single
        network's order (each generator sees its single network's stream)."""
        for module in self._noisy():
            module.reset_noise(generators)

    def set_noise_scale(self, alpha: Sequence[float]) -> None:
        """Member ``i``'s noise scale ``alpha[i]`` on every noisy layer."""
        for module in self._noisy():
            module.set_noise_scale(alpha)

    def member_entries(self, i: int) -> dict[str, tuple[torch.Tensor, Callable]]:
        """Each key of a single network's state dict -> (the tensor holding member ``i``'s value,
        the function giving member ``i``'s view of that tensor, or of a tensor shaped like it)."""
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
        """The stacked noisy layers' ``alpha * eps`` is derived: recompute it at the next use."""
        for module in self.module.modules():
            if isinstance(module, StackedNoisyLinear):
                module.stale = True

    def param_owners(self) -> list[tuple[nn.Parameter, int | None]]:
        """Each parameter and the member it belongs to (None: stacked, member ``i`` is ``[i]``)."""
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
        """Keep only the members ``index`` (in that order), in place; stacked parameters stay the
        same objects (so an optimiser keeps them) with new data."""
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
    ``network`` computes for seed 0 what it computes on seed 0's ``[B, F]`` alone (a forward
    mixing the seeds, or reading the stacked axis as its own, does not). ``in_dim`` is the width
    ``from_features`` reads."""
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
