"""Schedules of docs/agents.md ("Exploration", "Learning-rate schedule") at hand-computed
points: epsilon, alpha(n), noise resets, lr."""

from __future__ import annotations

import math

import pytest
import torch

from uavnav.agents.schedules import (
    adaptive_alpha,
    linear_epsilon,
    lr_scheduler,
    noise_reset_due,
    performance_gain,
    warmup_cosine,
)


@pytest.mark.parametrize(
    ("step", "expected"),
    [(0, 1.0), (10_000, 0.81), (25_000, 0.525), (50_000, 0.05), (100_000, 0.05)],
)
def test_linear_epsilon_defaults(step: int, expected: float) -> None:
    assert linear_epsilon(step) == pytest.approx(expected)


def test_linear_epsilon_custom() -> None:
    assert linear_epsilon(3, start=1.0, end=0.0, duration=10) == pytest.approx(0.7)
    assert linear_epsilon(12, start=1.0, end=0.0, duration=10) == 0.0


@pytest.mark.parametrize(
    ("p", "expected"),
    [(0.0, 1.2), (0.29, 1.2), (0.3, 1.0), (0.5, 1.0), (0.8, 1.0), (0.81, 0.9), (1.0, 0.9)],
)
def test_performance_gain_thresholds(p: float, expected: float) -> None:
    assert performance_gain(p) == expected


@pytest.mark.parametrize(
    ("n", "p", "expected"),
    [
        (0, 0.5, 1.0),  # [0.1 + 0.9 * 1] * 1
        (0, 0.0, 1.2),  # g lifts alpha above alpha_max, as the formula says
        (10_000, 0.5, 0.82),  # 0.1 + 0.9 * 0.8
        (25_000, 0.29, 0.66),  # 0.55 * 1.2
        (25_000, 0.3, 0.55),  # boundary: g(0.3) = 1
        (25_000, 0.8, 0.55),  # boundary: g(0.8) = 1
        (25_000, 0.81, 0.495),  # 0.55 * 0.9
        (50_000, 0.5, 0.1),  # decay done: alpha_min
        (100_000, 0.9, 0.09),  # clamped at n = T_decay: 0.1 * 0.9
        (100_000, 0.1, 0.12),  # 0.1 * 1.2
    ],
)
def test_adaptive_alpha(n: int, p: float, expected: float) -> None:
    assert adaptive_alpha(n, p) == pytest.approx(expected)


def test_adaptive_alpha_custom_range() -> None:
    # [0.2 + (2 - 0.2) * (1 - 5 / 10)] * 1 = 1.1
    assert adaptive_alpha(5, 0.5, alpha_max=2.0, alpha_min=0.2, t_decay=10) == pytest.approx(1.1)


def test_noise_reset_due() -> None:
    assert [s for s in range(25) if noise_reset_due(s, 10)] == [0, 10, 20]
    assert all(noise_reset_due(s, 1) for s in range(5))  # NoisyNet: every step


@pytest.mark.parametrize(
    ("step", "expected"),
    [
        (0, 0.0),
        (500, 0.5),
        (1000, 1.0),  # warm-up end
        (3500, (1 + math.cos(math.pi / 4)) / 2),  # 0.8536
        (6000, 0.5),  # cosine midpoint
        (8500, (1 + math.cos(3 * math.pi / 4)) / 2),  # 0.1464
        (11_000, 0.0),  # T_total
        (20_000, 0.0),  # held at 0 after T_total
    ],
)
def test_warmup_cosine(step: int, expected: float) -> None:
    assert warmup_cosine(step, warmup=1000, total=11_000) == pytest.approx(expected, abs=1e-12)


def test_warmup_cosine_without_warmup() -> None:
    assert warmup_cosine(0, warmup=0, total=10) == 1.0
    assert warmup_cosine(5, warmup=0, total=10) == pytest.approx(0.5)


def test_warmup_cosine_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="warmup"):
        warmup_cosine(0, warmup=10, total=10)
    with pytest.raises(ValueError, match="warmup"):
        lr_scheduler(torch.optim.SGD([torch.zeros(1, requires_grad=True)]), "warmup_cosine", 5, 5)


def _lrs(scheduler: torch.optim.lr_scheduler.LambdaLR, n_updates: int) -> list[float]:
    optimizer = scheduler.optimizer
    lrs = []
    for _ in range(n_updates):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    return lrs


def test_warmup_cosine_scheduler_per_update() -> None:
    optimizer = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=0.1)
    scheduler = lr_scheduler(optimizer, "warmup_cosine", warmup=2, total=6)
    # update n = 1..6: n / 2 for n <= 2, then (1 + cos(pi (n - 2) / 4)) / 2
    expected = [0.05, 0.1, 0.1 * (1 + math.cos(math.pi / 4)) / 2, 0.05]
    expected += [0.1 * (1 + math.cos(3 * math.pi / 4)) / 2, 0.0]
    assert _lrs(scheduler, 6) == pytest.approx(expected, abs=1e-12)


def test_warmup_cosine_scheduler_state_round_trip() -> None:
    optimizer = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=0.1)
    scheduler = lr_scheduler(optimizer, "warmup_cosine", warmup=2, total=6)
    _lrs(scheduler, 3)
    state = scheduler.state_dict()
    assert state["lr_lambdas"][0] == {"warmup": 2, "total": 6}
    resumed_optimizer = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=0.1)
    resumed = lr_scheduler(resumed_optimizer, "warmup_cosine", warmup=1, total=100)
    resumed.load_state_dict(state)
    resumed_optimizer.load_state_dict(optimizer.state_dict())
    assert _lrs(resumed, 3) == pytest.approx(_lrs(scheduler, 3), abs=1e-12)


def test_constant_scheduler() -> None:
    optimizer = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=3e-4)
    assert _lrs(lr_scheduler(optimizer), 5) == [3e-4] * 5
