"""uavnav.agents.compiled (``agent.compile = true``): the compiled gradient step is the eager
one's algorithm (to float tolerance: it rounds in its own order), single-seed and stacked
(members dropped on the way included), and keeps Adam's state where checkpoints find it."""

import numpy as np
import pytest
import torch

from uavnav import config as C
from uavnav.agents.buffer import ReplayBuffer, ReplayBufferSamples
from uavnav.agents.encoders import LocalView
from uavnav.agents.ensemble import EnsembleAgent, EnsembleReplayBuffer
from uavnav.agents.variants import make_agent
from uavnav.train import train
from uavnav.train_batched import train_seeds

OBS_DIM, N_ACTIONS, GRID = 97, 5, 15

# the shipped agents, and one config through the other branches: Huber, frozen sigmas (their
# gradients skipped), clipping that bites, hard target copies every 3 updates, no smoothing
CASES = {
    "dqn": ("dqn", []),
    "improved": ("improved_noisy_dqn", []),
    "noisy": ("noisy_dqn", []),  # trained sigmas
    "noisy_huber_frozen_clipped_hard": (
        "noisy_dqn",
        [
            "agent.loss=huber",
            "agent.learn_sigma=false",
            "agent.grad_clip=0.05",
            "agent.target_update=hard",
            "agent.target_update_every=3",
            "agent.loss_smoothing=1.0",
        ],
    ),
}


def _agents(case: str, seed: int = 0, compiled_only: bool = False):
    name, sets = CASES[case]
    cfg = C.build({}, ["train.episodes=100", *sets], agent=name)
    compiled = C.build({}, ["train.episodes=100", "agent.compile=true", *sets], agent=name)
    make = lambda c: make_agent(c.agent, OBS_DIM, N_ACTIONS, c.total_steps, seed, GRID)  # noqa: E731
    return make(compiled) if compiled_only else (make(cfg), make(compiled))


def _batches(n: int, seed: int = 0) -> list[ReplayBufferSamples]:
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer((OBS_DIM,), capacity=512)
    for _ in range(512):
        cells = rng.integers(0, GRID, size=OBS_DIM - 1) / (GRID - 1)
        obs = np.append(cells, rng.random()).astype(np.float32)
        nxt = np.append(rng.integers(0, GRID, size=OBS_DIM - 1) / (GRID - 1), rng.random())
        buffer.add(
            obs, int(rng.integers(N_ACTIONS)), float(rng.normal() * 5), nxt, rng.random() < 0.1
        )
    return [buffer.sample(64, rng) for _ in range(n)]


def _steps(agent, batches, start: int = 0) -> list[tuple[float, float]]:
    out = []
    for k, batch in enumerate(batches, start):
        agent.after_step(k + 1, 0.5)
        out.append(agent.learn(batch))
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_step_is_the_eager_step_to_float_tolerance(case: str) -> None:
    eager, compiled = _agents(case)
    assert compiled._compiled is not None and eager._compiled is None
    losses_e = _steps(eager, _batches(12))
    losses_c = _steps(compiled, _batches(12))
    np.testing.assert_allclose(losses_c, losses_e, rtol=1e-4, atol=1e-6)
    for net in ("_online_params", "_target_params"):
        for a, b in zip(getattr(eager, net), getattr(compiled, net), strict=True):
            torch.testing.assert_close(b.detach(), a.detach(), rtol=1e-4, atol=1e-6)
    state_e, state_c = eager.optimizer.state_dict(), compiled.optimizer.state_dict()
    for key, state in state_e["state"].items():
        assert float(state_c["state"][key]["step"]) == float(state["step"]) == 12
        for name in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(
                state_c["state"][key][name], state[name], rtol=1e-3, atol=1e-9
            )
    assert compiled.lr == eager.lr and compiled.updates == eager.updates == 12


def test_compiled_step_moves_the_parameters_and_the_target() -> None:
    # the comparison above would pass if neither path changed anything: check this one does
    compiled = _agents("improved", compiled_only=True)
    trained, target = compiled._trained_params, compiled._soft_target
    before = [p.detach().clone() for p in trained + target]
    _steps(compiled, _batches(3))
    moved = [not torch.equal(b, a.detach()) for b, a in zip(before, trained + target, strict=True)]
    assert all(moved)  # every trained tensor, and its target twin through the soft update


def test_compiled_agent_resumes_from_a_checkpoint_bit_for_bit(tmp_path) -> None:
    batches = _batches(10, seed=1)
    whole = _agents("dqn", compiled_only=True)
    _steps(whole, batches)
    first = _agents("dqn", compiled_only=True)
    _steps(first, batches[:5])
    torch.save(first.state_dict(), tmp_path / "agent.pt")
    resumed = _agents("dqn", seed=7, compiled_only=True)  # other initial weights, replaced
    resumed.load_state_dict(torch.load(tmp_path / "agent.pt", weights_only=True))
    _steps(resumed, batches[5:], start=5)
    for a, b in zip(whole._online_params, resumed._online_params, strict=True):
        assert torch.equal(a, b)
    assert float(resumed.optimizer.state[resumed._trained_params[0]]["step"]) == 10


def test_train_runs_with_compile(tmp_path) -> None:
    cfg = C.build(
        {},
        [
            "train.episodes=4",
            "train.eval_every=0",
            "train.eval_maps=1",
            "agent.learning_starts=16",
            "agent.warmup_steps=10",
            "agent.compile=true",
        ],
        agent="dqn",
    )
    result = train(cfg, tmp_path, progress=False, tensorboard=False)
    assert result.env_steps > 16
    assert C.load_toml(tmp_path / "config.toml")["agent"]["compile"] is True


def _stacked_batches(n: int, members: list[int], seed: int = 0) -> list[ReplayBufferSamples]:
    rng = np.random.default_rng(seed)
    s = len(members)
    buffer = EnsembleReplayBuffer(max(members) + 1, (OBS_DIM,), capacity=256)

    def obs() -> np.ndarray:
        cells = rng.integers(0, GRID, size=(s, OBS_DIM - 1)) / (GRID - 1)
        return np.concatenate((cells, rng.random((s, 1))), axis=1).astype(np.float32)

    for _ in range(256):
        buffer.add(
            members,
            obs(),
            rng.integers(N_ACTIONS, size=s),
            (rng.normal(size=s) * 5).astype(np.float32),
            obs(),
            (rng.random(s) < 0.1).astype(np.float32),
        )
    rngs = [np.random.default_rng(seed + m) for m in members]
    return [buffer.sample(members, 64, rngs) for _ in range(n)]


def _stacked_agents(name: str, sets: list[str], seeds: list[int]) -> list[EnsembleAgent]:
    """An eager and a compiled stacked agent, the same networks."""
    agents = []
    for extra in ([], ["agent.compile=true"]):
        cfg = C.build({}, ["train.episodes=100", *extra, *sets], agent=name)
        agents.append(EnsembleAgent(cfg.agent, OBS_DIM, N_ACTIONS, cfg.total_steps, seeds, GRID))
    return agents


@pytest.mark.parametrize("case", list(CASES))
def test_stacked_compiled_step_is_the_eager_step_to_float_tolerance(case: str) -> None:
    name, sets = CASES[case]
    seeds = [0, 1, 2]
    agents = _stacked_agents(name, sets, seeds)
    eager, compiled = agents
    assert compiled._compiled is not None and compiled._compiled._one_hot == GRID * GRID
    rates = [0.1, 0.5, 0.9]  # a different alpha per member for the Improved agent
    losses: list[list] = [[], []]
    # 8 steps of 3 members, then member 1 is dropped and the 2 others take 4 more
    phases = (
        ([0, 1, 2], _stacked_batches(8, [0, 1, 2]), 0),
        ([0, 2], _stacked_batches(4, [0, 2], seed=1), 8),
    )
    for members, batches, start in phases:
        if members != seeds:
            for agent in agents:
                agent.select_members(members)
            rates = [rates[0], rates[2]]
        for k, batch in enumerate(batches, start):
            for agent, out in zip(agents, losses, strict=True):
                agent.after_step(k + 1, rates)
                out.append(agent.learn(batch))
    np.testing.assert_allclose(
        np.concatenate([np.ravel(x) for x in losses[1]]),
        np.concatenate([np.ravel(x) for x in losses[0]]),
        rtol=1e-4,
        atol=1e-6,
    )
    for net in ("online", "target"):
        for a, b in zip(
            getattr(eager, net).parameters(), getattr(compiled, net).parameters(), strict=True
        ):
            assert a.shape[0] == 2
            # 12 Adam steps move a parameter by up to ~12 lr (~4e-3 here): an element whose
            # second moment is tiny turns the gradients' rounding into ~1e-6 of drift
            torch.testing.assert_close(b.detach(), a.detach(), rtol=1e-4, atol=1e-5)
    for i in range(2):
        state_e, state_c = eager.optimizer.member_state(i), compiled.optimizer.member_state(i)
        for key, state in state_e.items():
            assert float(state_c[key]["step"]) == float(state["step"]) == 12
            for field in ("exp_avg", "exp_avg_sq"):
                torch.testing.assert_close(state_c[key][field], state[field], rtol=1e-3, atol=1e-9)
    assert compiled.lr == eager.lr and compiled.updates == eager.updates == 12


def test_one_hot_cell_is_the_local_encoders_one_hot_block() -> None:
    # the compiled first layer reads the cell off the observation instead of the features
    rng = np.random.default_rng(0)
    paper = LocalView(GRID, (OBS_DIM - 3) // 2)
    cells = rng.integers(0, GRID, size=(2, 32, OBS_DIM - 1)) / (GRID - 1)
    obs = torch.from_numpy(np.concatenate((cells, rng.random((2, 32, 1))), -1).astype(np.float32))
    features = paper(obs.reshape(64, -1)).reshape(2, 32, -1)
    assert torch.equal(paper.cell(obs), features[..., : GRID * GRID].argmax(-1))
    assert torch.equal(features[..., : GRID * GRID].sum(-1), torch.ones(2, 32))
    grid = LocalView(GRID, None)
    occupancy = rng.random((32, GRID * GRID)) < 0.2
    xy = rng.integers(0, GRID, size=(32, 2)) / (GRID - 1)
    grid_obs = np.concatenate((occupancy, xy, rng.random((32, 1))), 1).astype(np.float32)
    grid_obs = torch.from_numpy(grid_obs)
    assert torch.equal(grid.cell(grid_obs), grid(grid_obs)[:, : GRID * GRID].argmax(-1))


def test_rest_is_the_local_encoders_columns_after_the_one_hot_block() -> None:
    # the compiled steps read the window and sigma off the observation too, eager and compiled
    rng = np.random.default_rng(1)
    paper = LocalView(GRID, (OBS_DIM - 3) // 2)
    # obstacles near the UAV, the UAV on the edges: window hits and off-grid cells
    cells = rng.integers(0, GRID, size=(2, 64, OBS_DIM - 1))
    cells[..., 2:] = np.clip(
        cells[..., :2].repeat((OBS_DIM - 3) // 2, -1)
        + rng.integers(-3, 4, size=cells[..., 2:].shape),
        0,
        GRID - 1,
    )
    cells[0, :8, :2] = [[0, 0], [0, 14], [14, 0], [14, 14], [1, 7], [7, 1], [13, 7], [7, 13]]
    sigma = rng.random((2, 64, 1))
    obs = torch.from_numpy(np.concatenate((cells / (GRID - 1), sigma), -1).astype(np.float32))
    features = paper(obs.reshape(128, -1)).reshape(2, 64, -1)
    rest = features[..., GRID * GRID :]
    assert 0 < float(rest[..., :-1].mean()) < 1
    assert torch.equal(paper.rest(obs), rest)
    assert torch.equal(torch.compile(paper.rest, fullgraph=True)(obs), rest)
    grid = LocalView(GRID, None)
    occupancy = rng.random((32, GRID * GRID)) < 0.2
    xy = rng.integers(0, GRID, size=(32, 2)) / (GRID - 1)
    grid_obs = np.concatenate((occupancy, xy, rng.random((32, 1))), 1).astype(np.float32)
    grid_obs = torch.from_numpy(grid_obs)
    assert torch.equal(grid.rest(grid_obs), grid(grid_obs)[:, GRID * GRID :])


def _observations(n: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    cells = rng.integers(0, GRID, size=(n, OBS_DIM - 1)) / (GRID - 1)
    return torch.from_numpy(np.concatenate((cells, rng.random((n, 1))), 1).astype(np.float32))


def test_alpha_tensor_follows_the_agents_alphas() -> None:
    """The graphs' alpha input is made again exactly when the agent's alphas change: kept
    while they stay, the new values (float32) once they move or a member leaves."""
    compiled = _stacked_agents("improved_noisy_dqn", [], [0, 1, 2])[1]
    kept = compiled._compiled
    seen = []
    for step, rates in [(1, [0.1, 0.5, 0.9]), (1, [0.1, 0.5, 0.9]), (2, [0.1, 0.5, 0.9])]:
        compiled.after_step(step, rates)
        alpha = kept._alpha()
        assert torch.equal(alpha, torch.tensor(compiled.alpha))
        seen.append(alpha)
    assert seen[0] is seen[1]  # the same alphas: the same tensor
    assert not torch.equal(seen[1], seen[2])  # alpha(n) moved with the step
    compiled.select_members([0, 2])
    assert torch.equal(kept._alpha(), torch.tensor(compiled.alpha)) and len(compiled.alpha) == 2
    plain = _stacked_agents("dqn", [], [0, 1])[1]._compiled
    assert torch.equal(plain._alpha(), torch.ones(2))


@pytest.mark.parametrize("case", ["dqn", "improved", "noisy", "noisy_raw"])
def test_compiled_act_is_the_eager_act_to_float_tolerance(case: str) -> None:
    # q_values reads the agent's tensors where they are: after learning steps, and after
    # members are dropped; "noisy_raw": the paper vector as it is, no lookup
    raw = case == "noisy_raw"
    case = "noisy" if raw else case
    name, sets = CASES[case]
    sets = [*sets, "agent.encoding=raw"] if raw else sets
    seeds = [0, 1, 2]
    stacked = _stacked_agents(name, sets, seeds)
    eager, compiled = stacked
    assert compiled._compiled.acts
    obs = _observations(30).view(10, 3, 1, OBS_DIM)

    def agree(members: int) -> None:
        with torch.no_grad():
            for rows in obs[:, :members]:
                q_e, q_c = eager._q_online(rows), compiled._q_online(rows)
                assert q_c.shape == (members, 1, N_ACTIONS)
                torch.testing.assert_close(q_c, q_e, rtol=1e-5, atol=1e-5)

    rates = [0.1, 0.5, 0.9]  # a different alpha per member for the Improved agent
    for agent in stacked:
        agent.after_step(1, rates)
    agree(3)
    for k, batch in enumerate(_stacked_batches(3, seeds)):
        for agent in stacked:
            agent.learn(batch)
            agent.after_step(k + 2, rates)
    agree(3)
    for agent in stacked:
        agent.select_members([0, 2])
        agent.after_step(5, [0.1, 0.9])
    agree(2)
    # one seed: the noisy networks act compiled; a plain one keeps its eager act
    single_e, single_c = _agents(case)
    assert single_c._compiled.acts == (case != "dqn")
    for agent in (single_e, single_c):
        agent.after_step(1, 0.3)
    with torch.no_grad():
        for row in _observations(10, seed=1):
            q_e, q_c = single_e._q_online(row[None]), single_c._q_online(row[None])
            torch.testing.assert_close(q_c, q_e, rtol=1e-5, atol=1e-5)


def test_stacked_trainer_runs_with_compile(tmp_path) -> None:
    cfg = C.build(
        {},
        [
            "train.episodes=3",
            "train.eval_every=0",
            "train.eval_maps=1",
            "train.checkpoint_every=2",
            "agent.learning_starts=16",
            "agent.warmup_steps=10",
            "agent.compile=true",
        ],
        agent="improved_noisy_dqn",
    )
    outs = [tmp_path / "a", tmp_path / "b"]
    results = train_seeds(cfg, [0, 1], outs, progress=False, tensorboard=False)
    assert all(r.env_steps > 16 for r in results)
    for out in outs:
        assert C.load_toml(out / "config.toml")["agent"]["compile"] is True
        checkpoints = sorted((out / "checkpoints").glob("*.pt"))
        state = torch.load(checkpoints[-1], weights_only=True)
        agent = make_agent(cfg.agent, OBS_DIM, N_ACTIONS, cfg.total_steps, 0, GRID)
        agent.load_state_dict(state["agent"])
        assert agent.updates > 0


def test_compile_cost_is_the_first_calls_at_a_new_member_count() -> None:
    # the stacked trainer keeps finished seeds in a compiled ensemble while this estimate of a
    # recompile is more than the rest of the run would save (train_batched._drop_pays)
    seeds = [0, 1, 2, 3]
    compiled = _stacked_agents("dqn", [], seeds)[1]
    cost = compiled._compiled
    compiled.epsilon = 0.0  # greedy: every act runs the network
    assert cost.compile_cost(4) == cost.compile_cost(3) == 0.0  # nothing compiled yet

    def act_and_learn(members: list[int], seed: int = 0) -> None:
        rows = _observations(len(members), seed).numpy()
        compiled.act(rows)
        compiled.learn(_stacked_batches(1, members, seed=seed)[0])

    act_and_learn(seeds)
    first = cost.compile_seconds[4]
    assert set(cost.compile_seconds) == {4} and first > 0.0
    assert cost.compile_cost(4) == 0.0 and cost.compile_cost(3) == first
    act_and_learn(seeds, seed=1)
    assert cost.compile_seconds == {4: first}  # only the calls that compile count
    compiled.select_members([0, 1, 3])
    act_and_learn([0, 1, 3])
    assert cost.compile_cost(3) == 0.0
    assert cost.compile_cost(1) == max(cost.compile_seconds.values())
    # two counts of 2 or more compiled: the second compiled graphs for any count (Dynamo's
    # automatic dynamic shapes), so 2 members compile nothing
    assert cost.compile_cost(2) == 0.0
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    compiled.select_members([0, 2])
    act_and_learn([0, 1])
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs
