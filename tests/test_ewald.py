"""The Ewald correction (PERIODIC without PMGRID, issue 10): GADGET-2's table and its file,
the refusals of bad table files, and a small comoving periodic box whose tree forces are
checked against an Ewald summation written here independently of pygadget2."""

import hashlib
import os
import types
from pathlib import Path

import numpy as np
import pytest
import cosmo_cases as cc
from cosmo_cases import ewald_correction, periodic_accelerations
from pygadget2 import ewald
from pygadget2.comm import SerialComm
from pygadget2.endrun import EndRun

# sha256 of the ewald_spc_table_64.dat that GADGET-2.0.7 wrote (a build with PERIODIC and
# FORCETEST, started in an empty directory; float tables, little-endian)
GADGET_TABLE_SHA256 = "2ffa0ce797a45651310c7ad67be9f2a390c2a44a0d9060db77aba57361d5dcce"
# ... and the ewald_spc_table_64_dbl.dat of a DOUBLEPRECISION build
GADGET_DBL_TABLE_SHA256 = "2410c81a84c5dd8d420cef80639b4de71e38785ec6009e5b2dfa583f304d2bcc"


@pytest.fixture(scope="session")
def table_cache():
    return Path(os.environ.get("PYGADGET2_CACHE_DIR", cc.REPO / ".pygadget2-cache")) / "test-ewald-tables"


@pytest.fixture(scope="session")
def table_file(table_cache, tmp_path_factory):
    """The table as pygadget2 writes it (computed once per session)."""
    where = tmp_path_factory.mktemp("ewald")
    cc.ewald_table_copy(table_cache, where)
    return where / "ewald_spc_table_64.dat"


def test_table_is_the_file_gadget2_writes(table_file):
    assert table_file.stat().st_size == 4 * 65 ** 3 * 4
    assert hashlib.sha256(table_file.read_bytes()).hexdigest() == GADGET_TABLE_SHA256


def test_double_precision_table_is_the_file_gadget2_writes(table_cache, tmp_path):
    cc.ewald_table_copy(table_cache, tmp_path, double=True)
    path = tmp_path / "ewald_spc_table_64_dbl.dat"
    assert path.stat().st_size == 4 * 65 ** 3 * 8
    assert hashlib.sha256(path.read_bytes()).hexdigest() == GADGET_DBL_TABLE_SHA256
    assert ewald.table_file_name(types.SimpleNamespace(DOUBLEPRECISION=True)) == path.name


def test_table_is_read_back_checked_and_scaled(table_file):
    raw = ewald.read_table_file(str(table_file), np.float32)
    assert raw.dtype == np.float32 and raw.shape == (4, 65 ** 3)
    assert raw[3, 0] == np.float32(2.8372975) and np.all(raw[:3, 0] == 0)
    tables = ewald.scaled(raw, 1000.0)
    assert tables.fac_intp == 2 * 64 / 1000.0
    assert tables.table[3, 0, 0, 0] == np.float32(np.float64(np.float32(2.8372975)) / 1000.0)
    assert tables.table[0, 64, 3, 9] == np.float32(np.float64(raw[0, (64 * 65 + 3) * 65 + 9]) / 1.0e6)


def _bad_tables(raw):
    swapped = raw.byteswap()
    foreign = np.random.default_rng(1).random(raw.shape).astype(np.float32)
    damaged = raw.copy()
    damaged[2, 5000] = np.nan
    return {"truncated": (raw.tobytes()[:-4], "has 4393996 bytes"),
            "double size": (np.concatenate([raw, raw]).tobytes(), "ewald_spc_table_64_dbl.dat"),
            "other byte order": (swapped.tobytes(), "other byte order"),
            "foreign": (foreign.tobytes(), "does not hold GADGET-2's Ewald correction"),
            "damaged": (damaged.tobytes(), "is damaged: value")}


def test_bad_table_files_are_refused_and_left_alone(table_file, tmp_path):
    raw = np.fromfile(table_file, np.float32).reshape(4, -1)
    for name, (content, message) in _bad_tables(raw).items():
        path = tmp_path / ("bad_%s.dat" % name.replace(" ", "_"))
        path.write_bytes(content)
        with pytest.raises(EndRun) as err:
            ewald.read_table_file(str(path), np.float32)
        assert message in err.value.message and str(path) in err.value.message, name
        assert "left unchanged" in err.value.message
        assert path.read_bytes() == content, name


def test_run_with_a_foreign_table_stops_before_writing(tmp_path, table_file):
    pos, vel, m = cc.lattice_box(4, 10000.0)
    cc.write_ics(tmp_path / "ics.dat", {1: pos}, {1: vel}, {1: m})
    foreign = np.random.default_rng(2).random(4 * 65 ** 3).astype(np.float32).tobytes()
    (tmp_path / "ewald_spc_table_64.dat").write_bytes(foreign)
    (tmp_path / "output").mkdir()
    (tmp_path / "output" / "energy.txt").write_text("an earlier run's energies\n")
    proc = cc.run_pygadget2(tmp_path, cc.options_text("PERIODIC", "PEANOHILBERT"), cc.param_text())
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "does not hold GADGET-2's Ewald correction" in proc.stdout
    assert (tmp_path / "ewald_spc_table_64.dat").read_bytes() == foreign
    assert (tmp_path / "output" / "energy.txt").read_text() == "an earlier run's energies\n"
    assert not (tmp_path / "output" / "info.txt").exists()


def test_lookups_against_the_ewald_sum_they_tabulate(table_file):
    tables = ewald.scaled(ewald.read_table_file(str(table_file), np.float32), 1.0)
    rng = np.random.default_rng(4)
    for d in rng.uniform(-0.5, 0.5, size=(20, 3)):
        if np.linalg.norm(d) < 0.05:
            continue
        exact = ewald_correction(d)  # d = x_source - x_target, as the walk passes it
        got = np.array(ewald.ewald_corr(d[0], d[1], d[2], tables.table, tables.fac_intp))
        assert np.linalg.norm(got - exact) <= 2e-3 * max(np.linalg.norm(exact), 1.0)


@pytest.fixture(scope="module")
def periodic_box(tmp_path_factory, table_cache):
    """A comoving periodic box of 12³ particles (Ewald only), 3 steps, FORCETEST 5%."""
    work = tmp_path_factory.mktemp("ewald_box")
    pos, vel, m = cc.lattice_box(12, 10000.0)
    cc.write_ics(work / "ics.dat", {1: pos}, {1: vel}, {1: m})
    cc.ewald_table_copy(table_cache, work)
    proc = cc.run_pygadget2(work, cc.options_text("PERIODIC", "PEANOHILBERT", "WALLCLOCK", "SYNCHRONIZATION",
                                                  "FORCETEST=0.05"),
                            cc.param_text(TimeMax=0.104, MaxSizeTimestep=0.015, TimeBetStatistics=0.01))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return work, proc, pos.astype(np.float32), m


def test_periodic_box_runs_a_few_comoving_steps(periodic_box):
    work, proc, _pos, _m = periodic_box
    assert proc.stdout.count("Begin Step") >= 3
    assert "reading Ewald tables from file `ewald_spc_table_64.dat'" in proc.stdout
    assert "Redshift:" in (work / "output" / "info.txt").read_text()
    timings = (work / "output" / "timings.txt").read_text()
    ewald_counts = [float(line.split("(")[1].rstrip(")")) for line in timings.splitlines()
                    if line.startswith("part/sec=")]
    assert ewald_counts and min(ewald_counts) > 0  # the Ewald walk's interactions per particle


def test_periodic_box_tree_forces_against_an_independent_ewald_sum(periodic_box):
    work, _proc, pos, mass = periodic_box
    rows = cc.read_forcetest(work / "output" / "forcetest.txt")
    first = rows[rows[:, 1] == rows[0, 1]]
    assert len(first) > 40
    grav = 43007.1  # G in kpc, 1e10 Msun, km/s
    h = 2.8 * 25.0
    pos = pos.astype(np.float64)
    # the tested particles (forcetest.txt prints positions with 6 digits): the nearest IC particle
    index = [int(np.argmin(np.linalg.norm(pos - x, axis=1))) for x in first[:, 3:6]]
    assert np.allclose(pos[index], first[:, 3:6], rtol=1e-5, atol=1e-2)
    exact = periodic_accelerations(index, pos, np.full(len(pos), float(np.float32(mass))), 10000.0, h, grav)
    direct_rel = _rel(first[:, 6:9], exact)  # GADGET-2's Ewald direct sum (tabulated correction)
    assert np.max(direct_rel) < 1e-3 and np.median(direct_rel) < 1e-4
    # ErrTolForceAcc = 0.005 bounds each node's error relative to the total force; the forces of
    # this nearly uniform lattice are small residuals, and GADGET-2's own tree (run on these ICs)
    # is off by 1.2% (median) and 3.1% (99th percentile) from its direct sums
    tree_rel = _rel(first[:, 9:12], exact)
    assert np.median(tree_rel) < 0.015 and np.percentile(tree_rel, 99) < 0.04
    later = _rel(rows[:, 9:12], rows[:, 6:9])  # all tested steps: tree against the direct sum
    assert np.median(later) < 0.015 and np.percentile(later, 99) < 0.04


def _rel(a, b):
    return np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)
