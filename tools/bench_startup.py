#!/usr/bin/env python3
"""Start-up benchmark: how much of a run is numba compilation, with and without `make`
(issue 7 part 1).

On the bundled example (tools/make_example_ics.py + parameterfiles/collision.param with a short
TimeMax) and three option sets -- A: the repository's Makefile.options; U: A plus LONGIDS,
OUTPUTPOTENTIAL and COMPUTE_POTENTIAL_ENERGY (the set of the user report in issue 7); D: U plus
DOUBLEPRECISION -- this measures, each in a fresh kernel cache where the case needs one:

* cold: the first run on an empty cache (everything compiled during the run);
* second options file: the first run of one set after a run of another set on the same
  installation, without `make` (only what the other set did not compile is compiled);
* after make: `make OPTIONS=<set>` on an empty cache, then the first run (./Gadget2);
* warm: a run when the cache already holds everything (the best of 3);
* warm after make: ./Gadget2 again in make's cache (the best of 3 after the first run): the
  first run after make is compared with it, in the same cache (a cache that make filled holds
  every case's kernels, one that a run filled only that run's).

For each it prints the seconds from process start to the `Begin Step 0` line and to the end
of the run, and the ratios to warm.  Not a test: it measures, it does not judge.  Run it when
the machine is quiet:

    .venv/bin/python tools/bench_startup.py [--time-max 0.1] [--particles 4000] [--make-only]

(--make-only: only the make rows, for A and D.)
"""

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_run import run_to_end  # tools/ is on sys.path when this script runs

REPO = Path(__file__).resolve().parents[1]
SETS = {"A": (), "U": ("LONGIDS", "OUTPUTPOTENTIAL", "COMPUTE_POTENTIAL_ENERGY"),
        "D": ("LONGIDS", "OUTPUTPOTENTIAL", "COMPUTE_POTENTIAL_ENERGY", "DOUBLEPRECISION")}
WARM_REPEATS = 3  # warm: the best of 3 runs (the others are single first runs)
# (cache, [(set, kind), ...]) in the order run; "second options file" follows another set
SEQUENCES = (
    ("cache-1", [("A", "cold"), ("A", "warm"), ("U", "second options file, after A"), ("U", "warm")]),
    ("cache-2", [("A", None), ("D", "second options file, after A"), ("D", "warm")]),
    ("cache-3", [("D", "cold"), ("A", "second options file, after D")]),
)


def prepare(work: Path, time_max: str, particles: int) -> None:
    """The example in `work`: ICs, OutputDir, parameter file with TimeMax, the option sets."""
    (work / "parameterfiles").mkdir(parents=True)
    text = (REPO / "parameterfiles" / "collision.param").read_text()
    (work / "parameterfiles" / "collision.param").write_text(
        re.sub(r"(?m)^TimeMax\s+\S+", "TimeMax %s" % time_max, text))
    shutil.copy(REPO / "parameterfiles" / "collision_outputs.txt", work / "parameterfiles")
    subprocess.run([sys.executable, str(REPO / "tools" / "make_example_ics.py"), "--n", str(particles)],
                   cwd=work, check=True, capture_output=True)
    for name, flags in SETS.items():
        extra = "".join("OPT += -D%s\n" % flag for flag in flags)
        (work / ("%s.options" % name)).write_text((REPO / "Makefile.options").read_text() + extra)
    shutil.copy(REPO / "Makefile", work / "Makefile")


def environment(cache: Path) -> dict:
    env = dict(os.environ, PYGADGET2_CACHE_DIR=str(cache))
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def timed_run(work: Path, cache: Path, command) -> tuple:
    """(seconds to 'Begin Step 0', seconds to the end) of one run of `command` in `work`."""
    output = work / "output" / "collision"
    shutil.rmtree(output, ignore_errors=True)
    output.mkdir(parents=True)
    first_step, total, _stderr = run_to_end(command, work, environment(cache))
    if first_step is None:
        raise SystemExit("run %s did not reach Begin Step 0" % (command,))
    return first_step, total


def run_set(work, cache, name):
    return timed_run(work, cache, [sys.executable, "-u", "-m", "pygadget2", "--options",
                                   "%s.options" % name, "parameterfiles/collision.param"])


def make(work, cache, name) -> float:
    start = time.perf_counter()
    subprocess.run(["make", "OPTIONS=%s.options" % name, "PYTHON=%s" % sys.executable], cwd=work,
                   env=environment(cache), check=True, capture_output=True)
    return time.perf_counter() - start


def best_of(runs) -> tuple:
    """The shortest (to Begin Step 0, whole run) of several timed runs, each figure on its own."""
    return min(r[0] for r in runs), min(r[1] for r in runs)


def measure(work: Path, make_only: bool = False) -> dict:
    """All measurements: results[set][kind] = (to Begin Step 0, whole run); make: seconds."""
    results = {name: {} for name in SETS}
    for cache, steps in () if make_only else SEQUENCES:
        for name, kind in steps:
            repeats = WARM_REPEATS if kind == "warm" else 1
            runs = [run_set(work, work / cache, name) for _ in range(repeats)]
            if kind is not None:
                results[name][kind] = best_of(runs)
    for name in ("A", "D"):
        results[name]["make"] = make(work, work / "cache-make", name)
        launcher = ["./Gadget2", "parameterfiles/collision.param"]
        results[name]["after make"] = timed_run(work, work / "cache-make", launcher)
        results[name]["warm after make"] = best_of([timed_run(work, work / "cache-make", launcher)
                                                    for _ in range(WARM_REPEATS)])
    return results


def report(results, args) -> None:
    print("bundled example: %d particles, TimeMax %s, NUMBA_NUM_THREADS=%s, load average before %s"
          % (2 * args.particles, args.time_max, os.environ.get("NUMBA_NUM_THREADS", "(all cores)"),
             args.load_before))
    for name, flags in SETS.items():
        rows = results[name]
        if not rows:
            continue
        print("\noption set %s: Makefile.options%s" % (name, "".join(" + " + f for f in flags)))
        print("  %-32s %14s %8s %12s %8s" % ("", "Begin Step 0", "x warm", "whole run", "x warm"))
        for kind, (start, total) in sorted(((k, v) for k, v in rows.items() if k != "make"),
                                           key=lambda item: item[0].startswith("warm")):
            warm_start, warm_total = rows["warm after make" if kind.endswith("make") else "warm"]
            print("  %-32s %12.2f s %7.2fx %10.2f s %7.2fx"
                  % (kind, start, start / warm_start, total, total / warm_total))
        if "make" in rows:
            print("  make OPTIONS=%s.options (%s): %.1f s" % (
                name, "on an empty cache" if name == "A" else "after A's make", rows["make"]))
    print("\nload average after: %s" % (os.getloadavg(),))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-max", default="0.1", help="TimeMax of the example (default 0.1)")
    parser.add_argument("--particles", type=int, default=4000, help="particles per sphere (default 4000)")
    parser.add_argument("--keep", action="store_true", help="keep the work directory")
    parser.add_argument("--make-only", action="store_true", help="only make and the runs after it")
    args = parser.parse_args(argv)
    if shutil.which("make") is None:
        raise SystemExit("make is needed")
    args.load_before = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="pygadget2-bench-startup-"))
    try:
        prepare(work, args.time_max, args.particles)
        report(measure(work, args.make_only), args)
    finally:
        if args.keep:
            print("work directory kept: %s" % work)
        else:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
