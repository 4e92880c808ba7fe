"""NoisyLinear (docs/agents.md, "Networks"; Fortunato et al.): factorised noise, init,
train/eval, noise scale."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from uavnav.agents.networks import QNetwork
from uavnav.agents.noisy import NoisyLinear, noisy_layers, signed_sqrt


def _layer_2x1() -> NoisyLinear:
    """A 2 -> 1 layer with hand-set parameters and noise.

    mu_w = [1, 2], mu_b = 0.5, sigma_w = [0.5, 0.25], sigma_b = 1,
    eps_in = [4, 1] -> f = [2, 1]; eps_out = [-9] -> f = [-3];
    eps_w = [[-6, -3]], eps_b = [-3].
    """
    layer = NoisyLinear(2, 1)
    with torch.no_grad():
        layer.weight_mu.copy_(torch.tensor([[1.0, 2.0]]))
        layer.bias_mu.copy_(torch.tensor([0.5]))
        layer.weight_sigma.copy_(torch.tensor([[0.5, 0.25]]))
        layer.bias_sigma.copy_(torch.tensor([1.0]))
    layer.set_noise(torch.tensor([4.0, 1.0]), torch.tensor([-9.0]))
    return layer


def test_signed_sqrt_hand_values() -> None:
    x = torch.tensor([-4.0, -0.25, 0.0, 1.0, 9.0])
    torch.testing.assert_close(signed_sqrt(x), torch.tensor([-2.0, -0.5, 0.0, 1.0, 3.0]))


def test_factorised_noise_hand_values() -> None:
    layer = NoisyLinear(3, 2)
    # f([4, -1, 0.25]) = [2, -1, 0.5]; f([1, -9]) = [1, -3]
    layer.set_noise(torch.tensor([4.0, -1.0, 0.25]), torch.tensor([1.0, -9.0]))
    expected_w = torch.tensor([[2.0, -1.0, 0.5], [-6.0, 3.0, -1.5]])
    torch.testing.assert_close(layer.weight_epsilon, expected_w)
    torch.testing.assert_close(layer.bias_epsilon, torch.tensor([1.0, -3.0]))


def test_reset_noise_is_factorised_draw_from_generator() -> None:
    layer = NoisyLinear(4, 3)
    layer.reset_noise(torch.Generator().manual_seed(7))
    # the layer draws eps_in first, then eps_out, from the generator it is given
    reference = torch.Generator().manual_seed(7)
    eps_in = torch.randn(4, generator=reference)
    eps_out = torch.randn(3, generator=reference)
    torch.testing.assert_close(layer.eps_in, eps_in)
    torch.testing.assert_close(layer.eps_out, eps_out)
    torch.testing.assert_close(
        layer.weight_epsilon, torch.outer(signed_sqrt(eps_out), signed_sqrt(eps_in))
    )
    torch.testing.assert_close(layer.bias_epsilon, signed_sqrt(eps_out))


def test_init_ranges() -> None:
    torch.manual_seed(0)
    layer = NoisyLinear(16, 400, sigma0=0.5)
    bound = 1 / 4  # 1 / sqrt(p), p = in_features = 16
    for mu in (layer.weight_mu, layer.bias_mu):
        assert mu.abs().max() <= bound
        # uniform over the whole range, not a narrower one
        assert mu.max() > 0.95 * bound and mu.min() < -0.95 * bound
    assert torch.all(layer.weight_sigma == 0.5 / 4)  # sigma0 / sqrt(p) = 0.125
    assert torch.all(layer.bias_sigma == 0.5 / 4)


def test_forward_hand_values() -> None:
    layer = _layer_2x1()
    x = torch.tensor([[1.0, 2.0]])
    # W = mu_w + sigma_w * eps_w = [1 - 3, 2 - 0.75] = [-2, 1.25]; b = 0.5 - 3 = -2.5
    # y = -2 * 1 + 1.25 * 2 - 2.5 = -2
    torch.testing.assert_close(layer(x), torch.tensor([[-2.0]]))
    layer.set_noise_scale(0.5)
    # W = [1 - 1.5, 2 - 0.375] = [-0.5, 1.625]; b = 0.5 - 1.5 = -1; y = -0.5 + 3.25 - 1
    torch.testing.assert_close(layer(x), torch.tensor([[1.75]]))


def test_eval_uses_mean_weights() -> None:
    layer = NoisyLinear(5, 3)
    x = torch.randn(4, 5)
    layer.eval()
    torch.testing.assert_close(layer(x), F.linear(x, layer.weight_mu, layer.bias_mu))
    # mean weights only: 1 * 1 + 2 * 2 + 0.5 = 5.5
    hand = _layer_2x1().eval()
    torch.testing.assert_close(hand(torch.tensor([[1.0, 2.0]])), torch.tensor([[5.5]]))
    layer.train()
    assert not torch.allclose(layer(x), F.linear(x, layer.weight_mu, layer.bias_mu))


def test_a_loaded_noise_scale_is_the_one_the_forward_uses() -> None:
    source = _layer_2x1()
    source.set_noise_scale(0.5)
    loaded = NoisyLinear(2, 1)  # alpha 1 until the state dict says otherwise
    loaded.load_state_dict(source.state_dict())
    assert loaded.alpha == 0.5
    # the alpha = 0.5 value of test_forward_hand_values (-2 would be alpha 1's)
    torch.testing.assert_close(loaded(torch.tensor([[1.0, 2.0]])), torch.tensor([[1.75]]))


def test_alpha_zero_equals_mean() -> None:
    layer = NoisyLinear(5, 3)
    x = torch.randn(4, 5)
    layer.set_noise_scale(0.0)
    assert layer.alpha == 0.0
    torch.testing.assert_close(layer(x), F.linear(x, layer.weight_mu, layer.bias_mu))


@pytest.mark.parametrize("alpha", [0.3, 2.0])
def test_noise_part_is_linear_in_alpha(alpha: float) -> None:
    layer = NoisyLinear(5, 3)
    x = torch.randn(4, 5)
    layer.set_noise_scale(0.0)
    y_mean = layer(x)
    layer.set_noise_scale(1.0)
    y_one = layer(x)
    layer.set_noise_scale(alpha)
    torch.testing.assert_close(layer(x) - y_mean, alpha * (y_one - y_mean))


def test_gradient_reaches_sigma() -> None:
    layer = _layer_2x1()
    layer.set_noise_scale(0.5)
    layer(torch.tensor([[1.0, 2.0]])).sum().backward()
    # dy/dsigma_w = alpha * eps_w * x = 0.5 * [-6, -3] * [1, 2]; dy/dsigma_b = 0.5 * -3
    torch.testing.assert_close(layer.weight_sigma.grad, torch.tensor([[-3.0, -3.0]]))
    torch.testing.assert_close(layer.bias_sigma.grad, torch.tensor([-1.5]))


def test_noise_is_in_state_dict_and_reproducible() -> None:
    a, b = NoisyLinear(4, 3), NoisyLinear(4, 3)
    assert {"eps_in", "eps_out", "weight_epsilon", "bias_epsilon", "noise_scale"} <= set(
        a.state_dict()
    )
    b.load_state_dict(a.state_dict())
    x = torch.randn(2, 4)
    torch.testing.assert_close(a(x), b(x))
    a.reset_noise(torch.Generator().manual_seed(3))
    b.reset_noise(torch.Generator().manual_seed(3))
    torch.testing.assert_close(a(x), b(x))
    before = a(x)
    a.reset_noise(torch.Generator().manual_seed(4))
    assert not torch.allclose(a(x), before)


def test_a_networks_noise_interface_reaches_every_noisy_layer_in_order() -> None:
    net = QNetwork()
    net.net = torch.nn.Sequential(NoisyLinear(3, 4), torch.nn.ReLU(), NoisyLinear(4, 2))
    assert len(noisy_layers(net)) == 2
    net.set_noise_scale(0.25)
    assert [layer.alpha for layer in noisy_layers(net)] == [0.25, 0.25]
    net.reset_noise(torch.Generator().manual_seed(0))
    reference = torch.Generator().manual_seed(0)
    first_in = torch.randn(3, generator=reference)
    torch.testing.assert_close(noisy_layers(net)[0].eps_in, first_in)


def test_invalid_arguments_raise() -> None:
    with pytest.raises(ValueError, match="sigma0"):
        NoisyLinear(2, 2, sigma0=-1.0)
    with pytest.raises(ValueError, match="alpha"):
        NoisyLinear(2, 2).set_noise_scale(-0.1)
