#!/usr/bin/env python3
"""Tree-walk benchmark in one process: the walk kernels of several source trees timed in turn on
the same walk of a real run (issues 10 and 13: the walk is the largest part of a cosmological or
10^6-particle step).

This machine's speed drifts by 1.5x from minute to minute, so whole runs, or one process per
variant, cannot show a 5% change in the walk.  Here each variant's kernel walks the same
targets and tree alternately, in one process, pinned to one core, with one numba thread:

1. dump: run a case with this script as the program (under mpiexec if the case has ranks); at
   the Nth local walk with at least MIN targets (the opening criterion of the run's steps, not
   the first BH walk), every rank writes the walk's arguments to OUT.<rank>.pkl and the run
   stops there (its outputs are partial: use a scratch copy of the case directory):

       cd <case dir> && mpiexec -n 2 python tools/bench_walk.py dump --nth 120 --min 10000 \\
           --out /tmp/walk -- --options Makefile.options lcdm_gas_np2.param

2. time: the kernels of each source tree (a directory holding `pygadget2/`, e.g. a git
   worktree of the change) on a dumped walk; the first tree is the baseline.  It checks that
   every variant gives the baseline's accelerations bit for bit and prints the best and mean
   times and their ratios to the baseline:

       python tools/bench_walk.py time /tmp/walk.0.pkl /work/main /work/wt --rounds 20

Each tree's package is copied under another name into a temporary directory, so that all are
imported side by side (each variant's walk is compiled once for its new name: about 25 s).
Two copies of one tree differ by 2% or less here.  Not a test: it measures, it does not judge.
"""

import argparse
import importlib
import os
import pickle
import runpy
import shutil
import sys
import tempfile
import time
from pathlib import Path


def dump(args):
    """Run pygadget2 (argv after `--`) with the walk hooked: the Nth qualifying walk is dumped."""
    import numpy as np
    import pygadget2.forcetree as forcetree

    original = forcetree.walk
    seen = [0]

    def hooked(view, targets, params, flags, ntask=1, acc_dtype=np.float64):
        if flags.mode == 0 and flags.relative == (not args.bh) and targets.pos.shape[0] >= args.min:
            seen[0] += 1
            if seen[0] == args.nth:
                rank = os.environ.get("PMI_RANK", os.environ.get("OMPI_COMM_WORLD_RANK", "0"))
                path = "%s.%s.pkl" % (args.out, rank)
                with open(path, "wb") as f:
                    pickle.dump((view, targets, params, flags, ntask, np.dtype(acc_dtype).str), f)
                print("bench_walk: rank %s wrote %s (%d targets, %s)" % (rank, path, targets.pos.shape[0], flags),
                      file=sys.stderr, flush=True)
                os._exit(0)
        return original(view, targets, params, flags, ntask, acc_dtype)

    forcetree.walk = hooked
    sys.argv = ["pygadget2"] + args.rest
    runpy.run_module("pygadget2", run_name="__main__")
    print("bench_walk: the run ended before walk %d with at least %d targets" % (args.nth, args.min), file=sys.stderr)
    return 1


def import_trees(trees, workdir):
    """Each tree's pygadget2 package, imported under the name variant<k>."""
    sys.path.insert(0, workdir)
    modules = []
    for k, tree in enumerate(trees):
        source = Path(tree) / "pygadget2"
        if not (source / "forcetree.py").exists():
            raise SystemExit("bench_walk: %s holds no pygadget2/forcetree.py" % tree)
        shutil.copytree(source, Path(workdir) / ("variant%d" % k), ignore=shutil.ignore_patterns("__pycache__"))
        modules.append(importlib.import_module("variant%d.forcetree" % k))
    return modules


def time_walks(args):
    import numba
    import numpy as np

    with open(args.dump, "rb") as f:
        view, targets, params, flags, ntask, acc_dtype = pickle.load(f)
    m = targets.pos.shape[0]
    numba.set_num_threads(1)
    numba.set_parallel_chunksize(1)  # as forcetree.walk sets it
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    with tempfile.TemporaryDirectory() as workdir:
        modules = import_trees(args.trees, workdir)

        def results(module):
            # (acc in the run's dtype: the kernel's signature, and so its cache entry, is the run's)
            return module.WalkResults(np.zeros((m, 3), acc_dtype), np.zeros(m), np.zeros(m, np.int32),
                                      np.zeros((m, max(1, ntask)), np.uint8), np.zeros(m, np.int64))

        kernels = []
        for tree, module in zip(args.trees, modules):
            kernel = module.walk_kernel(*flags)
            out = results(module)
            start = time.time()
            kernel(targets, view, params, out)
            print("%s: first call %.1f s (compilation or cache load)" % (tree, time.time() - start), flush=True)
            kernels.append((tree, module, kernel, out))
        base = kernels[0][3]
        for tree, _, _, out in kernels[1:]:
            same = out.acc.tobytes() == base.acc.tobytes() and np.array_equal(out.cost, base.cost)
            print("%s: results %s the baseline's" % (tree, "identical to" if same else "DIFFERENT from"))
        best = {tree: float("inf") for tree in args.trees}
        total = {tree: 0.0 for tree in args.trees}
        for _ in range(args.rounds):
            for tree, module, kernel, _ in kernels:
                out = results(module)
                start = time.perf_counter()
                kernel(targets, view, params, out)
                elapsed = time.perf_counter() - start
                best[tree] = min(best[tree], elapsed)
                total[tree] += elapsed
    interactions = int(base.cost.sum())
    print("walk: %d targets, %d interactions (%.1f per target), %s" % (m, interactions, interactions / m, flags))
    b0, t0 = best[args.trees[0]], total[args.trees[0]]
    for tree in args.trees:
        print("%-40s best %.4f s  mean %.4f s  best/baseline %.3f  mean/baseline %.3f" % (
            tree, best[tree], total[tree] / args.rounds, best[tree] / b0, total[tree] / t0))
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dump", help="run a case and dump the arguments of one walk")
    d.add_argument("--nth", type=int, default=1, help="the Nth local walk with at least MIN targets")
    d.add_argument("--min", type=int, default=1000, help="MIN: targets a walk must have to count")
    d.add_argument("--bh", action="store_true", help="count BH-criterion walks (the first walk of a run)")
    d.add_argument("--out", default="/tmp/walk", help="dump to OUT.<rank>.pkl")
    d.add_argument("rest", nargs=argparse.REMAINDER, help="-- then pygadget2's arguments")
    t = sub.add_parser("time", help="time the walk kernels of source trees on a dumped walk")
    t.add_argument("dump", help="a file written by dump")
    t.add_argument("trees", nargs="+", help="directories holding pygadget2/ (the first is the baseline)")
    t.add_argument("--rounds", type=int, default=12)
    args = parser.parse_args(argv)
    if args.command == "dump":
        if args.rest[:1] == ["--"]:
            args.rest = args.rest[1:]
        return dump(args)
    return time_walks(args)


if __name__ == "__main__":
    sys.exit(main())
