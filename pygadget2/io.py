"""Writing snapshots from a Run: GADGET-2's `io.c` (`savepositions`, `write_file`,
`fill_write_buffer`, `distribute_file`; spec: formats.md §1.1, §2, §5, §9; options.md §4 item 11).

Each rank computes its own block values exactly as `fill_write_buffer` does (including the float
rounding after every partial sum of the output velocity), hands them to the master rank of its
file (`distribute_file`), and the masters write their files in rounds of
NumFilesWrittenInParallel.  The file layout comes from :mod:`pygadget2.snapformat`; every file
is written under a hidden temporary name and renamed when complete (crash safety,
:mod:`pygadget2.atomicwrite`; stale temporary files of killed earlier runs are removed).  A
failed write ends the run with GADGET-2's message first, then the file and the OS's reason.
"""

import math
import os
import re
import sys
import time

import numba
import numpy as np

from . import snapformat as sf
from .allvars import gamma_of, row_slices
from .atomicwrite import AtomicFile, WriteError, remove_stale_temps
from .endrun import EndRun
from .read_ic import distribute_file


def _print(text):
    sys.stdout.write(text)
    sys.stdout.flush()


def snapshot_name(params, num, filenr=None):
    """`<OutputDir><SnapshotFileBase>_%03d[.filenr]` (without the `.hdf5` of format 3)."""
    name = "%s%s_%03d" % (params.OutputDir, params.SnapshotFileBase, num)
    return name if filenr is None else "%s.%d" % (name, filenr)


def check_output_options(run):
    """The startup-time errors GADGET-2 reports on the first snapshot write (options.md §4 item 11)."""
    p = run.params
    if run.comm.size < int(p.NumFilesPerSnapshot):
        raise EndRun(0, "Fatal error.\nNumber of processors must be larger or equal than All.NumFilesPerSnapshot.\n")
    if int(p.SnapFormat) not in (1, 2, 3):
        raise EndRun(0, "Unsupported File-Format\n")
    if int(p.SnapFormat) == 3 and not run.cfg.HAVE_HDF5:
        raise EndRun(0, "Code wasn't compiled with HDF5 support enabled!\n")


def _kick_factors(run, beg, end):
    """(Δk_grav, Δk_hydro) per particle from the half step to Ti_Current (formats.md §5 VEL)."""
    st = run.state
    mid = (beg.astype(np.int64) + end.astype(np.int64)) // 2
    if run.params.ComovingIntegrationOn:
        from . import driftfac

        now = np.full_like(mid, st.ti_current)
        grav = driftfac.factors(run, "gravkick", beg, now) - driftfac.factors(run, "gravkick", beg, mid)
        hydro = driftfac.factors(run, "hydrokick", beg, now) - driftfac.factors(run, "hydrokick", beg, mid)
        return grav, hydro
    dk = (st.ti_current - mid).astype(np.float64) * st.timebase_interval
    return dk, dk


def _pm_kick(run):
    st = run.state
    mid = (st.pm_ti_begstep + st.pm_ti_endstep) // 2
    if run.params.ComovingIntegrationOn:
        from . import driftfac

        return driftfac.get_gravkick_factor(run, st.pm_ti_begstep, st.ti_current) - \
            driftfac.get_gravkick_factor(run, st.pm_ti_begstep, mid)
    return (st.ti_current - mid) * st.timebase_interval


def _f32(x):
    """float32 of `x` through double (for float input a single rounding: no double copy)."""
    x = np.asarray(x)
    if x.dtype.kind == "f" and x.dtype.itemsize <= 8:
        return x.astype(np.float32)
    return x.astype(np.float64).astype(np.float32)


def _cosmo_factors(run):
    if run.params.ComovingIntegrationOn:
        a = float(run.state.time)
        gamma = gamma_of(bool(run.cfg.ISOTHERM_EQS))
        return 1 / (a * a * a), 1 / (a * a), 1 / math.pow(a, 3 * gamma - 2)
    return 1.0, 1.0, 1.0


def _type_rows(P):
    """The local indices of each type's particles, in memory order."""
    dtype = np.int32 if P.n < 2 ** 31 else np.int64
    return [np.flatnonzero(P.type == t).astype(dtype) for t in range(sf.NTYPES)]


def _written(run, spec, t, n_rows) -> bool:
    """Whether block `spec` holds this rank's `n_rows` particles of type `t`."""
    if n_rows == 0:
        return False
    if spec.types == "gas":
        return t == 0 and (spec.name != "ENDT" or bool(run.cfg.OUTPUTCHANGEOFENTROPY))
    if spec.types == "mass":
        return run.state.mass_table[t] == 0
    return spec.flag is None or bool(getattr(run.cfg, spec.flag))


def block_values(run, spec, rows_by_type):
    """{type: float32/ID array} of one block (`spec`, a snapformat.BlockSpec) of this rank's
    particles, in memory order per type (formats.md §5 value formulas)."""
    return {t: _values(run, spec.name, rows) for t, rows in enumerate(rows_by_type)
            if _written(run, spec, t, rows.shape[0])}


def local_blocks(run):
    """{block: {type: float32/ID array}} of this rank's particles (all blocks at once)."""
    rows_by_type = _type_rows(run.P)
    out = {}
    for spec in sf.BLOCKS:
        values = block_values(run, spec, rows_by_type)
        if values:
            out[spec.name] = values
    return out


def _values(run, name, rows):
    P, SphP, st = run.P, run.SphP, run.state
    if name == "POS":
        return _by_chunks(_positions, run, rows)
    if name == "VEL":
        return _by_chunks(_velocities, run, rows)
    if name == "ID":
        return P.id[rows]
    if name == "MASS":
        return _f32(P.mass[rows])
    if name == "U":  # type-0 particles are the first n_gas
        return _internal_energy(run, _cosmo_factors(run)[0])[rows]
    if name in ("RHO", "HSML", "ENDT"):
        return _f32({"RHO": SphP.density, "HSML": SphP.hsml, "ENDT": SphP.dt_entropy}[name][rows])
    if name == "POT":
        return _f32(P.potential[rows])
    if name == "ACCE":
        return _by_chunks(_accelerations, run, rows)
    if name == "TSTP":
        return _f32((P.ti_endstep[rows].astype(np.int64) - P.ti_begstep[rows]) * st.timebase_interval)
    raise KeyError(name)


IO_SLICE = 1 << 14  # rows per slice of the block formulas: their double temporaries stay near 1.5 MB


def _by_chunks(formula, run, rows):
    """(len(rows), 3) float32 of `formula(run, rows slice)`, slice by slice (bounded double
    temporaries; the formulas are elementwise, so the bits do not depend on the slicing)."""
    out = np.empty((rows.shape[0], 3), np.float32)
    for part in row_slices(rows.shape[0], IO_SLICE):
        out[part] = formula(run, rows[part])
    return out


def _velocities(run, rows):
    """VEL: a float rounding after every partial sum."""
    P, SphP, cfg = run.P, run.SphP, run.cfg
    n_gas = SphP.n if SphP is not None else 0
    sqrt_a3inv = math.sqrt(_cosmo_factors(run)[0])
    dk_g, dk_h = _kick_factors(run, P.ti_begstep[rows], P.ti_endstep[rows])
    vel = _f32(P.vel[rows].astype(np.float64) + P.grav_accel[rows].astype(np.float64) * dk_g[:, None])
    if n_gas:
        gas = rows < n_gas
        hydro = SphP.hydro_accel[rows[gas]]
        vel[gas] = _f32(vel[gas].astype(np.float64) + hydro.astype(np.float64) * dk_h[gas, None])
    if cfg.PMGRID:
        vel = _f32(vel.astype(np.float64) + P.grav_pm[rows].astype(np.float64) * _pm_kick(run))
    return _f32(vel.astype(np.float64) * sqrt_a3inv)


def _accelerations(run, rows):
    P, SphP, cfg = run.P, run.SphP, run.cfg
    n_gas = SphP.n if SphP is not None else 0
    _a3inv, fac1, fac2 = _cosmo_factors(run)
    acc = _f32(fac1 * P.grav_accel[rows].astype(np.float64))
    if cfg.PMGRID:
        acc = _f32(acc.astype(np.float64) + fac1 * P.grav_pm[rows].astype(np.float64))
    if n_gas:
        gas = rows < n_gas
        acc[gas] = _f32(acc[gas].astype(np.float64) + fac2 * SphP.hydro_accel[rows[gas]].astype(np.float64))
    return acc


def _positions(run, rows):
    P, cfg, params = run.P, run.cfg, run.params
    pos = _f32(P.pos[rows])
    if not cfg.PERIODIC:
        return pos
    fdt = np.dtype(cfg.FLOAT_DTYPE)
    for k, long_flag in enumerate(("LONG_X", "LONG_Y", "LONG_Z")):
        factor = float(getattr(cfg, long_flag))
        box = fdt.type(params.BoxSize * factor if factor else params.BoxSize)
        col = pos[:, k]
        while True:  # float arithmetic on the float value, as `fp[k] += boxSize`
            low = col < 0
            if not low.any():
                break
            col[low] = (col[low] + box).astype(np.float32)
        while True:
            high = col >= box
            if not high.any():
                break
            col[high] = (col[high] - box).astype(np.float32)
    return pos


def _internal_energy(run, a3inv):
    SphP = run.SphP
    if run.cfg.ISOTHERM_EQS:
        return _f32(SphP.entropy)
    out = np.empty(SphP.n, np.float32)
    specific_energy(SphP.entropy, SphP.density, float(a3inv), gamma_of(False) - 1, float(run.units.MinEgySpec), out)
    return out


@numba.njit(cache=True)
def specific_energy(entropy, density, a3inv, gamma_minus1, min_egy_spec, out):
    """The U block: max(MinEgySpec, A/(γ-1)·(ρ/a³)^(γ-1)) with C's pow (numpy's power may
    differ from it in the last bit)."""
    for i in range(entropy.shape[0]):
        u = entropy[i] / gamma_minus1 * math.pow(density[i] * a3inv, gamma_minus1)
        out[i] = min_egy_spec if min_egy_spec > u else u  # dmax(MinEgySpec, u), NaN passes as in C


def _header(run, counts, totals, fmt):
    p, st = run.params, run.state
    header = np.zeros((), sf.HEADER_DTYPE)
    header["mass"] = st.mass_table
    header["time"] = st.time
    header["redshift"] = 1.0 / st.time - 1 if p.ComovingIntegrationOn else 0.0
    header["BoxSize"] = p.BoxSize
    header["Omega0"] = p.Omega0
    header["OmegaLambda"] = p.OmegaLambda
    header["HubbleParam"] = p.HubbleParam
    header["flag_cooling"] = 1 if run.cfg.COOLING else 0  # as GADGET-2, with no cooling code
    carry = bytes(run.header_carry)
    if fmt == 3:  # GADGET-2 sets the flag to 0 before writing Flag_Entropy_ICs
        carry = bytes(4) + carry[4:]
        run.header_carry = carry
    raw = header.tobytes()[:sf.CARRY_OFFSET] + carry
    return sf.make_header(raw, counts, totals, "<", int(p.NumFilesPerSnapshot))


def savepositions(run, num) -> None:
    """GADGET-2's `savepositions(num)`: write snapshot number `num` (all its files)."""
    t0 = time.time()
    comm, p = run.comm, run.params
    if comm.rank == 0:
        _print("\nwriting snapshot file... \n")
    check_output_options(run)
    if comm.rank == 0:  # temporary files of this run's snapshots left by a killed earlier run
        head, base = os.path.split(p.OutputDir + p.SnapshotFileBase)
        remove_stale_temps(head, re.escape(base) + r"_\d{3,}(?:\.\d+)?(?:\.hdf5)?")
    fmt = int(p.SnapFormat)
    nfiles = int(p.NumFilesPerSnapshot)
    n_type = np.bincount(run.P.type, minlength=sf.NTYPES).astype(np.int64)
    totals = comm.allreduce_sum(n_type)
    filenr, master, last = distribute_file(nfiles, 0, 0, comm.size - 1, comm.rank)
    objs = [None] * comm.size
    objs[master] = n_type
    received = comm.alltoall(objs)
    counts = np.sum(received[master:last + 1], axis=0) if comm.rank == master else None
    rows_by_type = _type_rows(run.P)
    name = snapshot_name(p, num, filenr if nfiles > 1 else None)
    nfwp = max(int(getattr(p, "NumFilesWrittenInParallel", 1)), 1)
    ngroups = nfiles // nfwp + (1 if nfiles % nfwp else 0)
    rank_counts = {task: received[task] for task in range(master, last + 1)} if comm.rank == master else {}
    for gr in range(ngroups):
        blocks = BlockStream(run, rows_by_type, filenr // nfwp == gr, master, last, rank_counts)
        if comm.rank == master and filenr // nfwp == gr:
            _write_file(run, name, fmt, counts, totals, blocks)
        blocks.finish()
        comm.barrier()
    if comm.rank == 0:
        _print("done with snapshot.\n")
    run.state.cpu["Snapshot"] += time.time() - t0


class BlockStream:
    """The blocks of one file as its master writes them, one at a time in GADGET-2's order:
    every rank of the file steps through all of `snapformat.BLOCKS` (the master by asking for
    the blocks while writing, the others in :meth:`finish`).  The other ranks of a file being
    written in this round compute their values of each block type by type and send them to
    the file's master, which gets them per type as lists in rank order of deferred parts: its
    own (:class:`LocalPart`, computed) and the other ranks' (:class:`RemotePart`, received),
    each made only when the writer comes to it.  So a rank holds one type of one block (of one
    rank) beyond the particle data at a time."""

    def __init__(self, run, rows_by_type, writing, master, last, rank_counts):
        self.run, self.rows_by_type, self.writing = run, rows_by_type, writing
        self.master, self.last = master, last
        self.rank_counts = rank_counts  # at the master: {task: particles per type}
        self.next = 0
        self.pending = []

    def get(self, name, default=None):
        """The master's {type: [LocalPart and RemoteParts]} of block `name` (`default` if no
        rank has any)."""
        while True:
            spec = sf.BLOCKS[self.next]
            per_type = self._exchange(spec)
            if spec.name == name:
                return per_type or default

    def finish(self):
        while self.next < len(sf.BLOCKS):
            self._exchange(sf.BLOCKS[self.next])
        self._drain()

    def _exchange(self, spec):
        self.next += 1
        self._drain()
        run, comm = self.run, self.run.comm
        if not self.writing:
            return {}
        rows_by_type = self.rows_by_type
        if comm.rank != self.master:
            for t, rows in enumerate(rows_by_type):  # type by type, the order of the master's receives
                if _written(run, spec, t, rows.shape[0]):
                    comm.send_array(_values(run, spec.name, rows), self.master)
            return {}
        dtype = run.P.id.dtype if spec.kind == "id" else np.dtype(np.float32)
        per_type = {}
        for t in range(sf.NTYPES):
            for task in range(self.master, self.last + 1):
                n = int(self.rank_counts[task][t])
                if not _written(run, spec, t, n):
                    continue
                if task == comm.rank:
                    part = LocalPart(run, spec.name, rows_by_type[t], spec.ncomp, dtype)
                else:
                    part = RemotePart(comm, task, n, spec.ncomp, dtype)
                    self.pending.append(part)
                per_type.setdefault(t, []).append(part)
        return per_type

    def _drain(self):
        """Receive what the writer did not ask for (keeps the ranks' sends and receives in step)."""
        for part in self.pending:
            if not part.fetched:
                part.fetch()
        self.pending = []


class LocalPart:
    """The master's own values of one type of a block, made when the writer comes to them."""

    def __init__(self, run, name, rows, ncomp, dtype):
        self.run, self.name, self.rows = run, name, rows
        self.nbytes = rows.shape[0] * ncomp * dtype.itemsize

    def fetch(self):
        return _values(self.run, self.name, self.rows)


class RemotePart:
    """Another rank's values of one type of a block, received from it when fetched (once)."""

    def __init__(self, comm, task, n, ncomp, dtype):
        self.comm, self.task, self.n, self.ncomp, self.dtype = comm, task, n, ncomp, dtype
        self.nbytes = n * ncomp * dtype.itemsize
        self.fetched = False

    def fetch(self):
        assert not self.fetched
        self.fetched = True
        values = self.comm.recv_array(self.nbytes, self.task).view(self.dtype)
        return values.reshape(self.n, self.ncomp) if self.ncomp > 1 else values


def _write_file(run, name, fmt, counts, totals, blocks):
    header = _header(run, counts, totals, fmt)
    path = name + (".hdf5" if fmt == 3 else "")
    try:
        with AtomicFile(path) as tmp:
            if fmt == 3:
                sf.write_hdf5_file(tmp, header, blocks)
            else:
                sf.write_binary_file(tmp, fmt, "<" if sys.byteorder == "little" else ">", header, blocks)
    except WriteError as err:
        raise write_error(err, run.comm.rank, fmt)


def write_error(err: WriteError, task, fmt) -> EndRun:
    """GADGET-2's message for a failed snapshot write (formats 1/2: fopen fails -> "can't open
    file", fwrite fails -> "I/O error (fwrite)" with strerror; HDF5: none), then ours."""
    ours = "pygadget2: %s\n" % err
    if fmt == 3:
        return EndRun(777 if err.stage != "open" else 123, ours, collective=False)
    if err.stage == "open":
        return EndRun(123, "can't open file `%s' for writing snapshot.\n%s" % (err.path, ours), collective=False)
    return EndRun(777, "I/O error (fwrite) on task=%d has occured: %s\n%s" % (task, err.reason, ours),
                  collective=False)
