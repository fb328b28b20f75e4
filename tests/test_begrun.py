"""begrun's start-up output (pygadget2/begrun.py, structs.py): the banner, communication-buffer
sizes and units block, compared with GADGET-2's stdout of every reference run (logs.md §7.1)."""

import io
import json
import os
import shutil
import types

import pytest

from configs import config_of_text, full_config
from conftest import ref_runs
from pygadget2 import begrun
from pygadget2.allvars import BunchSizes, Run
from pygadget2.comm import SerialComm
from pygadget2.parameters import read_parameter_file

NOTE = ("Note: This is a massively parallel code, but you are running with 1 processor only.\n"
        "Compared to an equivalent serial code, there is some unnecessary overhead.\n")


def _cfg(path):
    return config_of_text(open(path).read(), path)


@pytest.mark.parametrize("run", ref_runs(), ids=os.path.basename)
def test_startup_block_as_gadget2(run, tmp_path, monkeypatch, capsys):
    name = next(n for n in os.listdir(run) if n.endswith(".param"))
    shutil.copy(os.path.join(run, name), tmp_path)
    shutil.copy(os.path.join(run, "outputs.txt"), tmp_path)
    (tmp_path / "output").mkdir()
    monkeypatch.chdir(tmp_path)
    ntask = json.load(open(os.path.join(run, "run.json")))["np"]
    cfg = _cfg(os.path.join(run, "Makefile.options"))
    found = io.StringIO()
    params = read_parameter_file(name, ntask, cfg, out=found, err=io.StringIO())
    state = Run(params=params, cfg=cfg, comm=SerialComm())
    begrun.allocate_commbuffers(state)
    state.units = begrun.set_units(params, cfg)
    begrun.print_units(state)
    expected = ((NOTE if ntask == 1 else "") + begrun.banner(ntask) + found.getvalue()
                + capsys.readouterr().out)
    reference = open(os.path.join(run, "stdout.txt")).read()
    assert reference.startswith(expected)
    assert state.bunch_sizes == BunchSizes(**begrun.commbuffer_sizes(params.BufferSize, cfg))
    assert state.bunch_sizes.force > 0


def test_units_operation_order():
    params = types.SimpleNamespace(UnitLength_in_cm=3.085678e21, UnitMass_in_g=1.989e43,
                                   UnitVelocity_in_cm_per_s=1e5, GravityConstantInternal=0,
                                   MinGasTemp=100.0)
    units = begrun.set_units(params, full_config())
    t = 3.085678e21 / 1e5
    assert units.UnitTime_in_s == t
    assert units.G == 6.672e-8 / 3.085678e21 ** 3 * 1.989e43 * t ** 2
    assert "%g" % units.G == "43007.1" and units.Hubble == 3.2407789e-18 * t
    assert units.MinEgySpec > 0
    iso = begrun.set_units(params, full_config(ISOTHERM_EQS=True))
    assert iso.MinEgySpec == 0.0
    fixed = begrun.set_units(types.SimpleNamespace(**dict(vars(params), GravityConstantInternal=1.0)),
                             full_config())
    assert fixed.G == 1.0


def test_commbuffer_int_arithmetic():
    cfg = full_config()
    assert begrun.commbuffer_sizes(5, cfg) == {"force": 119156, "density": 40960,
                                              "hydro": 32768, "domain": 32768}
    assert begrun.commbuffer_sizes(0, cfg)["force"] == 0
