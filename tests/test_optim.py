"""LeanAdam and EnsembleAdam: torch.optim.Adam(fused=True)'s numbers, bit for bit, through their
faster update."""

import torch

from uavnav.agents.ensemble import EnsembleAdam
from uavnav.agents.optim import LeanAdam


def _params(seed: int) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    shapes = [(128, 251), (128,), (5, 128), (5,)]  # a 5-element tensor: the kernel's scalar tail
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]


def _grads(step: int, params) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(1000 + step)
    return [torch.randn(p.shape, generator=g) * 10.0 ** (-(step % 4)) for p in params]


def _run(opt_cls, n_steps: int, **kwargs):
    params = _params(0)
    opt = opt_cls(params, lr=3e-3, **kwargs)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / 5))
    for step in range(n_steps):
        for p, grad in zip(params, _grads(step, params), strict=True):
            p.grad = grad
        opt.update() if isinstance(opt, LeanAdam) else opt.step()
        sched.step()
    return params, opt


def test_update_equals_fused_adam_step_bit_for_bit():
    lean, lean_opt = _run(LeanAdam, 12)
    ref, ref_opt = _run(torch.optim.Adam, 12, fused=True)
    for a, b in zip(lean, ref, strict=True):
        assert torch.equal(a, b)
    lean_state, ref_state = lean_opt.state_dict(), ref_opt.state_dict()
    for key, state in ref_state["state"].items():
        for name, value in state.items():
            assert torch.equal(lean_state["state"][key][name], value), name
    assert float(lean_state["state"][0]["step"]) == 12


def test_update_after_load_state_dict_uses_the_loaded_state():
    params, opt = _run(LeanAdam, 3)
    saved = opt.state_dict()
    ref_params, ref_opt = _run(torch.optim.Adam, 3, fused=True)
    fresh_params = [torch.nn.Parameter(p.detach().clone()) for p in params]
    fresh = LeanAdam(fresh_params, lr=3e-3)
    fresh.load_state_dict(saved)
    for p, grad, q, ref_grad in zip(
        fresh_params, _grads(3, params), ref_params, _grads(3, params), strict=True
    ):
        p.grad, q.grad = grad, ref_grad
    fresh.update()
    ref_opt.step()
    for a, b in zip(fresh_params, ref_params, strict=True):
        assert torch.equal(a, b)


def test_step_counts_share_one_tensor_and_survive_a_checkpoint(tmp_path):
    params, opt = _run(LeanAdam, 4)
    steps = [opt.state[p]["step"] for p in params]
    assert len({t.untyped_storage().data_ptr() for t in steps}) == 1  # one add_ counts all
    assert [float(t) for t in steps] == [4.0] * len(params)
    torch.save(opt.state_dict(), tmp_path / "adam.pt")
    fresh_params = [torch.nn.Parameter(p.detach().clone()) for p in params]
    fresh = LeanAdam(fresh_params, lr=3e-3)
    fresh.load_state_dict(torch.load(tmp_path / "adam.pt", weights_only=True))
    for step in (4, 5):
        for a, b, grad in zip(fresh_params, params, _grads(step, params), strict=True):
            a.grad, b.grad = grad, grad.clone()
        fresh.update()
        opt.update()
    for a, b in zip(fresh_params, params, strict=True):
        assert torch.equal(a, b)
    assert [float(fresh.state[p]["step"]) for p in fresh_params] == [6.0] * len(params)


def test_a_parameter_without_gradient_is_skipped_as_adam_skips_it():
    params = _params(0)
    opt = LeanAdam(params, lr=1e-2)
    for p in params:
        p.grad = torch.ones_like(p)
    opt.update()
    frozen, moving = params[0].detach().clone(), params[1].detach().clone()
    params[0].grad = None
    opt.update()  # falls back to Adam's step, which skips it
    assert torch.equal(params[0], frozen)
    assert not torch.equal(params[1], moving)


def _stacked(seed: int, n_members: int = 3) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    shapes = [(n_members, 128, 64), (n_members, 5)]  # aligned, and per-member slices (5 actions)
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in shapes]


def test_ensemble_adam_update_equals_its_step_through_member_selection():
    """EnsembleAdam.update (cached lists, no wrappers) against EnsembleAdam.step, bit for bit,
    including after select_members replaced the state (the cache must be rebuilt)."""
    a, b = _stacked(0), _stacked(0)
    opt_a, opt_b = EnsembleAdam(a, lr=3e-3), EnsembleAdam(b, lr=3e-3)
    sched_a = torch.optim.lr_scheduler.LambdaLR(opt_a, lambda s: min(1.0, (s + 1) / 5))
    sched_b = torch.optim.lr_scheduler.LambdaLR(opt_b, lambda s: min(1.0, (s + 1) / 5))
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


def test_zero_grad_clears_or_zeroes_as_optimizer_zero_grad():
    params = _params(0)
    opt = LeanAdam(params, lr=1e-2)
    for p in params:
        p.grad = torch.ones_like(p)
    opt.zero_grad(set_to_none=False)
    assert all(p.grad is not None and not p.grad.any() for p in params)
    opt.zero_grad()
    assert all(p.grad is None for p in params)
