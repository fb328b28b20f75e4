"""`make`'s compile step: compile the numba kernels an options file will use, so that the first
`mpirun ./Gadget2 run.param` starts warm (GADGET-2 compiles in `make` as well; no GADGET-2 file
or spec section corresponds to this module, which only runs pygadget2 itself).

    python -m pygadget2.warmup OPTIONSFILE          (called by the top-level Makefile)

The robust way to compile exactly what a run needs is a real run: for every case of
:data:`CASES` that the option set allows, a tiny run (a few hundred particles made on the fly,
a few steps, in a temporary directory whose outputs are discarded) of ``python -m pygadget2
--options OPTIONSFILE``, with the same interpreter and cache as the launcher.  numba writes what
it compiles to the shared kernel cache (:func:`pygadget2.options.kernel_cache_dir`).  The cases
cover both opening criteria, Newtonian and comoving integration, and one and two MPI ranks
(what several ranks add: tree walks for imported targets, the particle exchange; kernels do not
depend on the number of ranks beyond that); each tree walk compiles its potential walk with it
(forcetree.compile_potential_twin), so an option set adding OUTPUTPOTENTIAL or
COMPUTE_POTENTIAL_ENERGY needs no new walk; FORCETEST
and the snapshot blocks follow from the options themselves (each case writes snapshots and
energy statistics; with PMGRID and PERIODIC the meshes, the short-range walk and the Ewald
table follow from the options too).  A run the solver refuses (a start-up check of GADGET-2,
physics not written yet) is reported and skipped: what runs is compiled.  Gas (SPH density
and hydro force, Newtonian and comoving, one and two ranks) has its cases.  New physics adds its
case to :data:`CASES` (its particles and parameters) and nothing else.  A finished warm-up is
recorded in the kernel cache (``warmed/<config hash>``, with the :func:`fingerprint` of the
sources), so a repeated ``make`` of an unchanged installation compiles nothing and says so.
"""

import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Optional

import numpy as np

from . import kernelcache

G_INTERNAL = 43007.1  # G in kpc, km/s, 1e10 Msun: the units of every case
NOT_IMPLEMENTED = "pygadget2: not implemented yet:"


@dataclass(frozen=True)
class Particles:
    """Initial conditions of a case: positions, velocities (km/s), masses, types (0: gas, with
    the internal energies `u`, (km/s)^2, in the order of the gas particles)."""

    pos: np.ndarray
    vel: np.ndarray
    mass: np.ndarray
    type: np.ndarray
    u: Optional[np.ndarray] = None


def plummer_cluster(per_type=80, total_mass=1.0, scale=1.0, seed=1):
    """A Plummer sphere of `per_type` particles of each collisionless type (1-5), velocities
    of roughly virial size: a clustered set with a range of time steps."""
    rng = np.random.default_rng(seed)
    n = 5 * per_type
    u = rng.uniform(0.01, 0.95, n)
    radius = scale / np.sqrt(u ** (-2.0 / 3.0) - 1.0)
    sigma = 0.5 * np.sqrt(G_INTERNAL * total_mass / (6.0 * scale))
    return Particles(pos=_on_spheres(radius, rng), vel=rng.normal(0.0, sigma, (n, 3)),
                     mass=np.full(n, total_mass / n), type=np.repeat(np.arange(1, 6), per_type))


def comoving_cube(per_type=80, side=2000.0, seed=2):
    """Particles at rest in a cube of comoving side `side` kpc with the mean density of an
    Omega0 = 1, h = 1 universe: a few steps of gentle growth."""
    rng = np.random.default_rng(seed)
    n = 5 * per_type
    hubble = 0.1  # km/s/kpc
    total_mass = 3.0 * hubble ** 2 / (8.0 * np.pi * G_INTERNAL) * side ** 3
    return Particles(pos=rng.uniform(-side / 2, side / 2, (n, 3)), vel=np.zeros((n, 3)),
                     mass=np.full(n, total_mass / n), type=np.repeat(np.arange(1, 6), per_type))


def with_gas(particles: Particles, u: float) -> Particles:
    """`particles` with their type-1 particles made gas of internal energy `u`, listed first
    (GADGET-2's order)."""
    ptype = np.where(particles.type == 1, 0, particles.type)
    order = np.argsort(ptype, kind="stable")
    n_gas = int(np.count_nonzero(ptype == 0))
    return Particles(pos=particles.pos[order], vel=particles.vel[order], mass=particles.mass[order],
                     type=ptype[order], u=np.full(n_gas, u))


def gas_cluster():
    """plummer_cluster with gas: SPH density and hydro forces, gas time steps."""
    return with_gas(plummer_cluster(), u=0.05 * G_INTERNAL)


def comoving_gas_cube():
    """comoving_cube with gas: SPH in comoving coordinates."""
    return with_gas(comoving_cube(), u=100.0)


def _on_spheres(radius, rng):
    cos_theta = rng.uniform(-1.0, 1.0, radius.size)
    phi = rng.uniform(0.0, 2.0 * np.pi, radius.size)
    sin_theta = np.sqrt(1.0 - cos_theta ** 2)
    return radius[:, None] * np.stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi),
                                       cos_theta], axis=1)


@dataclass(frozen=True)
class Case:
    """One warm-up run: its particles, the parameters that differ from :data:`BASE_PARAMS`,
    the softening of each type (scaled per type when UNEQUALSOFTENINGS), and whether the
    option set allows it."""

    name: str
    particles: Callable[[], Particles]
    params: Dict[str, str]
    softening: float
    box_size: float  # used when PERIODIC
    ranks: int = 1  # MPI ranks (2 compiles what several ranks add: imported targets, exchange)
    applies: Callable[[object], bool] = field(default=lambda cfg: True)


NEWTONIAN = {"ComovingIntegrationOn": "0", "TimeBegin": "0", "TimeMax": "0.004",
             "MaxSizeTimestep": "0.002", "TimeOfFirstSnapshot": "0", "TimeBetSnapshot": "0.002",
             "TimeBetStatistics": "0.001", "Omega0": "0", "OmegaLambda": "0"}
COMOVING = {"ComovingIntegrationOn": "1", "TimeBegin": "0.5", "TimeMax": "0.505",
            "MaxSizeTimestep": "0.0025", "TimeOfFirstSnapshot": "0.5", "TimeBetSnapshot": "1.005",
            "TimeBetStatistics": "1.002", "Omega0": "1", "OmegaLambda": "0"}

NEWTONIAN_GAS = dict(NEWTONIAN, TypeOfOpeningCriterion="1", SofteningGas="0.05", SofteningGasMaxPhys="0.05")
COMOVING_GAS = dict(COMOVING, TypeOfOpeningCriterion="1", SofteningGas="20.0", SofteningGasMaxPhys="20.0",
                    OmegaBaryon="0.04")

CASES = (
    Case("Newtonian, BH opening criterion", plummer_cluster,
         dict(NEWTONIAN, TypeOfOpeningCriterion="0"), softening=0.05, box_size=40.0),
    Case("Newtonian, relative opening criterion", plummer_cluster,
         dict(NEWTONIAN, TypeOfOpeningCriterion="1"), softening=0.05, box_size=40.0),
    Case("comoving, relative opening criterion", comoving_cube,
         dict(COMOVING, TypeOfOpeningCriterion="1"), softening=20.0, box_size=2000.0),
    Case("Newtonian with gas (SPH)", gas_cluster, NEWTONIAN_GAS, softening=0.05, box_size=40.0),
    Case("comoving with gas (SPH)", comoving_gas_cube, COMOVING_GAS, softening=20.0, box_size=2000.0),
    Case("Newtonian, BH opening criterion, 2 MPI ranks", plummer_cluster,
         dict(NEWTONIAN, TypeOfOpeningCriterion="0"), softening=0.05, box_size=40.0, ranks=2),
    Case("Newtonian, relative opening criterion, 2 MPI ranks", plummer_cluster,
         dict(NEWTONIAN, TypeOfOpeningCriterion="1"), softening=0.05, box_size=40.0, ranks=2),
    Case("Newtonian with gas (SPH), 2 MPI ranks", gas_cluster, NEWTONIAN_GAS, softening=0.05,
         box_size=40.0, ranks=2),
)

BASE_PARAMS = {
    "InitCondFile": "ics.dat", "OutputDir": "output/", "EnergyFile": "energy.txt",
    "InfoFile": "info.txt", "TimingsFile": "timings.txt", "CpuFile": "cpu.txt",
    "RestartFile": "restart", "SnapshotFileBase": "snapshot", "OutputListFilename": "outputs.txt",
    "TimeLimitCPU": "36000", "ResubmitOn": "0", "ResubmitCommand": "none", "ICFormat": "1",
    "SnapFormat": "1", "TypeOfTimestepCriterion": "0", "OutputListOn": "0",
    "OmegaBaryon": "0", "HubbleParam": "1.0", "CpuTimeBetRestartFile": "36000",
    "NumFilesPerSnapshot": "1", "NumFilesWrittenInParallel": "1", "ErrTolIntAccuracy": "0.025",
    "CourantFac": "0.15", "MinSizeTimestep": "0", "ErrTolTheta": "0.5", "ErrTolForceAcc": "0.005",
    "TreeDomainUpdateFrequency": "0.1", "DesNumNgb": "50", "MaxNumNgbDeviation": "2",
    "ArtBulkViscConst": "0.8", "InitGasTemp": "0", "MinGasTemp": "0", "PartAllocFactor": "2.0",
    "TreeAllocFactor": "3.0", "BufferSize": "10", "UnitLength_in_cm": "3.085678e21",
    "UnitMass_in_g": "1.989e43", "UnitVelocity_in_cm_per_s": "1e5",
    "GravityConstantInternal": "0", "MinGasHsmlFractional": "0.25", "SofteningGas": "0",
    "SofteningGasMaxPhys": "0", "MaxRMSDisplacementFac": "0.2",
}
SOFTENING_TAGS = ("Halo", "Disk", "Bulge", "Stars", "Bndry")


def parameter_text(case: Case, cfg) -> str:
    """The case's parameter file for the option set `cfg`."""
    values = dict(BASE_PARAMS, **case.params)
    periodic = bool(cfg.PERIODIC)
    values["PeriodicBoundariesOn"] = "1" if periodic else "0"
    values["BoxSize"] = repr(case.box_size) if periodic else "0"
    for k, tag in enumerate(SOFTENING_TAGS):
        soft = case.softening * (1.0 + 0.25 * k if cfg.UNEQUALSOFTENINGS else 1.0)
        values["Softening" + tag] = values["Softening%sMaxPhys" % tag] = repr(soft)
    return "".join("%s %s\n" % item for item in values.items())


def write_ics(path, case: Case, cfg) -> None:
    """The case's particles as a GADGET-2 format-1 IC file with the option set's ID type."""
    from . import snapformat

    parts = case.particles()
    pos = parts.pos + (case.box_size / 2 if cfg.PERIODIC else 0.0)
    ids = np.arange(1, parts.type.size + 1).astype(cfg.ID_DTYPE)
    npart = [int(np.count_nonzero(parts.type == t)) for t in range(6)]
    header = snapformat.make_header(bytes(256), npart, npart, mass=np.zeros(6),
                                    time=float(case.params["TimeBegin"]))
    fields = (("POS", pos.astype(np.float32)), ("VEL", parts.vel.astype(np.float32)),
              ("ID", ids), ("MASS", parts.mass.astype(np.float32)))
    data = {name: {t: array[parts.type == t] for t in range(6) if npart[t]} for name, array in fields}
    if npart[0]:
        data["U"] = {0: parts.u.astype(np.float32)}
    snap = snapformat.Snapshot(header=np.frombuffer(header, snapformat.HEADER_DTYPE, 1)[0],
                               header_raw=header, data=data, format=1, byteorder="<",
                               file_npart=[npart], file_headers=[header])
    snapformat.write_snapshot(snap, path, fmt=1)


@dataclass
class Outcome:
    """What one warm-up run did: `ran` (it got to its steps), or why it did not."""

    ran: bool
    seconds: float
    refusal: Optional[str] = None  # the solver's reason, when it refused the option set
    failure: Optional[str] = None  # the tail of the output, when the run failed


def mpiexec() -> Optional[str]:
    """The MPI launcher of this interpreter's environment (the mpich wheel's), or on PATH."""
    beside = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    return beside if os.access(beside, os.X_OK) else shutil.which("mpiexec")


EWALD_TABLES = ("ewald_spc_table_64.dat", "ewald_spc_table_64_dbl.dat")


def run_case(case: Case, options_file: str, cfg, shared: Optional[str] = None) -> Outcome:
    """One tiny run of `case` with `options_file`, in a temporary directory; the Ewald table a
    periodic run writes there is kept in `shared` (a directory) for the next cases, so that it
    is computed once per warm-up."""
    command = [sys.executable, "-m", "pygadget2", "--options", options_file, "warmup.param"]
    if case.ranks > 1:
        launcher = mpiexec()
        if launcher is None:
            return Outcome(False, 0.0, refusal="no mpiexec found")
        command = [launcher, "-n", str(case.ranks)] + command
    with tempfile.TemporaryDirectory(prefix="pygadget2-warmup-") as work:
        os.mkdir(os.path.join(work, "output"))
        write_ics(os.path.join(work, "ics.dat"), case, cfg)
        with open(os.path.join(work, "warmup.param"), "w") as handle:
            handle.write(parameter_text(case, cfg))
        _copy_tables(shared, work)
        start = time.perf_counter()
        # the tiny runs take the code paths of large runs too (kernelcache.warming_up)
        env = dict(os.environ, **{kernelcache.WARMUP_VARIABLE: "1"})
        result = subprocess.run(command, cwd=work, capture_output=True, text=True, env=env)
        seconds = time.perf_counter() - start
        _copy_tables(work, shared)
    return judge(result.returncode, result.stdout, result.stderr, seconds)


def _copy_tables(source: Optional[str], target: Optional[str]) -> None:
    if source is None or target is None:
        return
    for name in EWALD_TABLES:
        if os.path.exists(os.path.join(source, name)) and not os.path.exists(os.path.join(target, name)):
            shutil.copy(os.path.join(source, name), os.path.join(target, name))


def judge(returncode: int, stdout: str, stderr: str, seconds: float) -> Outcome:
    """Sort a run's result into ran / refused by the solver / failed."""
    lines = [line for line in stdout.splitlines() if line.strip()]
    refused = [line for line in lines if line.startswith(NOT_IMPLEMENTED)]
    if returncode == 0 and any(line.startswith("Begin Step") for line in lines):
        return Outcome(True, seconds)
    if refused:
        return Outcome(False, seconds, refusal=refused[0][len("pygadget2: "):])
    if returncode == 0 and lines:  # a GADGET-2 start-up check ended the run (endrun(0))
        return Outcome(False, seconds, refusal="stopped at start-up: " + lines[-1])
    tail = (stdout.splitlines() + stderr.splitlines())[-15:]
    return Outcome(False, seconds, failure="\n".join(tail))


def warm(options_file: str, out=sys.stdout, err=sys.stderr) -> int:
    """Compile the kernels of `options_file` (run every applicable case); 0 unless a run
    failed for a reason other than a refusal."""
    from . import options

    options_file = os.path.abspath(options_file)
    try:
        cfg = options.activate(options.read_options(options_file))
    except options.OptionsError as exc:
        err.write("".join(problem + "\n" for problem in exc.problems))
        return 1
    byte_compile(options.PACKAGE_DIR)
    marker = os.path.join(options.kernel_cache_dir(), "warmed", cfg.CONFIG_HASH)
    if _read(marker) == fingerprint():
        out.write("kernels already compiled for these options (delete %s to compile again)\n"
                  % marker)
        return 0
    refusals = set()
    with tempfile.TemporaryDirectory(prefix="pygadget2-warmup-tables-") as shared:
        for case in (c for c in CASES if c.applies(cfg)):
            if not _warm_case(case, options_file, cfg, shared, refusals, out, err):
                return 1
    _write(marker, fingerprint())
    return 0


def byte_compile(package_dir: str) -> bool:
    """Write the package's byte code (__pycache__) as a non-editable pip install does, so that
    no run compiles the sources again (about 0.1 s of each start where Python writes no byte
    code itself, e.g. with PYTHONDONTWRITEBYTECODE set); False where the directory is not
    writable (nothing is lost: Python then compiles in memory, as before)."""
    import compileall

    return bool(compileall.compile_dir(package_dir, quiet=2))


def _warm_case(case, options_file, cfg, shared, refusals, out, err) -> bool:
    """Run one warm-up case and report it; False if it failed."""
    out.write("compiling kernels: %s ... " % case.name)
    out.flush()
    outcome = run_case(case, options_file, cfg, shared)
    if outcome.failure is not None:
        out.write("failed after %.1f s\n" % outcome.seconds)
        out.flush()
        err.write("pygadget2: the warm-up run '%s' with %s failed; its last lines:\n%s\n"
                  % (case.name, options_file, outcome.failure))
        return False
    if outcome.refusal is not None:
        out.write("skipped (%s)\n" % ("as above" if outcome.refusal in refusals else outcome.refusal))
        refusals.add(outcome.refusal)
    else:
        out.write("%.1f s\n" % outcome.seconds)
    return True


def fingerprint(package_dir: Optional[str] = None) -> str:
    """What must not change for a finished warm-up to stand: the interpreter, the host (numba
    compiles for its CPU) and the modification time and size of every source file (numba's
    own test of a cached kernel; their content is in the kernel cache's name already)."""
    from . import options

    lines = ["python %s" % sys.executable, "host %s" % platform.node()]
    for relative, path in options.source_files(package_dir or options.PACKAGE_DIR):
        stat = os.stat(path)
        lines.append("%s %d %d" % (relative, stat.st_mtime_ns, stat.st_size))
    return "\n".join(lines) + "\n"


def _read(path) -> Optional[str]:
    try:
        with open(path) as handle:
            return handle.read()
    except OSError:
        return None


def _write(path, text) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = "%s.%d.tmp" % (path, os.getpid())
    with open(tmp, "w") as handle:
        handle.write(text)
    os.replace(tmp, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) != 1:
        sys.stderr.write("usage: python -m pygadget2.warmup OPTIONSFILE\n")
        return 2
    return warm(args[0])


if __name__ == "__main__":
    sys.exit(main())
