"""The replay buffer of every agent: preallocated NumPy rings, one row per stacked seed. Imports
torch only.

Transitions are ``(obs, action, reward, next_obs, terminated)``: truncation is not kept, because
the targets bootstrap through it. Sampling is uniform with replacement, each row's indices drawn
by that row's own generator, into torch tensors (as SB3's ``ReplayBufferSamples``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch


class ReplayBufferSamples(NamedTuple):
    """A mini-batch ``[S, B, ...]`` (``[B, ...]`` for one seed's)."""

    observations: torch.Tensor  # float32: s_tm1
    actions: torch.Tensor  # int64: a_tm1
    rewards: torch.Tensor  # float32: r_t
    next_observations: torch.Tensor  # float32: s_t
    terminated: torch.Tensor  # float32, 1.0 where s_t is terminal (goal or collision)


_FIELDS = ReplayBufferSamples._fields


class ReplayBuffer:
    """``rows`` rings of ``capacity`` transitions: row ``i`` of every array is seed ``i``'s.

    :meth:`add` and :meth:`sample` act on the ``rows`` named (default: all); a one-row buffer
    also takes one unbatched transition, and ``sample`` with one generator returns ``[B, ...]``.
    """

    def __init__(self, obs_shape: Sequence[int], capacity: int = 50_000, *, rows: int = 1) -> None:
        if capacity < 1 or rows < 1:
            raise ValueError(
                f"ReplayBuffer: capacity and rows must be >= 1, got {capacity}, {rows}"
            )
        self.capacity, self.rows = capacity, rows
        shape = (rows, capacity, *(int(d) for d in obs_shape))
        self.observations = np.zeros(shape, dtype=np.float32)
        self.actions = np.zeros((rows, capacity), dtype=np.int64)
        self.rewards = np.zeros((rows, capacity), dtype=np.float32)
        self.next_observations = np.zeros(shape, dtype=np.float32)
        self.terminated = np.zeros((rows, capacity), dtype=np.float32)
        self.pos = np.zeros(rows, dtype=np.int64)  # per row, the slot of the next transition
        self.size = np.zeros(rows, dtype=np.int64)  # per row, the number of filled slots

    def __len__(self) -> int:
        """The filled slots of the fullest row."""
        return int(self.size.max())

    @property
    def full(self) -> bool:
        return bool((self.size == self.capacity).all())

    def _index(self, rows: Sequence[int] | None) -> np.ndarray:
        return np.arange(self.rows) if rows is None else np.asarray(rows, dtype=np.int64)

    def add(self, obs, actions, rewards, next_obs, terminated, rows=None) -> None:
        """One transition for each of ``rows``: entry ``j`` of every array is ``rows[j]``'s."""
        if np.ndim(actions) == 0:  # one unbatched transition
            if self.rows != 1 and rows is None:
                raise ValueError("ReplayBuffer.add: name the row of an unbatched transition")
            obs, next_obs = np.asarray(obs)[None], np.asarray(next_obs)[None]
            actions, rewards, terminated = [actions], [rewards], [terminated]
        index = self._index(rows)
        slots = self.pos[index]
        for name, value in zip(_FIELDS, (obs, actions, rewards, next_obs, terminated), strict=True):
            getattr(self, name)[index, slots] = value
        self.pos[index] = (slots + 1) % self.capacity
        self.size[index] = np.minimum(self.size[index] + 1, self.capacity)

    def sample(self, batch_size: int, rngs, rows=None) -> ReplayBufferSamples:
        """``batch_size`` filled slots of row ``rows[j]``, drawn by ``rngs[j]`` only:
        ``[len(rows), B, ...]`` tensors (``[B, ...]`` for one generator, not in a list)."""
        single = isinstance(rngs, np.random.Generator)
        index, generators = self._index(rows), [rngs] if single else list(rngs)
        if len(generators) != len(index):
            raise ValueError(
                f"ReplayBuffer.sample: {len(generators)} generators for {len(index)} rows "
                "(one generator samples one row)"
            )
        if batch_size < 1:
            raise ValueError(f"ReplayBuffer.sample: batch_size must be >= 1, got {batch_size}")
        if (self.size[index] == 0).any():
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        slots = np.stack(
            [
                rng.integers(0, self.size[i], size=batch_size)
                for i, rng in zip(index, generators, strict=True)
            ]
        )
        flat = index[:, None] * self.capacity + slots  # row i, slot k: one take per array
        flat = flat[0] if single else flat
        n = self.rows * self.capacity
        arrays = (getattr(self, name) for name in _FIELDS)
        return ReplayBufferSamples(
            *(torch.from_numpy(a.reshape(n, *a.shape[2:]).take(flat, axis=0)) for a in arrays)
        )

    def row_state_dict(self, row: int = 0) -> dict[str, Any]:
        """Row ``row`` as tensors and ints (a copy), for ``torch.load(weights_only=True)``."""
        state: dict[str, Any] = {n: torch.from_numpy(getattr(self, n)[row].copy()) for n in _FIELDS}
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
            array, current = np.asarray(state[name]), getattr(self, name)
            if array.shape != current[row].shape:
                raise ValueError(
                    f"ReplayBuffer.load_row_state: {name} has shape {array.shape}, "
                    f"expected {current[row].shape}"
                )
            current[row] = array
        self.pos[row], self.size[row] = int(state["pos"]), int(state["size"])
