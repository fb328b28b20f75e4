"""Benchmark: writing a checkpoint (restart files) against writing a snapshot of the same
particles (issue 11's target: a checkpoint costs no more than a snapshot).

Runs the galaxy case (GADGET-2's galaxy ICs, 60000 particles, or a tiled copy of them with
--particles N) to the end of step 0 with a `stop` file, which leaves the run's restart file;
then, in a fresh process, resumes from it (RestartFlag 1, timed: reading, checking and
restoring the state) and times `restart.write_restart` (everything: the state, the checksums,
the temporary file, the `.bak` rotation) and `io.savepositions` (SnapFormat 1, with the
output-velocity kick and its temporary file), alternately, best and median of --repeat each, in
the same OutputDir (the checkpoint replaces its previous file, each snapshot is a new one, as in
a run).  At the end of step 0 the
next step decomposes the domain, so the checkpoint leaves the tree out; --with-tree sets
TreeDomainUpdateFrequency 5, so that the tree is kept and the checkpoint holds it.

Usage: .venv/bin/python tools/bench_restart.py [--particles N] [--repeat R] [--keep DIR] [--with-tree]
(not a test; about half a minute for 60000 particles, a few minutes for 10^6).
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
CASE = os.path.join(os.path.dirname(REPO), "shared", "reference", "runs", "galaxy_fmt1")
GALAXY_ICS = os.path.join(os.path.dirname(REPO), "shared", "reference", "ICs", "galaxy_littleendian.dat")

CHILD = r"""
import io, json, os, sys, time
sys.path.insert(0, %(repo)r)
from pygadget2 import options
cfg = options.activate(options.read_options("Makefile.options"))
from pygadget2.allvars import Run
from pygadget2.comm import MPIComm
from pygadget2.system import make_second
from pygadget2 import begrun, restart, io as pio
run = Run(params=None, cfg=cfg, comm=MPIComm(), parameter_file="bench.param", restart_flag=1,
          second=make_second(True))
quiet, sys.stdout = sys.stdout, io.StringIO()
t0 = time.perf_counter()
begrun.begrun(run)
t_read = time.perf_counter() - t0
def timed(action):
    t = time.perf_counter()
    action()
    return time.perf_counter() - t
# interleaved, so that both see the same machine load; each snapshot a new file, as in a run
# (replacing the same one would add the freeing of the old file's blocks to every write)
pairs = [(timed(lambda: restart.write_restart(run, "benchmark")), timed(lambda: pio.savepositions(run, 900 + k)))
         for k in range(%(repeat)d)]
t_restart = min(p[0] for p in pairs)
t_snapshot = min(p[1] for p in pairs)
median = lambda values: sorted(values)[len(values) // 2]
m_restart = median([p[0] for p in pairs])
m_snapshot = median([p[1] for p in pairs])
sys.stdout = quiet
out = run.params.OutputDir
print(json.dumps({"particles": int(run.state.tot_num_part), "read": t_read, "restart": t_restart,
                  "snapshot": t_snapshot, "restart_median": m_restart, "snapshot_median": m_snapshot,
                  "restart_bytes": os.path.getsize(out + "restart.0"),
                  "snapshot_bytes": os.path.getsize(out + "snapshot_900")}))
"""


def make_ics(n, path):
    if n <= 60000:
        shutil.copy(GALAXY_ICS, path)
        return
    sys.path.insert(0, HERE)
    from bench_io import make_big

    make_big(GALAXY_ICS, n, path)


def prepare(workdir, n, with_tree=False):
    os.makedirs(os.path.join(workdir, "output"))
    make_ics(n, os.path.join(workdir, "ics.dat"))
    shutil.copy(os.path.join(CASE, "Makefile.options"), workdir)
    shutil.copy(os.path.join(CASE, "outputs.txt"), workdir)
    with open(os.path.join(CASE, "galaxy_fmt1.param")) as handle:
        text = handle.read()
    text = text.replace("../../ICs/galaxy_littleendian.dat", "ics.dat")
    if with_tree:  # the tree kept for several steps: the checkpoint after step 0 holds it
        text = re.sub(r"(?m)^TreeDomainUpdateFrequency\s+\S+", "TreeDomainUpdateFrequency 5", text)
    with open(os.path.join(workdir, "bench.param"), "w") as handle:
        handle.write(text)
    open(os.path.join(workdir, "output", "stop"), "w").close()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--particles", type=int, default=60000)
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--keep", help="work in this directory and keep it")
    parser.add_argument("--with-tree", action="store_true",
                        help="checkpoints that hold the tree (as after a step that keeps it; at "
                             "the end of step 0 the tree is rebuilt next and left out)")
    args = parser.parse_args(argv)
    workdir = args.keep or tempfile.mkdtemp(prefix="bench_restart_")
    env = dict(os.environ, PYTHONPATH=REPO)
    env.setdefault("PYGADGET2_CACHE_DIR", os.path.join(REPO, ".pygadget2-cache"))
    try:
        prepare(workdir, args.particles, args.with_tree)
        step0 = subprocess.run([sys.executable, "-m", "pygadget2", "--options", "Makefile.options", "bench.param"],
                               cwd=workdir, env=env, capture_output=True, text=True)
        if step0.returncode != 0:
            sys.exit("step 0 failed:\n" + step0.stdout[-2000:] + step0.stderr[-2000:])
        child = subprocess.run([sys.executable, "-c", CHILD % {"repo": REPO, "repeat": args.repeat}],
                               cwd=workdir, env=env, capture_output=True, text=True)
        if child.returncode != 0:
            sys.exit("benchmark failed:\n" + child.stdout[-2000:] + child.stderr[-2000:])
        result = json.loads(child.stdout.strip().splitlines()[-1])
    finally:
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
    n = result["particles"]
    print("particles                          %d" % n)
    print("restart file (one rank)            %.1f MB  (%.0f B/particle)"
          % (result["restart_bytes"] / 1e6, result["restart_bytes"] / n))
    print("snapshot (format 1)                %.1f MB  (%.0f B/particle)"
          % (result["snapshot_bytes"] / 1e6, result["snapshot_bytes"] / n))
    print("write checkpoint, best / median of %d   %.2f / %.2f ms"
          % (args.repeat, 1e3 * result["restart"], 1e3 * result["restart_median"]))
    print("write snapshot, best / median of %d     %.2f / %.2f ms"
          % (args.repeat, 1e3 * result["snapshot"], 1e3 * result["snapshot_median"]))
    print("checkpoint / snapshot, best / median   %.2f / %.2f"
          % (result["restart"] / result["snapshot"], result["restart_median"] / result["snapshot_median"]))
    print("resume (begrun with RestartFlag 1) %.3f s" % result["read"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
