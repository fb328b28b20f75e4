"""GSL's `gsl_rng_ranlxd1` and GADGET-2's random-number table (`system.c`
`set_random_numbers` / `get_random_number`, `begrun.c`; spec: algorithms.md §12.1/§12.2).

GADGET-2 seeds a `gsl_rng_ranlxd1` generator with 42 in `begrun`, fills `RndTable[3000]` with
`gsl_rng_uniform` draws (`set_random_numbers`) and refills it with 3000 further draws in every
`every_timestep_stuff`.  The table decides the FORCETEST selection, the tree's tiny-node
re-routing, FLEXSTEPS and PSEUDOSYMMETRIC.

Most runs never read it: without those options the tree reads it only for particles closer
than 10^-3 of a softening.  So the refills are counted here and drawn when the table is read
(:func:`random_table`): the generator then skips the draws of the refills nobody read and
draws the last one, which gives the table GADGET-2 has at that step.  GADGET-2 spends 50 500
recurrence steps a timestep on the refill (about 0.3 ms); pygadget2 jumps over the skipped
cycles at once (the recurrence's linear congruential form, see `_jump_cycles`).

The generator is Lüscher's RANLUX in double precision (`ranlxd`), luxury level 1, as GSL
implements it: a subtract-with-borrow sequence on 48-bit fractions

    x_n = (x_{n-5} - x_{n-12} - c_{n-1}) mod 1,   c_n = 2^-48 if a borrow occurred else 0,

of which, per cycle, 202 new values are generated and only the last 12 are handed out (in the
order they were generated).  The 12 starting values come from a 31-bit shift register filled
with the seed bits (48 bits per value, each bit the complement of the register's current bit,
the register updated as `b[i] ^= b[i+18]`).  Every value is an integer multiple of 2^-48, so the
recurrence is done here exactly on int64 integers and scaled at output: bit-identical to GSL.
"""

import sys
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numba
import numpy as np

from .allvars import RNDTABLE

_TWO48 = 1 << 48
_ONE_BIT = 1.0 / 281474976710656.0  # 2^-48
_LAG_SHORT = 7  # ring offset of x_{n-5} from x_{n-12} in a ring of 12
_RING = 12
_STEPS_PER_CYCLE = 202  # luxury level 1 of ranlxd (ranlxd2 would be 397)
_SEED_TAP = 18
_SEED_BITS = 31


def _seed_ring(seed: int) -> np.ndarray:
    """The 12 starting 48-bit integers of GSL's ranlxd seeding for `seed` (0 means 1)."""
    if seed == 0:
        seed = 1
    word = int(seed) & 0xFFFFFFFF
    bits = [(word >> k) & 1 for k in range(_SEED_BITS)]
    ring = np.zeros(_RING, np.int64)
    ib, jb = 0, _SEED_TAP
    for k in range(_RING):
        value = 0
        for _ in range(48):
            value = 2 * value + (1 - bits[ib])
            bits[ib] ^= bits[jb]
            ib = (ib + 1) % _SEED_BITS
            jb = (jb + 1) % _SEED_BITS
        ring[k] = value
    return ring


@numba.njit(cache=True)
def _advance_cycle(ring, state):
    """Run one luxury cycle (202 recurrence steps) on `ring` in place.

    `state[0]` is the ring index of the oldest value x_{n-12}, `state[1]` the borrow (0/1).
    Afterwards the 12 outputs of the cycle are ring[state[0]], ring[state[0]+1], ... (mod 12).
    """
    head = state[0]
    borrow = state[1]
    two48 = np.int64(1) << np.int64(48)
    for _ in range(202):
        value = ring[(head + 7) % 12] - ring[head] - borrow
        if value < 0:
            value += two48
            borrow = 1
        else:
            borrow = 0
        ring[head] = value
        head = (head + 1) % 12
    state[0] = head
    state[1] = borrow


@numba.njit(cache=True)
def _draw(ring, state, out):
    """Fill `out` with consecutive uniform draws.

    `state[2]` counts the outputs already taken from the current cycle (12 = exhausted).
    """
    scale = 1.0 / 281474976710656.0
    for k in range(out.shape[0]):
        if state[2] == 12:
            _advance_cycle(ring, state)
            state[2] = 0
        out[k] = ring[(state[0] + state[2]) % 12] * scale
        state[2] += 1


# --- jump ahead ------------------------------------------------------------------------------
# The subtract-with-borrow recurrence above is a linear congruential generator in disguise
# (Marsaglia & Zaman 1991; Tezuka, L'Ecuyer & Couture 1993): with b = 2^48 and
# m = b^12 - b^5 + 1, the state (x_{n-11} .. x_n, c_n) is the integer Z_n in [1, m) whose
# fraction Z_n / m has x_n, x_{n-1}, ..., x_{n-11} as its first twelve base-b digits, and one
# recurrence step is Z_{n+1} = b^-1 Z_n mod m.  The borrow is then implied by the digits.  So
# k steps are one modular power: skipping the 888 refills of a 889-step run (45 million steps,
# a quarter of a second in the loop) takes microseconds, and gives the loop's state exactly.
_B = 1 << 48
_MODULUS = _B ** 12 - _B ** 5 + 1
_B_INVERSE = pow(_B, -1, _MODULUS)
_B12 = _B ** 12


def _orbit_point(ring, head: int) -> int:
    """Z_n of the ring's twelve digits (newest first, as the fraction's digits)."""
    digits = 0
    for k in range(_RING):
        digits = digits * _B + int(ring[(head + _RING - 1 - k) % _RING])
    return digits * _MODULUS // _B12 + 1


def _digits_of(point: int) -> list:
    """The twelve base-b digits x_n, x_{n-1}, ..., x_{n-11} of point / m."""
    digits = point * _B12 // _MODULUS
    out = []
    for _ in range(_RING):
        digits, low = divmod(digits, _B)
        out.append(low)
    return out[::-1]


def _borrow_of(point: int, digits: list) -> int:
    """c_n of the state `point` (digits as :func:`_digits_of`), or -1 if no borrow fits: the
    next digit x_{n+1} = x_{n-4} - x_{n-11} - c_n mod b is the first digit of b^-1 point / m."""
    following = (point * _B_INVERSE % _MODULUS) * _B // _MODULUS
    difference = digits[4] - digits[11]
    for borrow in (0, 1):
        if (difference - borrow) % _B == following:
            return borrow
    return -1


def _point_of_state(ring, state):
    """The orbit point Z_n of (ring, borrow), or None if the state is not on the orbit."""
    head = int(state[0])
    point = _orbit_point(ring, head)
    digits = _digits_of(point)
    if digits != [int(ring[(head + _RING - 1 - k) % _RING]) for k in range(_RING)] \
            or _borrow_of(point, digits) != int(state[1]):
        return None
    return point


def _on_orbit(ring, state) -> bool:
    """True if (ring, borrow) is the state of an orbit point (see above)."""
    return _point_of_state(ring, state) is not None


def _jump_cycles(ring, state, cycles: int) -> bool:
    """Run `cycles` luxury cycles on (ring, state) at once, as :func:`_advance_cycle` would
    one after the other; False (nothing changed) if the state is not on the orbit."""
    point = _point_of_state(ring, state)
    if point is None:
        return False
    steps = _STEPS_PER_CYCLE * cycles
    head = int(state[0])
    point = point * pow(_B_INVERSE, steps, _MODULUS) % _MODULUS
    digits = _digits_of(point)
    head = (head + steps) % _RING
    for k in range(_RING):
        ring[(head + _RING - 1 - k) % _RING] = digits[k]
    state[0] = head
    state[1] = _borrow_of(point, digits)
    return True


@numba.njit(cache=True)
def _skip(ring, state, n):
    """Take `n` draws without storing them (as `_draw`)."""
    for _ in range(n):
        if state[2] == 12:
            _advance_cycle(ring, state)
            state[2] = 0
        state[2] += 1


class Ranlxd1:
    """GSL's `gsl_rng_ranlxd1` seeded with `seed` (`gsl_rng_set`), bit-exact.

    `uniform()` is `gsl_rng_uniform` (a double in [0, 1) with 48 random bits);
    `uniform_array(n)` returns the next n draws as a float64 array.
    """

    def __init__(self, seed: int = 1):
        self.ring = _seed_ring(seed)
        # head (oldest ring slot), borrow, outputs taken from the current cycle
        self.state = np.array([0, 0, _RING], np.int64)

    def uniform(self) -> float:
        return float(self.uniform_array(1)[0])

    def uniform_array(self, n: int) -> np.ndarray:
        out = np.empty(int(n), np.float64)
        _draw(self.ring, self.state, out)
        return out

    def skip(self, n: int) -> None:
        """Advance past the next n draws, as drawing them would: whole cycles by the jump of
        :func:`_jump_cycles`, the rest by the recurrence.  GSL's seeding leaves a state off
        the generator's orbit (seed 42's is); one cycle of the recurrence puts it on."""
        n = int(n)
        from_current = min(n, _RING - int(self.state[2]))
        self.state[2] += from_current
        n -= from_current
        if n > _RING and not _on_orbit(self.ring, self.state):
            _skip(self.ring, self.state, _RING)
            n -= _RING
        whole = (n - 1) // _RING if n > _RING else 0
        if whole and _jump_cycles(self.ring, self.state, whole):
            n -= whole * _RING
        _skip(self.ring, self.state, n)

    # --- GSL's in-memory state (what GADGET-2's restart files store) ---------------------
    # GSL keeps xdbl[12] (our ring / 2^48), carry (borrow * 2^-48), ir (slot of the last
    # output), jr = ir_old + 7 and ir_old (the slot where the current cycle's outputs start;
    # a new cycle runs when ir comes back to it).  Our (head, taken) map to ir_old = head and
    # ir = head + taken - 1; freshly seeded is head 0, taken 12, i.e. GSL's ir 11, ir_old 0.
    def gsl_state_bytes(self) -> bytes:
        """The 120-byte `ranlxd_state_t` of GSL (double xdbl[12], double carry, unsigned ir,
        jr, ir_old, pr; little-endian), as GADGET-2's restart files hold it."""
        head, borrow, taken = (int(v) for v in self.state)
        ir = (head + taken - 1) % _RING
        jr = (head + _LAG_SHORT) % _RING
        doubles = np.append(self.ring.astype(np.float64) * _ONE_BIT, borrow * _ONE_BIT)
        return doubles.astype("<f8").tobytes() + np.array([ir, jr, head, _STEPS_PER_CYCLE], "<u4").tobytes()

    @classmethod
    def from_gsl_state_bytes(cls, data: bytes) -> "Ranlxd1":
        """Rebuild the generator from GSL's 120-byte `ranlxd_state_t` (see gsl_state_bytes)."""
        if len(data) != 120:
            raise ValueError("ranlxd1 generator state must be 120 bytes, got %d" % len(data))
        doubles = np.frombuffer(data[:104], "<f8")
        ir, _jr, ir_old, pr = (int(v) for v in np.frombuffer(data[104:], "<u4"))
        if pr != _STEPS_PER_CYCLE or ir >= _RING or ir_old >= _RING:
            raise ValueError("generator state is not a ranlxd1 state (pr=%d, ir=%d)" % (pr, ir))
        gen = cls.__new__(cls)
        gen.ring = np.rint(doubles[:12] * _TWO48).astype(np.int64)
        borrow = int(doubles[12] != 0.0)
        gen.state = np.array([ir_old, borrow, (ir - ir_old) % _RING + 1], np.int64)
        return gen


@dataclass
class RandomTable:
    """GADGET's RndTable, drawn when it is read: `pending` counts the refills
    (`set_random_numbers`) since `values` were drawn."""

    pending: int = 0
    values: Optional[np.ndarray] = None

    @classmethod
    def of(cls, values) -> "RandomTable":
        """A table holding `values` (RNDTABLE doubles), nothing pending."""
        return cls(0, np.asarray(values, np.float64))

    @property
    def drawn(self) -> bool:
        return self.pending == 0 and self.values is not None


def set_random_numbers(run) -> None:
    """GADGET's `set_random_numbers()`: refill the table with RNDTABLE new draws (counted here,
    drawn by :func:`random_table` when the table is read).

    The generator is `run.rng` (created seeded with 42, as `begrun` does, if absent)."""
    if run.rng is None:
        run.rng = Ranlxd1(42)
    if run.rnd_table is None:
        run.rnd_table = RandomTable()
    run.rnd_table.pending += 1


def random_table(run) -> np.ndarray:
    """The RndTable of the current step (float64, RNDTABLE values): the generator skips the
    refills not read and draws the last one."""
    table = run.rnd_table
    if table is None:
        raise RuntimeError("the random-number table is read before set_random_numbers")
    if table.pending:
        run.rng.skip((table.pending - 1) * RNDTABLE)
        table.values = run.rng.uniform_array(RNDTABLE)
        table.pending = 0
    return table.values


def table_if_drawn(run) -> np.ndarray:
    """The table if it is drawn, else an empty array (a kernel that needs it then says so)."""
    table = run.rnd_table
    if table is not None and table.drawn:
        return table.values
    return np.zeros(0)


@numba.njit(cache=True, nogil=True)
def rnd_index(pid):
    """The RndTable index of `get_random_number(pid)`: the value converted to a C `int` (the
    low 32 bits, as gcc converts an unsigned or a 64-bit ID) modulo RNDTABLE.

    GADGET-2 takes C's remainder, which is negative for IDs in [2^31, 2^32) and reads before
    the table (undefined behaviour); pygadget2 wraps those into the table instead (Python's
    `%`, the same index wherever GADGET-2's is defined)."""
    low = np.int64(pid) & 0xFFFFFFFF
    if low >= 0x80000000:
        low -= 0x100000000
    return low % RNDTABLE


class IdWords(NamedTuple):
    """The particle IDs as 32-bit words, for the kernels that read only an ID's low 32 bits
    (:func:`rnd_index`, the tree's `ID & 0xffff`): the same argument type with or without
    LONGIDS, so that LONGIDS makes none of them compile again."""

    words: np.ndarray  # uint32, a view of the ID array (no copy)
    stride: int  # words per ID: 1, or 2 with LONGIDS
    low: int  # index of an ID's low word among its words (0 on little-endian machines)


def id_words(ids: np.ndarray) -> IdWords:
    """The IdWords of the native-order ID array `ids` (uint32 or uint64)."""
    ids = np.ascontiguousarray(ids)
    stride = ids.dtype.itemsize // 4
    low = 0 if sys.byteorder == "little" else stride - 1
    return IdWords(ids.view(np.uint32), stride, low)


@numba.njit(cache=True, nogil=True, inline="always")
def low_id(ids, i):
    """The low 32 bits of ID `i` of the IdWords `ids` (int64)."""
    return np.int64(ids.words[i * ids.stride + ids.low])


@numba.njit(cache=True)
def rnd_indices(ids):
    """:func:`rnd_index` of each element of `ids`."""
    out = np.empty(ids.shape[0], np.int64)
    for k in range(ids.shape[0]):
        out[k] = rnd_index(ids[k])
    return out


def get_random_number(run, id_) -> float:
    """GADGET's `get_random_number(id)` = `RndTable[id % 3000]` (id as a C int)."""
    return float(random_table(run)[rnd_index(int(id_) & 0xFFFFFFFF)])


def random_numbers_for(run, ids) -> np.ndarray:
    """Vectorised `get_random_number` for an array of particle IDs."""
    return random_table(run)[rnd_indices(np.asarray(ids))]
