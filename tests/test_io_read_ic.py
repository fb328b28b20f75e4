"""read_ic: GADGET-2's IC reading into a Run (pygadget2.read_ic; formats.md §6, logs.md §7.1 item 9)."""

import os
from types import SimpleNamespace

import numpy as np
import pytest

from pygadget2 import read_ic, snapformat as sf
from configs import full_config
from pygadget2.allvars import Run
from pygadget2.comm import SerialComm
from pygadget2.endrun import EndRun
from pygadget2.parameters import Parameters


class FakeComm(SerialComm):
    """Rank `rank` of `size` for code whose collectives here are bcast/barrier only: ranks are run
    one after the other, rank 0 first; what rank 0 broadcast is replayed to the others."""

    def __init__(self, rank, size, tape):
        self.rank, self.size, self.tape = rank, size, tape

    def bcast(self, obj, root=0):
        if self.rank == root:
            self.tape.append(obj)
            return obj
        return self.tape.pop(0)


def make_run(ic_format=1, alloc=1.5, init_temp=0.0, restart_flag=0, comm=None, time_begin=0.0, time_max=10.0,
             comoving=0, **cfg_flags):
    params = Parameters("test.param")
    params.__dict__.update(ICFormat=ic_format, PartAllocFactor=alloc, InitGasTemp=init_temp,
                           NumFilesWrittenInParallel=1, TimeBegin=time_begin, TimeMax=time_max,
                           ComovingIntegrationOn=comoving, TreeAllocFactor=0.8)
    cfg = full_config(HAVE_HDF5=True, **cfg_flags)
    units = SimpleNamespace(MinEgySpec=0.0, UnitMass_in_g=1.989e43, UnitEnergy_in_cgs=1.989e53)
    return Run(params=params, cfg=cfg, comm=comm or SerialComm(), units=units, restart_flag=restart_flag)


def _reference_block(stdout_path):
    """GADGET-2's stdout from the allocation line to the particle total (rank 0)."""
    text = open(stdout_path).read()
    start = text.index("\nAllocated ", text.index("Communication buffer has room"))
    end = text.index("Total number of particles :")
    return text[start:text.index("\n\n", end) + 2]


def test_gassphere_stdout_and_arrays(shared_dir, capsys, monkeypatch):
    case = os.path.join(shared_dir, "reference/runs/gassphere_np1")
    monkeypatch.chdir(case)
    run = make_run()
    read_ic.read_ic(run, "../../ICs/gassphere_littleendian.dat")
    assert capsys.readouterr().out == _reference_block(os.path.join(case, "stdout.txt"))
    snap = sf.read_snapshot("../../ICs/gassphere_littleendian.dat")
    assert run.P.n == run.SphP.n == 1472 and run.state.tot_num_part == run.state.tot_n_gas == 1472
    np.testing.assert_array_equal(run.P.pos, snap.get("POS", 0))
    np.testing.assert_array_equal(run.P.id, snap.get("ID", 0))
    np.testing.assert_array_equal(run.P.mass, snap.get("MASS", 0))
    np.testing.assert_array_equal(run.SphP.entropy, snap.get("U", 0))
    assert run.P.pos.dtype == np.float32 and run.P.id.dtype == np.uint32
    assert run.header_carry == snap.header_raw[192:] and run.flag_entropy_instead_u == 0


def test_big_endian_ic_gives_the_same_run(shared_dir, capsys):
    ics = os.path.join(shared_dir, "reference/ICs")
    runs = []
    for name in ("galaxy_littleendian.dat", "galaxy_bigendian.dat"):
        run = make_run()
        read_ic.read_ic(run, os.path.join(ics, name))
        runs.append(run)
    a, b = runs
    for key in ("pos", "vel", "id", "mass", "type"):
        np.testing.assert_array_equal(getattr(a.P, key), getattr(b.P, key))
        assert getattr(b.P, key).dtype.isnative
    np.testing.assert_array_equal(a.state.mass_table, b.state.mass_table)
    assert a.header_carry == b.header_carry
    # masses come from the mass table (galaxy has no MASS block)
    assert np.all(a.P.mass[a.P.type == 1] == np.float32(a.state.mass_table[1]))


def test_lcdm_two_ranks_share_like_gadget(shared_dir, capsys, monkeypatch):
    case = os.path.join(shared_dir, "reference/runs/lcdm_gas_np2")
    monkeypatch.chdir(case)
    parts, tape = [], []
    for rank in (0, 1):
        run = make_run(alloc=1.6, init_temp=1000.0, comm=FakeComm(rank, 2, tape), PMGRID=128)
        read_ic.read_ic(run, "../../ICs/lcdm_gas_littleendian.dat")
        out = capsys.readouterr().out
        if rank == 0:
            assert out == _reference_block(os.path.join(case, "stdout.txt"))
        else:
            assert out == ""
        parts.append(run)
    snap = sf.read_snapshot("../../ICs/lcdm_gas_littleendian.dat")
    ids0 = snap.get("ID", 0)
    assert [r.SphP.n for r in parts] == [16384, 16384]
    np.testing.assert_array_equal(parts[0].P.id[:16384], ids0[:16384])  # rank 0: first half of each type
    np.testing.assert_array_equal(parts[1].P.id[:16384], ids0[16384:])
    np.testing.assert_array_equal(parts[1].P.id[16384:], snap.get("ID", 1)[16384:])
    # the lcdm ICs have u = 0: InitGasTemp (1000 K, neutral) fills it in
    assert np.all(snap.get("U", 0) == 0)
    u_init = np.float32(read_ic.u_init_of(1000.0, parts[0].units))
    assert all(np.all(r.SphP.entropy == u_init) for r in parts)


def test_multi_file_ics_storage_order(shared_dir, tmp_path, capsys):
    src = sf.read_snapshot(os.path.join(shared_dir, "reference/ICs/lcdm_gas_littleendian.dat"))
    sf.write_snapshot(src, tmp_path / "ics", nfiles=3)
    run = make_run(alloc=1.6)
    read_ic.read_ic(run, str(tmp_path / "ics"))
    out = capsys.readouterr().out
    assert [l for l in out.splitlines() if l.startswith("reading file")] == [
        "reading file `%s.%d' on task=0 (contains %d particles.)" % (tmp_path / "ics", f, n)
        for f, n in ((2, 21844), (1, 21846), (0, 21846))]
    counts = sf.split_counts(src.npart, 3)
    gas = src.get("ID", 0)
    bounds = np.cumsum([0] + [c[0] for c in counts])
    expect_gas = np.concatenate([gas[bounds[f]:bounds[f + 1]] for f in (2, 1, 0)])
    np.testing.assert_array_equal(run.P.id[:run.SphP.n], expect_gas)  # gas of file 2, 1, 0
    np.testing.assert_array_equal(run.P.id[run.SphP.n:], src.get("ID", 1))  # non-gas of file 0, 1, 2


def test_format2_and_flag2_reading(shared_dir, capsys):
    path = os.path.join(shared_dir, "reference/runs/gassphere_extra_fmt2/output/snapshot_001")
    run = make_run(ic_format=2, restart_flag=2, OUTPUTPOTENTIAL=True)
    read_ic.read_ic(run, path)
    out = capsys.readouterr().out
    labels = [l.split("'")[1] for l in out.splitlines() if l.startswith("Reading header")]
    assert labels == ["HEAD", "POS ", "VEL ", "ID  ", "MASS", "U   ", "RHO ", "HSML", "POT "]
    assert out.startswith("Reading header => 'HEAD' (264 byte)\n\nAllocated ")
    snap = sf.read_snapshot(path)
    assert run.state.time == run.state.time_begin == snap.time
    np.testing.assert_array_equal(run.SphP.density, snap.get("RHO", 0))
    np.testing.assert_array_equal(run.SphP.hsml, snap.get("HSML", 0))


def test_init_gas_temp_and_min_energy(shared_dir, tmp_path, capsys):
    src = sf.read_snapshot(os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat"))
    u = src.data["U"][0].copy()
    u[:10] = 0
    u[10:20] = 1e-30
    src.data["U"][0] = u
    sf.write_snapshot(src, tmp_path / "ic")
    run = make_run(init_temp=2e4)
    run.units.MinEgySpec = 1e-20
    read_ic.read_ic(run, str(tmp_path / "ic"))
    expect = read_ic.u_init_of(2e4, run.units)
    assert np.all(run.SphP.entropy[:10] == np.float32(expect))
    assert np.all(run.SphP.entropy[10:20] == np.float32(1e-20))
    np.testing.assert_array_equal(run.SphP.entropy[20:], u[20:])


def test_missing_ic_file_message(tmp_path):
    run = make_run()
    with pytest.raises(EndRun) as err:
        read_ic.read_ic(run, str(tmp_path / "nothing"))
    assert err.value.code == 0
    assert err.value.message == ("\nCan't find initial conditions file.neither as '%s.0'\nnor as '%s'\n"
                                 % (tmp_path / "nothing", tmp_path / "nothing"))


def test_bad_ic_gives_gadget_message_first(shared_dir, tmp_path):
    data = bytearray(open(os.path.join(shared_dir, "reference/ICs/galaxy_littleendian.dat"), "rb").read())
    data[0:4] = (200).to_bytes(4, "little")
    (tmp_path / "ic").write_bytes(bytes(data))
    with pytest.raises(EndRun) as err:
        read_ic.read_ic(make_run(), str(tmp_path / "ic"))
    assert err.value.code == 890
    assert err.value.message.startswith("incorrect header format\npygadget2: file '%s'" % (tmp_path / "ic"))
    # a format-2 file read with ICFormat 1 fails like GADGET-2
    fmt2 = os.path.join(shared_dir, "reference/runs/galaxy_fmt2/output/snapshot_000")
    with pytest.raises(EndRun) as err:
        read_ic.read_ic(make_run(ic_format=1), fmt2)
    assert err.value.code == 890 and "format-2" in err.value.message


def test_too_many_particles_raises_maxpart_instead_of_stopping(shared_dir, capsys):
    """PartAllocFactor 0.5: GADGET-2 stops with `too many particles` (1313); pygadget2 raises
    MaxPart to what the rank holds, says so, and reads everything."""
    run = make_run(alloc=0.5)
    read_ic.read_ic(run, os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat"))
    assert run.P.n == 1472 and run.alloc.max_part == 1472
    assert run.alloc.max_nodes == int(0.8 * 1472)
    out = capsys.readouterr().out
    assert "pygadget2: a rank holds 1472 particles after reading the ICs, more than MaxPart = 736" in out
