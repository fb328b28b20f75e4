"""Restart files that must not be used, and parameter files that GADGET-2 would half ignore
(issue #11; spec parameters.md §6, formats.md §7): each is refused before anything in OutputDir
is written, with the reason, and the intact `.bak` set is named with the commands to use it."""

import shutil

import pytest

from pygadget2 import restartfile as rf
from restart_cases import final_name_files, galaxy, ok, set_tags, start

pytestmark = pytest.mark.usefixtures("reference_runs_present")

CASE = "galaxy_fmt1"


@pytest.fixture(scope="module")
def two_checkpoints(tmp_path_factory):
    """galaxy_fmt1 stopped after step 0, continued and stopped after step 1: restart.0 is the
    second checkpoint, restart.0.bak the first."""
    work = galaxy(tmp_path_factory.mktemp("two"))
    (work / "output" / "stop").write_text("")
    ok(start(work))
    ok(start(work, flag=1, stop_after=1))
    out = work / "output"
    assert [rf.read_summary(out / n)["checkpoint"] for n in ("restart.0", "restart.0.bak")] == [2, 1]
    return work


@pytest.fixture
def work(two_checkpoints, tmp_path):
    target = tmp_path / "runs" / CASE
    shutil.copytree(two_checkpoints, target)
    (tmp_path / "ICs").symlink_to((two_checkpoints.parent.parent / "ICs").resolve())
    return target


def _refused(work, code=1):
    """Run RestartFlag 1, expect a refusal; OutputDir must be unchanged."""
    before = final_name_files(work / "output")
    result = start(work, flag=1)
    assert result.returncode == code, result.stdout[-3000:] + result.stderr[-3000:]
    assert final_name_files(work / "output") == before
    return result.stdout


OFFER = ("pygadget2: the previous restart files (checkpoint 1) are intact: output/restart.0.bak; to "
         "continue from them, move them in place (mv output/restart.0.bak output/restart.0) and "
         "start again with RestartFlag 1\n")


def test_a_flipped_byte_is_refused_and_the_bak_offered_then_used(work):
    path = work / "output" / "restart.0"
    from pygadget2 import restartfile

    offset = restartfile.array_address(path, "run/P/vel") + 1000
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))
    stdout = _refused(work)
    assert ("pygadget2: RestartFlag 1: cannot continue from output/restart.0: damaged: its checksum "
            "does not match (array run/P/vel in dataset /data)\n" + OFFER) in stdout
    (work / "output" / "restart.0.bak").rename(path)  # what the message says
    result = ok(start(work, flag=1, stop_after=1))
    assert "Begin Step 1," in result.stdout and "Begin Step 2," not in result.stdout


def test_a_truncated_file_is_refused(work):
    path = work / "output" / "restart.0"
    size = path.stat().st_size
    with open(path, "r+b") as handle:
        handle.truncate(size - 4096)
    stdout = _refused(work)
    assert ("cannot continue from output/restart.0: truncated: the file has %d bytes, its writer "
            "wrote %d\n" % (size - 4096, size) + OFFER) in stdout


def test_a_file_that_is_not_a_pygadget2_restart_file(work):
    (work / "output" / "restart.0.bak").unlink()
    (work / "output" / "restart.0").write_bytes(bytes(range(256)) * 64)  # e.g. GADGET-2's raw dump
    stdout = _refused(work)
    assert ("cannot continue from output/restart.0: is not a pygadget2 restart file (GADGET-2's own "
            "restart files are raw memory images that pygadget2 cannot read; continue from a "
            "snapshot with RestartFlag 2)\n") in stdout


def test_restart_files_of_other_options_are_refused(work):
    with open(work / "Makefile.options", "a") as handle:
        handle.write("OPT += -DOUTPUTPOTENTIAL\n")
    stdout = _refused(work)
    assert ("pygadget2: RestartFlag 1: output/restart.0 was written with other options; this run "
            "differs by: +OUTPUTPOTENTIAL (+ only here, - only in the restart files)\n") in stdout


def _reseal(path, **changes):
    summary = rf.read_summary(path)
    for key in ("format", "version", "bytes", "checksum"):
        del summary[key]
    summary.update(changes)
    rf.seal(path, summary)


def test_a_file_of_another_run_in_the_set_is_refused(work):
    out = work / "output"
    shutil.copy(out / "restart.0", out / "restart.1")
    _reseal(out / "restart.0", ranks=2)
    _reseal(out / "restart.1", ranks=2, rank=1, run="0123456789abcdef")
    stdout = _refused(work)
    run_id = rf.read_summary(out / "restart.0")["run"]
    assert ("pygadget2: RestartFlag 1: cannot continue from output/restart.1: belongs to another run "
            "than output/restart.0 (run id 0123456789abcdef, not %s)\n" % run_id) in stdout


def test_tags_gadget2_takes_from_the_restart_files_may_not_change(work):
    set_tags(work, SofteningHalo="1.1", ErrTolTheta="0.6", TimeLimitCPU="100", SnapFormat="2")
    stdout = _refused(work)
    assert ("pygadget2: RestartFlag 1: galaxy_fmt1.param changes tags that GADGET-2 takes from the "
            "restart files (it would silently keep the old values):\n"
            "pygadget2:   ErrTolTheta: 0.5 in the restart files, 0.6 in galaxy_fmt1.param:72\n"
            "pygadget2:   SofteningHalo: 1 in the restart files, 1.1 in galaxy_fmt1.param:109\n"
            "pygadget2: set them back, or start from a snapshot with RestartFlag 2\n") in stdout


def test_a_smaller_time_max_is_refused_as_gadget2_does(work):
    set_tags(work, TimeMax="0.01")
    stdout = _refused(work, code=556 & 255)
    assert ("\nAll.TimeMax has been changed in the parameterfile\nNeed to adjust integer timeline\n\n\n"
            "\nIt is not allowed to reduce All.TimeMax\n\n"
            "task 0: endrun called with an error level of 556\n") in stdout


def test_no_restart_file_at_all(work):
    for path in (work / "output").glob("restart.*"):
        path.unlink()
    stdout = _refused(work, code=7870 & 255)
    assert "Restart file 'output/restart.0' not found.\ntask 0: endrun called with an error level of 7870\n" in stdout


def test_the_tags_gadget2_takes_from_the_new_parameter_file_may_change(work):
    """A larger TimeMax (GADGET-2's readjust_timebase: its messages, the timeline halved, checked
    against the GADGET-2 binary for this case), other output settings and CPU limits."""
    set_tags(work, TimeMax="0.03125", TimeBetStatistics="0.001", SnapFormat="2", TimeLimitCPU="5000",
             MaxSizeTimestep="0.02", BufferSize="10")
    result = ok(start(work, flag=1, stop_after=2))
    assert ("\nAll.TimeMax has been changed in the parameterfile\nNeed to adjust integer timeline\n\n\n"
            "\nSetting next time for snapshot file to Time_next= 0.0078125\n") in result.stdout
    assert "Communication buffer has room for 201648 particles in gravity computation" in result.stdout
    assert "Begin Step 2, Time: 0.00390625, Systemstep: 0.00195312" in result.stdout
