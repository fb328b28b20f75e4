"""FORCETEST: direct-summation check of the tree force — GADGET-2's `gravtree_forcetest.c`
(`gravity_forcetest`) and `forcetree.c` (`force_treeevaluate_direct`) (spec: options.md
FORCETEST, logs.md §5.2 and §6, algorithms.md §2).

Every step (every PM step with PMGRID) the active particles with `RndTable[ID % 3000] <
FORCETEST` get a direct-summation acceleration over all particles of all ranks, stored in
`P.grav_accel_direct`, and one line each is appended to `<OutputDir>forcetest.txt` (ranks in
order); a `DIRECT Nf= ...` line goes to timings.txt.

What GADGET-2 does, and is reproduced here:

* Softening: `h = max(ForceSoftening[type of source], ForceSoftening[ptype])` for every pair —
  with or without UNEQUALSOFTENINGS.  `ptype` is the target's type, except for targets summed
  on another rank without UNEQUALSOFTENINGS, where it is the type of that rank's first local
  particle (`P[0].Type`; the export buffer carries no type then).  Spline kernel of
  algorithms.md §2 with its decimal literals, `u >= 1` unsoftened; the target itself gives 0.
* Each rank's partial sum is rounded to FLOAT (float32) and added to the target's FLOAT
  `GravAccelDirect`, own rank first, then the other ranks in GADGET's hypercube order
  (`rank ^ 1, rank ^ 2, ...`).  Then [comoving, not PERIODIC] `+= 0.5 H² Ω0 / G · Pos`,
  `*= G`, [non-comoving] `+= ΩΛ H² · Pos`.
* PERIODIC: the nearest image (repeated box shifts) and the Ewald correction `m·ewald_corr(d)`
  for every pair with `u > 1e-5` (the tables of `ewald.ewald_init`, built in begrun also with
  PMGRID when FORCETEST is set); the comoving Hubble term is not added.
* NOGRAVITY: GADGET-2 does not compile with FORCETEST (the direct-sum code uses variables
  declared only without NOGRAVITY); here the test is skipped (options.md: "FORCETEST direct
  sums skipped").

Instead of GADGET's export/import of targets the positions, masses and types of all particles
are gathered on every rank (`comm.allgather`); each rank then sums its own targets over every
rank's particles, which gives the same per-rank partial sums.
"""

import time

import numba
import numpy as np

from .comm import hypercube_partners
from .endrun import EndRun
from .logs import c_div, c_g
from .ewald import NO_TABLES, ewald_corr
from .forcetree import spline_force_factor
from .rng import random_numbers_for


# --- kernel -----------------------------------------------------------------------------
@numba.njit(parallel=True, cache=True)
def direct_accelerations(target_pos, target_soft_type, source_pos, source_mass, source_type,
                         force_softening, boxsize=0.0, ewald_table=NO_TABLES.table, fac_intp=0.0):
    """Softened direct-summation accelerations (without G) of targets due to sources.

    `target_soft_type[k]` is the type whose ForceSoftening enters `max(h_source, h_target)`
    for target k.  Arithmetic in double in GADGET's operation order; returns (n_targets, 3)
    float64.  With `boxsize` > 0 (PERIODIC): the nearest image (repeated shifts) and, for
    `u = r/h > 1e-5`, `m·ewald_corr(d)` added after each pair force, as
    `force_treeevaluate_direct` does.  Pure function of its arrays.
    """
    periodic = boxsize > 0
    boxhalf = 0.5 * boxsize
    ntarget = target_pos.shape[0]
    nsource = source_pos.shape[0]
    acc = np.zeros((ntarget, 3))
    for k in numba.prange(ntarget):
        px = np.float64(target_pos[k, 0])
        py = np.float64(target_pos[k, 1])
        pz = np.float64(target_pos[k, 2])
        h_target = np.float64(force_softening[target_soft_type[k]])
        ax = 0.0
        ay = 0.0
        az = 0.0
        for i in range(nsource):
            h = np.float64(force_softening[source_type[i]])
            if h_target > h:
                h = h_target
            h_inv = 1 / h
            dx = source_pos[i, 0] - px
            dy = source_pos[i, 1] - py
            dz = source_pos[i, 2] - pz
            if periodic:
                dx = _wrap_all(dx, boxsize, boxhalf)
                dy = _wrap_all(dy, boxsize, boxhalf)
                dz = _wrap_all(dz, boxsize, boxhalf)
            r2 = dx * dx + dy * dy + dz * dz
            r = np.sqrt(r2)
            u = r * h_inv
            m = np.float64(source_mass[i])
            if u >= 1:
                r_inv = 1 / r
                fac = m * r_inv * r_inv * r_inv
            else:
                fac = m * h_inv * h_inv * h_inv * spline_force_factor(u)
            ax += dx * fac
            ay += dy * fac
            az += dz * fac
            if periodic and u > 1.0e-5:
                cx, cy, cz = ewald_corr(dx, dy, dz, ewald_table, fac_intp)
                ax += m * cx
                ay += m * cy
                az += m * cz
        acc[k, 0] = ax
        acc[k, 1] = ay
        acc[k, 2] = az
    return acc


@numba.njit(cache=True, inline="always")
def _wrap_all(d, boxsize, boxhalf):
    """`while(d > boxhalf) d -= boxsize; while(d < -boxhalf) d += boxsize;`"""
    while d > boxhalf:
        d -= boxsize
    while d < -boxhalf:
        d += boxsize
    return d


# --- helpers ----------------------------------------------------------------------------
def select_targets(run) -> np.ndarray:
    """Indices of the local particles tested this step: active and `RndTable[ID%3000] < FORCETEST`."""
    P = run.P
    active = np.flatnonzero(P.ti_endstep == run.state.ti_current)
    if active.size == 0:
        return active
    chosen = random_numbers_for(run, P.id[active]) < float(run.cfg.FORCETEST)
    return active[chosen]


def forcetest_path(run) -> str:
    return run.params.OutputDir + "forcetest.txt"


def create_forcetest_file(run) -> None:
    """begrun's part (RestartFlag 0): create `<OutputDir>forcetest.txt` empty (rank 0)."""
    if run.comm.rank == 0 and run.restart_flag == 0:
        path = forcetest_path(run)
        try:
            open(path, "w").close()
        except OSError:
            raise EndRun(1, "error in opening file '%s'\n" % path, collective=False)


def _gather_sources(run):
    """Positions, masses and types of every rank's particles, plus each rank's P[0].Type."""
    P = run.P
    first_type = int(P.type[0]) if P.n > 0 else 0
    parts = run.comm.allgather((np.ascontiguousarray(P.pos), np.ascontiguousarray(P.mass),
                                np.ascontiguousarray(P.type, dtype=np.int32), first_type))
    return parts


def _periodic_args(run):
    """(BoxSize, scaled Ewald table, fac_intp) for the direct sums of PERIODIC runs, else ()."""
    if not run.cfg.PERIODIC:
        return ()
    return float(run.params.BoxSize), run.ewald.table, float(run.ewald.fac_intp)


def _direct_sums(run, targets, unequal_softenings):
    """FLOAT GravAccelDirect (before G and vacuum terms) of the local `targets`, and the
    time spent in the summation."""
    P = run.P
    soft = np.asarray(run.state.force_softening, dtype=np.float64)
    comm = run.comm
    sources = _gather_sources(run)
    second = run.second
    target_pos = np.ascontiguousarray(P.pos[targets])
    own_type = P.type[targets].astype(np.int32)
    float_dtype = P.grav_accel_direct.dtype
    timetree = 0.0
    total = np.zeros((targets.size, 3), float_dtype)
    for rank in [comm.rank] + hypercube_partners(comm.rank, comm.size):
        pos, mass, types, first_type = sources[rank]
        if rank == comm.rank or unequal_softenings:
            soft_type = own_type
        else:
            soft_type = np.full(targets.size, first_type, np.int32)
        t0 = second()
        partial = direct_accelerations(target_pos, soft_type, pos, mass, types, soft, *_periodic_args(run))
        timetree += second() - t0
        total += partial.astype(float_dtype)  # FLOAT Acc added to FLOAT GravAccelDirect
    return total, timetree


def _add_background_terms(run, targets, acc):
    """Comoving (non-periodic) Hubble term, the factor G, non-comoving ΩΛ term (in that order)."""
    P = run.P
    units = run.units
    params = run.params
    pos = P.pos[targets].astype(np.float64)
    dtype = acc.dtype
    if params.ComovingIntegrationOn and not run.cfg.PERIODIC:
        fac1 = 0.5 * units.Hubble * units.Hubble * params.Omega0 / units.G
        acc = (acc.astype(np.float64) + fac1 * pos).astype(dtype)
    acc = (acc.astype(np.float64) * units.G).astype(dtype)
    if not params.ComovingIntegrationOn:
        fac1 = params.OmegaLambda * units.Hubble * units.Hubble
        acc = (acc.astype(np.float64) + fac1 * pos).astype(dtype)
    return acc


def format_forcetest_lines(run, targets, with_pm: bool) -> str:
    """The forcetest.txt lines (logs.md §6) of the local `targets`."""
    P = run.P
    time_now = float(run.state.time)
    since_tree = time_now - float(run.state.time_of_last_tree_construction)
    head = "%d " + c_g(time_now) + " " + c_g(since_tree)
    lines = []
    for i in targets:
        values = [*P.pos[i], *P.grav_accel_direct[i], *P.grav_accel[i]]
        if with_pm:  # GravPM + GravAccel in FLOAT, as the C expression
            values += [P.grav_pm[i, k] + P.grav_accel[i, k] for k in range(3)]
        lines.append(head % int(P.type[i]) + "".join(" " + c_g(v) for v in values) + "\n")
    return "".join(lines)


def _append_in_rank_order(run, text):
    comm = run.comm
    path = forcetest_path(run)
    for rank in range(comm.size):
        if rank == comm.rank:
            try:
                with open(path, "a") as handle:
                    handle.write(text)
            except OSError:
                raise EndRun(17, "error in opening file '%s'\n" % path, collective=False)
        comm.barrier()


def _timings_line(run, ntot, cost_local, timetree):
    comm = run.comm
    costs = comm.gather(float(cost_local), root=0)
    times = comm.gather(float(timetree), root=0)
    if comm.rank != 0:
        return
    costtotal = sum(costs)
    maxt = max(times)
    sumt = sum(times)
    text = "DIRECT Nf= %d    part/sec=%s | %s  ia/part=%s \n\n" % (
        ntot, c_g(c_div(ntot, sumt + 1.0e-20)), c_g(c_div(ntot, maxt * comm.size)),
        c_g(c_div(costtotal, ntot)))
    if run.logs is not None:
        run.logs.write("timings", text)


# --- driver -----------------------------------------------------------------------------
def gravity_forcetest(run) -> int:
    """GADGET's `gravity_forcetest()`; returns the total number of tested particles."""
    cfg = run.cfg
    if not cfg.FORCETEST or cfg.NOGRAVITY:
        return 0
    if cfg.PMGRID and run.state.pm_ti_endstep != run.state.ti_current:
        return 0
    if run.params.ComovingIntegrationOn:
        from . import gravtree

        gravtree.set_softenings(run)
    targets = select_targets(run)
    ntot = int(run.comm.allreduce_sum(int(targets.size)))
    acc, timetree = _direct_sums(run, targets, bool(cfg.UNEQUALSOFTENINGS))
    run.P.grav_accel_direct[targets] = _add_background_terms(run, targets, acc)
    _append_in_rank_order(run, format_forcetest_lines(run, targets, bool(cfg.PMGRID)))
    tot_num_part = int(run.comm.allreduce_sum(int(run.P.n)))
    # each target costs NumPart interactions on every rank it visits: TotNumPart in all
    _timings_line(run, ntot, targets.size * tot_num_part, timetree)
    return ntot
