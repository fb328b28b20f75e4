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
from .allvars import gamma_of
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
    return np.asarray(x, np.float64).astype(np.float32)


def _cosmo_factors(run):
    if run.params.ComovingIntegrationOn:
        a = float(run.state.time)
        gamma = gamma_of(bool(run.cfg.ISOTHERM_EQS))
        return 1 / (a * a * a), 1 / (a * a), 1 / math.pow(a, 3 * gamma - 2)
    return 1.0, 1.0, 1.0


def local_blocks(run):
    """{block: {type: float32/ID array}} of this rank's particles, in memory order per type
    (formats.md §5 value formulas)."""
    P, SphP, cfg, st = run.P, run.SphP, run.cfg, run.state
    n_gas = SphP.n if SphP is not None else 0
    a3inv, fac1, fac2 = _cosmo_factors(run)
    sqrt_a3inv = math.sqrt(a3inv)
    dk_g, dk_h = _kick_factors(run, P.ti_begstep, P.ti_endstep)
    dk_pm = _pm_kick(run) if cfg.PMGRID else 0.0
    gas = np.arange(P.n) < n_gas
    hydro = np.zeros_like(P.grav_accel)
    if n_gas:
        hydro[:n_gas] = SphP.hydro_accel
    # VEL: a float rounding after every partial sum
    vel = _f32(P.vel.astype(np.float64) + P.grav_accel.astype(np.float64) * dk_g[:, None])
    if n_gas:
        vel[gas] = _f32(vel[gas].astype(np.float64) + hydro[gas].astype(np.float64) * dk_h[gas, None])
    if cfg.PMGRID:
        vel = _f32(vel.astype(np.float64) + P.grav_pm.astype(np.float64) * dk_pm)
    vel = _f32(vel.astype(np.float64) * sqrt_a3inv)
    values = {"POS": _positions(run), "VEL": vel, "ID": P.id, "MASS": _f32(P.mass)}
    if n_gas:
        gas_vals = {"U": _internal_energy(run, a3inv), "RHO": _f32(SphP.density), "HSML": _f32(SphP.hsml)}
        if cfg.OUTPUTCHANGEOFENTROPY:
            gas_vals["ENDT"] = _f32(SphP.dt_entropy)
    if cfg.OUTPUTPOTENTIAL:
        values["POT"] = _f32(P.potential)
    if cfg.OUTPUTACCELERATION:
        acc = _f32(fac1 * P.grav_accel.astype(np.float64))
        if cfg.PMGRID:
            acc = _f32(acc.astype(np.float64) + fac1 * P.grav_pm.astype(np.float64))
        if n_gas:
            acc[gas] = _f32(acc[gas].astype(np.float64) + fac2 * hydro[gas].astype(np.float64))
        values["ACCE"] = acc
    if cfg.OUTPUTTIMESTEP:
        values["TSTP"] = _f32((P.ti_endstep.astype(np.int64) - P.ti_begstep) * st.timebase_interval)
    out = {}
    mass_table = st.mass_table
    for spec in sf.BLOCKS:
        for t in range(sf.NTYPES):
            idx = np.flatnonzero(P.type == t)
            if idx.size == 0:
                continue
            if spec.types == "gas":
                if t != 0 or spec.name not in gas_vals:
                    continue
                arr = gas_vals[spec.name][idx]  # type-0 particles are the first n_gas
            elif spec.types == "mass":
                if mass_table[t] != 0:
                    continue
                arr = values["MASS"][idx]
            elif spec.name in values:
                arr = values[spec.name][idx]
            else:
                continue
            out.setdefault(spec.name, {})[t] = arr
    return out


def _positions(run):
    P, cfg, params = run.P, run.cfg, run.params
    pos = _f32(P.pos)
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
    blocks = local_blocks(run)
    objs = [None] * comm.size
    objs[master] = (n_type, blocks)
    received = comm.alltoall(objs)
    name = snapshot_name(p, num, filenr if nfiles > 1 else None)
    nfwp = max(int(getattr(p, "NumFilesWrittenInParallel", 1)), 1)
    ngroups = nfiles // nfwp + (1 if nfiles % nfwp else 0)
    for gr in range(ngroups):
        if comm.rank == master and filenr // nfwp == gr:
            _write_file(run, name, fmt, received[master:last + 1], totals)
        comm.barrier()
    if comm.rank == 0:
        _print("done with snapshot.\n")
    run.state.cpu["Snapshot"] += time.time() - t0


def _write_file(run, name, fmt, contributions, totals):
    counts = np.sum([c[0] for c in contributions], axis=0)
    pieces = {}
    for spec in sf.BLOCKS:
        for t in range(sf.NTYPES):
            parts = [c[1][spec.name][t] for c in contributions if t in c[1].get(spec.name, {})]
            if parts:
                pieces.setdefault(spec.name, {})[t] = parts[0] if len(parts) == 1 else np.concatenate(parts)
    header = _header(run, counts, totals, fmt)
    path = name + (".hdf5" if fmt == 3 else "")
    try:
        with AtomicFile(path) as tmp:
            if fmt == 3:
                sf.write_hdf5_file(tmp, header, pieces)
            else:
                sf.write_binary_file(tmp, fmt, "<" if sys.byteorder == "little" else ">", header, pieces)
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
