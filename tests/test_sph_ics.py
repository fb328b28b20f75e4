"""Gas ICs that GADGET-2 would run into nonsense end the run at read time with a message naming
the file, block and problem (pygadget2/read_ic.py); a gas IC is otherwise accepted."""

import os

import numpy as np
import pytest

from pygadget2 import read_ic, snapformat as sf
from pygadget2.endrun import EndRun
from small_ics import small_snapshot
from test_io_read_ic import make_run


def gas_ic(tmp_path, u, mass=0.01, mass_block=None):
    snap = small_snapshot(n=len(u), ptype=0, mass=mass, mass_block=mass_block)
    snap.data["U"] = {0: np.asarray(u, "<f4")}
    (path,) = sf.write_snapshot(snap, tmp_path / "ic")
    return path


def _refusal(path):
    run = make_run()
    with pytest.raises(EndRun) as err:
        read_ic.read_ic(run, str(path))
    return err.value


def test_negative_specific_energy_is_refused(tmp_path):
    u = np.ones(20)
    u[[5, 9]] = -1.0
    stop = _refusal(gas_ic(tmp_path, u))
    assert stop.code == 1
    assert stop.message.startswith("pygadget2: file '%s', block U: 2 of the gas particles have negative values "
                                   "(specific energy, or entropy if the header's flag_entropy_instead_u is set), "
                                   "the first of them gas particle 5 in the file: -1" % (tmp_path / "ic"))


def test_nan_specific_energy_is_refused(tmp_path):
    u = np.ones(20)
    u[3] = np.nan
    stop = _refusal(gas_ic(tmp_path, u))
    assert stop.message.startswith("pygadget2: file '%s', block U: 1 of the type-0 particles have non-finite values"
                                   % (tmp_path / "ic"))


def test_gas_without_mass_is_refused(tmp_path):
    stop = _refusal(gas_ic(tmp_path, np.ones(20), mass_block=np.zeros(20)))
    assert stop.message.startswith("pygadget2: initial conditions '%s': all 20 particle masses are zero"
                                   % (tmp_path / "ic"))
    # massless gas among massive other particles: its densities would be zero
    snap = small_snapshot(n=20, ptype=0, mass=0.0, mass_block=np.zeros(20))
    snap.data["U"] = {0: np.ones(20, "<f4")}
    halo = small_snapshot(n=10, ptype=1, mass=0.5)
    npart = [20, 10, 0, 0, 0, 0]
    snap.header["npart"] = snap.header["npartTotal"] = npart
    snap.header["mass"] = [0.0, 0.5, 0, 0, 0, 0]
    for block in ("POS", "VEL", "ID"):
        snap.data[block][1] = halo.data[block][1]
    snap.data["ID"][1] = snap.data["ID"][1] + 20
    snap.header_raw = snap.file_headers[0] = snap.header.tobytes()
    snap.file_npart = [npart]
    (path,) = sf.write_snapshot(snap, tmp_path / "mixed")
    stop = _refusal(path)
    assert stop.message.startswith("pygadget2: initial conditions '%s': all 20 gas particles have zero mass" % path)


def test_good_gas_ic_is_read_with_u_in_the_entropy_field(tmp_path):
    run = make_run()
    read_ic.read_ic(run, str(gas_ic(tmp_path, np.linspace(1, 2, 20))))
    assert run.n_gas == 20 and run.state.tot_n_gas == 20
    np.testing.assert_array_equal(np.sort(run.SphP.entropy), np.linspace(1, 2, 20).astype(np.float32))


def test_command_line_refuses_negative_u_and_writes_no_snapshot(tmp_path, config_cache):
    from test_cli import _param_file, pygadget2

    u = np.ones(64)
    u[7] = -2.0
    snap = small_snapshot(n=64, ptype=0, mass=0.01)
    snap.data["U"] = {0: u.astype("<f4")}
    sf.write_snapshot(snap, tmp_path / "ic")
    name = _param_file(tmp_path, InitCondFile="ic", TimeBegin="0", TimeMax="1", PartAllocFactor="1.5",
                       TreeAllocFactor="5", ComovingIntegrationOn="0")
    result = pygadget2([name], tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "block U: 1 of the gas particles have negative values" in result.stdout
    assert not [f for f in os.listdir(tmp_path / "out") if f.startswith(("x_", ".x_"))]
