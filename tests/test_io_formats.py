"""Snapshot formats 1/2/3 against GADGET-2's own files (pygadget2.snapformat; formats.md §1–§5, §9)."""

import filecmp
import glob
import os

import numpy as np
import pytest

from pygadget2 import snapformat as sf


def _runs(shared_dir, pattern):
    return sorted(glob.glob(os.path.join(shared_dir, "reference", "runs", "*", "output", pattern)))


def _binary_snapshots(shared_dir):
    return [p for p in _runs(shared_dir, "snapshot_*") if not p.endswith(".hdf5")]


def test_every_binary_reference_snapshot_is_written_back_byte_identical(shared_dir, tmp_path):
    paths = _binary_snapshots(shared_dir)
    assert paths, "no reference snapshots found"
    formats = set()
    for path in paths:
        snap = sf.read_snapshot(path)
        formats.add(snap.format)
        (out,) = sf.write_snapshot(snap, tmp_path / "snap")
        assert filecmp.cmp(path, out, shallow=False), path
    assert formats == {1, 2}


def test_reference_blocks_are_detected(shared_dir):
    path = os.path.join(shared_dir, "reference/runs/gassphere_extra_fmt2/output/snapshot_001")
    snap = sf.read_snapshot(path)
    assert snap.blocks() == ["POS", "VEL", "ID", "MASS", "U", "RHO", "HSML", "POT", "ACCE", "ENDT", "TSTP"]
    assert snap.get("POS", 0).shape == (snap.npart[0], 3)
    extra = os.path.join(shared_dir, "reference/runs/galaxy_extra_fmt2/output/snapshot_001")
    assert sf.read_snapshot(extra).blocks() == ["POS", "VEL", "ID", "POT", "ACCE", "TSTP"]


def test_format1_converted_to_format2_equals_gadget_format2(shared_dir, tmp_path):
    pairs = 0
    for path in _runs(shared_dir, "snapshot_*"):
        if "/galaxy_fmt1/" not in path:
            continue
        ref2 = path.replace("galaxy_fmt1", "galaxy_fmt2")
        (out,) = sf.write_snapshot(sf.read_snapshot(path), tmp_path / "s", fmt=2)
        assert filecmp.cmp(ref2, out, shallow=False), path
        pairs += 1
    assert pairs >= 2


def _h5_description(path):
    """Groups, datasets (dtype, shape, layout, data) and attributes (dtype, shape, value) of a file."""
    import h5py

    out = {}
    with h5py.File(path, "r") as h5:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = ("dataset", obj.dtype.str, obj.shape, obj.id.get_create_plist().get_layout(),
                             obj.compression, obj[()].tobytes())
            else:
                out[name] = ("group",)
            for key in obj.attrs:
                attr = obj.attrs.get_id(key)
                out[name + "@" + key] = (attr.dtype.str, attr.shape, np.asarray(obj.attrs[key]).tobytes())

        h5.visititems(visit)
    return out


def test_format3_matches_gadget_hdf5(shared_dir, tmp_path):
    pytest.importorskip("h5py")
    checked = 0
    for ref in _runs(shared_dir, "snapshot_*.hdf5"):
        expected = _h5_description(ref)
        # read back and rewrite in its own format
        (out,) = sf.write_snapshot(sf.read_snapshot(ref), tmp_path / "r", fmt=3)
        assert _h5_description(out) == expected, ref
        # the binary twin of the same run converted to format 3
        twin = ref.replace("_fmt3", "_fmt2" if "gassphere" in ref else "_fmt1")[: -len(".hdf5")]
        if os.path.exists(twin):
            (out,) = sf.write_snapshot(sf.read_snapshot(twin), tmp_path / "c", fmt=3)
            assert _h5_description(out) == expected, twin
            checked += 1
    assert checked >= 4


@pytest.mark.parametrize("name", ["galaxy", "gassphere", "lcdm_gas"])
def test_big_endian_ics_read_like_little_endian(shared_dir, name):
    little = sf.read_snapshot(os.path.join(shared_dir, "reference/ICs/%s_littleendian.dat" % name))
    big = sf.read_snapshot(os.path.join(shared_dir, "reference/ICs/%s_bigendian.dat" % name))
    assert (little.byteorder, big.byteorder) == ("<", ">")
    assert little.npart == big.npart and sum(big.npart) > 0
    assert little.blocks() == big.blocks()
    for key, _c, _n in sf.HEADER_FIELDS:
        if key != "fill":
            np.testing.assert_array_equal(np.asarray(little.header[key]), np.asarray(big.header[key]))
    for block in little.blocks():
        for t, arr in little.data[block].items():
            other = big.data[block][t]
            assert other.dtype.byteorder == ">"
            np.testing.assert_array_equal(arr, other.astype(arr.dtype))


def test_big_endian_write_round_trip(shared_dir, tmp_path):
    path = os.path.join(shared_dir, "reference/ICs/gassphere_bigendian.dat")
    snap = sf.read_snapshot(path)
    (out,) = sf.write_snapshot(snap, tmp_path / "be")
    assert filecmp.cmp(path, out, shallow=False)
    (out,) = sf.write_snapshot(snap, tmp_path / "le", byteorder="<")
    le = os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat")
    assert filecmp.cmp(le, out, shallow=False)


@pytest.mark.parametrize("fmt", [1, 2, 3])
def test_multi_file_round_trip(shared_dir, tmp_path, fmt):
    src = os.path.join(shared_dir, "reference/runs/gassphere_extra_fmt2/output/snapshot_002")
    snap = sf.read_snapshot(src)
    names = sf.write_snapshot(snap, tmp_path / "m", fmt=fmt, nfiles=3)
    suffix = ".hdf5" if fmt == 3 else ""
    assert [os.path.basename(n) for n in names] == ["m.%d%s" % (i, suffix) for i in range(3)]
    back = sf.read_snapshot(tmp_path / "m")  # base name: finds m.0, m.1, m.2
    assert back.paths == names
    assert [sum(c) for c in back.file_npart] == [491, 491, 490]
    for f, name in enumerate(names):
        layout = sf.scan_file(name)
        assert int(layout.header["num_files"]) == 3
        assert list(layout.header["npartTotal"]) == snap.npart
    for block in snap.blocks():
        np.testing.assert_array_equal(back.get(block, 0), snap.get(block, 0))
    # a member name finds the whole set too; writing it back as 3 files is byte-identical
    again = sf.read_snapshot(names[1])
    assert again.paths == names
    if fmt != 3:
        out = sf.write_snapshot(again, tmp_path / "n")
        for a, b in zip(names, out):
            assert filecmp.cmp(a, b, shallow=False)


def test_header_carry_bytes_survive_conversion(shared_dir, tmp_path):
    snap = sf.read_snapshot(os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat"))
    raw = bytearray(snap.header_raw)
    raw[192:196] = np.array([1], "<i4").tobytes()
    raw[196:256] = bytes(range(60))
    snap.header_raw = bytes(raw)
    snap.file_headers = [bytes(raw)]
    (f2,) = sf.write_snapshot(snap, tmp_path / "c2", fmt=2)
    assert sf.scan_file(f2).header_raw[192:] == bytes(raw[192:])
    (f3,) = sf.write_snapshot(snap, tmp_path / "c3", fmt=3)
    import h5py

    with h5py.File(f3, "r") as h5:
        flag = h5["Header"].attrs["Flag_Entropy_ICs"]
    assert flag.dtype == np.uint32 and flag.shape == (6,)
    assert flag[0] == 1 and flag[1:].tobytes() == bytes(range(20))


def test_interrupted_write_leaves_old_file(shared_dir, tmp_path, monkeypatch):
    src = os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat")
    snap = sf.read_snapshot(src)
    target = tmp_path / "snap"
    target.write_bytes(b"old contents")

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(sf, "_write_record", boom)
    with pytest.raises(OSError):
        sf.write_snapshot(snap, target)
    assert target.read_bytes() == b"old contents"
    assert os.listdir(tmp_path) == ["snap"]  # no temporary file left behind
