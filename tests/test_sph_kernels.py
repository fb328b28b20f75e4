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
        lists = np.empty((ngb.PACKET, 4), np.int32)  # small: the lists must grow
        counts = np.zeros(ngb.PACKET, np.int64)
        if pairs and periodic:
            lists = ngb.packet_pairs_periodic(t, tpos, th, q0, m, lists, counts, flags)
        elif pairs:
            lists = ngb.packet_pairs(t, tpos, th, q0, m, lists, counts, flags)
        elif periodic:
            lists = ngb.packet_in_box_periodic(t, tpos, th, q0, m, lists, counts, flags)
        else:
            lists = ngb.packet_in_box(t, tpos, th, q0, m, lists, counts, flags)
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
    nb = hydra.neighbour_data(run, config, density.sph_kernel(run.cfg))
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
