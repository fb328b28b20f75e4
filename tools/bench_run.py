#!/usr/bin/env python3
"""Whole-run benchmark: pygadget2 against GADGET-2's reference run figures (issue #4 performance).

For a reference case (default `galaxy_np1`, the 513-step galaxy run) this runs pygadget2 in a
temporary copy of the case directory, exactly as the tests do, and reports side by side with
the case's `run.json` (GADGET-2.0.7 built with mpicc -O3 on the same kind of machine):

* wall time of the whole run, and the ratio to GADGET-2's;
* peak resident memory, and the memory per particle above the interpreter's fixed cost (the
  fixed cost is measured by the same run on a 1000-particle subset of the ICs, 1 step);
* warm start: seconds from process start to the `Begin Step 0` line with numba's cache filled;
* with `--gadget BINARY`: GADGET-2 itself run in another copy of the case directory just before,
  so that both are timed on the same machine in the same conditions (wall and CPU seconds);
* the time per step, and the part of it outside the tree-walk and SPH kernels (cpu.txt's
  Total minus TreeWalk and HydCompWalk).

Not a test: it measures, it does not judge.  Run it on a quiet machine:

    .venv/bin/python tools/bench_run.py [--case galaxy_np1] [--threads N] [--gadget PATH/Gadget2]
    .venv/bin/python tools/bench_run.py --case gassphere_np2 --ranks 2 [--gadget PATH/Gadget2]

With --ranks N both programs run at N ranks (pygadget2 with cores/N numba threads unless
--threads says otherwise); memory is then per rank (the largest), per particle of a rank.
"""

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RUNS = REPO.parent / "shared" / "reference" / "runs"
ICS = REPO.parent / "shared" / "reference" / "ICs"


def prepare(case: str, root: Path, ic_override=None, param_changes=None) -> Path:
    """A copy of the case directory under root/runs/<case>, ICs reachable as ../../ICs/."""
    work = root / "runs" / case
    (work / "output").mkdir(parents=True)
    ics = root / "ICs"
    if ic_override is None:
        ics.symlink_to(ICS)
    else:
        ics.mkdir()
        for name in os.listdir(ICS):
            (ics / name).symlink_to(ICS / name)
        target = ics / Path(ic_override[0]).name
        target.unlink()
        shutil.copy(ic_override[1], target)
    for name in (case + ".param", "Makefile.options", "outputs.txt"):
        if (RUNS / case / name).exists():
            shutil.copy(RUNS / case / name, work / name)
    if param_changes:
        from pygadget2.parameters import with_values

        param = work / (case + ".param")
        param.write_text(with_values(param.read_text(), param_changes))
    return work


def children_cpu():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_gadget(binary: str, work: Path, case: str, ranks: int = 1):
    """Run GADGET-2 in `work` (mpirun -np ranks); returns (wall seconds, CPU seconds)."""
    mpirun = shutil.which("mpirun") or "mpirun"
    cpu0, start = children_cpu(), time.perf_counter()
    proc = subprocess.run([mpirun, "--allow-run-as-root", "-np", str(ranks), binary, case + ".param"], cwd=work,
                          capture_output=True, text=True)
    wall, cpu = time.perf_counter() - start, children_cpu() - cpu0
    if proc.returncode != 0:
        raise SystemExit("GADGET-2 failed (%d):\n%s" % (proc.returncode, proc.stdout[-2000:]))
    return wall, cpu


def cpu_columns(work: Path):
    """The last record of pygadget2's cpu.txt as {column: seconds} and the number of steps."""
    from pygadget2.allvars import CPU_COUNTERS

    lines = (work / "output" / "cpu.txt").read_text().splitlines()
    return dict(zip(CPU_COUNTERS, (float(x) for x in lines[-1].split()))), int(lines[-2].split()[1].rstrip(",")) + 1


def run_timed(work: Path, case: str, threads, ranks: int = 1):
    """Run pygadget2 (under the mpich wheel's mpiexec if ranks > 1); returns (wall seconds,
    seconds to 'Begin Step 0', peak RSS of the largest rank in kB, CPU seconds)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))
    if threads:
        env["NUMBA_NUM_THREADS"] = str(threads)
    cmd = ["/usr/bin/time", "-f", "%M", sys.executable, "-u", "-m", "pygadget2",
           "--options", "Makefile.options", case + ".param"]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
    cpu0 = children_cpu()
    first_step, wall, stderr = run_to_end(cmd, work, env)
    rss_kb = max(int(line) for line in stderr.split() if line.isdigit())
    return wall, first_step, rss_kb, children_cpu() - cpu0


def run_to_end(cmd, cwd, env):
    """Run a pygadget2 command; (seconds to the 'Begin Step 0' line or None, seconds to the
    end, stderr).  Exits with the run's stderr if it failed."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first_step = None
    for line in proc.stdout:
        if first_step is None and line.startswith("Begin Step 0"):
            first_step = time.perf_counter() - start
    stderr = proc.stderr.read()
    proc.wait()
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit("pygadget2 %s failed (%d):\n%s" % (cmd, proc.returncode, stderr[-2000:]))
    return first_step, wall, stderr


def short_run_changes(case: str, fraction: float) -> dict:
    """Parameter changes that make the case a run of a step or two (the fixed-cost run on a
    `fraction` of the particles): a short span after TimeBegin (a factor of it for comoving runs,
    whose time is the scale factor; there Omega0 and OmegaBaryon scaled with the particles' mass,
    so that GADGET-2's check of the mass content passes)."""
    words = (RUNS / case / (case + ".param")).read_text().split()
    value = dict(zip(words, words[1:]))
    begin = float(value["TimeBegin"])
    if int(value.get("ComovingIntegrationOn", "0")):
        return {"TimeMax": "%.9g" % (begin * 1.0005), "MaxSizeTimestep": "0.0002", "TimeBetSnapshot": "2",
                "Omega0": "%.9g" % (float(value["Omega0"]) * fraction),
                "OmegaBaryon": "%.9g" % (float(value["OmegaBaryon"]) * fraction)}
    return {"TimeMax": "%.9g" % (begin + 0.00390625), "MaxSizeTimestep": "0.001", "TimeBetSnapshot": "1"}


def small_ics(case: str, n: int, dest: Path):
    """The first n particles of the case's IC file (format 1), for the fixed-cost run."""
    from pygadget2 import snapformat

    param = (RUNS / case / (case + ".param")).read_text().split()
    ic_rel = param[param.index("InitCondFile") + 1]
    snap = snapformat.read_snapshot(str(ICS / Path(ic_rel).name))
    keep = {}
    left = n
    for t in range(6):
        take = min(left, snap.npart[t])
        keep[t] = take
        left -= take
    data = {name: {t: arr[:keep[t]] for t, arr in per_type.items() if keep[t]} for name, per_type in snap.data.items()}
    npart = [keep[t] for t in range(6)]
    header = snapformat.make_header(snap.header_raw, npart, npart)
    small = snapformat.Snapshot(header=np.frombuffer(header, snapformat.HEADER_DTYPE, 1)[0], header_raw=header,
                                data=data, format=1, file_npart=[npart], file_headers=[header])
    snapformat.write_snapshot(small, str(dest), fmt=1)
    return ic_rel, dest, sum(npart)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="galaxy_np1")
    parser.add_argument("--threads", type=int, default=None, help="numba threads (default: all cores)")
    parser.add_argument("--gadget", default=None, help="a GADGET-2 binary to time side by side")
    parser.add_argument("--ranks", type=int, default=1, help="MPI ranks of both programs (default 1)")
    args = parser.parse_args(argv)
    if args.ranks > 1 and args.threads is None:
        args.threads = max(1, (os.cpu_count() or 1) // args.ranks)
    ref = json.loads((RUNS / args.case / "run.json").read_text())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        work = prepare(args.case, tmp / "full")
        run_timed(work, args.case, args.threads, args.ranks)  # fills numba's cache (if needed)
        shutil.rmtree(tmp / "full")
        gadget = (run_gadget(args.gadget, prepare(args.case, tmp / "gadget"), args.case, args.ranks)
                  if args.gadget else None)
        work = prepare(args.case, tmp / "full")
        wall, first_step, rss, cpu = run_timed(work, args.case, args.threads, args.ranks)
        columns, steps = cpu_columns(work)
        n_full = int(sum(int(x) for x in _npart_of(work, args.case)))
        ic_rel, small_file, n_small = small_ics(args.case, 1000, tmp / "small.dat")
        work_small = prepare(args.case, tmp / "small", ic_override=(ic_rel, small_file),
                             param_changes=short_run_changes(args.case, _total_mass(small_file)
                                                             / _total_mass(ICS / Path(ic_rel).name)))
        _, _, rss_small, _ = run_timed(work_small, args.case, args.threads, args.ranks)
    per_rank = n_full / args.ranks  # memory figures are per rank (the largest)
    per_particle = (rss - rss_small) * 1024.0 / (per_rank - n_small / args.ranks)
    gadget_per_particle = ref["max_rss_kb_one_rank"] * 1024.0 / per_rank
    print("pygadget2 whole-run benchmark, case %s (%d particles, %s steps in GADGET-2)"
          % (args.case, n_full, ref.get("steps")))
    print("machine: %s, %d cores, %d rank%s, numba threads: %s" % (_cpu_name(), os.cpu_count(), args.ranks,
                                                                "s" if args.ranks > 1 else "",
                                                                args.threads or "default"))
    print("%-34s %12s %12s %8s" % ("", "pygadget2", "GADGET-2", "ratio"))
    print("%-34s %12.1f %12.1f %8.2f" % ("wall time [s] (run.json)", wall, ref["wall_s"], wall / ref["wall_s"]))
    if gadget:
        print("%-34s %12.1f %12.1f %8.2f" % ("wall time [s] (side by side)", wall, gadget[0], wall / gadget[0]))
        print("%-34s %12.1f %12.1f %8.2f" % ("CPU time [s] (side by side)", cpu, gadget[1], cpu / gadget[1]))
    kernels = columns["TreeWalk"] + columns["HydCompWalk"]
    print("%-34s %12.2f" % ("time per step [ms]", 1e3 * columns["Total"] / steps))
    print("%-34s %12.2f" % ("  in tree walk + SPH loops [ms]", 1e3 * kernels / steps))
    print("%-34s %12.2f" % ("  outside them [ms]", 1e3 * (columns["Total"] - kernels) / steps))
    print("%-34s %12.1f %12.1f %8.2f" % ("peak RSS [MB]", rss / 1024, ref["max_rss_kb_one_rank"] / 1024,
                                          rss / ref["max_rss_kb_one_rank"]))
    print("%-34s %12.1f %12s" % ("fixed cost (1000-particle run) [MB]", rss_small / 1024, "-"))
    print("%-34s %12.0f %12.0f %8.2f" % ("bytes per particle above fixed", per_particle, gadget_per_particle,
                                          per_particle / gadget_per_particle))
    print("%-34s %12.2f %12s" % ("warm start to 'Begin Step 0' [s]", first_step, "-"))
    return 0


def _total_mass(path) -> float:
    from pygadget2 import snapformat

    snap = snapformat.read_snapshot(str(path))
    table = [float(m) for m in snap.header["mass"]]
    block = snap.data.get("MASS", {})
    return sum(float(np.sum(block[t], dtype=np.float64)) if t in block else table[t] * snap.npart[t]
               for t in range(6))


def _npart_of(work, case):
    from pygadget2 import snapformat

    snap = snapformat.read_snapshot(str(work / "output" / "snapshot_000"))
    return snap.npart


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
