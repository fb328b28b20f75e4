"""Peano-Hilbert keys and the Peano-Hilbert order of the particles: GADGET-2's `peano.c`
(spec: algorithms.md §11).

* :func:`peano_hilbert_key` – the 3·bits-bit key of an integer cell triplet, with the
  rotation/sense tables of `peano.c` folded into an automaton read two levels per lookup (a
  numba kernel, scalar; tested against peano.c's level-by-level loop);
* :func:`peano_keys` – the keys of all particles on the domain cube (18 bits per dimension),
  cell index `(int)((x - corner) * DomainFac)` with C truncation (threaded over particles);
* :func:`leaf_of_key` / :func:`leaf_of_key_shift` – the top-level leaf that holds a key
  (the `while(TopNodes[no].Daughter >= 0)` descents of `domain.c` and `forcetree.c`; the
  shift form divides by powers of two as shifts); :func:`leaves_of_positions` – the leaf of
  every particle (threaded), for the tree construction;
* :func:`peano_hilbert_order` – the driver of `peano_hilbert_order()`: the gas block
  `[0, N_gas)` and the rest `[N_gas, N)` are sorted separately by key with a *stable* sort
  (glibc's qsort is a merge sort, so particles sharing a cell keep their order), and the
  particle arrays (and the SPH arrays) are permuted in place.
"""

import numba
import numpy as np

from .allvars import BITS_PER_DIMENSION, PEANOCELLS  # noqa: F401 (re-exported)

# quadrants[rotation][bit x][bit y][bit z] (peano.c, spec §11)
QUADRANTS = np.array([
    [[[0, 7], [1, 6]], [[3, 4], [2, 5]]],
    [[[7, 4], [6, 5]], [[0, 3], [1, 2]]],
    [[[4, 3], [5, 2]], [[7, 0], [6, 1]]],
    [[[3, 0], [2, 1]], [[4, 7], [5, 6]]],
    [[[1, 0], [6, 7]], [[2, 3], [5, 4]]],
    [[[0, 3], [7, 4]], [[1, 2], [6, 5]]],
    [[[3, 2], [4, 5]], [[0, 1], [7, 6]]],
    [[[2, 1], [5, 6]], [[3, 0], [4, 7]]],
    [[[6, 1], [7, 0]], [[5, 2], [4, 3]]],
    [[[1, 2], [0, 3]], [[6, 5], [7, 4]]],
    [[[2, 5], [3, 4]], [[1, 6], [0, 7]]],
    [[[5, 6], [4, 7]], [[2, 1], [3, 0]]],
    [[[7, 6], [0, 1]], [[4, 5], [3, 2]]],
    [[[6, 5], [1, 2]], [[7, 4], [0, 3]]],
    [[[5, 4], [2, 3]], [[6, 7], [1, 0]]],
    [[[4, 7], [3, 0]], [[5, 6], [2, 1]]],
    [[[6, 7], [5, 4]], [[1, 0], [2, 3]]],
    [[[7, 0], [4, 3]], [[6, 1], [5, 2]]],
    [[[0, 1], [3, 2]], [[7, 6], [4, 5]]],
    [[[1, 6], [2, 5]], [[0, 7], [3, 4]]],
    [[[2, 3], [1, 0]], [[5, 4], [6, 7]]],
    [[[3, 4], [0, 7]], [[2, 5], [1, 6]]],
    [[[4, 5], [7, 6]], [[3, 2], [0, 1]]],
    [[[5, 2], [6, 1]], [[4, 3], [7, 0]]],
], dtype=np.int64)
ROTXMAP = np.array([4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 0, 1, 2, 3, 17, 18, 19, 16, 23, 20, 21, 22],
                   dtype=np.int64)
ROTYMAP = np.array([1, 2, 3, 0, 16, 17, 18, 19, 11, 8, 9, 10, 22, 23, 20, 21, 14, 15, 12, 13, 4, 5, 6, 7],
                   dtype=np.int64)
ROTX = np.array([3, 0, 0, 2, 2, 0, 0, 1], dtype=np.int64)
ROTY = np.array([0, 1, 1, 2, 2, 3, 3, 0], dtype=np.int64)
SENSE = np.array([-1, -1, -1, 1, 1, -1, -1, -1], dtype=np.int64)

# flattened copies for the kernels (index rotation*8 + 4*bx + 2*by + bz)
_QUAD_FLAT = QUADRANTS.reshape(24 * 8).copy()


def _state_tables():
    """The curve as a finite automaton: state = 2·rotation + (sense == -1); for the input
    bits b = 4·bx + 2·by + bz of one level, `digit[8·state + b]` is the key digit and
    `next[8·state + b]` the state of the next level (the rotation/sense updates of peano.c
    applied once, ahead of time)."""
    digit = np.zeros(48 * 8, np.int64)
    nxt = np.zeros(48 * 8, np.int64)
    for rotation in range(24):
        for sense in (1, -1):
            state = 2 * rotation + (0 if sense == 1 else 1)
            for b in range(8):
                quad = int(QUADRANTS.reshape(24, 8)[rotation, b])
                digit[8 * state + b] = quad if sense == 1 else 7 - quad
                new_sense = sense * int(SENSE[quad])
                r = rotation
                for _ in range(int(ROTX[quad])):
                    r = int(ROTXMAP[r])
                for _ in range(int(ROTY[quad])):
                    r = int(ROTYMAP[r])
                nxt[8 * state + b] = 2 * r + (0 if new_sense == 1 else 1)
    return digit, nxt


_DIGIT, _NEXT = _state_tables()


def _pair_table(digit, nxt):
    """The automaton two levels at a time: for the 2-bit groups (px, py, pz) of x, y, z at
    levels (l, l-1), entry `64·state + 16·px + 4·py + pz` holds the two key digits (6 bits)
    and, above them, the state after both levels (half the dependent lookups per key)."""
    table = np.zeros(48 * 64, np.int32)
    for state in range(48):
        for px in range(4):
            for py in range(4):
                for pz in range(4):
                    b1 = 4 * (px >> 1) + 2 * (py >> 1) + (pz >> 1)
                    b0 = 4 * (px & 1) + 2 * (py & 1) + (pz & 1)
                    i1 = 8 * state + b1
                    i0 = 8 * int(nxt[i1]) + b0
                    digits = (int(digit[i1]) << 3) | int(digit[i0])
                    table[64 * state + 16 * px + 4 * py + pz] = digits | (int(nxt[i0]) << 6)
    return table


_PAIRS = _pair_table(_DIGIT, _NEXT)


@numba.njit(cache=True, nogil=True)
def peano_hilbert_key(x, y, z, bits):
    """Key of the cell (x, y, z) (ints in [0, 2^bits)) on the Peano-Hilbert curve."""
    key = np.int64(0)
    state = 0
    level = bits - 1
    while level >= 1:  # two levels per lookup
        shift = level - 1
        e = _PAIRS[64 * state + (((x >> shift) & 3) << 4) + (((y >> shift) & 3) << 2) + ((z >> shift) & 3)]
        key = (key << 6) | (e & 63)
        state = e >> 6
        level -= 2
    if level == 0:
        i = 8 * state + ((x & 1) << 2) + ((y & 1) << 1) + (z & 1)
        key = (key << 3) | _DIGIT[i]
    return key


def peano_hilbert_key_reference(x, y, z, bits):
    """peano.c's loop (rotation tables applied level by level), in plain Python: the
    reference the automaton tables are tested against."""
    mask = 1 << (bits - 1)
    key = 0
    rotation = 0
    sense = 1
    for _ in range(bits):
        bx = 1 if (x & mask) else 0
        by = 1 if (y & mask) else 0
        bz = 1 if (z & mask) else 0
        quad = int(_QUAD_FLAT[rotation * 8 + 4 * bx + 2 * by + bz])
        key = (key << 3) + (quad if sense == 1 else 7 - quad)
        sense *= int(SENSE[quad])
        for _r in range(int(ROTX[quad])):
            rotation = int(ROTXMAP[rotation])
        for _r in range(int(ROTY[quad])):
            rotation = int(ROTYMAP[rotation])
        mask >>= 1
    return key


@numba.njit(cache=True, nogil=True)
def cell_index(pos_k, corner_k, fac):
    """C's `(int)((pos - corner) * fac)`: FLOAT pos promoted to double, truncation toward 0."""
    return np.int64((np.float64(pos_k) - corner_k) * fac)


@numba.njit(cache=True, nogil=True, parallel=True)
def peano_keys(pos, corner, fac):
    """54-bit keys (int64) of the positions `pos` (n,3) on the cube with lower corner `corner`
    and `fac = 2^18 / DomainLen`."""
    n = pos.shape[0]
    keys = np.empty(n, np.int64)
    for i in numba.prange(n):
        keys[i] = peano_hilbert_key(cell_index(pos[i, 0], corner[0], fac),
                                    cell_index(pos[i, 1], corner[1], fac),
                                    cell_index(pos[i, 2], corner[2], fac), BITS_PER_DIMENSION)
    return keys


# --- key -> top-level leaf (the lookups of domain.c and forcetree.c) -----------------------

@numba.njit(cache=True, nogil=True)
def leaf_of_key(key, daughter, size, startkey, leaf):
    """The top-level leaf (in PH numbering) that holds `key`."""
    no = 0
    while daughter[no] >= 0:
        b = (key - startkey[no]) // (size[no] // 8)
        if b < 0:
            b = 0
        elif b > 7:
            b = 7
        no = daughter[no] + b
    return leaf[no]


@numba.njit(cache=True, nogil=True)
def log2_exact(n):
    """log2(n) if n is a power of two, else -1."""
    if n <= 0 or (n & (n - 1)) != 0:
        return -1
    s = 0
    while (np.int64(1) << s) < n:
        s += 1
    return s


@numba.njit(cache=True)
def daughter_shifts(size):
    """Per top-level node, log2 of its daughters' size (-1 if that is not a power of two), so
    that `(key - startkey) // (size // 8)` can be taken as a shift: Python's floor division by
    2^s and the arithmetic shift by s agree for every integer."""
    shift = np.empty(size.shape[0], np.int64)
    for no in range(size.shape[0]):
        shift[no] = log2_exact(size[no] // 8)
    return shift


@numba.njit(cache=True, nogil=True)
def leaf_of_key_shift(key, daughter, shift, size, startkey, leaf):
    """:func:`leaf_of_key` with the divisions done as shifts (`shift` = daughter_shifts(size))."""
    no = 0
    while daughter[no] >= 0:
        s = shift[no]
        if s >= 0:
            b = (key - startkey[no]) >> s
        else:
            b = (key - startkey[no]) // (size[no] // 8)
        if b < 0:
            b = 0
        elif b > 7:
            b = 7
        no = daughter[no] + b
    return leaf[no]


@numba.njit(cache=True, nogil=True, parallel=True)
def leaves_of_positions(pos, corner, fac, daughter, size, startkey, leaf):
    """(leaf of each position (int32), number of i with leaf[i] < leaf[i-1]): the key and
    leaf lookup of `force_treebuild_single`'s insertion loop for all particles at once
    (threaded); no descents means each top-level leaf's particles are contiguous."""
    n = pos.shape[0]
    out = np.empty(n, np.int32)
    shift = daughter_shifts(size)
    for i in numba.prange(n):
        key = peano_hilbert_key(cell_index(pos[i, 0], corner[0], fac),
                                cell_index(pos[i, 1], corner[1], fac),
                                cell_index(pos[i, 2], corner[2], fac), BITS_PER_DIMENSION)
        out[i] = leaf_of_key_shift(key, daughter, shift, size, startkey, leaf)
    descents = 0
    for i in numba.prange(1, n):
        if out[i] < out[i - 1]:
            descents += 1
    return out, descents


def peano_order_permutation(keys, n_gas):
    """The permutation of `peano_hilbert_order()`: gas block and non-gas block each sorted
    stably by key (glibc qsort = merge sort)."""
    keys = np.asarray(keys)
    gas = np.argsort(keys[:n_gas], kind="stable")
    rest = n_gas + np.argsort(keys[n_gas:], kind="stable")
    return np.concatenate((gas, rest)).astype(np.int64)


def peano_hilbert_order(run, keys):
    """GADGET's `peano_hilbert_order()` for the Run: permute `run.P` (and `run.SphP`) into
    ascending key order per block."""
    root = run.comm.rank == 0
    if root:
        print("begin Peano-Hilbert order...", flush=True)
    order = peano_order_permutation(keys, run.n_gas)
    run.P.reorder(order)
    if run.SphP is not None and run.n_gas > 0:
        run.SphP.reorder(order[:run.n_gas])
    if root:
        print("Peano-Hilbert done.", flush=True)
