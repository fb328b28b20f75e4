"""savepositions: GADGET-2's snapshot writing from a Run (pygadget2.io; formats.md §1.1, §2, §5, §9)."""

import filecmp
import os

import numpy as np
import pytest

from pygadget2 import io, read_ic, snapformat as sf
from pygadget2.endrun import EndRun
from test_io_read_ic import make_run


def _param_file(path):
    values = {}
    for line in open(path):
        tokens = line.split()
        if len(tokens) >= 2 and not tokens[0].startswith("%"):
            values[tokens[0]] = tokens[1]
    return values


def _run_from_ic(shared_dir, case, snap_format, tmp_path, **flags):
    """A Run as after init() at TimeBegin: IC particles, zero accelerations, ordered like the
    reference snapshot_000 (which GADGET-2 wrote in Peano-Hilbert order)."""
    base = os.path.join(shared_dir, "reference/runs", case)
    par = _param_file(os.path.join(base, case + ".param"))
    run = make_run(ic_format=1, alloc=float(par["PartAllocFactor"]), **flags)
    read_ic.read_ic(run, os.path.join(base, par["InitCondFile"]))
    ref = sf.read_snapshot(sf.snapshot_files(os.path.join(base, "output", "snapshot_000"))[0])
    ref_ids = np.concatenate([ref.get("ID", t) for t in range(6) if ref.npart[t]])
    rank = {int(i): k for k, i in enumerate(ref_ids)}
    run.P.reorder(np.argsort([rank[int(i)] for i in run.P.id], kind="stable"))
    p = run.params
    p.SnapFormat, p.NumFilesPerSnapshot, p.NumFilesWrittenInParallel = snap_format, 1, 1
    p.OutputDir, p.SnapshotFileBase = str(tmp_path) + "/", "snapshot"
    p.ComovingIntegrationOn = int(par["ComovingIntegrationOn"])
    for key in ("BoxSize", "Omega0", "OmegaLambda", "HubbleParam"):
        setattr(p, key, float(par[key]))
    run.state.time = float(par["TimeBegin"])
    run.state.timebase_interval = (float(par["TimeMax"]) - run.state.time) / (1 << 28)
    return run, os.path.join(base, "output")


@pytest.mark.parametrize("fmt", [1, 2])
def test_first_snapshot_is_byte_identical_to_gadget(shared_dir, tmp_path, capsys, fmt):
    run, out = _run_from_ic(shared_dir, "galaxy_fmt%d" % fmt, fmt, tmp_path)
    capsys.readouterr()
    io.savepositions(run, 0)
    assert capsys.readouterr().out == "\nwriting snapshot file... \ndone with snapshot.\n"
    assert filecmp.cmp(os.path.join(out, "snapshot_000"), tmp_path / "snapshot_000", shallow=False)
    assert run.state.cpu["Snapshot"] > 0
    assert os.listdir(tmp_path) == ["snapshot_000"]


def test_first_snapshot_hdf5_matches_gadget(shared_dir, tmp_path):
    from test_io_formats import _h5_description

    run, out = _run_from_ic(shared_dir, "galaxy_fmt3", 3, tmp_path)
    run.header_carry = b"\1\0\0\0" + bytes(60)
    io.savepositions(run, 0)
    assert _h5_description(tmp_path / "snapshot_000.hdf5") == _h5_description(os.path.join(out, "snapshot_000.hdf5"))
    assert run.header_carry[:4] == bytes(4)  # GADGET-2 zeroes the flag when writing format 3


def test_cooling_sets_the_header_flag_as_gadget(shared_dir, tmp_path):
    """GADGET-2 (io.c) sets flag_cooling with COOLING, although the public code has no cooling:
    the snapshot is GADGET-2's but for that field, in format 1 and in format 3's attribute."""
    run, out = _run_from_ic(shared_dir, "galaxy_fmt1", 1, tmp_path, COOLING=True)
    io.savepositions(run, 0)
    ours = (tmp_path / "snapshot_000").read_bytes()
    ref = open(os.path.join(out, "snapshot_000"), "rb").read()
    flag = 4 + sf.HEADER_DTYPE.fields["flag_cooling"][1]  # after the block's size marker
    assert ref[flag:flag + 4] == bytes(4) and ours[flag:flag + 4] == (1).to_bytes(4, "little")
    assert ours[:flag] + ours[flag + 4:] == ref[:flag] + ref[flag + 4:]
    h5py = pytest.importorskip("h5py")
    run3, _ = _run_from_ic(shared_dir, "galaxy_fmt3", 3, tmp_path / "h5", COOLING=True)
    os.makedirs(tmp_path / "h5")
    io.savepositions(run3, 0)
    with h5py.File(tmp_path / "h5" / "snapshot_000.hdf5", "r") as handle:
        assert int(handle["Header"].attrs["Flag_Cooling"]) == 1


def test_header_carry_bytes_are_written(shared_dir, tmp_path):
    run, _ = _run_from_ic(shared_dir, "galaxy_fmt1", 2, tmp_path)
    run.header_carry = bytes(range(64))
    io.savepositions(run, 7)
    layout = sf.scan_file(tmp_path / "snapshot_007")
    assert layout.header_raw[192:] == bytes(range(64)) and layout.format == 2


def test_velocity_kick_rounding_and_gas_blocks(shared_dir, tmp_path):
    run = make_run(ic_format=1, OUTPUTTIMESTEP=True, OUTPUTACCELERATION=True, OUTPUTCHANGEOFENTROPY=True,
                   OUTPUTPOTENTIAL=True)
    read_ic.read_ic(run, os.path.join(shared_dir, "reference/ICs/gassphere_littleendian.dat"))
    P, S, st = run.P, run.SphP, run.state
    rng = np.random.default_rng(3)
    P.grav_accel[:] = rng.normal(size=P.grav_accel.shape).astype(np.float32)
    S.hydro_accel[:] = rng.normal(size=S.hydro_accel.shape).astype(np.float32)
    P.ti_begstep[:] = 1000
    P.ti_endstep[:] = 1000 + 2 * rng.integers(1, 50, P.n) + 1  # odd sums: integer-division midpoint
    S.density[:] = rng.uniform(0.1, 10, S.n).astype(np.float32)
    st.ti_current, st.timebase_interval, st.time = 1100, 3.0 / (1 << 28), 0.5
    run.units.MinEgySpec = 1e-10
    p = run.params
    p.SnapFormat, p.NumFilesPerSnapshot, p.NumFilesWrittenInParallel = 2, 1, 1
    p.OutputDir, p.SnapshotFileBase, p.ComovingIntegrationOn = str(tmp_path) + "/", "s", 0
    p.BoxSize = p.Omega0 = p.OmegaLambda = 0.0
    p.HubbleParam = 1.0
    io.savepositions(run, 1)
    snap = sf.read_snapshot(tmp_path / "s_001")
    assert snap.blocks() == ["POS", "VEL", "ID", "MASS", "U", "RHO", "HSML", "POT", "ACCE", "ENDT", "TSTP"]
    i = 17
    mid = (int(P.ti_begstep[i]) + int(P.ti_endstep[i])) // 2
    dk = (st.ti_current - mid) * st.timebase_interval
    for k in range(3):
        v = np.float32(float(P.vel[i, k]) + float(P.grav_accel[i, k]) * dk)
        v = np.float32(float(v) + float(S.hydro_accel[i, k]) * dk)
        assert snap.get("VEL", 0)[i, k] == v
    u = np.float32(max(1e-10, float(S.entropy[i]) / (2 / 3) * (float(S.density[i])) ** (2 / 3)))
    assert snap.get("U", 0)[i] == u
    assert snap.get("TSTP", 0)[i] == np.float32((int(P.ti_endstep[i]) - 1000) * st.timebase_interval)
    np.testing.assert_array_equal(snap.get("ACCE", 0)[i], (P.grav_accel[i].astype(np.float32) +
                                                           S.hydro_accel[i]).astype(np.float32))


def test_startup_errors_of_first_write():
    run = make_run()
    run.params.NumFilesPerSnapshot, run.params.SnapFormat = 2, 1
    with pytest.raises(EndRun) as err:
        io.check_output_options(run)
    assert err.value.code == 0 and "larger or equal than All.NumFilesPerSnapshot" in err.value.message
    run.params.NumFilesPerSnapshot, run.params.SnapFormat = 1, 4
    with pytest.raises(EndRun, match="Unsupported File-Format"):
        io.check_output_options(run)
    run.params.SnapFormat, run.cfg.HAVE_HDF5 = 3, False
    with pytest.raises(EndRun, match="HDF5 support"):
        io.check_output_options(run)


def test_distribute_file():
    # 3 files on 4 tasks: tasks 0-1 share file 0 (master 0), task 2 file 1, task 3 file 2
    assert [read_ic.distribute_file(3, 0, 0, 3, t) for t in range(4)] == [(0, 0, 1), (0, 0, 1), (1, 2, 2), (2, 3, 3)]
    assert [read_ic.distribute_file(1, 0, 0, 2, t) for t in range(3)] == [(0, 0, 2)] * 3
