#!/usr/bin/env python3
"""Cost growth with the particle number (issue 13 item 3): the same problem at 10^4, 10^5, 10^6
(and, with --ten-million, 10^7) particles.

The problem is the bundled example: two Plummer spheres on a collision orbit
(`tools/make_example_ics.py --n N/2`, `parameterfiles/collision.param` with TimeMax 0.004 and
MaxSizeTimestep 0.002: step 0 and a few full steps).  For each N this prints, for pygadget2
(1 rank x 2 threads, and 2 ranks x 1 thread with --ranks 2) and, when `$GADGET2_BINARY` names a
GADGET-2.0.7 built with the repository's Makefile.options, GADGET-2 at 1 and 2 ranks run just
before in the same session:

* seconds per step (cpu.txt's total at the last step over the number of steps);
* interactions per particle (the mean `ia/part` of timings.txt);
* peak resident memory (GNU time's %M; for several ranks the largest rank) and bytes per
  particle (of a rank: N / ranks) above the fixed cost of the same run at 1000 particles (after a
  first run that fills numba's cache, the threaded tree construction included: compiling takes
  memory a warm run does not);
* the time per step over N log2 N, relative to the smallest N (GADGET-2's tree costs
  N log N: the column should stay flat).

With `--problem cosmo-gas` the problem is a cosmological box with gas instead (issue 13's
memory per particle of gas and PM runs): `pygadget2-ic-cosmo --gas` at n^3 dark matter + n^3 gas
particles (n the nearest integer to (N/2)^(1/3)), 50 Mpc/h, z = 10, the lcdm_gas reference case's
parameters (ICs/lcdm_gas.param) with the softening scaled to the mean spacing, TreePM with
PMGRID=128 (ICs/lcdm_gas.options, which a `$GADGET2_BINARY` must then be built with), a few
steps to a = 0.1.

Not a test: it measures, it does not judge.  Usage (a quiet machine; 10^6 takes minutes):

    GADGET2_BINARY=/path/to/Gadget2 .venv/bin/python tools/bench_scale.py [--sizes 1e4,1e5,1e6]
        [--ten-million] [--ranks 2] [--problem collision|cosmo-gas]

Without `$GADGET2_BINARY` only pygadget2's figures are printed (the reference runs hold no run
of this problem).
"""

import argparse
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIXED_COST_N = 1000


COSMO_GAS_OPTIONS = REPO / "ICs" / "lcdm_gas.options"  # the cosmological example's options and parameters
COSMO_GAS_PARAMS = REPO / "ICs" / "lcdm_gas.param"
COSMO_BOX = 50000.0  # its BoxSize
COSMO_SOFTENING_PER_SPACING = 0.384  # its 600 kpc/h at 32 particles per 50 Mpc/h


def parameter_file(work: Path, time_max: str = "0.004", max_step: str = "0.002", more=None) -> Path:
    """collision.param with the benchmark's short run, its ICs and OutputDir in `work` (and
    the tags `more`)."""
    changes = {"InitCondFile": "ics.dat", "OutputDir": "output/", "TimeMax": time_max,
               "MaxSizeTimestep": max_step, "TimeBetSnapshot": "1.0", "OutputListFilename": "outputs.txt"}
    changes.update(more or {})
    from pygadget2.parameters import with_values

    path = work / "bench.param"
    path.write_text(with_values((REPO / "parameterfiles" / "collision.param").read_text(), changes, 22))
    (work / "outputs.txt").write_text("0.0\n")
    return path


def cosmo_side(n: int) -> int:
    """Particles per dimension and species of the cosmological box nearest to n particles."""
    return max(2, round((n / 2) ** (1 / 3)))


def cosmo_parameter_file(work: Path, side: int) -> Path:
    """ICs/lcdm_gas.param for the box of side^3 + side^3 particles: its ICs and outputs in `work`,
    a = 1/11 -> 0.1 (a snapshot at the start and one at the end), the softening scaled to the
    mean spacing."""
    from pygadget2.parameters import with_values

    soft = repr(COSMO_SOFTENING_PER_SPACING * COSMO_BOX / side)
    changes = {"InitCondFile": "ics.dat", "OutputDir": "output/", "TimeMax": "0.1"}
    changes.update({"Softening%s%s" % (kind, phys): soft for kind in ("Gas", "Halo") for phys in ("", "MaxPhys")})
    path = work / "bench.param"
    path.write_text(with_values(COSMO_GAS_PARAMS.read_text(), changes))
    return path


def particle_count(problem: str, n: int) -> int:
    """The number of particles of the problem's ICs for the size n asked for."""
    return 2 * (n // 2) if problem == "collision" else 2 * cosmo_side(n) ** 3


def make_ics(problem: str, n: int, path: Path) -> None:
    if problem == "collision":
        command = [sys.executable, str(REPO / "tools" / "make_example_ics.py"), "--n", str(n // 2), str(path)]
    else:
        command = [sys.executable, "-m", "pygadget2.tools.ics.cosmobox", str(path), "--n", str(cosmo_side(n)),
                   "--box", str(COSMO_BOX), "--redshift", "10", "--gas", "--sigma8", "0.9"]
    subprocess.run(command, check=True, capture_output=True)


def prepare(root: Path, n: int, label: str, problem: str = "collision", **times) -> Path:
    """A fresh run directory for `label` with the problem's ICs at n particles (shared per n);
    `times`: parameter_file's time_max, max_step and more."""
    ics = root / ("ics_%s_%d.dat" % (problem, n))
    if not ics.exists():
        make_ics(problem, n, ics)
    work = root / ("%s_%d" % (label, n))
    (work / "output").mkdir(parents=True)
    os.symlink(ics, work / "ics.dat")
    if problem == "collision":
        shutil.copy(REPO / "Makefile.options", work / "Makefile.options")
        parameter_file(work, **times)
    else:
        shutil.copy(COSMO_GAS_OPTIONS, work / "Makefile.options")
        cosmo_parameter_file(work, cosmo_side(n))
    return work


def timed_run(command, work: Path, env) -> int:
    """Run `command` under GNU time in `work`; the peak RSS in kB."""
    proc = subprocess.run(["/usr/bin/time", "-f", "%M"] + command, cwd=work, env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit("%s failed in %s (%d):\n%s" % (command[0], work, proc.returncode,
                                                       (proc.stdout + proc.stderr)[-2000:]))
    return int(proc.stderr.strip().splitlines()[-1])


def pygadget2_command(ranks: int):
    run = [sys.executable, "-m", "pygadget2", "--options", "Makefile.options", "bench.param"]
    if ranks == 1:
        return run
    return [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + run


def gadget2_command(binary: str, ranks: int):
    return [shutil.which("mpirun") or "mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(ranks),
            binary, "bench.param"]


def figures(work: Path):
    """(seconds per step, mean interactions per particle) from the run's cpu.txt and timings.txt."""
    lines = (work / "output" / "cpu.txt").read_text().splitlines()
    steps = int(lines[-2].split()[1].rstrip(",")) + 1
    total = float(lines[-1].split()[0])
    ia = [float(line.split("ia/part=")[1].split()[0])
          for line in (work / "output" / "timings.txt").read_text().splitlines() if "ia/part=" in line]
    return total / steps, sum(ia) / max(1, len(ia))


def measure(root: Path, n: int, label: str, command, threads: int, problem: str, warm_up=False):
    """(seconds per step, interactions per particle, peak RSS in kB) of one run.  A warm-up run
    compiles what larger runs use as well (as make's warm-up: pygadget2.kernelcache.warming_up)."""
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    if warm_up:
        from pygadget2.kernelcache import WARMUP_VARIABLE

        env[WARMUP_VARIABLE] = "1"  # as make's warm-up: the kernels of large runs compiled too
    work = prepare(root, n, label, problem)
    rss_kb = timed_run(command, work, env)
    per_step, ia = figures(work)
    shutil.rmtree(work / "output")
    return per_step, ia, rss_kb


def layouts(ranks: int, binary):
    """(label, command, threads, ranks) of every program and layout measured."""
    out = [("pygadget2 1x2", pygadget2_command(1), 2, 1)]
    if ranks > 1:
        out.append(("pygadget2 %dx1" % ranks, pygadget2_command(ranks), 1, ranks))
    if binary:
        out.append(("GADGET-2 1x1", gadget2_command(binary, 1), 1, 1))
        if ranks > 1:
            out.append(("GADGET-2 %dx1" % ranks, gadget2_command(binary, ranks), 1, ranks))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="1e4,1e5,1e6", help="particle numbers, comma-separated")
    parser.add_argument("--ten-million", action="store_true", help="add 10^7 particles")
    parser.add_argument("--ranks", type=int, default=1, help="also run at this many ranks x 1 thread")
    parser.add_argument("--problem", choices=("collision", "cosmo-gas"), default="collision",
                        help="the two-sphere example (default) or a cosmological box with gas and PM")
    args = parser.parse_args(argv)
    sizes = [int(float(s)) for s in args.sizes.split(",")] + ([10 ** 7] if args.ten_million else [])
    binary = os.environ.get("GADGET2_BINARY")
    print("machine: %s, %d cores; %s; problem %s" % (
        platform.processor() or platform.machine(), os.cpu_count(),
        "GADGET-2: " + binary if binary else "no $GADGET2_BINARY: pygadget2's figures only", args.problem))
    with tempfile.TemporaryDirectory(prefix="pygadget2-bench-scale-") as tmp:
        root = Path(tmp)
        for label, command, threads, ranks in layouts(args.ranks, binary):
            tag = label.replace(" ", "_")
            measure(root, FIXED_COST_N, tag + "_warm", command, threads, args.problem, warm_up=True)
            fixed_kb = measure(root, FIXED_COST_N, tag, command, threads, args.problem)[2]
            base = None
            print("\n%s (fixed cost at %d particles: %.0f MB)" % (label, FIXED_COST_N, fixed_kb / 1024))
            print("%10s %12s %10s %10s %12s %14s" % ("N", "s/step", "ia/part", "peak MB", "bytes/part",
                                                     "s/step/NlogN"))
            for n in sizes:
                per_step, ia, rss_kb = measure(root, n, tag, command, threads, args.problem)
                n = particle_count(args.problem, n)
                growth = per_step / (n * math.log2(n))
                base = base or growth
                print("%10d %12.4f %10.1f %10.0f %12.0f %14.2f" % (
                    n, per_step, ia, rss_kb / 1024, (rss_kb - fixed_kb) * 1024 / (n / ranks), growth / base),
                    flush=True)


if __name__ == "__main__":
    main()
