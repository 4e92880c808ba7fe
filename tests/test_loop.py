"""Batched multi-seed training: each member of the batch is its own single-seed agent and run."""

import csv
import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from conftest import (
    N_ACTIONS,
    NETWORKS,
    OBS_DIM,
    TINY,
    agent_config,
    network_config,
    single_networks,
    stacked_network,
)
from uavnav import config as C
from uavnav.agents import networks
from uavnav.agents.buffer import EnsembleReplayBuffer, ReplayBuffer
from uavnav.agents.encoders import ENCODINGS
from uavnav.agents.networks import MLPQNetwork
from uavnav.agents.noisy import NoisyLinear
from uavnav.agents.stacked import (
    EnsembleNoisyLinear,
    EnsembleQNetwork,
    NoiseRows,
    batched_linear,
    check_stacked,
    redraw_members,
)
from uavnav.agents.variants import EnsembleAgent, make_agent
from uavnav.evaluate import evaluate, held_out_maps, load_run_agent
from uavnav.files import load_checkpoint
from uavnav.train import train
from uavnav.train_batched import train_seeds


def tiny(agent, *extra):
    return C.build({}, TINY + list(extra), agent=agent)


def read_rows(path, drop=("wall_time",)):
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def close(actual, expected):
    torch.testing.assert_close(actual, expected, rtol=0, atol=1e-6)


def _gens(seeds):
    return [torch.Generator().manual_seed(s) for s in seeds]


def _equal_states(got, want):
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert torch.equal(got[key], value), key


# ---------------------------------------------------------------- stacked networks


@pytest.mark.parametrize("kind", list(NETWORKS))
def test_member_forward_equals_extracted_network(kind):
    ens, singles = stacked_network(network_config(kind), [0, 1, 2])
    for i, single in enumerate(singles):  # member i starts as the network it was built from
        _equal_states(ens.member_state_dict(i), single.state_dict())
    check_stacked(ens, singles)
    ens.train()
    noisy = bool(ens.noisy_layers)
    assert noisy == bool(singles[0].noisy_layers)
    if noisy:
        ens.reset_noise(_gens([10, 11, 12]))
        ens.set_noise_scale([1.2, 0.5, 0.0])  # per-member alpha
    obs = torch.rand(3, 7, OBS_DIM)
    for mode in ("train", "eval"):
        ens.train(mode == "train")
        with torch.no_grad():
            q = ens(obs)
        assert q.shape == (3, 7, N_ACTIONS)
        for i in range(3):
            net = ens.member(i)
            assert type(net) is type(singles[i]) and net.training == (mode == "train")
            with torch.no_grad():
                close(q[i], net(obs[i]))
    # members differ (independent initialisation), and member noise is the single net's draw
    assert not torch.equal(q[0], q[1])
    if noisy:
        net = ens.member(1)
        net.reset_noise(torch.Generator().manual_seed(11))
        _equal_states(ens.member_state_dict(1), net.state_dict())
        assert all(layer.alpha == 0.5 for layer in net.noisy_layers)
    with pytest.raises(ValueError, match="need 3 generators"):
        ens.reset_noise(_gens([1, 2]))


@pytest.mark.parametrize("kind", ["noisy", "improved", "improved_noisy_head_no_skip"])
def test_redraw_members_equals_each_members_reset_noise(kind):
    """``redraw_members`` over two stacked networks is, bit for bit, each member's
    ``NoisyLinear.reset_noise`` on every layer of its two single networks in order (one
    generator per member); its kept rows follow the buffers that ``select_members`` replaces."""
    cfg = network_config(kind)
    online, online_singles = stacked_network(cfg, [0, 1, 2])
    target, target_singles = stacked_network(cfg, [3, 4, 5])
    layers = online.noisy_layers + target.noisy_layers
    assert all(type(m) is EnsembleNoisyLinear for m in layers)
    rows = NoiseRows()
    members = [0, 1, 2]
    for n_members in (3, 2):
        gens = [_gens([20 + m for m in members]) for _ in "ab"]
        for _ in range(2):  # the kept rows are used again
            redraw_members(layers, gens[0], rows)
            for j, m in enumerate(members):
                for layer in online_singles[m].noisy_layers + target_singles[m].noisy_layers:
                    layer.reset_noise(gens[1][j])
            for ens, singles in ((online, online_singles), (target, target_singles)):
                for j, m in enumerate(members):
                    _equal_states(ens.member_state_dict(j), singles[m].state_dict())
            assert all(
                torch.equal(a.get_state(), b.get_state()) for a, b in zip(*gens, strict=True)
            )
        if n_members == 3:  # a seed ends: new buffers
            for net in (online, target):
                net.select_members([0, 2])
            members = [0, 2]
    with pytest.raises(ValueError):  # one generator per member
        redraw_members(layers, gens[0][:1], rows)


@pytest.mark.parametrize(
    "alphas, shared",
    [
        ([0.7, 0.7, 0.7], 0.699999988079071),  # the float32 value, as the layer reads it back
        ([1.0, 1.0 + 1e-9, 1.0], 1.0),  # equal once rounded to float32
        ([1.2, 0.9, 0.0], None),
        ([float("nan")] * 3, None),  # nan != nan
    ],
)
def test_set_noise_scale_checks_and_shares_as_each_layer_does(alphas, shared):
    """The network's check, made once for all its layers, gives each layer the float32 shared
    value above, the ``shared_alpha`` the layer itself reads back from its ``noise_scale``
    (``sync_noise_scale``, as after a load), and rejects a negative alpha, or a wrong count."""
    net, _ = stacked_network(agent_config("noisy_dqn"), [0, 1, 2])
    net.set_noise_scale(alphas)
    want = torch.tensor(alphas, dtype=torch.float32)
    for layer in net.noisy_layers:
        got = layer.shared_alpha
        assert got == shared or (got is None and shared is None)
        torch.testing.assert_close(layer.noise_scale, want, rtol=0, atol=0, equal_nan=True)
        layer.sync_noise_scale()
        assert layer.shared_alpha == got or (layer.shared_alpha is None and got is None)
    for i in range(3):  # each member's single network has its alpha
        for layer in net.member(i).noisy_layers:
            torch.testing.assert_close(layer.noise_scale, want[i], rtol=0, atol=0, equal_nan=True)
    for bad in ([0.5, -0.1, 0.5], torch.tensor([0.5, 0.5, -1e-30])):
        with pytest.raises(ValueError, match="alpha must be >= 0"):
            net.set_noise_scale(bad)
    with pytest.raises(ValueError, match="expected 3 alphas"):
        net.set_noise_scale([0.5, 0.5])


@pytest.mark.parametrize("kind", ["mlp", "noisy", "improved_noisy_head_no_skip"])
def test_load_member_round_trips_a_single_network(kind):
    cfg = network_config(kind)
    ens, singles = stacked_network(cfg, [0, 1])
    other = single_networks(cfg, [7])[0]
    noisy = bool(other.noisy_layers)
    if noisy:
        other.reset_noise(torch.Generator().manual_seed(3))
        other.set_noise_scale(0.3)
    ens.load_member(1, other)
    _equal_states(ens.member_state_dict(1), other.state_dict())
    _equal_states(ens.member_state_dict(0), singles[0].state_dict())  # member 0 untouched
    if noisy:  # the members' alphas now differ: every layer re-read them
        assert all(layer.shared_alpha is None for layer in ens.noisy_layers)
    obs = torch.rand(2, 5, OBS_DIM)
    with torch.no_grad():
        close(ens(obs)[1], other(obs[1]))
    ens.load_member(-1, singles[1].state_dict())  # a state dict, and a negative index
    _equal_states(ens.member_state_dict(1), singles[1].state_dict())
    if noisy:
        assert all(layer.shared_alpha == 1.0 for layer in ens.noisy_layers)
    with pytest.raises(ValueError, match="keys differ"):
        ens.load_member(0, {"weight": torch.zeros(1)})
    state = singles[0].state_dict()
    key = next(iter(state))
    state[key] = torch.zeros(1)
    with pytest.raises(ValueError, match=f"{key} has shape"):
        ens.load_member(0, state)
    with pytest.raises(IndexError):
        ens.member_state_dict(2)


def test_select_members_keeps_the_parameter_objects():
    cfg = network_config("improved")
    ens, singles = stacked_network(cfg, [0, 1, 2])
    params = list(ens.parameters())
    ens.select_members([2, 0])
    assert ens.n_members == 2
    assert all(a is b for a, b in zip(ens.parameters(), params, strict=True))  # Adam keeps them
    assert all(p.grad is None and p.shape[0] == 2 for p in params)
    for j, m in enumerate([2, 0]):
        _equal_states(ens.member_state_dict(j), singles[m].state_dict())
    assert all(layer.n_members == 2 for layer in ens.noisy_layers)
    with torch.no_grad():
        assert ens(torch.rand(2, 4, OBS_DIM)).shape == (2, 4, N_ACTIONS)
    with pytest.raises(ValueError, match="at least one"):
        ens.select_members([])


class _MeanMixing(MLPQNetwork):
    """Row-wise on ``[B, F]``, but on ``[S, B, F]`` it subtracts the members' mean."""

    def forward(self, obs):
        q = self.net(obs)
        return q - q.mean(0, keepdim=True)


class _FlattenMixing(MLPQNetwork):
    """Rolls the rows of the flattened batch: across members, once stacked."""

    def forward(self, obs):
        q = self.net(obs)
        return q.flatten(0, -2).roll(1, 0).view_as(q)


class _FlattenShape(MLPQNetwork):
    def forward(self, obs):
        return self.net(obs).flatten(0, -2)


@pytest.mark.parametrize("cls", [_MeanMixing, _FlattenMixing, _FlattenShape])
def test_check_stacked_stops_a_forward_that_mixes_the_member_axis(cls):
    singles = [cls(OBS_DIM, N_ACTIONS) for _ in range(3)]
    ens = EnsembleQNetwork(singles)
    with pytest.raises(ValueError, match=f"stacked form of {cls.__name__} disagrees"):
        check_stacked(ens, singles)


def test_an_agent_of_a_mixing_network_is_not_built(monkeypatch):
    monkeypatch.setattr(networks.MLPQNetwork, "forward", _MeanMixing.forward)
    with pytest.raises(ValueError, match="stacked form of MLPQNetwork") as err:
        EnsembleAgent(
            agent_config("dqn", ['agent.encoding="raw"']), OBS_DIM, N_ACTIONS, 100, [0, 1]
        )
    assert "\n" not in str(err.value)


def test_a_network_with_other_parameters_cannot_be_stacked():
    net = MLPQNetwork(OBS_DIM, N_ACTIONS)
    net.net[1] = torch.nn.LayerNorm(128)
    with pytest.raises(ValueError, match="nn.Linear"):
        EnsembleQNetwork([net])


def test_batched_linear_equals_f_linear_forward_and_backward():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 16, 97, generator=gen, requires_grad=True)
    weight = torch.randn(3, 128, 97, generator=gen, requires_grad=True)
    bias = torch.randn(3, 128, generator=gen, requires_grad=True)
    grad = torch.randn(3, 16, 128, generator=gen)
    out = batched_linear(x, weight, bias)
    assert type(out.grad_fn).__name__ == "_BatchedLinearBackward"  # the custom backward
    out.backward(grad)
    for i in range(3):
        xi, wi, bi = (t[i].detach().clone().requires_grad_() for t in (x, weight, bias))
        yi = F.linear(xi, wi, bi)
        yi.backward(grad[i])
        close(out[i], yi)
        for stacked_grad, single in ((x.grad, xi), (weight.grad, wi), (bias.grad, bi)):
            close(stacked_grad[i], single.grad)
    assert weight.grad.is_contiguous()
    with torch.no_grad():  # no gradient needed: baddbmm itself, the same numbers
        plain = batched_linear(x, weight, bias)
    assert plain.grad_fn is None and torch.equal(plain, out)
    # only the input needs a gradient (the target network's frozen layers, say)
    x.grad = None
    frozen_w, frozen_b = weight.detach(), bias.detach()
    batched_linear(x, frozen_w, frozen_b).backward(grad)
    for i in range(3):
        close(x.grad[i], grad[i] @ frozen_w[i])


def test_noisy_layer_members_round_as_noisy_linear_with_their_alphas():
    """A per-member alpha (``_NoisyParameter``) gives each member NoisyLinear's noisy weights
    and sigma gradients with its alpha; so does a shared alpha (NoisyLinear's own op)."""
    for alphas in ([1.2, 0.9, 0.4], [0.7, 0.7, 0.7]):
        gen = torch.Generator().manual_seed(0)
        singles = []
        for alpha in alphas:
            layer = NoisyLinear(64, 5, 0.5)
            layer.reset_parameters(gen)
            with torch.no_grad():
                layer.weight_sigma.uniform_(0.01, 0.2, generator=gen)
                layer.bias_sigma.uniform_(0.01, 0.2, generator=gen)
            layer.reset_noise(gen)
            layer.set_noise_scale(alpha)
            singles.append(layer)
        ens = EnsembleQNetwork([torch.nn.Sequential(layer) for layer in singles])
        stacked = ens.noisy_layers[0]
        assert (stacked.shared_alpha is None) == (len(set(alphas)) > 1)
        weight, bias = stacked.noisy_weights()
        x = torch.randn(3, 8, 64, generator=gen)
        grad = torch.randn(3, 8, 5, generator=gen)
        ens(x).backward(grad)
        for i, layer in enumerate(singles):
            want_w = torch.addcmul(
                layer.weight_mu, layer.weight_sigma, layer.weight_epsilon, value=alphas[i]
            )
            assert torch.equal(weight[i], want_w.detach())
            layer(x[i]).backward(grad[i])
            for name in ("weight_sigma", "bias_sigma", "weight_mu", "bias_mu"):
                close(getattr(stacked, name).grad[i], getattr(layer, name).grad)


# ---------------------------------------------------------------- the stacked agent


def _transition(rng, n):
    return (
        rng.random((n, OBS_DIM), dtype=np.float32),
        rng.normal(size=n),
        rng.random((n, OBS_DIM), dtype=np.float32),
        rng.random(n) < 0.1,
    )


@pytest.mark.parametrize(
    "agent, extra",
    [
        ("dqn", []),
        ("double_dqn", [f'agent.encoding="{ENCODINGS[-1]}"']),
        ("noisy_dqn", []),
        ("improved_noisy_dqn", []),
        (
            "improved_noisy_dqn",
            [
                "agent.noisy_head=true",
                'agent.loss="huber"',
                "agent.grad_clip=0.5",
                'agent.target_update="hard"',
                "agent.target_update_every=7",
            ],
        ),
    ],
)
def test_gradient_steps_equal_independent_single_agents(agent, extra, one_thread):
    """Same batches in, same actions, losses, parameters, optimiser and schedule state out,
    bit for bit (one thread); also after a member is dropped from the batch."""
    cfg = agent_config(agent, extra + ["agent.warmup_steps=20"])
    seeds = [0, 1, 2]
    ens = EnsembleAgent(cfg, OBS_DIM, N_ACTIONS, 400, seeds)
    singles = [make_agent(cfg, OBS_DIM, N_ACTIONS, 400, seed=s) for s in seeds]
    ens_buffer = EnsembleReplayBuffer(3, (OBS_DIM,), capacity=100)
    buffers = [ReplayBuffer((OBS_DIM,), capacity=100) for _ in seeds]
    ens_rngs = [np.random.default_rng(s + 3) for s in seeds]
    rngs = [np.random.default_rng(s + 3) for s in seeds]
    data = np.random.default_rng(7)
    members = [0, 1, 2]  # the singles the ensemble's members stand for
    success = [0.1, 0.5, 0.9]  # g(P) = 1.2, 1.0, 0.9: a different alpha per member
    for step in range(1, 46):
        if step == 30:  # drop member 1, as train_seeds drops a seed whose run ended
            ens.select_members([0, 2])
            members = [0, 2]
        obs, rewards, next_obs, terminated = _transition(data, len(members))
        actions = ens.act(obs)
        assert actions.tolist() == [singles[m].act(obs[j]) for j, m in enumerate(members)]
        ens_buffer.add(members, obs, actions, rewards, next_obs, terminated)
        for j, m in enumerate(members):
            buffers[m].add(obs[j], actions[j], rewards[j], next_obs[j], terminated[j])
        ens.after_step(step, [success[m] for m in members])
        for m in members:
            singles[m].after_step(step, success[m])
        if step > 16:
            losses, smoothed = ens.learn(
                ens_buffer.sample(members, 16, [ens_rngs[m] for m in members])
            )
            for j, m in enumerate(members):
                loss, smooth = singles[m].learn(buffers[m].sample(16, rngs[m]))
                assert losses[j] == loss
                assert smoothed[j] == smooth
    for j, m in enumerate(members):
        got, want = ens.member_agent(j).state_dict(), singles[m].state_dict()
        for net in ("online", "target"):
            assert got[net].keys() == want[net].keys()
            for key in want[net]:
                assert torch.equal(got[net][key], want[net][key]), key
        assert got["optimizer"]["param_groups"] == want["optimizer"]["param_groups"]
        assert got["optimizer"]["state"].keys() == want["optimizer"]["state"].keys()
        for index, state in want["optimizer"]["state"].items():
            for key in state:
                assert torch.equal(got["optimizer"]["state"][index][key], state[key])
        assert got["scheduler"] == want["scheduler"]
        assert torch.equal(got["noise_generator"], want["noise_generator"])
        assert got["rng"] == want["rng"]
        for key in ("updates", "alpha", "epsilon", "smoothed_loss"):
            assert got[key] == want[key] or (np.isnan(got[key]) and np.isnan(want[key])), key


def test_replay_buffer_members_sample_as_single_buffers():
    ens = EnsembleReplayBuffer(2, (3,), capacity=5)
    singles = [ReplayBuffer((3,), capacity=5) for _ in range(2)]
    data = np.random.default_rng(0)
    for step in range(8):
        members = [0, 1] if step < 6 else [1]  # member 0 stops early
        obs = data.random((len(members), 3), dtype=np.float32)
        act, rew = data.integers(5, size=len(members)), data.normal(size=len(members))
        nxt, term = (
            data.random((len(members), 3), dtype=np.float32),
            data.random(len(members)) < 0.5,
        )
        ens.add(members, obs, act, rew, nxt, term)
        for j, m in enumerate(members):
            singles[m].add(obs[j], act[j], rew[j], nxt[j], term[j])
    got = ens.sample([0, 1], 4, [np.random.default_rng(1), np.random.default_rng(2)])
    for m, seed in ((0, 1), (1, 2)):
        want = singles[m].sample(4, np.random.default_rng(seed))
        for g, w in zip(got, want, strict=True):
            assert torch.equal(g[m], w)


# ---------------------------------------------------------------- train_seeds


def _compare_checkpoints(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _compare_checkpoints(a[key], b[key])
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _compare_checkpoints(x, y)
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b)
    else:
        assert a == b


@pytest.mark.parametrize("agent", ["dqn", "improved_noisy_dqn"])
def test_batched_seeds_reproduce_single_seed_runs_exactly(agent, tmp_path):
    """Member i of a batch is ``train.train`` of its seed, bit for bit (CPU, one thread):
    metrics, evaluations, checkpoints; run folders laid out alike; a seed whose run ends
    leaves the ensemble and the others go on as before."""
    seeds = [3, 4]
    config = tiny(agent)
    for s in seeds:
        train(tiny(agent, f"train.seed={s}"), tmp_path / f"single{s}", progress=False)
    results = train_seeds(config, seeds, [tmp_path / f"batch{s}" for s in seeds], progress=False)
    steps = []
    for s, result in zip(seeds, results, strict=True):
        single, batch = tmp_path / f"single{s}", tmp_path / f"batch{s}"
        assert read_rows(batch / "metrics.csv") == read_rows(single / "metrics.csv")
        assert read_rows(batch / "evaluations.csv") == read_rows(single / "evaluations.csv")
        assert (batch / "config.toml").read_text() == (single / "config.toml").read_text()
        names = sorted(p.name for p in (batch / "checkpoints").iterdir())
        assert names == sorted(p.name for p in (single / "checkpoints").iterdir())
        for name in names:
            _compare_checkpoints(
                torch.load(batch / "checkpoints" / name, weights_only=True),
                load_checkpoint(single / "checkpoints" / name),
            )
        assert list((batch / "tb").glob("events.out.tfevents.*"))
        got, want = (json.loads((d / "summary.json").read_text()) for d in (batch, single))
        assert got.keys() == want.keys()
        for key in ("agent", "seed", "episodes", "env_steps", "final_evaluation"):
            assert got[key] == want[key]
        assert result.env_steps == got["env_steps"] and result.out == batch
        steps.append(result.env_steps)
    assert steps[0] != steps[1]  # the seeds' runs ended at different steps: one was dropped

    # a batched run folder is an ordinary run folder
    cfg, agent_, path = load_run_agent(tmp_path / f"batch{seeds[1]}")
    maps = held_out_maps(cfg.env, cfg.train.eval_maps, cfg.train.eval_seed, cfg.agent.gamma)
    again = evaluate(agent_.greedy, cfg.env, maps).to_dict()
    assert again == pytest.approx(results[1].final_evaluation.to_dict(), nan_ok=True)


@pytest.mark.parametrize("agent", ["dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn"])
def test_episodes_before_learning_follow_the_single_seed_trajectories(agent, tmp_path):
    """No learning (eps = 1 or noise-driven): each seed's env trajectories are the single run's."""
    extra = ["agent.learning_starts=100000", "train.checkpoint_every=0", "train.eval_every=0"]
    seeds = [5, 6, 7]
    train_seeds(
        tiny(agent, *extra),
        seeds,
        [tmp_path / f"b{s}" for s in seeds],
        progress=False,
        tensorboard=False,
    )
    for s in seeds:
        train(
            tiny(agent, *extra, f"train.seed={s}"),
            tmp_path / f"s{s}",
            progress=False,
            tensorboard=False,
        )
        assert read_rows(tmp_path / f"b{s}" / "metrics.csv") == read_rows(
            tmp_path / f"s{s}" / "metrics.csv"
        )


def test_each_seed_is_charged_its_share_of_the_clock(tmp_path, monkeypatch):
    """A stacked seed's wall_time is its share of the process's clock: every stretch split
    evenly among the seeds running then, so the seeds' times add up to the clock's."""
    import types

    from uavnav import train_batched

    ticks = []

    def perf_counter():  # a clock that moves one second each time it is read
        ticks.append(len(ticks))
        return float(ticks[-1])

    monkeypatch.setattr(train_batched, "time", types.SimpleNamespace(perf_counter=perf_counter))
    seeds = [3, 4]
    config = tiny("dqn", "train.checkpoint_every=0")
    outs = [tmp_path / f"s{s}" for s in seeds]
    results = train_seeds(config, seeds, outs, progress=False, tensorboard=False)
    # read at the start, then at every step that ended an episode and at the end of every step
    # (the progress bar's), so the last finish was the next-to-last reading
    assert sum(r.wall_time for r in results) == pytest.approx(ticks[-2])
    first = min(results, key=lambda r: r.env_steps)
    assert first.wall_time < max(r.wall_time for r in results)
    for out, result in zip(outs, results, strict=True):
        walls = [float(r["wall_time"]) for r in read_rows(out / "metrics.csv", drop=())]
        assert walls == sorted(walls) and walls[-1] == pytest.approx(result.wall_time)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["wall_time"] == pytest.approx(result.wall_time)


def test_members_are_independent(tmp_path):
    """Changing member 1's seed changes nothing of member 0's run."""
    config = tiny("improved_noisy_dqn", "train.checkpoint_every=0")
    train_seeds(
        config, [3, 4], [tmp_path / "a3", tmp_path / "a4"], progress=False, tensorboard=False
    )
    train_seeds(
        config, [3, 9], [tmp_path / "b3", tmp_path / "b9"], progress=False, tensorboard=False
    )
    assert read_rows(tmp_path / "a3" / "metrics.csv") == read_rows(tmp_path / "b3" / "metrics.csv")
    assert read_rows(tmp_path / "a4" / "metrics.csv") != read_rows(tmp_path / "b9" / "metrics.csv")


def test_train_seeds_rejects_bad_arguments(tmp_path):
    config = tiny("dqn")
    with pytest.raises(ValueError, match="out_dirs"):
        train_seeds(config, [1, 2], [tmp_path / "a"], progress=False)
    with pytest.raises(ValueError, match="distinct"):
        train_seeds(config, [1, 2], [tmp_path / "a", tmp_path / "a"], progress=False)
    with pytest.raises(ValueError, match="empty"):
        train_seeds(config, [], [], progress=False)
    with pytest.raises(ValueError, match="train.seed"):
        train_seeds(config, [-1], [tmp_path / "a"], progress=False)
