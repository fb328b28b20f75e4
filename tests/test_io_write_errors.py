"""Failed writes and their temporary files (issue 7 part 7): a full disk is reported with the
OS's reason and the file name (GADGET-2's own message line first in the run); temporary files
left by a killed writer or a failed rename are removed by a later writer of the same targets,
never a live writer's (pygadget2.atomicwrite, pygadget2.io, pygadget2-convert)."""

import errno
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from pygadget2 import atomicwrite, io, snapformat as sf
from pygadget2.endrun import EndRun
from pygadget2.tools import convert
from small_ics import write_small_ic
from test_io_savepositions import _run_from_ic

FULL = "/dev/full"  # every write fails with ENOSPC: a full disk without a mount


def _disk_full(monkeypatch):
    """Make snapformat's writers create their (temporary) file, then write into /dev/full."""
    if not os.path.exists(FULL):
        pytest.skip("no /dev/full")
    real_open = open

    def full_open(path, mode="r", *args, **kwargs):
        if "w" not in mode:
            return real_open(path, mode, *args, **kwargs)
        real_open(path, mode).close()
        return real_open(FULL, mode, *args, **kwargs)

    monkeypatch.setattr(sf, "open", full_open, raising=False)


def test_array_writes_keep_the_os_reason():
    """numpy's tofile reports a short write without errno; the writer's errors carry ENOSPC."""
    if not os.path.exists(FULL):
        pytest.skip("no /dev/full")
    with pytest.raises(OSError) as err:
        with open(FULL, "wb") as fh:
            sf._write_array(fh, np.zeros(1 << 16, "<f4"), "<")
    assert err.value.errno == errno.ENOSPC


def test_snapshot_write_on_a_full_disk(shared_dir, tmp_path, monkeypatch):
    run, _ = _run_from_ic(shared_dir, "galaxy_fmt1", 1, tmp_path)
    (tmp_path / "snapshot_000").write_bytes(b"previous")
    _disk_full(monkeypatch)
    with pytest.raises(EndRun) as err:
        io.savepositions(run, 0)
    path = str(tmp_path / "snapshot_000")
    lines = err.value.message.splitlines()
    assert err.value.code == 777 and lines[0] == "I/O error (fwrite) on task=0 has occured: No space left on device"
    assert lines[1].startswith("pygadget2: cannot write '%s' (as the temporary file '%s" % (path, atomicwrite.temp_name(path)))
    assert lines[1].endswith("now removed): No space left on device")
    assert sorted(os.listdir(tmp_path)) == ["snapshot_000"] and open(path, "rb").read() == b"previous"


def test_snapshot_file_that_cannot_be_created(shared_dir, tmp_path):
    run, _ = _run_from_ic(shared_dir, "galaxy_fmt1", 1, tmp_path)
    run.params.OutputDir = str(tmp_path / "missing") + "/"
    with pytest.raises(EndRun) as err:
        io.savepositions(run, 0)
    path = str(tmp_path / "missing" / "snapshot_000")
    assert err.value.code == 123 and err.value.message.startswith(
        "can't open file `%s' for writing snapshot.\npygadget2: cannot create the temporary file" % path)
    assert err.value.message.endswith(": No such file or directory\n")


@pytest.mark.parametrize("fmt", ["1", "3"])
def test_convert_names_the_file_and_the_reason(tmp_path, monkeypatch, capsys, fmt):
    (src,) = write_small_ic(tmp_path / "ic")
    if fmt == "3":
        import h5py

        monkeypatch.setattr(h5py, "File", lambda *a, **k: (_ for _ in ()).throw(
            OSError(errno.ENOSPC, "Can't synchronously write data (errno = 28, error message = "
                                  "'No space left on device')")))
        target = str(tmp_path / "out.hdf5")
    else:
        _disk_full(monkeypatch)
        target = str(tmp_path / "out")
    assert convert.main([src, str(tmp_path / "out"), "--format", fmt]) == 2
    err = capsys.readouterr().err
    assert "'%s'" % target in err and err.rstrip().endswith(": No space left on device")
    assert sorted(os.listdir(tmp_path)) == ["ic"]


def _dead_pid():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_temporary_files_removed_live_ones_kept(tmp_path, capsys):
    (src,) = write_small_ic(tmp_path / "ic")
    target = tmp_path / "out"
    dead = atomicwrite.temp_name(target, _dead_pid())
    live_child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = atomicwrite.temp_name(target, live_child.pid)
        other_host = str(tmp_path / (".out.tmp%d@not-%s" % (_dead_pid(), socket.gethostname())))
        other_target = atomicwrite.temp_name(tmp_path / "out2", _dead_pid())
        for name in (dead, live, other_host, other_target):
            open(name, "wb").close()
        assert convert.main([src, str(target)]) == 0
        assert not os.path.exists(dead)
        assert all(os.path.exists(n) for n in (live, other_host, other_target))
        assert "pygadget2: removed the stale temporary file '%s'" % dead in capsys.readouterr().err
    finally:
        live_child.kill()
        live_child.wait()


def test_a_killed_writer_leaves_a_temporary_file_the_next_writer_removes(tmp_path, capsys):
    (src,) = write_small_ic(tmp_path / "ic")
    target = tmp_path / "out"
    code = ("import sys, time\nfrom pygadget2 import snapformat as sf\n"
            "def stuck(path, *args, **kwargs):\n    open(path, 'wb').write(b'partial')\n"
            "    print('writing', flush=True)\n    time.sleep(60)\n"
            "sf.write_binary_file = stuck\nsf.write_snapshot(sf.read_snapshot(sys.argv[1]), sys.argv[2])\n")
    child = subprocess.Popen([sys.executable, "-c", code, src, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "writing\n"
    finally:
        child.kill()
        child.wait()
    (left,) = [name for name in os.listdir(tmp_path) if name.startswith(".out.tmp")]
    assert str(child.pid) in left
    assert convert.main([src, str(target)]) == 0
    assert sorted(os.listdir(tmp_path)) == ["ic", "out"]
    assert "removed the stale temporary file '%s'" % (tmp_path / left) in capsys.readouterr().err


def test_the_run_removes_stale_temporary_files_of_its_snapshots(shared_dir, tmp_path):
    run, _ = _run_from_ic(shared_dir, "galaxy_fmt1", 1, tmp_path)
    stale = [atomicwrite.temp_name(tmp_path / name, _dead_pid()) for name in ("snapshot_003", "snapshot_012.hdf5")]
    foreign = atomicwrite.temp_name(tmp_path / "other_003", _dead_pid())
    for name in stale + [foreign]:
        open(name, "wb").close()
    io.savepositions(run, 0)
    assert sorted(os.listdir(tmp_path)) == sorted([os.path.basename(foreign), "snapshot_000"])


def test_failed_rename_removes_the_temporary_file(tmp_path, monkeypatch, capsys):
    (src,) = write_small_ic(tmp_path / "ic")
    target = tmp_path / "out"
    target.write_bytes(b"old")

    def refuse(src, dst):
        raise OSError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(os, "replace", refuse)
    assert convert.main([src, str(target)]) == 2
    err = capsys.readouterr().err
    assert "cannot rename the complete temporary file" in err and "to '%s': Permission denied" % target in err
    assert sorted(os.listdir(tmp_path)) == ["ic", "out"] and target.read_bytes() == b"old"
