"""Bad snapshot/IC input: clear errors naming file, block and byte offset (issue 3 §5;
GADGET-2's messages from formats.md §6.4)."""

import os

import numpy as np
import pytest

from pygadget2 import snapformat as sf


@pytest.fixture
def gas_fmt2(shared_dir):
    path = os.path.join(shared_dir, "reference/runs/gassphere_extra_fmt2/output/snapshot_001")
    return path, open(path, "rb").read()


@pytest.fixture
def galaxy_fmt1(shared_dir):
    path = os.path.join(shared_dir, "reference/ICs/galaxy_littleendian.dat")
    return path, open(path, "rb").read()


def _write(tmp_path, data, name="bad"):
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return str(path)


def _layout(path):
    return sf.scan_file(path)


def test_truncated_file(tmp_path, galaxy_fmt1):
    src, data = galaxy_fmt1
    vel = _layout(src).block("VEL")
    path = _write(tmp_path, data[: vel.offset + 1000])
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    e = err.value
    assert e.path == path and e.block == "VEL" and e.offset == vel.offset
    assert e.gadget_code == 778 and e.gadget_message.startswith("I/O error (fread)")
    assert "truncated" in str(e) and path in str(e)


def test_truncated_inside_header(tmp_path, galaxy_fmt1):
    path = _write(tmp_path, galaxy_fmt1[1][:100])
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    assert err.value.block == "HEAD" and err.value.gadget_code == 778


def test_markers_that_disagree(tmp_path, galaxy_fmt1):
    src, data = galaxy_fmt1
    pos = _layout(src).block("POS")
    data = bytearray(data)
    end = pos.offset + pos.nbytes
    data[end:end + 4] = np.array([pos.nbytes + 4], "<i4").tobytes()
    path = _write(tmp_path, data)
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    e = err.value
    assert e.block == "POS" and e.offset == pos.offset - 4 and e.gadget_code == 1889
    assert e.gadget_message == ("incorrect block-sizes detected!\nTask=0   blocknr=0  blksize1=%d  blksize2=%d\n"
                                % (pos.nbytes, pos.nbytes + 4))


def test_wrong_label_in_format2(tmp_path, gas_fmt2):
    src, data = gas_fmt2
    vel = _layout(src).block("VEL")
    label_at = vel.offset - 4 - 12  # [8]['VEL '][n][8][n] payload
    assert data[label_at:label_at + 4] == b"VEL "
    data = bytearray(data)
    data[label_at:label_at + 4] = b"XYZ "
    path = _write(tmp_path, data)
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    e = err.value
    assert e.block == "VEL" and e.offset == label_at - 4 and e.gadget_code == 1890
    # GADGET-2 prints found/expected swapped
    assert e.gadget_message == "incorrect block-structure!\nexpected 'XYZ ' but found 'VEL '\n"


def test_counts_that_disagree_with_block_sizes(tmp_path, galaxy_fmt1):
    src, data = galaxy_fmt1
    data = bytearray(data)
    npart = np.frombuffer(bytes(data[4:28]), "<i4").copy()
    npart[1] += 1
    data[4:28] = npart.tobytes()
    path = _write(tmp_path, data)
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    e = err.value
    assert e.block == "POS" and e.offset == 264 and e.gadget_code == 1889
    assert "particle count %d" % npart.sum() in str(e)


def test_missing_required_block(tmp_path, shared_dir):
    src = os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat")
    data = open(src, "rb").read()
    u = _layout(src).block("U")
    path = _write(tmp_path, data[: u.offset - 4])  # drop the whole U record
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    assert err.value.block == "U" and "missing" in str(err.value)


def test_not_a_gadget_file(tmp_path):
    path = _write(tmp_path, b"hello world, this is not a snapshot" * 10)
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    assert err.value.offset == 0 and err.value.gadget_code == 890
    assert "not a GADGET snapshot" in str(err.value)
    assert isinstance(err.value, ValueError)


def test_hdf5_without_header(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = str(tmp_path / "x.hdf5")
    with h5py.File(path, "w") as h5:
        h5.create_group("PartType1").create_dataset("Coordinates", data=np.zeros((3, 3), "f4"))
    with pytest.raises(sf.SnapshotFormatError) as err:
        sf.read_snapshot(path)
    assert err.value.path == path and "/Header" in str(err.value)


def test_nothing_overwritten_on_bad_input(tmp_path):
    from pygadget2.tools import convert

    bad = _write(tmp_path, b"garbage" * 100)
    out = tmp_path / "out"
    out.write_bytes(b"precious")
    assert convert.main([bad, str(out), "--format", "2"]) != 0
    assert out.read_bytes() == b"precious"
