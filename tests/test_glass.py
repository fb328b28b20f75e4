"""Glass making (MAKEGLASS, issue 10): the seeded particles are GADGET-2's (C's drand48), the
reversed gravity makes the glass settle, and the glass snapshot is usable as initial
conditions."""

import ctypes
import ctypes.util

import numpy as np
import pytest

import cosmo_cases as cc
from pygadget2.glass import drand48_sequence
from pygadget2.snapformat import read_snapshot

BOX = 10000.0
N = 512


def test_drand48_is_the_c_librarys():
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    if not hasattr(libc, "drand48"):
        pytest.skip("no drand48 in this C library")
    libc.drand48.restype = ctypes.c_double
    for seed in (0, 1, 7):
        libc.srand48(ctypes.c_long(seed))
        expected = [libc.drand48() for _ in range(50)]
        assert drand48_sequence(seed, 50).tolist() == expected


@pytest.fixture(scope="module")
def glass(tmp_path_factory):
    work = tmp_path_factory.mktemp("glass")
    options = cc.options_text("PERIODIC", "PEANOHILBERT", "PMGRID=16", "SYNCHRONIZATION", "MAKEGLASS=%d" % N)
    params = cc.param_text(InitCondFile="none", ComovingIntegrationOn=0, TimeBegin=0.0, TimeMax=1.0,
                           MaxSizeTimestep=0.1, TimeBetSnapshot=0.5, TimeOfFirstSnapshot=0.0, TimeBetStatistics=0.5,
                           SofteningHalo=100.0, SofteningHaloMaxPhys=100.0)
    proc = cc.run_pygadget2(work, options, params)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return work, proc


def test_glass_particles_are_seeded_as_gadget2_does(glass):
    work, proc = glass
    assert "\nGlass initialising\nPartMass= " in proc.stdout and "TotNumPart= 0000000512\n" in proc.stdout
    snap = read_snapshot(str(work / "output" / "snapshot_000"))
    assert snap.npart == [0, N, 0, 0, 0, 0]
    ids = snap.field_all("ID").astype(np.int64)
    pos = snap.field_all("POS")[np.argsort(ids)]
    expected = (BOX * drand48_sequence(0, 3 * N).reshape(N, 3)).astype(np.float32)
    assert np.array_equal(pos, expected)
    mass = snap.masses(1)
    assert np.allclose(mass, 0.3 * 3 * 0.1 ** 2 / (8 * np.pi * 43007.1) * BOX ** 3 / N, rtol=1e-6)


def test_glass_settles_and_stays_at_rest(glass):
    work, proc = glass
    lines = [line for line in proc.stdout.splitlines() if line.startswith("glass-making:")]
    assert len(lines) >= 8
    rms = [float(line.split("rms=")[1]) for line in lines]
    assert rms[-1] < 0.3 * rms[0]  # the displacements die out as the glass forms
    last = read_snapshot(str(sorted((work / "output").glob("snapshot_*"))[-1]))
    assert np.all(last.field_all("VEL") == 0)
    pos = last.field_all("POS")
    assert np.all((pos >= 0) & (pos < BOX))


def test_glass_snapshot_runs_as_initial_conditions(glass, tmp_path):
    work, _proc = glass
    snapshot = sorted((work / "output").glob("snapshot_*"))[-1]
    (tmp_path / "ics.dat").write_bytes(snapshot.read_bytes())
    proc = cc.run_pygadget2(tmp_path, cc.options_text("PERIODIC", "PEANOHILBERT", "PMGRID=16"),
                            cc.param_text(ComovingIntegrationOn=0, TimeBegin=0.0, TimeMax=0.2, MaxSizeTimestep=0.1,
                                          TimeBetSnapshot=0.5, TimeOfFirstSnapshot=0.0, TimeBetStatistics=0.5,
                                          SofteningHalo=100.0, SofteningHaloMaxPhys=100.0))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Type 1 (halo):       512" in proc.stdout
