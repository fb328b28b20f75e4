"""Scratch arrays on a kernel's stack (pygadget2/stackbuf.py), as the tree walk uses them."""

import numba
import numpy as np
import pytest

from pygadget2.stackbuf import movemask32, stack_array_like_maker, stack_array_maker

_four_f64 = stack_array_maker(np.float64, 4)
_four_i64 = stack_array_maker(np.int64, 4)


@numba.njit(parallel=True)
def _per_iteration_sums(n):
    """In each iteration two buffers of the same maker and one of another are filled from the
    iteration number: they must be three buffers, private to the thread running it."""
    out = np.empty((n, 3))
    for i in numba.prange(n):
        a = numba.carray(_four_f64(), 4)
        b = numba.carray(_four_f64(), 4)
        c = numba.carray(_four_i64(), (2, 2))
        for j in range(4):
            a[j] = i + j
            b[j] = -1.0
            c[j // 2, j % 2] = 10 * i
        out[i, 0] = a.sum()
        out[i, 1] = b.sum()
        out[i, 2] = c.sum()
    return out


def test_each_call_site_is_its_own_buffer_in_each_thread():
    n = 64
    out = _per_iteration_sums(n)
    i = np.arange(n)
    assert np.array_equal(out[:, 0], 4 * i + 6.0)
    assert np.array_equal(out[:, 1], np.full(n, -4.0))
    assert np.array_equal(out[:, 2], 40.0 * i)


_32_u8 = stack_array_maker(np.uint8, 32)


@numba.njit
def _lanes_below(x, limit):
    """The lanes of `x` below `limit` as a uint32 mask, through movemask32."""
    p = _32_u8()
    ok = numba.carray(p, 32)
    for i in range(32):
        ok[i] = np.uint8(x[i] < limit)
    return movemask32(p)


def test_movemask32_packs_lane_i_into_bit_i():
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = rng.uniform(0, 1, 32).astype(np.float32)
        limit = np.float32(rng.uniform(0, 1))
        expected = sum(1 << i for i in range(32) if x[i] < limit)
        assert _lanes_below(x, limit) == expected
    assert _lanes_below(np.zeros(32, np.float32), np.float32(1)) == 0xFFFFFFFF
    assert _lanes_below(np.ones(32, np.float32), np.float32(1)) == 0


_four_like = stack_array_like_maker(4)


@numba.njit
def _first_four_doubled(a):
    b = numba.carray(_four_like(a), 4)
    for j in range(4):
        b[j] = a[j] + a[j]
    return b[0], b[1], b[2], b[3]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_buffer_like_an_array_has_its_dtype(dtype):
    """FLOAT lanes: 0.1f + 0.1f in float32, 0.1 + 0.1 in float64 (a float32 buffer would round)."""
    a = np.array([0.1, 1 / 3, 1e-30, 3e38 / 2], dtype)
    got = _first_four_doubled(a)
    assert np.array_equal(np.array(got, np.float64), (a + a).astype(np.float64))
    if dtype == np.float64:
        assert np.float64(got[1]) == 2 / 3  # not the float32 rounding of 1/3
