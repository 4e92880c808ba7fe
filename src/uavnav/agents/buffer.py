"""A preallocated numpy replay buffer shared by all four agents (``agent.buffer_size``, 50 000
transitions by default: docs/agents.md).

Transitions are ``(obs, action, reward, next_obs, terminated)``: only ``terminated`` is kept,
because the targets bootstrap through truncation (docs/environment.md, "Episode end").
Sampling is uniform with replacement, one ``Generator.integers`` call and one fancy-index per
array, and returns a :class:`ReplayBufferSamples` NamedTuple of torch tensors (as SB3's
``ReplayBufferSamples``). :class:`EnsembleReplayBuffer` holds one such ring buffer per stacked seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch


class ReplayBufferSamples(NamedTuple):
    """A sampled mini-batch; row ``i`` of every field is one transition."""

    observations: torch.Tensor  # [B, *obs_shape] float32: s_tm1
    actions: torch.Tensor  # [B] int64: a_tm1
    rewards: torch.Tensor  # [B] float32: r_t
    next_observations: torch.Tensor  # [B, *obs_shape] float32: s_t
    terminated: torch.Tensor  # [B] float32, 1.0 where s_t is terminal (goal or collision)


_FIELDS = ("observations", "actions", "rewards", "next_observations", "terminated")


class ReplayBuffer:
    """A ring buffer of ``capacity`` transitions in preallocated numpy arrays.

    Args:
        obs_shape: shape of one observation (``(97,)`` for the paper observation).
        capacity: number of transitions kept; the oldest is overwritten first.
        device: where :meth:`sample` puts its tensors.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        capacity: int = 50_000,
        device: torch.device | str = "cpu",
    ) -> None:
        if capacity < 1:
            raise ValueError(f"ReplayBuffer: capacity must be >= 1, got {capacity}")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.capacity = capacity
        self.device = torch.device(device)
        self.observations = np.zeros((capacity, *self.obs_shape), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.next_observations = np.zeros((capacity, *self.obs_shape), dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.pos = 0  # the slot the next transition goes to
        self.size = 0  # the number of filled slots

    def __len__(self) -> int:
        return self.size

    @property
    def full(self) -> bool:
        return self.size == self.capacity

    def add(
        self,
        obs: np.ndarray,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
    ) -> None:
        """Store one transition."""
        i = self.pos
        self.observations[i] = obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_observations[i] = next_obs
        self.terminated[i] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def add_batch(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store ``N`` transitions (leading axis), e.g. one step of a vector env, in order.

        With ``N > capacity`` only the last ``capacity`` are kept, as ``N`` calls of
        :meth:`add` would leave them.
        """
        n = len(actions)
        if not (len(obs) == len(rewards) == len(next_obs) == len(terminated) == n):
            raise ValueError("ReplayBuffer.add_batch: all arrays need the same leading length")
        skip = max(n - self.capacity, 0)
        idx = (self.pos + np.arange(skip, n)) % self.capacity
        self.observations[idx] = obs[skip:]
        self.actions[idx] = actions[skip:]
        self.rewards[idx] = rewards[skip:]
        self.next_observations[idx] = next_obs[skip:]
        self.terminated[idx] = terminated[skip:]
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBufferSamples:
        """Draw ``batch_size`` filled slots uniformly with replacement, using ``rng`` only."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        if batch_size < 1:
            raise ValueError(f"ReplayBuffer.sample: batch_size must be >= 1, got {batch_size}")
        idx = rng.integers(0, self.size, size=batch_size)
        batch = ReplayBufferSamples(
            *(torch.from_numpy(getattr(self, name).take(idx, axis=0)) for name in _FIELDS)
        )
        if self.device.type == "cpu":
            return batch
        return ReplayBufferSamples(*(t.to(self.device) for t in batch))

    def state_dict(self) -> dict[str, Any]:
        """Plain numpy arrays and ints (no pickle of objects), for checkpoints."""
        state: dict[str, Any] = {name: getattr(self, name).copy() for name in _FIELDS}
        state.update(capacity=self.capacity, pos=self.pos, size=self.size)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(
                f"ReplayBuffer.load_state_dict: capacity {state['capacity']} does not match "
                f"this buffer's {self.capacity}"
            )
        for name in _FIELDS:
            array = np.asarray(state[name])
            current = getattr(self, name)
            if array.shape != current.shape:
                raise ValueError(
                    f"ReplayBuffer.load_state_dict: {name} has shape {array.shape}, "
                    f"expected {current.shape}"
                )
            current[...] = array
        self.pos = int(state["pos"])
        self.size = int(state["size"])


class EnsembleReplayBuffer:
    """One :class:`~uavnav.agents.buffer.ReplayBuffer` per member, stored as stacked arrays.

    Member ``m``'s ring buffer is row ``m`` of every array; :meth:`add` and :meth:`sample`
    take the members they act on, so members that stopped leave their rows alone. Sampling
    draws each member's indices from that member's own generator, exactly as
    ``ReplayBuffer.sample`` does, and returns ``[len(members), B, ...]`` tensors.
    """

    def __init__(self, n_members: int, obs_shape: Sequence[int], capacity: int = 50_000) -> None:
        if n_members < 1:
            raise ValueError(f"EnsembleReplayBuffer: n_members must be >= 1, got {n_members}")
        if capacity < 1:
            raise ValueError(f"EnsembleReplayBuffer: capacity must be >= 1, got {capacity}")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.capacity = capacity
        s = n_members
        self.observations = np.zeros((s, capacity, *self.obs_shape), dtype=np.float32)
        self.actions = np.zeros((s, capacity), dtype=np.int64)
        self.rewards = np.zeros((s, capacity), dtype=np.float32)
        self.next_observations = np.zeros((s, capacity, *self.obs_shape), dtype=np.float32)
        self.terminated = np.zeros((s, capacity), dtype=np.float32)
        self.pos = np.zeros(s, dtype=np.int64)
        self.size = np.zeros(s, dtype=np.int64)

    def member_state_dict(self, i: int) -> dict[str, Any]:
        """Member ``i``'s buffer in :meth:`ReplayBuffer.state_dict`'s format (a copy)."""
        state: dict[str, Any] = {
            name: getattr(self, name)[i].copy()
            for name in ("observations", "actions", "rewards", "next_observations", "terminated")
        }
        state.update(capacity=self.capacity, pos=int(self.pos[i]), size=int(self.size[i]))
        return state

    def add(
        self,
        members: Sequence[int],
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """One transition for each of ``members`` (row ``j`` of the arrays is ``members[j]``'s)."""
        rows = np.asarray(members, dtype=np.int64)
        cols = self.pos[rows]
        self.observations[rows, cols] = obs
        self.actions[rows, cols] = actions
        self.rewards[rows, cols] = rewards
        self.next_observations[rows, cols] = next_obs
        self.terminated[rows, cols] = terminated
        self.pos[rows] = (cols + 1) % self.capacity
        self.size[rows] = np.minimum(self.size[rows] + 1, self.capacity)

    def sample(
        self, members: Sequence[int], batch_size: int, rngs: Sequence[np.random.Generator]
    ) -> ReplayBufferSamples:
        """``batch_size`` transitions per member, uniform with replacement from ``rngs[j]``."""
        rows = np.asarray(members, dtype=np.int64)
        if (self.size[rows] == 0).any():
            raise ValueError("EnsembleReplayBuffer.sample: a member's buffer is empty")
        idx = np.stack(
            [
                rng.integers(0, self.size[m], size=batch_size)
                for m, rng in zip(rows.tolist(), rngs, strict=True)
            ]
        )
        # row m, slot k is flat row m * capacity + k: one take per array (2-D fancy indexing
        # of the same rows costs ~2x)
        flat = rows[:, None] * self.capacity + idx
        n = self.observations.shape[0] * self.capacity

        return ReplayBufferSamples(
            *(
                torch.from_numpy(array.reshape(n, *array.shape[2:]).take(flat, axis=0))
                for array in (getattr(self, name) for name in ReplayBufferSamples._fields)
            )
        )
