"""The restart-file format (pygadget2/restartfile.py, docs/RESTART_FORMAT.md) and the restart-time
parameter rules (pygadget2/parameters.py; spec parameters.md §6): exact round trips of the run
state by introspection, views, damage detection, refusals."""

import dataclasses
import json
import math
import os

import h5py
import numpy as np
import pytest

from pygadget2 import restartfile as rf
from pygadget2.allvars import Allocation, Particles, TimeState
from pygadget2.rng import Ranlxd1

SUMMARY = {"run": "r", "checkpoint": 1, "rank": 0, "ranks": 1}


def _tree_like():
    """A forcetree.Tree with its node buffer and the float/int views of it, as the tree builder
    makes them, and a used part followed by zero rows."""
    from pygadget2.forcetree import Tree, _node_arrays

    nb, nbi, nf, ni = _node_arrays(20000, np.float32)
    nf[:300] = np.random.default_rng(3).normal(size=(300, 8))
    ni[:300] = np.arange(1200).reshape(300, 4)
    return Tree(npart=10, max_nodes=20000, numnodes=300, nf=nf, ni=ni, vs=np.zeros((20000, 3), np.float32),
                hmax=np.zeros(20000, np.float32), maxsoft=np.zeros(0, np.float32),
                nextnode_p=np.arange(12, dtype=np.int32), father_p=np.arange(10, dtype=np.int32),
                domain_node_index=np.arange(2), my_start=0, my_last=1, nb=nb, nbi=nbi)


def _particles():
    P = Particles.empty(2000)
    rng = np.random.default_rng(1)
    P.pos[:] = rng.normal(size=(2000, 3))
    P.pos[0, 0] = -0.0
    P.pos[1, 1] = np.nan
    P.id[:] = np.arange(2000) + 2**31
    P.ti_endstep[:] = 1 << 27
    return P


def _write(path, values):
    rf.write_file(path, {"meta": {"a": 1}}, values, SUMMARY)


def _read(path, names, templates=None):
    rf.read_summary(path)
    return rf.read_values(path, names, templates or {})


def test_round_trip_is_exact_for_dataclasses_numbers_and_generators(tmp_path):
    state = TimeState(time=0.1 + 0.2, ti_current=123, snapshot_file_count=7, flag_full_step=True,
                      dt_displacement=math.inf, tot_num_part=2**40)
    state.cpu["Total"] = 1 / 3
    gen = Ranlxd1(42)
    gen.uniform_array(17)
    values = {"P": _particles(), "state": state, "alloc": Allocation(10, 0, 8), "rng": gen,
              "rnd_table": gen.uniform_array(3000), "header": bytes(range(64)), "none": None,
              "scalar": np.float32(1.5), "pair": (1, 2.5, "x"), "nested": {"a": [np.arange(3), 4]}}
    path = tmp_path / "r.0"
    _write(path, values)
    out = _read(path, list(values), {"rng": Ranlxd1(42)})
    P, Q = values["P"], out["P"]
    assert type(Q) is Particles
    for f in dataclasses.fields(P):
        a, b = getattr(P, f.name), getattr(Q, f.name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), f.name
    for f in dataclasses.fields(state):
        a, b = getattr(state, f.name), getattr(out["state"], f.name)
        assert type(a) is type(b) and (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), f.name
    assert list(out["state"].cpu) == list(state.cpu)  # the column order of cpu.txt
    assert out["alloc"] == Allocation(10, 0, 8)
    assert out["header"] == bytes(range(64)) and out["none"] is None and out["pair"] == (1, 2.5, "x")
    assert type(out["scalar"]) is np.float32 and out["scalar"] == 1.5
    assert np.array_equal(out["nested"]["a"][0], np.arange(3)) and out["nested"]["a"][1] == 4
    assert np.array_equal(out["rng"].uniform_array(5), gen.uniform_array(5))  # same stream on


def test_tree_views_are_restored_as_views_and_zero_rows_are_not_stored(tmp_path):
    tree = _tree_like()
    path = tmp_path / "r.0"
    _write(path, {"tree": tree})
    with h5py.File(path) as h5:
        assert sorted(h5) == ["data", "meta", "state"]  # one dataset holds every array's bytes
        entries = json.loads(h5[rf.STATE][()].tobytes())["run/tree"]["arrays"]
        assert entries["nb"]["rows"] == 300  # only the used rows on disk
        assert h5["data"].shape[0] < entries["nb"]["offset"] + 301 * tree.nb.strides[0]
        assert "nf" not in entries and "nbi" not in entries  # views: no second copy
    assert os.path.getsize(path) < tree.nb.nbytes / 10
    back = _read(path, ["tree"])["tree"]
    for name in ("nb", "nbi", "nf", "ni", "vs", "hmax", "nextnode_p"):
        a, b = getattr(tree, name), getattr(back, name)
        assert a.shape == b.shape and a.strides == b.strides and a.tobytes() == b.tobytes(), name
    assert back.nb.ctypes.data % 64 == 0
    back.nf[5, 0] = 99.0  # writing through a view reaches the buffer, as in the tree code
    back.ni[5, 1] = -7
    assert back.nb[5, 0] == 99.0 and back.nbi[5, 9] == -7


@pytest.mark.parametrize("last", [None, 0, 255, 256, 257, 9999, 12799])
def test_stored_rows_end_at_the_last_row_with_a_nonzero_byte(last):
    array = np.zeros((12800, 3), np.float32)  # 150 KiB: trimmed
    if last is not None:
        array[last, 2] = -0.0  # one bit set, in the row's last byte
    assert rf.stored_rows(array) == (0 if last is None else last + 1)
    odd = np.zeros(65541, np.uint8)  # a tail shorter than a word
    odd[65540 if last is None else last] = 1
    assert rf.stored_rows(odd) == (65541 if last is None else last + 1)


def test_a_flipped_byte_is_found_and_named(tmp_path):
    path = tmp_path / "r.0"
    _write(path, {"P": _particles()})
    offset = rf.array_address(path, "run/P/vel")
    with open(path, "r+b") as handle:
        handle.seek(offset + 13)
        byte = handle.read(1)
        handle.seek(offset + 13)
        handle.write(bytes([byte[0] ^ 0x10]))
    with pytest.raises(rf.FileProblem) as err:
        rf.read_summary(path)
    assert err.value.reason == ("damaged: its checksum does not match (array run/P/vel in "
                                "dataset /data)")
    with pytest.raises(rf.FileProblem) as err:  # without the whole-file check: the array's own
        rf.read_values(path, ["P"], {})
    assert "array run/P/vel in dataset /data does not match its checksum" in err.value.reason


def _as_version_1(path):
    """Rewrite restart file `path` in format version 1 (a dataset /run/<group>/<name> per array
    instead of its bytes in /data), as pygadget2 wrote it before."""
    with h5py.File(path, "r+") as h5:
        document = json.loads(h5[rf.STATE][()].tobytes())
        data = h5["data"][()]
        for group, entry_set in document.items():
            for name, entry in entry_set["arrays"].items():
                if "offset" in entry:
                    dtype = rf._dtype_of(entry["dtype"], entry["descr"])
                    shape = [entry["rows"]] + entry["shape"][1:]
                    nbytes = int(np.prod(shape)) * dtype.itemsize
                    offset = entry.pop("offset")
                    stored = data[offset:offset + nbytes].view(dtype).reshape(shape)
                    h5.create_dataset(group + "/" + name, data=stored)
        del h5["data"]
        del h5[rf.STATE]
        rf.write_json(h5, rf.STATE, document)
    block = json.loads(path.read_bytes()[len(rf.MAGIC):rf.USERBLOCK_SIZE].split(b"\n")[0])
    rf.seal(path, block)  # the new length and checksum
    data = path.read_bytes()
    block = json.loads(data[len(rf.MAGIC):rf.USERBLOCK_SIZE].split(b"\n")[0])
    head = rf.MAGIC + json.dumps(dict(block, version=1)).encode() + b"\n"
    path.write_bytes(head.ljust(rf.USERBLOCK_SIZE) + data[rf.USERBLOCK_SIZE:])


def test_files_of_format_version_1_are_still_read(tmp_path):
    values = {"P": _particles(), "tree": _tree_like()}
    path = tmp_path / "r.0"
    _write(path, values)
    _as_version_1(path)
    with h5py.File(path) as h5:
        assert h5["run/P/vel"].shape == (2000, 3) and "data" not in h5
    assert rf.read_summary(path)["version"] == 1
    back = _read(path, ["P", "tree"])
    assert back["P"].vel.tobytes() == values["P"].vel.tobytes()
    assert back["tree"].nb.tobytes() == values["tree"].nb.tobytes()
    assert back["tree"].nf.base is not None and back["tree"].nf[5, 0] == values["tree"].nf[5, 0]


def test_a_file_written_over_an_old_one_equals_a_file_written_afresh(tmp_path):
    """The new checkpoint goes into the blocks of the oldest one (OverwrittenFile): a longer
    old file of other bytes leaves nothing behind, not in HDF5's gaps and not at the end."""
    values = {"P": _particles(), "tree": _tree_like()}
    fresh, reused = tmp_path / "fresh.0", tmp_path / "reused.0"
    _write(fresh, values)
    reused.write_bytes(b"\xa5" * (2 * fresh.stat().st_size + 123))
    inode = reused.stat().st_ino
    _write(reused, values)
    assert reused.stat().st_ino == inode
    assert reused.read_bytes() == fresh.read_bytes()
    for path in (fresh, reused):  # the checksum kept while writing is that of the bytes read back
        with open(path, "rb") as handle:
            assert rf.read_summary(path)["checksum"] == rf._file_checksum(handle)
    back = _read(reused, ["P"])["P"]
    assert np.array_equal(back.id, values["P"].id)


def _fletcher64_by_definition(data, a=0, b=0):
    """docs/RESTART_FORMAT.md's checksum, word by word: a += w, b += a (mod 2^64), a last
    partial word zero-padded."""
    mask = (1 << 64) - 1
    n8 = len(data) // 8 * 8
    words = [int(w) for w in data[:n8].view(np.uint64)]
    if n8 < len(data):
        words.append(int.from_bytes(data[n8:].tobytes(), "little"))
    for w in words:
        a = (a + w) & mask
        b = (b + a) & mask
    return a, b


@pytest.mark.parametrize("nbytes", [0, 5, 8, 1001, 8 * rf.PARALLEL_WORDS, 8 * rf.PARALLEL_WORDS + 8 * 777 + 3])
def test_the_checksum_is_fletcher64_by_its_definition_serial_and_parallel(nbytes):
    data = np.random.default_rng(nbytes).integers(0, 256, nbytes, dtype=np.uint8)
    start = (2**63 + 12345, 2**64 - 99)
    assert tuple(int(x) for x in rf._fletcher64_of(data, *start)) == _fletcher64_by_definition(data, *start)


def test_the_running_checksum_follows_writes_over_earlier_bytes_and_a_cut(tmp_path):
    """RunningChecksum against the checksum of the final bytes: pieces at odd offsets, written
    over each other, partly inside the user block, past the end and then cut off."""
    rng = np.random.default_rng(7)
    path = tmp_path / "pieces"
    path.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())  # old bytes to recycle
    target = rf.OverwrittenFile(str(path))
    for _ in range(60):
        start = int(rng.integers(0, 4000))
        target.seek(start)
        target.write(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes())
    target.seek(3000)
    target.write(bytes(range(256)) * 2)
    target.truncate(3301)
    target.finish()
    running = target.checksum.hex(target.size)
    target.close()
    data = np.frombuffer(path.read_bytes(), np.uint8)
    assert data.shape[0] == 3301
    assert running == rf.checksum_bytes(data[rf.USERBLOCK_SIZE:].copy())


def test_array_bytes_are_summed_once_for_both_checksums(tmp_path, monkeypatch):
    """An array's own checksum and the file's running checksum come from one pass over its
    bytes (HDF5 places it at a whole word of the file and writes it from the array's memory),
    and the file's checksum is still that of its bytes read back."""
    summed = []
    stream_sums = rf.stream_sums

    def counting(data):
        summed.append(data.shape[0] // 8)
        return stream_sums(data)

    monkeypatch.setattr(rf, "stream_sums", counting)
    values = {"P": _particles(), "tree": _tree_like()}
    path = tmp_path / "once.0"
    _write(path, values)
    with h5py.File(path, "r") as h5:
        datasets = []
        h5.visititems(lambda name, item: datasets.append(item.nbytes) if isinstance(item, h5py.Dataset) else None)
    stored_words = sum(datasets) // 8
    assert stored_words > 20000
    # without the shared sums: twice the stored words; HDF5's own metadata adds a few hundred
    assert sum(summed) < 1.1 * stored_words
    with open(path, "rb") as handle:
        assert rf.read_summary(path)["checksum"] == rf._file_checksum(handle)
    assert np.array_equal(_read(path, ["P"])["P"].pos, values["P"].pos, equal_nan=True)


def test_the_oldest_checkpoint_is_recycled_only_when_nothing_else_needs_it(tmp_path):
    from pygadget2.restart import recycle_oldest

    main, bak, tmp = tmp_path / "restart.0", tmp_path / "restart.0.bak", tmp_path / ".restart.0.tmp"
    bak.write_bytes(b"old")
    assert not recycle_oldest(str(main), str(bak), str(tmp))  # no current file to fall back on
    main.write_bytes(b"current")
    link = tmp_path / "kept-by-the-user"
    os.link(bak, link)
    assert not recycle_oldest(str(main), str(bak), str(tmp))  # another name still holds it
    link.unlink()
    assert recycle_oldest(str(main), str(bak), str(tmp))
    assert not bak.exists() and tmp.read_bytes() == b"old" and main.read_bytes() == b"current"
    os.link(main, bak)  # a commit stopped after making the .bak: it is the current file
    assert not recycle_oldest(str(main), str(bak), str(tmp))
    assert main.read_bytes() == b"current"


def test_truncated_empty_foreign_and_newer_files_are_refused_with_the_reason(tmp_path):
    path = tmp_path / "r.0"
    _write(path, {"P": _particles()})
    data = path.read_bytes()
    (tmp_path / "cut").write_bytes(data[:len(data) - 100])
    (tmp_path / "empty").write_bytes(b"")
    (tmp_path / "gadget").write_bytes(np.arange(2000, dtype=np.int32).tobytes())  # a raw memory image
    block = json.loads(data[len(rf.MAGIC):rf.USERBLOCK_SIZE].split(b"\n")[0])
    block["version"] = rf.VERSION + 1
    newer = rf.MAGIC + json.dumps(block).encode() + b"\n"
    (tmp_path / "newer").write_bytes(newer.ljust(rf.USERBLOCK_SIZE) + data[rf.USERBLOCK_SIZE:])
    reasons = {}
    for name in ("cut", "empty", "gadget", "newer"):
        with pytest.raises(rf.FileProblem) as err:
            rf.read_summary(tmp_path / name)
        reasons[name] = err.value.reason
    assert reasons["cut"] == "truncated: the file has %d bytes, its writer wrote %d" % (len(data) - 100, len(data))
    assert reasons["empty"] == "is empty"
    assert "not a pygadget2 restart file (GADGET-2's own restart files are raw memory" in reasons["gadget"]
    assert "restart format version %d by a newer pygadget2" % (rf.VERSION + 1) in reasons["newer"]


def _edit_state(h5, edit):
    document = json.loads(h5[rf.STATE][()].tobytes())
    edit(document)
    del h5[rf.STATE]
    rf.write_json(h5, rf.STATE, document)


def test_a_field_the_running_code_needs_is_missing_from_the_file(tmp_path):
    path = tmp_path / "r.0"
    _write(path, {"P": _particles(), "state": TimeState()})
    with h5py.File(path, "r+") as h5:  # as a file of a version without P.old_acc, state.num_force_update
        _edit_state(h5, lambda d: d["run/P"]["arrays"].pop("old_acc"))
        _edit_state(h5, lambda d: d["run/state"]["fields"].pop("num_force_update"))
    with pytest.raises(rf.FileProblem) as err:
        rf.read_values(path, ["P"], {})
    assert "lacks run.P.old_acc, which this pygadget2 needs" in err.value.reason
    with pytest.raises(rf.FileProblem) as err:
        rf.read_values(path, ["state"], {})
    assert "lacks run.state.num_force_update" in err.value.reason


def test_state_that_cannot_be_saved_is_named():
    with pytest.raises(rf.StateError) as err:
        rf.check_values({"plans": {"fft": open}})
    assert "run.plans.k0: a builtins.builtin_function_or_method cannot be saved" in str(err.value)
    base = np.zeros(10)
    with pytest.raises(rf.StateError) as err:  # overlapping views of an unsaved buffer
        rf.check_values({"a": base[0:6], "b": base[4:10]})
    assert "run.a and run.b share memory" in str(err.value)


def test_restart_parameter_rules_follow_gadget2():
    from pygadget2.parameters import RESTART_CHANGEABLE, TAGS, Parameters, restart_refusals, saved_values

    old = Parameters("old.param")
    old.SofteningHalo, old.TimeMax, old.InitCondFile, old.ErrTolTheta = 1.0, 1.0, "ics", 0.5
    saved = saved_values(old)
    new = Parameters("new.param")
    for tag, _ in TAGS:
        setattr(new, tag, getattr(old, tag))
    new.tag_lines = {"SofteningHalo": 12, "InitCondFile": 1}
    new.TimeMax, new.TimeLimitCPU, new.OutputDir, new.PartAllocFactor = 2.0, 5.0, "elsewhere/", 3.0
    assert restart_refusals(saved, new) == []  # all of these may change (parameters.md §6)
    new.SofteningHalo, new.InitCondFile, new.ErrTolTheta = 2.0, "other", 0.5 + 1e-12
    assert restart_refusals(saved, new) == [
        "InitCondFile: 'ics' in the restart files, 'other' in new.param:1",
        "ErrTolTheta: 0.5 in the restart files, 0.500000000001 in new.param",
        "SofteningHalo: 1 in the restart files, 2 in new.param:12"]
    assert len(RESTART_CHANGEABLE) == 33 and RESTART_CHANGEABLE <= {t for t, _ in TAGS}
