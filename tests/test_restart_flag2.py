"""RestartFlag 2 (spec formats.md §2, §6.6; parameters.md §1): a run started from GADGET-2's
galaxy snapshot_001 (t = 2^-7) numbers its snapshots from atoi("001") + 1 = 2, searches the first
output strictly after the start and appends to the existing log files (checked against the
GADGET-2 binary for this case: the same snapshots, energy.txt and info.txt bytes)."""

import shutil

import pytest

from restart_cases import REFERENCE, galaxy, ok, start

pytestmark = pytest.mark.usefixtures("reference_runs_present")


def test_restart_flag_2_numbering_and_logs(tmp_path):
    work = galaxy(tmp_path, InitCondFile="start_001", TimeMax="0.0234375")
    shutil.copy(REFERENCE / "snapshot_001", work / "start_001")
    out = work / "output"
    (out / "energy.txt").write_text("an earlier run\n")
    (out / "info.txt").write_text("an earlier run\n")
    result = ok(start(work, flag=2))
    assert "\nSetting next time for snapshot file to Time_next= 0.015625\n" in result.stdout
    assert sorted(p.name for p in out.glob("snapshot_*")) == ["snapshot_002", "snapshot_003", "snapshot_004"]
    from pygadget2.snapformat import read_snapshot

    times = [float(read_snapshot(str(out / name)).header["time"]) for name in
             ("snapshot_002", "snapshot_003", "snapshot_004")]
    assert times == [0.015625, 0.0234375, 0.0234375]  # TimeMax is an output time: twice (trap 14)
    energy = (out / "energy.txt").read_text().splitlines()
    assert energy[0] == "an earlier run" and energy[1].startswith("0.0078125 ")
    assert (out / "info.txt").read_text().startswith(
        "an earlier run\n\nBegin Step 0, Time: 0.0078125, Systemstep: 0\n")
