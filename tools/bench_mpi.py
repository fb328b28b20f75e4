#!/usr/bin/env python3
"""Several ranks: pygadget2 against GADGET-2 side by side (issue #8 performance).

Runs the galaxy case (GADGET-2's galaxy example, 60000 particles; `galaxy_np2.param`, t = 0 -> 1,
513 steps, or shorter with --time-max) in temporary copies of the reference case directory:

* pygadget2 at 1 rank x 1 thread, 1 rank x 2 threads, 2 ranks x 1 thread (and 4 ranks with
  --four, oversubscribed on 2 cores);
* GADGET-2 at 1 and 2 ranks, if `$GADGET2_BINARY` names a GADGET-2.0.7 binary built with the
  case's options (`mpirun` from `$GADGET2_MPIRUN`, default `mpirun`); otherwise GADGET-2's
  figures are taken from the reference runs' `run.json` (a different day: this machine's speed
  drifts by up to 1.65x, so those ratios are only indicative) and the script says so.

It prints wall time, the ratio to GADGET-2 at the same rank count, the speed-up from 1 to 2
ranks, peak RSS per rank and the mean export fraction (timings.txt `ex-frac`).  With --weak it
also runs a weak-scaling series (the two-sphere example with the same number of particles per
rank at 1, 2 and 4 ranks).  Not a test: it measures, it does not judge.

    .venv/bin/python tools/bench_mpi.py [--time-max 1.0] [--four] [--weak]
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pygadget2.parameters import with_values

REPO = Path(__file__).resolve().parents[1]
RUNS = REPO.parent / "shared" / "reference" / "runs"
ICS = REPO.parent / "shared" / "reference" / "ICs"
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def case_copy(root: Path, case: str, time_max):
    work = root / "runs" / case
    (work / "output").mkdir(parents=True)
    if not (root / "ICs").exists():
        (root / "ICs").symlink_to(ICS)
    for name in (case + ".param", "Makefile.options", "outputs.txt"):
        shutil.copy(RUNS / case / name, work / name)
    if time_max is not None:
        param = work / (case + ".param")
        param.write_text(with_values(param.read_text(), {"TimeMax": time_max}))
    return work


def timed(command, cwd, env):
    """(wall seconds, [peak RSS kB of each rank]) of a command whose ranks run under
    /usr/bin/time -f 'RSS %M'."""
    start = time.perf_counter()
    proc = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit("failed (%d): %s\n%s" % (proc.returncode, " ".join(command), proc.stderr[-3000:]))
    rss = [int(m) for m in re.findall(r"(?m)^RSS (\d+)$", proc.stderr)]
    return wall, rss


def pygadget2(work: Path, case: str, ranks: int, threads: int):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))
    command = ["/usr/bin/time", "-f", "RSS %M", sys.executable, "-m", "pygadget2", "--options",
               "Makefile.options", case + ".param"]
    if ranks > 1:
        command = [str(MPIEXEC), "-n", str(ranks)] + command
    return timed(command, work, env)


def gadget2(work: Path, case: str, ranks: int, binary: str):
    mpirun = os.environ.get("GADGET2_MPIRUN", "mpirun")
    extra = []
    if "mpich" not in mpirun:  # Open MPI's mpirun: as root, and more ranks than cores
        extra += ["--allow-run-as-root"] if os.geteuid() == 0 else []
        extra += ["--oversubscribe"] if ranks > (os.cpu_count() or 1) else []
    command = [mpirun] + extra + ["-np", str(ranks), "/usr/bin/time", "-f", "RSS %M", binary, case + ".param"]
    return timed(command, work, dict(os.environ))


def export_fraction(work: Path) -> float:
    values = [float(m) for m in re.findall(r"ex-frac= (\S+)", (work / "output" / "timings.txt").read_text())
              if m not in ("-nan", "nan")]
    return sum(values) / len(values) if values else 0.0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-max", default=None, help="TimeMax of the galaxy run (default: the case's, 1.0)")
    parser.add_argument("--four", action="store_true", help="also 4 ranks (oversubscribed)")
    parser.add_argument("--weak", action="store_true", help="also the weak-scaling series")
    args = parser.parse_args(argv)
    binary = os.environ.get("GADGET2_BINARY")
    case = "galaxy_np2"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        layouts = [(1, 1), (1, 2), (2, 1)] + ([(4, 1)] if args.four else [])
        for ranks, threads in layouts:  # fill the kernel cache: one rank and several compile apart
            pygadget2(case_copy(tmp / ("warm%dx%d" % (ranks, threads)), case, "0.015625"), case, ranks, threads)
        for ranks, threads in layouts:
            work = case_copy(tmp / ("py%dx%d" % (ranks, threads)), case, args.time_max)
            wall, rss = pygadget2(work, case, ranks, threads)
            rows.append(("pygadget2 %d rank x %d thread" % (ranks, threads), ranks, wall, rss, export_fraction(work)))
        gadget = {}
        for ranks in (1, 2):
            if binary:
                work = case_copy(tmp / ("g%d" % ranks), case, args.time_max)
                wall, rss = gadget2(work, case, ranks, binary)
                gadget[ranks] = (wall, rss)
                rows.append(("GADGET-2 %d rank" % ranks, ranks, wall, rss, export_fraction(work)))
            elif args.time_max is None:
                ref = json.loads((RUNS / ("galaxy_np%d" % ranks) / "run.json").read_text())
                gadget[ranks] = (ref["wall_s"], [ref["max_rss_kb_one_rank"]])
    print("galaxy (60000 particles), TimeMax %s; machine: %s, %d cores" % (args.time_max or "1.0", _cpu_name(),
                                                                          os.cpu_count()))
    if not binary:
        print("GADGET-2: no $GADGET2_BINARY given; its figures are the reference runs' run.json (another "
              "day: ratios only indicative)" if args.time_max is None else
              "GADGET-2: no $GADGET2_BINARY given and TimeMax changed: no GADGET-2 figures")
    print("%-32s %9s %9s %12s %9s" % ("", "wall [s]", "vs G-2", "RSS/rank MB", "ex-frac"))
    for name, ranks, wall, rss, exfrac in rows:
        ref = gadget.get(min(ranks, 2))
        ratio = "%9.2f" % (wall / ref[0]) if ref and not name.startswith("GADGET") else "%9s" % "-"
        print("%-32s %9.1f %s %12s %9.3f" % (name, wall, ratio, "/".join("%.0f" % (r / 1024) for r in rss), exfrac))
    for label, one, two in (("pygadget2", "pygadget2 1 rank x 1 thread", "pygadget2 2 rank x 1 thread"),
                            ("GADGET-2", "GADGET-2 1 rank", "GADGET-2 2 rank")):
        walls = {name: wall for name, _r, wall, _s, _e in rows}
        if one in walls and two in walls:
            print("speed-up 1 -> 2 ranks, %s: %.2f" % (label, walls[one] / walls[two]))
    if not binary and 1 in gadget and 2 in gadget:
        print("speed-up 1 -> 2 ranks, GADGET-2 (run.json): %.2f" % (gadget[1][0] / gadget[2][0]))
    if args.weak:
        weak_scaling(binary)
    return 0


def weak_case(root: Path, per_rank: int, ranks: int, steps_time: str) -> Path:
    """A run directory of the two-sphere example with per_rank * ranks particles."""
    work = root / ("w%d" % ranks)
    work.mkdir()
    subprocess.run([sys.executable, str(REPO / "tools" / "make_example_ics.py"), "ICs/c.dat", "--n",
                    str(per_rank * ranks // 2), "--output-dir", "output"], cwd=work, check=True,
                   capture_output=True)
    text = with_values((REPO / "parameterfiles" / "collision.param").read_text(),
                       {"InitCondFile": "ICs/c.dat", "OutputDir": "output/", "TimeMax": steps_time,
                        "OutputListFilename": "none"})
    (work / "c.param").write_text(text)
    shutil.copy(REPO / "Makefile.options", work / "Makefile.options")
    return work


def weak_scaling(binary=None, per_rank=30000, steps_time="0.02"):
    """The two-sphere example with `per_rank` particles per rank at 1, 2 and 4 ranks (1 thread
    each; 4 ranks oversubscribe a 2-core machine), and GADGET-2 on the same files if given."""
    print("\nweak scaling: two Plummer spheres, %d particles per rank, TimeMax %s, 1 thread per rank"
          % (per_rank, steps_time))
    print("%-8s %10s %9s %12s %9s %12s %13s" % ("ranks", "particles", "wall [s]", "RSS/rank MB", "ex-frac",
                                               "G-2 wall [s]", "G-2 RSS/rank"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for ranks in (1, 2, 4):
            work = weak_case(tmp, per_rank, ranks, steps_time)
            wall, rss = pygadget2(work, "c", ranks, 1)
            line = "%-8d %10d %9.1f %12s %9.3f" % (ranks, per_rank * ranks, wall,
                                                   "/".join("%.0f" % (r / 1024) for r in rss), export_fraction(work))
            if binary:
                shutil.rmtree(work / "output")
                (work / "output").mkdir()
                g_wall, g_rss = gadget2(work, "c", ranks, binary)
                line += " %12.1f %13s" % (g_wall, "/".join("%.0f" % (r / 1024) for r in g_rss))
            print(line, flush=True)


def _cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


if __name__ == "__main__":
    sys.exit(main())
