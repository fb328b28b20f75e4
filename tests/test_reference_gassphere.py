"""The gas-sphere cases of GADGET-2's reference runs (adiabatic collapse, 1472 SPH particles),
re-run by pygadget2 and compared with GADGET-2's outputs (issue #9 checks): stdout (less the
`pygadget2:` lines), info.txt, energy.txt and every snapshot bit for bit, in format 3 dataset by
dataset.  The full runs (`gassphere_np1`, 889 steps, and `gassphere_np2` at 2 ranks) are marked
`slow`."""

import os

import numpy as np
import pytest

from reference_runs import MPIEXEC, REFERENCE_RUNS, assert_same_outputs, run_case

pytestmark = pytest.mark.skipif(not REFERENCE_RUNS.is_dir(),
                                reason="GADGET-2 reference runs not found at %s" % REFERENCE_RUNS)


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    done = {}

    def get(case, ranks=1):
        if case not in done:
            done[case] = run_case(case, tmp_path_factory.mktemp(case), ranks=ranks, timeout=3600)
        return done[case]

    return get


def assert_logs_and_stdout_identical(run):
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    assert run.gadget_lines() == (run.reference / "stdout.txt").read_text().splitlines()
    assert_same_outputs(run.output, run.reference / "output", ["info.txt", "energy.txt"])


def snapshot_names(run):
    return sorted(p.name for p in (run.reference / "output").glob("snapshot_*"))


def assert_snapshots_identical(run):
    names = snapshot_names(run)
    assert names and sorted(p.name for p in run.output.glob("snapshot_*")) == names
    assert_same_outputs(run.output, run.reference / "output", names)


def test_forcetest_case_identical_to_gadget(cases):
    run = cases("gassphere_forcetest")
    assert_logs_and_stdout_identical(run)
    assert_same_outputs(run.output, run.reference / "output", ["forcetest.txt"])
    assert_snapshots_identical(run)


def test_format2_with_all_extra_blocks_identical_to_gadget(cases):
    """POS VEL ID MASS U RHO HSML POT ACCE ENDT TSTP, 17 steps, every block of every file."""
    from pygadget2 import snapformat as sf

    run = cases("gassphere_extra_fmt2")
    assert_logs_and_stdout_identical(run)
    assert_snapshots_identical(run)
    layout = sf.read_snapshot(str(run.output / "snapshot_005"))
    assert {"U", "RHO", "HSML", "POT", "ACCE", "ENDT", "TSTP"} <= set(layout.data)


def test_format3_datasets_equal_gadget(cases):
    import h5py

    run = cases("gassphere_extra_fmt3")
    assert_logs_and_stdout_identical(run)
    names = snapshot_names(run)
    assert len(names) == 6
    for name in names:
        with h5py.File(run.output / name, "r") as ours, h5py.File(run.reference / "output" / name, "r") as ref:
            datasets = []
            ref.visititems(lambda key, obj: datasets.append(key) if isinstance(obj, h5py.Dataset) else None)
            assert "PartType0/InternalEnergy" in datasets and "PartType0/RateOfChangeOfEntropy" in datasets
            for key in datasets:
                a, b = ours[key][()], ref[key][()]
                assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), (name, key)
            for attr, value in ref["Header"].attrs.items():
                assert np.array_equal(ours["Header"].attrs[attr], value), (name, attr)


@pytest.mark.slow
def test_gassphere_np1_full_run_identical_to_gadget(cases):
    """t = 0 -> 3, 889 steps: stdout, info.txt, energy.txt and all 16 snapshots."""
    run = cases("gassphere_np1")
    assert_logs_and_stdout_identical(run)
    assert_snapshots_identical(run)


@pytest.mark.slow
@pytest.mark.mpi
def test_gassphere_np2_at_two_ranks_identical_to_gadget(cases):
    """The same at 2 ranks against GADGET-2's np-2 run (density and hydro export/import)."""
    if not os.path.exists(MPIEXEC):
        pytest.skip("no mpiexec next to the interpreter")
    run = cases("gassphere_np2", ranks=2)
    assert_logs_and_stdout_identical(run)
    assert_snapshots_identical(run)
