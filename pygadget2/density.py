"""The SPH density loop: GADGET-2's `density.c` (`density`, `density_evaluate`) (spec:
algorithms.md SPH section; logs.md §7.2 (`ngb iteration ...` lines), §4 (cpu.txt columns
Hydro, HydCompWalk, HydCommSumm, HydImbalance, EnsureNgb)).

For each active gas particle: the density, the weighted neighbour number, the dρ/dh term, the
velocity divergence and curl, summed over the gas particles within Hsml in the order of the
tree walk (:func:`pygadget2.ngb.packet_in_box`), with the cubic-spline kernel and GADGET-2's
constants.  Then the final operations (the correction factor DhsmlDensityFactor, CurlVel,
DivVel / ρ, the pressure from the predicted entropy) and the smoothing-length iteration:
particles outside DesNumNgb ± MaxNumNgbDeviation get a new Hsml from GADGET-2's Left/Right
bracketing (cubic mean of the bracket, or a Newton step / a factor 1.26 while one side is
open, never below MinGasHsml) and are done again, with the `ngb iteration %d: need to repeat
for %d%09d particles.` line, until all have converged (endrun 1155 after MAXITER iterations).

At several ranks a target whose search reached another rank's pseudo-particle is exported
there through :func:`pygadget2.comm.export_rounds` (bunches of BunchSizeDensity), evaluated
there without export, and the FLOAT partial sums are added in GADGET-2's order.

The neighbours of a target are taken ngb.CHUNK at a time: those within h are gathered into
lanes on the stack, their terms computed with no branch (four lanes at a time in AVX2), and
the terms added in the walk's order, so the sums are GADGET-2's to the bit
(tests/test_sph_kernels.py compares them with density.c's loop written out in Python).

Arithmetic as GADGET-2's: sums in double, stored as FLOAT; coordinate and velocity
differences formed in FLOAT; the final operations in FLOAT where GADGET-2's operands are all
FLOAT (e.g. `1 / (1 + Hsml·DhsmlDensityFactor / (3·ρ))`) and in double where C promotes.
"""

import functools
import math
import time
from typing import NamedTuple

import numba
import numpy as np

from .allvars import MAXITER, gamma_of
from .comm import export_rounds
from .endrun import EndRun
from .logs import c_g, c_int32, d09, print_root
from .ngb import (CHUNK, float_lanes7, index_lane, n_packets, packet_neighbours, run_packets, target_slices,
                  within)

# GADGET-2's spline kernel constants (allvars.h), 3D
KERNEL_COEFF_1 = 2.546479089470
KERNEL_COEFF_2 = 15.278874536822
KERNEL_COEFF_3 = 45.836623610466
KERNEL_COEFF_4 = 30.557749073644
KERNEL_COEFF_5 = 5.092958178941
KERNEL_COEFF_6 = -15.278874536822
NORM_COEFF = 4.188790204786  # 4/3 pi


class SphKernel(NamedTuple):
    """The kernel constants of an option set (TWODIMS: the 2D normalisation, and 1/h^3 of the
    density becomes 1/(h^2 boxSize_Z))."""

    c1: float
    c2: float
    c3: float
    c4: float
    c5: float
    c6: float
    norm: float
    numdims: int
    twodims: bool
    box_z: float


def sph_kernel(cfg, boxsize=0.0) -> SphKernel:
    """GADGET-2's kernel constants for the option set `cfg`."""
    if cfg.TWODIMS:
        f = 5.0 / 7
        box_z = float(boxsize) * float(cfg.LONG_Z) if cfg.LONG_Z else float(boxsize)
        return SphKernel(f * 2.546479089470, f * 15.278874536822, f * 45.836623610466,
                         f * 30.557749073644, f * 5.092958178941, f * (-15.278874536822),
                         math.pi, 2, True, box_z)
    return SphKernel(KERNEL_COEFF_1, KERNEL_COEFF_2, KERNEL_COEFF_3, KERNEL_COEFF_4, KERNEL_COEFF_5,
                     KERNEL_COEFF_6, NORM_COEFF, 3, False, 0.0)


@numba.njit(cache=True, inline="always")
def kernel_dw(u, hinv4, k):
    """dW/dr of the cubic spline at u = r/h < 1 (hydra.c's expressions), selected as above."""
    inner = hinv4 * u * (k.c3 * u - k.c4)
    outer = hinv4 * k.c6 * (1.0 - u) * (1.0 - u)
    return inner if u < 0.5 else outer


@numba.njit(cache=True, inline="always")
def kernel_w_dw(u, hinv3, hinv4, k):
    """(W, dW/dr) of the cubic spline at u = r/h < 1, GADGET-2's expressions.  Both halves are
    computed and one is selected (no branch: the neighbour loops run four lanes at once)."""
    inner = u < 0.5
    wk = hinv3 * (k.c1 + k.c2 * (u - 1) * u * u) if inner else hinv3 * k.c5 * (1.0 - u) * (1.0 - u) * (1.0 - u)
    dwk = kernel_dw(u, hinv4, k)
    return wk, dwk


class DensityTargets(NamedTuple):
    """Targets of one density walk (local particles or imported ones): FLOAT arrays."""

    pos: np.ndarray  # (m, 3)
    vel: np.ndarray  # (m, 3) VelPred
    hsml: np.ndarray  # (m,)


class DensitySums(NamedTuple):
    """Per target: the sums of `density_evaluate` (FLOAT), and the ranks to export to."""

    ngb: np.ndarray  # weighted neighbour number
    rho: np.ndarray
    div: np.ndarray
    dhsml: np.ndarray  # the dρ/dh sum (DhsmlDensityFactor before the final operation)
    rot: np.ndarray  # (m, 3)
    export_flags: np.ndarray  # (m, NTask) uint8


def density_sums(m, ntask, fdt, export_flags=None) -> DensitySums:
    """Zeroed sums of m targets; their export flags `export_flags` (rows of a larger array) or new."""
    flags = np.zeros((m, max(1, ntask)), np.uint8) if export_flags is None else export_flags
    return DensitySums(np.zeros(m, fdt), np.zeros(m, fdt), np.zeros(m, fdt), np.zeros(m, fdt),
                       np.zeros((m, 3), fdt), flags)


def local_density_targets(P, SphP, index) -> DensityTargets:
    """The DensityTargets of the local gas particles `index`."""
    return DensityTargets(P.pos[index], SphP.vel_pred[index], SphP.hsml[index])



class DensityLanes(NamedTuple):
    """A chunk of a target's neighbours on the stack (ngb.CHUNK lanes): index, separation and
    velocity difference (double), mass, and the terms of the sums."""

    j: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray
    dvx: np.ndarray
    dvy: np.ndarray
    dvz: np.ndarray
    mass: np.ndarray
    rho: np.ndarray
    ngb: np.ndarray
    dhsml: np.ndarray
    div: np.ndarray
    rot0: np.ndarray
    rot1: np.ndarray
    rot2: np.ndarray


@numba.njit(cache=True, inline="always")
def _density_lanes():
    """DensityLanes on the caller's stack (inlined: the buffers must be the caller's own)."""
    return DensityLanes(index_lane(), *float_lanes7(), *float_lanes7())


@numba.njit(cache=True, inline="always")
def _gather_velocities(live, tvel, vel_pred, mass, lane):
    """The FLOAT velocity differences (in double) and masses of the `live` lanes."""
    for n in range(live):
        jn = np.uint64(lane.j[n])
        lane.dvx[n] = np.float64(tvel[0] - vel_pred[jn, 0])
        lane.dvy[n] = np.float64(tvel[1] - vel_pred[jn, 1])
        lane.dvz[n] = np.float64(tvel[2] - vel_pred[jn, 2])
        lane.mass[n] = np.float64(mass[jn])


@numba.njit(cache=True, inline="always", error_model="numpy")
def _density_terms(live, hinv, hinv3, hinv4, k, lane):
    """density_evaluate's term of each of the `live` lanes, in its arithmetic; no branch (the
    velocity terms of a neighbour at r = 0, which GADGET-2 skips, are +0: the sums, which start
    at +0 and so never hold -0, are unchanged by them)."""
    for n in range(live):
        dx = lane.dx[n]
        dy = lane.dy[n]
        dz = lane.dz[n]
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        u = r * hinv
        wk, dwk = kernel_w_dw(u, hinv3, hinv4, k)
        mass_j = lane.mass[n]
        lane.rho[n] = mass_j * wk
        lane.ngb[n] = k.norm * wk / hinv3
        lane.dhsml[n] = -mass_j * (k.numdims * hinv * wk + u * dwk)
        fac = mass_j * dwk / r
        dvx = lane.dvx[n]
        dvy = lane.dvy[n]
        dvz = lane.dvz[n]
        moving = r > 0
        lane.div[n] = fac * (dx * dvx + dy * dvy + dz * dvz) if moving else 0.0
        lane.rot0[n] = fac * (dz * dvy - dy * dvz) if moving else 0.0
        lane.rot1[n] = fac * (dx * dvz - dz * dvx) if moving else 0.0
        lane.rot2[n] = fac * (dy * dvx - dx * dvy) if moving else 0.0


@functools.lru_cache(maxsize=None)
def density_kernel(periodic):
    """The compiled density walk for PERIODIC on or off (made on first use, cached on disk)."""
    return _make_density_kernel(bool(periodic))


def _density_packet_maker(periodic):
    """The per-packet loop for PERIODIC on or off (a compile-time constant of the closure,
    which captures nothing else, so that numba's disk cache finds it again)."""

    @numba.njit(cache=True, error_model="numpy")
    def packet_sums(b, targets, tree, vel_pred, mass, k, ngb_out, rho_out, div_out, dhsml_out, rot_out,
                    export_flags):
        """density_evaluate for packet b of the targets.  Each target's neighbours are taken
        CHUNK at a time: those within h are gathered into lanes on this function's stack
        (`ngb.within`, `_gather_velocities`; a plain function, not the prange body, where numba
        drops stores through a tuple's arrays), their terms computed four lanes at a time
        (`_density_terms`), and the terms summed in the walk's order."""
        tpos = targets.pos
        q0, m, lists, counts = packet_neighbours(tree, tpos, targets.hsml, b, export_flags, periodic, False)
        lane = _density_lanes()
        for i in range(m):
            q = q0 + i
            h = np.float64(targets.hsml[q])
            hinv = 1.0 / h
            if k.twodims:
                hinv3 = hinv * hinv / k.box_z
            else:
                hinv3 = hinv * hinv * hinv
            hinv4 = hinv3 * hinv
            rho = 0.0
            divv = 0.0
            rot0 = 0.0
            rot1 = 0.0
            rot2 = 0.0
            weighted_numngb = 0.0
            dhsmlrho = 0.0
            for n0 in range(0, counts[i], CHUNK):
                live = within(lists[i, n0:min(counts[i], n0 + CHUNK)], tpos[q], h * h, tree.hsml, False, tree,
                              periodic, lane)
                _gather_velocities(live, targets.vel[q], vel_pred, mass, lane)
                _density_terms(live, hinv, hinv3, hinv4, k, lane)
                for n in range(live):  # in the walk's order
                    rho += lane.rho[n]
                    weighted_numngb += lane.ngb[n]
                    dhsmlrho += lane.dhsml[n]
                    divv -= lane.div[n]
                    rot0 += lane.rot0[n]
                    rot1 += lane.rot1[n]
                    rot2 += lane.rot2[n]
            ngb_out[q] = weighted_numngb
            rho_out[q] = rho
            div_out[q] = divv
            dhsml_out[q] = dhsmlrho
            rot_out[q, 0] = rot0
            rot_out[q, 1] = rot1
            rot_out[q, 2] = rot2

    return packet_sums


# module globals: a kernel that captured them in its closure would not be cached
_density_packet_open = _density_packet_maker(False)
_density_packet_periodic = _density_packet_maker(True)


def _make_density_kernel(periodic):
    """`periodic` is a compile-time constant of the closure (it captures nothing else, so that
    numba's disk cache finds the kernel again in the next process)."""

    @numba.njit(cache=True, parallel=True)
    def kernel(targets, tree, vel_pred, mass, k, out):
        """`density_evaluate` for every target q, PACKET targets per walk (independent of each
        other: the same bits at any thread count).  `tree` is an ngb.NgbTree, `vel_pred` /
        `mass` the local gas VelPred and masses, `k` the SphKernel; results go to the
        DensitySums `out`."""
        # the output arrays are taken out of the tuple one by one before the parallel loop:
        # numba 0.68 drops prange stores through `out.field[q]` and through arrays unpacked
        # with `a, b = out` (tests/test_sph_kernels.py checks that every output is written)
        ngb_out = out.ngb
        rho_out = out.rho
        div_out = out.div
        dhsml_out = out.dhsml
        rot_out = out.rot
        export_flags = out.export_flags
        # (the packet index as int64: the parallel loop's own index is unsigned, and the
        # packet loop would be compiled a second time for it)
        for b in numba.prange(n_packets(targets.pos.shape[0])):
            if periodic:
                _density_packet_periodic(np.int64(b), targets, tree, vel_pred, mass, k, ngb_out, rho_out, div_out,
                                         dhsml_out, rot_out, export_flags)
            else:
                _density_packet_open(np.int64(b), targets, tree, vel_pred, mass, k, ngb_out, rho_out, div_out, dhsml_out,
                                     rot_out, export_flags)

    return kernel


class IterationConfig(NamedTuple):
    """The constants of density()'s final operations and smoothing-length update."""

    des_num_ngb: float
    max_dev: float
    min_gas_hsml: float
    gamma: float
    numdims: int
    ti_current: int
    interval: float


@numba.njit(cache=True)
def finish_targets(targets, p, s, c, hsml_before, redo):
    """density()'s final operations for the local targets (in order) and the new Hsml of the
    particles outside the allowed neighbour range.  redo[k] = 1 for a target that must be done
    again; hsml_before[k] keeps its Hsml before the update (for GADGET-2's MAXITER-10 print).
    Returns 0, or 8188 (no bracket: cannot occur)."""
    consts = np.empty(2, s.density.dtype)  # 1 and NUMDIMS as FLOAT: C's int converts to float here
    consts[0] = 1
    consts[1] = c.numdims
    one, ndim = consts[0], consts[1]
    lo = c.des_num_ngb - c.max_dev
    hi = c.des_num_ngb + c.max_dev
    for kk in range(targets.shape[0]):
        i = targets[kk]
        rho = s.density[i]
        s.dhsml_density_factor[i] = one / (one + s.hsml[i] * s.dhsml_density_factor[i] / (ndim * rho))
        r0, r1, r2 = s.rot[i, 0], s.rot[i, 1], s.rot[i, 2]
        s.curl_vel[i] = math.sqrt(np.float64(r0 * r0 + r1 * r1 + r2 * r2)) / np.float64(rho)
        s.div_vel[i] = s.div_vel[i] / rho
        dt_entr = (c.ti_current - (p.ti_begstep[i] + p.ti_endstep[i]) // 2) * c.interval
        s.pressure[i] = ((np.float64(s.entropy[i]) + np.float64(s.dt_entropy[i]) * dt_entr)
                         * math.pow(np.float64(rho), c.gamma))
        ngb = s.num_ngb[i]
        hsml_before[kk] = s.hsml[i]
        redo[kk] = 0
        if not (ngb < lo or (ngb > hi and s.hsml[i] > 1.01 * c.min_gas_hsml)):
            continue
        left, right = s.left[i], s.right[i]
        if left > 0 and right > 0:
            if right - left < 1.0e-3 * left:
                continue  # bracket closed: accepted as it is
        redo[kk] = 1
        if ngb < lo:
            s.left[i] = max(np.float64(s.hsml[i]), np.float64(left))
        else:
            if right != 0:
                if s.hsml[i] < right:
                    s.right[i] = s.hsml[i]
            else:
                s.right[i] = s.hsml[i]
        left, right = s.left[i], s.right[i]
        if right > 0 and left > 0:
            s.hsml[i] = math.pow(0.5 * (math.pow(np.float64(left), 3.0) + math.pow(np.float64(right), 3.0)),
                                 1.0 / 3)
        else:
            if right == 0 and left == 0:
                return 8188
            newton = p.type[i] == 0 and abs(np.float64(ngb) - c.des_num_ngb) < 0.5 * c.des_num_ngb
            if right == 0 and left > 0:
                if newton:
                    s.hsml[i] = s.hsml[i] * (1 - (np.float64(ngb) - c.des_num_ngb) / np.float64(ndim * ngb)
                                             * np.float64(s.dhsml_density_factor[i]))
                else:
                    s.hsml[i] = s.hsml[i] * 1.26
            if right > 0 and left == 0:
                if newton:
                    s.hsml[i] = s.hsml[i] * (1 - (np.float64(ngb) - c.des_num_ngb) / np.float64(ndim * ngb)
                                             * np.float64(s.dhsml_density_factor[i]))
                else:
                    s.hsml[i] = s.hsml[i] / 1.26
        if s.hsml[i] < c.min_gas_hsml:
            s.hsml[i] = c.min_gas_hsml
    return 0


# --------------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------------

def export_dtype(fdt):
    """GADGET's `struct densdata_in` as sent: position, VelPred, Hsml."""
    return np.dtype([("pos", fdt, (3,)), ("vel", fdt, (3,)), ("hsml", fdt)])


def result_dtype(fdt):
    """GADGET's `struct densdata_out`."""
    return np.dtype([("rho", fdt), ("div", fdt), ("rot", fdt, (3,)), ("dhsml", fdt), ("ngb", fdt)])


class LoopTimes:
    """The timers of one SPH loop (cpu.txt: HydCompWalk, HydCommSumm, HydImbalance)."""

    def __init__(self):
        self.comp = 0.0
        self.comm = 0.0
        self.imbalance = 0.0

    def add_to_cpu(self, run, ensure_ngb=0.0):
        """Add the sums over the ranks (per rank) to cpu.txt's counters (`ensure_ngb`: the time
        of density()'s repeated iterations, EnsureNgb)."""
        sums = run.comm.reduce_sum(np.array([self.comp, self.comm, self.imbalance, ensure_ngb]))
        if run.comm.rank != 0:
            return
        cpu = run.state.cpu
        comp, comm_time, imbalance, ngb_time = sums / run.comm.size
        cpu["HydCompWalk"] += comp
        cpu["HydCommSumm"] += comm_time
        cpu["HydImbalance"] += imbalance
        cpu["EnsureNgb"] += ngb_time


def sph_tree(run):
    """The NgbTree of the current tree and particles."""
    from . import domain, ngb

    box = domain.periodic_box(run) if run.cfg.PERIODIC else (0.0, 0.0, 0.0)
    domain_task = run.domain.domain_task if run.domain is not None else None
    return ngb.ngb_tree(run.tree, run.P, run.SphP.hsml, domain_task, bool(run.cfg.PERIODIC), box)


def density(run) -> None:
    """GADGET-2's `density()`: densities, DhsmlDensityFactor, DivVel, CurlVel and pressure of
    the active gas particles, with the smoothing-length iteration."""
    P, SphP, comm, st = run.P, run.SphP, run.comm, run.state
    n_gas = run.n_gas
    SphP.left[:] = 0
    SphP.right[:] = 0
    active = P.ti_endstep[:n_gas] == st.ti_current
    ntot = int(comm.allreduce_sum(int(np.count_nonzero(active))))
    tree = sph_tree(run)
    kern = sph_kernel(run.cfg, run.params.BoxSize)
    config = IterationConfig(float(run.params.DesNumNgb), float(run.params.MaxNumNgbDeviation),
                             float(st.min_gas_hsml), gamma_of(run.cfg.ISOTHERM_EQS),
                             kern.numdims, int(st.ti_current), float(st.timebase_interval))
    times = LoopTimes()
    iteration = 0
    t_ngb0 = t_ngb1 = 0.0
    while True:
        targets = np.flatnonzero(active).astype(np.int64, copy=False)
        if ntot > 0:
            _evaluate(run, targets, tree, kern, times)
        t0 = time.perf_counter()
        hsml_before = np.zeros(targets.shape[0], SphP.hsml.dtype)
        redo = np.zeros(targets.shape[0], np.uint8)
        status = finish_targets(targets, P.arrays(), run.sph_arrays(), config, hsml_before, redo)
        if status:
            raise EndRun(status, "", collective=False)
        if iteration >= MAXITER - 10:
            _print_unconverged(run, targets[redo == 1], hsml_before[redo == 1])
        active[targets[redo == 0]] = False
        times.comp += time.perf_counter() - t0
        ntot = int(comm.allreduce_sum(int(np.count_nonzero(redo))))
        if ntot == 0:
            t_ngb1 = time.perf_counter()
            break
        if iteration == 0:
            t_ngb0 = time.perf_counter()
        iteration += 1
        print_root(run, "ngb iteration %d: need to repeat for %s particles.\n" % (iteration, d09(ntot)))
        if iteration > MAXITER:
            raise EndRun(1155, "failed to converge in neighbour iteration in density()\n", collective=False)
    times.add_to_cpu(run, (t_ngb1 - t_ngb0) if iteration > 0 else 0.0)


def _evaluate(run, targets, tree, kern, times):
    """One pass over the local targets (walk + export to the other ranks), results stored in
    SphP (NumNgb, Density, DivVel, DhsmlDensityFactor (the raw sum), Rot)."""
    P, SphP, comm = run.P, run.SphP, run.comm
    fdt = SphP.density.dtype
    t0 = time.perf_counter()
    export_flags = np.zeros((targets.shape[0], max(1, comm.size)), np.uint8)
    for rows in target_slices(targets.shape[0]):
        index = targets[rows]
        out = density_sums(index.shape[0], comm.size, fdt, export_flags[rows])
        run_packets(density_kernel(tree.periodic), local_density_targets(P, SphP, index), tree, SphP.vel_pred,
                    P.mass, kern, out)
        SphP.num_ngb[index] = out.ngb
        SphP.density[index] = out.rho
        SphP.div_vel[index] = out.div
        SphP.dhsml_density_factor[index] = out.dhsml
        SphP.rot[index] = out.rot
    times.comp += time.perf_counter() - t0
    if comm.size == 1:
        return

    def make_payload(k):
        local = local_density_targets(P, SphP, targets[k])
        rec = np.zeros(k.shape[0], export_dtype(fdt))
        rec["pos"] = local.pos
        rec["vel"] = local.vel
        rec["hsml"] = local.hsml
        return rec

    def evaluate_imported(records):
        t1 = time.perf_counter()
        imported = DensityTargets(np.ascontiguousarray(records["pos"]), np.ascontiguousarray(records["vel"]),
                                  np.ascontiguousarray(records["hsml"]))
        res = density_sums(records.shape[0], comm.size, fdt)
        run_packets(density_kernel(tree.periodic), imported, tree, SphP.vel_pred, P.mass, kern, res)
        rec = np.zeros(records.shape[0], result_dtype(fdt))
        rec["rho"], rec["div"], rec["rot"], rec["dhsml"], rec["ngb"] = res.rho, res.div, res.rot, res.dhsml, res.ngb
        evaluated[0] += time.perf_counter() - t1
        return rec

    def add_result(k, res):
        i = targets[k]
        SphP.num_ngb[i] = SphP.num_ngb[i] + res["ngb"]
        SphP.density[i] = SphP.density[i] + res["rho"]
        SphP.div_vel[i] = SphP.div_vel[i] + res["div"]
        SphP.dhsml_density_factor[i] = SphP.dhsml_density_factor[i] + res["dhsml"]
        SphP.rot[i] = SphP.rot[i] + res["rot"]

    evaluated = [0.0]
    t0 = time.perf_counter()
    export_rounds(comm, export_flags, run.bunch_sizes.density, make_payload, evaluate_imported, add_result)
    elapsed = time.perf_counter() - t0
    times.comp += evaluated[0]
    times.comm += elapsed - evaluated[0]


def _print_unconverged(run, idx, hsml_before):
    """GADGET-2's diagnostic lines for particles still iterating near MAXITER."""
    P, SphP = run.P, run.SphP
    lines = []
    for i, h in zip(idx, hsml_before):
        left, right = SphP.left[i], SphP.right[i]
        lines.append("i=%d task=%d ID=%d Hsml=%s Left=%s Right=%s Ngbs=%s Right-Left=%s\n   pos=(%s|%s|%s)\n"
                     % (i, run.comm.rank, c_int32(int(P.id[i])), c_g(h), c_g(left), c_g(right),
                        c_g(np.float32(SphP.num_ngb[i])), c_g(right - left), *(c_g(x) for x in P.pos[i])))
    if lines:
        print("".join(lines), end="", flush=True)
