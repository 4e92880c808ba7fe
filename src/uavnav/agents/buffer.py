"""The replay buffer of every agent: preallocated numpy rings, one row per stacked seed
(``agent.buffer_size``, 50 000 transitions a row by default: docs/agents.md).

Transitions are ``(obs, action, reward, next_obs, terminated)``: only ``terminated`` is kept,
because the targets bootstrap through truncation (docs/environment.md, "Episode end").
Sampling is uniform with replacement, each row's indices drawn from that row's own generator,
and returns a :class:`ReplayBufferSamples` NamedTuple of torch tensors (as SB3's
``ReplayBufferSamples``). A single-seed buffer is one row.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch


class ReplayBufferSamples(NamedTuple):
    """A sampled mini-batch ``[S, B, ...]`` (``[B, ...]`` from one generator); along ``B`` each
    index is one transition."""

    observations: torch.Tensor  # float32: s_tm1
    actions: torch.Tensor  # int64: a_tm1
    rewards: torch.Tensor  # float32: r_t
    next_observations: torch.Tensor  # float32: s_t
    terminated: torch.Tensor  # float32, 1.0 where s_t is terminal (goal or collision)


_FIELDS = ReplayBufferSamples._fields


class ReplayBuffer:
    """``rows`` ring buffers of ``capacity`` transitions each, as stacked numpy arrays: row ``i``
    of every array is seed ``i``'s buffer, and the oldest transition of a row is overwritten
    first.

    :meth:`add` and :meth:`sample` take the rows they act on (default: all), so the rows of seeds
    that stopped are left alone. A buffer of one row also takes a single unbatched transition,
    ``add(obs, action, reward, next_obs, terminated)``, and ``sample(batch_size, rng)`` with one
    generator returns unstacked ``[B, ...]`` tensors.

    Args:
        obs_shape: shape of one observation (``(97,)`` for the paper observation).
        capacity: transitions kept per row.
        device: where :meth:`sample` puts its tensors.
        rows: the number of stacked seeds.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        capacity: int = 50_000,
        device: torch.device | str = "cpu",
        *,
        rows: int = 1,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"ReplayBuffer: capacity must be >= 1, got {capacity}")
        if rows < 1:
            raise ValueError(f"ReplayBuffer: rows must be >= 1, got {rows}")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.capacity, self.rows = capacity, rows
        self.device = torch.device(device)
        self.observations = np.zeros((rows, capacity, *self.obs_shape), dtype=np.float32)
        self.actions = np.zeros((rows, capacity), dtype=np.int64)
        self.rewards = np.zeros((rows, capacity), dtype=np.float32)
        self.next_observations = np.zeros((rows, capacity, *self.obs_shape), dtype=np.float32)
        self.terminated = np.zeros((rows, capacity), dtype=np.float32)
        self.pos = np.zeros(rows, dtype=np.int64)  # per row, the slot of the next transition
        self.size = np.zeros(rows, dtype=np.int64)  # per row, the number of filled slots

    def __len__(self) -> int:
        """The filled slots of the fullest row (all rows fill alike in the training loop)."""
        return int(self.size.max())

    @property
    def full(self) -> bool:
        return bool((self.size == self.capacity).all())

    def _rows(self, rows: Sequence[int] | None) -> np.ndarray:
        return np.arange(self.rows) if rows is None else np.asarray(rows, dtype=np.int64)

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray | int,
        rewards: np.ndarray | float,
        next_obs: np.ndarray,
        terminated: np.ndarray | bool,
        rows: Sequence[int] | None = None,
    ) -> None:
        """One transition for each of ``rows``: entry ``j`` of every array is ``rows[j]``'s."""
        if np.ndim(actions) == 0:  # one unbatched transition
            if self.rows != 1 and rows is None:
                raise ValueError("ReplayBuffer.add: name the row of an unbatched transition")
            obs, next_obs = np.asarray(obs)[None], np.asarray(next_obs)[None]
            actions, rewards, terminated = [actions], [rewards], [terminated]
        index = self._rows(rows)
        slots = self.pos[index]
        self.observations[index, slots] = obs
        self.actions[index, slots] = actions
        self.rewards[index, slots] = rewards
        self.next_observations[index, slots] = next_obs
        self.terminated[index, slots] = terminated
        self.pos[index] = (slots + 1) % self.capacity
        self.size[index] = np.minimum(self.size[index] + 1, self.capacity)

    def sample(
        self,
        batch_size: int,
        rngs: Sequence[np.random.Generator] | np.random.Generator,
        rows: Sequence[int] | None = None,
    ) -> ReplayBufferSamples:
        """``batch_size`` filled slots per row, uniform with replacement, row ``rows[j]``'s drawn
        by ``rngs[j]`` only: ``[len(rows), B, ...]`` tensors (``[B, ...]`` for one generator)."""
        single = isinstance(rngs, np.random.Generator)
        index = self._rows(rows)
        if single and len(index) != 1:
            raise ValueError("ReplayBuffer.sample: one generator samples one row; pass one a row")
        generators = [rngs] if single else list(rngs)
        if len(generators) != len(index):
            raise ValueError(
                f"ReplayBuffer.sample: {len(generators)} generators for {len(index)} rows"
            )
        if batch_size < 1:
            raise ValueError(f"ReplayBuffer.sample: batch_size must be >= 1, got {batch_size}")
        if (self.size[index] == 0).any():
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        slots = np.stack(
            [
                rng.integers(0, self.size[i], size=batch_size)
                for i, rng in zip(index.tolist(), generators, strict=True)
            ]
        )
        # row i, slot k is flat entry i * capacity + k: one take per array
        flat = index[:, None] * self.capacity + slots
        if single:
            flat = flat[0]
        n = self.rows * self.capacity
        batch = ReplayBufferSamples(
            *(
                torch.from_numpy(array.reshape(n, *array.shape[2:]).take(flat, axis=0))
                for array in (getattr(self, name) for name in _FIELDS)
            )
        )
        if self.device.type == "cpu":
            return batch
        return ReplayBufferSamples(*(t.to(self.device) for t in batch))

    def row_state_dict(self, row: int = 0) -> dict[str, Any]:
        """Row ``row`` as tensors and ints (a copy), for checkpoints that load with
        ``torch.load(weights_only=True)``."""
        state: dict[str, Any] = {
            name: torch.from_numpy(getattr(self, name)[row].copy()) for name in _FIELDS
        }
        state.update(capacity=self.capacity, pos=int(self.pos[row]), size=int(self.size[row]))
        return state

    def load_row_state(self, row: int, state: dict[str, Any]) -> None:
        """Load a :meth:`row_state_dict` into row ``row``."""
        if int(state["capacity"]) != self.capacity:
            raise ValueError(
                f"ReplayBuffer.load_row_state: capacity {state['capacity']} does not match "
                f"this buffer's {self.capacity}"
            )
        for name in _FIELDS:
            value = state[name]
            array = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
            current = getattr(self, name)[row]
            if array.shape != current.shape:
                raise ValueError(
                    f"ReplayBuffer.load_row_state: {name} has shape {array.shape}, "
                    f"expected {current.shape}"
                )
            current[...] = array
        self.pos[row], self.size[row] = int(state["pos"]), int(state["size"])


__all__ = ["ReplayBuffer", "ReplayBufferSamples"]
