"""The external-potential hook (pygadget2/external.py; its calls in accel.py, potential.py,
global_.py, begrun.py): the built-in potentials' accelerations are minus their gradients, the
external-potential file is parsed strictly, test particles in a Hernquist potential follow the
analytic orbit with energy.txt's energy conserved and the timestep criterion using the external
acceleration, and a Plummer sphere in a fixed NFW halo stays in equilibrium."""

import json
import math
import os

import numpy as np
import pytest

from api_cases import collision_case, energy_columns, environment, output_files, run_cli, run_script
from pygadget2 import snapformat
from pygadget2.external import BUILTINS, ExternalPotential, builtin, custom, read_external_file

SAMPLE_PARAMS = {
    "Hernquist": dict(Mass=3.0, ScaleLength=1.5),
    "NFW": dict(Mass=5.0, ScaleLength=2.0),
    "MiyamotoNagai": dict(Mass=2.0, ScaleLength=3.0, ScaleHeight=0.3),
    "Logarithmic": dict(Velocity=1.2, CoreRadius=0.5, Flattening=0.8),
    "PointMass": dict(Mass=1.0, Softening=0.1),
}


@pytest.mark.parametrize("name", sorted(BUILTINS))
def test_builtin_acceleration_is_minus_gradient(name):
    pot = ExternalPotential(builtin(name, center=(0.3, -0.2, 0.1), **SAMPLE_PARAMS[name]))
    rng = np.random.default_rng(3)
    pos = rng.normal(0, 2.0, (20, 3))
    pos[0] = (0.3, -0.2, 0.1 + 1e-5)  # near the centre (NFW series branch)
    G = 0.7
    acc, _ = pot.evaluate(pos, G)
    h = 1e-5
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        grad = (pot.evaluate(pos + step, G)[1] - pot.evaluate(pos - step, G)[1]) / (2 * h)
        np.testing.assert_allclose(acc[:, k], -grad, rtol=1e-5, atol=1e-6)


def test_builtin_values():
    G = 2.0
    r = np.array([[3.0, 0.0, 4.0]])  # r = 5
    assert ExternalPotential(builtin("Hernquist", Mass=1.5, ScaleLength=1.0)).evaluate(r, G)[1][0] == pytest.approx(-0.5)
    acc, phi = ExternalPotential(builtin("PointMass", Mass=1.0, Softening=0.0)).evaluate(r, G)
    assert phi[0] == pytest.approx(-0.4) and np.linalg.norm(acc[0]) == pytest.approx(2.0 / 25)
    # Miyamoto-Nagai with a = 0 is a Plummer sphere of scale b
    mn = ExternalPotential(builtin("MiyamotoNagai", Mass=1.0, ScaleLength=0.0, ScaleHeight=2.0))
    assert mn.evaluate(r, G)[1][0] == pytest.approx(-G / math.sqrt(25 + 4))
    # NFW: enclosed mass M (ln(1+x) - x/(1+x)) gives the circular velocity
    acc, phi = ExternalPotential(builtin("NFW", Mass=4.0, ScaleLength=2.5)).evaluate(r, G)
    enclosed = 4.0 * (math.log(3.0) - 2.0 / 3.0)
    assert np.linalg.norm(acc[0]) == pytest.approx(G * enclosed / 25)
    assert phi[0] == pytest.approx(-G * 4.0 * math.log(3.0) / 5)
    # logarithmic: flat rotation curve v0 far outside the core
    acc, _ = ExternalPotential(builtin("Logarithmic", Velocity=1.5, CoreRadius=0.01, Flattening=1.0)).evaluate(
        np.array([[100.0, 0, 0]]), G)
    assert math.sqrt(-acc[0, 0] * 100.0) == pytest.approx(1.5, rel=1e-6)


def test_components_add_and_user_function():
    import numba

    @numba.njit
    def harmonic(pos, G, params, acc, pot):
        for i in range(pos.shape[0]):
            pot[i] = 0.5 * params[0] * (pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2)
            for k in range(3):
                acc[i, k] = -params[0] * pos[i, k]

    pos = np.array([[1.0, 2.0, 2.0]])
    total = ExternalPotential(custom(harmonic, [0.5]), builtin("PointMass", Mass=1.0, Softening=0.0))
    acc, phi = total.evaluate(pos, 1.0)
    assert phi[0] == pytest.approx(0.5 * 0.5 * 9 - 1.0 / 3)
    np.testing.assert_allclose(acc[0], -0.5 * pos[0] - pos[0] / 27)
    with pytest.raises(TypeError, match="numba.njit"):
        custom(lambda pos, G, params, acc, pot: None)


def test_bad_builtin_arguments():
    with pytest.raises(ValueError, match="unknown external potential 'Kepler'"):
        builtin("Kepler", Mass=1.0)
    with pytest.raises(ValueError, match="Hernquist needs Mass, ScaleLength"):
        builtin("Hernquist", Mass=1.0)
    with pytest.raises(ValueError, match="ScaleLength = 0.0 must be > 0"):
        builtin("NFW", Mass=1.0, ScaleLength=0.0)
    with pytest.raises(ValueError, match="centre must be 3 finite numbers"):
        builtin("PointMass", center=(0, 0), Mass=1.0, Softening=0.0)


def test_external_file(tmp_path):
    path = tmp_path / "halo.ext"
    path.write_text("% a halo and a disk\nType NFW\nMass 10   % 4 pi rho0 rs^3\nScaleLength 2\n\n"
                    "Type MiyamotoNagai\nMass 1\nScaleLength 3\nScaleHeight 0.3\nCenterZ 0.5\n")
    ext = read_external_file(path)
    assert [c.name for c in ext.components] == ["NFW", "MiyamotoNagai"]
    assert ext.components[1].center.tolist() == [0, 0, 0.5]
    np.testing.assert_array_equal(ext.components[0].params, [10.0, 2.0])


@pytest.mark.parametrize("text,message", [
    ("Type NFW\nMass 1\nScaleLength 2\nMass 3\n", "bad.ext:4: tag 'Mass' given again (first on line 2)"),
    ("Type NFW\nMass 1\nScaleLenght 2\n", "bad.ext:3: tag 'ScaleLenght' is not a parameter of NFW"),
    ("Type NFW\nMass 1\n", "bad.ext:1: NFW needs Mass, ScaleLength"),
    ("Type Kepler\nMass 1\n", "bad.ext:1: unknown potential type 'Kepler'"),
    ("Mass 1\n", "bad.ext:1: 'Mass' before the first 'Type' line"),
    ("Type NFW\nMass one\nScaleLength 2\n", "bad.ext:2: 'Mass one': not a number"),
    ("% nothing\n", "bad.ext: no 'Type' line"),
])
def test_external_file_errors(tmp_path, text, message):
    (tmp_path / "bad.ext").write_text(text)
    with pytest.raises(ValueError) as error:
        read_external_file(str(tmp_path / "bad.ext"))
    assert message in str(error.value).replace(str(tmp_path) + os.sep, "")


# --- runs --------------------------------------------------------------------------------

def _write_case(directory, components, time_max, snapshot_every, **tags):
    from pygadget2.tools.ics.common import Component, write_ics
    from pygadget2.tools.ics.paramfile import write_parameter_file

    os.makedirs(os.path.join(directory, "out"), exist_ok=True)
    write_ics(os.path.join(directory, "ics.dat"), [Component(*c) for c in components], force=True)
    values = dict(InitCondFile="ics.dat", OutputDir="out/", TimeMax=time_max,
                  TimeBetSnapshot=snapshot_every, GravityConstantInternal=1, TimeBetStatistics=0.25)
    values.update(tags)
    write_parameter_file(os.path.join(directory, "run.param"), **values)


HERNQUIST = dict(Mass=1.0, ScaleLength=1.0)
ORBIT_SCRIPT = """
import json
import numpy as np
import pygadget2
from pygadget2.external import builtin

sim = pygadget2.Simulation("run.param", options=["COMPUTE_POTENTIAL_ENERGY", "OUTPUTPOTENTIAL",
                                                 "OUTPUTTIMESTEP"],
                           external=builtin("Hernquist", **%r))
sim.step()
first = sim.particles[1]
steps = {"ids": first.ids.tolist(), "timestep": first.timestep.tolist(), "pos": first.pos.tolist(),
         "interval": sim.run_state.state.timebase_interval}
track = []
while sim.step():
    p = sim.particles[1]
    order = np.argsort(p.ids)
    track.append([sim.time] + p.pos[order].ravel().tolist() + p.vel[order].ravel().tolist())
json.dump({"first": steps, "track": track}, open("orbit.json", "w"))
""" % HERNQUIST


def _hernquist_phi(r):
    return -HERNQUIST["Mass"] / (r + HERNQUIST["ScaleLength"])


def _turning_points_and_period(energy, angmom):
    from scipy.optimize import brentq

    f = lambda r: 2 * (energy - _hernquist_phi(r)) - angmom ** 2 / r ** 2  # noqa: E731
    r_circ = brentq(lambda r: angmom ** 2 / r ** 3 - 1 / (r + 1) ** 2, 1e-3, 1e3)  # where f is largest
    peri, apo = brentq(f, 1e-4, r_circ), brentq(f, r_circ, 1e3)
    theta, weights = np.polynomial.legendre.leggauss(200)
    theta = theta * math.pi / 2  # r = mid + half sin(theta): the endpoint singularities cancel
    mid, half = (apo + peri) / 2, (apo - peri) / 2
    r = mid + half * np.sin(theta)
    period = 2 * np.sum(weights * math.pi / 2 * half * np.cos(theta) / np.sqrt(f(r)))
    return peri, apo, period


def test_test_particles_in_hernquist_potential(tmp_path):
    # two test particles (mass 1e-10: their own gravity is 1e-10 of the external one): one on an
    # eccentric orbit in the x-y plane, one on a circular orbit in the y-z plane
    v_circ = math.sqrt(1.0 / 4.0)  # r = 1, M = a = 1: G M r / (r + a)^2
    mass = 1e-10
    _write_case(tmp_path, [(1, np.array([[2.0, 0, 0], [0, 1.0, 0]]),
                            np.array([[0.0, 0.33, 0.0], [0, 0, v_circ]]), np.full(2, mass))],
                time_max=50.0, snapshot_every=25.0, SofteningHalo=0.01, MaxSizeTimestep=1.0)
    run_script(tmp_path, ORBIT_SCRIPT)
    result = json.load(open(tmp_path / "orbit.json"))
    # the timestep criterion saw the external acceleration: dt = sqrt(2 eta eps / |a|) floored
    # to a power of two of the timeline (without it |a| ~ 1e-10 would give MaxSizeTimestep)
    first = result["first"]
    for pid, dt, pos in zip(first["ids"], first["timestep"], first["pos"]):
        r = float(np.linalg.norm(pos))
        accel = 1.0 / (r + 1.0) ** 2
        ticks = math.sqrt(2 * 0.025 * 0.01 / accel) / first["interval"]
        assert dt == pytest.approx(2 ** math.floor(math.log2(ticks)) * first["interval"], rel=1e-6), pid
    track = np.array(result["track"])
    pos = track[:, 1:7].reshape(-1, 2, 3)
    vel = track[:, 7:13].reshape(-1, 2, 3)
    r = np.linalg.norm(pos, axis=2)
    # circular orbit: radius and phase as the analytic ones (angular velocity v_c / r)
    assert np.max(np.abs(r[:, 1] - 1.0)) < 2e-3
    phase = np.unwrap(np.arctan2(pos[:, 1, 2], pos[:, 1, 1]))
    assert phase[-1] > 20  # about four revolutions
    assert np.max(np.abs(phase - v_circ * track[:, 0])) < 1e-3 * phase[-1]
    # eccentric orbit: turning points and radial period of the analytic orbit
    e0 = 0.5 * 0.33 ** 2 + _hernquist_phi(2.0)
    peri, apo, period = _turning_points_and_period(e0, 2.0 * 0.33)
    assert r[:, 0].min() == pytest.approx(peri, rel=2e-3)
    assert r[:, 0].max() == pytest.approx(apo, rel=2e-3)
    minima = [k for k in range(1, len(r) - 1)
              if r[k, 0] < r[k - 1, 0] and r[k, 0] <= r[k + 1, 0] and r[k, 0] < (peri + apo) / 2]
    assert len(minima) >= 3
    measured = (track[minima[-1], 0] - track[minima[0], 0]) / (len(minima) - 1)
    assert measured == pytest.approx(period, rel=5e-3)
    lz = pos[:, 0, 0] * vel[:, 0, 1] - pos[:, 0, 1] * vel[:, 0, 0]
    assert np.max(np.abs(lz / (2.0 * 0.33) - 1)) < 1e-4
    # energy.txt: potential = sum m phi_ext (not half of it), kinetic 0.5 m v^2, total conserved
    energy = energy_columns(tmp_path / "out" / "energy.txt")
    expected_pot = mass * (_hernquist_phi(2.0) + _hernquist_phi(1.0))
    expected_kin = 0.5 * mass * (0.33 ** 2 + v_circ ** 2)
    assert energy[0, 2] == pytest.approx(expected_pot, rel=1e-5)
    assert energy[0, 3] == pytest.approx(expected_kin, rel=1e-5)
    total = energy[:, 2] + energy[:, 3]
    assert len(total) > 100 and np.max(np.abs(total / total[0] - 1)) < 1e-3
    swing = np.max(np.abs(energy[:, 2] / energy[0, 2] - 1))
    assert swing > 0.1  # the potential energy does change: its conservation is no accident
    # the POT block holds the external potential at POS
    snap = snapformat.read_snapshot(str(tmp_path / "out" / "snapshot_001"))
    phi = _hernquist_phi(np.linalg.norm(snap.data["POS"][1].astype(np.float64), axis=1))
    np.testing.assert_allclose(snap.data["POT"][1], phi, rtol=1e-5)


# --- a Plummer sphere in a fixed NFW halo ------------------------------------------------

NFW = dict(Mass=10.0, ScaleLength=2.0)
PLUMMER_MASS, PLUMMER_B, N_PLUMMER = 1.0, 1.0, 1000


def _plummer_in_nfw(rng):
    """Positions from the Plummer profile, velocities isotropic Gaussian with the Jeans
    dispersion sigma^2(r) = 1/rho int_r^inf rho G (M_plummer + M_nfw) / r'^2 dr'."""
    from scipy.integrate import quad

    x = rng.random(4 * N_PLUMMER)
    radius = PLUMMER_B / np.sqrt(x ** (-2.0 / 3.0) - 1.0)
    radius = radius[radius < 10 * PLUMMER_B][:N_PLUMMER]
    rho = lambda r: (1 + r * r / PLUMMER_B ** 2) ** -2.5  # noqa: E731
    m_pl = lambda r: PLUMMER_MASS * r ** 3 / (r * r + PLUMMER_B ** 2) ** 1.5  # noqa: E731
    m_nfw = lambda r: NFW["Mass"] * (math.log1p(r / NFW["ScaleLength"])  # noqa: E731
                                     - r / (r + NFW["ScaleLength"]))
    sigma2 = np.array([quad(lambda s: rho(s) * (m_pl(s) + m_nfw(s)) / s ** 2, r, np.inf)[0] / rho(r)
                       for r in radius])
    direction = rng.normal(size=(N_PLUMMER, 3))
    pos = radius[:, None] * direction / np.linalg.norm(direction, axis=1)[:, None]
    vel = rng.normal(size=(N_PLUMMER, 3)) * np.sqrt(sigma2)[:, None]
    return pos - pos.mean(axis=0), vel - vel.mean(axis=0)


def _lagrangian_radii(snapshot_path):
    pos = snapformat.read_snapshot(snapshot_path).data["POS"][1].astype(np.float64)
    return np.quantile(np.linalg.norm(pos, axis=1), [0.25, 0.5, 0.75])


def test_plummer_sphere_in_nfw_halo_stays_in_equilibrium(tmp_path):
    pos, vel = _plummer_in_nfw(np.random.default_rng(11))
    _write_case(tmp_path, [(1, pos, vel, np.full(N_PLUMMER, PLUMMER_MASS / N_PLUMMER))],
                time_max=6.0, snapshot_every=2.0, SofteningHalo=0.02, MaxSizeTimestep=0.05)
    (tmp_path / "nfw.ext").write_text("Type NFW\nMass %r\nScaleLength %r\n" % (NFW["Mass"], NFW["ScaleLength"]))
    with open(tmp_path / "opts", "w") as fh:
        fh.write("OPT += -DPEANOHILBERT\n")
    run_cli(tmp_path, ["--options", "opts", "--external-potential", "nfw.ext", "run.param"])
    radii = [_lagrangian_radii(str(tmp_path / "out" / ("snapshot_%03d" % k))) for k in range(4)]
    change = np.array(radii) / radii[0] - 1
    assert np.max(np.abs(change)) < 0.05, change
    # the same sphere without the halo is far from equilibrium: the check can fail
    os.rename(tmp_path / "out", tmp_path / "with_halo")
    os.makedirs(tmp_path / "out")
    run_cli(tmp_path, ["--options", "opts", "run.param"])
    alone = _lagrangian_radii(str(tmp_path / "out" / "snapshot_003")) / radii[0] - 1
    assert alone[1] > 0.2, alone


def test_comoving_runs_refused(tmp_path):
    from pygadget2.tools.ics.paramfile import parameter_text

    _write_case(tmp_path, [(1, np.eye(3), np.zeros((3, 3)), np.ones(3))], time_max=1.0, snapshot_every=1.0)
    (tmp_path / "p.ext").write_text("Type PointMass\nMass 1\nSoftening 0\n")
    text = parameter_text(InitCondFile="ics.dat", OutputDir="out/", ComovingIntegrationOn=1, TimeBegin=0.1,
                          TimeMax=1.0, TimeBetSnapshot=1.1, TimeOfFirstSnapshot=0.1, Omega0=1.0,
                          HubbleParam=0.7)
    (tmp_path / "run.param").write_text(text)
    (tmp_path / "opts").write_text("")
    result = run_cli(tmp_path, ["--options", "opts", "--external-potential", "p.ext", "run.param"])
    assert "pygadget2: external potentials are for Newtonian runs" in result.stdout
    assert not os.path.exists(tmp_path / "out" / "energy.txt")


def test_bad_external_file_on_command_line(tmp_path):
    import subprocess
    import sys

    (tmp_path / "bad.ext").write_text("Type NFW\nMass 1\n")
    (tmp_path / "opts").write_text("")
    result = subprocess.run([sys.executable, "-m", "pygadget2", "--options", "opts", "--external-potential",
                             "bad.ext", "run.param"], cwd=tmp_path, capture_output=True, text=True,
                            env=environment())
    assert result.returncode == 1
    assert "pygadget2: bad.ext:1: NFW needs Mass, ScaleLength" in result.stderr


def test_api_and_command_line_ways_of_naming_a_potential(tmp_path):
    from pygadget2.external import as_external
    from pygadget2.main import split_arguments

    path = tmp_path / "h.ext"
    path.write_text("Type Hernquist\nMass 2\nScaleLength 1\n")
    component = builtin("Hernquist", Mass=2.0, ScaleLength=1.0)
    pos = np.array([[1.0, 1.0, 0.5]])
    for spec in (str(path), path, component, [component], ExternalPotential(component)):
        np.testing.assert_array_equal(as_external(spec).evaluate(pos, 1.0)[1], -2.0 / (1.5 + 1.0))
    assert as_external(None) is None
    with pytest.raises(TypeError, match="external: expected"):
        as_external(42)
    assert split_arguments(["--options=o", "--external-potential", "h.ext", "run.param", "1"]) == (
        {"options": "o", "external": "h.ext"}, ["run.param", "1"])
    assert split_arguments(["--external-potential=h.ext", "run.param"]) == (
        {"options": None, "external": "h.ext"}, ["run.param"])
    assert split_arguments(["run.param", "--options", "x"])[1] == ["run.param", "--options", "x"]


RESTART_SCRIPT = """
import os, sys
import pygadget2
from pygadget2.external import builtin

halo = builtin("NFW", Mass=50.0, ScaleLength=10.0, center=(5.0, 0.0, 0.0))
out = sys.argv[1]
flag = int(sys.argv[2])
sim = pygadget2.Simulation(out + ".param", options="Makefile.options", restart_flag=flag,
                           external=halo)
if flag == 0 and out == "stopped":
    for _ in range(7):
        sim.step()
    open(out + "/stop", "w").close()
    assert not sim.step() and sim.finished and sim.time < sim.params.TimeMax
else:
    sim.run()
"""


def test_external_potential_run_stopped_and_continued_equals_uninterrupted(tmp_path):
    """Simulation(restart_flag=1) with the potential given again continues exactly."""
    from api_cases import collision_case, output_files

    from api_cases import run_cli

    case = collision_case(tmp_path, outputs=("whole", "stopped", "plain"), time_max=0.02)
    run_cli(case, ["--options", "Makefile.options", "plain.param"])
    run_script(case, RESTART_SCRIPT.replace("sys.argv[1]", "'whole'").replace("int(sys.argv[2])", "0"))
    run_script(case, RESTART_SCRIPT.replace("sys.argv[1]", "'stopped'").replace("int(sys.argv[2])", "0"))
    stopped_early = output_files(case, "stopped")
    run_script(case, RESTART_SCRIPT.replace("sys.argv[1]", "'stopped'").replace("int(sys.argv[2])", "1"))
    whole = output_files(case, "whole")
    assert len(stopped_early) < len(whole)
    assert output_files(case, "stopped") == whole
    plain = output_files(case, "plain")
    assert plain.keys() == whole.keys() and plain["snapshot_001"] != whole["snapshot_001"]  # the halo acts
