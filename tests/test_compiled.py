"""uavnav.agents.compiled (``agent.compile = true``): the compiled gradient step is the eager
one's algorithm (to float tolerance: it rounds in its own order), keeps Adam's state where
checkpoints find it, and the stacked trainer refuses it clearly."""

import numpy as np
import pytest
import torch

from uavnav import config as C
from uavnav.agents.buffer import ReplayBuffer, ReplayBufferSamples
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


def test_stacked_trainer_refuses_compile_before_writing(tmp_path) -> None:
    cfg = C.build({}, ["train.episodes=4", "agent.compile=true"], agent="dqn")
    outs = [tmp_path / "a", tmp_path / "b"]
    with pytest.raises(ValueError, match="agent.compile"):
        train_seeds(cfg, [0, 1], outs, progress=False, tensorboard=False)
    assert not any(p.exists() for p in outs)
