"""One stock ``torch.optim.Adam`` over stacked parameters is each seed's own Adam, and gradient
clipping is per seed."""

from __future__ import annotations

import math

import pytest
import torch

from conftest import network_config, stacked_network
from uavnav.agents.stacked import (
    clip_grad_norm_per_member_,
    load_member_adam_state,
    member_adam_state,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def entries(ens, single, i):
    """Member ``i``'s trained parameters in its single network's order."""
    views = ens.member_entries(i)
    return [views[name] for name, p in single.named_parameters() if p.requires_grad]


def member_grads(ens, i, step):
    """A fixed gradient for member ``i`` at ``step``, as a single network's named tensors."""
    g = torch.Generator().manual_seed(100 * i + step)
    return {
        name: torch.randn(view.shape, generator=g)
        for name, view in ens.member_views(i).items()
        if name in dict(ens._template.named_parameters())
    }


def set_member_grads(ens, grad):
    """Each trained parameter's ``.grad``: member ``i``'s view is ``grad(i, name)``."""
    for i in range(ens.n_members):
        for name, (p, view) in ens.member_entries(i).items():
            if isinstance(p, torch.nn.Parameter) and p.requires_grad:
                if i == 0:
                    p.grad = torch.zeros_like(p)
                view(p.grad).copy_(grad(i, name))


@pytest.mark.parametrize("kind", ["mlp", "improved"])
def test_stacked_adam_is_each_members_own_adam(kind):
    cfg = network_config(kind)
    ens, singles = stacked_network(cfg, [0, 1, 2])
    trained = [p for p in ens.parameters() if p.requires_grad]
    stacked_adam = torch.optim.Adam(trained, lr=1e-2)
    own = [
        torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-2)
        for net in singles
    ]
    for step in range(4):
        for i, net in enumerate(singles):
            grads = member_grads(ens, i, step)
            for name, p in net.named_parameters():
                p.grad = grads[name].clone() if p.requires_grad else None
        set_member_grads(ens, lambda i, name, step=step: member_grads(ens, i, step)[name])
        stacked_adam.step()
        for opt in own:
            opt.step()
    for i, net in enumerate(singles):
        for name, value in net.state_dict().items():
            got = ens.member_state_dict(i)[name]
            assert torch.allclose(got, value, rtol=1e-6, atol=1e-7), f"member {i} {name}"
        # member i's slice of the state is what its own Adam holds, and continues as it does
        state = member_adam_state(stacked_adam, entries(ens, net, i))
        want = own[i].state_dict()["state"]
        assert state["state"].keys() == want.keys()
        for index, s in want.items():
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.allclose(state["state"][index][key], s[key]), f"{index} {key}"
        fresh = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-2)
        fresh.load_state_dict(state)


def test_load_member_adam_state_puts_a_single_state_in_one_members_slice():
    cfg = network_config("mlp")
    ens, singles = stacked_network(cfg, [0, 1])
    net = singles[1]
    single_adam = torch.optim.Adam(net.parameters(), lr=5e-3)
    for p in net.parameters():
        p.grad = torch.full_like(p, 0.5)
    single_adam.step()
    stacked_adam = torch.optim.Adam(ens.parameters(), lr=1e-3)
    load_member_adam_state(stacked_adam, entries(ens, net, 1), single_adam.state_dict())
    assert stacked_adam.param_groups[0]["lr"] == 5e-3
    state = member_adam_state(stacked_adam, entries(ens, net, 1))["state"]
    for index, s in single_adam.state_dict()["state"].items():
        assert torch.equal(state[index]["exp_avg"], s["exp_avg"])
    untouched = member_adam_state(stacked_adam, entries(ens, net, 0))["state"]
    assert all(float(s["exp_avg"].abs().sum()) == 0.0 for s in untouched.values())


def test_clipping_is_per_seed_against_hand_computed_norms():
    """Member 0's gradients (3, 0 | 4) have norm 5, member 1's (0.3, 0.4 | 0) norm 0.5, and a
    per-member parameter adds 12 to member 1: norm sqrt(0.25 + 144) = 12.0104. With
    max_norm 1, member 0 is scaled by 1 / 5 and member 1 by 1 / 12.0104; the owned parameter
    of member 0 (gradient 0) stays 0."""
    w = torch.zeros(2, 2, requires_grad=True)
    b = torch.zeros(2, 1, requires_grad=True)
    own0, own1 = torch.zeros(1, requires_grad=True), torch.zeros(1, requires_grad=True)
    w.grad = torch.tensor([[3.0, 0.0], [0.3, 0.4]])
    b.grad = torch.tensor([[4.0], [0.0]])
    own0.grad, own1.grad = torch.tensor([0.0]), torch.tensor([12.0])
    owners = [(w, None), (b, None), (own0, 0), (own1, 1)]
    norms = clip_grad_norm_per_member_(owners, 2, max_norm=1.0)
    n1 = math.sqrt(0.3**2 + 0.4**2 + 12.0**2)
    assert norms.tolist() == pytest.approx([5.0, n1])
    assert w.grad[0].tolist() == pytest.approx([3 / (5 + 1e-6), 0.0])
    assert b.grad[0].tolist() == pytest.approx([4 / (5 + 1e-6)])
    assert w.grad[1].tolist() == pytest.approx([0.3 / n1, 0.4 / n1])
    assert own1.grad.tolist() == pytest.approx([12 / n1])


def test_a_member_under_the_clip_is_left_alone():
    w = torch.zeros(2, 3, requires_grad=True)
    w.grad = torch.tensor([[1.0, 2.0, 2.0], [30.0, 0.0, 40.0]])  # norms 3 and 50
    norms = clip_grad_norm_per_member_([(w, None)], 2, max_norm=10.0)
    assert norms.tolist() == pytest.approx([3.0, 50.0])
    assert w.grad[0].tolist() == [1.0, 2.0, 2.0], "member 0's norm is under the clip"
    assert w.grad[1].tolist() == pytest.approx([30 / 5.0000001, 0.0, 40 / 5.0000001])


def test_per_seed_clipping_equals_clip_grad_norm_on_each_members_network():
    cfg = network_config("improved")
    ens, singles = stacked_network(cfg, [0, 1])
    set_member_grads(ens, lambda i, name: member_grads(ens, i, 0)[name] * (i + 1))
    clip_grad_norm_per_member_([(p, None) for p in ens.parameters()], 2, max_norm=3.0)
    for i, net in enumerate(singles):
        grads = member_grads(ens, i, 0)
        for name, p in net.named_parameters():
            p.grad = grads[name] * (i + 1) if p.requires_grad else None
        torch.nn.utils.clip_grad_norm_(net.parameters(), 3.0)
        for name, (p, view) in ens.member_entries(i).items():
            if isinstance(p, torch.nn.Parameter) and p.requires_grad:
                want = dict(net.named_parameters())[name].grad
                assert torch.allclose(view(p.grad), want, rtol=1e-5, atol=1e-7), f"{i} {name}"
