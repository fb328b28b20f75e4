"""GADGET-2's lcdm cases (32³ gas + 32³ dark matter, periodic, PMGRID=128) re-run by pygadget2
and compared with GADGET-2's outputs (issue 10).

* `lcdm_forcetest` at step 0 through its collisionless twin: the same ICs with the gas
  particles made collisionless (type 2, the same softening): gravity does not see the
  difference at step 0, so GADGET-2's forcetest.txt of the gas run is the reference — the same
  particles, the Ewald direct sums, the tree forces and the tree + PM forces;
* `lcdm_forcetest` itself (every tested step) and `lcdm_gas_np1` / `np2` (whole runs, marked
  `slow`: about 3 minutes each here), with gas.

The PM forces cannot have GADGET-2's bits (FFTW 2's single-precision FFT rounds differently,
see pm_mesh.py): tree + PM forces are required within median 1e-5 and 99th percentile 1e-3.
"""

import os
from pathlib import Path

import numpy as np
import pytest

import cosmo_cases as cc
from pygadget2.parameters import with_values
from reference_runs import REFERENCE_ICS, REFERENCE_RUNS, run_case

pytestmark = pytest.mark.skipif(not REFERENCE_RUNS.is_dir(),
                                reason="GADGET-2 reference runs not found at %s" % REFERENCE_RUNS)

FFT_ULP_RATIO = 1.25  # measured: at most 1.17 at np1 and at np2 (README)


@pytest.fixture(scope="module")
def table_cache():
    return Path(os.environ.get("PYGADGET2_CACHE_DIR", cc.REPO / ".pygadget2-cache")) / "test-ewald-tables"


def _edit_param(path, **values):
    path.write_text(with_values(path.read_text(), values))


def _rel(a, b):
    return np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)


def _by_position(rows):
    return rows[np.lexsort(rows[:, 3:6].T)]


def _matched(ours, ref):
    """Rows of `ours` in the order of the nearest positions of `ref` (positions may differ in
    the last digits after step 0)."""
    assert ours.shape == ref.shape
    order = [int(np.argmin(np.sum((ours[:, 3:6] - x) ** 2, axis=1))) for x in ref[:, 3:6]]
    assert len(set(order)) == len(order)
    assert np.allclose(ours[order, 3:6], ref[:, 3:6], rtol=1e-5, atol=1e-2)
    return ours[order], ref


def _check_forcetest_step(ours, ref, same_positions=True):
    """The same particles; the direct sums within 1e-6; tree + PM median 1e-5, p99 1e-3.  After
    step 0 the positions themselves differ by the PM kicks' rounding (a few 1e-7), so do the
    direct sums of a few particles then."""
    ours, ref = (_by_position(ours), _by_position(ref)) if same_positions else _matched(ours, ref)
    assert ours.shape == ref.shape
    direct = _rel(ours[:, 6:9], ref[:, 6:9])
    if same_positions:
        assert np.array_equal(ours[:, 3:6], ref[:, 3:6])
        assert np.max(direct) <= 1e-6, np.max(direct)
    else:
        assert np.median(direct) <= 1e-6 and np.max(direct) <= 1e-4, (np.median(direct), np.max(direct))
    treepm = _rel(ours[:, 12:15], ref[:, 12:15])
    assert np.median(treepm) <= 1e-5 and np.percentile(treepm, 99) <= 1e-3
    return direct, treepm


def test_lcdm_forcetest_step0_through_the_collisionless_twin(tmp_path, table_cache):
    def twin(workdir):
        cc.gas_as_collisionless(REFERENCE_ICS / "lcdm_gas_littleendian.dat", workdir / "lcdm_dm.dat")
        _edit_param(workdir / "lcdm_forcetest.param", InitCondFile="lcdm_dm.dat", SofteningDisk="600.0",
                    SofteningDiskMaxPhys="600.0", TimeMax="0.092", MaxSizeTimestep="0.006")
        cc.ewald_table_copy(table_cache, workdir)

    run = run_case("lcdm_forcetest", tmp_path, prepare=twin, extra_env={"NUMBA_NUM_THREADS": "2"})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "Task=0  FFT-Slabs=128" in run.stdout and "\nAllocated 26.0742 MByte for FFT data.\n" in run.stdout
    ours = cc.read_forcetest(run.output / "forcetest.txt")
    ref = cc.read_forcetest(run.reference / "output" / "forcetest.txt")
    step0 = ref[ref[:, 1] == ref[0, 1]]
    ours0 = ours[ours[:, 1] == ref[0, 1]]
    _direct, _treepm = _check_forcetest_step(ours0, step0)
    # the short-range tree forces themselves are GADGET-2's to the printed digits
    assert np.array_equal(_by_position(ours0)[:, 9:12], _by_position(step0)[:, 9:12])


def test_lcdm_forcetest_every_tested_step(tmp_path, table_cache):
    run = run_case("lcdm_forcetest", tmp_path, prepare=lambda w: cc.ewald_table_copy(table_cache, w),
                   extra_env={"NUMBA_NUM_THREADS": "2"})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    ours = cc.read_forcetest(run.output / "forcetest.txt")
    ref = cc.read_forcetest(run.reference / "output" / "forcetest.txt")
    assert np.array_equal(np.unique(ours[:, 1]), np.unique(ref[:, 1]))
    for t in np.unique(ref[:, 1]):
        _check_forcetest_step(ours[ours[:, 1] == t], ref[ref[:, 1] == t], same_positions=(t == ref[0, 1]))


# --------------------------------------------------------------------------------------------
# the whole lcdm_gas runs (slow; they need SPH)
# --------------------------------------------------------------------------------------------

def _identical_leading_steps(ours, ref):
    steps = 0
    for a, b in zip(ours.read_text().splitlines(), ref.read_text().splitlines()):
        if a != b:
            break
        steps += a.startswith("Begin Step")
    return steps


def _rms_distance(a, b, box):
    from pygadget2.snapformat import read_snapshot

    sa, sb = read_snapshot(str(a)), read_snapshot(str(b))
    ia, ib = np.argsort(sa.field_all("ID")), np.argsort(sb.field_all("ID"))
    d = sa.field_all("POS")[ia].astype(np.float64) - sb.field_all("POS")[ib].astype(np.float64)
    d -= box * np.round(d / box)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def _lcdm_gas(tmp_path, table_cache, case, nproc):
    run = run_case(case, tmp_path, prepare=lambda w: cc.ewald_table_copy(table_cache, w),
                   extra_env={"NUMBA_NUM_THREADS": "1"}, timeout=6 * 3600, ranks=nproc)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return run


@pytest.mark.slow
@pytest.mark.parametrize("case,other", [("lcdm_gas_np1", "lcdm_gas_np2"), ("lcdm_gas_np2", "lcdm_gas_np1")])
def test_lcdm_gas_whole_run(tmp_path, table_cache, case, other):
    from pygadget2.tools.ics.powerspec import snapshot_power

    run = _lcdm_gas(tmp_path, table_cache, case, 2 if case.endswith("np2") else 1)
    steps = _identical_leading_steps(run.output / "info.txt", run.reference / "output" / "info.txt")
    print("info.txt identical for the first %d steps" % steps)
    assert steps >= 100
    box = 50000.0
    ref_dir, other_dir = run.reference / "output", REFERENCE_RUNS / other / "output"
    ratios = {}
    for snap in sorted(ref_dir.glob("snapshot_*")):
        ours = _rms_distance(run.output / snap.name, snap, box)
        gadget = _rms_distance(other_dir / snap.name, snap, box)
        ratios[snap.name] = ours / gadget
        print("%s: rms distance to GADGET-2 %.3e, GADGET-2 %s's %.3e (ratio %.2f)"
              % (snap.name, ours, other, gadget, ours / gadget))
    # FFTW 2's own rounding of the PM mesh is larger than GADGET-2's spread between rank counts
    # while the runs differ by single float ulps (the first snapshots); once the differences
    # have grown to physical size, no further than GADGET-2 from itself (README)
    assert max(ratios.values()) <= FFT_ULP_RATIO, ratios
    assert ratios[max(ratios)] <= 1.05, ratios
    last = sorted(ref_dir.glob("snapshot_*"))[-1].name
    p_ours, _ = snapshot_power(str(run.output / last), box=box, ngrid=64)
    p_ref, _ = snapshot_power(str(ref_dir / last), box=box, ngrid=64)
    low = p_ref.k < p_ref.k_nyquist / 2
    assert np.all(np.abs(p_ours.power[low] / p_ref.power[low] - 1) < 0.01)
