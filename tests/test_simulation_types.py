"""One short run per simulation type of the user guide's table 1 (section 3), on small ICs made
here, each checking what can be checked (issue 10): the forces against direct sums (with the
background terms of each type), periodic wrapping, the zoom mesh against the plain tree.

| type | set-up | options / parameters |
|---|---|---|
| 1 | Newtonian, vacuum, tree | OmegaLambda 0 |
| 2 | periodic long box, no gravity (SPH) | NOGRAVITY, LONG_X |
| 3 | cosmological, physical coordinates | ComovingIntegrationOn 0, OmegaLambda 0.7 |
| 4 | comoving, vacuum, tree | ComovingIntegrationOn 1 |
| 5 | comoving periodic box, tree + Ewald | PERIODIC |
| 6 | comoving, vacuum, TreePM | PMGRID |
| 7 | comoving periodic box, TreePM | PERIODIC PMGRID |
| 8 | comoving, vacuum, TreePM + zoom | PMGRID PLACEHIGHRESREGION |
| 9 | comoving periodic box, TreePM + zoom | PERIODIC PMGRID PLACEHIGHRESREGION |
| 10 | Newtonian, vacuum, TreePM | PMGRID, ComovingIntegrationOn 0 |
"""

import numpy as np
import pytest

import cosmo_cases as cc
from pygadget2.snapformat import read_snapshot

G = 43007.1
H0 = cc.HUBBLE
BOX = 10000.0
COMMON = ("PEANOHILBERT", "WALLCLOCK", "SYNCHRONIZATION", "FORCETEST=1.0")
# TreePM on these small meshes (PMGRID=16): the errors of GADGET-2's split are largest around
# the split scale; 99% of the particles are within 8% of the direct sums
TREEPM_P99 = 0.08


def _run(tmp_path, ics, options, table_cache=None, **params):
    tmp_path.mkdir(parents=True, exist_ok=True)
    cc.write_ics(tmp_path / "ics.dat", *ics)
    if table_cache is not None:
        cc.ewald_table_copy(table_cache, tmp_path)
    values = dict(TimeMax=0.103, MaxSizeTimestep=0.01, TimeBetStatistics=0.01, TimeBetSnapshot=1.01)
    values.update(params)
    proc = cc.run_pygadget2(tmp_path, cc.options_text(*options), cc.param_text(**values))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("Begin Step") >= 2
    return proc


def _forcetest(tmp_path):
    return cc.read_forcetest(tmp_path / "output" / "forcetest.txt")


def _rel(a, b):
    return np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)


def _direct_newtonian(rows, pos, mass, h):
    """G·Σ m·d/r³ (spline softening) for the tested particles of `rows` (matched to the ICs)."""
    index = [int(np.argmin(np.linalg.norm(pos - x, axis=1))) for x in rows[:, 3:6]]
    out = np.zeros((len(index), 3))
    for k, i in enumerate(index):
        d = np.delete(pos - pos[i], i, axis=0)
        m = np.delete(mass, i)
        r = np.linalg.norm(d, axis=1)
        out[k] = G * (m[:, None] * d / r[:, None] ** 3 * cc.spline_factor(r / h)[:, None]).sum(axis=0)
    return out, pos[index]


def _accuracy(rows, cols, median, p99):
    rel = _rel(rows[:, cols], rows[:, 6:9])
    assert np.median(rel) < median and np.percentile(rel, 99) < p99, (np.median(rel), np.percentile(rel, 99))


def _sphere(n=1500, seed=11):
    pos, vel = cc.blob(n, 3000.0, (5000, 5000, 5000), seed=seed)
    return pos, vel, cc.mean_mass(BOX, n) * 0.2


def _zoom(seed=12):
    hi, vhi = cc.blob(1200, 600.0, (5000, 5000, 5000), seed=seed)
    lo, vlo = cc.blob(800, 3500.0, (5000, 5000, 5000), seed=seed + 1)
    return {1: hi, 2: lo}, {1: vhi, 2: vlo}, {1: 0.2, 2: 2.0}


def _in_box(tmp_path):
    snap = read_snapshot(str(sorted((tmp_path / "output").glob("snapshot_*"))[-1]))
    pos = snap.field_all("POS")
    return bool(np.all((pos >= 0) & (pos < BOX)))


@pytest.fixture(scope="module")
def table_cache():
    import os
    from pathlib import Path

    return Path(os.environ.get("PYGADGET2_CACHE_DIR", cc.REPO / ".pygadget2-cache")) / "test-ewald-tables"


# --- 1, 3, 4, 10: vacuum boundaries -----------------------------------------------------------

@pytest.mark.parametrize("kind", ["newtonian", "physical", "comoving"])
def test_vacuum_tree_types_1_3_4_direct_sums_with_their_background_terms(tmp_path, kind):
    pos, vel, m = _sphere()
    params = dict(PeriodicBoundariesOn=0)
    if kind == "newtonian":  # type 1
        params.update(ComovingIntegrationOn=0, OmegaLambda=0.0, TimeBegin=0.0, TimeMax=0.02, TimeOfFirstSnapshot=0.0,
                      TimeBetSnapshot=0.05)
    elif kind == "physical":  # type 3: vacuum energy in physical coordinates
        params.update(ComovingIntegrationOn=0, OmegaLambda=0.7, TimeBegin=0.0, TimeMax=0.02, TimeOfFirstSnapshot=0.0,
                      TimeBetSnapshot=0.05)
    _run(tmp_path, ({1: pos}, {1: vel}, {1: m}), COMMON, **params)
    rows = _forcetest(tmp_path)
    first = rows[rows[:, 1] == rows[0, 1]][::5]
    direct, x = _direct_newtonian(first, pos.astype(np.float32).astype(np.float64), np.full(len(pos), m), 2.8 * 25.0)
    if kind == "physical":
        direct += 0.7 * H0 * H0 * x  # +OmegaLambda·H0²·x
    elif kind == "comoving":
        direct += 0.5 * H0 * H0 * 0.3 * x  # +Omega0·H0²·x/2 of the comoving vacuum boundary
    assert np.median(_rel(first[:, 6:9], direct)) < 1e-5
    _accuracy(rows, slice(9, 12), 0.01, 0.05)


def test_newtonian_treepm_type_10(tmp_path):
    pos, vel, m = _sphere()
    _run(tmp_path, ({1: pos}, {1: vel}, {1: m}), COMMON + ("PMGRID=16",), PeriodicBoundariesOn=0,
         ComovingIntegrationOn=0, OmegaLambda=0.7, TimeBegin=0.0, TimeMax=0.02, TimeOfFirstSnapshot=0.0,
         TimeBetSnapshot=0.05)
    rows = _forcetest(tmp_path)
    _accuracy(rows, slice(12, 15), 0.01, 0.05)  # tree + PM (with +OmegaLambda·H0²·x) against direct


def test_comoving_treepm_type_6(tmp_path):
    pos, vel, m = _sphere()
    proc = _run(tmp_path, ({1: pos}, {1: vel}, {1: m}), COMMON + ("PMGRID=16",), PeriodicBoundariesOn=0)
    assert "Allowed region for isolated PM mesh (coarse):" in proc.stdout
    _accuracy(_forcetest(tmp_path), slice(12, 15), 0.01, 0.05)


# --- 2: periodic long box without gravity ---------------------------------------------------

def test_periodic_long_box_type_2_wraps_the_drifting_particles(tmp_path, table_cache):
    rng = np.random.default_rng(21)
    pos = rng.uniform(0, 1, (500, 3)) * [2 * BOX, BOX, BOX]
    vel = rng.normal(scale=3.0e5, size=(500, 3))  # far enough to cross the box
    _run(tmp_path, ({1: pos}, {1: vel}, {1: 1.0}), ("PERIODIC", "NOGRAVITY", "LONG_X=2.0", "PEANOHILBERT"),
         table_cache=table_cache, ComovingIntegrationOn=0, TimeBegin=0.0, TimeMax=0.02, MaxSizeTimestep=0.005,
         TimeOfFirstSnapshot=0.0, TimeBetSnapshot=0.05)
    snap = read_snapshot(str(tmp_path / "output" / "snapshot_001"))
    ids = snap.field_all("ID").astype(np.int64) - 1
    got = snap.field_all("POS").astype(np.float64)[np.argsort(ids)]
    expected = np.mod(pos.astype(np.float32).astype(np.float64) + vel.astype(np.float32) * 0.02, [2 * BOX, BOX, BOX])
    diff = np.abs(got - expected)
    diff = np.minimum(diff, np.array([2 * BOX, BOX, BOX]) - diff)
    assert np.all(got >= 0) and np.all(got < [2 * BOX, BOX, BOX]) and diff.max() < 1e-2


def test_periodic_long_box_type_2_with_sph(tmp_path, table_cache):
    rng = np.random.default_rng(22)
    pos = rng.uniform(0, 1, (400, 3)) * [2 * BOX, BOX, BOX]
    cc.write_ics(tmp_path / "ics.dat", {0: pos}, {0: np.zeros_like(pos)}, {0: 1.0})
    cc.ewald_table_copy(table_cache, tmp_path)
    proc = cc.run_pygadget2(tmp_path, cc.options_text("PERIODIC", "NOGRAVITY", "LONG_X=2.0", "PEANOHILBERT"),
                            cc.param_text(ComovingIntegrationOn=0, TimeBegin=0.0, TimeMax=0.01, MaxSizeTimestep=0.005,
                                          InitGasTemp=1000, SofteningGas=25.0, SofteningGasMaxPhys=25.0,
                                          TimeOfFirstSnapshot=0.0, TimeBetSnapshot=0.05))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert _in_box_long(tmp_path)


def _in_box_long(tmp_path):
    snap = read_snapshot(str(sorted((tmp_path / "output").glob("snapshot_*"))[-1]))
    pos = snap.field_all("POS")
    return bool(np.all((pos >= 0) & (pos < [2 * BOX, BOX, BOX])))


# --- 5, 7: periodic boxes ---------------------------------------------------------------------

def test_periodic_ewald_tree_type_5(tmp_path, table_cache):
    pos, vel, m = cc.lattice_box(10, BOX, amplitude=0.3)
    _run(tmp_path, ({1: pos}, {1: vel}, {1: m}), ("PERIODIC",) + COMMON, table_cache=table_cache)
    _accuracy(_forcetest(tmp_path), slice(9, 12), 0.015, 0.05)
    assert _in_box(tmp_path)


def test_periodic_treepm_type_7(tmp_path, table_cache):
    pos, vel, m = cc.lattice_box(10, BOX, amplitude=0.3)
    proc = _run(tmp_path, ({1: pos}, {1: vel}, {1: m}), ("PERIODIC", "PMGRID=16") + COMMON, table_cache=table_cache)
    assert "Task=0  FFT-Slabs=16" in proc.stdout and "Starting periodic PM calculation." in proc.stdout
    _accuracy(_forcetest(tmp_path), slice(12, 15), 0.015, TREEPM_P99)
    assert _in_box(tmp_path)


# --- 8, 9: zoom simulations -------------------------------------------------------------------

ZOOM = ("UNEQUALSOFTENINGS", "PLACEHIGHRESREGION=2")
ZOOM_PARAMS = dict(SofteningDisk=80.0, SofteningDiskMaxPhys=80.0)


def test_zoom_type_8_against_the_plain_tree(tmp_path):
    ics = _zoom()
    proc = _run(tmp_path / "zoom", ics, COMMON + ("PMGRID=16",) + ZOOM, PeriodicBoundariesOn=0, **ZOOM_PARAMS)
    assert "Allowed region for isolated PM mesh (high-res):" in proc.stdout
    assert "Starting non-periodic PM calculation (grid=1)." in proc.stdout
    _run(tmp_path / "tree", ics, COMMON + ("UNEQUALSOFTENINGS",), PeriodicBoundariesOn=0, **ZOOM_PARAMS)
    zoom, tree = _forcetest(tmp_path / "zoom"), _forcetest(tmp_path / "tree")
    z0, t0 = zoom[zoom[:, 1] == zoom[0, 1]], tree[tree[:, 1] == tree[0, 1]]
    assert np.array_equal(z0[:, 3:6], t0[:, 3:6])  # step 0: the same particles at the same places
    high = z0[:, 0] == 1
    rel = _rel(z0[high, 12:15], t0[high, 9:12])  # zoom tree + both meshes against the plain tree
    assert np.median(rel) < 0.01 and np.percentile(rel, 99) < 0.05
    _accuracy(zoom, slice(12, 15), 0.01, 0.05)


def test_periodic_zoom_type_9(tmp_path, table_cache):
    lattice, vl, ml = cc.lattice_box(12, BOX)
    hi, vhi = cc.blob(800, 500.0, (5000, 5000, 5000), seed=14)
    ics = ({1: hi, 2: lattice}, {1: vhi, 2: vl}, {1: 0.05 * ml, 2: ml - 800 * 0.05 * ml / 12 ** 3})
    proc = _run(tmp_path, ics, ("PERIODIC", "PMGRID=16") + COMMON + ZOOM, table_cache=table_cache, **ZOOM_PARAMS)
    assert "Allowed region for isolated PM mesh (high-res):" in proc.stdout
    assert "Allowed region for isolated PM mesh (coarse):" not in proc.stdout
    rows = _forcetest(tmp_path)
    _accuracy(rows, slice(12, 15), 0.015, TREEPM_P99)
    assert _in_box(tmp_path)
