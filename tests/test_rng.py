"""pygadget2.rng: GSL ranlxd1 bit-exactness and GADGET's RndTable (system.c)."""

import types

import numba
import numpy as np
import pytest

from pygadget2 import rng

# gsl_rng_ranlxd1 seeded with 42: the first five gsl_rng_uniform values (spec algorithms.md §12.1)
GSL_RANLXD1_SEED42 = (
    "0.66962007120990563", "0.26813969602963539", "0.0948083864381708",
    "0.31262174009276222", "0.34292274337927253",
)


def test_first_draws_bit_exact():
    gen = rng.Ranlxd1(42)
    for text in GSL_RANLXD1_SEED42:
        assert gen.uniform() == float(text)  # exact double equality


def test_array_equals_scalar_draws_across_cycles():
    a = rng.Ranlxd1(42)
    b = rng.Ranlxd1(42)
    scalars = np.array([a.uniform() for _ in range(100)])
    chunks = np.concatenate([b.uniform_array(n) for n in (1, 11, 12, 13, 0, 63)])
    assert np.array_equal(scalars, chunks)


def test_values_are_48bit_fractions_and_uniform():
    x = rng.Ranlxd1(7).uniform_array(60000)
    assert np.all((x >= 0) & (x < 1))
    assert np.array_equal(x * 2.0**48, np.rint(x * 2.0**48))
    assert abs(x.mean() - 0.5) < 0.005
    assert len(np.unique(x)) == x.size


def test_seed_zero_is_seed_one_and_seeds_differ():
    assert np.array_equal(rng.Ranlxd1(0).uniform_array(30), rng.Ranlxd1(1).uniform_array(30))
    assert not np.array_equal(rng.Ranlxd1(42).uniform_array(30), rng.Ranlxd1(43).uniform_array(30))


@pytest.mark.parametrize("ndraw", [0, 1, 11, 12, 13, 3000])
def test_gsl_state_round_trip(ndraw):
    gen = rng.Ranlxd1(42)
    gen.uniform_array(ndraw)
    data = gen.gsl_state_bytes()
    assert len(data) == 120
    copy = rng.Ranlxd1.from_gsl_state_bytes(data)
    assert np.array_equal(copy.uniform_array(50), gen.uniform_array(50))


def test_fresh_state_layout_matches_gsl_seeding():
    # after gsl_rng_set: carry 0, ir 11, jr 7, ir_old 0, pr 202
    data = rng.Ranlxd1(42).gsl_state_bytes()
    assert np.frombuffer(data[96:104], "<f8")[0] == 0.0
    assert list(np.frombuffer(data[104:], "<u4")) == [11, 7, 0, 202]


def test_set_random_numbers_creates_and_refills():
    run = types.SimpleNamespace(rng=None, rnd_table=None)
    rng.set_random_numbers(run)
    first = rng.random_table(run).copy()
    assert first.dtype == np.float64 and first.shape == (3000,)
    assert first[0] == float(GSL_RANLXD1_SEED42[0])
    rng.set_random_numbers(run)
    second = rng.random_table(run)
    reference = rng.Ranlxd1(42).uniform_array(6000)
    assert np.array_equal(first, reference[:3000])
    assert np.array_equal(second, reference[3000:])


def test_unread_refills_are_skipped_to_gadgets_table():
    """Refills nobody reads are drawn at the next read: the table is GADGET-2's of that
    refill, and the generator is where GADGET-2's is (the next draws agree too)."""
    run = types.SimpleNamespace(rng=None, rnd_table=None)
    for _ in range(5):
        rng.set_random_numbers(run)
    assert run.rnd_table.values is None and not run.rnd_table.drawn
    reference = rng.Ranlxd1(42)
    expected = reference.uniform_array(15000)[12000:]
    assert np.array_equal(rng.random_table(run), expected)
    assert run.rnd_table.drawn
    assert np.array_equal(run.rng.uniform_array(7), reference.uniform_array(7))


def test_skip_equals_drawing():
    for taken, n in ((0, 0), (0, 1), (5, 7), (11, 25), (12, 3000)):
        a, b = rng.Ranlxd1(9), rng.Ranlxd1(9)
        a.uniform_array(taken)
        b.uniform_array(taken)
        a.skip(n)
        b.uniform_array(n)
        assert np.array_equal(a.state, b.state) and np.array_equal(a.ring, b.ring)


@pytest.mark.parametrize("seed", [42, 1, 7])
def test_skip_by_jump_equals_the_recurrence(seed):
    """The jump of whole cycles (the LCG form of the recurrence) lands where the recurrence
    does, from a fresh seeding (off the orbit) and from later states, for short and long skips."""
    for taken in (0, 1, 11, 12, 13, 40):
        for n in (1, 12, 13, 24, 25, 37, 2999, 888 * 3000):
            jumped, stepped = rng.Ranlxd1(seed), rng.Ranlxd1(seed)
            jumped.uniform_array(taken)
            stepped.uniform_array(taken)
            jumped.skip(n)
            rng._skip(stepped.ring, stepped.state, n)
            assert np.array_equal(jumped.state, stepped.state), (taken, n)
            assert np.array_equal(jumped.ring, stepped.ring), (taken, n)
            assert np.array_equal(jumped.uniform_array(25), stepped.uniform_array(25))


def test_long_skip_steps_at_most_two_cycles(monkeypatch):
    """Only the first cycle after GSL's seeding (off the orbit) and the last, partly taken
    cycle run the recurrence; the refills in between are one modular power."""
    stepped = []
    loop = rng._skip

    def counting_skip(ring, state, n):
        stepped.append(n)
        loop(ring, state, n)

    monkeypatch.setattr(rng, "_skip", counting_skip)
    gen = rng.Ranlxd1(42)
    assert not rng._on_orbit(gen.ring, gen.state)
    gen.skip(888 * 3000)
    assert sum(stepped) <= 2 * 12
    assert rng._on_orbit(gen.ring, gen.state)


def test_state_off_the_orbit_is_skipped_by_the_recurrence():
    """A borrow the digits do not imply (possible only in a foreign restart state) is never
    jumped: the skip then steps, as drawing would."""
    odd, reference = rng.Ranlxd1(42), rng.Ranlxd1(42)
    for gen in (odd, reference):
        gen.uniform_array(30)
        gen.state[1] ^= 1
    assert not rng._on_orbit(odd.ring, odd.state)
    odd.skip(5000)
    reference.uniform_array(5000)
    assert np.array_equal(odd.state, reference.state) and np.array_equal(odd.ring, reference.ring)


def test_read_before_any_refill_is_an_error():
    with pytest.raises(RuntimeError, match="before set_random_numbers"):
        rng.random_table(types.SimpleNamespace(rng=None, rnd_table=None))


def test_get_random_number_uses_c_int_modulo():
    run = types.SimpleNamespace(rnd_table=rng.RandomTable.of(np.arange(3000, dtype=np.float64)))
    assert rng.get_random_number(run, 3001) == 1.0
    assert rng.get_random_number(run, np.uint32(2**31 - 1)) == (2**31 - 1) % 3000
    ids = np.array([0, 2999, 3000, 123456], np.uint32)
    assert np.array_equal(rng.random_numbers_for(run, ids), ids % 3000)
    # LONGIDS: the id is truncated to a C int
    assert rng.get_random_number(run, np.uint64(2**32 + 5)) == 5.0
    assert np.array_equal(rng.random_numbers_for(run, np.array([2**32 + 5, 2**33 + 3001], np.uint64)), [5, 1])


def test_ids_beyond_int_max_wrap_into_the_table():
    """GADGET-2's C remainder of a negative int would index before RndTable (undefined);
    pygadget2 wraps such IDs into the table (Python's remainder of the C int)."""
    run = types.SimpleNamespace(rnd_table=rng.RandomTable.of(np.arange(3000, dtype=np.float64)))
    for pid in (2**31, 2**31 + 5, 2**32 - 1):
        c_int = pid - 2**32
        assert rng.get_random_number(run, np.uint32(pid)) == c_int % 3000
        assert rng.rnd_index(np.uint32(pid)) == c_int % 3000
    assert 0 <= rng.rnd_indices(np.arange(2**31 - 10, 2**31 + 10, dtype=np.uint32)).min()


def test_refill_is_fast():
    import time

    gen = rng.Ranlxd1(42)
    gen.uniform_array(3000)  # compile / load cache
    t0 = time.perf_counter()
    for _ in range(10):
        gen.uniform_array(3000)
    assert (time.perf_counter() - t0) / 10 < 2e-3


def test_id_words_give_the_low_32_bits_with_one_kernel_type_for_both_id_widths():
    # the tree's re-routing and PSEUDOSYMMETRIC read only an ID's low 32 bits; passing the IDs as
    # 32-bit words keeps those kernels' argument types the same with and without LONGIDS
    long_ids = np.array([1, 2999, 3000, 2**31 + 5, 2**32 - 1, 2**32, 2**32 + 7, 2**63 + 2**40 + 11],
                        np.uint64)
    short_ids = (long_ids & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    wide, narrow = rng.id_words(long_ids), rng.id_words(short_ids)
    assert numba.typeof(wide) == numba.typeof(narrow)
    assert wide.words.base is not None  # a view of the IDs, not a copy
    for i in range(long_ids.size):
        assert rng.low_id(wide, i) == rng.low_id(narrow, i) == int(long_ids[i]) % 2**32
        assert rng.rnd_index(rng.low_id(wide, i)) == rng.rnd_index(int(short_ids[i]))
