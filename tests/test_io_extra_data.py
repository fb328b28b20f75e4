"""Unknown blocks and trailing bytes after the standard blocks (issue 7 part 7): GADGET-2 reads
such files (it stops after the blocks it needs), so the reader reads what is there and names
what is extra -- file, byte offset, size -- in pygadget2-info, -convert, -compare and the run."""

import os
import shutil

import numpy as np
import pytest

from pygadget2 import read_ic, snapformat as sf
from pygadget2.tools import compare, convert, info
from small_ics import record, small_snapshot, write_small_ic
from test_io_read_ic import make_run


@pytest.fixture
def galaxy_copy(shared_dir, tmp_path):
    src = os.path.join(shared_dir, "reference/ICs/galaxy_littleendian.dat")
    path = tmp_path / "galaxy.dat"
    shutil.copy(src, path)
    os.chmod(path, 0o644)
    return src, str(path)


def _append(path, data):
    with open(path, "ab") as fh:
        fh.write(data)


def test_trailing_bytes_after_format1_blocks(galaxy_copy, capsys):
    src, path = galaxy_copy
    size = os.path.getsize(src)
    _append(path, b"garbage")
    layout = sf.scan_file(path)
    assert [b.name for b in layout.blocks] == ["POS", "VEL", "ID", "TRAILING"]
    extra = layout.blocks[-1]
    assert (extra.kind, extra.offset, extra.nbytes) == ("trailing", size, 7)
    np.testing.assert_array_equal(sf.read_snapshot(path).get("POS", 2), sf.read_snapshot(src).get("POS", 2))
    assert info.main([path]) == 0
    out = capsys.readouterr().out
    line = next(l for l in out.splitlines() if l.strip().startswith("TRAILING"))
    assert line.split()[3:5] == [str(size), "7"] and "trailing bytes" in line
    assert "note: file '%s': 7 bytes at byte offset %d after the last block are not a block" % (path, size) in out


def test_extra_block_after_format1_blocks(galaxy_copy, tmp_path, capsys):
    src, path = galaxy_copy
    size = os.path.getsize(src)
    _append(path, record(b"x" * 40))
    extra = sf.scan_file(path).blocks[-1]
    assert (extra.kind, extra.offset, extra.nbytes) == ("unknown", size + 4, 40)
    assert info.main([path]) == 0
    out = capsys.readouterr().out
    assert "unknown block at byte offset %d (40 bytes)" % (size + 4) in out
    # format 1 keeps the block, byte for byte; format 2 cannot label it and says so
    assert convert.main([path, str(tmp_path / "same")]) == 0
    assert (tmp_path / "same").read_bytes() == open(path, "rb").read()
    capsys.readouterr()
    assert convert.main([path, str(tmp_path / "f2"), "--format", "2"]) == 0
    err = capsys.readouterr().err
    assert "warning: file '%s': unknown block at byte offset %d (40 bytes): not written" % (path, size + 4) in err
    # a file equals itself; the original lacks the block
    assert compare.main([path, path]) == 0
    rep = compare.compare_snapshots(path, src)
    assert not rep.ok and rep.extra == ["file '%s': unknown block at byte offset %d (40 bytes) only in A"
                                        % (path, size + 4)]
    assert compare.compare_snapshots(path, str(tmp_path / "same")).ok


def test_broken_record_after_the_standard_blocks_is_not_an_error(tmp_path):
    """GADGET-2 never reads past the ID block of a collisionless IC: a record whose markers
    disagree there is reported as trailing bytes, not refused."""
    (path,) = write_small_ic(tmp_path / "ic")
    size = os.path.getsize(path)
    _append(path, np.array([8], "<i4").tobytes() + bytes(8) + np.array([9], "<i4").tobytes())
    extra = sf.scan_file(path).blocks[-1]
    assert (extra.kind, extra.offset, extra.nbytes) == ("trailing", size, 16)
    assert "block markers disagree: leading 8, trailing 9" in extra.note


def test_format2_unknown_block_and_trailing_bytes(tmp_path, capsys):
    (path,) = write_small_ic(tmp_path / "ic", fmt=2)
    size = os.path.getsize(path)
    label = np.array([8], "<i4").tobytes() + b"AGE " + np.array([20], "<i4").tobytes() + np.array([8], "<i4").tobytes()
    _append(path, label + record(b"y" * 12) + b"zz")
    blocks = sf.scan_file(path).blocks
    assert [(b.name, b.kind) for b in blocks[-2:]] == [("AGE ", "unknown"), ("TRAILING", "trailing")]
    assert (blocks[-2].offset, blocks[-2].nbytes) == (size + 20, 12)
    assert (blocks[-1].offset, blocks[-1].nbytes) == (size + 36, 2)
    snap = sf.read_snapshot(path)
    assert [(e.info.label, e.raw) for e in snap.extra] == [(b"AGE ", b"y" * 12), (b"", None)]
    assert compare.compare_snapshots(path, path).ok
    # format 2 keeps the labelled block (the trailing bytes go, with a warning); format 1 would
    # lose the label, so it leaves the block out and says so
    assert convert.main([path, str(tmp_path / "f2")]) == 0
    assert (tmp_path / "f2").read_bytes() == open(path, "rb").read()[:-2]
    assert "2 bytes at byte offset %d after the last block" % (size + 36) in capsys.readouterr().err
    assert convert.main([path, str(tmp_path / "f1"), "--format", "1"]) == 0
    assert "unknown block 'AGE ' at byte offset %d (12 bytes): not written" % (size + 20) in capsys.readouterr().err
    assert not sf.scan_file(tmp_path / "f1").extras()


def test_the_run_reads_such_an_ic_and_warns(tmp_path, capsys):
    (path,) = write_small_ic(tmp_path / "ic", n=40)
    size = os.path.getsize(path)
    _append(path, record(b"q" * 24) + b"tail")
    run = make_run()
    read_ic.read_ic(run, path)
    captured = capsys.readouterr()
    assert "reading done." in captured.out and "warning" not in captured.out
    assert ("pygadget2: warning: file '%s': unknown block at byte offset %d (24 bytes); ignored"
            % (path, size + 4)) in captured.err
    assert "pygadget2: warning: file '%s': 4 bytes at byte offset %d after the last block" % (path, size + 32) \
        in captured.err
    np.testing.assert_array_equal(run.P.pos, small_snapshot(n=40).get("POS", 1))
