"""The replay buffer: wrap-around, sampling filled slots only, seeded determinism, stacked rows
that act as separate buffers."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from uavnav.agents.buffer import ReplayBuffer, ReplayBufferSamples


def _fill(buffer: ReplayBuffer, values: range) -> None:
    """Transition ``i``: obs = [i, -i], action = i % 5, reward = 10 i, next_obs = obs + 0.5,
    terminated on odd ``i``."""
    for i in values:
        obs = np.array([i, -i], dtype=np.float32)
        buffer.add(obs, i % 5, 10.0 * i, obs + 0.5, bool(i % 2))


def test_add_stores_fields() -> None:
    buffer = ReplayBuffer((2,), capacity=4)
    _fill(buffer, range(1, 3))
    assert len(buffer) == 2 and buffer.pos.tolist() == [2] and not buffer.full
    np.testing.assert_array_equal(buffer.observations[0, :2], [[1, -1], [2, -2]])
    np.testing.assert_array_equal(buffer.next_observations[0, :2], [[1.5, -0.5], [2.5, -1.5]])
    np.testing.assert_array_equal(buffer.actions[0, :2], [1, 2])
    np.testing.assert_array_equal(buffer.rewards[0, :2], [10.0, 20.0])
    np.testing.assert_array_equal(buffer.terminated[0, :2], [1.0, 0.0])


def test_wrap_around_overwrites_oldest() -> None:
    buffer = ReplayBuffer((2,), capacity=3)
    _fill(buffer, range(5))  # 0, 1, 2 then 3 -> slot 0, 4 -> slot 1
    assert len(buffer) == 3 and buffer.full and buffer.pos.tolist() == [2]
    np.testing.assert_array_equal(buffer.observations[0, :, 0], [3, 4, 2])
    np.testing.assert_array_equal(buffer.rewards[0], [30.0, 40.0, 20.0])


def test_samples_only_filled_slots() -> None:
    buffer = ReplayBuffer((2,), capacity=100)
    _fill(buffer, range(1, 6))  # slots 0..4 filled with obs 1..5; slots 5.. are zero
    batch = buffer.sample(1000, np.random.default_rng(0))
    values = set(batch.observations[:, 0].tolist())
    assert values == {1.0, 2.0, 3.0, 4.0, 5.0}


def test_sample_types_and_consistency() -> None:
    buffer = ReplayBuffer((2,), capacity=8)
    _fill(buffer, range(6))
    batch = buffer.sample(16, np.random.default_rng(1))
    assert isinstance(batch, ReplayBufferSamples)
    assert batch.observations.shape == (16, 2) and batch.observations.dtype == torch.float32
    assert batch.actions.shape == (16,) and batch.actions.dtype == torch.int64
    assert batch.rewards.dtype == torch.float32 and batch.terminated.dtype == torch.float32
    i = batch.observations[:, 0]  # every field of a row comes from the same transition
    torch.testing.assert_close(batch.rewards, 10 * i)
    torch.testing.assert_close(batch.next_observations, batch.observations + 0.5)
    torch.testing.assert_close(batch.actions, i.long() % 5)
    torch.testing.assert_close(batch.terminated, i % 2)


def test_sampling_is_determined_by_the_generator() -> None:
    buffer = ReplayBuffer((2,), capacity=10)
    _fill(buffer, range(7))
    a = buffer.sample(32, np.random.default_rng(42))
    b = buffer.sample(32, np.random.default_rng(42))
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y)
    # one integers() draw over the filled slots picks the rows
    idx = np.random.default_rng(42).integers(0, 7, size=32)
    np.testing.assert_array_equal(a.observations[:, 0].numpy(), idx.astype(np.float32))


def test_row_state_round_trip() -> None:
    buffer = ReplayBuffer((2,), capacity=5)
    _fill(buffer, range(7))
    state = buffer.row_state_dict(0)
    assert all(isinstance(state[k], torch.Tensor) for k in ("observations", "actions"))
    assert (state["capacity"], state["pos"], state["size"]) == (5, 2, 5)
    restored = ReplayBuffer((2,), capacity=5, rows=2)
    restored.load_row_state(1, torch.load(_saved(state), weights_only=True))
    assert restored.size.tolist() == [0, 5]
    restored = ReplayBuffer((2,), capacity=5)
    restored.load_row_state(0, state)
    _fill(buffer, range(7, 9))
    _fill(restored, range(7, 9))
    a = buffer.sample(8, np.random.default_rng(3))
    b = restored.sample(8, np.random.default_rng(3))
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y)


def test_errors() -> None:
    buffer = ReplayBuffer((2,), capacity=5)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer((2,), capacity=6).load_row_state(0, buffer.row_state_dict(0))
    with pytest.raises(ValueError, match="name the row"):
        ReplayBuffer((2,), capacity=5, rows=2).add(np.zeros(2), 0, 0.0, np.zeros(2), False)
    with pytest.raises(ValueError, match="one generator samples one row"):
        ReplayBuffer((2,), capacity=5, rows=2).sample(4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer((2,), capacity=0)


def test_default_capacity() -> None:
    assert ReplayBuffer((97,)).capacity == 50_000


def _saved(state):
    """``state`` through torch.save and back: what a checkpoint holds."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return buffer


def test_rows_sample_as_separate_buffers() -> None:
    """Row ``m`` of a stacked buffer holds and samples exactly what a one-row buffer fed the
    same transitions does, also after another row stops receiving them."""
    stacked = ReplayBuffer((3,), capacity=5, rows=2)
    singles = [ReplayBuffer((3,), capacity=5) for _ in range(2)]
    data = np.random.default_rng(0)
    for step in range(8):
        rows = [0, 1] if step < 6 else [1]  # row 0 stops early
        n = len(rows)
        obs, nxt = data.random((n, 3), dtype=np.float32), data.random((n, 3), dtype=np.float32)
        act, rew, term = data.integers(5, size=n), data.normal(size=n), data.random(n) < 0.5
        stacked.add(obs, act, rew, nxt, term, rows=rows)
        for j, m in enumerate(rows):
            singles[m].add(obs[j], act[j], rew[j], nxt[j], term[j])
    assert stacked.size.tolist() == [5, 5] and stacked.pos.tolist() == [1, 3]
    got = stacked.sample(4, [np.random.default_rng(1), np.random.default_rng(2)])
    assert got.observations.shape == (2, 4, 3) and got.actions.shape == (2, 4)
    for m, seed in ((0, 1), (1, 2)):
        want = singles[m].sample(4, np.random.default_rng(seed))
        for g, w in zip(got, want, strict=True):
            assert torch.equal(g[m], w)
    one = stacked.sample(4, [np.random.default_rng(2)], rows=[1])
    assert torch.equal(one.observations[0], got.observations[1])
