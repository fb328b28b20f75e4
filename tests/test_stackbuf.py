"""Scratch arrays on a kernel's stack (pygadget2/stackbuf.py), as the tree walk uses them."""

import numba
import numpy as np

from pygadget2.stackbuf import stack_array_maker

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
