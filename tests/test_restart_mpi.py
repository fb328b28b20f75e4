"""Restarts at two MPI ranks (issue #11): galaxy_np2 to TimeMax 2^-6 stopped by the stop file or
by TimeLimitCPU, or killed while the ranks rename their restart files, continued with RestartFlag
1 at two ranks: byte-identical to the uninterrupted two-rank run.  Written at two ranks and
continued at one and at four: within GADGET-2's own rank-count spread (the reference README:
galaxy np 1 vs np 2 |dpos| rms 1.6e-5, max 1.9e-3 at t = 0.25), with info.txt unchanged."""

import shutil

import numpy as np
import pytest

from reference_runs import assert_same_bytes
from restart_cases import REFERENCE, differing, galaxy, ok, start

pytestmark = [pytest.mark.mpi, pytest.mark.usefixtures("reference_runs_present")]

CASE = "galaxy_np2"
SHORT = dict(TimeMax="0.015625")  # nine steps; snapshot_000 at the start, snapshot_001 at the end
OUTPUTS = ["snapshot_000", "snapshot_001", "energy.txt", "info.txt"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    work = galaxy(tmp_path_factory.mktemp("whole"), case=CASE, **SHORT)
    ok(start(work, ranks=2))
    return work / "output"


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """The run stopped by the stop file after step 3 (a directory to copy)."""
    work = galaxy(tmp_path_factory.mktemp("stopped"), case=CASE, **SHORT)
    result = ok(start(work, ranks=2, stop_after=3))
    assert "Begin Step 4," not in result.stdout
    assert sorted(p.name for p in (work / "output").glob("restart.*")) == ["restart.0", "restart.1"]
    return work


def _copy(work, tmp_path):
    target = tmp_path / "runs" / CASE
    shutil.copytree(work, target, symlinks=True)
    (tmp_path / "ICs").symlink_to((work.parent.parent / "ICs").resolve())
    return target


def test_stop_file_then_restart_flag_1_at_two_ranks(stopped, uninterrupted, tmp_path):
    work = _copy(stopped, tmp_path)
    result = ok(start(work, flag=1, ranks=2))
    assert "Begin Step 4," in result.stdout and "Begin Step 3," not in result.stdout
    assert differing(work / "output", uninterrupted, OUTPUTS) == []


def test_cpu_time_limit_then_restart_flag_1_at_two_ranks(uninterrupted, tmp_path):
    """Stopped after step 0, an output time: GADGET-2's extra snapshot_001 at time 0, then the
    uninterrupted run's final snapshot as snapshot_002."""
    work = galaxy(tmp_path, case=CASE, TimeLimitCPU=0, **SHORT)
    first = ok(start(work, ranks=2))
    assert "reaching time-limit. stopping." in first.stdout and (work / "output" / "cont").exists()
    from restart_cases import set_tags

    set_tags(work, TimeLimitCPU=36000)
    ok(start(work, flag=1, ranks=2))
    out = work / "output"
    assert differing(out, uninterrupted, ["snapshot_000", "energy.txt", "info.txt"]) == []
    assert_same_bytes(out / "snapshot_002", uninterrupted / "snapshot_001")


def test_killed_between_the_ranks_renames_continues_from_the_previous_checkpoint(uninterrupted, tmp_path):
    """Rank 1 killed after rank 0 renamed its new restart file and before renaming its own: the
    newest set is torn, the previous one is complete (rank 0's .bak, rank 1's file)."""
    work = galaxy(tmp_path, case=CASE, CpuTimeBetRestartFile=0, **SHORT)
    killed = start(work, ranks=2, kill="commit:3:1")
    assert killed.returncode != 0
    out = work / "output"
    from pygadget2.restartfile import read_summary

    assert [read_summary(out / name)["checkpoint"] for name in ("restart.0", "restart.1")] == [4, 3]
    from restart_cases import set_tags

    set_tags(work, CpuTimeBetRestartFile=36000)
    result = ok(start(work, flag=1, ranks=2))
    assert ("pygadget2: the newest restart files (checkpoint 4) are incomplete: the run was stopped "
            "while renaming them; continuing from the previous checkpoint 3: output/restart.0.bak "
            "output/restart.1") in result.stdout
    assert differing(out, uninterrupted, OUTPUTS) == []


def _positions_by_id(path):
    from pygadget2.snapformat import read_snapshot

    snap = read_snapshot(str(path))
    ids = np.concatenate([snap.data["ID"][t] for t in sorted(snap.data["ID"])])
    pos = np.concatenate([snap.data["POS"][t] for t in sorted(snap.data["POS"])]).astype(np.float64)
    return pos[np.argsort(ids)]


@pytest.mark.parametrize("ranks", [1, 4])
def test_written_at_two_ranks_continued_at_another_rank_count(stopped, ranks, tmp_path):
    work = _copy(stopped, tmp_path)
    result = ok(start(work, flag=1, ranks=ranks))
    assert ("pygadget2: the restart files were written by 2 ranks, this run has %d" % ranks) in result.stdout
    out = work / "output"
    # GADGET-2's np-1 run of the same steps (galaxy_fmt1 differs only in the output schedule)
    d = np.linalg.norm(_positions_by_id(out / "snapshot_001") - _positions_by_id(REFERENCE / "snapshot_003"), axis=1)
    assert 0 < np.sqrt(np.mean(d * d)) < 1.6e-5 and d.max() < 1.9e-3
    assert_same_bytes(out / "info.txt", REFERENCE / "info.txt")  # GADGET-2: the same at np 1 and 2
