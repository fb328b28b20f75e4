"""pygadget2-compare (pygadget2.tools.compare): snapshots by ID, logs line by line."""

import os
import shutil

import numpy as np
import pytest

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


def _small_with_duplicates_and_nan(tmp_path):
    from small_ics import small_snapshot

    snap = small_snapshot(n=20)
    ids, pos, vel = snap.data["ID"][1], snap.data["POS"][1], snap.data["VEL"][1]
    ids[[4, 9, 15]] = 7  # ID 7 four times (particles 6, 4, 9, 15 in file order)
    pos[3, 1] = np.nan
    vel[11] = np.nan
    (path,) = sf.write_snapshot(snap, tmp_path / "dup")
    return snap, path


def test_file_with_duplicate_ids_and_nan_equals_itself(tmp_path, capsys):
    snap, path = _small_with_duplicates_and_nan(tmp_path)
    rep = compare.compare_snapshots(path, path)
    assert rep.ok and rep.n_matched == 20 and rep.only_a == rep.only_b == 0
    assert (rep.duplicates_a, rep.duplicates_b) == (3, 3)
    assert all(f.n_over == 0 and f.max_abs == 0 for f in rep.fields)
    assert compare.main([path, path]) == 0
    out = capsys.readouterr().out
    assert "duplicate IDs: 3 particle(s) in A and 3 in B repeat an earlier ID" in out and "RESULT: OK" in out
    # the same particles in another file order: duplicates match in file order, NaN stays NaN
    order = np.r_[np.arange(20)[::-1]]
    for name in ("POS", "VEL", "ID"):
        snap.data[name][1] = snap.data[name][1][order]
    (other,) = sf.write_snapshot(snap, tmp_path / "reversed", fmt=3)
    rep = compare.compare_snapshots(path, other)
    assert rep.n_matched == 20  # the NaN of the unique IDs 4 and 12 compare equal, but the four
    assert rep.field("POS").n_over == rep.field("VEL").n_over == 4  # ID 7s pair in reverse


def test_nan_on_one_side_only_is_a_difference(tmp_path):
    snap, path = _small_with_duplicates_and_nan(tmp_path)
    snap.data["POS"][1][3, 1] = 0.5
    (other,) = sf.write_snapshot(snap, tmp_path / "other")
    rep = compare.compare_snapshots(path, other)
    pos = rep.field("POS")
    assert not rep.ok and pos.n_over == 1 and pos.max_abs == np.inf and pos.worst_id == int(snap.data["ID"][1][3])


@pytest.mark.parametrize("field_name,value", [("npartTotal", [0, 0, 0, 0, 0, 0]),
                                              ("npartTotalHighWord", [0, 1, 0, 0, 0, 0]),
                                              ("num_files", 2)])
def test_every_header_field_is_compared(tmp_path, field_name, value):
    from small_ics import small_snapshot

    snap = small_snapshot(n=20)
    (path,) = sf.write_snapshot(snap, tmp_path / "a")
    snap.header[field_name] = value
    snap.header_raw = snap.file_headers[0] = snap.header.tobytes()
    (other,) = sf.write_snapshot(snap, tmp_path / "b")
    rep = compare.compare_snapshots(path, other)
    assert [h[0] for h in rep.header] == [field_name] and not rep.ok


def test_multi_file_headers_compared_file_by_file(shared_dir, tmp_path):
    src = os.path.join(shared_dir, "reference/ICs/lcdm_gas_littleendian.dat")
    snap = sf.read_snapshot(src)
    sf.write_snapshot(snap, tmp_path / "two", nfiles=2)
    names = sf.write_snapshot(snap, tmp_path / "changed", nfiles=2)
    assert compare.compare_snapshots(tmp_path / "two", tmp_path / "changed").ok
    data = bytearray(open(names[1], "rb").read())
    data[4 + 96:4 + 100] = np.array([1], "<u4").tobytes()  # npartTotal[0] of file 1
    open(names[1], "wb").write(bytes(data))
    rep = compare.compare_snapshots(tmp_path / "two.0", names[1])  # a member names the whole set
    assert ["npartTotal (file 1)"] == [h[0] for h in rep.header]
    # against the single file: the sums of the counts and the first header's fields
    assert [h[0] for h in compare.compare_snapshots(src, tmp_path / "two").header] == ["num_files"]
