"""pygadget2-compare (pygadget2.tools.compare): snapshots by ID, logs line by line."""

import os
import shutil

import numpy as np

from pygadget2 import snapformat as sf
from pygadget2.tools import compare


def _ref(shared_dir, rel):
    return os.path.join(shared_dir, "reference", "runs", rel)


def test_identical_snapshots_in_other_format_and_order(shared_dir, tmp_path):
    src = _ref(shared_dir, "gassphere_extra_fmt2/output/snapshot_003")
    snap = sf.read_snapshot(src)
    order = np.random.default_rng(1).permutation(snap.npart[0])
    for name in snap.data:
        snap.data[name][0] = snap.data[name][0][order]
    (out,) = sf.write_snapshot(snap, tmp_path / "shuffled", fmt=3)
    rep = compare.compare_snapshots(src, out)
    assert rep.ok, rep.format()
    assert rep.n_matched == 1472 and {f.name for f in rep.fields} >= {"POS", "VEL", "U", "ENDT", "TSTP"}
    assert all(f.max_abs == 0 for f in rep.fields)


def test_differences_are_measured_and_judged(shared_dir, tmp_path, capsys):
    src = _ref(shared_dir, "gassphere_extra_fmt2/output/snapshot_003")
    snap = sf.read_snapshot(src)
    pos = snap.data["POS"][0].astype("<f8")
    pos[10] += [3e-3, 0, 4e-3]  # |d| = 5e-3 for one particle
    snap.data["POS"][0] = pos.astype("<f4")
    (out,) = sf.write_snapshot(snap, tmp_path / "moved")
    rep = compare.compare_snapshots(src, out)
    f = rep.field("POS")
    assert not rep.ok and f.n_over == 1 and abs(f.max_abs - 5e-3) < 1e-6 and f.median_abs == 0
    assert f.worst_id == int(snap.data["ID"][0][10])
    assert rep.field("VEL").ok
    assert compare.main([src, out]) == 1
    assert "POS" in capsys.readouterr().out
    assert compare.main([src, out, "--tol", "POS=0,1e-2"]) == 0
    assert compare.main([src, out, "--atol", "1e-2"]) == 0


def test_np1_np2_reference_runs(shared_dir):
    a = _ref(shared_dir, "galaxy_np1/output/snapshot_001")
    b = _ref(shared_dir, "galaxy_np2/output/snapshot_001")
    rep = compare.compare_snapshots(a, b, rtol=1e-3)
    assert rep.n_matched == 60000 and not rep.header
    assert 0 < rep.field("POS").max_abs < 1e-2
    assert not compare.compare_snapshots(a, b).ok  # with zero tolerance they differ


def test_header_difference_detected(shared_dir, tmp_path):
    src = _ref(shared_dir, "galaxy_fmt1/output/snapshot_001")
    snap = sf.read_snapshot(src)
    raw = bytearray(snap.header_raw)
    raw[72:80] = np.array([1.5], "<f8").tobytes()
    snap.header_raw = snap.file_headers[0] = bytes(raw)
    (out,) = sf.write_snapshot(snap, tmp_path / "t")
    rep = compare.compare_snapshots(src, out)
    assert [h[0] for h in rep.header] == ["time"] and not rep.ok


def test_compare_output_dirs(shared_dir, tmp_path, capsys):
    a = _ref(shared_dir, "galaxy_fmt1/output")
    b = _ref(shared_dir, "galaxy_fmt3/output")
    assert compare.main([a, b]) == 0  # same run, formats 1 and 3; timings not judged
    assert "snapshot_003" in capsys.readouterr().out
    assert compare.main([a, b, "--strict-timings"]) == 1
    # a changed number in energy.txt is reported with its line
    c = tmp_path / "out"
    shutil.copytree(a, c)
    os.chmod(c, 0o755)
    lines = open(c / "energy.txt").read().splitlines(True)
    lines[2] = lines[2].replace(lines[2].split()[3], "1.5", 1)
    os.chmod(c / "energy.txt", 0o644)
    open(c / "energy.txt", "w").writelines(lines)
    rep = compare.compare_dirs(a, str(c))
    log = dict(rep.logs)["energy.txt"]
    assert not rep.ok and log.number_diffs == 1 and log.examples[0][0] == 3
    assert compare.compare_dirs(a, str(c), log_rtol=1.0).ok


def test_log_tokens():
    text, numbers = compare.split_tokens("Step= 3  t= 0.00585938  dt= -nan PE0=1e-05")
    assert text == "Step= # t= # dt= # PE#=#"
    assert numbers[:2] == [3.0, 0.00585938] and np.isnan(numbers[2]) and numbers[3:] == [0.0, 1e-05]
