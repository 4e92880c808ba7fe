"""Target-network sync (docs/agents.md, "Targets, losses and target sync"): Polyak soft
update and hard copy, hand values."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from uavnav.agents.networks import NoisyQNetwork
from uavnav.agents.targets import hard_update, soft_update, trained_pairs


def _linear(w: list[float], b: float) -> nn.Linear:
    layer = nn.Linear(2, 1)
    with torch.no_grad():
        layer.weight.copy_(torch.tensor([w]))
        layer.bias.copy_(torch.tensor([b]))
    return layer


def test_soft_update_hand_values() -> None:
    target, online = _linear([1.0, 2.0], 3.0), _linear([5.0, 6.0], -1.0)
    soft_update(target, online, tau=0.25)
    # 0.25 * online + 0.75 * target: [1 + 1, 2 + 1], 3 - 1
    torch.testing.assert_close(target.weight, torch.tensor([[2.0, 3.0]]))
    torch.testing.assert_close(target.bias, torch.tensor([2.0]))
    torch.testing.assert_close(online.weight, torch.tensor([[5.0, 6.0]]))  # untouched
    soft_update(target, online, tau=0.5)  # [2 + 1.5, 3 + 1.5], 2 - 1.5
    torch.testing.assert_close(target.weight, torch.tensor([[3.5, 4.5]]))
    torch.testing.assert_close(target.bias, torch.tensor([0.5]))


def test_soft_update_paper_tau() -> None:
    target, online = _linear([0.0, 0.0], 0.0), _linear([1.0, -2.0], 4.0)
    soft_update(target, online, tau=0.005)
    torch.testing.assert_close(target.weight, torch.tensor([[0.005, -0.01]]))
    torch.testing.assert_close(target.bias, torch.tensor([0.02]))


def test_soft_update_extremes() -> None:
    target, online = _linear([1.0, 2.0], 3.0), _linear([5.0, 6.0], -1.0)
    soft_update(target, online, tau=0.0)
    torch.testing.assert_close(target.weight, torch.tensor([[1.0, 2.0]]))
    soft_update(target, online, tau=1.0)
    torch.testing.assert_close(target.weight, online.weight)


def test_hard_update_copies_parameters_not_storage() -> None:
    target, online = _linear([1.0, 2.0], 3.0), _linear([5.0, 6.0], -1.0)
    hard_update(target, online)
    torch.testing.assert_close(target.weight, torch.tensor([[5.0, 6.0]]))
    torch.testing.assert_close(target.bias, torch.tensor([-1.0]))
    with torch.no_grad():
        online.weight.add_(1.0)
    torch.testing.assert_close(target.weight, torch.tensor([[5.0, 6.0]]))
    assert target.weight.requires_grad


def test_updates_leave_noise_buffers_alone() -> None:
    online, target = NoisyQNetwork(3, 2, (4,)), NoisyQNetwork(3, 2, (4,))
    target_eps = target.state_dict()["net.0.weight_epsilon"].clone()
    hard_update(target, online)
    torch.testing.assert_close(target.state_dict()["net.0.weight_mu"], online.net[0].weight_mu)
    torch.testing.assert_close(target.state_dict()["net.0.weight_epsilon"], target_eps)
    soft_update(target, online, tau=0.5)
    torch.testing.assert_close(target.state_dict()["net.0.weight_epsilon"], target_eps)


def test_mismatched_networks_raise() -> None:
    with pytest.raises(ValueError, match="same parameter shapes"):
        hard_update(nn.Linear(2, 1), nn.Linear(3, 1))
    with pytest.raises(ValueError, match="tau"):
        soft_update(nn.Linear(2, 1), nn.Linear(2, 1), tau=1.5)


def test_trained_pairs_leave_out_frozen_parameters() -> None:
    online, target = _linear([1.0, 2.0], 0.5), _linear([3.0, 4.0], -0.5)
    online.bias.requires_grad_(False)
    targets, onlines = trained_pairs(target, online)
    assert targets == [target.weight] and onlines == [online.weight]
    soft_update(targets, onlines, 0.5)
    assert target.weight.tolist() == [[2.0, 3.0]] and target.bias.item() == -0.5
