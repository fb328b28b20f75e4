"""Benchmark of one full tree-force computation (build + walk, relative criterion) on the
60000 galaxy particles, with one and two threads, side by side with GADGET-2's own timings.

    .venv/bin/python tools/bench_gravity.py [--shared ../shared] [--repeat 3]

Reference figures (read in place, never copied): the second timings block of
`reference/runs/galaxy_np1/output/timings.txt` (`max=` of the relative walk at step 0) and the
Gravity column of its cpu.txt after step 0 (both walks and the tree construction).
The OldAcc for the relative walk comes from a BH pass (ErrTolTheta), as at GADGET's step 0.
"""

import argparse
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


def gadget_reference(shared):
    out = os.path.join(shared, "reference", "runs", "galaxy_np1", "output")
    blocks = reference_timings_blocks(os.path.join(out, "timings.txt"))
    walk = [float(w.split("=")[1]) for w in blocks[1][2].split() if w.startswith("max=")][0]
    with open(os.path.join(out, "cpu.txt")) as f:
        lines = f.read().splitlines()
    cols = lines[3].split()  # cumulative after step 0 (the "Step 1" record)
    return walk, float(cols[1]), float(cols[9])


def one_force(run):
    """Tree build + relative walk for all particles; returns (t_build, t_walk)."""
    st = run.state
    t0 = time.perf_counter()
    gravtree.build_tree(run)
    t1 = time.perf_counter()
    targets = np.arange(run.P.n)
    forcetree.walk(run.tree, run.P, None, 0, targets, st.force_softening, 0.0,
                   float(run.params.ErrTolForceAcc), False, True, False)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=os.path.join(HERE, "..", "..", "shared"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    run = galaxy_run(args.shared, "galaxy_np1")
    domain.domain_decomposition(run)
    gravtree.gravity_tree(run)  # BH pass + relative pass: OldAcc as at step 0, warms the JIT
    ref_walk, ref_gravity, ref_construction = gadget_reference(args.shared)
    print("machine: %s, %d cores, %s, numba %s (threading layer %s)" % (
        platform.processor() or platform.machine(), os.cpu_count(), platform.python_version(),
        numba.__version__, numba.threading_layer()))
    print("GADGET-2 (galaxy_np1, step 0): relative walk max=%.3f s, tree construction %.2f s, "
          "cpu.txt Gravity (BH + relative + build) %.2f s" % (ref_walk, ref_construction, ref_gravity))
    ref_one = ref_walk + ref_construction
    for threads in (1, 2):
        if threads > numba.config.NUMBA_NUM_THREADS:
            continue
        numba.set_num_threads(threads)
        best = None
        for _ in range(args.repeat):
            tb, tw = one_force(run)
            if best is None or tb + tw < sum(best):
                best = (tb, tw)
        tb, tw = best
        print("pygadget2 %d thread(s): build %.3f s + walk %.3f s = %.3f s   ratio to GADGET-2 "
              "(walk %.3f + build %.2f s) = %.2f" % (threads, tb, tw, tb + tw, ref_walk,
                                                     ref_construction, (tb + tw) / ref_one))
    return 0


if __name__ == "__main__":
    sys.exit(main())
