"""pygadget2-ic-disk and pygadget2-ic-combine (pygadget2/tools/ics/diskgalaxy.py, combine.py,
profiles.py): the components have the requested masses, scale lengths and Toomre Q measured
from the particles; the halo's velocities follow the Jeans equation; the pair's orbit has the
requested pericentre and energy (two-body check) and the requested spins."""

import numpy as np
import pytest
from reference_runs import assert_same_bytes

from pygadget2 import snapformat as sf
from pygadget2.tools.ics import combine, common, diskgalaxy
from pygadget2.tools.ics import profiles as prof


@pytest.fixture(scope="module")
def galaxy():
    params = diskgalaxy.DiskGalaxyParameters(n_halo=20000, n_disk=12000, n_bulge=3000, bulge_mass_fraction=0.01,
                                             n_gas=2000, gas_fraction=0.2, toomre_q=1.8, seed=11)
    model = diskgalaxy.DiskGalaxy(params)
    return model, {c.ptype: c for c in model.components()}


def cylindrical(c):
    R = np.hypot(c.pos[:, 0], c.pos[:, 1])
    v_r = (c.pos[:, 0] * c.vel[:, 0] + c.pos[:, 1] * c.vel[:, 1]) / R
    v_phi = (c.pos[:, 0] * c.vel[:, 1] - c.pos[:, 1] * c.vel[:, 0]) / R
    return R, v_r, v_phi


def test_masses_and_scales(galaxy):
    model, parts = galaxy
    m200 = model.m200
    assert m200 == pytest.approx(160.0 ** 3 / (10 * common.Units().G * 0.1))
    assert parts[1].total_mass == pytest.approx(m200 * (1 - 0.041 - 0.01))
    assert parts[2].total_mass == pytest.approx(m200 * 0.041 * 0.8)
    assert parts[0].total_mass == pytest.approx(m200 * 0.041 * 0.2)
    assert parts[3].total_mass == pytest.approx(m200 * 0.01)
    for ptype in (0, 2):  # exponential: <R> = 2 Rd; sech^2(z/z0): median |z| = z0 artanh(1/2)
        R = np.hypot(parts[ptype].pos[:, 0], parts[ptype].pos[:, 1])
        assert np.mean(R) == pytest.approx(2 * model.rd, rel=0.03)
        assert np.median(np.abs(parts[ptype].pos[:, 2])) == pytest.approx(model.z0 * np.arctanh(0.5), rel=0.05)
    for ptype, a in ((1, model.a_halo), (3, model.a_bulge)):  # Hernquist: half of M(<rmax) within (1+sqrt2) a
        r = np.linalg.norm(parts[ptype].pos, axis=1)
        top = 1.0 if ptype == 3 else prof.hernquist_mass(model.halo_rmax, 1.0, a)
        s = np.sqrt(0.5 * top)
        assert np.median(r) == pytest.approx(a * s / (1 - s), rel=0.05)
    assert np.all(np.linalg.norm(parts[1].pos, axis=1) <= model.halo_rmax)


def test_scale_length_from_spin_follows_mo_mao_white():
    """Rd = lambda r200 / sqrt(2 f_c) f_R (jd = md), with f_R = 2 / int e^-u u^2 v_c(Rd u)/V200 du."""
    model = diskgalaxy.DiskGalaxy(diskgalaxy.DiskGalaxyParameters(spin=0.05, n_halo=10, n_disk=10))
    u = np.linspace(1e-4, 30, 3000)
    f_r = 2.0 / np.trapezoid(np.exp(-u) * u * u * np.sqrt(model.thin_circular_velocity2(u * model.rd)) / 160.0, u)
    assert model.rd == pytest.approx(0.05 * model.r200 / np.sqrt(2 * diskgalaxy.nfw_fc(10.0)) * f_r, rel=1e-6)
    assert 0.5 < f_r < 1.5
    explicit = diskgalaxy.DiskGalaxy(diskgalaxy.DiskGalaxyParameters(disk_scale_length=3.5, n_halo=10, n_disk=10))
    assert explicit.rd == 3.5 and explicit.z0 == pytest.approx(0.7)


def test_toomre_q_and_rotation_measured_from_particles(galaxy):
    model, parts = galaxy
    R, v_r, v_phi = cylindrical(parts[2])
    edges = np.linspace(0.5, 3.0, 6) * model.rd
    for lo, hi in zip(edges[:-1], edges[1:]):
        ring = (R >= lo) & (R < hi)
        r_mid = np.mean(R[ring])
        sigma = parts[2].mass[ring].sum() / (np.pi * (hi * hi - lo * lo))
        q = np.std(v_r[ring]) * model.kappa(r_mid) / (3.36 * model.G * sigma)
        assert q == pytest.approx(1.8, rel=0.1)
        vc = np.sqrt(model.circular_velocity2(r_mid))
        assert 0.6 * vc < np.mean(v_phi[ring]) < vc  # asymmetric drift: slower than circular
        z = parts[2].pos[ring, 2]
        assert np.mean(v_phi[ring]) == pytest.approx(np.mean(model.mean_rotation(R[ring], z)), rel=0.03)
    gas_R, gas_vr, gas_vphi = cylindrical(parts[0])
    assert np.std(gas_vr) < 0.05 * np.mean(gas_vphi)  # cold: only the removed mean velocity
    assert np.mean(gas_vphi) > np.mean(v_phi)  # the cold gas disk rotates faster than the stars
    assert np.allclose(parts[0].u, common.u_from_temperature(1e4))


def test_disk_vertical_dispersion_balances_the_sheet(galaxy):
    """sigma_z^2 >= pi G Sigma z0 (the self-gravitating sheet) and equals it plus the halo's
    pull, which is small in the inner disk."""
    model, parts = galaxy
    R = np.hypot(parts[2].pos[:, 0], parts[2].pos[:, 1])
    ring = (R > model.rd) & (R < 1.5 * model.rd)
    sheet = np.pi * model.G * model.surface_density(np.mean(R[ring]), model.m_disk_total) * model.z0
    measured = np.var(parts[2].vel[ring, 2])
    assert sheet < measured < 1.6 * sheet


def test_halo_velocities_follow_the_jeans_equation(galaxy):
    model, parts = galaxy
    r = np.linalg.norm(parts[1].pos, axis=1)
    v_r = np.sum(parts[1].pos * parts[1].vel, axis=1) / r
    for lo, hi in ((3, 6), (6, 12), (12, 20)):  # further out the 0.95 v_esc cap lowers sigma (by 12 % at 30)
        shell = (r > lo) & (r < hi)
        expected = prof.jeans_dispersion(np.array([np.sqrt(lo * hi)]),
                                         lambda x: prof.truncated_hernquist_density(x, model.m_halo, model.a_halo,
                                                                                    model.halo_rmax),
                                         model.spherical_mass, model.G, model.r_grid)[0]
        assert np.var(v_r[shell]) == pytest.approx(expected, rel=0.15)  # sampling 5 %, the cap up to 5 %
    assert np.abs(np.mean(parts[1].vel, axis=0)).max() < 1e-9


def test_hernquist_jeans_solution_is_the_analytic_one():
    r = np.geomspace(1e-2, 50, 30)
    grid = np.geomspace(1e-5, 1e5, 6000)
    got = prof.jeans_dispersion(r, lambda x: prof.hernquist_density(x, 1.0, 1.0),
                                lambda x: prof.hernquist_mass(x, 1.0, 1.0), 1.0, grid)
    expect = (12 * r * (r + 1) ** 3 * np.log((r + 1) / r) - r / (r + 1) * (25 + 52 * r + 42 * r * r + 12 * r ** 3)) / 12
    assert np.allclose(got, expect, rtol=1e-3)


def test_bessel_functions_against_scipy():
    special = pytest.importorskip("scipy.special")
    x = np.geomspace(1e-4, 300, 500)
    for ours, theirs in ((prof.bessel_i0e, special.i0e), (prof.bessel_i1e, special.i1e),
                         (prof.bessel_k0e, special.k0e), (prof.bessel_k1e, special.k1e)):
        assert np.allclose(ours(x), theirs(x), rtol=2e-6)


def test_disk_cli_is_deterministic_and_rejects_bad_input(tmp_path, capsys):
    args = ["--n-halo", "300", "--n-disk", "200", "--seed", "9"]
    diskgalaxy.main([str(tmp_path / "a.dat")] + args)
    diskgalaxy.main([str(tmp_path / "b.dat")] + args)
    assert_same_bytes(tmp_path / "a.dat", tmp_path / "b.dat")
    diskgalaxy.main([str(tmp_path / "c.dat")] + args[:-1] + ["10"])
    assert (tmp_path / "a.dat").read_bytes() != (tmp_path / "c.dat").read_bytes()
    snap = sf.read_snapshot(tmp_path / "a.dat")
    assert snap.npart == [0, 300, 200, 0, 0, 0] and snap.mass_table[1] > 0 and "MASS" not in snap.data
    with pytest.raises(SystemExit) as exc:
        diskgalaxy.main([str(tmp_path / "d.dat"), "--bulge-mass-fraction", "0.02"])
    assert exc.value.code == 1 and "the bulge has mass but --n-bulge is 0" in capsys.readouterr().err
    assert not (tmp_path / "d.dat").exists()


# --- the pair ---------------------------------------------------------------------------------
def _galaxy_state(components):
    mass = np.concatenate([c.mass for c in components])
    pos = np.concatenate([c.pos for c in components])
    vel = np.concatenate([c.vel for c in components])
    return mass.sum(), np.average(pos, axis=0, weights=mass), np.average(vel, axis=0, weights=mass)


@pytest.mark.parametrize("eccentricity,separation", [(1.0, 120.0), (0.7, 40.0)])
def test_pair_orbit_two_body(tmp_path, eccentricity, separation):
    g1 = diskgalaxy.DiskGalaxy(diskgalaxy.DiskGalaxyParameters(n_halo=2000, n_disk=1000, seed=1)).components()
    g2 = diskgalaxy.DiskGalaxy(diskgalaxy.DiskGalaxyParameters(v200=120.0, n_halo=1500, n_disk=800, seed=2)).components()
    common.write_ics(tmp_path / "g1.dat", g1)
    common.write_ics(tmp_path / "g2.dat", g2, fmt=2)
    out = tmp_path / "pair.dat"
    combine.main([str(tmp_path / "g1.dat"), str(tmp_path / "g2.dat"), str(out), "--pericentre", "8",
                  "--separation", str(separation), "--eccentricity", str(eccentricity),
                  "--theta1", "30", "--phi1", "60", "--theta2", "-110"])
    snap = sf.read_snapshot(out)
    assert snap.npart == [0, 3500, 1800, 0, 0, 0]
    assert "MASS" in snap.data and snap.mass_table[1] == 0  # unequal particle masses: MASS block
    assert np.array_equal(np.concatenate([snap.get("ID", 1), snap.get("ID", 2)]), np.arange(1, 5301))
    comps, _ = common.read_components(out)
    first = [common.Component(c.ptype, c.pos[:n], c.vel[:n], c.mass[:n]) for c, n in zip(comps, (2000, 1000))]
    second = [common.Component(c.ptype, c.pos[n:], c.vel[n:], c.mass[n:]) for c, n in zip(comps, (2000, 1000))]
    m1, x1, v1 = _galaxy_state(first)
    m2, x2, v2 = _galaxy_state(second)
    G = common.Units().G
    assert np.linalg.norm(m1 * x1 + m2 * x2) / (m1 + m2) < 1e-3 * separation  # float32 file
    rp, e, energy = combine.orbit_elements(x2 - x1, v2 - v1, m1 + m2, G)
    assert np.linalg.norm(x2 - x1) == pytest.approx(separation, rel=1e-5)
    assert rp == pytest.approx(8.0, rel=1e-4)
    assert e == pytest.approx(eccentricity, abs=1e-4)
    assert energy == pytest.approx(G * (m1 + m2) * (eccentricity ** 2 - 1) / (2 * 8.0 * (1 + eccentricity)),
                                   abs=1e-4 * G * (m1 + m2) / separation)
    assert np.dot(x2 - x1, v2 - v1) < 0  # approaching pericentre
    for part, (theta, phi) in ((first, (30, 60)), (second, (-110, 0))):  # disk spins
        disk = part[1]
        centre = np.average(disk.pos, axis=0, weights=disk.mass)
        vmean = np.average(disk.vel, axis=0, weights=disk.mass)
        spin = np.sum(np.cross(disk.pos - centre, disk.vel - vmean) * disk.mass[:, None], axis=0)
        t, p = np.radians(theta), np.radians(phi)
        expect = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
        assert np.dot(spin / np.linalg.norm(spin), expect) > 0.995


def test_pair_rejects_impossible_orbits(tmp_path):
    with pytest.raises(ValueError, match="beyond the apocentre"):
        combine.kepler_state(10.0, 1.0, 5.0, 100.0, 0.5)
    with pytest.raises(ValueError, match="smaller than the pericentre"):
        combine.kepler_state(10.0, 1.0, 5.0, 2.0, 1.0)
    rel_pos, rel_vel = combine.kepler_state(10.0, 1.0, 5.0, 15.0, 0.5)  # the apocentre itself
    assert np.linalg.norm(rel_pos) == pytest.approx(15.0)
    assert np.dot(rel_pos, rel_vel) == pytest.approx(0.0, abs=1e-9)
