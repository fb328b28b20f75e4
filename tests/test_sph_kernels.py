"""SPH kernels (pygadget2/density.py, hydra.py, ngb.py): the spline kernel against its analytic
form, the packet tree walk against GADGET-2's per-target walk written out in Python, and the
same bits at any thread count."""

import contextlib
import io
import math

import numba
import numpy as np
import pytest

from configs import full_config
from pygadget2 import density, hydra, ngb
from pygadget2.forcetree import C0, LEN, NEXTNODE, SIBLING
from sph_runs import gas_run


def spline(u):
    """The cubic spline of Monaghan & Lattanzio, W(u)·h^3, and dW/du·h^3 (3D)."""
    if u < 0.5:
        return 8 / math.pi * (1 - 6 * u * u + 6 * u ** 3), 8 / math.pi * (-12 * u + 18 * u * u)
    return 8 / math.pi * 2 * (1 - u) ** 3, -8 / math.pi * 6 * (1 - u) ** 2


@pytest.mark.parametrize("twodims", [False, True])
def test_kernel_is_normalised(twodims):
    k = density.sph_kernel(full_config(TWODIMS=True, PERIODIC=True) if twodims else full_config(), boxsize=2.0)
    h = 0.7
    hinv = 1 / h
    hinv3 = hinv * hinv / k.box_z if twodims else hinv ** 3
    r = (np.arange(200000) + 0.5) / 200000 * h
    w = np.array([density.kernel_w_dw(x * hinv, hinv3, hinv3 * hinv, k)[0] for x in r])
    if twodims:  # W·boxSize_Z is the 2D kernel
        integral = np.sum(w * k.box_z * 2 * np.pi * r) * (h / r.size)
    else:
        integral = np.sum(w * 4 * np.pi * r * r) * (h / r.size)
    assert abs(integral - 1) < 1e-9


def test_kernel_and_gradient_match_the_analytic_spline():
    k = density.sph_kernel(full_config())
    h = 1.3
    hinv = 1 / h
    for u in np.linspace(0.0, 0.999, 101):
        w, dw = density.kernel_w_dw(u, hinv ** 3, hinv ** 4, k)
        w_ref, dw_ref = spline(u)
        assert w == pytest.approx(w_ref * hinv ** 3, rel=1e-11, abs=1e-14)
        assert dw == pytest.approx(dw_ref * hinv ** 4, rel=1e-11, abs=1e-14)
        assert density.kernel_dw(u, hinv ** 4, k) == dw  # hydra.c's expression: the same numbers
    # the gradient is the derivative of the kernel
    for u in (0.1, 0.3, 0.49, 0.51, 0.8):
        eps = 1e-6
        numeric = (density.kernel_w_dw(u + eps, 1.0, 1.0, k)[0] - density.kernel_w_dw(u - eps, 1.0, 1.0, k)[0]) / (2 * eps)
        assert density.kernel_w_dw(u, 1.0, 1.0, k)[1] == pytest.approx(numeric, rel=1e-6)


# --------------------------------------------------------------------------------------------
# the packet walk is each target's own GADGET-2 walk
# --------------------------------------------------------------------------------------------

def reference_walk(t, c, h, pairs):
    """GADGET-2's ngb_treefind_variable / ngb_treefind_pairs for one target, written out in
    Python with numpy float32 / float64 scalars (the arithmetic of ngb.c)."""
    f32 = np.float32
    c = c.astype(f32)
    h = f32(h)
    smin, smax = c - h, c + h
    found = []
    no = t.npart
    while no >= 0:
        if no < t.npart:
            p = no
            no = t.nextnode[p]
            if t.ptype[p] > 0:
                continue
            hdiff = max(t.hsml[p] - h, f32(0)) if pairs else f32(0)
            if t.periodic:
                d = [ngb.nearest(np.float64(t.pos[p, i] - c[i]), t.box[i], t.boxhalf[i]) for i in range(3)]
                if any(x < -(h + hdiff) or x > h + hdiff for x in d):
                    continue
            elif any(t.pos[p, i] < smin[i] - hdiff or t.pos[p, i] > smax[i] + hdiff for i in range(3)):
                continue
            found.append(p)
            continue
        k = no - t.npart
        hdiff = max(t.hmax[k] - h, f32(0)) if pairs else f32(0)
        no = t.ni[k, SIBLING]
        half = 0.5 * np.float64(t.nf[k, LEN])
        centre = [np.float64(t.nf[k, C0 + i]) for i in range(3)]
        if t.periodic:
            d = [ngb.nearest(np.float64(t.nf[k, C0 + i] - c[i]), t.box[i], t.boxhalf[i]) for i in range(3)]
            if any(x + half < -(h + hdiff) or x - half > h + hdiff for x in d):
                continue
        elif any(centre[i] + half < smin[i] - hdiff or centre[i] - half > smax[i] + hdiff for i in range(3)):
            continue
        no = t.ni[k, NEXTNODE]
    return found


@numba.njit(cache=True)
def packet_lists(t, tpos, th, pairs, periodic):
    """Every target's list from the packet walks, concatenated, and the list lengths."""
    nt = tpos.shape[0]
    flags = np.zeros((nt, 1), np.uint8)
    counts_all = np.zeros(nt, np.int64)
    found = np.zeros(0, np.int64)
    for q0 in range(0, nt, ngb.PACKET):
        m = min(ngb.PACKET, nt - q0)
        room = 4  # small: the lists must grow
        if pairs and periodic:
            lists, counts = ngb.packet_pairs_periodic(t, tpos, th, q0, m, flags, room)
        elif pairs:
            lists, counts = ngb.packet_pairs(t, tpos, th, q0, m, flags, room)
        elif periodic:
            lists, counts = ngb.packet_in_box_periodic(t, tpos, th, q0, m, flags, room)
        else:
            lists, counts = ngb.packet_in_box(t, tpos, th, q0, m, flags, room)
        for i in range(m):
            counts_all[q0 + i] = counts[i]
            found = np.concatenate((found, lists[i, :counts[i]].astype(np.int64)))
    return found, counts_all


@pytest.fixture(scope="module")
def clouds():
    """Gas runs on a clumpy random cloud, open and periodic, with widely varying Hsml."""
    rng = np.random.default_rng(7)
    pos = np.concatenate([rng.normal(0.5, 0.05, (150, 3)), rng.uniform(0.0, 1.0, (250, 3))]) % 1.0
    runs = {}
    with contextlib.redirect_stdout(io.StringIO()):
        for periodic in (False, True):
            flags = {"PERIODIC": True} if periodic else {}
            run = gas_run(pos.astype(np.float32), flags=flags, BoxSize=1.0, DesNumNgb=20, MaxNumNgbDeviation=2)
            run.SphP.hsml[::7] *= 6  # some searches hold most of the cloud (lists grow past 4)
            from pygadget2 import forcetree

            forcetree.update_hmax_all(run.tree, run.SphP.hsml, run.comm)
            runs[periodic] = run
    return runs


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("pairs", [False, True])
def test_packet_walk_gives_each_target_its_own_walk(clouds, periodic, pairs):
    run = clouds[periodic]
    t = density.sph_tree(run)
    assert t.periodic == periodic
    # targets: the local gas, and some points that are not particles (imported targets)
    extra = np.random.default_rng(3).uniform(-0.1, 1.1, (40, 3)).astype(np.float32)
    tpos = np.concatenate([run.P.pos, extra])
    th = np.concatenate([run.SphP.hsml, np.full(40, 0.2, np.float32)])
    found, counts = packet_lists(t, tpos, th, pairs, periodic)
    offsets = np.concatenate(([0], np.cumsum(counts)))
    for q in range(tpos.shape[0]):
        ref = reference_walk(t, tpos[q], th[q], pairs)
        assert found[offsets[q]:offsets[q + 1]].tolist() == ref, q
    assert counts.max() > 100


def test_same_bits_at_any_thread_count(clouds):
    run = clouds[False]
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has only one thread")
    t = density.sph_tree(run)
    S, P = run.SphP, run.P
    k = density.sph_kernel(run.cfg)
    config = hydra.hydro_config(run)
    nb = hydra.neighbour_data(run, config)
    targets = density.DensityTargets(P.pos, S.vel_pred, S.hsml)
    f1 = np.zeros(S.n, np.float32)
    hydra.local_f1(np.arange(S.n), S.arrays(), config, f1)
    htargets = hydra.HydroTargets(P.pos, S.vel_pred, S.hsml, P.mass, S.density, S.pressure,
                                  S.dhsml_density_factor, f1, np.zeros(S.n, np.int32))
    results = []
    old = numba.get_num_threads()
    try:
        for threads in (1, min(4, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            d = density.density_sums(S.n, 1, np.float32)
            density.density_kernel(False)(targets, t, S.vel_pred, P.mass, k, d)
            h = hydra.hydro_sums(S.n, 1, np.float32)
            hydra.hydro_kernel(False)(htargets, t, P.arrays(), S.arrays(), nb, k, config, h)
            results.append([a.tobytes() for a in d[:5]] + [a.tobytes() for a in h[:3]])
    finally:
        numba.set_num_threads(old)
    assert results[0] == results[1]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_node_edges_in_float_answer_as_the_double_tests(dtype):
    """node_extent stores centre -/+ 0.5 len rounded outwards in FLOAT; for every FLOAT v,
    `lower > v` and `upper < v` must then answer as GADGET-2's double comparisons, also for v
    one FLOAT step either side of the edges."""
    from pygadget2.forcetree import C0, LEN

    rng = np.random.default_rng(11)
    n = 20000
    nf = np.zeros((n, 8), dtype)
    nf[:, C0:C0 + 3] = rng.normal(0, 100, (n, 3))
    nf[:, LEN] = np.where(rng.uniform(size=n) < 0.1, 0, rng.uniform(0, 10, n))
    out = np.empty((n, 6), dtype)
    ngb.node_extent(nf, n, out)
    half = 0.5 * nf[:, LEN].astype(np.float64)
    for d in range(3):
        lower = nf[:, C0 + d].astype(np.float64) - half
        upper = nf[:, C0 + d].astype(np.float64) + half
        near_lower = lower.astype(dtype)
        near_upper = upper.astype(dtype)
        for v in (near_lower, near_upper, np.nextafter(near_lower, dtype(np.inf)),
                  np.nextafter(near_lower, dtype(-np.inf)), np.nextafter(near_upper, dtype(np.inf)),
                  np.nextafter(near_upper, dtype(-np.inf)), nf[:, C0 + d]):
            assert np.array_equal(lower > v.astype(np.float64), out[:, 2 * d] > v)
            assert np.array_equal(upper < v.astype(np.float64), out[:, 2 * d + 1] < v)
    if dtype == np.float32:  # the rounding did happen for some edges
        assert np.any(out[:, 0].astype(np.float64) != nf[:, C0].astype(np.float64) - half)


# --------------------------------------------------------------------------------------------
# the chunked, four-lanes-at-a-time loops give GADGET-2's per-pair loops, bit for bit
# --------------------------------------------------------------------------------------------

def reference_density(t, lists, tpos, tvel, th, vel_pred, mass, k):
    """density_evaluate for each target over its walk's list, written out in Python with numpy
    float32 scalars where density.c's operands are FLOAT and Python floats (double) elsewhere:
    (ngb, rho, div, dhsml, rot) as FLOAT rows."""
    f64 = np.float64
    out = []
    for q, found in enumerate(lists):
        h = f64(th[q])
        h2, hinv = h * h, 1.0 / h
        hinv3 = hinv * hinv * hinv
        hinv4 = hinv3 * hinv
        rho = divv = rot0 = rot1 = rot2 = numngb = dhsml = 0.0
        for j in found:
            d = [f64(tpos[q, i] - t.pos[j, i]) for i in range(3)]
            if t.periodic:
                d = [ngb.nearest(d[i], t.box[i], t.boxhalf[i]) for i in range(3)]
            dx, dy, dz = d
            r2 = dx * dx + dy * dy + dz * dz
            if not r2 < h2:
                continue
            r = math.sqrt(r2)
            u = r * hinv
            if u < 0.5:
                wk = hinv3 * (k.c1 + k.c2 * (u - 1) * u * u)
                dwk = hinv4 * u * (k.c3 * u - k.c4)
            else:
                wk = hinv3 * k.c5 * (1.0 - u) * (1.0 - u) * (1.0 - u)
                dwk = hinv4 * k.c6 * (1.0 - u) * (1.0 - u)
            mass_j = f64(mass[j])
            rho += mass_j * wk
            numngb += k.norm * wk / hinv3
            dhsml += -mass_j * (3 * hinv * wk + u * dwk)
            if r > 0:
                fac = mass_j * dwk / r
                dvx, dvy, dvz = (f64(tvel[q, i] - vel_pred[j, i]) for i in range(3))
                divv -= fac * (dx * dvx + dy * dvy + dz * dvz)
                rot0 += fac * (dz * dvy - dy * dvz)
                rot1 += fac * (dx * dvz - dz * dvx)
                rot2 += fac * (dy * dvx - dx * dvy)
        out.append(np.array([numngb, rho, divv, dhsml, rot0, rot1, rot2], np.float32))
    return np.array(out)


def reference_hydro(t, lists, tg, p_mass, vel_pred, density_j, hsml_j, steps_j, nb, k, c, seen):
    """hydro_evaluate for each target over its pairwise walk's list, written out in Python as
    hydra.c (FLOAT operands in numpy float32): (acc, dt_entropy, max_signal_vel) as FLOAT rows.
    Of the neighbours' terms only P/ρ²·f, c and F come from `nb`: 1/h_j, 1/h_j^4, m_j and the
    step from their data (`hsml_j`, `steps_j`).  `seen` counts the approaching pairs and the
    pairs the viscosity limiter caps."""
    f64 = np.float64
    out = []
    for q, found in enumerate(lists):
        rho, pressure, mass = tg.density[q], tg.pressure[q], tg.mass[q]
        soundspeed_i = math.sqrt(c.gamma * f64(pressure) / f64(rho))
        p_over_rho2_i = f64(pressure / (rho * rho) * tg.dhsml[q])
        h_i2 = f64(tg.hsml[q] * tg.hsml[q])
        hinv_i = 1.0 / f64(tg.hsml[q])
        hinv4_i = hinv_i * hinv_i * hinv_i * hinv_i
        ax = ay = az = dt_entropy = max_signal_vel = 0.0
        for j in found:
            d = [f64(tg.pos[q, i] - t.pos[j, i]) for i in range(3)]
            if t.periodic:
                d = [ngb.nearest(d[i], t.box[i], t.boxhalf[i]) for i in range(3)]
            dx, dy, dz = d
            r2 = dx * dx + dy * dy + dz * dz
            if not (r2 < h_i2 or r2 < nb.h2[j]):
                continue
            r = math.sqrt(r2)
            if not r > 0:
                continue
            dvx, dvy, dvz = (f64(tg.vel[q, i] - vel_pred[j, i]) for i in range(3))
            vdotr2 = dx * dvx + dy * dvy + dz * dvz
            if c.comoving:
                vdotr2 = vdotr2 + c.hubble_a2 * r2
            dwk_i = density.kernel_dw(r * hinv_i, hinv4_i, k) if r2 < h_i2 else 0.0
            hinv_j = 1.0 / f64(hsml_j[j])
            dwk_j = density.kernel_dw(r * hinv_j, hinv_j * hinv_j * hinv_j * hinv_j, k) if r2 < nb.h2[j] else 0.0
            if soundspeed_i + nb.soundspeed[j] > max_signal_vel:
                max_signal_vel = soundspeed_i + nb.soundspeed[j]
            visc = 0.0
            if vdotr2 < 0:
                seen["approaching"] += 1
                mu_ij = c.fac_mu * vdotr2 / r
                vsig = soundspeed_i + nb.soundspeed[j] - 3 * mu_ij
                if vsig > max_signal_vel:
                    max_signal_vel = vsig
                rho_ij = 0.5 * f64(rho + density_j[j])
                visc = 0.25 * c.art_bulk_visc * vsig * (-mu_ij) / rho_ij * f64(tg.f1[q] + nb.f2[j])
                if c.limiter:
                    dt = max(int(tg.timestep[q]), int(steps_j[j])) * c.interval
                    if dt > 0 and (dwk_i + dwk_j) < 0:
                        limit = 0.5 * c.fac_vsic_fix * vdotr2 / (0.5 * f64(mass + p_mass[j]) * (dwk_i + dwk_j) * r * dt)
                        if not visc < limit:
                            visc = limit
                            seen["limited"] += 1
            hfc_visc = 0.5 * f64(p_mass[j]) * visc * (dwk_i + dwk_j) / r
            hfc = hfc_visc + f64(p_mass[j]) * (p_over_rho2_i * dwk_i + nb.pressure_term[j] * dwk_j) / r
            ax -= hfc * dx
            ay -= hfc * dy
            az -= hfc * dz
            dt_entropy += 0.5 * hfc_visc * vdotr2
        out.append(np.array([ax, ay, az, dt_entropy, max_signal_vel], np.float32))
    return np.array(out)


def _kernel_targets(run):
    """Targets: the local gas (each pairs with itself at r = 0) and points that are not
    particles, two of them exactly on particles (imported targets); random velocities."""
    rng = np.random.default_rng(17)
    n = run.SphP.n
    extra = np.concatenate([rng.uniform(-0.1, 1.1, (20, 3)), run.P.pos[[3, 50]]]).astype(np.float32)
    tpos = np.concatenate([run.P.pos[:n], extra])
    th = np.concatenate([run.SphP.hsml, np.full(extra.shape[0], 0.15, np.float32)])
    tvel = rng.normal(0, 1, tpos.shape).astype(np.float32)
    vel_pred = rng.normal(0, 1, (n, 3)).astype(np.float32)
    return tpos, th, tvel, vel_pred


@pytest.mark.parametrize("periodic", [False, True])
def test_density_loop_gives_gadgets_pair_loop_bits(clouds, periodic):
    run = clouds[periodic]
    t = density.sph_tree(run)
    k = density.sph_kernel(run.cfg)
    tpos, th, tvel, vel_pred = _kernel_targets(run)
    lists = [reference_walk(t, tpos[q], th[q], False) for q in range(tpos.shape[0])]
    out = density.density_sums(tpos.shape[0], 1, np.float32)
    density.density_kernel(periodic)(density.DensityTargets(tpos, tvel, th), t, vel_pred, run.P.mass, k, out)
    got = np.column_stack([out.ngb, out.rho, out.div, out.dhsml, out.rot])
    ref = reference_density(t, lists, tpos, tvel, th, vel_pred, run.P.mass, k)
    assert max(len(x) for x in lists) > ngb.CHUNK  # lists longer than a chunk of lanes
    assert np.count_nonzero(got[:, 2]) > 0.9 * got.shape[0]
    assert got.tobytes() == ref.tobytes()


@pytest.mark.parametrize("periodic, comoving, limiter", [(False, False, True), (False, True, False),
                                                         (True, True, True)])
def test_hydro_loop_gives_gadgets_pair_loop_bits(clouds, periodic, comoving, limiter):
    run = clouds[periodic]
    S, P = run.SphP, run.P
    t = density.sph_tree(run)
    k = density.sph_kernel(run.cfg)
    config = hydra.hydro_config(run)._replace(interval=0.02, comoving=comoving, limiter=limiter)
    if comoving:
        config = config._replace(hubble_a2=0.7, fac_mu=0.9, fac_vsic_fix=1.3)
    tpos, th, tvel, vel_pred = _kernel_targets(run)
    rng = np.random.default_rng(23)
    # Balsara factors and steps drawn at random (at rest, the run's are 0: no viscosity)
    nb = hydra.neighbour_data(run, config)._replace(f2=rng.uniform(0, 1, S.n).astype(np.float32))
    steps = rng.integers(0, 60, S.n).astype(np.int32)
    parts = P.arrays()._replace(ti_begstep=np.full(P.n, 7, np.int32), ti_endstep=np.full(P.n, 7, np.int32))
    parts.ti_endstep[:S.n] += steps
    m = tpos.shape[0]
    pick = np.concatenate([np.arange(S.n), rng.integers(0, S.n, m - S.n)])  # the extra targets' data
    f1 = rng.uniform(0, 1, m).astype(np.float32)
    tg = hydra.HydroTargets(tpos, tvel, th, P.mass[pick], S.density[pick], S.pressure[pick],
                            S.dhsml_density_factor[pick], f1, rng.integers(0, 60, m).astype(np.int32))
    out = hydra.hydro_sums(m, 1, np.float32)
    sph = S.arrays()._replace(vel_pred=vel_pred)
    hydra.hydro_kernel(periodic)(tg, t, parts, sph, nb, k, config, out)
    lists = [reference_walk(t, tpos[q], th[q], True) for q in range(m)]
    seen = {"approaching": 0, "limited": 0}
    ref = reference_hydro(t, lists, tg, P.mass, vel_pred, S.density, S.hsml, steps, nb, k, config, seen)
    got = np.column_stack([out.acc, out.dt_entropy, out.max_signal_vel])
    assert seen["approaching"] > 1000 and (seen["limited"] > 10) == limiter
    assert got.tobytes() == ref.tobytes()


_SECOND_PROCESS = """
import sys
sys.path.insert(0, {tests!r})
import numpy as np
from pygadget2 import density, hydra
from sph_runs import gas_run, hydro_forces
pos = np.random.default_rng(1).uniform(0, 1, (300, 3)).astype(np.float32)
run = gas_run(pos, DesNumNgb=20, MaxNumNgbDeviation=2)
hydro_forces(run)
kernels = [density.density_kernel(False), hydra.hydro_kernel(False)]  # (the packet loops are in their code)
print(sum(sum(k.stats.cache_misses.values()) for k in kernels), sum(sum(k.stats.cache_hits.values()) for k in kernels))
"""


def test_sph_kernels_are_loaded_from_the_disk_cache_by_the_next_process():
    """The density and hydro kernels (and the per-packet loops they call) compile once: a
    kernel whose closure captured another dispatcher would get a new cache key in every
    process and compile again at every start (seconds of a short gas run)."""
    import os
    import subprocess
    import sys

    code = _SECOND_PROCESS.format(tests=os.path.dirname(__file__))
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert second.returncode == 0, second.stderr
    misses, hits = map(int, second.stdout.split()[-2:])
    assert (misses, hits) == (0, 2)
