"""The Python API (pygadget2/simulation.py, the shared main loop of pygadget2/run.py):
Simulation.run() and repeated Simulation.step() write the command line's files byte for byte
(at 1 and 2 ranks), .particles are the snapshot's values, and their physical units are
astropy's."""

import math
import os

import numpy as np
import pytest

from api_cases import collision_case, output_files, run_cli, run_script
from pygadget2 import snapformat
from pygadget2.options import OptionsError
from pygadget2.simulation import ParticleSet, ParticleType, UnitSystem, option_set_of

API_SCRIPT = """
import numpy as np
import pygadget2

sim = pygadget2.Simulation("api.param", options="Makefile.options")
sim.run()
assert sim.finished and not sim.step()
parts = sim.particles
np.savez("api_particles_%d.npz" % sim.comm.rank,
         **{"%s_%d" % (name, p.type): getattr(p, name)
            for p in parts for name in ("pos", "vel", "ids", "mass")})
phys = parts.physical()
np.savez("api_physical_%d.npz" % sim.comm.rank,
         **{"%s_%d" % (name, p.type): getattr(p, name).cgs.value
            for p in phys for name in ("pos", "vel", "mass")})
"""

STEP_SCRIPT = """
import pygadget2

sim = pygadget2.Simulation("step.param", options=["UNEQUALSOFTENINGS", "PEANOHILBERT",
                                                  "WALLCLOCK", "SYNCHRONIZATION"])
for _ in range(3):
    assert sim.step()
assert sim.step_number == 3
sim.run(until=0.012)
assert 0.012 <= sim.time < 0.013, sim.time
while sim.step():
    pass
assert sim.finished and sim.time == sim.params.TimeMax
"""


def test_api_run_and_steps_equal_command_line(tmp_path):
    case = collision_case(tmp_path, outputs=("cli", "api", "step"))
    run_cli(case, ["--options", "Makefile.options", "cli.param"])
    run_script(case, API_SCRIPT)
    run_script(case, STEP_SCRIPT)
    cli = output_files(case, "cli")
    assert len([n for n in cli if n.startswith("snapshot_")]) == 5 and "energy.txt" in cli
    assert output_files(case, "api") == cli
    assert output_files(case, "step") == cli
    final = snapformat.read_snapshot(os.path.join(case, "api", "snapshot_004"))
    saved = np.load(os.path.join(case, "api_particles_0.npz"))
    for t in (1, 2):
        for block, name in (("POS", "pos"), ("VEL", "vel"), ("ID", "ids")):
            np.testing.assert_array_equal(saved["%s_%d" % (name, t)], final.data[block][t])
        assert np.all(saved["mass_%d" % t] == np.float32(final.header["mass"][t]))
    physical = np.load(os.path.join(case, "api_physical_0.npz"))
    exact = {k: saved[k].astype(np.float64) for k in ("pos_1", "vel_2", "mass_1")}
    np.testing.assert_allclose(physical["pos_1"], exact["pos_1"] * 3.085678e21, rtol=1e-15)
    np.testing.assert_allclose(physical["vel_2"], exact["vel_2"] * 1e5, rtol=1e-15)
    np.testing.assert_allclose(physical["mass_1"], exact["mass_1"] * 1.989e43, rtol=1e-15)


MPI_SCRIPT = API_SCRIPT + """
n_local = sum(p.n for p in parts)
total = sim.comm.allreduce_sum(n_local)
assert total == 200, total
assert n_local < 200 or sim.comm.size == 1
"""


@pytest.mark.mpi
def test_api_under_mpiexec_equals_command_line(tmp_path):
    case = collision_case(tmp_path, outputs=("cli", "api"), time_max=0.02)
    run_cli(case, ["--options", "Makefile.options", "cli.param"], ranks=2)
    run_script(case, MPI_SCRIPT, ranks=2)
    assert output_files(case, "api") == output_files(case, "cli")
    ids = np.concatenate([np.load(os.path.join(case, "api_particles_%d.npz" % r))[k]
                          for r in (0, 1) for k in ("ids_1", "ids_2")
                          if k in np.load(os.path.join(case, "api_particles_%d.npz" % r))])
    np.testing.assert_array_equal(np.sort(ids), np.arange(1, 201))


# --- units -------------------------------------------------------------------------------

def _one_type(values):
    return ParticleSet({0: ParticleType(type=0, ids=np.array([1, 2]), **values)},
                       UnitSystem(3.085678e24, 1.989e43, 1e5, comoving=True, hubble_param=0.7,
                                  scale_factor=0.25))


def test_physical_units_as_astropy_says():
    u = pytest.importorskip("astropy.units")
    const = pytest.importorskip("astropy.constants")
    values = dict(pos=np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]),
                  vel=np.array([[10.0, 0, 0], [0, 20.0, 0]]),
                  mass=np.array([1.0, 2.0]), u=np.array([100.0, 400.0]),
                  rho=np.array([1e-8, 2e-8]), hsml=np.array([0.5, 1.0]))
    cgs = _one_type(values).physical()[0]
    a, h = 0.25, 0.7
    mpc = (1 * u.Mpc).to(u.cm).value / 3.085678e24  # astropy's Mpc / GADGET's UnitLength
    np.testing.assert_allclose(cgs.pos.to(u.Mpc).value, values["pos"] * a / h / mpc, rtol=1e-7)
    np.testing.assert_allclose(cgs.hsml.to(u.kpc).value, values["hsml"] * a / h / mpc * 1e3, rtol=1e-7)
    np.testing.assert_allclose(cgs.vel.to(u.km / u.s).value, values["vel"] * math.sqrt(a), rtol=1e-7)
    msun = (1 * u.Msun).to(u.g).value / 1.989e33
    np.testing.assert_allclose(cgs.mass.to(u.Msun).value, values["mass"] * 1e10 / h / msun, rtol=1e-7)
    np.testing.assert_allclose(cgs.u.to(u.km ** 2 / u.s ** 2).value, values["u"], rtol=1e-7)
    rho_unit = 1.989e43 / 3.085678e24 ** 3
    np.testing.assert_allclose(cgs.rho.to(u.g / u.cm ** 3).value,
                               values["rho"] * rho_unit * h * h / a ** 3, rtol=1e-7)
    assert cgs.pos.unit == u.cm and cgs.rho.unit == u.g / u.cm ** 3
    assert cgs.pot is None and cgs.ids.dtype.kind == "i"
    # GADGET-2's G (6.672e-8) in these units agrees with astropy's to its 4 digits
    system = _one_type(values).units
    G_internal = 6.672e-8 / system.length_in_cm ** 3 * system.mass_in_g * system.time_in_s ** 2
    G_astropy = (const.G * (1.989e43 * u.g) * (system.time_in_s * u.s) ** 2
                 / (3.085678e24 * u.cm) ** 3).decompose().value
    assert abs(G_internal / G_astropy - 1) < 5e-4


def test_newtonian_units_ignore_h_and_a():
    system = UnitSystem(3.085678e21, 1.989e43, 1e5, comoving=False, hubble_param=0.7, scale_factor=0.5)
    assert system.factor("pos") == (3.085678e21, "cm")
    assert system.factor("mass") == (1.989e43, "g")
    assert system.factor("timestep") == (3.085678e16, "s")
    assert system.factor("acc")[0] == pytest.approx(1e10 / 3.085678e21)


def test_particle_set_by_name_and_missing_type():
    parts = ParticleSet({1: ParticleType(1, np.zeros((2, 3)), np.zeros((2, 3)), np.arange(2), np.ones(2))},
                        UnitSystem(1.0, 1.0, 1.0))
    assert parts["halo"] is parts[1] and parts.types == [1] and "gas" not in parts
    with pytest.raises(KeyError, match="no particles of type 'gas'"):
        parts["gas"]


# --- options -----------------------------------------------------------------------------

def test_options_from_list_and_dict():
    from_list = option_set_of(["PERIODIC", "-DPMGRID=64", "ASMTH=1.5"])
    from_dict = option_set_of({"PERIODIC": True, "PMGRID": 64, "ASMTH": 1.5, "NOGRAVITY": False})
    assert from_list.flags == from_dict.flags == {"PERIODIC": True, "PMGRID": 64, "ASMTH": 1.5}
    assert from_list.config_hash() == from_dict.config_hash()
    with pytest.raises(OptionsError, match="unknown option -DPERIODICC"):
        option_set_of(["PERIODICC"])
    with pytest.raises(OptionsError, match="TWODIMS requires PERIODIC"):
        option_set_of({"TWODIMS": True})
    with pytest.raises(TypeError):
        option_set_of(42)
