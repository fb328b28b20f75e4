"""The SPH force loop: GADGET-2's `hydra.c` (`hydro_force`, `hydro_evaluate`) (spec:
algorithms.md SPH section; options.md NOVISCOSITYLIMITER, SPH_BND_PARTICLES, ISOTHERM_EQS).

For each active gas particle i, summed over the gas particles j with r_ij < max(h_i, h_j) in
the order of the pairwise tree search (:func:`pygadget2.ngb.packet_pairs`): the pressure force of
the entropy formulation with the correction factors f_i = DhsmlDensityFactor,

    a_i -= m_j [f_i P_i/ρ_i² ∇W(h_i) + f_j P_j/ρ_j² ∇W(h_j) + Π_ij ∇W̄],

the artificial viscosity Π_ij = α/4 · v_sig (-μ_ij) / ρ̄_ij · (F_i + F_j) with the Balsara
switch F = |∇·v| / (|∇·v| + |∇×v| + 0.0001 c/h), the signal velocity v_sig = c_i + c_j - 3 μ_ij
(its maximum is MaxSignalVel, for the Courant step), the viscosity limiter (unless
NOVISCOSITYLIMITER), and the viscous entropy production; at the end
DtEntropy *= (γ-1) / (a²H ρ^(γ-1)), and SPH_BND_PARTICLES (ID 0) get neither.

At several ranks the targets whose search reached another rank are exported through
:func:`pygadget2.comm.export_rounds` (bunches of BunchSizeHydro); the FLOAT partial forces and
entropy rates are added in GADGET-2's order, MaxSignalVel is the maximum.

The pairs of a target are taken ngb.CHUNK at a time, as in the density loop: gathered into
lanes, their terms computed with no branch (the viscosity and its limiter for every lane,
selected where GADGET-2 computes them), and added in the walk's order
(tests/test_sph_kernels.py compares them with hydra.c's loop written out in Python).

Arithmetic as GADGET-2's (`FLOAT` locals for the target's data, sums in double): e.g.
`P/(ρ·ρ)·f` in FLOAT, ρ_i + ρ_j and F_i + F_j in FLOAT, differences of positions and
velocities in FLOAT.
"""

import functools
import math
import time
from typing import NamedTuple

import numba
import numpy as np

from .allvars import gamma_of
from .comm import export_rounds
from .density import LoopTimes, kernel_dw, sph_kernel, sph_tree
from .ngb import (CHUNK, float_lanes7, index_lane, n_packets, packet_neighbours, run_packets, target_slices,
                  within)


class HydroConfig(NamedTuple):
    gamma: float
    gamma_minus1: float
    art_bulk_visc: float
    fac_mu: float
    fac_vsic_fix: float
    hubble_a2: float
    interval: float  # Timebase_interval
    comoving: bool
    limiter: bool  # not NOVISCOSITYLIMITER


class HydroTargets(NamedTuple):
    """Targets of one hydro walk (GADGET's `struct hydrodata_in`): FLOAT arrays, `timestep`
    int32."""

    pos: np.ndarray  # (m, 3)
    vel: np.ndarray  # (m, 3) VelPred
    hsml: np.ndarray
    mass: np.ndarray
    density: np.ndarray
    pressure: np.ndarray
    dhsml: np.ndarray  # DhsmlDensityFactor
    f1: np.ndarray  # the Balsara factor
    timestep: np.ndarray  # Ti_endstep - Ti_begstep


class HydroSums(NamedTuple):
    acc: np.ndarray  # (m, 3) FLOAT
    dt_entropy: np.ndarray  # FLOAT
    max_signal_vel: np.ndarray  # FLOAT
    export_flags: np.ndarray  # (m, NTask) uint8


def hydro_sums(m, ntask, fdt, export_flags=None) -> HydroSums:
    """Zeroed sums of m targets; their export flags `export_flags` (rows of a larger array) or new."""
    flags = np.zeros((m, max(1, ntask)), np.uint8) if export_flags is None else export_flags
    return HydroSums(np.zeros((m, 3), fdt), np.zeros(m, fdt), np.zeros(m, fdt), flags)


def local_hydro_targets(P, SphP, index, f1) -> HydroTargets:
    """The HydroTargets of the local gas particles `index` (their Balsara factors `f1`)."""
    return HydroTargets(P.pos[index], SphP.vel_pred[index], SphP.hsml[index], P.mass[index],
                        SphP.density[index], SphP.pressure[index], SphP.dhsml_density_factor[index], f1,
                        (P.ti_endstep[index] - P.ti_begstep[index]).astype(np.int32))


def hydro_config(run) -> HydroConfig:
    """The comoving factors of `hydro_force()` (all 1 for Newtonian runs)."""
    p = run.params
    gamma = gamma_of(run.cfg.ISOTHERM_EQS)
    gm1 = gamma - 1
    if p.ComovingIntegrationOn:
        a = run.state.time
        hubble_a = p.Omega0 / (a * a * a) + (1 - p.Omega0 - p.OmegaLambda) / (a * a) + p.OmegaLambda
        hubble_a = run.units.Hubble * math.sqrt(hubble_a)
        hubble_a2 = a * a * hubble_a
        fac_mu = math.pow(a, 3 * (gamma - 1) / 2) / a
        fac_vsic_fix = hubble_a * math.pow(a, 3 * gm1)
    else:
        hubble_a2 = fac_mu = fac_vsic_fix = 1.0
    return HydroConfig(gamma, gm1, float(p.ArtBulkViscConst), fac_mu, fac_vsic_fix, hubble_a2,
                       float(run.state.timebase_interval), bool(p.ComovingIntegrationOn),
                       not run.cfg.NOVISCOSITYLIMITER)


class HydroNeighbours(NamedTuple):
    """What hydro_evaluate computes of a neighbour j from j's data alone with a square root or
    a division, once per particle (the same values, in the same arithmetic); 1/h_j, its powers,
    m_j and the step are formed from j's data at each pair (28 bytes a gas particle, not 60)."""

    pressure_term: np.ndarray  # P_j/ρ_j² (formed in FLOAT) · DhsmlDensityFactor_j
    soundspeed: np.ndarray  # c_j = sqrt(γ P_j/ρ_j² ρ_j)
    f2: np.ndarray  # FLOAT: the Balsara factor F_j
    h2: np.ndarray  # h_j² (read for every candidate neighbour)


def hydro_neighbours(n, fdt) -> HydroNeighbours:
    return HydroNeighbours(np.zeros(n), np.zeros(n), np.zeros(n, fdt), np.zeros(n))


@numba.njit(cache=True)
def neighbour_terms(s, c, out):
    """HydroNeighbours of every local gas particle: `P/(ρ·ρ)` in FLOAT, c = sqrt(γ P/ρ² ρ),
    F = |div| / (|div| + curl + 0.0001 c / fac_mu / h) (hydra.c's f2, in this order)."""
    for j in range(out.f2.shape[0]):
        rho = s.density[j]
        por2 = np.float64(s.pressure[j] / (rho * rho))
        cs = math.sqrt(c.gamma * por2 * np.float64(rho))
        d = abs(np.float64(s.div_vel[j]))
        h = np.float64(s.hsml[j])
        out.pressure_term[j] = por2 * np.float64(s.dhsml_density_factor[j])
        out.soundspeed[j] = cs
        out.f2[j] = d / (d + np.float64(s.curl_vel[j]) + 0.0001 * cs / c.fac_mu / h)
        out.h2[j] = h * h


@numba.njit(cache=True)
def local_f1(targets, s, c, out):
    """F1 of the local targets (FLOAT), as hydro_evaluate (mode 0) and the export compute it:
    |div| / (|div| + curl + 0.0001 c / h / fac_mu) with c = sqrt(γ P / ρ)."""
    for k in range(targets.shape[0]):
        i = targets[k]
        cs = math.sqrt(c.gamma * np.float64(s.pressure[i]) / np.float64(s.density[i]))
        d = abs(np.float64(s.div_vel[i]))
        out[k] = d / (d + np.float64(s.curl_vel[i]) + 0.0001 * cs / np.float64(s.hsml[i]) / c.fac_mu)



class HydroLanes(NamedTuple):
    """A chunk of a target's neighbours on the stack (ngb.CHUNK lanes): index, separation and
    velocity difference (double), the pair's FLOAT sums ρ_i + ρ_j, F_i + F_j, m_i + m_j (in
    double), the pair's step max(Δt_i, Δt_j)·Timebase_interval, the neighbour's HydroNeighbours
    values, and the terms of the sums."""

    j: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dz: np.ndarray
    dvx: np.ndarray
    dvy: np.ndarray
    dvz: np.ndarray
    rho_sum: np.ndarray
    f_sum: np.ndarray
    mass_sum: np.ndarray
    dt: np.ndarray
    h2: np.ndarray
    hinv: np.ndarray
    hinv4: np.ndarray
    soundspeed: np.ndarray
    mass: np.ndarray
    pressure_term: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    az: np.ndarray
    dt_entropy: np.ndarray
    vsig: np.ndarray


@numba.njit(cache=True, inline="always")
def _hydro_lanes():
    """HydroLanes on the caller's stack (inlined: the buffers must be the caller's own)."""
    return HydroLanes(index_lane(), *float_lanes7(), *float_lanes7(), *float_lanes7())


@numba.njit(cache=True, inline="always")
def _gather_neighbours(live, targets, q, p, s, nb, k, c, lane):
    """What the terms of target q read of each of the `live` neighbours, in GADGET-2's FLOAT
    or double arithmetic (a difference or sum of two FLOATs is formed in FLOAT).  The pair's
    step: max(Δt_i, Δt_j)·interval = max(Δt_i·interval, Δt_j·interval) for interval > 0."""
    vx = targets.vel[q, 0]
    vy = targets.vel[q, 1]
    vz = targets.vel[q, 2]
    rho = targets.density[q]
    f1 = targets.f1[q]
    mass = targets.mass[q]
    timestep = targets.timestep[q]
    for n in range(live):
        j = np.uint64(lane.j[n])
        lane.dvx[n] = np.float64(vx - s.vel_pred[j, 0])
        lane.dvy[n] = np.float64(vy - s.vel_pred[j, 1])
        lane.dvz[n] = np.float64(vz - s.vel_pred[j, 2])
        lane.rho_sum[n] = np.float64(rho + s.density[j])
        lane.f_sum[n] = np.float64(f1 + nb.f2[j])
        lane.mass_sum[n] = np.float64(mass + p.mass[j])
        timestep_j = np.int64(p.ti_endstep[j]) - np.int64(p.ti_begstep[j])
        lane.dt[n] = max(timestep, timestep_j) * c.interval if c.limiter else 0.0
        lane.h2[n] = nb.h2[j]
        hinv = 1.0 / np.float64(s.hsml[j])
        lane.hinv[n] = hinv
        lane.hinv4[n] = _hinv4(hinv, k)
        lane.soundspeed[n] = nb.soundspeed[j]
        lane.mass[n] = np.float64(p.mass[j])
        lane.pressure_term[n] = nb.pressure_term[j]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _hydro_terms(live, h_i2, hinv_i, hinv4_i, soundspeed_i, p_over_rho2_i, k, c, lane):
    """hydro_evaluate's terms of each of the `live` lanes (r > 0, within h_i or h_j), in its
    arithmetic, with no branch: what GADGET-2 computes only for approaching pairs (vdotr2 < 0)
    or under the limiter's conditions is computed for every lane and selected.  lane.vsig is
    the pair's candidate for MaxSignalVel: c_i + c_j, or v_sig where that is larger."""
    for n in range(live):
        dx = lane.dx[n]
        dy = lane.dy[n]
        dz = lane.dz[n]
        r2 = dx * dx + dy * dy + dz * dz
        r = math.sqrt(r2)
        vdotr = dx * lane.dvx[n] + dy * lane.dvy[n] + dz * lane.dvz[n]
        vdotr2 = vdotr + c.hubble_a2 * r2 if c.comoving else vdotr
        dwk_i = kernel_dw(r * hinv_i, hinv4_i, k) if r2 < h_i2 else 0.0
        dwk_j = kernel_dw(r * lane.hinv[n], lane.hinv4[n], k) if r2 < lane.h2[n] else 0.0
        signal = soundspeed_i + lane.soundspeed[n]
        approaching = vdotr2 < 0
        mu_ij = c.fac_mu * vdotr2 / r  # negative where approaching
        vsig = signal - 3 * mu_ij
        lane.vsig[n] = vsig if approaching & (vsig > signal) else signal
        rho_ij = 0.5 * lane.rho_sum[n]
        visc = 0.25 * c.art_bulk_visc * vsig * (-mu_ij) / rho_ij * lane.f_sum[n]
        if c.limiter:  # the viscous acceleration must not reverse the approach in one step
            dt = lane.dt[n]
            limit = 0.5 * c.fac_vsic_fix * vdotr2 / (0.5 * lane.mass_sum[n] * (dwk_i + dwk_j) * r * dt)
            if (dt > 0) & ((dwk_i + dwk_j) < 0) & (not visc < limit):
                visc = limit
        visc = visc if approaching else 0.0
        mass_j = lane.mass[n]
        hfc_visc = 0.5 * mass_j * visc * (dwk_i + dwk_j) / r
        hfc = hfc_visc + mass_j * (p_over_rho2_i * dwk_i + lane.pressure_term[n] * dwk_j) / r
        lane.ax[n] = hfc * dx
        lane.ay[n] = hfc * dy
        lane.az[n] = hfc * dz
        lane.dt_entropy[n] = 0.5 * hfc_visc * vdotr2


@functools.lru_cache(maxsize=None)
def hydro_kernel(periodic):
    """The compiled hydro walk for PERIODIC on or off (made on first use, cached on disk)."""
    return _make_hydro_kernel(bool(periodic))


def _hydro_packet_maker(periodic):
    """The per-packet loop for PERIODIC on or off (a compile-time constant of the closure,
    which captures nothing else, so that numba's disk cache finds it again)."""

    @numba.njit(cache=True, error_model="numpy")
    def packet_sums(b, targets, tree, p, s, nb, k, c, acc_out, dt_entropy_out, max_signal_vel_out, export_flags):
        """hydro_evaluate for packet b of the targets, in the form of density's packet loop:
        the pairs within max(h_i, h_j) into stack lanes (`_gather_neighbours`), their terms
        (`_hydro_terms`), summed in the walk's order."""
        tpos = targets.pos
        q0, m, lists, counts = packet_neighbours(tree, tpos, targets.hsml, b, export_flags, periodic, True)
        lane = _hydro_lanes()
        for i in range(m):
            q = q0 + i
            h_i = targets.hsml[q]
            rho = targets.density[q]
            pressure = targets.pressure[q]
            soundspeed_i = math.sqrt(c.gamma * np.float64(pressure) / np.float64(rho))
            p_over_rho2_i = np.float64(pressure / (rho * rho) * targets.dhsml[q])
            h_i2 = np.float64(h_i * h_i)
            hinv_i = 1.0 / np.float64(h_i)
            hinv4_i = _hinv4(hinv_i, k)
            ax = 0.0
            ay = 0.0
            az = 0.0
            dt_entropy = 0.0
            max_signal_vel = 0.0
            for n0 in range(0, counts[i], CHUNK):
                live = within(lists[i, n0:min(counts[i], n0 + CHUNK)], tpos[q], h_i2, nb.h2, True, tree,
                              periodic, lane)
                _gather_neighbours(live, targets, q, p, s, nb, k, c, lane)
                _hydro_terms(live, h_i2, hinv_i, hinv4_i, soundspeed_i, p_over_rho2_i, k, c, lane)
                for n in range(live):  # in the walk's order
                    ax -= lane.ax[n]
                    ay -= lane.ay[n]
                    az -= lane.az[n]
                    dt_entropy += lane.dt_entropy[n]
                    if lane.vsig[n] > max_signal_vel:
                        max_signal_vel = lane.vsig[n]
            acc_out[q, 0] = ax
            acc_out[q, 1] = ay
            acc_out[q, 2] = az
            dt_entropy_out[q] = dt_entropy
            max_signal_vel_out[q] = max_signal_vel

    return packet_sums


# module globals: a kernel that captured them in its closure would not be cached
_hydro_packet_open = _hydro_packet_maker(False)
_hydro_packet_periodic = _hydro_packet_maker(True)


def _make_hydro_kernel(periodic):
    """`periodic` is a compile-time constant of the closure (it captures nothing else)."""

    @numba.njit(cache=True, parallel=True)
    def kernel(targets, tree, p, s, nb, k, c, out):
        """`hydro_evaluate` for every target (independent: the same bits at any thread count);
        `tree` an ngb.NgbTree, `p` / `s` the particle and SPH bundles of the local particles,
        `nb` their HydroNeighbours, `k` the SphKernel, `c` the HydroConfig."""
        acc_out = out.acc  # one by one, outside the prange loop (see density_kernel)
        dt_entropy_out = out.dt_entropy
        max_signal_vel_out = out.max_signal_vel
        export_flags = out.export_flags
        # (the packet index as int64: the parallel loop's own index is unsigned, and the
        # packet loop would be compiled a second time for it)
        for b in numba.prange(n_packets(targets.pos.shape[0])):
            if periodic:
                _hydro_packet_periodic(np.int64(b), targets, tree, p, s, nb, k, c, acc_out, dt_entropy_out, max_signal_vel_out,
                                       export_flags)
            else:
                _hydro_packet_open(np.int64(b), targets, tree, p, s, nb, k, c, acc_out, dt_entropy_out, max_signal_vel_out,
                                   export_flags)

    return kernel


@numba.njit(cache=True, inline="always")
def _hinv4(hinv, k):
    """1/h^4 (TWODIMS: 1/(h^3 boxSize_Z))."""
    if k.twodims:
        return hinv * hinv * hinv / k.box_z
    return hinv * hinv * hinv * hinv


@numba.njit(cache=True)
def finish_targets(targets, ids, s, c, sph_bnd):
    """hydro_force()'s final operation: DtEntropy *= (γ-1) / (a²H ρ^(γ-1)); SPH_BND_PARTICLES
    (ID 0) get no entropy change and no hydro force."""
    for k in range(targets.shape[0]):
        i = targets[k]
        s.dt_entropy[i] = s.dt_entropy[i] * (c.gamma_minus1 / (c.hubble_a2 * math.pow(np.float64(s.density[i]),
                                                                                    c.gamma_minus1)))
        if sph_bnd and ids[i] == 0:
            s.dt_entropy[i] = 0
            s.hydro_accel[i, 0] = 0
            s.hydro_accel[i, 1] = 0
            s.hydro_accel[i, 2] = 0


# --------------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------------

def export_dtype(fdt):
    """GADGET's `struct hydrodata_in` as sent."""
    return np.dtype([("pos", fdt, (3,)), ("vel", fdt, (3,)), ("hsml", fdt), ("mass", fdt), ("density", fdt),
                     ("pressure", fdt), ("f1", fdt), ("dhsml", fdt), ("timestep", np.int32)])


def result_dtype(fdt):
    """GADGET's `struct hydrodata_out`."""
    return np.dtype([("acc", fdt, (3,)), ("dt_entropy", fdt), ("max_signal_vel", fdt)])


def neighbour_data(run, config) -> HydroNeighbours:
    nb = hydro_neighbours(run.n_gas, run.SphP.density.dtype)
    neighbour_terms(run.sph_arrays(), config, nb)
    return nb


def hydro_force(run) -> None:
    """GADGET-2's `hydro_force()`: HydroAccel, DtEntropy and MaxSignalVel of the active gas."""
    P, SphP, comm, st = run.P, run.SphP, run.comm, run.state
    n_gas = run.n_gas
    fdt = SphP.density.dtype
    config = hydro_config(run)
    kern = sph_kernel(run.cfg, run.params.BoxSize)
    tree = sph_tree(run)
    times = LoopTimes()
    t0 = time.perf_counter()
    targets = np.flatnonzero(P.ti_endstep[:n_gas] == st.ti_current).astype(np.int64, copy=False)
    ntot = int(comm.allreduce_sum(int(targets.size)))
    sph = run.sph_arrays()
    parts = P.arrays()
    f1 = np.zeros(targets.shape[0], fdt)
    local_f1(targets, sph, config, f1)
    nb = neighbour_data(run, config)
    export_flags = np.zeros((targets.shape[0], max(1, comm.size)), np.uint8)
    for rows in target_slices(targets.shape[0] if ntot > 0 else 0):
        index = targets[rows]
        out = hydro_sums(index.shape[0], comm.size, fdt, export_flags[rows])
        local = local_hydro_targets(P, SphP, index, f1[rows])
        run_packets(hydro_kernel(tree.periodic), local, tree, parts, sph, nb, kern, config, out)
        SphP.hydro_accel[index] = out.acc
        SphP.dt_entropy[index] = out.dt_entropy
        SphP.max_signal_vel[index] = out.max_signal_vel
    times.comp += time.perf_counter() - t0
    if comm.size > 1 and ntot > 0:
        _exchange(run, targets, f1, export_flags, tree, parts, sph, nb, kern, config, times)
    t0 = time.perf_counter()
    finish_targets(targets, P.id, sph, config, bool(run.cfg.SPH_BND_PARTICLES))
    times.comp += time.perf_counter() - t0
    times.add_to_cpu(run)


def _exchange(run, targets, f1, export_flags, tree, parts, sph, nb, kern, config, times):
    """The export/import rounds of hydro_force() and the sums of the partial results."""
    comm, SphP = run.comm, run.SphP
    fdt = SphP.density.dtype

    def make_payload(k):
        local = local_hydro_targets(run.P, SphP, targets[k], f1[k])
        rec = np.zeros(k.shape[0], export_dtype(fdt))
        for name in HydroTargets._fields:
            rec[name] = getattr(local, name)
        return rec

    def evaluate_imported(records):
        t1 = time.perf_counter()
        imported = HydroTargets(*(np.ascontiguousarray(records[name]) for name in HydroTargets._fields))
        res = hydro_sums(records.shape[0], comm.size, fdt)
        run_packets(hydro_kernel(tree.periodic), imported, tree, parts, sph, nb, kern, config, res)
        rec = np.zeros(records.shape[0], result_dtype(fdt))
        rec["acc"], rec["dt_entropy"], rec["max_signal_vel"] = res.acc, res.dt_entropy, res.max_signal_vel
        evaluated[0] += time.perf_counter() - t1
        return rec

    def add_result(k, res):
        i = targets[k]
        SphP.hydro_accel[i] = SphP.hydro_accel[i] + res["acc"]
        SphP.dt_entropy[i] = SphP.dt_entropy[i] + res["dt_entropy"]
        SphP.max_signal_vel[i] = np.maximum(SphP.max_signal_vel[i], res["max_signal_vel"])

    evaluated = [0.0]
    t0 = time.perf_counter()
    export_rounds(comm, export_flags, run.bunch_sizes.hydro, make_payload, evaluate_imported, add_result)
    elapsed = time.perf_counter() - t0
    times.comp += evaluated[0]
    times.comm += elapsed - evaluated[0]
