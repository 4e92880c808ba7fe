"""uavnav.agents.handgrad: the hand-written backward gives autograd's gradients, bit for bit
(stacked: where this CPU's MKL adds the two forms of a weight gradient alike, else to float
tolerance; see _products_agree)."""

import numpy as np
import pytest
import torch
from torch import nn

from test_train_batched import NETWORKS, agent_config
from uavnav.agents.ensemble import (
    EnsembleAgent,
    EnsembleReplayBuffer,
    make_ensemble_network,
    td_loss_per_member,
)
from uavnav.agents.handgrad import HandGrad, affine_chain, encode_pair, td_loss_grad
from uavnav.agents.networks import MLPQNetwork
from uavnav.agents.optim import clip_grad_norm
from uavnav.agents.targets import td_loss
from uavnav.agents.variants import make_agent, make_network

OBS_DIM, N_ACTIONS, GRID = 97, 5, 15  # 97 = the paper vector with 47 obstacles


def _obs(rng, *shape):
    """Paper vectors: coordinates on the grid (so the encoders read real cells), sigma last."""
    cells = rng.integers(0, GRID, size=(*shape, OBS_DIM - 1)) / (GRID - 1)
    return torch.from_numpy(
        np.concatenate([cells, rng.random((*shape, 1))], axis=-1).astype(np.float32)
    )


def _autograd_grads(net, loss_fn):
    for p in net.parameters():
        p.grad = None
    loss = loss_fn()
    loss.backward()
    return loss.detach(), [None if p.grad is None else p.grad.clone() for p in net.parameters()]


def _hand_grads(net, hand, features, actions, target, scale, kind):
    for p in net.parameters():
        p.grad = None
    weights = hand.weights()
    tape: list = []
    q = hand.forward(features, weights, tape)
    loss, grad_q = td_loss_grad(q, actions, target, scale, kind)
    hand.backward(tape, weights, grad_q)
    return loss, [None if p.grad is None else p.grad.clone() for p in net.parameters()]


def _assert_same(got, want, close=None):
    """Each gradient bit for bit, but those flagged in ``close`` (:func:`_products_differ`)
    need only agree to float tolerance."""
    assert len(got) == len(want)
    close = close or [False] * len(want)
    for g, w, tolerant in zip(got, want, close, strict=True):
        assert (g is None) == (w is None)
        if w is None or torch.equal(g, w):
            continue
        assert tolerant
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-8)


def _products_agree(members, batch, out, inp):
    """Whether this CPU's MKL gives ``g^T @ h`` (the hand path's stacked weight gradient) and
    ``(h^T @ g)^T`` (autograd's, ``baddbmm``'s formula) the same bits at these shapes. They do
    on the Intel cores this project ran on; on an AMD EPYC (Zen 4) they differ for the 5-action
    head by ~1e-9, while 128-wide layers agree."""
    gen = torch.Generator().manual_seed(0)
    g = torch.randn(members, batch, out, generator=gen)
    h = torch.randn(members, batch, inp, generator=gen)
    return torch.equal(g.transpose(1, 2).bmm(h), h.transpose(1, 2).bmm(g).transpose(1, 2))


def _products_differ(net, batch):
    """Per parameter of a stacked ``net``: whether it is a weight (or sigma) whose two gradient
    products differ on this CPU (see above)."""
    return [
        p.dim() == 3 and not _products_agree(p.shape[0], batch, p.shape[1], p.shape[2])
        for p in net.parameters()
    ]


def _noisy_state(net, rng_seed, stacked, alphas):
    """Random sigmas and noise (so every term matters) and the given alpha(s)."""
    gen = torch.Generator().manual_seed(rng_seed)
    with torch.no_grad():
        for name, p in net.named_parameters():
            if "sigma" in name:
                p.uniform_(0.01, 0.2, generator=gen)
    if stacked:
        for i in range(net.n_members):
            net.draw_noise(i, gen)
        net.refresh_noise()
        net.set_noise_scale(torch.tensor(alphas))
    else:
        net.reset_noise(gen)
        net.set_noise_scale(alphas[0])


@pytest.mark.parametrize("kind", list(NETWORKS))
@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_single_network_gradients_equal_autograd(kind, loss, mode):
    agent, extra = NETWORKS[kind]
    cfg = agent_config(agent, extra)
    torch.manual_seed(0)
    net = make_network(cfg, OBS_DIM, N_ACTIONS, GRID)
    _noisy_state(net, 1, False, [0.7])
    net.train(mode == "train")
    hand = HandGrad.of(net)
    assert hand is not None and not hand.stacked
    rng = np.random.default_rng(2)
    obs = _obs(rng, 16)
    actions = torch.from_numpy(rng.integers(0, N_ACTIONS, 16))
    target = torch.from_numpy(rng.normal(size=16).astype(np.float32))
    features = net.encode(obs)
    with torch.no_grad():
        assert torch.equal(hand.forward(features, hand.weights()), net(obs))
    for lam in (1.0, 0.1):  # the smoothed loss scales the gradient by lam
        want_loss, want = _autograd_grads(
            net,
            lambda lam=lam: lam * td_loss(net.from_features(features), actions, target, kind=loss),
        )
        with torch.no_grad():
            scale = torch.ones(()) * lam
            got_loss, got = _hand_grads(net, hand, features, actions, target, scale, loss)
        assert torch.equal(got_loss * lam, want_loss)
        _assert_same(got, want)


@pytest.mark.parametrize("kind", ["mlp", "noisy", "improved", "improved_noisy_head_no_skip"])
@pytest.mark.parametrize("alphas", [[0.7, 0.7, 0.7], [1.2, 0.9, 0.4]])  # shared, per member
def test_stacked_network_gradients_equal_autograd(kind, alphas):
    agent, extra = NETWORKS[kind]
    cfg = agent_config(agent, extra + ["agent.learn_sigma=false"] * (kind == "noisy"))
    torch.manual_seed(0)
    net = make_ensemble_network(cfg, 3, OBS_DIM, N_ACTIONS, GRID)
    _noisy_state(net, 1, True, alphas)
    hand = HandGrad.of(net)
    assert hand is not None and hand.stacked
    rng = np.random.default_rng(2)
    obs = _obs(rng, 3, 16)
    actions = torch.from_numpy(rng.integers(0, N_ACTIONS, (3, 16)))
    target = torch.from_numpy(rng.normal(size=(3, 16)).astype(np.float32))
    features = net.encode(obs)
    with torch.no_grad():
        assert torch.equal(hand.forward(features, hand.weights()), net(obs))
    lam = 0.1
    want_loss, want = _autograd_grads(
        net,
        lambda: (lam * td_loss_per_member(net.from_features(features), actions, target)).sum(),
    )
    with torch.no_grad():
        got_loss, got = _hand_grads(
            net, hand, features, actions, target, torch.ones(3) * lam, "mse"
        )
    assert torch.equal((lam * got_loss).sum(), want_loss)
    _assert_same(got, want, close=_products_differ(net, batch=16))
    if kind == "noisy":  # frozen sigmas get no gradient either way
        assert all(p.grad is None for n, p in net.named_parameters() if "sigma" in n)


def test_other_networks_keep_autograd():
    class Custom(MLPQNetwork):
        def forward(self, obs):
            return 2 * super().forward(obs)

    assert affine_chain(Custom(OBS_DIM, N_ACTIONS)) is None
    assert affine_chain(nn.Sequential(nn.Linear(3, 4))) is None
    assert HandGrad.of(Custom(OBS_DIM, N_ACTIONS)) is None
    net = MLPQNetwork(OBS_DIM, N_ACTIONS)
    net.net[1] = nn.Tanh()
    assert affine_chain(net) is None


def _transition(rng, shape):
    return (
        _obs(rng, *shape).numpy(),
        rng.normal(size=shape),
        _obs(rng, *shape).numpy(),
        rng.random(shape) < 0.1,
    )


@pytest.mark.parametrize(
    "agent, extra",
    [
        ("dqn", []),
        ("double_dqn", ['agent.encoding="raw"']),
        ("noisy_dqn", ["agent.noise_reset_every=4", "agent.target_update_every=5"]),
        ("improved_noisy_dqn", []),
        ("improved_noisy_dqn", ["agent.noisy_head=true", 'agent.loss="huber"']),
    ],
)
def test_agent_steps_by_hand_equal_autograd_steps(agent, extra):
    """Whole training steps (act, schedules, learn) with and without the hand-written path:
    the same actions, losses and parameters after every step, single and stacked. alpha stops
    changing after 12 steps and the noise is kept for several, so the kept noisy weights are
    reused between an act and a learn step, and must be dropped after each update."""
    extra = extra + ["agent.alpha_decay_steps=12"] * agent.startswith("improved")
    cfg = agent_config(agent, extra + ["agent.warmup_steps=10", "agent.grad_clip=0.5"])
    hand, auto = (make_agent(cfg, OBS_DIM, N_ACTIONS, 200, seed=4) for _ in range(2))
    ens_hand, ens_auto = (EnsembleAgent(cfg, OBS_DIM, N_ACTIONS, 200, [4, 5]) for _ in range(2))
    assert hand.hand_grad and ens_hand.hand_grad
    auto.hand_grad = ens_auto.hand_grad = False
    assert not auto.hand_grad and not ens_auto.hand_grad
    # stacked: bit for bit where this CPU's two weight-gradient products agree (_products_agree)
    exact = not any(_products_differ(ens_hand.online, batch=8))
    buffer = EnsembleReplayBuffer(2, (OBS_DIM,), capacity=64)
    data = np.random.default_rng(5)
    for step in range(1, 41):
        obs, rewards, next_obs, terminated = _transition(data, (2,))
        actions = ens_hand.act(obs)
        assert actions.tolist() == ens_auto.act(obs).tolist()
        assert hand.act(obs[0]) == auto.act(obs[0])
        buffer.add([0, 1], obs, actions, rewards, next_obs, terminated)
        for a in (hand, auto):
            a.after_step(step, 0.3)
        for a in (ens_hand, ens_auto):
            a.after_step(step, [0.2, 0.8])
        if step > 8:
            batch = buffer.sample([0, 1], 8, [np.random.default_rng(step)] * 2)
            single = type(batch)(*(t[0] for t in batch))
            assert hand.learn(single) == auto.learn(single)
            losses_hand, losses_auto = ens_hand.learn(batch), ens_auto.learn(batch)
            if exact:
                assert losses_hand == losses_auto
            else:
                np.testing.assert_allclose(losses_hand, losses_auto, rtol=1e-4, atol=1e-7)
            for x, y in ((hand, auto), (ens_hand, ens_auto)):
                for net in ("online", "target"):
                    for p, q in zip(
                        getattr(x, net).parameters(), getattr(y, net).parameters(), strict=True
                    ):
                        if exact or x is hand:
                            assert torch.equal(p, q)
                        else:
                            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)


def test_clip_grad_norm_equals_torch_clip_grad_norm():
    rng = torch.Generator().manual_seed(0)
    unit = [torch.randn(shape, generator=rng) for shape in ((7, 3), (5,), (2, 2))]
    norm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in unit])))
    # below, above and at the threshold (where the coefficient rounds to 1 or just under),
    # across magnitudes, and a NaN gradient
    scales = [0.01, 100.0, float("nan")] + [10.0**k for k in range(-4, 5)]
    scales += [1.5 / norm * (1 + d) for d in (-1e-6, -1e-7, 0.0, 1e-7, 1e-6)]
    for scale in scales:
        grads = [g * scale for g in unit]
        params = [nn.Parameter(torch.zeros_like(g)) for g in grads]
        for p, g in zip(params, grads, strict=True):
            p.grad = g.clone()
        want = nn.utils.clip_grad_norm_(params, 1.5, foreach=True)
        got = clip_grad_norm(grads, 1.5)
        assert _same(got, want)
        for p, g in zip(params, grads, strict=True):
            assert _same(g, p.grad)


def _same(a, b):
    """Equal, bit for bit, NaNs in the same places."""
    return torch.equal(torch.nan_to_num(a, nan=7.0), torch.nan_to_num(b, nan=7.0)) and bool(
        (a.isnan() == b.isnan()).all()
    )


def test_noisy_weights_are_kept_until_what_they_depend_on_changes():
    cfg = agent_config("noisy_dqn")
    torch.manual_seed(0)
    net = make_network(cfg, OBS_DIM, N_ACTIONS, GRID)
    hand = HandGrad.of(net)
    first = hand.weights()
    assert hand.weights() is first  # nothing changed

    def fresh():
        hand.clear()
        return hand.weights()

    for change in (
        lambda: net.reset_noise(torch.Generator().manual_seed(1)),
        lambda: net.set_noise_scale(0.3),
        lambda: net.eval(),
        lambda: net.train(),
        lambda: torch._foreach_lerp_(
            list(net.parameters()), [p + 1 for p in net.parameters()], 0.5
        ),
    ):
        before = hand.weights()
        with torch.no_grad():
            change()
        after = hand.weights()
        assert after is not before
        for (w, b, _), (w2, b2, _) in zip(after, fresh(), strict=True):
            assert torch.equal(w, w2) and torch.equal(b, b2)


@pytest.mark.parametrize("encoding", ["raw", "local"])
@pytest.mark.parametrize("stacked", [False, True])
def test_encode_pair_is_each_batch_encoded(encoding, stacked):
    cfg = agent_config("dqn", [f"agent.encoding={encoding}"])
    net = (
        make_ensemble_network(cfg, 2, OBS_DIM, N_ACTIONS)
        if stacked
        else make_network(cfg, OBS_DIM, N_ACTIONS, GRID)
    )
    rng = np.random.default_rng(0)
    shape = (2, 6) if stacked else (6,)
    obs, next_obs = _obs(rng, *shape), _obs(rng, *shape)
    now, nxt = encode_pair(net, obs, next_obs, dim=len(shape) - 1)
    assert torch.equal(now, net.encode(obs)) and torch.equal(nxt, net.encode(next_obs))
    if encoding == "raw":  # no encoder: the batches themselves, no copy
        assert now is obs and nxt is next_obs
