"""The PM meshes (issue 10): the long-range force of a point mass against the analytic split
force (periodic, with its images; non-periodic, alone), translation invariance of the periodic
mesh, the slab layout, the size of the FFT's rounding, the same forces at 1 and 2 ranks."""

import contextlib
import io
import shutil

import numpy as np
import pytest
from scipy.special import erfc

import cosmo_cases as cc
import gravity_config as gc
from reference_runs import assert_same_bytes, assert_same_outputs
from pygadget2 import longrange, pm_mesh

G = 43007.1
BOX = 10000.0


def pm_run(tmp_path, pos, mass, types=None, **flags):
    """A Run of these particles with `flags`, its meshes set up and one PM force computed."""
    path = tmp_path / "pm.param"
    path.write_text(cc.param_text(PeriodicBoundariesOn=1 if flags.get("PERIODIC") else 0))
    params = gc.read_param_file(path)
    n = len(pos)
    types = np.ones(n, np.int32) if types is None else np.asarray(types, np.int32)
    run = gc.make_run(np.asarray(pos, np.float32), np.zeros((n, 3), np.float32), np.arange(1, n + 1),
                      np.asarray(mass, np.float32), types, params, gc.make_cfg(**flags))
    with contextlib.redirect_stdout(io.StringIO()):
        longrange.long_range_init(run)
        longrange.long_range_init_regionsize(run)
        longrange.long_range_force(run)
    return run


def long_range(d, rs):
    """The long-range part of the TreePM split of G·m/r² (towards a unit mass at separation d)."""
    r = np.linalg.norm(d)
    u = r / (2 * rs)
    return G * d / r ** 3 * (1 - erfc(u) - 2 * u / np.sqrt(np.pi) * np.exp(-u * u))


SEPARATIONS = [0.5, 1, 2, 3, 4, 6, 8, 12]  # in units of the split scale Asmth


def test_periodic_mesh_force_of_a_point_mass_is_the_long_range_split(tmp_path):
    n = 32
    rs = 1.25 * BOX / n
    source = np.array([5000.3, 5000.7, 4999.1])
    for s in SEPARATIONS:
        d = s * rs * np.array([0.6, 0.48, 0.64])
        run = pm_run(tmp_path, [source, source + d], [1.0, 1e-6], PERIODIC=True, PMGRID=n)
        got = run.P.grav_pm[1].astype(np.float64)
        images = G * cc.ewald_correction(-d / BOX) / BOX ** 2  # the other images (full force there)
        expected = long_range(-d, rs) + images
        newton = G / np.dot(d, d)
        assert np.linalg.norm(got - expected) < 0.02 * newton, s
        if s >= 6:  # beyond the split the mesh gives the whole force
            assert np.linalg.norm(got - expected) < 0.005 * np.linalg.norm(expected), s


def test_nonperiodic_mesh_force_of_a_point_mass_is_the_long_range_split(tmp_path):
    rng = np.random.default_rng(3)
    cloud = 5000 + rng.uniform(-2000, 2000, (50, 3))  # sets the mesh region; weightless
    source = np.array([5000.3, 5000.7, 4999.1])
    for s in SEPARATIONS[1:]:
        run = pm_run(tmp_path, np.vstack([cloud, [source]]), np.r_[np.full(50, 1e-9), 1.0], PMGRID=32)
        rs = run.pm.asmth[0]
        d = s * rs * np.array([0.6, 0.48, 0.64])
        pos = np.vstack([cloud, [source], [source + d]])
        run = pm_run(tmp_path, pos, np.r_[np.full(50, 1e-9), 1.0, 1e-6], PMGRID=32)
        assert run.pm.asmth[0] == rs  # the test particle does not change the region
        got = run.P.grav_pm[-1].astype(np.float64)
        background = 0.5 * cc.HUBBLE ** 2 * 0.3 * pos[-1]  # comoving vacuum term of GravPM
        assert np.linalg.norm(got - background - long_range(-d, rs)) < 0.02 * G / np.dot(d, d), s


def test_periodic_mesh_is_translation_invariant(tmp_path):
    pos, _vel, m = cc.lattice_box(10, BOX, amplitude=0.3)
    base = pm_run(tmp_path, pos, np.full(len(pos), m), PERIODIC=True, PMGRID=16).P.grav_pm.astype(np.float64)
    shift = np.array([BOX / 2, BOX / 4, 3 * BOX / 8])  # whole cells
    moved = pm_run(tmp_path, np.mod(pos + shift, BOX), np.full(len(pos), m), PERIODIC=True, PMGRID=16)
    diff = np.linalg.norm(moved.P.grav_pm - base, axis=1) / np.linalg.norm(base, axis=1)
    assert np.median(diff) < 1e-5 and diff.max() < 1e-3


def test_zoom_mesh_adds_the_intermediate_range_for_high_res_particles_only(tmp_path):
    rng = np.random.default_rng(5)
    low = 5000 + rng.uniform(-3000, 3000, (300, 3))
    high = 5000 + rng.uniform(-300, 300, (300, 3))
    pos = np.vstack([high, low])
    types = np.r_[np.ones(300), np.full(300, 2)]
    mass = np.r_[np.full(300, 0.01), np.full(300, 1.0)]
    zoom = pm_run(tmp_path, pos, mass, types, PMGRID=16, UNEQUALSOFTENINGS=True, PLACEHIGHRESREGION=2)
    plain = pm_run(tmp_path, pos, mass, types, PMGRID=16, UNEQUALSOFTENINGS=True)
    assert zoom.pm.asmth[1] < zoom.pm.asmth[0]
    low_res = slice(300, 600)  # coarse mesh only: the same as without the zoom option
    assert np.array_equal(zoom.P.grav_pm[low_res], plain.P.grav_pm[low_res])
    assert not np.allclose(zoom.P.grav_pm[:300], plain.P.grav_pm[:300])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_transforms_into_kept_buffers_equal_fresh_ones(dtype):
    """fft_forward / fft_inverse with MeshBuffers: the same bits as fresh arrays and as
    scipy.fft's public functions in the same order (the transforms before the buffers), and
    the second PM step uses the first one's memory."""
    import scipy.fft

    from pygadget2.comm import SerialComm

    def public_forward(rho):
        cplx = scipy.fft.rfft(rho.astype(np.float64), axis=2)
        cplx = scipy.fft.fft(scipy.fft.fft(cplx, axis=1), axis=0)
        return cplx.astype(np.complex64) if rho.dtype == np.float32 else cplx

    def public_inverse(cplx):
        c = cplx.astype(np.complex128)
        c = scipy.fft.ifft(scipy.fft.ifft(c, axis=0, norm="forward"), axis=1, norm="forward")
        real = scipy.fft.irfft(c, n=n, axis=2, norm="forward")
        return real.astype(np.float32) if cplx.dtype == np.complex64 else real

    n = 16
    dec = pm_mesh.SlabDecomposition.of(n, 0, 1)
    comm = SerialComm()
    buffers = pm_mesh.MeshBuffers()
    rng = np.random.default_rng(11)
    kept = []
    for _step in range(2):
        rho = rng.normal(size=(n, n, n)).astype(dtype)
        fresh_c = pm_mesh.fft_forward(comm, dec, rho.copy())
        fresh_r = pm_mesh.fft_inverse(comm, dec, fresh_c.copy())
        slab = pm_mesh.take(buffers, "slab", rho.shape, dtype)
        slab[:] = rho
        cplx = pm_mesh.fft_forward(comm, dec, slab, buffers)
        assert cplx.dtype == fresh_c.dtype and np.array_equal(cplx, fresh_c)
        assert np.array_equal(cplx, public_forward(rho))
        expected_real = public_inverse(cplx)
        real = pm_mesh.fft_inverse(comm, dec, cplx, buffers)
        assert real.dtype == rho.dtype and np.array_equal(real, fresh_r)
        assert np.array_equal(real, expected_real)
        kept.append(real.__array_interface__["data"][0])
    assert kept[0] == kept[1]


def test_pm_steps_keep_their_meshes_and_their_forces(tmp_path):
    """A second PM force computation reuses the first one's mesh memory (no buffer grows) and
    gives the forces of a run whose meshes are all fresh."""
    pos, _vel, m = cc.lattice_box(8, BOX, amplitude=0.3)
    run = pm_run(tmp_path, pos, np.full(len(pos), m), PERIODIC=True, PMGRID=16)
    memory = dict(run.pm_mesh.buffers._memory)
    assert set(memory) == {"patch", "slab", "real", "complex"}
    first = run.P.grav_pm.copy()
    with contextlib.redirect_stdout(io.StringIO()):
        longrange.long_range_force(run)
    assert all(run.pm_mesh.buffers._memory[name] is memory[name] for name in memory)
    assert np.array_equal(run.P.grav_pm, first)
    fresh = pm_run(tmp_path, pos, np.full(len(pos), m), PERIODIC=True, PMGRID=16)
    run.pm_mesh.buffers = None  # every mesh a fresh array, as before MeshBuffers
    with contextlib.redirect_stdout(io.StringIO()):
        longrange.long_range_force(run)
    assert np.array_equal(run.P.grav_pm, fresh.P.grav_pm)


def test_slab_layout_is_fftw2s():
    dec = pm_mesh.SlabDecomposition.of(128, 1, 2)
    assert (dec.nslab_x, dec.slabstart_x, dec.nslab_y, dec.slabstart_y) == (64, 64, 64, 64)
    assert dec.fftsize == 64 * 128 * 130  # what GADGET-2's "Allocated ... for FFT data" implies
    three = pm_mesh.SlabDecomposition.of(10, 2, 3)
    assert three.slabs_per_task == [4, 4, 2] and three.first_slab_of_task == [0, 4, 8]
    assert list(three.slab_to_task) == [0] * 4 + [1] * 4 + [2] * 2


def test_fft_rounding_against_double_precision(tmp_path):
    """The size of the FFT's own rounding: single-precision forces (fftw_real float, as GADGET-2
    by default) against DOUBLEPRECISION_FFTW ones (README, 'Agreement with GADGET-2')."""
    pos, _vel, m = cc.lattice_box(16, BOX, amplitude=0.3)
    single = pm_run(tmp_path, pos, np.full(len(pos), m), PERIODIC=True, PMGRID=32).P.grav_pm.astype(np.float64)
    double = pm_run(tmp_path, pos, np.full(len(pos), m), PERIODIC=True, PMGRID=32,
                    DOUBLEPRECISION_FFTW=True).P.grav_pm.astype(np.float64)
    rel = np.linalg.norm(single - double, axis=1) / np.linalg.norm(double, axis=1)
    assert 1e-8 < np.median(rel) < 1e-5 and rel.max() < 1e-3


@pytest.mark.mpi
def test_periodic_treepm_at_one_and_two_ranks(tmp_path):
    """The same small TreePM box at 1 and 2 ranks (slab decomposition through the comm layer):
    the same particles tested, the same forces up to the order of the float sums."""
    pos, vel, m = cc.lattice_box(12, BOX, amplitude=0.3)
    options = cc.options_text("PERIODIC", "PMGRID=32", "PEANOHILBERT", "SYNCHRONIZATION", "FORCETEST=0.2")
    params = cc.param_text(TimeMax=0.103, MaxSizeTimestep=0.01, TimeBetStatistics=0.01, TimeBetSnapshot=1.01)
    rows = {}
    for nproc in (1, 2):
        work = tmp_path / ("np%d" % nproc)
        work.mkdir()
        cc.write_ics(work / "ics.dat", {1: pos}, {1: vel}, {1: m})
        proc = cc.run_pygadget2(work, options, params, nproc=nproc)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        assert "".join("Task=%d  FFT-Slabs=%d\n" % (r, 32 // nproc) for r in range(nproc)) in proc.stdout
        rows[nproc] = cc.read_forcetest(work / "output" / "forcetest.txt")
    one, two = (r[np.lexsort((r[:, 5], r[:, 4], r[:, 3], r[:, 1]))] for r in (rows[1], rows[2]))
    assert one.shape == two.shape
    assert np.array_equal(one[:, :3], two[:, :3])
    first = one[:, 1] == one[0, 1]
    assert np.allclose(one[first, 3:6], two[first, 3:6], rtol=1e-6)
    rel = np.linalg.norm(one[first, 12:15] - two[first, 12:15], axis=1) / np.linalg.norm(one[first, 12:15], axis=1)
    assert np.median(rel) < 1e-5 and rel.max() < 1e-3


def test_zoom_run_stopped_and_continued_gives_the_uninterrupted_bytes(tmp_path):
    """The PM state in restart files: the split scales and mesh regions are saved (as GADGET-2's
    All), the meshes rebuilt; a zoom run stopped after its first step and continued with
    RestartFlag 1 ends with the uninterrupted run's snapshot and logs."""
    hi, vhi = cc.blob(400, 600.0, (5000, 5000, 5000), seed=41)
    lo, vlo = cc.blob(400, 3500.0, (5000, 5000, 5000), seed=42)
    options = cc.options_text("PEANOHILBERT", "PMGRID=16", "SYNCHRONIZATION", "UNEQUALSOFTENINGS",
                              "PLACEHIGHRESREGION=2")
    params = cc.param_text(PeriodicBoundariesOn=0, TimeMax=0.103, MaxSizeTimestep=0.01, TimeBetStatistics=0.01,
                           TimeBetSnapshot=1.01, SofteningDisk=80.0, SofteningDiskMaxPhys=80.0)
    runs = {}
    for name in ("whole", "stopped"):
        work = tmp_path / name
        work.mkdir()
        cc.write_ics(work / "ics.dat", {1: hi, 2: lo}, {1: vhi, 2: vlo}, {1: 0.2, 2: 2.0})
        if name == "stopped":
            (work / "output").mkdir()
            (work / "output" / "stop").write_text("")
        proc = cc.run_pygadget2(work, options, params)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        runs[name] = work
    assert (runs["stopped"] / "output" / "info.txt").read_text().count("Begin Step") == 1
    cont = cc.run_pygadget2(runs["stopped"], options, params, restart_flag=1)
    assert cont.returncode == 0, cont.stdout[-3000:] + cont.stderr[-3000:]
    whole, stopped = runs["whole"] / "output", runs["stopped"] / "output"
    assert_same_outputs(stopped, whole, ["info.txt", "energy.txt"])
    final = sorted(whole.glob("snapshot_*"))[-1]
    # the continued run writes the output at its start time once more (GADGET-2 does so too)
    assert_same_bytes(sorted(stopped.glob("snapshot_*"))[-1], final)
