"""pygadget2-info: header and block table (pygadget2.tools.info)."""

import os

from pygadget2 import snapformat as sf
from pygadget2.tools import info


def test_info_lists_header_and_blocks(shared_dir, capsys):
    path = os.path.join(shared_dir, "reference/runs/galaxy_extra_fmt2/output/snapshot_001")
    assert info.main([path]) == 0
    out = capsys.readouterr().out
    layout = sf.scan_file(path)
    assert "format 2 (little endian)" in out
    assert "time                     %r" % float(layout.header["time"]) in out
    for block in layout.blocks:
        line = next(l for l in out.splitlines() if l.strip().startswith(block.name + " "))
        assert str(block.offset) in line and str(block.nbytes) in line
    assert [l.split()[0] for l in out.splitlines() if l.startswith("  ") and "'" in l] == \
        ["POS", "VEL", "ID", "POT", "ACCE", "TSTP"]


def test_info_bad_file_exit_status(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.write_bytes(b"\0" * 50)
    assert info.main([str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err
