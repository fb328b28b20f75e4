"""pygadget2-ic-gassphere (pygadget2/tools/ics/gassphere.py): Evrard's sphere as GADGET-2's
gassphere example, and the IC writer's header conventions (tools/ics/common.py)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from pygadget2 import snapformat as sf
from pygadget2.tools.ics import common, gassphere

REFERENCE = os.path.join("reference", "ICs", "gassphere_littleendian.dat")


def potential_energy(pos, mass, chunk=512):
    total = 0.0
    for start in range(0, len(pos), chunk):
        d = np.linalg.norm(pos[start:start + chunk, None, :] - pos[None, :, :], axis=2)
        with np.errstate(divide="ignore"):
            inv = np.where(d > 0, 1.0 / d, 0.0)
        total -= 0.5 * np.sum(mass[start:start + chunk, None] * mass[None, :] * inv)
    return total


def test_grid_sphere_is_gadget2s_file(tmp_path, shared_dir):
    """With G = 1 and --mass-block every block equals GADGET-2's file byte for byte; the header
    differs only where GADGET-2's old file leaves npartTotal and num_files at 0."""
    out = tmp_path / "gs.dat"
    assert gassphere.main([str(out), "--mass-block", "--gravity-constant-internal", "1"]) == 0
    ours, ref = sf.scan_file(out), sf.scan_file(os.path.join(shared_dir, REFERENCE))
    assert [b.name for b in ours.blocks] == [b.name for b in ref.blocks] == ["POS", "VEL", "ID", "MASS", "U"]
    mine, theirs = out.read_bytes(), open(os.path.join(shared_dir, REFERENCE), "rb").read()
    assert len(mine) == len(theirs) and mine[264:] == theirs[264:]
    h = ours.header
    assert list(h["npartTotal"]) == [1472, 0, 0, 0, 0, 0] and h["num_files"] == 1
    assert list(ref.header["npartTotal"]) == [0] * 6


def test_profile_energies_and_virial_ratio():
    """M(<r) = M (r/R)^2; W = -2/3 G M^2/R, thermal 0.05 G M^2/R, no kinetic energy."""
    units = common.Units()
    gas = gassphere.evrard_sphere(n=3000, mass=2.0, radius=3.0, sampling="random", seed=5)
    r = np.linalg.norm(gas.pos, axis=1)
    for x in (0.2, 0.4, 0.6, 0.8, 1.0):
        assert np.mean(r < x * 3.0) == pytest.approx(x * x, abs=0.02)
    w_expect, u_expect = gassphere.analytic_energies(2.0, 3.0, units.G)
    w = potential_energy(gas.pos, gas.mass) * units.G
    thermal = np.sum(gas.mass * gas.u)
    assert w == pytest.approx(w_expect, rel=0.03)
    assert thermal == pytest.approx(u_expect, rel=1e-12)
    assert thermal / abs(w) == pytest.approx(0.075, rel=0.03)
    assert not np.any(gas.vel)
    grid = gassphere.evrard_sphere(n=1472)
    rg = np.linalg.norm(grid.pos, axis=1)
    assert rg.max() < 1.0 and np.mean(rg < 0.5) == pytest.approx(0.25, abs=0.02)


def test_random_sampling_is_seeded(tmp_path):
    a, b, c = (gassphere.evrard_sphere(500, sampling="random", seed=s).pos for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("fmt", [1, 2, 3])
def test_formats_and_mass_table(tmp_path, fmt):
    base = tmp_path / "gs.dat"
    gassphere.main([str(base), "--format", str(fmt), "--n", "500", "--byteorder", "big"])
    snap = sf.read_snapshot(str(base) + (".hdf5" if fmt == 3 else ""))
    n = len(gassphere.grid_unit_sphere(500))  # the lattice count closest to 500
    assert abs(n - 500) < 60 and snap.format == fmt and snap.npart == [n, 0, 0, 0, 0, 0]
    assert snap.mass_table[0] == pytest.approx(1.0 / n) and "MASS" not in snap.data
    assert fmt == 3 or snap.byteorder == ">"
    u = snap.get("U", 0)
    assert np.allclose(u, 0.05 * common.Units().G, rtol=1e-6)


def test_existing_file_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "gs.dat"
    out.write_bytes(b"keep me")
    with pytest.raises(SystemExit) as exc:
        gassphere.main([str(out)])
    assert exc.value.code == 1
    assert "exists; not overwritten (use --force)" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert gassphere.main([str(out), "--force"]) == 0 and sf.read_snapshot(out).npart[0] == 1472


def test_temperature_conventions():
    units = common.Units()
    for t in (100.0, 5000.0, 2e4, 1e6):
        assert common.temperature_from_u(common.u_from_temperature(t, units), units) == pytest.approx(t)
    mu_neutral = 4 / (1 + 3 * 0.76)
    assert common.u_from_temperature(1e4, units) == pytest.approx(1.3806e-16 / 1.6726e-24 * 1e4 / (2 / 3) / mu_neutral / 1e10)


@pytest.mark.parametrize("module", ["gassphere", "diskgalaxy", "combine", "cosmobox", "powerspec"])
def test_console_scripts_have_help(module):
    result = subprocess.run([sys.executable, "-m", "pygadget2.tools.ics." + module, "--help"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "usage: pygadget2-" in result.stdout and "--" in result.stdout
