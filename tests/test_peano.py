"""Peano-Hilbert keys and order (pygadget2/peano.py against peano.c's tables, spec §11)."""

import numpy as np

from pygadget2 import peano


def all_keys(bits):
    n = 1 << bits
    keys = np.empty((n, n, n), np.int64)
    for x in range(n):
        for y in range(n):
            for z in range(n):
                keys[x, y, z] = peano.peano_hilbert_key(x, y, z, bits)
    return keys


def test_one_bit_keys_are_rotation_zero_table():
    for x in range(2):
        for y in range(2):
            for z in range(2):
                assert peano.peano_hilbert_key(x, y, z, 1) == peano.QUADRANTS[0, x, y, z]


def test_hand_worked_two_bit_key():
    # first level: quad 0 -> key 0, sense -1, rotation 0 -> rotx^3 -> 12;
    # second level: quadrants[12][1][0][0] = 4, sense -1 -> 7 - 4 = 3
    assert peano.peano_hilbert_key(1, 0, 0, 2) == 3
    # (0,0,1): quadrants[12][0][0][1] = 6 -> 7 - 6 = 1
    assert peano.peano_hilbert_key(0, 0, 1, 2) == 1


def test_bijection_and_adjacency_on_small_grids():
    for bits in (1, 2, 3):
        keys = all_keys(bits)
        n = 1 << bits
        assert np.array_equal(np.sort(keys.ravel()), np.arange(n ** 3))
        cells = np.array(np.unravel_index(np.argsort(keys.ravel()), keys.shape)).T
        steps = np.abs(np.diff(cells, axis=0)).sum(axis=1)
        assert np.all(steps == 1), "consecutive keys must be face neighbours"


def test_key_prefix_is_parent_key():
    # the top 3·b bits of a key are the key of the parent cell on the coarser grid
    rng = np.random.default_rng(1)
    for x, y, z in rng.integers(0, 1 << 18, size=(50, 3)):
        k18 = peano.peano_hilbert_key(int(x), int(y), int(z), 18)
        k5 = peano.peano_hilbert_key(int(x) >> 13, int(y) >> 13, int(z) >> 13, 5)
        assert k18 >> 39 == k5


def test_peano_keys_truncate_like_c():
    corner = np.zeros(3)
    fac = float(1 << 18) / 1.0
    pos = np.array([[0.5, 0.25, 0.75], [np.nextafter(np.float32(0.5), np.float32(0)), 0.25, 0.75]],
                   np.float32)
    keys = peano.peano_keys(pos, corner, fac)
    cx = [int((float(p) - 0.0) * fac) for p in pos[:, 0]]
    assert cx[0] == 1 << 17 and cx[1] == (1 << 17) - 1
    assert keys[0] == peano.peano_hilbert_key(cx[0], 1 << 16, 3 << 16, 18)
    assert keys[1] == peano.peano_hilbert_key(cx[1], 1 << 16, 3 << 16, 18)
    assert keys[0] != keys[1]


def test_order_sorts_gas_and_rest_separately_and_stably():
    keys = np.array([5, 1, 5, 9, 3, 3, 0, 3], np.int64)
    order = peano.peano_order_permutation(keys, 3)
    assert list(order[:3]) == [1, 0, 2]  # gas block, equal keys keep their order
    assert list(order[3:]) == [6, 4, 5, 7, 3]  # rest, stable among the three 3s


def test_state_automaton_equals_peano_c_loop():
    # the one-lookup-per-level automaton against peano.c's level-by-level rotation updates
    rng = np.random.default_rng(7)
    cells = list(rng.integers(0, 1 << 18, size=(2000, 3)))
    cells += [(0, 0, 0), ((1 << 18) - 1,) * 3, (1 << 17, 0, (1 << 18) - 1)]
    for x, y, z in cells:
        assert peano.peano_hilbert_key(int(x), int(y), int(z), 18) == \
            peano.peano_hilbert_key_reference(int(x), int(y), int(z), 18)
    for bits in (1, 2, 3):
        n = 1 << bits
        for x in range(n):
            for y in range(n):
                for z in range(n):
                    assert peano.peano_hilbert_key(x, y, z, bits) == \
                        peano.peano_hilbert_key_reference(x, y, z, bits)


def test_two_level_lookup_equals_peano_c_loop_for_odd_and_even_bits():
    # the key kernel takes two levels per lookup (and one for an odd last level)
    rng = np.random.default_rng(11)
    for bits in (1, 2, 5, 18):
        cells = rng.integers(0, 1 << bits, size=(300, 3))
        for x, y, z in cells:
            assert peano.peano_hilbert_key(int(x), int(y), int(z), bits) == \
                peano.peano_hilbert_key_reference(int(x), int(y), int(z), bits)


def test_parallel_peano_keys_equal_the_scalar_key_of_each_cell():
    rng = np.random.default_rng(3)
    pos = rng.random((5000, 3)).astype(np.float32)
    corner = np.array([-0.01, -0.02, 0.0])
    fac = float(1 << 18) / 1.05
    keys = peano.peano_keys(pos, corner, fac)
    cells = ((pos.astype(np.float64) - corner) * fac).astype(np.int64)
    expected = [peano.peano_hilbert_key_reference(int(x), int(y), int(z), 18) for x, y, z in cells]
    assert keys.tolist() == expected
