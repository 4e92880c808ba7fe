"""TD targets and losses (docs/agents.md, "Targets, losses and target sync"), rlax style:
hand-computed batches."""

from __future__ import annotations

import pytest
import torch

from uavnav.agents.targets import (
    SmoothedLoss,
    bootstrap_discount,
    double_q_target,
    q_learning_target,
    q_value_at,
    td_loss,
)

# A batch where DQN and Double DQN disagree: the online network (selector) prefers
# action 2 in row 0 and action 0 in row 1, the target network's max is elsewhere.
R_T = torch.tensor([1.0, -1.0])
DISCOUNT_T = torch.tensor([0.9, 0.9])
Q_T_TARGET = torch.tensor([[1.0, 5.0, 3.0], [2.0, 0.0, 4.0]])
Q_T_SELECTOR = torch.tensor([[0.0, 1.0, 9.0], [7.0, 1.0, 0.0]])


def test_q_learning_target_hand_values() -> None:
    # [1 + 0.9 * 5, -1 + 0.9 * 4]
    target = q_learning_target(R_T, DISCOUNT_T, Q_T_TARGET)
    torch.testing.assert_close(target, torch.tensor([5.5, 2.6]))


def test_double_q_target_hand_values() -> None:
    # selector argmax = [2, 0]; target values there = [3, 2]; [1 + 2.7, -1 + 1.8]
    target = double_q_target(R_T, DISCOUNT_T, Q_T_TARGET, Q_T_SELECTOR)
    torch.testing.assert_close(target, torch.tensor([3.7, 0.8]))


def test_double_with_target_as_selector_is_q_learning() -> None:
    torch.testing.assert_close(
        double_q_target(R_T, DISCOUNT_T, Q_T_TARGET, Q_T_TARGET),
        q_learning_target(R_T, DISCOUNT_T, Q_T_TARGET),
    )


def test_double_q_ties_go_to_lowest_action() -> None:
    target = double_q_target(
        torch.tensor([0.0]),
        torch.tensor([1.0]),
        torch.tensor([[10.0, 20.0]]),
        torch.tensor([[3.0, 3.0]]),
    )
    torch.testing.assert_close(target, torch.tensor([10.0]))


def test_bootstrap_discount_hand_values() -> None:
    terminated = torch.tensor([True, False, True, False])
    torch.testing.assert_close(
        bootstrap_discount(terminated, 0.99), torch.tensor([0.0, 0.99, 0.0, 0.99])
    )
    torch.testing.assert_close(
        bootstrap_discount(torch.tensor([1.0, 0.0]), 0.5), torch.tensor([0.0, 0.5])
    )


def test_q_learning_target_takes_the_max_value_bit_for_bit() -> None:
    g = torch.Generator().manual_seed(1)
    q_t = torch.randn(64, 5, generator=g)
    q_t[3] = torch.tensor([-0.0, 0.0, -1.0, -2.0, -3.0])
    q_t[4] = torch.tensor([-1.0, 0.0, -0.0, -2.0, -3.0])
    q_t[7, 2] = float("nan")
    r_t, discount_t = torch.randn(64, generator=g), torch.rand(64, generator=g)
    got = q_learning_target(r_t, discount_t, q_t)
    want = r_t + discount_t * q_t.max(dim=-1).values
    assert torch.equal(got.isnan(), want.isnan()) and bool(got[7].isnan())
    assert torch.equal(got.nan_to_num().view(torch.int32), want.nan_to_num().view(torch.int32))


@pytest.mark.parametrize("target_fn", ["dqn", "double"])
def test_terminal_does_not_bootstrap_truncated_does(target_fn: str) -> None:
    # rows: goal reached (terminated), collision (terminated), step limit (truncated only)
    r_t = torch.tensor([100.0, -20.0, 0.5])
    terminated = torch.tensor([1.0, 1.0, 0.0])  # truncation is not stored: it bootstraps
    q_t = torch.tensor([[7.0, 3.0], [7.0, 3.0], [7.0, 3.0]])
    discount_t = bootstrap_discount(terminated, 0.99)
    if target_fn == "dqn":
        target = q_learning_target(r_t, discount_t, q_t)
    else:
        target = double_q_target(r_t, discount_t, q_t, q_t)
    torch.testing.assert_close(target, torch.tensor([100.0, -20.0, 0.5 + 0.99 * 7.0]))


def test_q_value_at_hand_values() -> None:
    q_tm1 = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    torch.testing.assert_close(q_value_at(q_tm1, torch.tensor([2, 0])), torch.tensor([3.0, 4.0]))


Q_TM1 = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
A_TM1 = torch.tensor([1, 0])  # Q(s, a) = [2, 3]


@pytest.mark.parametrize(
    ("kind", "target", "expected"),
    [
        ("mse", [4.0, 1.0], 4.0),  # errors [2, -2]: mean(4, 4)
        ("huber", [4.0, 1.0], 1.5),  # |2| > 1: 2 - 0.5 = 1.5 each
        ("mse", [2.5, 3.0], 0.125),  # errors [0.5, 0]: mean(0.25, 0)
        ("huber", [2.5, 3.0], 0.0625),  # 0.5 * 0.25 = 0.125, 0: mean
    ],
)
def test_td_loss_hand_values(kind: str, target: list[float], expected: float) -> None:
    loss = td_loss(Q_TM1, A_TM1, torch.tensor(target), kind=kind)  # type: ignore[arg-type]
    torch.testing.assert_close(loss, torch.tensor(expected))


@pytest.mark.parametrize(
    ("delta", "expected"),
    [
        (0.5, 0.875),  # |2| > 0.5: 0.5 * (2 - 0.5 * 0.5) = 0.875 each
        (4.0, 2.0),  # |2| <= 4: quadratic, 0.5 * 2^2 = 2 each
    ],
)
def test_huber_delta_sets_where_the_loss_turns_linear(delta: float, expected: float) -> None:
    # errors [2, -2], as in the first row of the table above (1.5 at delta 1)
    loss = td_loss(Q_TM1, A_TM1, torch.tensor([4.0, 1.0]), kind="huber", huber_delta=delta)
    torch.testing.assert_close(loss, torch.tensor(expected))


def test_td_loss_gradient_only_through_q_tm1() -> None:
    q_tm1 = Q_TM1.clone().requires_grad_()
    target = torch.tensor([4.0, 1.0], requires_grad=True)
    td_loss(q_tm1, A_TM1, target).backward()
    # d/dQ mean((Q - y)^2) = 2 (Q - y) / B at the taken actions: [2 (2 - 4) / 2, 2 (3 - 1) / 2]
    torch.testing.assert_close(q_tm1.grad, torch.tensor([[0.0, -2.0], [2.0, 0.0]]))
    assert target.grad is None


def test_td_loss_rejects_unknown_kind() -> None:
    with pytest.raises(ValueError, match="kind"):
        td_loss(Q_TM1, A_TM1, torch.zeros(2), kind="l1")  # type: ignore[arg-type]


def test_smoothed_loss_recursion_three_steps() -> None:
    # L_hat_{-1} = 0 -> 0.1 * 4 = 0.4; 0.1 * 2 + 0.9 * 0.4 = 0.56; 0.1 * 1 + 0.9 * 0.56 = 0.604
    smoothed = SmoothedLoss(lam=0.1)
    assert smoothed.value is None
    for raw, want in zip([4.0, 2.0, 1.0], [0.4, 0.56, 0.604], strict=True):
        out = smoothed(torch.tensor(raw))
        torch.testing.assert_close(out, torch.tensor(want))
        assert smoothed.value == pytest.approx(want)


def test_smoothed_loss_gradient_is_lam_times_raw() -> None:
    lam = 0.1
    w = torch.tensor(1.0, requires_grad=True)
    smoothed = SmoothedLoss(lam=lam)
    for x, y in [(1.0, 3.0), (2.0, 1.0), (-1.0, 0.5)]:
        raw_grad = 2 * (w.item() * x - y) * x  # d/dw (w x - y)^2
        w.grad = None
        smoothed((w * x - y) ** 2).backward()
        assert w.grad is not None
        assert w.grad.item() == pytest.approx(lam * raw_grad), "the first step included"


def test_smoothed_loss_rejects_bad_lam() -> None:
    with pytest.raises(ValueError, match="lam"):
        SmoothedLoss(lam=0.0)


@pytest.mark.parametrize(
    ("kind", "expected"),
    [("mse", [4.0, 0.125]), ("huber", [1.5, 0.0625])],  # the hand values above, per member
)
def test_td_loss_of_stacked_members_is_each_members_loss(kind: str, expected: list[float]) -> None:
    q_tm1 = torch.stack([Q_TM1, Q_TM1])  # [S=2, B=2, A=2]
    targets = torch.tensor([[4.0, 1.0], [2.5, 3.0]])
    loss = td_loss(q_tm1, torch.stack([A_TM1, A_TM1]), targets, kind=kind)  # type: ignore[arg-type]
    assert loss.shape == (2,)
    torch.testing.assert_close(loss, torch.tensor(expected))
    for i in range(2):
        single = td_loss(Q_TM1, A_TM1, targets[i], kind=kind)  # type: ignore[arg-type]
        assert torch.equal(loss[i], single)


def test_smoothed_loss_of_members_keeps_a_history_per_member() -> None:
    smoothed = SmoothedLoss(lam=0.1)
    smoothed(torch.tensor([4.0, 2.0]))  # 0.4, 0.2
    out = smoothed(torch.tensor([2.0, 1.0]))  # 0.2 + 0.36, 0.1 + 0.18
    torch.testing.assert_close(out, torch.tensor([0.56, 0.28]))
    assert smoothed.value == pytest.approx([0.56, 0.28])
    smoothed.load_member(0, 2, 1.0)
    assert smoothed.value == pytest.approx([1.0, 0.28])
    smoothed.load_member(1, 2, None)  # no history to load: left as it is
    assert smoothed.value == pytest.approx([1.0, 0.28])
    smoothed.select_members([1])
    assert smoothed.value == pytest.approx([0.28])
    torch.testing.assert_close(smoothed(torch.tensor([1.0])), torch.tensor([0.1 + 0.9 * 0.28]))
    fresh = SmoothedLoss(lam=0.1)
    fresh.select_members([0])  # nothing yet: nothing to select
    fresh.load_member(1, 3, 0.5)  # a loaded member of a fresh history; the others start at 0
    assert fresh.value == pytest.approx([0.0, 0.5, 0.0])
