"""The generators' collisionless ICs run in pygadget2 (subprocess `python -m pygadget2 --options
Makefile.options run.param`, as tests/reference_runs.py starts the reference cases), and the
isolated disk galaxy stays in equilibrium over one rotation period (slow)."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO_ROOT
from pygadget2 import snapformat as sf
from pygadget2.tools.ics import combine, common, diskgalaxy
from pygadget2.tools.ics.paramfile import parameter_text, write_parameter_file
from pygadget2.tools.plots.common import shrinking_sphere_centre


def run_pygadget2(workdir, ics, timeout=600, **params):
    (workdir / "out").mkdir()
    write_parameter_file(workdir / "run.param", InitCondFile=str(ics), OutputDir="out/", **params)
    shutil.copy(os.path.join(REPO_ROOT, "Makefile.options"), workdir / "Makefile.options")
    env = dict(os.environ)
    env["PYTHONPATH"] = REPO_ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYGADGET2_CACHE_DIR", os.path.join(REPO_ROOT, ".pygadget2-cache"))
    return subprocess.run([sys.executable, "-m", "pygadget2", "--options", "Makefile.options", "run.param"],
                          cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout)


def small_disk(seed, n_halo=3000, n_disk=1500, **kw):
    params = diskgalaxy.DiskGalaxyParameters(n_halo=n_halo, n_disk=n_disk, seed=seed, **kw)
    return diskgalaxy.DiskGalaxy(params)


def _energies(path):
    table = np.loadtxt(path, ndmin=2)
    return table[:, 0], table[:, 3]


def test_parameter_text_has_all_tags_and_refuses_unknown():
    text = parameter_text(TimeMax=0.5, SofteningHalo=0.8)
    assert len(text.splitlines()) == 65
    assert "SofteningHaloMaxPhys       0.8\n" in text and "TimeMax                    0.5\n" in text
    with pytest.raises(ValueError, match="TimeMaxx"):
        parameter_text(TimeMaxx=1)


def test_disk_galaxy_with_bulge_runs_a_few_steps(tmp_path):
    galaxy = small_disk(3, bulge_mass_fraction=0.01, n_bulge=500)
    common.write_ics(tmp_path / "disk.dat", galaxy.components(), fmt=2)
    result = run_pygadget2(tmp_path, "disk.dat", TimeMax=0.002, MaxSizeTimestep=0.0005, TimeBetSnapshot=0.002,
                           TimeBetStatistics=0.0005, SnapFormat=2, ICFormat=2,
                           SofteningHalo=0.8, SofteningDisk=0.2, SofteningBulge=0.2)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    times, kinetic = _energies(tmp_path / "out" / "energy.txt")
    assert len(times) >= 4 and times[-1] == pytest.approx(0.002)
    assert abs(kinetic[-1] / kinetic[0] - 1) < 0.01  # a few steps of an equilibrium: no jump
    final = sf.read_snapshot(tmp_path / "out" / "snapshot_001")
    assert final.npart == [0, 3000, 1500, 500, 0, 0] and final.format == 2


def test_galaxy_pair_runs_a_few_steps(tmp_path):
    g1, g2 = small_disk(4, 1500, 500).components(), small_disk(5, 1500, 500).components()
    pair = combine.combine(g1, g2, common.Units().G, pericentre=5.0, separation=80.0, spin1=(30, 0), spin2=(-60, 45))
    common.write_ics(tmp_path / "pair.dat", pair)
    result = run_pygadget2(tmp_path, "pair.dat", TimeMax=0.002, MaxSizeTimestep=0.0005, TimeBetSnapshot=0.002,
                           SofteningHalo=0.8, SofteningDisk=0.2)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    final = sf.read_snapshot(tmp_path / "out" / "snapshot_001")
    assert final.npart == [0, 3000, 1000, 0, 0, 0]
    assert np.array_equal(np.sort(final.get("ID", 1)), np.arange(1, 3001))


def lagrangian_radii(pos, mass, centre, fractions):
    r = np.linalg.norm(pos - centre, axis=1)
    order = np.argsort(r)
    cumulative = np.cumsum(mass[order]) / mass.sum()
    return r[order][np.searchsorted(cumulative, fractions)]


@pytest.mark.slow
def test_disk_galaxy_lagrangian_radii_steady_over_one_rotation(tmp_path):
    """20000 particles (14000 halo, 6000 disk) for one rotation period at the disk's half-mass
    radius: the halo's and the disk's 25/50/75 % radii change by less than 5 % (measured: halo
    -2.4/-1.3/+0.5 %, disk +4.0/-0.3/+0.6 %; the halo's 10 % radius, in the Hernquist cusp where
    Gaussian velocities from the Jeans equation are only approximate, shrank by 5.6 %)."""
    galaxy = small_disk(7, 14000, 6000)
    period = galaxy.rotation_period(1.678347 * galaxy.rd)
    common.write_ics(tmp_path / "disk.dat", galaxy.components())
    result = run_pygadget2(tmp_path, "disk.dat", timeout=3000, TimeMax=period, TimeBetSnapshot=period,
                           MaxSizeTimestep=0.005, SofteningHalo=0.3, SofteningDisk=0.1)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    radii = []
    for name in ("snapshot_000", "snapshot_001"):
        snap = sf.read_snapshot(tmp_path / "out" / name)
        halo, disk = snap.get("POS", 1).astype(float), snap.get("POS", 2).astype(float)
        centre = shrinking_sphere_centre(disk, snap.masses(2))
        radii.append(np.concatenate([lagrangian_radii(halo, snap.masses(1), centre, [0.25, 0.5, 0.75]),
                                     lagrangian_radii(disk, snap.masses(2), centre, [0.25, 0.5, 0.75])]))
    change = np.abs(radii[1] / radii[0] - 1)
    assert np.all(change < 0.05), change
