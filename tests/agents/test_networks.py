"""Q-networks (docs/agents.md, "Networks"): shapes, parameter counts by hand, the residual
form, noise interface."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from uavnav.agents.networks import ImprovedNoisyQNetwork, MLPQNetwork, NoisyQNetwork, QNetwork
from uavnav.agents.noisy import NoisyLinear, noisy_layers

OBS_DIM, N_ACTIONS = 97, 5  # the paper observation and the five actions (docs/environment.md)


def _n_params(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def _make(name: str) -> QNetwork:
    if name == "mlp":
        return MLPQNetwork(OBS_DIM, N_ACTIONS)
    if name == "noisy":
        return NoisyQNetwork(OBS_DIM, N_ACTIONS)
    if name == "improved":
        return ImprovedNoisyQNetwork(OBS_DIM, N_ACTIONS)
    return ImprovedNoisyQNetwork(OBS_DIM, N_ACTIONS, noisy_head=True)


NETWORKS = ["mlp", "noisy", "improved", "improved_noisy_head"]


@pytest.mark.parametrize("name", NETWORKS)
def test_output_shape(name: str) -> None:
    net = _make(name)
    assert net(torch.zeros(4, OBS_DIM)).shape == (4, N_ACTIONS)
    assert net(torch.zeros(OBS_DIM)).shape == (N_ACTIONS,)


# Linear(i, o) has i*o + o parameters; NoisyLinear twice that (mu and sigma).
# 97 -> 128: 12 544; 128 -> 128: 16 512; 128 -> 5: 645.
@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("mlp", 12_544 + 16_512 + 645),  # 29 701
        ("noisy", 2 * (12_544 + 16_512 + 645)),  # 59 402
        ("improved", 12_544 + 16_512 + 2 * 2 * 16_512 + 645),  # 95 749
        ("improved_noisy_head", 12_544 + 16_512 + 2 * 2 * 16_512 + 2 * 645),  # 96 394
    ],
)
def test_parameter_counts(name: str, expected: int) -> None:
    assert _n_params(_make(name)) == expected


def test_sizes_are_configurable() -> None:
    # 3 -> 4 -> 2: (12 + 4) + (8 + 2) = 26
    assert _n_params(MLPQNetwork(3, 2, hidden_sizes=(4,))) == 26
    # 3 -> 4 -> 6 -> 2, noisy: 2 * ((12 + 4) + (24 + 6) + (12 + 2)) = 120
    assert _n_params(NoisyQNetwork(3, 2, hidden_sizes=(4, 6))) == 120
    # features 3 -> 4 (16), 3 blocks 4 -> 4 noisy (3 * 40), head 4 -> 2 (10) = 146
    net = ImprovedNoisyQNetwork(3, 2, hidden_size=4, n_feature_layers=1, n_residual_blocks=3)
    assert _n_params(net) == 146


@pytest.mark.parametrize(("name", "n_noisy"), [("mlp", 0), ("noisy", 3), ("improved", 2)])
def test_which_layers_are_noisy(name: str, n_noisy: int) -> None:
    assert len(noisy_layers(_make(name))) == n_noisy


def test_improved_head_is_linear_unless_noisy_head() -> None:
    assert isinstance(_make("improved").head, nn.Linear)
    assert isinstance(_make("improved_noisy_head").head, NoisyLinear)
    assert len(noisy_layers(_make("improved_noisy_head"))) == 3


def test_sigma0_reaches_every_noisy_layer() -> None:
    # sigma = sigma0 / sqrt(fan_in) with sigma0 = 0.3: fan-in 9 -> 0.1, 4 -> 0.15, 16 -> 0.075
    noisy = NoisyQNetwork(9, 2, hidden_sizes=(4, 16), sigma0=0.3)
    improved = ImprovedNoisyQNetwork(9, 2, hidden_size=4, sigma0=0.3, noisy_head=True)
    cases = [(noisy, [0.1, 0.15, 0.075]), (improved, [0.15, 0.15, 0.15])]  # 2 blocks, head
    for net, sigmas in cases:
        layers = noisy_layers(net)
        assert len(layers) == len(sigmas)
        for layer, sigma in zip(layers, sigmas, strict=True):
            for param in (layer.weight_sigma, layer.bias_sigma):
                torch.testing.assert_close(param, torch.full_like(param, sigma))


def _hand_improved() -> ImprovedNoisyQNetwork:
    """2 -> 2 network, one feature layer (identity), one residual block, hand-set head.

    block: mu_w = [[1, 0], [0, -1]], mu_b = 0, sigma_w = 0.5, sigma_b = 0, all eps = 1.
    head: W = [[1, 1], [1, -1]], b = [0, 1].
    """
    net = ImprovedNoisyQNetwork(2, 2, hidden_size=2, n_feature_layers=1, n_residual_blocks=1)
    block = net.blocks[0].noisy
    with torch.no_grad():
        net.features[0].weight.copy_(torch.eye(2))
        net.features[0].bias.zero_()
        block.weight_mu.copy_(torch.tensor([[1.0, 0.0], [0.0, -1.0]]))
        block.bias_mu.zero_()
        block.weight_sigma.fill_(0.5)
        block.bias_sigma.zero_()
        net.head.weight.copy_(torch.tensor([[1.0, 1.0], [1.0, -1.0]]))
        net.head.bias.copy_(torch.tensor([0.0, 1.0]))
    block.set_noise(torch.ones(2), torch.ones(2))
    return net


def test_residual_form_hand_values() -> None:
    net = _hand_improved()
    x = torch.tensor([[1.0, 2.0]])
    # train: h = relu(x) = [1, 2]; noisy W = [[1.5, 0.5], [0.5, -0.5]]; W h = [2.5, -0.5]
    # h + relu(W h) = [3.5, 2]; head: [3.5 + 2, 3.5 - 2 + 1] = [5.5, 2.5]
    torch.testing.assert_close(net(x), torch.tensor([[5.5, 2.5]]))
    # eval (mean weights): W h = [1, -2]; h + relu = [2, 2]; head: [4, 1]
    net.eval()
    torch.testing.assert_close(net(x), torch.tensor([[4.0, 1.0]]))


def test_residual_block_is_identity_plus_relu() -> None:
    net = ImprovedNoisyQNetwork(3, 2, hidden_size=8, n_feature_layers=2, n_residual_blocks=2)
    x = torch.randn(5, 3)
    h = net.features(x)
    for block in net.blocks:
        h = h + torch.relu(block.noisy(h))
    torch.testing.assert_close(net(x), net.head(h))


@pytest.mark.parametrize("name", NETWORKS)
def test_noise_interface(name: str) -> None:
    net = _make(name)
    x = torch.randn(3, OBS_DIM)
    net.set_noise_scale(0.0)
    y_mean = net(x)
    net.eval()
    torch.testing.assert_close(net(x), y_mean)  # eval = mean weights = alpha 0
    net.train()
    net.set_noise_scale(1.0)
    before = net(x)
    net.reset_noise(torch.Generator().manual_seed(1))
    after = net(x)
    if name == "mlp":  # no noisy layers: both calls are no-ops
        torch.testing.assert_close(after, before)
        torch.testing.assert_close(after, y_mean)
    else:
        assert not torch.allclose(after, before)
        assert all(layer.alpha == 1.0 for layer in noisy_layers(net))


@pytest.mark.parametrize("name", NETWORKS)
def test_noise_reproducible_from_generator(name: str) -> None:
    a = _make(name)
    b = _make(name)
    b.load_state_dict(a.state_dict())
    a.reset_noise(torch.Generator().manual_seed(5))
    b.reset_noise(torch.Generator().manual_seed(5))
    x = torch.randn(2, OBS_DIM)
    torch.testing.assert_close(a(x), b(x))


def test_invalid_sizes_raise() -> None:
    with pytest.raises(ValueError, match="hidden_sizes"):
        MLPQNetwork(3, 2, hidden_sizes=())
    with pytest.raises(ValueError, match="n_feature_layers"):
        ImprovedNoisyQNetwork(3, 2, n_feature_layers=0)
