"""uavnav.agents.optim: fused_adam_update and EnsembleAdam give torch.optim.Adam(fused=True)'s
numbers bit for bit (EnsembleAdam per member), and clip_grad_norm_per_member_ is
torch.nn.utils.clip_grad_norm_ per member."""

import pytest
import torch

from conftest import network_config, stacked_network
from uavnav.agents.optim import (
    EnsembleAdam,
    clip_grad_norm_per_member_,
    fused_adam_update,
    group_update,
    init_adam_state,
    share_steps,
)


def _params(seed: int) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    shapes = [(128, 251), (128,), (5, 128), (5,)]  # a 5-element tensor: the kernel's scalar tail
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]


def _grads(step: int, params) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(1000 + step)
    return [torch.randn(p.shape, generator=g) * 10.0 ** (-(step % 4)) for p in params]


def _lr(step: int) -> float:
    return 3e-3 * min(1.0, (step + 1) / 5)  # the LambdaLR below


def _torch_adam(n_steps: int):
    params = _params(0)
    opt = torch.optim.Adam(params, lr=3e-3, fused=True)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / 5))
    for step in range(n_steps):
        for p, grad in zip(params, _grads(step, params), strict=True):
            p.grad = grad
        opt.step()
        sched.step()
    return params, opt


@pytest.mark.parametrize("shared", [False, True], ids=["own_steps", "shared_counter"])
def test_fused_adam_update_equals_fused_adam_step_bit_for_bit(shared):
    params = _params(0)
    states = [init_adam_state({}, p) for p in params]
    counter = share_steps(states) if shared else None
    for step in range(12):
        fused_adam_update(
            params,
            _grads(step, params),
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [s["step"] for s in states],
            _lr(step),
            (0.9, 0.999),
            1e-8,
            counter,
        )
    ref, ref_opt = _torch_adam(12)
    for a, b in zip(params, ref, strict=True):
        assert torch.equal(a, b)
    for k, state in ref_opt.state_dict()["state"].items():
        for name, value in state.items():
            assert torch.equal(states[k][name], value), name
    assert [float(s["step"]) for s in states] == [12.0] * len(params)


def test_group_update_reads_the_parameter_group():
    params, ref = _params(0), _params(0)
    group = {"lr": 1e-2, "betas": (0.8, 0.99), "eps": 1e-6}
    states = [init_adam_state({}, p) for p in params]
    opt = torch.optim.Adam(ref, lr=1e-2, betas=(0.8, 0.99), eps=1e-6, fused=True)
    for step in range(3):
        grads = _grads(step, params)
        group_update(
            group,
            params,
            grads,
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [s["step"] for s in states],
        )
        for p, g in zip(ref, grads, strict=True):
            p.grad = g.clone()
        opt.step()
    assert all(torch.equal(a, b) for a, b in zip(params, ref, strict=True))


def test_init_adam_state_is_adams_and_leaves_a_filled_state_alone():
    p = torch.nn.Parameter(torch.randn(4, 3))
    opt = torch.optim.Adam([p], lr=1e-3, fused=True)
    p.grad = torch.zeros_like(p)
    opt.step()
    want = opt.state[p]
    state = init_adam_state({}, p)
    assert state["step"].dtype == want["step"].dtype == torch.float32
    assert state["step"].shape == want["step"].shape == ()
    assert float(state["step"]) == 0.0
    for key in ("exp_avg", "exp_avg_sq"):
        assert state[key].shape == p.shape and not state[key].any()
    stacked = init_adam_state({}, p, step_shape=(4,))
    assert stacked["step"].shape == (4,)
    filled = {"step": torch.tensor(3.0), "exp_avg": p, "exp_avg_sq": p}
    assert init_adam_state(filled, p) is filled and float(filled["step"]) == 3.0


def test_share_steps_makes_every_step_a_view_of_one_counter():
    states = [{"step": torch.tensor(float(k))} for k in range(3)]
    states.append({"step": torch.tensor([4.0, 5.0])})  # a per-member count
    counter = share_steps(states)
    assert counter.tolist() == [0.0, 1.0, 2.0, 4.0, 5.0]
    assert len({s["step"].untyped_storage().data_ptr() for s in states}) == 1  # one add_
    assert [s["step"].shape for s in states] == [(), (), (), (2,)]
    counter.add_(1)
    assert [s["step"].tolist() for s in states] == [1.0, 2.0, 3.0, [5.0, 6.0]]
    assert share_steps([{"step": torch.tensor(1.0, dtype=torch.float64)}]) is None
    assert share_steps([]) is None


# ---------------------------------------------------------------- EnsembleAdam


def _stacked(seed: int, n_members: int = 3) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    # aligned, and per-member slices (the 5 actions' head bias: not whole SIMD blocks)
    shapes = [(n_members, 128, 64), (n_members, 5), (n_members, 5, 128), (n_members, 128)]
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]


def _members(stacked, i):
    return [torch.nn.Parameter(p.detach()[i].clone()) for p in stacked]


def _schedule(opt):
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / 5))


def test_ensemble_adam_update_equals_its_step_through_member_selection():
    """EnsembleAdam.update (cached lists, no wrappers) against EnsembleAdam.step, bit for bit,
    including after select_members replaced the state (the cache must be rebuilt)."""
    a, b = _stacked(0), _stacked(0)
    opt_a, opt_b = EnsembleAdam(a, lr=3e-3), EnsembleAdam(b, lr=3e-3)
    sched_a, sched_b = _schedule(opt_a), _schedule(opt_b)
    for step in range(10):
        if step == 6:  # drop member 1, as train_seeds does when a seed finishes
            for params, opt in ((a, opt_a), (b, opt_b)):
                for p in params:
                    p.data = p.data[[0, 2]].clone()
                opt.select_members([0, 2])
        for p, q, grad in zip(a, b, _grads(step, a), strict=True):
            p.grad, q.grad = grad.clone(), grad.clone()
        opt_a.update()
        opt_b.step()
        sched_a.step()
        sched_b.step()
        for p, q in zip(a, b, strict=True):
            assert torch.equal(p, q), step
        opt_a.zero_grad()
        assert all(p.grad is None for p in a)


def test_ensemble_adam_members_equal_torch_adam_bit_for_bit():
    """Each member of an EnsembleAdam step is ``torch.optim.Adam(fused=True)`` on that member's
    own tensors, bit for bit: moments and step counts too, through member selection."""
    stacked = _stacked(0)
    ens = EnsembleAdam(stacked, lr=3e-3)
    sched = _schedule(ens)
    singles = [_members(stacked, i) for i in range(3)]
    opts = [torch.optim.Adam(s, lr=3e-3, fused=True) for s in singles]
    scheds = [_schedule(o) for o in opts]
    kept = [0, 1, 2]
    for step in range(10):
        if step == 6:  # member 1 leaves
            for p in stacked:
                p.data = p.data[[0, 2]].clone()
            ens.select_members([0, 2])
            kept = [0, 2]
        grads = _grads(step, stacked)
        for p, g in zip(stacked, grads, strict=True):
            p.grad = g.clone()
        for j, m in enumerate(kept):
            for q, g in zip(singles[m], grads, strict=True):
                q.grad = g[j].clone()
            opts[m].step()
            scheds[m].step()
        ens.update()
        sched.step()
        for j, m in enumerate(kept):
            for p, q in zip(stacked, singles[m], strict=True):
                assert torch.equal(p[j], q), (step, m)
    for j, m in enumerate(kept):
        got, want = ens.member_state_dict(j)["state"], opts[m].state_dict()["state"]
        assert got.keys() == want.keys()
        for k, state in want.items():
            for name, value in state.items():
                assert torch.equal(got[k][name], value), (m, k, name)


def test_member_state_dict_continues_in_torch_adam_and_load_member_round_trips():
    stacked = _stacked(0)
    ens = EnsembleAdam(stacked, lr=3e-3)
    for step in range(3):
        for p, g in zip(stacked, _grads(step, stacked), strict=True):
            p.grad = g
        ens.update()
    # member 1's state in torch Adam's own format, loaded into torch Adam over its own tensors
    state = ens.member_state_dict(1)
    single = _members(stacked, 1)
    ref = torch.optim.Adam(single, lr=1.0, fused=True)  # the state's lr replaces this one
    ref.load_state_dict(state)
    assert state["param_groups"] == ref.state_dict()["param_groups"]
    assert ref.param_groups[0]["lr"] == 3e-3
    grads = _grads(3, stacked)
    for p, g in zip(stacked, grads, strict=True):
        p.grad = g.clone()
    for q, g in zip(single, grads, strict=True):
        q.grad = g[1].clone()
    ens.update()
    ref.step()
    for p, q in zip(stacked, single, strict=True):
        assert torch.equal(p[1], q)

    # torch Adam's state dict into member 0 of another ensemble: it reads back unchanged, and
    # the member continues as torch Adam does
    other = [torch.nn.Parameter(p.detach().clone()) for p in _stacked(5)]
    with torch.no_grad():
        for p, q in zip(other, single, strict=True):
            p[0] = q
    ens2 = EnsembleAdam(other, lr=1e-4)
    saved = ref.state_dict()
    ens2.load_member(0, saved)
    assert ens2.param_groups[0]["lr"] == 3e-3
    back = ens2.member_state_dict(0)
    assert back["param_groups"] == saved["param_groups"]
    assert back["state"].keys() == saved["state"].keys()
    for k, s in saved["state"].items():
        for name, value in s.items():
            assert torch.equal(back["state"][k][name], value), (k, name)
    for step in (4, 5):
        grads = _grads(step, other)
        for p, g in zip(other, grads, strict=True):
            p.grad = g.clone()
        for q, g in zip(single, grads, strict=True):
            q.grad = g[0].clone()
        ens2.update()
        ref.step()
        for p, q in zip(other, single, strict=True):
            assert torch.equal(p[0], q)
    with pytest.raises(ValueError, match="parameter indices"):
        ens2.load_member(
            0, {"state": {9: saved["state"][0]}, "param_groups": saved["param_groups"]}
        )


def test_ensemble_adam_checkpoint_resumes_bit_for_bit(tmp_path):
    """The step counts share one tensor after the first update; a saved state dict loads
    into a fresh EnsembleAdam that continues exactly (counts included)."""
    params = _stacked(0)
    opt = EnsembleAdam(params, lr=3e-3)
    for step in range(4):
        for p, g in zip(params, _grads(step, params), strict=True):
            p.grad = g
        opt.update()
    steps = [opt.state[p]["step"] for p in params]
    assert len({t.untyped_storage().data_ptr() for t in steps}) == 1  # one add_ counts all
    assert [t.tolist() for t in steps] == [4.0, [4.0] * 3, 4.0, 4.0]
    torch.save(opt.state_dict(), tmp_path / "adam.pt")
    fresh_params = [torch.nn.Parameter(p.detach().clone()) for p in params]
    fresh = EnsembleAdam(fresh_params, lr=3e-3)
    fresh.load_state_dict(torch.load(tmp_path / "adam.pt", weights_only=True))
    for step in (4, 5):
        for a, b, g in zip(fresh_params, params, _grads(step, params), strict=True):
            a.grad, b.grad = g, g.clone()
        fresh.update()
        opt.update()
    for a, b in zip(fresh_params, params, strict=True):
        assert torch.equal(a, b)
    assert [fresh.state[p]["step"].tolist() for p in fresh_params] == [6.0, [6.0] * 3, 6.0, 6.0]


def test_a_parameter_without_gradient_is_skipped_as_adam_skips_it():
    params = _stacked(0)
    opt = EnsembleAdam(params, lr=1e-2)
    for p in params:
        p.grad = torch.ones_like(p)
    opt.update()
    frozen, moving = params[0].detach().clone(), params[1].detach().clone()
    params[0].grad = None
    opt.update()  # falls back to step, which skips it
    assert torch.equal(params[0], frozen)
    assert not torch.equal(params[1], moving)
    with pytest.raises(ValueError, match="closures"):
        opt.step(lambda: 0.0)
    opt.zero_grad(set_to_none=False)
    assert all(p.grad is None or not p.grad.any() for p in params)
    opt.zero_grad()
    assert all(p.grad is None for p in params)


# ---------------------------------------------------------------- gradient clipping


def _same(a, b):
    """Equal, bit for bit, NaNs in the same places."""
    return torch.equal(torch.nan_to_num(a, nan=7.0), torch.nan_to_num(b, nan=7.0)) and bool(
        (a.isnan() == b.isnan()).all()
    )


def test_per_member_clipping_equals_torch_clip_grad_norm_bit_for_bit():
    """Members below, above and at the threshold (where the coefficient rounds to 1 or just
    under), across magnitudes, and a NaN gradient: each member's norm and gradients are
    ``clip_grad_norm_``'s of its own tensors."""
    gen = torch.Generator().manual_seed(0)
    shapes = ((7, 3), (5,), (2, 2))
    unit = [torch.randn(shape, generator=gen) for shape in shapes]
    norm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in unit])))
    scales = [0.01, 100.0, float("nan")] + [10.0**k for k in range(-4, 5)]
    scales += [1.5 / norm * (1 + d) for d in (-1e-6, -1e-7, 0.0, 1e-7, 1e-6)]
    n = len(scales)
    params = [torch.nn.Parameter(torch.zeros(n, *s)) for s in shapes]
    for p, g in zip(params, unit, strict=True):
        p.grad = torch.stack([g * s for s in scales])
    grads = [p.grad.clone() for p in params]
    norms = clip_grad_norm_per_member_(params, 1.5)
    assert norms.shape == (n,)
    for i in range(n):
        single = [torch.nn.Parameter(torch.zeros(s)) for s in shapes]
        for q, g in zip(single, grads, strict=True):
            q.grad = g[i].clone()
        want = torch.nn.utils.clip_grad_norm_(single, 1.5, foreach=True)
        assert _same(norms[i], want), scales[i]
        for p, q in zip(params, single, strict=True):
            assert _same(p.grad[i], q.grad), scales[i]


def test_per_member_grad_clipping_equals_clipping_each_members_network():
    net, _ = stacked_network(network_config("improved_noisy_head_no_skip"), [0, 1, 2])
    params = list(net.parameters())
    gen = torch.Generator().manual_seed(0)
    scales = torch.tensor([0.001, 1.0, 30.0])  # below, around and far above max_norm
    for p in params:
        p.grad = torch.randn(p.shape, generator=gen) * scales.view(3, *([1] * (p.dim() - 1)))
    grads = [p.grad.clone() for p in params]
    norms = clip_grad_norm_per_member_(params, 10.0)
    for i in range(3):
        member = net.member(i)
        for q, g in zip(member.parameters(), grads, strict=True):
            q.grad = g[i].clone()
        norm = torch.nn.utils.clip_grad_norm_(member.parameters(), 10.0)
        assert torch.equal(norms[i], norm)
        for q, p in zip(member.parameters(), params, strict=True):
            assert torch.equal(p.grad[i], q.grad)
    assert norms[0] < 10 < norms[1] < norms[2]
    clipped = torch.linalg.vector_norm(
        torch.stack([torch.linalg.vector_norm(p.grad[2]) for p in params])
    )
    assert clipped == pytest.approx(10.0, rel=1e-5)
    assert all(torch.equal(p.grad[0], g[0]) for p, g in zip(params, grads, strict=True))
    for p in params:  # no member above max_norm: the gradients are left as they are
        p.grad = torch.randn(p.shape, generator=gen) * 1e-4
    grads = [p.grad.clone() for p in params]
    clip_grad_norm_per_member_(params, 10.0)
    assert all(torch.equal(p.grad, g) for p, g in zip(params, grads, strict=True))
    for p in params:
        p.grad = None
    assert clip_grad_norm_per_member_(params, 10.0).numel() == 0  # no gradients: nothing
