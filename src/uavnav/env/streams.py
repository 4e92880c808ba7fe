"""Many generators' ``Generator.choice(population, size, replace=False)``, computed together.

The vector env draws each sub-env's random obstacles from that sub-env's own generator,
exactly as the single env does (one such ``choice`` per try). Calling ``choice`` once per
sub-env and try is a Python call each, most of a large vector env's step; this
module reproduces those calls with array operations instead.

For a population of at most 10,000 NumPy draws the sample with Floyd's algorithm and then
shuffles it, each step one Lemire-bounded draw of ``next_uint32`` (bound ``j`` for Floyd's
steps ``j = population - size, ..., population - 1``, then ``i = size - 1, ..., 1`` for the
shuffle; a bound of 0 draws nothing). Unless Lemire's method rejects a draw (probability
``2**32 mod (bound + 1)`` in ``2**32``, under one in 400,000 for bounds below 10,000), one
``choice`` therefore reads a fixed number of consecutive 32-bit outputs, and which elements it
returns is a function of them. PCG64's ``next_uint32`` splits each 64-bit output into its low
then its high half, so a generator's 32-bit outputs are its ``random_raw`` outputs split that
way, after the half it may hold from before.

:class:`ChoiceStreams` reads each generator's outputs ahead into a buffer, computes any number
of following ``choice`` calls of many generators at once from them, and reports where a
rejection would occur (that generator then takes its real ``choice`` calls). A generator is
put back exactly where its own draws left it before it is handed out
(:meth:`ChoiceStreams.generator`), so it continues as if every ``choice`` had been called.
"""

from __future__ import annotations

import numpy as np

#: NumPy's ``choice(replace=False)`` uses Floyd's algorithm up to this population
MAX_POPULATION = 10_000
#: the most choices :meth:`ChoiceStreams.choices` reads ahead of a generator
MAX_ROUNDS = 32
_LOW = np.uint64(0xFFFFFFFF)
_HALF = np.uint64(32)


def rows_any(b: np.ndarray) -> np.ndarray:
    """``b.any(axis=1)`` of a 2-D bool array, with rows of up to 8 read as one ``uint64`` each
    (a reduction over short rows costs some 15 ns a row; this, a few ns)."""
    rows, width = b.shape
    if width > 8:
        return b.any(axis=1)
    padded = np.zeros((rows, 8), dtype=bool)
    padded[:, :width] = b
    return padded.view(np.uint64)[:, 0] != 0


class ChoiceStreams:
    """The generators of ``n`` sub-envs and their 32-bit outputs read ahead.

    ``batched`` is False where NumPy would not use Floyd's algorithm (a population over
    10,000) or the sample is empty; then only :meth:`generator` applies.
    """

    def __init__(self, n: int, population: int, size: int, capacity: int = 512) -> None:
        self.population, self.size = int(population), int(size)
        self.batched = 1 <= self.size <= self.population <= MAX_POPULATION
        self.generators: list[np.random.Generator | None] = [None] * n
        # each bounded draw of one choice: Floyd's steps, then the shuffle's
        bounds = [
            *range(self.population - self.size, self.population),
            *range(self.size - 1, 0, -1),
        ]
        bounds = [b for b in bounds if b > 0]
        #: 32-bit outputs one choice reads when no draw is rejected
        self.per_choice = len(bounds)
        self._excl = np.array(bounds, dtype=np.uint64) + np.uint64(1)
        self._excl32 = self._excl.astype(np.uint32)
        # Lemire rejects a leftover below this
        self._threshold = (np.uint64(2**32) % self._excl).astype(np.uint32)
        self._floyd_reads = sum(1 for j in range(self.population - self.size, self.population) if j)
        self._capacity = max(int(capacity), MAX_ROUNDS * self.per_choice + 1)
        self._buffer = np.zeros((n, self._capacity), dtype=np.uint32)
        self._pos = np.zeros(n, dtype=np.int64)
        self._end = np.zeros(n, dtype=np.int64)
        # True where the buffer holds outputs read ahead, so the generator itself is further on
        self._ahead = np.zeros(n, dtype=bool)
        #: True where a sub-env has a generator
        self.has_generator = np.zeros(n, dtype=bool)

    def set_generator(self, i: int, generator: np.random.Generator) -> None:
        """Give sub-env ``i`` a new generator (nothing read ahead yet); a ``PCG64`` one, whose
        32-bit outputs are its 64-bit ones split in halves (``gymnasium``'s seeding makes
        those)."""
        if not isinstance(generator.bit_generator, np.random.PCG64):
            raise ValueError(
                f"generator: ChoiceStreams reads PCG64 generators, got "
                f"{type(generator.bit_generator).__name__}"
            )
        self.generators[i] = generator
        self.has_generator[i] = True
        self._pos[i] = self._end[i] = 0
        self._ahead[i] = False

    def generator(self, i: int) -> np.random.Generator:
        """Sub-env ``i``'s generator, moved back to just after the outputs its draws used.

        Its owner may draw from it; the next :meth:`choices` reads on from wherever it is.
        """
        gen = self.generators[i]
        if gen is None:
            raise ValueError(f"sub-env {i} has no generator yet")
        if self._ahead[i]:
            unused = int(self._end[i] - self._pos[i])
            bits = gen.bit_generator
            bits.advance(-(unused // 2))  # also clears a held half
            if unused % 2:  # the next output is the high half of one already drawn
                state = bits.state
                state["has_uint32"], state["uinteger"] = 1, int(self._buffer[i, self._pos[i]])
                bits.state = state
            self._pos[i] = self._end[i] = 0
            self._ahead[i] = False
        return gen

    def choices(
        self, ids: np.ndarray, rounds: int, skip: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The next ``rounds`` ``choice(population, size, replace=False)`` results of each
        generator in ``ids`` (after the first ``skip[row]`` of them): ``[k, rounds, size]``,
        each sorted, and ``[k]`` bool, False where a draw among them is rejected (those rows
        are not the generator's; take its real ``choice`` calls, through :meth:`generator`).
        Moves no generator on: :meth:`consume` does."""
        k, size, c = len(ids), self.size, self.per_choice
        if not 1 <= rounds <= MAX_ROUNDS:
            raise ValueError(f"rounds: must lie in 1..{MAX_ROUNDS}, got {rounds}")
        if skip is None:
            skip = np.zeros(k, dtype=np.int64)
        elif len(skip) and (skip + rounds > MAX_ROUNDS).any():
            raise ValueError(f"skip: at most {MAX_ROUNDS} choices ahead, got {skip.max() + rounds}")
        self._reserve(ids, (skip + rounds) * c)
        start = self._pos[ids] + skip * c
        at = (ids * self._capacity + start)[:, None] + np.arange(rounds * c)
        raw = self._buffer.reshape(-1).take(at).reshape(k * rounds, c)
        # Lemire: the draw times (bound + 1); the leftover is its low half (a wrapping uint32
        # product), the value its high half (needed for Floyd's steps only)
        rejected = raw * self._excl32 < self._threshold
        exact = np.ones(k, dtype=bool)
        if np.count_nonzero(rejected):  # about once in 400,000 draws
            exact = ~rejected.reshape(k, rounds * c).any(axis=1)
        floyd = self._floyd_reads
        value = ((raw[:, :floyd].astype(np.uint64) * self._excl[:floyd]) >> _HALF).astype(np.int64)
        # Floyd's steps: a draw already taken is replaced by that step's j. With no two draws
        # equal nothing is replaced and the sample is the draws themselves; the rest take the
        # steps one by one.
        first = self.population - size
        if first == 0:  # the first bound is 0: that draw is 0 and reads nothing
            value = np.concatenate((np.zeros((len(value), 1), np.int64), value), axis=1)
        idx = np.sort(value[:, :size], axis=1)
        repeated = np.flatnonzero(rows_any(idx[:, 1:] == idx[:, :-1]))
        if len(repeated):
            drawn = value[repeated, :size]
            taken = drawn.copy()
            for t in range(1, size):
                here = drawn[:, t]
                seen = (taken[:, :t] == here[:, None]).any(axis=1)
                taken[:, t] = np.where(seen, first + t, here)
            taken.sort(axis=1)
            idx[repeated] = taken
        return idx.reshape(k, rounds, size), exact

    def consume(self, ids: np.ndarray, n_choices: np.ndarray | int) -> None:
        """Mark ``n_choices`` (per row of ``ids``) of :meth:`choices`' results as drawn."""
        self._pos[ids] += np.asarray(n_choices, dtype=np.int64) * self.per_choice

    def _reserve(self, ids: np.ndarray, need: np.ndarray | int) -> None:
        """Read ahead so that every generator in ``ids`` has ``need`` outputs buffered."""
        short = ids[self._end[ids] - self._pos[ids] < need]
        for i in short.tolist():
            gen = self.generators[i]
            if gen is None:
                raise ValueError(f"sub-env {i} has no generator yet")
            if self._ahead[i]:
                head = self._buffer[i, self._pos[i] : self._end[i]].copy()
            else:  # read from the generator itself, the half it may hold first
                state = gen.bit_generator.state
                head = np.array([state["uinteger"]] if state["has_uint32"] else [], np.uint32)
            n_raw = (self._capacity - len(head)) // 2
            raw = gen.bit_generator.random_raw(n_raw)
            row = self._buffer[i]
            row[: len(head)] = head
            row[len(head) : len(head) + 2 * n_raw : 2] = raw & _LOW
            row[len(head) + 1 : len(head) + 2 * n_raw : 2] = raw >> _HALF
            self._pos[i], self._end[i] = 0, len(head) + 2 * n_raw
            self._ahead[i] = True


__all__ = ["MAX_POPULATION", "MAX_ROUNDS", "ChoiceStreams", "rows_any"]
