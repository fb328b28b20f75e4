"""The generators' collisionless ICs run in pygadget2 (subprocess `python -m pygadget2 --options
Makefile.options run.param`, as tests/reference_runs.py starts the reference cases), and the
isolated disk galaxy stays in equilibrium over one rotation period (slow)."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import cosmo_cases as cc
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


LCDM_EXAMPLE_PATHS = {"InitCondFile", "OutputDir", "OutputListFilename", "OutputListOn", "TimeOfFirstSnapshot",
                      "TimeBetSnapshot", "ResubmitCommand", "BufferSize", "TimeLimitCPU", "CpuTimeBetRestartFile"}


def _tag_values(path):
    values = {}
    for line in open(path):
        words = line.split("%")[0].split(";")[0].split()
        if len(words) >= 2:
            values[words[0]] = words[1]
    return values


def test_lcdm_gas_example_has_the_reference_cases_physics(shared_dir):
    """ICs/lcdm_gas.param sets the physics of GADGET-2's lcdm_gas example (numbers compared as
    numbers; only paths, output times and buffers may differ) and its options file the same OPT lines."""
    case = os.path.join(shared_dir, "reference", "runs", "lcdm_gas_np1")
    ours = _tag_values(os.path.join(REPO_ROOT, "ICs", "lcdm_gas.param"))
    theirs = _tag_values(os.path.join(case, "lcdm_gas_np1.param"))
    assert set(ours) == set(theirs)
    differing = {tag for tag in ours if ours[tag] != theirs[tag] and not _same_number(ours[tag], theirs[tag])}
    assert differing <= LCDM_EXAMPLE_PATHS, sorted(differing - LCDM_EXAMPLE_PATHS)

    def opt_lines(path):
        return sorted(line.split("+=")[1].split()[0] for line in open(path) if line.strip().startswith("OPT"))
    assert opt_lines(os.path.join(REPO_ROOT, "ICs", "lcdm_gas.options")) == opt_lines(
        os.path.join(case, "Makefile.options"))


def _same_number(a, b):
    try:
        return float(a) == float(b)
    except ValueError:
        return False


def test_lcdm_gas_example_runs_on_a_small_box(tmp_path):
    """The shipped ICs/lcdm_gas.param with ICs/lcdm_gas.options' lines, unchanged but for its ICs (an
    8^3 + 8^3 box from pygadget2-ic-cosmo, as ICs/README.md makes the 32^3 one) and TimeMax: TreePM
    and SPH run, and the final snapshot holds both species at a = 0.1 with gas above MinGasTemp."""
    from pygadget2.parameters import with_values

    ics = tmp_path / "lcdm_gas.dat"
    subprocess.run([sys.executable, "-m", "pygadget2.tools.ics.cosmobox", str(ics), "--n", "8", "--box", "50000",
                    "--redshift", "10", "--gas", "--sigma8", "0.9"], check=True, capture_output=True)
    params = open(os.path.join(REPO_ROOT, "ICs", "lcdm_gas.param")).read()
    options = open(os.path.join(REPO_ROOT, "ICs", "lcdm_gas.options")).read()
    result = cc.run_pygadget2(tmp_path, options, with_values(params, {
        "InitCondFile": str(ics), "OutputDir": "output/", "TimeMax": "0.1"}), timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    pm_seconds = [float(line.split()[16]) for line in (tmp_path / "output" / "cpu.txt").read_text().splitlines()
                  if not line.startswith("Step")]
    assert pm_seconds[-1] > 0  # cpu.txt's PM column: the long-range force ran
    final = sf.read_snapshot(tmp_path / "output" / "snapshot_001")
    assert final.npart == [512, 512, 0, 0, 0, 0] and final.header["time"] == pytest.approx(0.1)
    assert final.header["redshift"] == pytest.approx(9.0)
    assert np.all(final.data["U"][0] > 0) and np.all(final.data["RHO"][0] > 0)
