"""ChoiceStreams: many generators' ``choice(replace=False)`` calls computed together."""

from __future__ import annotations

import numpy as np
import pytest

from uavnav.env.streams import MAX_ROUNDS, ChoiceStreams


def state_key(generator: np.random.Generator) -> tuple:
    """What decides a generator's future outputs (``uinteger`` only counts while held)."""
    s = generator.bit_generator.state
    held = s["uinteger"] if s["has_uint32"] else None
    return s["state"]["state"], s["state"]["inc"], s["has_uint32"], held


@pytest.mark.parametrize(
    ("population", "size"),
    [(176, 6), (10, 3), (7, 7), (500, 40), (9999, 1), (2, 1), (1, 1), (10_000, 2)],
)
def test_choices_are_the_generators_own(population, size):
    n, rng = 12, np.random.default_rng(population + size)
    streams = ChoiceStreams(n, population, size, capacity=64)  # small: many refills
    assert streams.batched
    reference = [np.random.default_rng(i) for i in range(n)]
    for i in range(n):
        streams.set_generator(i, np.random.default_rng(i))
        if i % 3 == 0:  # start with half of a 64-bit output held
            reference[i].integers(0, 2**32, dtype=np.uint32)
            streams.generator(i).integers(0, 2**32, dtype=np.uint32)
    for step in range(40):
        ids = np.sort(rng.choice(n, size=rng.integers(1, n + 1), replace=False))
        rounds = int(rng.integers(1, 6))
        idx, exact = streams.choices(ids, rounds)
        assert idx.shape == (len(ids), rounds, size) and exact.all()
        taken = rng.integers(0, rounds + 1, size=len(ids))
        for row, i in enumerate(ids.tolist()):
            for r in range(taken[row]):
                want = np.sort(reference[i].choice(population, size=size, replace=False))
                np.testing.assert_array_equal(idx[row, r], want)
        streams.consume(ids, taken)
        if step % 5 == 2:  # hand a generator out; its owner draws from it
            i = int(rng.integers(n))
            generator = streams.generator(i)
            assert state_key(generator) == state_key(reference[i])
            for g in (generator, reference[i]):
                g.random()
                if step % 2:
                    g.integers(0, 2**32, dtype=np.uint32)
    for i in range(n):
        assert state_key(streams.generator(i)) == state_key(reference[i])


def test_a_rejected_draw_is_reported():
    # bound 9998: Lemire rejects 2**32 mod 9999 of 2**32 outputs, one in ~1.6 million
    n, population = 4096, 9999
    assert (2**32) % population > 2000
    streams = ChoiceStreams(n, population, 1)
    for i in range(n):
        streams.set_generator(i, np.random.default_rng(i))
    ids = np.arange(n)
    for _ in range(200):
        idx, exact = streams.choices(ids, MAX_ROUNDS)
        if not exact.all():
            break
        streams.consume(ids, MAX_ROUNDS)
    else:
        pytest.fail("no rejection in 13 million draws")
    i = int(np.flatnonzero(~exact)[0])
    generator = streams.generator(i)
    real = [generator.choice(population, size=1, replace=False)[0] for _ in range(MAX_ROUNDS)]
    assert list(idx[i, :, 0]) != real  # the rejection shifts the draws: not the generator's


def test_where_numpy_draws_otherwise():
    assert not ChoiceStreams(2, 10_001, 3).batched  # NumPy may shuffle the whole population
    assert not ChoiceStreams(2, 10, 0).batched
    streams = ChoiceStreams(2, 10, 3)
    with pytest.raises(ValueError, match="no generator"):
        streams.generator(0)
    streams.set_generator(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rounds"):
        streams.choices(np.array([0]), MAX_ROUNDS + 1)
    assert streams.has_generator.tolist() == [True, False]
    with pytest.raises(ValueError, match="PCG64"):
        streams.set_generator(1, np.random.Generator(np.random.MT19937(0)))
