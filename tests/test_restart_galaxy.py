"""Restarts of the galaxy_fmt1 case at one rank against GADGET-2's own outputs (issue #11): a run
stopped by the stop file, by TimeLimitCPU (with ResubmitCommand) or killed with SIGKILL at
several points, continued with RestartFlag 1, ends with snapshots, energy.txt and info.txt
byte-identical to GADGET-2's uninterrupted run -- or, for a stop exactly at an output time,
with the extra snapshot GADGET-2 itself writes then (checked against the GADGET-2 binary:
formats.md §2, README trap 13)."""

import random

import numpy as np
import pytest

from reference_runs import assert_same_bytes
from restart_cases import (REFERENCE, SNAPSHOTS, assert_no_torn_file, differing, galaxy, ok,
                           start)

pytestmark = pytest.mark.usefixtures("reference_runs_present")


def _resubmit_script(work):
    script = work / "resubmit.sh"
    script.write_text("#!/bin/sh\nls output > resubmit-saw.txt\n")
    script.chmod(0o755)


def test_stop_file_after_step_2_then_restart_flag_1_gives_the_uninterrupted_run(tmp_path):
    work = galaxy(tmp_path, ResubmitOn=1, ResubmitCommand="./resubmit.sh")
    _resubmit_script(work)
    first = ok(start(work, stop_after=2))
    out = work / "output"
    assert "Begin Step 2," in first.stdout and "Begin Step 3," not in first.stdout
    assert not (work / "resubmit-saw.txt").exists() and not (out / "cont").exists()  # only at the CPU limit
    assert not (out / "stop").exists() and (out / "restart.0").exists()
    assert sorted(p.name for p in out.glob("snapshot_*")) == ["snapshot_000"]  # the next is at step 4
    second = ok(start(work, flag=1))
    assert "Begin Step 3," in second.stdout and "Begin Step 2," not in second.stdout
    assert differing(out, REFERENCE) == []
    assert (out / "restart.0.bak").exists()  # the end-of-run file replaced the stop file's
    assert not list(out.glob(".*"))  # no temporary file left


def _saved_tree(restart_file):
    from pygadget2 import restartfile

    return "tree" in restartfile.saved_groups(restart_file)


def test_the_tree_is_in_a_checkpoint_exactly_when_the_continued_run_reads_it(tmp_path):
    """With GADGET-2's galaxy parameters every step is a full step, so the domain is decomposed
    at each: the stop file's checkpoint after step 2 has no tree (the continuation above
    matches GADGET-2's run without it).  With TreeDomainUpdateFrequency 5 the tree is kept
    and drifted for five steps: the checkpoint holds it, and the continued run ends as the
    uninterrupted one."""
    rebuilt = galaxy(tmp_path, "rebuilt")
    ok(start(rebuilt, stop_after=2))
    assert not _saved_tree(rebuilt / "output" / "restart.0")
    uninterrupted, stopped = (galaxy(tmp_path, name, TreeDomainUpdateFrequency=5) for name in ("whole", "parts"))
    whole = ok(start(uninterrupted))
    assert whole.stdout.count("domain decomposition...") < whole.stdout.count("Begin Step") / 2
    ok(start(stopped, stop_after=2))
    assert _saved_tree(stopped / "output" / "restart.0")
    ok(start(stopped, flag=1))
    assert differing(stopped / "output", uninterrupted / "output") == []


def test_cpu_time_limit_at_an_output_time_resubmits_and_continues_as_gadget2(tmp_path):
    """TimeLimitCPU 0 stops after step 0, where snapshot_000 was just written: GADGET-2's
    continued run finds that output time again and writes it once more (snapshot_001, at
    time 0), so its later snapshots are the uninterrupted run's, numbered one higher."""
    work = galaxy(tmp_path, TimeLimitCPU=0, ResubmitOn=1, ResubmitCommand="./resubmit.sh")
    _resubmit_script(work)
    first = ok(start(work))
    out = work / "output"
    assert "reaching time-limit. stopping." in first.stdout and "Begin Step 1," not in first.stdout
    assert {"cont", "restart.0"} <= set((work / "resubmit-saw.txt").read_text().split())
    (work / "resubmit-saw.txt").unlink()
    from restart_cases import set_tags

    set_tags(work, TimeLimitCPU=36000, ResubmitOn=0)  # tags that may change on restart (parameters.md §6)
    ok(start(work, flag=1))
    assert not (work / "resubmit-saw.txt").exists() and not (out / "cont").exists()
    assert differing(out, REFERENCE, ["energy.txt", "info.txt", "snapshot_000"]) == []
    for k in range(1, 4):  # the uninterrupted run's snapshot k is the continued run's k + 1
        assert_same_bytes(out / ("snapshot_%03d" % (k + 1)), REFERENCE / SNAPSHOTS[k])
    from pygadget2.snapformat import read_snapshot

    extra, first_snap = read_snapshot(str(out / "snapshot_001")), read_snapshot(str(REFERENCE / "snapshot_000"))
    assert extra.header["time"] == 0.0
    assert np.array_equal(extra.data["POS"][1], first_snap.data["POS"][1])  # not drifted


# the kill points: the run then continues from the restart files of step 5 (step 6 killed),
# step 7 (snapshot_002 torn), step 3 (renaming the fifth restart file) and step 1 or 2 (the
# third or fourth restart file half written, after one of its first 40 arrays, of the 47 a
# checkpoint without the tree has); not from an output time (steps 0, 4, 8).
def _dataset_kill(seed):
    chance = random.Random(seed)
    return "dataset:%d.%d" % (chance.randint(3, 4), chance.randint(1, 40))


KILLS = [("step", "step:7"), ("snapshot", "snapshot:3"), ("commit", "commit:4")] + \
        [("checkpoint seed %d" % seed, _dataset_kill(seed)) for seed in (0, 2)]


@pytest.mark.parametrize("where,kill", KILLS, ids=[k[0] for k in KILLS])
def test_sigkill_then_restart_flag_1_gives_the_uninterrupted_run(tmp_path, where, kill):
    """A restart file after every step (CpuTimeBetRestartFile 0), SIGKILL in the middle of a step,
    of a snapshot, of a restart file or of its renaming: no torn file under a final name, and
    the run continued from the last complete restart files ends as GADGET-2's."""
    work = galaxy(tmp_path, CpuTimeBetRestartFile=0)
    killed = start(work, kill=kill)
    assert killed.returncode == -9, killed.stdout[-2000:] + killed.stderr[-2000:]
    out = work / "output"
    assert_no_torn_file(out)
    from restart_cases import set_tags

    set_tags(work, CpuTimeBetRestartFile=36000)
    ok(start(work, flag=1))
    assert differing(out, REFERENCE) == []  # the logs cut back to the checkpoint, then continued
    assert_no_torn_file(out)
    assert not list(out.glob(".*"))  # the killed writer's temporary files were removed
