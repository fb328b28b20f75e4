"""The Ewald correction of periodic boxes without PMGRID: GADGET-2's `ewald_init`,
`ewald_force`, `ewald_psi`, `ewald_corr` and `ewald_pot_corr` of `forcetree.c` (spec:
algorithms.md §4, formats.md §8 for the table file, logs.md §7.1 for the messages).

The correction force and potential of the periodic images of a unit point mass at the origin
are tabulated on one octant of the unit box, (EN+1)³ points `x = (i, j, k)·0.5/EN` (EN = 64),
by Ewald summation (α = 2, real-space and k-space sums over [−4, 4]³), in double with GADGET's
operation order, and stored as FLOAT.  The table is cached in the current directory as
`ewald_spc_table_64.dat` (`ewald_spc_table_64_dbl.dat` with DOUBLEPRECISION) in GADGET-2's
layout: fcorrx, fcorry, fcorrz, potcorr, each (EN+1)³ FLOAT in C order, native byte order, no
header — a table GADGET-2 wrote is read, and GADGET-2 reads ours (tests/test_ewald.py checks
that the table computed here is GADGET-2's file byte for byte).  After reading or computing,
as GADGET-2 does: `potcorr /= BoxSize`, `fcorr /= BoxSize²` (FLOAT), `fac_intp = 2·EN/BoxSize`.

pygadget2 additions: a table file of the wrong size, with non-finite values, or whose entries
are not the Ewald correction (a foreign or damaged file; checked at a few points recomputed
here) stops the run with a message naming the file; the file is left alone.  GADGET-2 would
abort with `endrun(778)` (short file) or silently use the wrong numbers.  A new table is written
under a temporary name and renamed, so a killed run never leaves a torn table.

Kernels: :func:`compute_table_range` (parallel over points, :func:`ewald_point` at each),
:func:`ewald_corr` and
:func:`ewald_pot_corr` (numba-callable lookups used by the tree walks and FORCETEST).
"""

import math
import os
import sys
import time
from typing import NamedTuple

import numba
import numpy as np

from .atomicwrite import AtomicFile, WriteError
from .endrun import EndRun
from .logs import print_root

EN = 64
NPOINTS = (EN + 1) ** 3
ALPHA = 2.0
POTCORR_ORIGIN = 2.8372975


class EwaldTables(NamedTuple):
    """The scaled correction tables of one run, as the walk kernels read them."""

    table: np.ndarray  # (4, EN+1, EN+1, EN+1) FLOAT: fcorrx, fcorry, fcorrz, potcorr
    fac_intp: float  # 2·EN/BoxSize


NO_TABLES = EwaldTables(np.zeros((4, 2, 2, 2), np.float32), 0.0)


# --------------------------------------------------------------------------------------------
# Ewald sums (ewald_force / ewald_psi)
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def kspace_factors():
    """Per reciprocal vector h (h0, h1, h2 in [-4, 4], C loop order): the x-independent factors
    of the k-space terms, `2/h²·exp(−π²h²/α²)` (force) and `1/(π·h²)·exp(−π²h²/α²)` (potential),
    formed as GADGET-2's expressions form them (0 for h = 0, which its loops skip)."""
    alpha = ALPHA
    force = np.zeros(729)
    potential = np.zeros(729)
    q = 0
    for h0 in range(-4, 5):
        for h1 in range(-4, 5):
            for h2 in range(-4, 5):
                hh = h0 * h0 + h1 * h1 + h2 * h2
                if hh > 0:
                    e = math.exp(-math.pi * math.pi * hh / (alpha * alpha))
                    force[q] = 2.0 / np.float64(hh) * e
                    potential[q] = 1 / (math.pi * hh) * e
                q += 1
    return force, potential


@numba.njit(cache=True)
def ewald_point(x0, x1, x2, kforce, kpot, out):
    """GADGET's `ewald_force(i, j, k, x, force)` and `ewald_psi(x)` at one point x ≠ 0, in one
    pass over the images and the reciprocal vectors (each sum in GADGET's order, the shared
    erfc(α·r) computed once): out[0..2] the correction force, out[3] the potential."""
    alpha = ALPHA
    r2 = x0 * x0 + x1 * x1 + x2 * x2
    f0 = 0.0 + x0 / (r2 * math.sqrt(r2))
    f1 = 0.0 + x1 / (r2 * math.sqrt(r2))
    f2 = 0.0 + x2 / (r2 * math.sqrt(r2))
    sqrt_pi = math.sqrt(math.pi)
    sum1 = 0.0
    for n0 in range(-4, 5):
        for n1 in range(-4, 5):
            for n2 in range(-4, 5):
                d0 = x0 - n0
                d1 = x1 - n1
                d2 = x2 - n2
                r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                e = math.erfc(alpha * r)
                val = e + 2 * alpha * r / sqrt_pi * math.exp(-alpha * alpha * r * r)
                f0 -= d0 / (r * r * r) * val
                f1 -= d1 / (r * r * r) * val
                f2 -= d2 / (r * r * r) * val
                sum1 += e / r
    sum2 = 0.0
    q = 0
    for h0 in range(-4, 5):
        for h1 in range(-4, 5):
            for h2 in range(-4, 5):
                if h0 != 0 or h1 != 0 or h2 != 0:
                    phase = 2 * math.pi * (x0 * h0 + x1 * h1 + x2 * h2)
                    val = kforce[q] * math.sin(phase)
                    f0 -= h0 * val
                    f1 -= h1 * val
                    f2 -= h2 * val
                    sum2 += kpot[q] * math.cos(phase)
                q += 1
    out[0] = f0
    out[1] = f1
    out[2] = f2
    out[3] = math.pi / (alpha * alpha) - sum1 - sum2 + 1 / math.sqrt(r2)


@numba.njit(cache=True, inline="always")
def _grid_point(n):
    i = n // ((EN + 1) * (EN + 1))
    j = (n // (EN + 1)) % (EN + 1)
    k = n % (EN + 1)
    return i, j, k


@numba.njit(cache=True, parallel=True)
def compute_table_range(beg, length, out):
    """Entries `beg .. beg+length-1` (flat C index over (i, j, k)) of the four unscaled tables,
    in double, stored into `out` (4, length) FLOAT as `fcorr[i][j][k] = force[...]` does."""
    kforce, kpot = kspace_factors()
    for q in numba.prange(length):
        n = beg + q
        i, j, k = _grid_point(n)
        if i + j + k == 0:  # the origin: no force, GADGET-2's constant for the potential
            out[0, q] = 0.0
            out[1, q] = 0.0
            out[2, q] = 0.0
            out[3, q] = POTCORR_ORIGIN
            continue
        point = np.empty(4)
        ewald_point(0.5 * np.float64(i) / EN, 0.5 * np.float64(j) / EN, 0.5 * np.float64(k) / EN, kforce, kpot,
                    point)
        for c in range(4):
            out[c, q] = point[c]


# --------------------------------------------------------------------------------------------
# lookups (ewald_corr / ewald_pot_corr and the interpolation weights they share)
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True, inline="always")
def _cell(d, fac_intp):
    u = d * fac_intp
    i = np.int64(u)
    if i >= EN:
        i = EN - 1
    return i, u - i


@numba.njit(cache=True, nogil=True, inline="always")
def _interpolate(t, c, i, j, k, u, v, w):
    """Σ table[c][i..i+1][j..j+1][k..k+1]·weight, the eight terms in GADGET's order."""
    f1 = (1 - u) * (1 - v) * (1 - w)
    f2 = (1 - u) * (1 - v) * (w)
    f3 = (1 - u) * (v) * (1 - w)
    f4 = (1 - u) * (v) * (w)
    f5 = (u) * (1 - v) * (1 - w)
    f6 = (u) * (1 - v) * (w)
    f7 = (u) * (v) * (1 - w)
    f8 = (u) * (v) * (w)
    return (t[c, i, j, k] * f1 + t[c, i, j, k + 1] * f2 + t[c, i, j + 1, k] * f3 + t[c, i, j + 1, k + 1] * f4
            + t[c, i + 1, j, k] * f5 + t[c, i + 1, j, k + 1] * f6 + t[c, i + 1, j + 1, k] * f7
            + t[c, i + 1, j + 1, k + 1] * f8)


@numba.njit(cache=True, nogil=True, inline="always")
def ewald_corr(dx, dy, dz, table, fac_intp):
    """GADGET's `ewald_corr(dx, dy, dz, fper)`: the correction force (three doubles) for the
    nearest-image separation d = x_source − x_target (sign +1 for a negative component)."""
    signx = -1.0
    if dx < 0:
        dx = -dx
        signx = 1.0
    signy = -1.0
    if dy < 0:
        dy = -dy
        signy = 1.0
    signz = -1.0
    if dz < 0:
        dz = -dz
        signz = 1.0
    i, u = _cell(dx, fac_intp)
    j, v = _cell(dy, fac_intp)
    k, w = _cell(dz, fac_intp)
    return (signx * _interpolate(table, 0, i, j, k, u, v, w),
            signy * _interpolate(table, 1, i, j, k, u, v, w),
            signz * _interpolate(table, 2, i, j, k, u, v, w))


@numba.njit(cache=True, nogil=True, inline="always")
def ewald_pot_corr(dx, dy, dz, table, fac_intp):
    """GADGET's `ewald_pot_corr(dx, dy, dz)`: the correction potential (per unit mass)."""
    i, u = _cell(abs(dx), fac_intp)
    j, v = _cell(abs(dy), fac_intp)
    k, w = _cell(abs(dz), fac_intp)
    return _interpolate(table, 3, i, j, k, u, v, w)


# --------------------------------------------------------------------------------------------
# the table file
# --------------------------------------------------------------------------------------------

def table_file_name(cfg) -> str:
    """GADGET-2's name of the cached table (current directory)."""
    return "ewald_spc_table_%d_dbl.dat" % EN if cfg.DOUBLEPRECISION else "ewald_spc_table_%d.dat" % EN


# points recomputed to check a table read from disk (flat indices; origin and far corner)
CHECK_POINTS = (1, 64, 65 * 65, 4 * 65 * 65 + 7 * 65 + 33, 20 * 65 * 65 + 40 * 65 + 10,
                33 * 65 * 65 + 64 * 65 + 64, NPOINTS - 66, NPOINTS - 1)


def _matches(found, expected) -> bool:
    tol = 2.0e-6 * np.maximum(np.abs(expected), 1.0)  # FLOAT storage of values of order 1..1e4
    return bool(np.all(np.abs(found - expected) <= tol))


def check_table(raw: np.ndarray, path: str) -> None:
    """Refuse a table (4, NPOINTS) that is not GADGET-2's Ewald correction (EndRun naming the
    file); `raw` is the file content in native byte order."""
    advice = "Remove or rename it to have the table recomputed; it was left unchanged.\n"
    points = np.asarray(CHECK_POINTS, np.int64)
    expected = np.zeros((4, points.size), np.float64)
    for q, n in enumerate(points):
        out = np.zeros((4, 1), np.float64)
        compute_table_range(int(n), 1, out)
        expected[:, q] = out[:, 0]
    found = raw[:, points].astype(np.float64)
    finite = bool(np.all(np.isfinite(raw)))
    if finite and _matches(found, expected):
        return
    with np.errstate(all="ignore"):
        swapped = raw[:, points].byteswap().astype(np.float64)
    if _matches(swapped, expected):
        raise EndRun(1, "pygadget2: the Ewald table file `%s' was written on a machine of the other "
                        "byte order. %s" % (path, advice), collective=True)
    if not finite:
        bad = int(np.flatnonzero(~np.isfinite(raw.reshape(-1)))[0])
        raise EndRun(1, "pygadget2: the Ewald table file `%s' is damaged: value %d is not a finite "
                        "number. %s" % (path, bad, advice), collective=True)
    q = int(np.argmax(np.max(np.abs(found - expected), axis=0)))
    raise EndRun(1, "pygadget2: the Ewald table file `%s' does not hold GADGET-2's Ewald correction "
                    "(point %d: %s instead of %s): it is damaged or belongs to another program. %s"
                 % (path, int(points[q]), found[:, q].tolist(), expected[:, q].tolist(), advice),
                 collective=True)


def read_table_file(path: str, fdt) -> np.ndarray:
    """The unscaled tables (4, NPOINTS) FLOAT of GADGET-2's file `path`, checked."""
    fdt = np.dtype(fdt)
    expected = 4 * NPOINTS * fdt.itemsize
    size = os.path.getsize(path)
    if size != expected:
        other = 4 * NPOINTS * (12 - fdt.itemsize)
        hint = (" (that is the size of a table with %d-byte FLOAT: DOUBLEPRECISION tables are named "
                "ewald_spc_table_%d_dbl.dat)" % (12 - fdt.itemsize, EN)) if size == other else ""
        raise EndRun(1, "pygadget2: the Ewald table file `%s' has %d bytes, but GADGET-2's table for "
                        "this option set has %d%s. Remove or rename it to have the table recomputed; "
                        "it was left unchanged.\n" % (path, size, expected, hint), collective=True)
    raw = np.fromfile(path, dtype=fdt).reshape(4, NPOINTS)
    check_table(raw, path)
    return raw


def write_table_file(path: str, raw: np.ndarray) -> None:
    """Write the unscaled tables in GADGET-2's layout (under a temporary name, then renamed)."""
    with AtomicFile(path) as tmp:
        np.ascontiguousarray(raw).tofile(tmp)


def compute_tables(comm, fdt, progress) -> np.ndarray:
    """The unscaled tables (4, NPOINTS) FLOAT: each rank computes GADGET-2's share
    (`size = NPOINTS / NTask`, the last rank takes the rest), all ranks get every share."""
    size = NPOINTS // comm.size
    beg = comm.rank * size
    length = NPOINTS - beg if comm.rank == comm.size - 1 else size
    mine = np.zeros((4, length), fdt)
    # in the 20 portions GADGET-2 reports (count % (len/20) == 0 on task 0)
    step = max(1, length // 20)
    for start in range(0, length, step):
        if comm.rank == 0:
            progress("%4.1f percent done\n" % (start / (length / 100.0)))
        part = min(step, length - start)
        out = np.zeros((4, part), fdt)
        compute_table_range(beg + start, part, out)
        mine[:, start:start + part] = out
    shares = comm.allgather(mine) if comm.size > 1 else [mine]
    return np.ascontiguousarray(np.concatenate(shares, axis=1))


def scaled(raw: np.ndarray, boxsize: float) -> EwaldTables:
    """GADGET-2's scaling after the table is read or computed (FLOAT /= double)."""
    box = float(boxsize)
    table = np.empty((4, EN + 1, EN + 1, EN + 1), raw.dtype)
    flat = table.reshape(4, NPOINTS)
    flat[:3] = (raw[:3].astype(np.float64) / (box * box)).astype(raw.dtype)
    flat[3] = (raw[3].astype(np.float64) / box).astype(raw.dtype)
    return EwaldTables(table, 2 * EN / box)


def ewald_init(run) -> EwaldTables:
    """GADGET-2's `ewald_init()`: read or compute (and write) the table, scale it, keep it as
    `run.ewald`.  The build time goes to stderr (a pygadget2 addition)."""
    cfg = run.cfg
    comm = run.comm
    fdt = np.dtype(cfg.FLOAT_DTYPE)
    path = table_file_name(cfg)
    print_root(run, "initialize Ewald correction...\n")
    result = None
    if comm.rank == 0 and os.path.exists(path):
        print_root(run, "\nreading Ewald tables from file `%s'\n" % path)
        try:
            result = read_table_file(path, fdt)
        except EndRun as stop:
            result = ("EndRun", stop.code, stop.message)
        except OSError as exc:
            result = ("EndRun", 1, "pygadget2: cannot read the Ewald table file `%s': %s\n"
                      % (path, exc.strerror))
    result = comm.bcast(result, root=0) if comm.size > 1 else result
    if isinstance(result, tuple):
        raise EndRun(result[1], result[2], collective=True)
    if result is None:
        print_root(run, "\nNo Ewald tables in file `%s' found.\nRecomputing them...\n" % path)
        t0 = time.perf_counter()
        result = compute_tables(comm, fdt, lambda text: print_root(run, text))
        if comm.rank == 0:
            sys.stderr.write("pygadget2: Ewald tables computed in %.1f s\n" % (time.perf_counter() - t0))
            print_root(run, "\nwriting Ewald tables to file `%s'\n" % path)
            try:
                write_table_file(path, result)
            except WriteError as exc:  # GADGET-2 goes on silently when fopen fails
                sys.stderr.write("pygadget2: %s\n" % exc)
    run.ewald = scaled(result, run.params.BoxSize)
    print_root(run, "initialization of periodic boundaries finished.\n")
    return run.ewald
