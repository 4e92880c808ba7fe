"""The four agents as compositions (docs/agents.md, "The agents"): each mechanism checked
inside the Agent."""

import numpy as np
import pytest
import torch

from uavnav import config as C
from uavnav.agents import Agent, NoisyLinear
from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.noisy import noisy_layers


def agent_for(name, *overrides, total=200_000):
    """The agent on the paper's 97-long vector, read raw unless an override says otherwise."""
    cfg = C.build({}, ["agent.encoding=raw", *overrides], agent=name)
    return Agent(cfg.agent, 97, 5, total, [0])


def batch(n=64, seed=0):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer((97,), 1000)
    for _ in range(200):
        buf.add(
            rng.random(97, dtype=np.float32),
            int(rng.integers(5)),
            float(rng.normal()),
            rng.random(97, dtype=np.float32),
            bool(rng.random() < 0.1),
        )
    return buf.sample(n, rng)


def test_agent_table_matches_the_spec():
    rows = {name: C.build({}, [], agent=name).agent for name in C.PAPER_AGENTS}
    dqn, ddqn, noisy, imp = (
        rows[n] for n in ("dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn")
    )
    assert (dqn.network, dqn.exploration, dqn.double, dqn.target_update) == (
        "mlp",
        "epsilon",
        False,
        "hard",
    )
    assert (ddqn.network, ddqn.double) == ("mlp", True)
    assert (
        noisy.network,
        noisy.exploration,
        noisy.noise_reset_every,
        noisy.adaptive_alpha,
        noisy.double,
    ) == ("noisy", "noise", 1, False, False)
    assert (
        imp.network,
        imp.double,
        imp.target_update,
        imp.tau,
        imp.loss_smoothing,
        imp.lr_schedule,
    ) == ("improved", True, "soft", 0.005, 0.1, "warmup_cosine")
    # ours (README deviations; docs/decisions.md)
    assert (
        imp.noise_reset_every,
        imp.noisy_head,
        imp.head_bias_sigma,
        imp.learn_sigma,
        imp.alpha_decay_steps,
    ) == (40, True, 0.5, False, 150_000)
    assert all(cfg.encoding == "local" for cfg in rows.values())
    for cfg in rows.values():
        assert (cfg.gamma, cfg.batch_size, cfg.buffer_size, cfg.grad_clip, cfg.lr) == (
            0.99,
            64,
            50_000,
            10.0,
            3e-4,
        )
    for cfg in (dqn, ddqn, noisy):
        assert cfg.lr_schedule == "constant" and cfg.target_update_every == 1000
    assert (dqn.eps_start, dqn.eps_end, dqn.eps_decay_steps) == (1.0, 0.05, 50_000)


def test_epsilon_schedule_inside_the_agent():
    agent = agent_for("dqn")
    agent.after_step(25_000, 0.0)
    assert agent.epsilon == pytest.approx(1.0 - 0.95 * 0.5)
    agent.after_step(80_000, 0.0)
    assert agent.epsilon == pytest.approx(0.05)


@pytest.mark.parametrize(
    ("step", "p", "alpha"),
    [
        (25_000, 0.2, (0.1 + 0.9 * 0.5) * 1.2),
        (25_000, 0.5, 0.1 + 0.9 * 0.5),
        (50_000, 0.9, 0.1 * 0.9),
        (100_000, 0.9, 0.1 * 0.9),
    ],
)
def test_adaptive_alpha_reaches_every_noisy_layer(step, p, alpha):
    agent = agent_for("improved_noisy_dqn", "agent.alpha_decay_steps=50000")
    agent.after_step(step, p)
    assert agent.alpha == pytest.approx([alpha])
    for net in (agent.online.member(0), agent.target.member(0)):
        layers = [m for m in net.modules() if isinstance(m, NoisyLinear)]
        assert len(layers) == 3  # two residual blocks and the noisy head
        assert all(float(m.noise_scale) == pytest.approx(alpha) for m in layers)


def test_noise_resampled_every_k_steps_on_both_networks():
    agent = agent_for("improved_noisy_dqn", "agent.noise_reset_every=10")
    seen_online, seen_target = [], []
    for step in range(1, 31):  # member(0) is a copy: read it afresh
        before_o, before_t = (
            agent.online.member(0).blocks[0].noisy.eps_in,
            agent.target.member(0).blocks[0].noisy.eps_in,
        )
        agent.after_step(step, 0.0)
        seen_online.append(not torch.equal(before_o, agent.online.member(0).blocks[0].noisy.eps_in))
        seen_target.append(not torch.equal(before_t, agent.target.member(0).blocks[0].noisy.eps_in))
    resampled = [s for s, changed in zip(range(1, 31), seen_online, strict=False) if changed]
    assert resampled == [10, 20, 30]
    assert seen_target == seen_online


def test_noisynet_resamples_every_step_with_alpha_one():
    agent = agent_for("noisy_dqn")

    def eps_in():  # member(0) is a copy: read it afresh
        return next(
            m for m in agent.online.member(0).modules() if isinstance(m, NoisyLinear)
        ).eps_in

    for step in range(1, 4):
        before = eps_in()
        agent.after_step(step, 0.0)
        assert not torch.equal(before, eps_in())
    assert agent.alpha == [1.0]


def test_hard_target_copy_every_c_updates():
    agent = agent_for("dqn", "agent.target_update_every=3")
    b = batch()
    params = lambda net: torch.cat([p.detach().flatten() for p in net.parameters()])  # noqa: E731
    for update in range(1, 7):
        agent.learn(b)
        same = torch.equal(params(agent.online.member(0)), params(agent.target.member(0)))
        assert same == (update % 3 == 0)


def test_soft_update_after_each_step():
    agent = agent_for("improved_noisy_dqn")
    old_target = [p.detach().clone() for p in agent.target.member(0).parameters()]
    agent.learn(batch())
    for old, new, online in zip(
        old_target,
        agent.target.member(0).parameters(),
        agent.online.member(0).parameters(),
        strict=False,
    ):
        torch.testing.assert_close(new, 0.995 * old + 0.005 * online.detach())


def test_learning_rate_schedule_in_the_agent():
    agent = agent_for("improved_noisy_dqn", "agent.warmup_steps=4", total=12)
    b = batch(8)
    lrs = []
    for _ in range(12):
        lrs.append(agent.lr)
        agent.learn(b)
    lrs.append(agent.lr)
    # update n uses eta_n: 1/4, 2/4, 3/4, 1 of 3e-4, then cosine down to 0 at n = 12
    assert lrs[:4] == pytest.approx([3e-4 * k / 4 for k in (1, 2, 3, 4)])
    assert lrs[4] == pytest.approx(3e-4 * (1 + np.cos(np.pi * 1 / 8)) / 2)
    assert lrs[-1] == pytest.approx(0.0, abs=1e-12)
    assert agent_for("dqn").lr == 3e-4


def test_smoothed_loss_recursion_in_learn():
    agent = agent_for("improved_noisy_dqn")
    b = batch()
    raw1, smooth1 = agent.learn(b)
    raw2, smooth2 = agent.learn(b)
    assert smooth1 == pytest.approx(0.1 * raw1, rel=1e-5)
    assert smooth2 == pytest.approx(0.1 * raw2 + 0.9 * smooth1, rel=1e-5)
    raw, plain = agent_for("dqn").learn(b)
    assert raw == plain


def test_greedy_uses_mean_weights():
    agent = agent_for("noisy_dqn")
    obs = np.random.default_rng(1).random(97, dtype=np.float32)
    first = agent.greedy(obs)
    for step in range(1, 20):
        agent.after_step(step, 0.0)
        assert agent.greedy(obs) == first
    assert agent.online.member(0).training  # evaluation leaves the training mode as it was


def test_agent_state_round_trip():
    agent = agent_for("improved_noisy_dqn")
    agent.learn(batch())
    agent.after_step(5, 0.2)
    state = agent.state_dict()
    other = agent_for("improved_noisy_dqn")
    other.load_state_dict(state)
    obs = torch.rand(4, 97)
    torch.testing.assert_close(other.online.member(0)(obs), agent.online.member(0)(obs))
    assert other.alpha == agent.alpha and other.updates == agent.updates


def test_onehot_encoding_reads_the_paper_vector():
    import gymnasium as gym

    from uavnav.agents.encoders import OneHotCoordinates

    env = gym.make("uavnav/UAVNav-v0").unwrapped
    obs, _ = env.reset(seed=4)
    env.step(0)
    obs, *_ = env.step(1)  # the UAV at (1, 1)
    enc = OneHotCoordinates(15, len(env.obstacles))
    out = enc(torch.from_numpy(obs).unsqueeze(0))[0]
    assert out.shape == (2 * 15 + 225 + 1,)
    assert out[:15].argmax() == 1 and out[15:30].argmax() == 1 and out[:30].sum() == 2
    occupancy = out[30:255].reshape(15, 15).bool().numpy()
    np.testing.assert_array_equal(occupancy, env.tables.occupancy)
    assert out[-1] == pytest.approx(obs[-1])
    agent = agent_for("improved_noisy_dqn", "agent.encoding=onehot")
    assert agent.online.member(0)(torch.from_numpy(obs).unsqueeze(0)).shape == (1, 5)
    assert len(noisy_layers(agent.online.member(0))) == 3


def test_local_view_reads_the_window_around_the_uav():
    import gymnasium as gym

    from uavnav.agents.encoders import LocalView

    env = gym.make("uavnav/UAVNav-v0").unwrapped
    env.reset(
        seed=0, options={"random_obstacles": [[5, 5], [5, 6], [5, 7], [6, 6], [9, 1], [9, 2]]}
    )
    obs, *_ = env.step(1)  # (1, 0)
    obs, *_ = env.step(1)  # (2, 0): the wall x = 3 to the right, the grid edge below
    enc = LocalView(15, len(env.obstacles))
    out = enc(torch.from_numpy(obs).unsqueeze(0))[0]
    assert out.shape == (225 + 25 + 1,)
    assert out[:225].argmax() == 2 * 15 + 0 and out[:225].sum() == 1
    window = out[225:250].reshape(5, 5)  # [dx + 2, dy + 2]
    assert window[3, 2] == 1  # (3, 0): the wall
    assert window[2, 1] == 1 and window[2, 0] == 1  # below the grid: blocked
    assert window[2, 2] == 0 and window[1, 3] == 0  # the UAV's cell, (1, 1)
    assert window[3, 3] == 1 and window[3, 4] == 1  # (3, 1), (3, 2): the wall
    assert window[4, 4] == 0  # (4, 2) is free


def test_raw_window_is_the_paper_vector_then_the_local_window():
    import gymnasium as gym

    from uavnav.agents.encoders import LocalView, RawWithWindow

    env = gym.make("uavnav/UAVNav-v0").unwrapped
    obs, _ = env.reset(seed=3)
    obs, *_ = env.step(1)
    batch = torch.from_numpy(obs).unsqueeze(0)
    out = RawWithWindow(15, len(env.obstacles))(batch)[0]
    assert out.shape == (len(obs) + 25,)
    np.testing.assert_array_equal(out[: len(obs)].numpy(), obs)
    local = LocalView(15, len(env.obstacles))(batch)[0]
    np.testing.assert_array_equal(out[len(obs) :].numpy(), local[225:250].numpy())
    agent = agent_for("dqn", "agent.encoding=raw_window")
    assert agent.online.member(0)(batch).shape == (1, 5)


@pytest.mark.parametrize(
    ("agent", "extra"), [("improved_noisy_dqn", "agent.noisy_head=true"), ("noisy_dqn", None)]
)
def test_head_bias_sigma_sets_the_value_heads_bias_noise(agent, extra):
    from uavnav.agents.noisy import NoisyLinear

    settings = ["agent.head_bias_sigma=1.5"] + ([extra] if extra else [])
    net = agent_for(agent, *settings).online.member(0)
    layers = [m for m in net.modules() if isinstance(m, NoisyLinear)]
    head = layers[-1]
    assert head.out_features == 5
    assert torch.all(head.bias_sigma == 1.5)
    assert torch.allclose(head.weight_sigma, torch.full_like(head.weight_sigma, 0.5 / 128**0.5))
    for layer in layers[:-1]:  # the other layers keep sigma0 / sqrt(fan_in)
        expected = 0.5 / layer.in_features**0.5
        assert torch.allclose(layer.bias_sigma, torch.full_like(layer.bias_sigma, expected))
    plain = [
        m
        for m in agent_for(agent, "agent.head_bias_sigma=0", *settings[1:])
        .online.member(0)
        .modules()
    ]
    assert isinstance(plain[-1], NoisyLinear)
    assert torch.allclose(plain[-1].bias_sigma, torch.full((5,), 0.5 / 128**0.5))


def test_learn_sigma_false_keeps_the_noise_scales_fixed():
    agent = agent_for("improved_noisy_dqn", "agent.noisy_head=true", "agent.learn_sigma=false")
    before = dict(agent.online.member(0).named_parameters())  # member(0) is a copy
    agent.learn(batch())
    params = dict(agent.online.member(0).named_parameters())
    for name, value in params.items():
        if name.endswith("_sigma"):
            assert torch.equal(value, before[name]), name
            assert not value.requires_grad
    assert not torch.equal(params["head.weight_mu"], before["head.weight_mu"])
    learnt = agent_for("improved_noisy_dqn", "agent.noisy_head=true", "agent.learn_sigma=true")
    sigma_before = learnt.online.member(0).head.weight_sigma.detach()
    learnt.learn(batch())
    assert not torch.equal(learnt.online.member(0).head.weight_sigma, sigma_before)


def test_local_view_reads_the_grid_observation_as_the_paper_vector():
    import gymnasium as gym

    from uavnav.agents.encoders import make_encoder

    views = []
    for mode in ("paper", "grid"):
        env = gym.make("uavnav/UAVNav-v0", obs_mode=mode).unwrapped
        env.reset(seed=7)
        for action in (0, 0, 1, 1, 0):
            obs, *_ = env.step(action)
        enc, width = make_encoder("local", 15, len(obs))
        out = enc(torch.from_numpy(obs).unsqueeze(0))[0]
        assert out.shape == (width,) == (225 + 25 + 1,)
        views.append(out)
    torch.testing.assert_close(views[0], views[1])
