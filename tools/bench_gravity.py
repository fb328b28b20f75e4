"""Benchmark of the tree gravity on the 60000 galaxy particles, side by side with GADGET-2's own
timings of the same case (issue #4 "Performance").

    .venv/bin/python tools/bench_gravity.py [--shared ../shared] [--repeat 3] [--threads 1,2]

Measured here (best of `--repeat`, wall clock):

* one full tree-force computation = tree construction + relative-criterion walk for all
  particles, with 1 and 2 numba threads; the OldAcc of the relative walk comes from a BH pass
  (ErrTolTheta), as at GADGET's step 0;
* one domain decomposition (with the Peano-Hilbert reordering) and one tree construction.

GADGET-2's figures are read in place from `reference/runs/galaxy_np1/` (never copied): the
`max=` of the second timings.txt block (its relative walk at step 0), the TreeConstruction
column of cpu.txt after step 0, and per-call averages of the last cpu.txt record (Domain +
Peano and TreeConstruction divided by the number of "domain decomposition..." and "Tree
construction." lines of its stdout.txt), plus its wall time from run.json.
"""

import argparse
import contextlib
import io
import json
import os
import platform
import sys
import time

import numba
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
sys.path.insert(0, os.path.join(HERE, ".."))

from gravity_config import galaxy_run, reference_timings_blocks  # noqa: E402
from pygadget2 import domain, forcetree, gravtree  # noqa: E402
from pygadget2.main import prepare_process  # noqa: E402

CPU_COLUMNS = ("Total", "Gravity", "Hydro", "Domain", "Potential", "Predict", "TimeLine",
               "Snapshot", "TreeWalk", "TreeConstruction", "CommSum", "Imbalance",
               "HydCompWalk", "HydCommSumm", "HydImbalance", "EnsureNgb", "PM", "Peano")


def _cpu_record(lines, index):
    """The 18 cumulative counters of a cpu.txt value line (logs.md §4) by name."""
    return dict(zip(CPU_COLUMNS, (float(v) for v in lines[index].split())))


def gadget_reference(shared):
    """GADGET-2's figures for galaxy_np1 (see the module docstring)."""
    case = os.path.join(shared, "reference", "runs", "galaxy_np1")
    out = os.path.join(case, "output")
    blocks = reference_timings_blocks(os.path.join(out, "timings.txt"))
    walk = [float(w.split("=")[1]) for w in blocks[1][2].split() if w.startswith("max=")][0]
    with open(os.path.join(out, "cpu.txt")) as f:
        lines = f.read().splitlines()
    first = _cpu_record(lines, 3)  # cumulative after step 0 (the "Step 1" record)
    last = _cpu_record(lines, len(lines) - 1)
    with open(os.path.join(case, "stdout.txt")) as f:
        stdout = f.read().splitlines()
    ndomain = sum(1 for line in stdout if line.startswith("domain decomposition..."))
    nbuild = sum(1 for line in stdout if line == "Tree construction.")
    with open(os.path.join(case, "run.json")) as f:
        wall = float(json.load(f)["wall_s"])
    return {"walk": walk, "build0": first["TreeConstruction"],
            "domain_per_call": (last["Domain"] + last["Peano"]) / ndomain,
            "build_per_call": last["TreeConstruction"] / nbuild, "ndomain": ndomain,
            "nbuild": nbuild, "wall": wall, "steps": len(lines) // 2}


def best_of(repeat, fn):
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best


def one_force(run):
    """Tree build + relative walk for all particles; returns (t_build, t_walk)."""
    st = run.state
    t0 = time.perf_counter()
    gravtree.build_tree(run)
    t1 = time.perf_counter()
    targets = np.arange(run.P.n)
    view = forcetree.walk_tree(run.tree, run.P, st.force_softening)
    params = forcetree.WalkParams(float(run.params.ErrTolForceAcc), 0.0, 0.0)
    forcetree.walk(view, forcetree.local_targets(run.P, targets), params,
                   forcetree.walk_flags(run.cfg, run.tree, False, 0.0))
    return t1 - t0, time.perf_counter() - t1


def machine():
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            model = names[0]
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return "%s, %d cores, load %.2f, Python %s, numba %s (threading layer %s)" % (
        model, os.cpu_count(), load, platform.python_version(), numba.__version__,
        numba.threading_layer())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=os.path.join(HERE, "..", "..", "shared"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", default="1,2")
    args = ap.parse_args(argv)
    prepare_process()  # as a pygadget2 run: OpenMP threads sleep between the parallel kernels
    run = galaxy_run(args.shared, "galaxy_np1")
    with contextlib.redirect_stdout(io.StringIO()):
        domain.domain_decomposition(run)
        gravtree.gravity_tree(run)  # BH pass + relative pass: OldAcc as at step 0, warms the JIT
    ref = gadget_reference(args.shared)
    ref_one = ref["walk"] + ref["build0"]
    print("machine: " + machine())
    print("GADGET-2 galaxy_np1 (reference files): relative walk at step 0 max=%.3f s, tree "
          "construction %.2f s -> one force %.3f s; per call over the run: domain "
          "decomposition %.1f ms (%d), tree construction %.1f ms (%d); whole run %.1f s wall"
          % (ref["walk"], ref["build0"], ref_one, 1e3 * ref["domain_per_call"], ref["ndomain"],
             1e3 * ref["build_per_call"], ref["nbuild"], ref["wall"]))
    print("%-26s %10s %10s %10s %22s" % ("pygadget2", "build s", "walk s", "total s",
                                          "ratio to GADGET-2"))
    for threads in [int(t) for t in args.threads.split(",")]:
        if threads > numba.config.NUMBA_NUM_THREADS:
            print("%d threads: not available (NUMBA_NUM_THREADS=%d)"
                  % (threads, numba.config.NUMBA_NUM_THREADS))
            continue
        numba.set_num_threads(threads)
        best = None
        for _ in range(args.repeat):
            tb, tw = one_force(run)
            if best is None or tb + tw < sum(best):
                best = (tb, tw)
        tb, tw = best
        target = "<= 1.00" if threads == 1 else "<= 0.50"
        print("%-26s %10.3f %10.3f %10.3f %12.2f (target %s)" % (
            "one force, %d thread%s" % (threads, "" if threads == 1 else "s"), tb, tw, tb + tw,
            (tb + tw) / ref_one, target))
    numba.set_num_threads(1)
    with contextlib.redirect_stdout(io.StringIO()):
        t_dom = best_of(args.repeat, lambda: domain.domain_decomposition(run, force=True))
    print("%-26s %10.1f ms   GADGET-2 %.1f ms   ratio %.2f (target <= 1)" % (
        "domain decomposition", 1e3 * t_dom, 1e3 * ref["domain_per_call"],
        t_dom / ref["domain_per_call"]))
    for threads in [int(t) for t in args.threads.split(",") if int(t) <= numba.config.NUMBA_NUM_THREADS]:
        numba.set_num_threads(threads)  # the tree is built on numba's thread count
        t_build = best_of(args.repeat, lambda: gravtree.build_tree(run))
        print("%-26s %10.1f ms   GADGET-2 %.1f ms   ratio %.2f (target <= 1)" % (
            "tree construction, %d thr." % threads, 1e3 * t_build, 1e3 * ref["build_per_call"],
            t_build / ref["build_per_call"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
