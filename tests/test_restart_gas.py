"""Restarts of a gas run (issue #11 with the gas of issue #9): GADGET-2's gassphere (1472 SPH
particles, adiabatic collapse; TreeDomainUpdateFrequency 0.1, so that some checkpoints hold the
kept tree) to TimeMax 0.3, stopped by the stop file or by TimeLimitCPU and continued with
RestartFlag 1, at 1 and at 2 ranks: snapshots, energy.txt and info.txt byte-identical to the
uninterrupted run's at the same rank count (the SPH fields, the smoothing lengths' brackets
and the predicted gas quantities all go through the restart files)."""

import pytest

from restart_cases import differing, galaxy, ok, set_tags, start

pytestmark = [pytest.mark.mpi, pytest.mark.usefixtures("reference_runs_present")]

CASES = {1: "gassphere_np1", 2: "gassphere_np2"}
SHORT = dict(TimeMax="0.3")  # about 27 steps; snapshots at t = 0, 0.2 and the final one
SNAPSHOTS = ["snapshot_000", "snapshot_001", "snapshot_002"]
OUTPUTS = SNAPSHOTS + ["energy.txt", "info.txt"]
RANKS = [1, 2]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """{ranks: the output directory of the uninterrupted short run}."""
    outputs = {}
    for ranks in RANKS:
        work = galaxy(tmp_path_factory.mktemp("whole%d" % ranks), case=CASES[ranks], **SHORT)
        ok(start(work, ranks=ranks))
        assert sorted(p.name for p in (work / "output").glob("snapshot_*")) == SNAPSHOTS
        outputs[ranks] = work / "output"
    return outputs


@pytest.mark.parametrize("ranks", RANKS)
def test_stop_file_then_restart_flag_1(uninterrupted, ranks, tmp_path):
    work = galaxy(tmp_path, case=CASES[ranks], **SHORT)
    first = ok(start(work, ranks=ranks, stop_after=13))  # between the outputs at t = 0 and 0.2
    assert "Begin Step 14," not in first.stdout and "Begin Step 13," in first.stdout
    assert sorted(p.name for p in (work / "output").glob("restart.?")) == \
        ["restart.%d" % rank for rank in range(ranks)]
    continued = ok(start(work, flag=1, ranks=ranks))
    assert "Begin Step 14," in continued.stdout and "Begin Step 13," not in continued.stdout
    assert differing(work / "output", uninterrupted[ranks], OUTPUTS) == []


@pytest.mark.parametrize("ranks", RANKS)
def test_cpu_time_limit_then_restart_flag_1(uninterrupted, ranks, tmp_path):
    """TimeLimitCPU 0 stops after step 0, an output time: GADGET-2's continued run writes that
    output time once more (snapshot_001 at t = 0), then the uninterrupted run's snapshots
    numbered one higher."""
    work = galaxy(tmp_path, case=CASES[ranks], TimeLimitCPU=0, **SHORT)
    first = ok(start(work, ranks=ranks))
    assert "reaching time-limit. stopping." in first.stdout and "Begin Step 1," not in first.stdout
    set_tags(work, TimeLimitCPU=36000)
    ok(start(work, flag=1, ranks=ranks))
    out, whole = work / "output", uninterrupted[ranks]
    assert differing(out, whole, ["snapshot_000", "energy.txt", "info.txt"]) == []
    for k in (1, 2):
        continued = (out / ("snapshot_%03d" % (k + 1))).read_bytes()
        assert continued == (whole / SNAPSHOTS[k]).read_bytes()
