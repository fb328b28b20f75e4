"""pygadget2-convert (pygadget2.tools.convert)."""

import filecmp
import os

import numpy as np

from pygadget2 import snapformat as sf
from pygadget2.tools import convert


def test_convert_format1_to_2_matches_gadget(shared_dir, tmp_path, capsys):
    src = os.path.join(shared_dir, "reference/runs/galaxy_fmt1/output/snapshot_002")
    out = tmp_path / "snap"
    assert convert.main([src, str(out), "--format", "2"]) == 0
    assert filecmp.cmp(src.replace("fmt1", "fmt2"), str(out), shallow=False)
    assert capsys.readouterr().out.strip() == str(out)


def test_convert_endianness_and_files(shared_dir, tmp_path):
    src = os.path.join(shared_dir, "reference/ICs/lcdm_gas_littleendian.dat")
    assert convert.main([src, str(tmp_path / "be"), "--byteorder", "big"]) == 0
    assert filecmp.cmp(src.replace("little", "big"), str(tmp_path / "be"), shallow=False)
    assert convert.main([src, str(tmp_path / "multi"), "--nfiles", "2", "--format", "3"]) == 0
    assert sorted(os.listdir(tmp_path)) == ["be", "multi.0.hdf5", "multi.1.hdf5"]
    back = sf.read_snapshot(tmp_path / "multi")
    orig = sf.read_snapshot(src)
    assert back.npart == orig.npart
    np.testing.assert_array_equal(back.get("POS", 1), orig.get("POS", 1))
    # and back to one little-endian format-1 file: the original bytes except the totals/num_files
    assert convert.main([str(tmp_path / "multi"), str(tmp_path / "one"), "--format", "1", "--nfiles", "1",
                         "--byteorder", "little"]) == 0
    one = sf.read_snapshot(tmp_path / "one")
    for block in orig.blocks():
        for t in orig.data[block]:
            np.testing.assert_array_equal(one.get(block, t), orig.get(block, t))


def test_convert_bad_input_keeps_output(tmp_path, capsys):
    bad = tmp_path / "in"
    bad.write_bytes(b"x" * 300)
    out = tmp_path / "out"
    out.write_bytes(b"keep me")
    assert convert.main([str(bad), str(out), "--format", "1"]) == 2
    assert out.read_bytes() == b"keep me"
    assert "not a GADGET snapshot" in capsys.readouterr().err
