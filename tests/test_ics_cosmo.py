"""pygadget2-ic-cosmo and pygadget2-powerspec (pygadget2/tools/ics/cosmobox.py, spectrum.py,
powerspec.py): the Zel'dovich box's measured P(k) follows the input within cosmic variance,
GADGET-2's own lcdm_gas ICs give a smooth spectrum through the same tool, the header and
masses follow GADGET-2's conventions."""

import os

import numpy as np
import pytest

from pygadget2 import snapformat as sf
from pygadget2.tools.ics import cosmobox, powerspec, spectrum

LCDM = os.path.join("reference", "ICs", "lcdm_gas_littleendian.dat")


def _ratio_checks(ps, model, k_limit):
    use = ps.k <= k_limit
    ratio = ps.power[use] / model(ps.k[use])
    sigma = np.sqrt(2.0 / ps.modes[use])
    return ratio, sigma


def test_zeldovich_box_power_matches_input(tmp_path):
    box = cosmobox.ZeldovichBox(n=32, seed=3)
    out = tmp_path / "box.dat"
    assert cosmobox.main([str(out), "--n", "32", "--seed", "3"]) == 0
    ps, snap = powerspec.snapshot_power(out, ngrid=64)
    ratio, sigma = _ratio_checks(ps, box.input_power, 0.5 * np.pi * 32 / box.box)  # half the particle Nyquist
    assert len(ratio) >= 7
    assert np.all(np.abs(ratio - 1) < 3.5 * sigma + 0.05)
    assert np.mean(((ratio - 1) / sigma) ** 2) < 2.5
    assert snap.header["BoxSize"] == 50000 and snap.time == pytest.approx(1 / 11)


def test_box_header_masses_velocities_and_gas(tmp_path):
    out = tmp_path / "gas.dat"
    cosmobox.main([str(out), "--n", "16", "--gas", "--format", "2"])
    snap = sf.read_snapshot(out)
    h = snap.header
    assert snap.npart == [4096, 4096, 0, 0, 0, 0] and "MASS" not in snap.data
    assert (h["Omega0"], h["OmegaLambda"], h["HubbleParam"], h["redshift"]) == (0.3, 0.7, 0.7, 10.0)
    rho_crit = 3 * 0.1 ** 2 / (8 * np.pi * 43007.1)
    total = (snap.mass_table[0] + snap.mass_table[1]) * 4096
    assert total == pytest.approx(0.3 * rho_crit * 50000.0 ** 3, rel=1e-3)
    assert snap.mass_table[0] / (snap.mass_table[0] + snap.mass_table[1]) == pytest.approx(0.04 / 0.3)
    box = cosmobox.ZeldovichBox(n=16, gas=True)
    a = box.scale_factor
    assert box.velocity_factor() == pytest.approx(np.sqrt(a) * 0.1 * box.cosmology.efunc(a)
                                                 * box.cosmology.growth_rate(a))
    gas, dm = snap.get("POS", 0).astype(float), snap.get("POS", 1).astype(float)
    sep = (gas - dm + 25000.0) % 50000.0 - 25000.0
    assert np.allclose(sep, 0.5 * 50000 / 16, atol=0.05)  # half a cell apart on each axis
    assert np.array_equal(snap.get("VEL", 0), snap.get("VEL", 1))
    assert np.all((gas >= 0) & (gas < 50000))


def test_lcdm_gas_ics_give_a_smooth_spectrum(shared_dir):
    """GADGET-2's lcdm_gas ICs (32^3 + 32^3, z = 10, Omega0 0.3, h 0.7, box 50 Mpc/h; the header
    has BoxSize 0) through the same tool: smooth, and close to the linear EH spectrum."""
    ps, snap = powerspec.snapshot_power(os.path.join(shared_dir, LCDM), box=50000.0, ngrid=64)
    model = cosmobox.ZeldovichBox(n=32).input_power
    ratio, sigma = _ratio_checks(ps, model, 0.9 * np.pi * 32 / 50000.0)
    assert np.all(ps.power > 0) and len(ratio) >= 13
    assert np.all(np.abs(ratio - 1) < 3.5 * sigma + 0.15)
    log_p = np.log(ps.power[:len(ratio)])
    assert np.all(np.diff(log_p)[2:] < 0)  # falls monotonically beyond the first few shells
    with pytest.raises(ValueError, match="BoxSize 0"):
        powerspec.snapshot_power(os.path.join(shared_dir, LCDM))


def test_eisenstein_hu_against_camb_table():
    """EH98 with wiggles within 4 % of CAMB (pynbody's WMAP7 table), normalised to the same sigma8."""
    pynbody = pytest.importorskip("pynbody")
    table = np.loadtxt(os.path.join(os.path.dirname(pynbody.__file__), "analysis", "CAMB_WMAP7"))
    h = 0.704
    camb = spectrum.LinearSpectrum("table", table=(table[:, 0], table[:, 1]), sigma8=0.81)
    eh = spectrum.LinearSpectrum("eh", (0.0226 + 0.112) / h ** 2, 0.0226 / h ** 2, h, 0.81, 0.96)
    nowiggle = spectrum.LinearSpectrum("eh-nowiggle", (0.0226 + 0.112) / h ** 2, 0.0226 / h ** 2, h, 0.81, 0.96)
    k = np.geomspace(1e-3, 10, 60)
    assert np.all(np.abs(eh(k) / camb(k) - 1) < 0.04)
    bao = (k > 0.04) & (k < 0.3)
    assert np.max(np.abs(nowiggle(k[bao]) / camb(k[bao]) - 1)) > 0.04  # the wiggles it leaves out
    assert eh.sigma8 == pytest.approx(0.81)


def test_growth_and_tabulated_spectrum(tmp_path):
    cosmo = spectrum.Cosmology(0.3, 0.7, 0.7)
    assert cosmo.growth(1.0) == pytest.approx(1.0)
    assert cosmo.growth_rate(1.0) == pytest.approx(0.3 ** 0.55, rel=0.01)
    assert spectrum.Cosmology(1.0, 0.0, 0.7).growth(0.1) == pytest.approx(0.1, rel=1e-4)  # EdS: D = a
    k = np.geomspace(1e-3, 10, 50)
    eh = spectrum.LinearSpectrum("eh")
    (tmp_path / "pk.txt").write_text("".join("%g %g\n" % (a, b) for a, b in zip(k, eh(k))))
    delta2 = k ** 3 * eh(k) / (2 * np.pi ** 2)
    (tmp_path / "ngenic.txt").write_text("".join("%.10g %.10g\n" % (a, b) for a, b in zip(np.log10(k), np.log10(delta2))))
    for name, layout in (("pk.txt", "k-p"), ("ngenic.txt", "ngenic")):
        tab = spectrum.LinearSpectrum("table", table=spectrum.read_table(tmp_path / name, layout), sigma8=0.9)
        assert np.allclose(tab(k[5:-5]), eh(k[5:-5]), rtol=5e-3)  # sigma8 from the table's range
    (tmp_path / "bad.txt").write_text("1 2\n0.5 3\n")
    with pytest.raises(ValueError, match="k must increase"):
        spectrum.read_table(tmp_path / "bad.txt")


def test_glass_ics_and_powerspec_cli(tmp_path, capsys):
    """A glass file (here a randomly jittered 16^3 lattice with BoxSize 1000) tiled twice."""
    from pygadget2.tools.ics import common
    rng = np.random.default_rng(0)
    lattice = cosmobox.grid_points(16, 1000.0) + rng.uniform(-5, 5, (4096, 3))
    common.write_ics(tmp_path / "glass.dat", [common.equal_mass_component(1, lattice % 1000, np.zeros((4096, 3)), 1.0)],
                     header=common.HeaderInfo(box_size=1000.0))
    out = tmp_path / "fromglass.dat"
    cosmobox.main([str(out), "--glass", str(tmp_path / "glass.dat"), "--glass-tiles", "2", "--n", "32"])
    snap = sf.read_snapshot(out)
    assert snap.npart[1] == 32768
    spec = tmp_path / "pk.txt"
    assert powerspec.main([str(out), "--ngrid", "32", "--output", str(spec), "--mpc"]) == 0
    k, p, d2, modes = powerspec.read_spectrum_file(spec)
    assert np.allclose(d2, k ** 3 * p / (2 * np.pi ** 2), rtol=1e-4) and modes[0] == 6 + 12  # |k| = k_F and sqrt(2) k_F
    assert "Poisson shot noise" in spec.read_text() and "(not subtracted)" in spec.read_text()
    with pytest.raises(SystemExit):
        powerspec.main([str(tmp_path / "missing.dat")])
    assert "missing.dat" in capsys.readouterr().err
