"""Batched multi-seed training: each member of the batch is its own single-seed agent and run."""

import csv
import json
import types
from collections import deque

import numpy as np
import pytest
import torch

from test_train import TINY  # the same tiny training config as the single-seed tests
from uavnav import config as C
from uavnav import train_batched
from uavnav.agents import ensemble
from uavnav.agents.buffer import ReplayBuffer
from uavnav.agents.encoders import ENCODINGS
from uavnav.agents.ensemble import (
    EnsembleAgent,
    EnsembleReplayBuffer,
    clip_grad_norm_per_member_,
    make_ensemble_network,
)
from uavnav.agents.variants import make_agent
from uavnav.evaluate import evaluate, held_out_maps, load_run_agent
from uavnav.files import load_checkpoint
from uavnav.train import train
from uavnav.train_batched import train_seeds

OBS_DIM, N_ACTIONS = 97, 5
#: every network type, and the Improved network's switches
NETWORKS = {
    "mlp": ("dqn", []),
    "noisy": ("noisy_dqn", []),
    "improved": ("improved_noisy_dqn", []),
    "improved_noisy_head_no_skip": (
        "improved_noisy_dqn",
        ["agent.noisy_head=true", "agent.residual=false"],
    ),
}
NETWORKS.update({f"{e}_encoding": ("double_dqn", [f'agent.encoding="{e}"']) for e in ENCODINGS[1:]})


def agent_config(agent, extra=()):
    return C.build({}, list(extra), agent=agent).agent


def tiny(agent, *extra):
    return C.build({}, TINY + list(extra), agent=agent)


def read_rows(path, drop=("wall_time",)):
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def close(actual, expected):
    torch.testing.assert_close(actual, expected, rtol=0, atol=1e-6)


# ---------------------------------------------------------------- ensemble networks


@pytest.mark.parametrize("kind", list(NETWORKS))
def test_member_forward_equals_extracted_network(kind):
    agent, extra = NETWORKS[kind]
    cfg = agent_config(agent, extra)
    torch.manual_seed(0)
    ens = make_ensemble_network(cfg, 3, OBS_DIM, N_ACTIONS)
    ens.train()
    noisy = bool(ens.noisy_layers)
    if noisy:
        ens.reset_noise([torch.Generator().manual_seed(10 + i) for i in range(3)])
        ens.set_noise_scale([1.2, 0.5, 0.0])  # per-member alpha
    obs = torch.rand(3, 7, OBS_DIM)
    for mode in ("train", "eval"):
        ens.train(mode == "train")
        with torch.no_grad():
            q = ens(obs)
        assert q.shape == (3, 7, N_ACTIONS)
        for i in range(3):
            net = ens.member(i)
            assert net.training == (mode == "train")
            with torch.no_grad():
                close(q[i], net(obs[i]))
    # members differ (independent initialisation), and member noise is the single net's draw
    assert not torch.equal(q[0], q[1])
    if noisy:
        net = ens.member(1)
        net.reset_noise(torch.Generator().manual_seed(11))
        for key, value in ens.member_state_dict(1).items():
            close(net.state_dict()[key], value)


@pytest.mark.parametrize("kind", ["noisy", "improved", "improved_noisy_head_no_skip"])
def test_redraw_members_equals_each_members_draws_then_refresh(kind):
    """``redraw_members`` is, bit for bit, each member's ``draw_noise`` on every layer in order
    (two networks, one generator per member) and then every layer's ``refresh_noise``; its
    kept rows follow the buffers that ``select_members`` replaces."""
    agent, extra = NETWORKS[kind]
    cfg = agent_config(agent, extra)
    nets = []
    for seed in (0, 1, 0, 1):  # online and target, twice: the same parameters
        torch.manual_seed(seed)
        nets.append(make_ensemble_network(cfg, 3, OBS_DIM, N_ACTIONS))
    fast, slow = nets[:2], nets[2:]
    layers = fast[0].noisy_layers + fast[1].noisy_layers
    rows = ensemble.NoiseRows()
    for n_members in (3, 2):
        gens = [[torch.Generator().manual_seed(20 + i) for i in range(n_members)] for _ in "ab"]
        for _ in range(2):  # the kept rows are used again
            ensemble.redraw_members(layers, gens[0], rows)
            for i, gen in enumerate(gens[1]):
                for net in slow:
                    net.draw_noise(i, gen)
            for net in slow:
                net.refresh_noise()
            for a, b in zip(fast, slow, strict=True):
                got, want = a.state_dict(), b.state_dict()
                assert all(torch.equal(got[k], want[k]) for k in want), n_members
            assert all(
                torch.equal(a.get_state(), b.get_state()) for a, b in zip(*gens, strict=True)
            )
        if n_members == 3:  # a seed ends: new buffers
            for net in nets:
                net.select_members([0, 2])
    with pytest.raises(ValueError):  # one generator per member
        ensemble.redraw_members(layers, gens[0][:1], rows)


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
    value above and the ``_shared_alpha`` the layer's own ``set_noise_scale`` computes, and
    rejects a negative alpha, or a wrong count."""
    net = make_ensemble_network(agent_config("noisy_dqn"), 3, OBS_DIM, N_ACTIONS)
    net.set_noise_scale(alphas)
    for layer in net.noisy_layers:
        got = layer._shared_alpha
        assert got == shared or (got is None and shared is None)
        want = torch.tensor(alphas, dtype=torch.float32)
        torch.testing.assert_close(layer.noise_scale, want, rtol=0, atol=0, equal_nan=True)
        layer.set_noise_scale(torch.tensor(alphas, dtype=torch.float32))
        assert layer._shared_alpha == got or (layer._shared_alpha is None and got is None)
    for bad in ([0.5, -0.1, 0.5], torch.tensor([0.5, 0.5, -1e-30])):
        with pytest.raises(ValueError, match="alpha must be >= 0"):
            net.set_noise_scale(bad)
    with pytest.raises(ValueError, match="expected 3 alphas"):
        net.set_noise_scale([0.5, 0.5])


@pytest.mark.parametrize("kind", ["mlp", "improved_noisy_head_no_skip"])
def test_load_member_round_trips_a_single_network(kind):
    agent, extra = NETWORKS[kind]
    cfg = agent_config(agent, extra)
    ens = make_ensemble_network(cfg, 2, OBS_DIM, N_ACTIONS)
    single = ens.single()
    ens.load_member(1, single)
    state = ens.member_state_dict(1)
    assert state.keys() == single.state_dict().keys()
    assert all(torch.equal(state[k], v) for k, v in single.state_dict().items())
    with pytest.raises(ValueError, match="keys differ"):
        ens.load_member(0, {"weight": torch.zeros(1)})


@pytest.mark.parametrize("min_numel", [0, 1 << 40])  # the custom backward, autograd's own
def test_batched_linear_equals_f_linear_forward_and_backward(min_numel, monkeypatch):
    monkeypatch.setattr(ensemble, "BATCHED_LINEAR_MIN_NUMEL", min_numel)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 16, 97, generator=gen, requires_grad=True)
    weight = torch.randn(3, 128, 97, generator=gen, requires_grad=True)
    bias = torch.randn(3, 128, generator=gen, requires_grad=True)
    grad = torch.randn(3, 16, 128, generator=gen)
    out = ensemble.batched_linear(x, weight, bias)
    out.backward(grad)
    for i in range(3):
        xi, wi, bi = (t[i].detach().clone().requires_grad_() for t in (x, weight, bias))
        yi = torch.nn.functional.linear(xi, wi, bi)
        yi.backward(grad[i])
        close(out[i], yi)
        for ensemble_grad, single in ((x.grad, xi), (weight.grad, wi), (bias.grad, bi)):
            close(ensemble_grad[i], single.grad)
    assert weight.grad.is_contiguous()


def test_per_member_grad_clipping_equals_clipping_each_member():
    cfg = agent_config("improved_noisy_dqn", ["agent.noisy_head=true"])
    ens = make_ensemble_network(cfg, 3, OBS_DIM, N_ACTIONS)
    params = list(ens.parameters())
    gen = torch.Generator().manual_seed(0)
    scales = torch.tensor([0.001, 1.0, 30.0])  # below, around and far above max_norm
    for p in params:
        p.grad = torch.randn(p.shape, generator=gen) * scales.view(3, *([1] * (p.dim() - 1)))
    grads = [p.grad.clone() for p in params]
    norms = clip_grad_norm_per_member_(params, 10.0)
    for i in range(3):
        net = ens.member(i)
        for q, g in zip(net.parameters(), grads, strict=True):
            q.grad = g[i].clone()
        norm = torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        close(norms[i], norm)
        for q, p in zip(net.parameters(), params, strict=True):
            close(p.grad[i], q.grad)
    assert norms[0] < 10 < norms[1] < norms[2]
    clipped = torch.linalg.vector_norm(
        torch.stack([torch.linalg.vector_norm(p.grad[2]) for p in params])
    )
    assert clipped == pytest.approx(10.0, rel=1e-5)
    assert all(torch.equal(p.grad[0], g[0]) for p, g in zip(params, grads, strict=True))
    for p in params:  # no member above max_norm: the gradients are left as they are
        p.grad = torch.randn(p.shape, generator=gen) * 1e-4
    grads = [p.grad.clone() for p in params]
    clip_grad_norm_per_member_(params, 10.0)
    assert all(torch.equal(p.grad, g) for p, g in zip(params, grads, strict=True))


# ---------------------------------------------------------------- ensemble agent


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
def test_gradient_steps_equal_independent_single_agents(agent, extra):
    """Same batches in, same actions, losses, parameters, optimiser and schedule state out;
    also after a member is dropped from the batch."""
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
                assert losses[j] == pytest.approx(loss, abs=1e-6)
                assert smoothed[j] == pytest.approx(smooth, abs=1e-6)
    for j, m in enumerate(members):
        got, want = ens.member_agent(j).state_dict(), singles[m].state_dict()
        for net in ("online", "target"):
            assert got[net].keys() == want[net].keys()
            for key in want[net]:
                close(got[net][key], want[net][key])
        assert got["optimizer"]["param_groups"] == want["optimizer"]["param_groups"]
        assert got["optimizer"]["state"].keys() == want["optimizer"]["state"].keys()
        for index, state in want["optimizer"]["state"].items():
            for key in state:
                close(got["optimizer"]["state"][index][key], state[key])
        assert got["scheduler"] == want["scheduler"]
        assert torch.equal(got["noise_generator"], want["noise_generator"])
        for key in ("updates", "alpha", "epsilon", "smoothed_loss"):
            assert got[key] == pytest.approx(want[key], abs=1e-6, nan_ok=True)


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


@pytest.mark.parametrize("keep_finished", [False, True], ids=["dropped", "kept"])
@pytest.mark.parametrize("agent", ["dqn", "improved_noisy_dqn"])
def test_batched_seeds_reproduce_single_seed_runs_exactly(
    agent, keep_finished, tmp_path, monkeypatch
):
    """Member i of a batch is ``train.train`` of its seed, bit for bit (CPU, one thread):
    metrics, evaluations, checkpoints; run folders laid out alike. So it is when a finished
    seed stays in the ensemble (as a compiled agent keeps it while a recompile would not pay)."""
    if keep_finished:
        monkeypatch.setattr(train_batched, "_drop_pays", lambda *args: False)
    # kept: the shorter run (seed 4's, for both agents) first, so member 0 finishes first and
    # stays: the running member 1 is the second of the ensemble but the first running
    seeds = [4, 3] if keep_finished else [3, 4]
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
    if keep_finished:
        assert steps[0] < steps[1]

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


def test_finished_seeds_leave_a_compiled_ensemble_when_the_rest_of_the_run_repays_a_compile():
    def seed(left, steps):
        config = tiny("dqn", "train.episodes=500")
        run = dict(folder=None, env=None, successes=None)
        return train_batched._Seed(
            config, **run, recent_return=None, recent_steps=deque(steps), episode=500 - left
        )

    asked = []

    def agent(cost):
        compiled = types.SimpleNamespace(compile_cost=lambda n: asked.append(n) or cost)
        return types.SimpleNamespace(_compiled=None if cost is None else compiled)

    remaining = [seed(100, [30, 30]), seed(50, [40])]  # 3,000 and 2,000 steps left
    # 5 members, 2 left: 3 fifths of the longest 3,000 steps at 5 ms saved, 9 s
    assert train_batched._drop_pays(agent(8.9), remaining, 5, 0.005)
    assert not train_batched._drop_pays(agent(9.1), remaining, 5, 0.005)
    assert asked == [2, 2]
    assert train_batched._drop_pays(agent(0.0), remaining, 5, 0.0)  # nothing to compile
    assert train_batched._drop_pays(agent(None), remaining, 5, 0.0)  # eager: always
    # 4 of 5 left: a fifth of 3,000 steps at 5 ms, 3 s
    four = remaining + [seed(10, [40]), seed(75, [40])]
    assert train_batched._drop_pays(agent(2.9), four, 5, 0.005)
    assert not train_batched._drop_pays(agent(3.1), four, 5, 0.005)
    assert asked[-2:] == [4, 4]


def test_iteration_times_give_the_median_of_the_window():
    times = train_batched._IterationTimes(window=4)
    assert times.typical() == 0.0
    for now in (0.0, 1.0, 3.0, 3.5, 13.5):  # steps of 1, 2, 0.5 and an outlier of 10
        times.add(now)
    assert times.typical() == 1.5
    for now in (14.0, 14.5, 15.0):  # the window now holds 0.5, 10, 0.5, 0.5
        times.add(now)
    assert times.typical() == 0.5
