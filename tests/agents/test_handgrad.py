"""uavnav.agents.handgrad: the hand-written backward of a stacked network gives autograd's
gradients bit for bit (one thread, CPU), and the build-time probe check catches a network
whose module was edited behind the hand-written chain's back."""

import numpy as np
import pytest
import torch
from torch import nn

from conftest import (
    N_ACTIONS,
    NETWORKS,
    OBS_DIM,
    agent_config,
    network_config,
    paper_obs,
    stacked_network,
)
from uavnav.agents import networks, variants
from uavnav.agents.buffer import ReplayBuffer, ReplayBufferSamples
from uavnav.agents.handgrad import HandGrad, affine_chain, td_loss_grad
from uavnav.agents.networks import MLPQNetwork
from uavnav.agents.stacked import EnsembleQNetwork
from uavnav.agents.targets import td_loss
from uavnav.agents.variants import EnsembleAgent, make_agent

pytestmark = pytest.mark.usefixtures("one_thread")

SEEDS = [3, 4, 5]
TOTAL = 5000  # env steps (the warm-up-cosine schedule needs more than its 1000)
#: noise scales shared by every member, and one per member (NoisyLinear's op, _NoisyParameter)
ALPHAS = {"shared": [0.7, 0.7, 0.7], "per_member": [1.2, 0.9, 0.4]}


def _grads(params):
    return [None if p.grad is None else p.grad.clone() for p in params]


def _assert_same(got, want):
    """Each gradient bit for bit (None where the other is None)."""
    assert len(got) == len(want)
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        assert (g is None) == (w is None), k
        assert w is None or torch.equal(g, w), k


def _noisy_state(net, seed, alphas):
    """Random sigmas and noise (so every term matters) and one alpha per member."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in net.named_parameters():
            if "sigma" in name:
                p.uniform_(0.01, 0.2, generator=gen)
    if net.noisy_layers:
        net.reset_noise([torch.Generator().manual_seed(seed + i) for i in range(net.n_members)])
        net.set_noise_scale(alphas)


def _autograd(net, features, actions, target, lam, kind):
    for p in net.parameters():
        p.grad = None
    loss = td_loss(net.from_features(features), actions, target, kind=kind)
    (loss * lam).sum().backward()
    return loss.detach(), _grads(net.parameters())


def _by_hand(net, hand, features, actions, target, lam, kind):
    for p in net.parameters():
        p.grad = None
    with torch.no_grad():
        weights = hand.weights()
        tape: list = []
        q = hand.forward(features, weights, tape)
        scale = torch.full((net.n_members,), lam)
        loss, grad_q = td_loss_grad(q, actions, target, scale, kind)
        hand.backward(tape, weights, grad_q)
    return loss, _grads(net.parameters())


# ---------------------------------------------------------------- one stacked network


@pytest.mark.parametrize("kind", list(NETWORKS))
@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("alphas", list(ALPHAS))
def test_stacked_network_gradients_equal_autograd(kind, loss, mode, alphas):
    net, _ = stacked_network(network_config(kind), SEEDS)
    _noisy_state(net, 1, ALPHAS[alphas])
    net.train(mode == "train")
    hand = HandGrad.of(net)
    assert hand is not None
    rng = np.random.default_rng(2)
    obs = paper_obs(rng, 3, 16)
    actions = torch.from_numpy(rng.integers(0, N_ACTIONS, (3, 16)))
    target = torch.from_numpy(rng.normal(size=(3, 16)).astype(np.float32))
    features = net.encode(obs)
    with torch.no_grad():
        assert torch.equal(hand.forward(features, hand.weights()), net(obs))
    for lam in (1.0, 0.1):  # the smoothed loss scales the gradient by lam
        want_loss, want = _autograd(net, features, actions, target, lam, loss)
        got_loss, got = _by_hand(net, hand, features, actions, target, lam, loss)
        assert torch.equal(got_loss, want_loss)
        _assert_same(got, want)
    frozen = [p for n, p in net.named_parameters() if "sigma" in n and not p.requires_grad]
    assert all(p.grad is None for p in frozen)  # frozen sigmas get no gradient either way
    if mode == "eval":  # sigma took no part
        assert all(p.grad is None for n, p in net.named_parameters() if "sigma" in n)


@pytest.mark.parametrize("kind", ["mse", "huber"])
def test_td_loss_grad_is_td_loss_and_its_autograd_gradient(kind):
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(3, 16, N_ACTIONS, generator=gen) * 3
    actions = torch.randint(0, N_ACTIONS, (3, 16), generator=gen)
    target = torch.randn(3, 16, generator=gen) * 3  # errors either side of huber's delta
    scale = torch.tensor([1.0, 0.1, 0.5])
    loss, grad = td_loss_grad(q, actions, target, scale, kind)
    leaf = q.clone().requires_grad_()
    want = td_loss(leaf, actions, target, kind=kind)
    (want * scale).sum().backward()
    assert torch.equal(loss, want.detach())
    assert torch.equal(grad, leaf.grad)
    with pytest.raises(ValueError, match="kind"):
        td_loss_grad(q, actions, target, scale, "l1")


def test_other_networks_keep_autograd(monkeypatch):
    class Custom(MLPQNetwork):
        def forward(self, obs):
            return 2 * super().forward(obs)

    assert affine_chain(EnsembleQNetwork([Custom(OBS_DIM, N_ACTIONS)] * 2)) is None
    assert HandGrad.of(EnsembleQNetwork([Custom(OBS_DIM, N_ACTIONS)])) is None
    assert affine_chain(EnsembleQNetwork([nn.Sequential(nn.Linear(3, 4))])) is None
    net = MLPQNetwork(OBS_DIM, N_ACTIONS)
    net.net[1] = nn.Tanh()
    assert affine_chain(EnsembleQNetwork([net])) is None
    # an agent of such a network trains through autograd, fast path or not
    monkeypatch.setattr(variants, "make_network", lambda cfg, d, a, g=15: Custom(d, a))
    agent = EnsembleAgent(agent_config("dqn"), OBS_DIM, N_ACTIONS, TOTAL, [0, 1])
    assert agent.hand is None
    _, want = _agent_gradients(agent, 0.5, hand=False)
    _, got = _agent_gradients(agent, 0.5, hand=True)
    _assert_same(got, want)


def test_noisy_weights_are_kept_until_what_they_depend_on_changes():
    net, _ = stacked_network(agent_config("noisy_dqn"), SEEDS)
    hand = HandGrad.of(net)
    first = hand.weights()
    assert hand.weights() is first  # nothing changed

    def fresh():
        hand.clear()
        return hand.weights()

    for change in (
        lambda: net.reset_noise([torch.Generator().manual_seed(i) for i in range(3)]),
        lambda: net.set_noise_scale([0.3, 0.3, 0.3]),
        lambda: net.set_noise_scale([0.3, 0.2, 0.3]),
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
def test_encode_pair_is_each_batch_encoded(encoding):
    agent = EnsembleAgent(
        agent_config("dqn", [f'agent.encoding="{encoding}"']), OBS_DIM, N_ACTIONS, TOTAL, [0, 1]
    )
    rng = np.random.default_rng(0)
    obs, next_obs = paper_obs(rng, 2, 6), paper_obs(rng, 2, 6)
    now, nxt = agent._encode_pair(obs, next_obs)
    assert torch.equal(now, agent.online.encode(obs))
    assert torch.equal(nxt, agent.online.encode(next_obs))
    if encoding == "raw":  # no encoder: the batches themselves, no copy
        assert now is obs and nxt is next_obs


# ---------------------------------------------------------------- the agent's gradients


def _batch(rng, n_members=3, batch=16):
    return ReplayBufferSamples(
        paper_obs(rng, n_members, batch),
        torch.from_numpy(rng.integers(0, N_ACTIONS, (n_members, batch))),
        torch.from_numpy(rng.normal(size=(n_members, batch)).astype(np.float32)),
        paper_obs(rng, n_members, batch),
        torch.from_numpy((rng.random((n_members, batch)) < 0.2).astype(np.float32)),
    )


def _agent_gradients(agent, grad_scale, hand, seed=9):
    loss = agent._gradients(_batch(np.random.default_rng(seed), agent.n_members), grad_scale, hand)
    return loss, _grads(agent._online_params)


@pytest.mark.parametrize(
    "kind",
    [
        "mlp",
        "raw_encoding",
        "noisy",
        "noisy_frozen_sigma_head_bias",
        "improved",
        "improved_linear_head_learn_sigma",
        "improved_noisy_head_no_skip",
    ],
)
@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_agent_gradients_by_hand_equal_autograd_bit_for_bit(kind, loss, double, mode):
    """``EnsembleAgent._gradients`` through the hand-written path and through autograd: the same
    losses and ``.grad`` bits, with a different alpha per member, random sigmas and noise."""
    cfg = network_config(kind, [f'agent.loss="{loss}"', f"agent.double={str(double).lower()}"])
    agent = EnsembleAgent(cfg, OBS_DIM, N_ACTIONS, TOTAL, SEEDS)
    assert agent.hand is not None
    for k, net in enumerate((agent.online, agent.target)):
        _noisy_state(net, 10 * k, ALPHAS["per_member"])
        net.train(mode == "train")
    for grad_scale in (1.0, 0.1):
        want_loss, want = _agent_gradients(agent, grad_scale, hand=False)
        got_loss, got = _agent_gradients(agent, grad_scale, hand=True)
        assert torch.equal(got_loss, want_loss)
        _assert_same(got, want)
        for p, g in zip(agent._online_params, got, strict=True):
            if not p.requires_grad:  # frozen sigmas
                assert g is None
            elif mode == "train":  # in eval mode the sigmas take no part
                assert g is not None


def _transition(rng, shape):
    return (
        paper_obs(rng, *shape).numpy(),
        rng.normal(size=shape),
        paper_obs(rng, *shape).numpy(),
        rng.random(shape) < 0.1,
    )


@pytest.mark.parametrize(
    "agent, extra",
    [
        ("dqn", []),
        ("double_dqn", ['agent.encoding="raw"']),
        ("noisy_dqn", ["agent.noise_reset_every=4", "agent.target_update_every=5"]),
        ("improved_noisy_dqn", []),
        ("improved_noisy_dqn", ["agent.noisy_head=false", 'agent.loss="huber"']),
    ],
)
def test_agent_steps_by_hand_equal_autograd_steps(agent, extra):
    """Whole training steps (act, schedules, learn) with ``agent.fast_path`` true and false:
    the same actions, losses and parameters after every step, bit for bit, single and
    stacked. alpha stops changing after 12 steps and the noise is kept for several, so the
    kept noisy weights are reused between an act and a learn step, and must be dropped after
    each update."""
    extra = extra + ["agent.alpha_decay_steps=12"] * agent.startswith("improved")
    extra = extra + ["agent.warmup_steps=10", "agent.grad_clip=0.5"]
    cfg, cfg_auto = (
        agent_config(agent, extra + [f"agent.fast_path={f}"]) for f in ("true", "false")
    )
    hand, auto = (
        make_agent(cfg, OBS_DIM, N_ACTIONS, 200, seed=4),
        make_agent(cfg_auto, OBS_DIM, N_ACTIONS, 200, seed=4),
    )
    ens_hand = EnsembleAgent(cfg, OBS_DIM, N_ACTIONS, 200, [4, 5])
    ens_auto = EnsembleAgent(cfg_auto, OBS_DIM, N_ACTIONS, 200, [4, 5])
    assert hand.core.hand is not None and ens_hand.hand is not None
    assert auto.core.hand is None and ens_auto.hand is None
    buffer = ReplayBuffer((OBS_DIM,), capacity=64, rows=2)
    data = np.random.default_rng(5)
    for step in range(1, 41):
        obs, rewards, next_obs, terminated = _transition(data, (2,))
        actions = ens_hand.act(obs)
        assert actions.tolist() == ens_auto.act(obs).tolist()
        assert hand.act(obs[0]) == auto.act(obs[0])
        buffer.add(obs, actions, rewards, next_obs, terminated)
        for a in (hand, auto):
            a.after_step(step, 0.3)
        for a in (ens_hand, ens_auto):
            a.after_step(step, [0.2, 0.8])
        if step > 8:
            batch = buffer.sample(8, [np.random.default_rng(step)] * 2)
            single = type(batch)(*(t[0] for t in batch))
            assert hand.learn(single) == auto.learn(single)
            assert ens_hand.learn(batch) == ens_auto.learn(batch)
            for x, y in ((hand, auto), (ens_hand, ens_auto)):
                for net in ("online", "target"):
                    for p, q in zip(
                        getattr(x, net).parameters(), getattr(y, net).parameters(), strict=True
                    ):
                        assert torch.equal(p, q)


# ---------------------------------------------------------------- the build-time probe check


def _edited_block_forward(self, h):
    return 2 * (h + torch.relu(self.noisy(h)))


def test_probe_check_catches_an_edited_module(monkeypatch):
    """An edit to ``NoisyResidualBlock.forward`` leaves the hand-written chain (read from the
    layers) as it was: building the agent stops with one line naming agent.fast_path; with
    ``agent.fast_path = false`` it builds and the edit reaches acting and training."""
    cfg = agent_config("improved_noisy_dqn")
    cfg_auto = agent_config("improved_noisy_dqn", ["agent.fast_path=false"])
    rng = np.random.default_rng(3)
    obs = paper_obs(rng, 64).numpy()
    # before the edit: the module's own numbers
    ens_before = EnsembleAgent(cfg_auto, OBS_DIM, N_ACTIONS, TOTAL, SEEDS)
    _, grads_before = _agent_gradients(ens_before, 0.1, hand=False)
    single_before = make_agent(cfg_auto, OBS_DIM, N_ACTIONS, TOTAL, seed=3)
    q_before = single_before.q_values(obs)
    greedy_before = [single_before.greedy(o) for o in obs]

    monkeypatch.setattr(networks.NoisyResidualBlock, "forward", _edited_block_forward)
    for build in (
        lambda: EnsembleAgent(cfg, OBS_DIM, N_ACTIONS, TOTAL, SEEDS),
        lambda: make_agent(cfg, OBS_DIM, N_ACTIONS, TOTAL, seed=3),
    ):
        with pytest.raises(ValueError, match=r"^agent\.fast_path: .*ImprovedNoisyQNetwork") as err:
            build()
        assert "\n" not in str(err.value)

    ens = EnsembleAgent(cfg_auto, OBS_DIM, N_ACTIONS, TOTAL, SEEDS)
    assert ens.hand is None
    loss, grads = _agent_gradients(ens, 0.1, hand=False)
    assert torch.isfinite(loss).all()
    changed = [
        g is not None and not torch.equal(g, w) for g, w in zip(grads, grads_before, strict=True)
    ]
    assert any(changed)  # the edit reaches training
    # the single-seed agent acts (noise) and evaluates (mean weights) through the edit
    single = make_agent(cfg_auto, OBS_DIM, N_ACTIONS, TOTAL, seed=3)
    q = single.q_values(obs)
    assert not np.allclose(q, q_before)
    assert [single.act(o) for o in obs] == q.argmax(axis=1).tolist()
    with torch.no_grad():
        q_eval = single.online.eval()(torch.from_numpy(obs)).numpy()
    greedy = [single.greedy(o) for o in obs]
    assert greedy == q_eval.argmax(axis=1).tolist()
    assert greedy != greedy_before


def _state_equal(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_state_equal(a[k], b[k]) for k in a)
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return a == b


@pytest.mark.parametrize("kind", ["mlp", "noisy", "improved"])
def test_probe_check_draws_no_random_numbers(kind):
    """``_hand_pair`` (the probe check) changes neither the global RNG nor any member's noise
    generator, parameter or noise: agents built with the fast path on and off start alike."""
    cfg = network_config(kind)
    torch.manual_seed(123)
    agent = EnsembleAgent(cfg, OBS_DIM, N_ACTIONS, TOTAL, SEEDS)
    rng_state = torch.random.get_rng_state()
    generators = [g.get_state() for g in agent.noise_generators]
    states = [agent.member_state_dict(i) for i in range(3)]
    assert agent._hand_pair() is not None
    assert torch.equal(torch.random.get_rng_state(), rng_state)
    for g, state in zip(agent.noise_generators, generators, strict=True):
        assert torch.equal(g.get_state(), state)
    for i, state in enumerate(states):
        assert _state_equal(agent.member_state_dict(i), state)
    assert all(p.grad is None for p in agent._online_params)  # nothing kept

    # building with and without the check: the same initial state, the same global RNG after
    auto_cfg = network_config(kind, ["agent.fast_path=false"])
    after = []
    for c in (cfg, auto_cfg):
        torch.manual_seed(123)
        built = (
            EnsembleAgent(c, OBS_DIM, N_ACTIONS, TOTAL, SEEDS),
            make_agent(c, OBS_DIM, N_ACTIONS, TOTAL, seed=4),
        )
        after.append((built, torch.random.get_rng_state()))
    (fast, rng_fast), (slow, rng_slow) = after
    assert torch.equal(rng_fast, rng_slow)
    assert fast[0].hand is not None and slow[0].hand is None
    for i in range(3):
        assert _state_equal(fast[0].member_state_dict(i), slow[0].member_state_dict(i))
    assert _state_equal(fast[1].state_dict(), slow[1].state_dict())
