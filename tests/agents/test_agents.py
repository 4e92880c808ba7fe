"""The four agents as compositions (docs/agents.md, "The agents"): each mechanism checked
inside the Agent."""

import numpy as np
import pytest
import torch
from torch import nn

from uavnav import config as C
from uavnav.agents import Agent, NoisyLinear, QNetwork, ReplayBufferSamples, register_network
from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.noisy import noisy_layers, signed_sqrt
from uavnav.agents.variants import NETWORKS
from uavnav.config import NETWORK_NAMES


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


def test_onehot_encoding_hand_case_on_a_larger_grid():
    from uavnav.agents.encoders import OneHotCoordinates

    # A = 23, the UAV at (13, 2), one obstacle at (5, 13), sigma 0.25. In float32 13 / 22 is
    # 0.59090906 and times 22 it is 12.9999995: the cell must be rounded, not truncated.
    a = 23
    obs = torch.tensor([[13 / 22, 2 / 22, 5 / 22, 13 / 22, 0.25]], dtype=torch.float32)
    out = OneHotCoordinates(a, 1)(obs)[0]
    assert out.shape == (2 * a + a * a + 1,)
    want = torch.zeros(2 * a + a * a + 1)
    want[13] = 1.0  # onehot(x)
    want[a + 2] = 1.0  # onehot(y)
    want[2 * a + 5 * a + 13] = 1.0  # occupancy, index x * A + y
    want[-1] = 0.25
    torch.testing.assert_close(out, want)


def test_eps_greedy_random_actions_cover_every_action():
    agent = agent_for("dqn")  # epsilon 1 before the first step: every action is a random draw
    obs = np.random.default_rng(0).random(97, dtype=np.float32)
    assert {agent.act(obs) for _ in range(200)} == {0, 1, 2, 3, 4}


# ---------------------------------------------------------------- hand-set Q tables
# Two one-hot states and two actions: Q(s) = W s + b is column W[:, s] of a Q table (b = 0).
# Online:  Q(s0) = [1, 2], Q(s1) = [4, 3];  target: Q(s0) = [0, 0], Q(s1) = [6, 8].
W_ONLINE = torch.tensor([[1.0, 4.0], [2.0, 3.0]])
W_TARGET = torch.tensor([[0.0, 6.0], [0.0, 8.0]])
S0, S1 = [1.0, 0.0], [0.0, 1.0]
# rows: (s0, a=1, r=1, s1), (s1, a=0, r=-1, s1, terminal), (s0, a=0, r=0.5, s1): Q(s, a) = [2, 4, 1]
TABLE_BATCH = ReplayBufferSamples(
    torch.tensor([[S0, S1, S0]]),
    torch.tensor([[1, 0, 0]]),
    torch.tensor([[1.0, -1.0, 0.5]]),
    torch.tensor([[S1, S1, S1]]),
    torch.tensor([[0.0, 1.0, 0.0]]),
)


class TableQ(QNetwork):
    """A Q table of one-hot states: ``layer(n_states, n_actions)``."""

    def __init__(self, n_states, n_actions, layer=nn.Linear):
        super().__init__()
        self.q = layer(n_states, n_actions)

    def forward(self, obs):
        return self.q(obs)


@pytest.fixture
def table_agent():
    """``table_agent(agent, *overrides)``: a one-seed ``agent`` whose online and target networks
    are the tables ``W_ONLINE`` and ``W_TARGET`` (``network="noisy_table"``: NoisyLinear tables,
    sigma_w = 0, sigma_b = 1, the online's draws 0 and the target's eps_out = [4, 1], so that
    the target adds f(eps_out) = [2, 1] to its Q-values in every state)."""
    register_network("table", lambda cfg, d, a: TableQ(d, a))
    register_network("noisy_table", lambda cfg, d, a: TableQ(d, a, NoisyLinear))

    def make(agent, *overrides, network="table"):
        sets = [f'agent.network="{network}"', "agent.encoding=raw", *overrides]
        made = Agent(C.build({}, sets, agent=agent).agent, 2, 2, 10_000, [0])
        nets = ((made.online, W_ONLINE, [0.0, 0.0]), (made.target, W_TARGET, [4.0, 1.0]))
        for net, w, eps_out in nets:
            state = net.member_state_dict(0)
            if network == "table":
                state.update({"q.weight": w, "q.bias": torch.zeros(2)})
            else:
                state.update(
                    {
                        "q.weight_mu": w,
                        "q.bias_mu": torch.zeros(2),
                        "q.weight_sigma": torch.zeros(2, 2),
                        "q.bias_sigma": torch.ones(2),
                        "q.eps_in": torch.zeros(2),
                        "q.eps_out": torch.tensor(eps_out),
                        "q.weight_epsilon": torch.zeros(2, 2),  # f(eps_out) f(eps_in)^T
                        "q.bias_epsilon": signed_sqrt(torch.tensor(eps_out)),
                    }
                )
            net.load_member(0, state)
        return made

    yield make
    for name in ("table", "noisy_table"):
        NETWORKS.pop(name)
        NETWORK_NAMES.remove(name)


@pytest.mark.parametrize(
    ("agent", "overrides", "expected"),
    [
        # DQN: y = [1 + 0.99 * 8, -1, 0.5 + 0.99 * 8] = [8.92, -1, 8.42] (target max 8 at s1);
        # errors [-6.92, 5, -7.42]: (47.8864 + 25 + 55.0564) / 3
        ("dqn", [], 42.64760),
        # Double: the online's argmax at s1 is action 0, the target's value there 6:
        # y = [6.94, -1, 6.44]; errors [-4.94, 5, -5.44]: (24.4036 + 25 + 29.5936) / 3
        ("double_dqn", [], 26.33240),
        # the same errors, Huber (delta 1): (4.44 + 4.5 + 4.94) / 3
        ("double_dqn", ["agent.loss=huber"], 4.62667),
    ],
)
def test_td_loss_of_hand_set_tables(table_agent, agent, overrides, expected):
    loss = table_agent(agent, *overrides).td_loss(TABLE_BATCH)
    torch.testing.assert_close(loss, torch.tensor([expected]))


def test_the_target_networks_noise_is_on_while_learning(table_agent):
    # the noisy target's Q(s1) = [6 + 2, 8 + 1]: y = [1 + 0.99 * 9, -1, 0.5 + 0.99 * 9]
    # = [9.91, -1, 9.41]; errors [-7.91, 5, -8.41]: (62.5681 + 25 + 70.7281) / 3
    agent = table_agent("noisy_dqn", network="noisy_table")
    torch.testing.assert_close(agent.td_loss(TABLE_BATCH), torch.tensor([52.76540]))


def test_the_first_update_takes_the_first_warmup_lr(table_agent):
    """Adam's first step moves every parameter with a gradient by lr_1 against its sign; lr_1 is
    lr / warmup = 3e-4 / 4 = 7.5e-5 (the schedule steps after the update, not before)."""
    agent = table_agent("dqn", "agent.lr_schedule=warmup_cosine", "agent.warmup_steps=4")
    agent.learn(TABLE_BATCH)
    # dL/dQ(s, a) = 2 (Q - y) / 3 = [-4.61, 3.33, -4.95] (the DQN errors above) at W[1, 0],
    # W[0, 1], W[0, 0]; b[0] gets -4.95 + 3.33, b[1] -4.61; W[1, 1] no gradient
    step = 7.5e-5
    online = agent.online.member_state_dict(0)
    want_w = W_ONLINE + step * torch.tensor([[1.0, -1.0], [1.0, 0.0]])
    torch.testing.assert_close(online["q.weight"], want_w, rtol=0, atol=1e-6)
    torch.testing.assert_close(online["q.bias"], torch.full((2,), step), rtol=0, atol=1e-7)


@pytest.mark.parametrize(("clip", "norm"), [(0.0, 8.98608), (10.0, 8.98608), (2.0, 2.0)])
def test_gradients_are_clipped_to_grad_clip(table_agent, clip, norm):
    # the gradients of the test above: sqrt(2 * 4.6133^2 + 3.3333^2 + 4.9467^2 + 1.6133^2)
    # = 8.98608, under the default clip of 10, over a clip of 2
    agent = table_agent("dqn", f"agent.grad_clip={clip}")
    agent.learn(TABLE_BATCH)
    grads = [p.grad.flatten() for p in agent.online.parameters()]
    assert float(torch.cat(grads).norm()) == pytest.approx(norm, rel=1e-5)


def test_soft_update_moves_the_target_by_tau(table_agent):
    # the first warm-up update moves the online table by 3e-4 / 1000 = 3e-7 at most, so the
    # target becomes 0.25 W_ONLINE + 0.75 W_TARGET to within 1e-7
    agent = table_agent("improved_noisy_dqn", "agent.tau=0.25")
    agent.learn(TABLE_BATCH)
    want = torch.tensor([[0.25, 1.0 + 4.5], [0.5, 0.75 + 6.0]])
    got = agent.target.member_state_dict(0)["q.weight"]
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
