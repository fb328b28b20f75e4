"""Benchmark of snapshot reading and writing (pygadget2.snapformat) against `cp` (issue 3).

Makes a ~2-million-particle format-1 snapshot in a temporary directory from the galaxy ICs with
pygadget2's own writer (tiled, IDs renumbered), then times, each in a fresh process:
`cp` of the file, `read_snapshot`, and `write_snapshot` (format 1) of the data read, and reports
time ratios to `cp` and peak memory above the interpreter baseline as a multiple of the file size.

Usage: .venv/bin/python tools/bench_io.py [--particles N] [--ics PATH] [--repeat R]
(not a test; takes ~1 minute; the temporary files are removed at the end).  Every target is
removed before it is written, for `cp` as for pygadget2, so both pay for a fresh file; memory
is numpy's peak allocation (tracemalloc) in the process, relative to the file size.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)

CHILD = r"""
import sys, time, tracemalloc
sys.path.insert(0, %(repo)r)
import numpy as np, h5py
from pygadget2 import snapformat as sf
tracemalloc.start()  # numpy reports its array buffers to tracemalloc
t0 = time.perf_counter()
snap = sf.read_snapshot(%(src)r)
t1 = time.perf_counter()
peak_read = tracemalloc.get_traced_memory()[1]
if %(write)r:
    t1 = time.perf_counter()
    sf.write_snapshot(snap, %(dst)r, fmt=1)
t2 = time.perf_counter()
peak = tracemalloc.get_traced_memory()[1]
print(t1 - t0, t2 - t1, peak_read, peak)
"""


def make_big(ics, n_target, path):
    sys.path.insert(0, REPO)
    import numpy as np
    from pygadget2 import snapformat as sf

    src = sf.read_snapshot(ics)
    reps = max(1, -(-n_target // sum(src.npart)))
    data = {}
    for name, per_type in src.data.items():
        data[name] = {}
        for t, arr in per_type.items():
            tiled = np.concatenate([arr] * reps)
            if name == "POS":
                shift = np.repeat(np.arange(reps, dtype=np.float32) * 1000.0, len(arr))
                tiled = tiled.astype("<f4")
                tiled[:, 0] += shift
            data[name][t] = tiled
    offset = 0
    for t in sorted(data["ID"]):
        n = len(data["ID"][t])
        data["ID"][t] = np.arange(offset + 1, offset + n + 1, dtype="<u4")
        offset += n
    counts = [sum(len(a) for a in [data["POS"].get(t, [])]) for t in range(6)]
    header = sf.make_header(src.header_raw, counts, counts, "<", 1)
    big = sf.Snapshot(header=np.frombuffer(header, sf.HEADER_DTYPE, 1)[0], header_raw=header, data=data,
                      format=1, byteorder="<", file_npart=[counts], file_headers=[header])
    sf.write_snapshot(big, path, fmt=1)
    return sum(counts)


def _remove(path):
    if os.path.exists(path):
        os.remove(path)


def timed(cmd):
    _remove(cmd[-1])
    subprocess.run(["sync"], check=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def child(src, dst, write):
    _remove(dst)
    subprocess.run(["sync"], check=True)
    out = subprocess.run([sys.executable, "-c", CHILD % dict(repo=REPO, src=src, dst=dst, write=write)],
                         check=True, capture_output=True, text=True).stdout.split()
    return [float(x) for x in out]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=2_000_000)
    parser.add_argument("--ics", default=os.path.join(REPO, "..", "shared", "reference", "ICs", "galaxy_littleendian.dat"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="pygadget2-bench-")
    try:
        src = os.path.join(tmp, "big")
        n = make_big(args.ics, args.particles, src)
        size = os.path.getsize(src)
        cp, rd, wr, mem_r, mem_w = [], [], [], [], []
        for _ in range(args.repeat):
            cp.append(timed(["cp", src, os.path.join(tmp, "copy")]))
            t_read, _t, m_read, _m = child(src, os.path.join(tmp, "out"), False)
            _r, t_write, _mr, m_total = child(src, os.path.join(tmp, "out"), True)
            rd.append(t_read)
            wr.append(t_write)
            mem_r.append(m_read)
            mem_w.append(m_total)
        best_cp = min(cp)
        print("file: %d particles, %d bytes (%.1f MB), format 1" % (n, size, size / 1e6))
        print("cp:    %.3f s" % best_cp)
        print("read:  %.3f s  = %.2f x cp   peak memory %.2f x file size" % (min(rd), min(rd) / best_cp, max(mem_r) / size))
        print("write: %.3f s  = %.2f x cp   peak memory (read+write) %.2f x file size"
              % (min(wr), min(wr) / best_cp, max(mem_w) / size))
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
