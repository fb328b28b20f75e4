"""Comoving integration (issue 10, part 1), checked on a short run against the quantities
computed here: output times on the a-based timeline (output lists by scale factor and
TimeBetSnapshot as a factor), the redshift in info.txt and the snapshot headers, velocities
w = u/a^(3/2) in the files, the MaxPhys cap of the comoving softening, NOPMSTEPADJUSTMENT."""

import math

import numpy as np
import pytest

import cosmo_cases as cc
from pygadget2.snapformat import read_snapshot

TIMEBASE = 1 << 28


def _ti_time(a, a0, a1):
    """GADGET-2's output time for a requested scale factor: (int) onto the integer timeline."""
    interval = (math.log(a1) - math.log(a0)) / TIMEBASE
    return a0 * math.exp(int(math.log(a / a0) / interval) * interval)


@pytest.fixture(scope="module")
def comoving_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("comoving")
    pos, vel = cc.blob(800, 1000.0, (5000, 5000, 5000), seed=31)
    cc.write_ics(work / "ics.dat", {1: pos}, {1: vel}, {1: 0.5})
    (work / "outputs.txt").write_text("0.1\n0.1013\n0.104\n")
    params = cc.param_text(PeriodicBoundariesOn=0, TimeBegin=0.1, TimeMax=0.105, OutputListOn=1, MaxSizeTimestep=0.01,
                           TimeBetStatistics=0.01, SofteningHalo=25.0, SofteningHaloMaxPhys=1.0)
    proc = cc.run_pygadget2(work, cc.options_text("PEANOHILBERT", "SYNCHRONIZATION", "FORCETEST=0.25",
                                                  "NOPMSTEPADJUSTMENT"), params)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return work, proc, pos, vel


def test_output_list_by_scale_factor(comoving_run):
    work, proc, _pos, _vel = comoving_run
    snaps = sorted((work / "output").glob("snapshot_*"))
    times = [read_snapshot(str(s)).time for s in snaps]
    expected = [_ti_time(a, 0.1, 0.105) for a in (0.1, 0.1013, 0.104)] + [0.105]
    assert np.allclose(times, expected, rtol=1e-14, atol=0)
    for s, t in zip(snaps, times):
        assert read_snapshot(str(s)).header["redshift"] == 1 / t - 1


def test_redshift_in_info_and_no_displacement_limit(comoving_run):
    work, proc, _pos, _vel = comoving_run
    info = [line for line in (work / "output" / "info.txt").read_text().splitlines() if line.startswith("Begin Step")]
    for line in info:
        a = float(line.split("Time: ")[1].split(",")[0])
        z = float(line.split("Redshift: ")[1].split(",")[0])
        assert abs(z - (1 / a - 1)) <= 1e-5 * (1 / a)
    assert "displacement time constraint" not in proc.stdout  # NOPMSTEPADJUSTMENT


def test_velocities_in_files_are_u_over_a_three_halves(comoving_run):
    work, _proc, _pos, vel = comoving_run
    snap = read_snapshot(str(work / "output" / "snapshot_000"))  # at TimeBegin: the ICs' w back
    ids = snap.field_all("ID").astype(np.int64) - 1
    got = snap.field_all("VEL").astype(np.float64)[np.argsort(ids)]
    assert np.allclose(got, vel.astype(np.float32), rtol=1e-6, atol=1e-6)


def test_softening_capped_at_maxphys(comoving_run):
    """SofteningHalo 25 comoving, MaxPhys 1: at a = 0.1 the comoving softening is 1/a = 10, so
    the direct sums use h = 2.8·10 (not 2.8·25)."""
    work, _proc, pos, _vel = comoving_run
    rows = cc.read_forcetest(work / "output" / "forcetest.txt")
    first = rows[rows[:, 1] == rows[0, 1]][:60]
    p = pos.astype(np.float32).astype(np.float64)
    mass = np.full(len(p), float(np.float32(0.5)))
    best = {}
    for eps in (10.0, 25.0):
        out = np.zeros((len(first), 3))
        for k, x in enumerate(first[:, 3:6]):
            i = int(np.argmin(np.linalg.norm(p - x, axis=1)))
            d = np.delete(p - p[i], i, axis=0)
            r = np.linalg.norm(d, axis=1)
            out[k] = 43007.1 * ((np.delete(mass, i) * cc.spline_factor(r / (2.8 * eps)) / r ** 3)[:, None] * d).sum(axis=0)
            out[k] += 0.5 * cc.HUBBLE ** 2 * 0.3 * p[i]
        best[eps] = np.max(np.linalg.norm(first[:, 6:9] - out, axis=1) / np.linalg.norm(first[:, 6:9], axis=1))
    assert best[10.0] < 1e-5 and best[25.0] > 1e-3


def test_time_between_snapshots_as_a_factor(tmp_path):
    pos, vel = cc.blob(300, 3000.0, (5000, 5000, 5000), seed=32)
    cc.write_ics(tmp_path / "ics.dat", {1: pos}, {1: vel}, {1: 0.5})
    proc = cc.run_pygadget2(tmp_path, cc.options_text("PEANOHILBERT"),
                            cc.param_text(PeriodicBoundariesOn=0, TimeBegin=0.1, TimeMax=0.11, MaxSizeTimestep=0.01,
                                          TimeOfFirstSnapshot=0.1, TimeBetSnapshot=1.04, TimeBetStatistics=0.01))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    times = [read_snapshot(str(s)).time for s in sorted((tmp_path / "output").glob("snapshot_*"))]
    expected = [_ti_time(a, 0.1, 0.11) for a in (0.1, 0.104, 0.104 * 1.04)] + [0.11]
    assert np.allclose(times, expected, rtol=1e-14, atol=0)
