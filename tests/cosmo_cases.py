"""Small cosmological and TreePM test cases made here (issue 10): IC generators, parameter files
with every GADGET-2 tag, option sets, and a runner that starts pygadget2 as a user would.

* :func:`lattice_box` – a perturbed lattice of `n_side³` particles in a periodic box, masses for
  Omega0 (so `check_omega` passes), small random velocities;
* :func:`blob` – particles in a sphere (vacuum boundaries), optionally with a dense high-res
  type inside;
* :func:`param_text` – a GADGET-2 parameter file (all 65 tags) with overrides;
* :func:`run_pygadget2` – `python -m pygadget2 --options Makefile.options run.param` in a
  directory (optionally under `mpiexec -n N`);
* :func:`ewald_table_copy` – the Ewald table computed once per test session (the run would
  otherwise compute it in each case directory, as GADGET-2 does).
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.special import erfc

from pygadget2 import snapformat as sf

REPO = Path(__file__).resolve().parents[1]
HUBBLE = 0.1  # internal units of the parameter files below (kpc, 1e10 Msun, km/s)
G = 43007.1

PARAMS = {
    "InitCondFile": "ics.dat", "OutputDir": "output/", "EnergyFile": "energy.txt", "InfoFile": "info.txt",
    "TimingsFile": "timings.txt", "CpuFile": "cpu.txt", "RestartFile": "restart", "SnapshotFileBase": "snapshot",
    "OutputListFilename": "outputs.txt", "TimeLimitCPU": 36000, "ResubmitOn": 0, "ResubmitCommand": "none",
    "ICFormat": 1, "SnapFormat": 1, "ComovingIntegrationOn": 1, "TypeOfTimestepCriterion": 0,
    "OutputListOn": 0, "PeriodicBoundariesOn": 1, "TimeBegin": 0.1, "TimeMax": 0.11, "Omega0": 0.3,
    "OmegaLambda": 0.7, "OmegaBaryon": 0.0, "HubbleParam": 0.7, "BoxSize": 10000.0, "TimeBetSnapshot": 1.05,
    "TimeOfFirstSnapshot": 0.1, "CpuTimeBetRestartFile": 36000.0, "TimeBetStatistics": 0.5,
    "NumFilesPerSnapshot": 1, "NumFilesWrittenInParallel": 1, "ErrTolIntAccuracy": 0.025,
    "MaxRMSDisplacementFac": 0.2, "CourantFac": 0.15, "MaxSizeTimestep": 0.03, "MinSizeTimestep": 0.0,
    "ErrTolTheta": 0.5, "TypeOfOpeningCriterion": 1, "ErrTolForceAcc": 0.005, "TreeDomainUpdateFrequency": 0.1,
    "DesNumNgb": 33, "MaxNumNgbDeviation": 2, "ArtBulkViscConst": 0.8, "InitGasTemp": 0, "MinGasTemp": 0,
    "PartAllocFactor": 2.0, "TreeAllocFactor": 1.5, "BufferSize": 30, "UnitLength_in_cm": 3.085678e21,
    "UnitMass_in_g": 1.989e43, "UnitVelocity_in_cm_per_s": 1e5, "GravityConstantInternal": 0,
    "MinGasHsmlFractional": 0.25, "SofteningGas": 0, "SofteningHalo": 25.0, "SofteningDisk": 25.0,
    "SofteningBulge": 0, "SofteningStars": 0, "SofteningBndry": 0, "SofteningGasMaxPhys": 0,
    "SofteningHaloMaxPhys": 25.0, "SofteningDiskMaxPhys": 25.0, "SofteningBulgeMaxPhys": 0,
    "SofteningStarsMaxPhys": 0, "SofteningBndryMaxPhys": 0,
}


def param_text(**overrides) -> str:
    values = dict(PARAMS)
    values.update(overrides)
    return "".join("%-30s %s\n" % (tag, value) for tag, value in values.items())


def options_text(*flags) -> str:
    """`OPT += -DNAME` lines (`"PMGRID=32"` gives a valued flag)."""
    return "".join("OPT += -D%s\n" % flag for flag in flags)


def mean_mass(boxsize, n, omega0=0.3):
    rho_crit = 3 * HUBBLE * HUBBLE / (8 * np.pi * G)
    return omega0 * rho_crit * boxsize ** 3 / n


def write_ics(path, pos_by_type, vel_by_type, mass_by_type, time=0.1, boxsize=0.0):
    """A format-1 IC file with the particles of each type (type -> arrays), the masses in the
    header's mass table (one mass per type), IDs 1..N in type order."""
    header = np.zeros((), sf.HEADER_DTYPE)
    npart = [len(pos_by_type.get(t, ())) for t in range(sf.NTYPES)]
    header["npart"] = header["npartTotal"] = npart
    header["num_files"] = 1
    header["time"] = time
    header["BoxSize"] = boxsize
    header["mass"] = [mass_by_type.get(t, 0.0) if npart[t] else 0.0 for t in range(sf.NTYPES)]
    data = {"POS": {}, "VEL": {}, "ID": {}}
    start = 1
    for t in range(sf.NTYPES):
        if npart[t]:
            data["POS"][t] = np.asarray(pos_by_type[t], "<f4")
            data["VEL"][t] = np.asarray(vel_by_type[t], "<f4")
            data["ID"][t] = np.arange(start, start + npart[t], dtype="<u4")
            start += npart[t]
    if npart[0]:
        data["U"] = {0: np.zeros(npart[0], "<f4")}  # gas: InitGasTemp sets the energies
    raw = header.tobytes()
    snap = sf.Snapshot(header=header, header_raw=raw, data=data, file_npart=[list(npart)], file_headers=[raw])
    sf.write_snapshot(snap, str(path), fmt=1)


def lattice_box(n_side, boxsize, amplitude=0.15, velocity=20.0, seed=3):
    """Positions in [0, L) of a lattice displaced by Gaussian offsets (`amplitude` × spacing,
    wrapped), Gaussian velocities (km/s); returns (pos, vel, mass)."""
    rng = np.random.default_rng(seed)
    spacing = boxsize / n_side
    grid = (np.indices((n_side,) * 3).reshape(3, -1).T + 0.5) * spacing
    pos = np.mod(grid + rng.normal(scale=amplitude * spacing, size=grid.shape), boxsize)
    vel = rng.normal(scale=velocity, size=grid.shape)
    return pos, vel, mean_mass(boxsize, n_side ** 3)


def blob(n, radius, centre, seed=5, velocity=10.0):
    """`n` particles uniform in a sphere (positions, velocities)."""
    rng = np.random.default_rng(seed)
    r = radius * rng.random(n) ** (1.0 / 3)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    return np.asarray(centre) + v * r[:, None], rng.normal(scale=velocity, size=(n, 3))


def ewald_table_copy(cache_root: Path, workdir: Path, double=False) -> None:
    """Put the Ewald table into `workdir`, computing it once into `cache_root`."""
    from pygadget2 import ewald
    from pygadget2.comm import SerialComm

    name = "ewald_spc_table_64_dbl.dat" if double else "ewald_spc_table_64.dat"
    cached = cache_root / name
    if not cached.exists():
        cache_root.mkdir(parents=True, exist_ok=True)
        raw = ewald.compute_tables(SerialComm(), np.float64 if double else np.float32, lambda text: None)
        ewald.write_table_file(str(cached), raw)
    shutil.copy(cached, workdir / name)


def run_pygadget2(workdir: Path, options: str, params: str, nproc=1, timeout=1800, extra_env=None,
                  restart_flag=None):
    """Write Makefile.options and run.param into `workdir` (with an `output/` directory) and run
    pygadget2 there (with `restart_flag` as its second argument if given); returns the
    CompletedProcess (text)."""
    workdir = Path(workdir)
    (workdir / "output").mkdir(parents=True, exist_ok=True)
    (workdir / "Makefile.options").write_text(options)
    (workdir / "run.param").write_text(params)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))
    env.setdefault("NUMBA_NUM_THREADS", "1")
    if extra_env:
        env.update(extra_env)
    command = [sys.executable, "-m", "pygadget2", "--options", "Makefile.options", "run.param"]
    if restart_flag is not None:
        command.append(str(restart_flag))
    if nproc > 1:
        mpiexec = Path(sys.executable).parent / "mpiexec"
        command = [str(mpiexec), "-n", str(nproc)] + command
    return subprocess.run(command, cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout)


def read_forcetest(path):
    """forcetest.txt as an array (one row per line: type, time, dt, pos, direct, tree[, tree+pm])."""
    rows = [list(map(float, line.split())) for line in Path(path).read_text().splitlines() if line.strip()]
    return np.array(rows)


def gas_as_collisionless(source, target, new_type=2):
    """Copy the IC file `source` to `target` with its gas particles made collisionless
    particles of type `new_type` (same positions, velocities, IDs and masses; the U block left
    out): the dark-matter-only twin of a gas run."""
    snap = sf.read_snapshot(str(source))
    header = snap.header.copy()
    for name in ("npart", "npartTotal", "mass"):
        values = header[name].copy()
        values[new_type], values[0] = values[0], 0
        header[name] = values
    data = {}
    for name in ("POS", "VEL", "ID", "MASS"):
        blocks = dict(snap.data.get(name, {}))
        if 0 in blocks:
            blocks[new_type] = blocks.pop(0)
        if blocks:
            data[name] = blocks
    raw = header.tobytes()
    npart = [int(x) for x in header["npart"]]
    out = sf.Snapshot(header=header, header_raw=raw, data=data, file_npart=[npart], file_headers=[raw])
    sf.write_snapshot(out, str(target), fmt=1)


# --------------------------------------------------------------------------------------------
# an Ewald summation of the periodic force, written here from the textbook formulas
# --------------------------------------------------------------------------------------------

def ewald_periodic(d, alpha=2.0, nmax=3, hmax=4):
    """Acceleration of a target towards a unit mass at separation(s) d (unit box), all images,
    with the uniform background of the periodic Poisson equation; d: (..., 3)."""
    d = np.asarray(d, np.float64)[..., None, :]
    n = np.stack(np.meshgrid(*[np.arange(-nmax, nmax + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    dn = d - n
    r = np.linalg.norm(dn, axis=-1)
    real = (dn / r[..., None] ** 3 * (erfc(alpha * r) + 2 * alpha * r / np.sqrt(np.pi)
                                      * np.exp(-alpha * alpha * r * r))[..., None]).sum(axis=-2)
    h = np.stack(np.meshgrid(*[np.arange(-hmax, hmax + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    h = h[np.any(h != 0, axis=1)]
    h2 = (h * h).sum(axis=1)
    phase = 2 * np.pi * (d * h).sum(axis=-1)
    kspace = ((2.0 / h2 * np.exp(-np.pi ** 2 * h2 / alpha ** 2)) * np.sin(phase))[..., None] * h
    return real + kspace.sum(axis=-2)


def ewald_correction(d):
    """The periodic acceleration minus that of the nearest image (unit mass, unit box)."""
    d = np.asarray(d, np.float64)
    return ewald_periodic(d) - d / np.linalg.norm(d, axis=-1, keepdims=True) ** 3


def spline_factor(u):
    """The softened force of GADGET-2's spline kernel as a fraction of the Newtonian one (u = r/h)."""
    u = np.asarray(u, np.float64)
    inner = u ** 3 * (10.666666666667 + u * u * (32.0 * u - 38.4))
    outer = u ** 3 * (21.333333333333 - 48.0 * u + 38.4 * u * u - 10.666666666667 * u ** 3
                      - 0.066666666667 / u ** 3)
    return np.where(u < 0.5, inner, np.where(u < 1, outer, 1.0))


def periodic_accelerations(targets, pos, mass, box, h, grav):
    """Accelerations of the particles `targets` (indices) due to all particles in the periodic
    box (softening length h, spline kernel for the nearest image)."""
    out = np.zeros((len(targets), 3))
    for k, i in enumerate(targets):
        d = pos - pos[i]
        d -= box * np.round(d / box)
        r = np.linalg.norm(d, axis=1)
        keep = np.arange(len(pos)) != i
        d, r, m = d[keep], r[keep], mass[keep]
        near = d / r[:, None] ** 3 * spline_factor(r / h)[:, None]
        far = ewald_correction(d / box) / box ** 2
        out[k] = grav * (m[:, None] * (near + far)).sum(axis=0)
    return out
