#!/usr/bin/env python3
"""PM and Ewald benchmark (issue 10 performance): one periodic PM force computation at 128³ on
the lcdm_gas ICs (65536 particles), side by side with GADGET-2's figure from the reference run
`lcdm_gas_np1` (its cpu.txt PM column at the end of the run divided by the number of PM
computations in its stdout), and the time to build the Ewald table.

Not a test: it measures, it does not judge.  Run it on a quiet machine:

    .venv/bin/python tools/bench_pm.py [--threads N] [--repeat 5] [--ewald]
"""

import argparse
import contextlib
import io
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO.parent / "shared" / "reference"
sys.path.insert(0, str(REPO / "tests"))


def gadget_pm_seconds():
    """GADGET-2's seconds per PM force computation in lcdm_gas_np1 (cpu.txt PM column)."""
    case = REFERENCE / "runs" / "lcdm_gas_np1"
    header = None
    last = None
    for line in (case / "output" / "cpu.txt").read_text().splitlines():
        if line.startswith("Step"):
            header = line
        else:
            last = line
    pm_total = float(last.split()[16])
    count = (case / "stdout.txt").read_text().count("Starting periodic PM calculation.")
    return pm_total, count, header


def lcdm_run(threads):
    import numba
    import gravity_config as gc

    numba.set_num_threads(threads)
    pos, vel, ids, mass, ptype, _h = gc.read_gadget_format1(str(REFERENCE / "ICs" / "lcdm_gas_littleendian.dat"))
    params = gc.read_param_file(str(REFERENCE / "runs" / "lcdm_gas_np1" / "lcdm_gas_np1.param"))
    cfg = gc.make_cfg(PERIODIC=True, PEANOHILBERT=True, PMGRID=128)
    return gc.make_run(pos, vel, ids, mass, ptype, params, cfg)


def time_pm(run, repeat):
    from pygadget2 import longrange

    quiet = contextlib.redirect_stdout(io.StringIO())
    with quiet:
        longrange.long_range_init(run)
        longrange.long_range_force(run)  # compiles / loads the kernels, keeps the Green's function
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            longrange.long_range_force(run)
        times.append(time.perf_counter() - t0)
    return times


def time_ewald():
    from pygadget2 import ewald
    from pygadget2.comm import SerialComm

    ewald.compute_table_range(1, 1, np.zeros((4, 1), np.float32))  # compile / load
    t0 = time.perf_counter()
    ewald.compute_tables(SerialComm(), np.float32, lambda text: None)
    return time.perf_counter() - t0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--ewald", action="store_true", help="also time the Ewald table (about 15 s)")
    args = parser.parse_args(argv)
    run = lcdm_run(args.threads)
    times = time_pm(run, args.repeat)
    total, count, _ = gadget_pm_seconds()
    print("PM force, 128^3 mesh, 65536 particles, %d thread(s): min %.3f s, median %.3f s (%d runs)"
          % (args.threads, min(times), float(np.median(times)), len(times)))
    print("GADGET-2 lcdm_gas_np1: %.2f s in %d PM computations = %.3f s each (cpu.txt PM column)"
          % (total, count, total / count))
    print("ratio pygadget2/GADGET-2 (min): %.2f" % (min(times) / (total / count)))
    if args.ewald:
        print("Ewald table (65^3 points, 4 tables): %.1f s" % time_ewald())


if __name__ == "__main__":
    main()
