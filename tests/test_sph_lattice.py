"""SPH on lattices (pygadget2/density.py, hydra.py, init.py): densities, the smoothing-length
iteration, forces and entropy changes where the answer is known."""

import contextlib
import io

import numpy as np
import pytest

from pygadget2 import density, hydra
from sph_runs import gas_run, hydro_forces, lattice

N_SIDE = 8


def quiet(function, *args, **kwargs):
    """(result, stdout) of a call."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        result = function(*args, **kwargs)
    return result, out.getvalue()


@pytest.fixture(scope="module")
def periodic_lattice():
    """8^3 particles of mass 1/512 on a unit periodic lattice (density 1), at rest, A = 1."""
    run, out = quiet(gas_run, lattice(N_SIDE, 1.0 / N_SIDE), flags={"PERIODIC": True}, BoxSize=1.0)
    quiet(hydro_forces, run)
    return run, out


def test_periodic_lattice_density_is_uniform_and_close_to_m_over_a3(periodic_lattice):
    run, out = periodic_lattice
    S = run.SphP
    assert np.ptp(S.density) <= 1e-6 * S.density.max()  # every particle sees the same lattice
    assert abs(float(S.density[0]) - 1.0) < 0.01  # the SPH estimate of m/a^3 = 1
    # the smoothing-length iteration brought every neighbour number into 50 +- 1
    assert np.all(np.abs(S.num_ngb - 50) <= 1)
    assert "ngb iteration 1: need to repeat for 0000000512 particles." in out.splitlines()
    # density() ends with the pressure of the entropic function and the correction factor
    np.testing.assert_allclose(S.pressure, S.density.astype(np.float64) ** (5 / 3), rtol=1e-6)
    assert np.all(S.dhsml_density_factor > 0.5) and np.all(S.dhsml_density_factor < 2)


def test_lattice_at_rest_has_no_force_and_no_entropy_change(periodic_lattice):
    run, _ = periodic_lattice
    S = run.SphP
    pressure_scale = float(S.pressure.max() / S.density.max() / S.hsml.max())  # P / (rho h)
    assert np.abs(S.hydro_accel).max() <= 1e-6 * pressure_scale
    assert np.all(S.dt_entropy == 0)  # no pair approaches: no viscosity, no entropy change
    cs = np.sqrt(5 / 3 * S.pressure.astype(np.float64) / S.density)
    np.testing.assert_allclose(S.max_signal_vel, 2 * cs, rtol=1e-6)  # c_i + c_j


def test_open_lattice_net_force_is_zero():
    run, _ = quiet(gas_run, lattice(N_SIDE, 1.0 / N_SIDE))
    quiet(hydro_forces, run)
    S, P = run.SphP, run.P
    force = P.mass[:, None].astype(np.float64) * S.hydro_accel
    assert np.abs(force).sum() > 0  # the surface particles are pushed out ...
    assert np.abs(force.sum(axis=0)).max() <= 1e-6 * np.abs(force).sum()  # ... with no net force
    assert np.all(S.dt_entropy == 0)


@pytest.fixture(scope="module")
def big_lattice_interior():
    n = 12
    pos = lattice(n, 1.0, -0.5 * n + 0.5)  # centred on the origin
    inner = np.all(np.abs(pos) < 2, axis=1)  # more than 2h from the surface (h is about 2)
    return pos, inner


@pytest.mark.parametrize("flow", ["contraction", "rotation"])
def test_divergence_and_curl_of_linear_flows(big_lattice_interior, flow):
    pos, inner = big_lattice_interior
    if flow == "contraction":
        vel = -pos.astype(np.float64)  # div v = -3, curl v = 0
    else:
        vel = np.stack([-pos[:, 1], pos[:, 0], np.zeros(len(pos))], axis=1)  # div v = 0, |curl v| = 2
    run, _ = quiet(gas_run, pos, vel=vel, mass=np.ones(len(pos)))
    S = run.SphP
    ids = run.P.id.astype(np.int64) - 1  # the domain decomposition reorders the particles
    here = inner[ids]
    div_expected, curl_expected = (-3.0, 0.0) if flow == "contraction" else (0.0, 2.0)
    # the SPH estimates of a linear field on a lattice: within 2% (the kernel sum is not
    # exactly 1/rho), the same at every interior particle, the zero component zero
    np.testing.assert_allclose(S.div_vel[here], div_expected, rtol=0.02, atol=1e-5)
    np.testing.assert_allclose(S.curl_vel[here], curl_expected, rtol=0.02, atol=1e-5)
    assert np.ptp(S.div_vel[here]) < 1e-5 and np.ptp(S.curl_vel[here]) < 1e-5
    quiet(hydro_forces, run)
    if flow == "contraction":  # approaching pairs: viscosity heats, the signal speed exceeds 2c
        assert np.all(S.dt_entropy[here] > 0)
        cs = np.sqrt(5 / 3 * S.pressure.astype(np.float64) / S.density)
        assert np.all(S.max_signal_vel[here] > 2 * cs[here])
        # uniform heating inside; the viscous pressure is uniform there too: no force
        assert np.ptp(S.dt_entropy[here]) <= 1e-5 * S.dt_entropy[here].max()
        assert np.abs(S.hydro_accel[here]).max() <= 1e-6 * np.abs(S.hydro_accel).max()
    else:  # receding and approaching pairs in a rigid rotation: vdotr = 0, no heating
        assert np.all(np.abs(S.dt_entropy[here]) <= 1e-6 * np.abs(S.dt_entropy).max() + 1e-30)


def test_min_gas_hsml_stops_the_iteration():
    """With a floor MinGasHsml above the wanted Hsml, particles with too many neighbours are
    accepted once Hsml is within 1.01 of the floor."""
    run, _ = quiet(gas_run, lattice(N_SIDE, 1.0 / N_SIDE), flags={"PERIODIC": True}, BoxSize=1.0,
                   MinGasHsmlFractional=40.0)  # 40 * 2.8 * 0.004 = 0.448 > h of 50 neighbours (0.286)
    S = run.SphP
    assert np.all(S.hsml == np.float32(run.state.min_gas_hsml))
    assert np.all(S.num_ngb > 51)


def test_isothermal_gas_has_pressure_a_rho_and_no_entropy_change():
    run, _ = quiet(gas_run, lattice(N_SIDE, 1.0 / N_SIDE), vel=None, flags={"PERIODIC": True, "ISOTHERM_EQS": True},
                   BoxSize=1.0, entropy=2.0)
    S = run.SphP
    np.testing.assert_allclose(S.pressure, 2.0 * S.density.astype(np.float64), rtol=1e-7)
    quiet(hydro_forces, run)
    assert np.all(S.dt_entropy == 0)


def test_sph_boundary_particles_get_no_force_and_no_entropy_change():
    pos = lattice(N_SIDE, 1.0 / N_SIDE)
    run, _ = quiet(gas_run, pos, vel=-pos.astype(np.float64), flags={"SPH_BND_PARTICLES": True})
    run.P.id[:10] = 0  # ID 0 marks a boundary particle
    quiet(hydro_forces, run)
    S = run.SphP
    assert np.all(S.hydro_accel[:10] == 0) and np.all(S.dt_entropy[:10] == 0)
    assert np.any(S.dt_entropy[10:] != 0) and np.any(S.hydro_accel[10:] != 0)


def test_density_loop_writes_every_output_of_the_kernel():
    """numba drops prange stores through result tuples unless they are taken apart first: every
    field of DensitySums / HydroSums must come back filled."""
    pos = lattice(6, 1.0)
    vel = np.stack([-pos[:, 1], pos[:, 0], -pos[:, 2]], axis=1)
    run, _ = quiet(gas_run, pos, vel=vel, mass=np.ones(len(pos)))
    t = density.sph_tree(run)
    S, P = run.SphP, run.P
    d = density.density_sums(S.n, 1, np.float32)
    density.density_kernel(False)(density.DensityTargets(P.pos, S.vel_pred, S.hsml), t, S.vel_pred, P.mass,
                                  density.sph_kernel(run.cfg), d)
    for name in ("ngb", "rho", "div", "dhsml", "rot"):
        assert np.any(getattr(d, name) != 0), name
    config = hydra.hydro_config(run)
    f1 = np.zeros(S.n, np.float32)
    hydra.local_f1(np.arange(S.n), S.arrays(), config, f1)
    h = hydra.hydro_sums(S.n, 1, np.float32)
    hydra.hydro_kernel(False)(hydra.HydroTargets(P.pos, S.vel_pred, S.hsml, P.mass, S.density, S.pressure,
                                                 S.dhsml_density_factor, f1, np.ones(S.n, np.int32)),
                              t, P.arrays(), S.arrays(), hydra.neighbour_data(run, config), density.sph_kernel(run.cfg),
                              config, h)
    for name in ("acc", "dt_entropy", "max_signal_vel"):
        assert np.any(getattr(h, name) != 0), name
