#!/usr/bin/env python3
"""Per-step cost against the number of active particles (issue 13 item 4): does a step with a
handful of active particles on a 10^6-particle run cost no more than GADGET-2's, and how much
of a step lies outside the cpu.txt categories (Python between the kernels)?

The problem is bench_scale's (the bundled two-sphere example, `tools/make_example_ics.py`), at
--particles (default 10^6) with TimeMax 0.01 and MaxSizeTimestep 0.005: two full steps and the
sub-steps of the particles near the centres.  pygadget2 runs at 1 rank x --threads and, when
`$GADGET2_BINARY` names a GADGET-2.0.7 built with the repository's Makefile.options, GADGET-2 at
1 rank, one after the other.  From each run's timings.txt (the active count Nf of every step)
and cpu.txt (WALLCLOCK seconds, cumulative, written at the start of each step) it prints, per
group of steps by active fraction, the number of steps, the median seconds per step and the
median share of a step outside cpu.txt's categories.  The two programs take the same steps
(their outputs are byte-identical), so the groups hold the same steps.

The example has no step with fewer than 1% of its particles active.  --point-mass M puts one
particle of mass M (type 3, softening 0.001) at the centre of the first sphere: the few particles
that pass close to it get much smaller steps than all others, which gives steps with a handful
of active particles.

--kernels runs pygadget2 through `tools/kernel_clock.py` and adds, per group, the median seconds
of a step inside pygadget2's compiled kernels and outside them (the Python between the kernels:
numpy calls, dispatch, allocation, logs), and the kernel calls per step.

Not a test: it measures, it does not judge.  Usage (a quiet machine; about 5 minutes with GADGET-2):

    GADGET2_BINARY=/path/to/Gadget2 .venv/bin/python tools/bench_steps.py [--particles 1000000]
        [--time-max 0.01] [--max-step 0.005] [--point-mass 5] [--kernels]
"""

import argparse
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench_scale import gadget2_command, prepare, pygadget2_command, timed_run  # tools/ is on sys.path
from make_example_ics import collision_ics, write_format1_ics

POINT_MASS_SOFTENING = {"SofteningBulge": "0.001", "SofteningBulgeMaxPhys": "0.001"}

GROUPS = ((0.0, 0.001, "< 0.1% active"), (0.001, 0.01, "0.1-1% active"), (0.01, 0.5, "1-50% active"),
          (0.5, 1.01, "> 50% active"))
TOP_LEVEL = (1, 2, 3, 4, 5, 6, 7, 16, 17)  # Gravity Hydro Domain Potential Predict TimeLine Snapshot PM Peano


def active_counts(timings: Path) -> dict:
    """{step: Nf} (a step's last block: step 0 has two, the BH and the relative walk)."""
    counts, step = {}, None
    for line in timings.read_text().splitlines():
        if line.startswith("Step="):
            step = int(line.split()[1])
        elif line.startswith("Nf=") and step is not None:
            counts[step] = int(line.split()[1])
    return counts


def step_costs(cpu: Path) -> dict:
    """{step: (seconds, seconds outside the top-level categories)} from consecutive records."""
    lines = cpu.read_text().splitlines()
    records = [(int(lines[k].split()[1].rstrip(",")), [float(v) for v in lines[k + 1].split()])
               for k in range(0, len(lines) - 1, 2)]
    costs = {}
    for (step, before), (_next, after) in zip(records, records[1:]):
        total = after[0] - before[0]
        inside = sum(after[c] - before[c] for c in TOP_LEVEL)
        costs[step] = (total, total - inside)
    return costs


def write_ics_with_point_mass(path: Path, n: int, point_mass: float) -> None:
    """The example at n particles plus one type-3 particle of mass `point_mass` at rest at the
    centre of mass of the first sphere (moving with it)."""
    pos, vel, ids, types, mass_table = collision_ics(n // 2)
    first = types == 1
    pos = np.concatenate([pos, pos[first].mean(axis=0, keepdims=True)]).astype(np.float32)
    vel = np.concatenate([vel, vel[first].mean(axis=0, keepdims=True)]).astype(np.float32)
    ids = np.concatenate([ids, [ids.max() + 1]]).astype(ids.dtype)
    types = np.concatenate([types, [3]]).astype(types.dtype)
    mass_table[3] = point_mass
    write_format1_ics(str(path), pos, vel, ids, types, mass_table)


def run(root, label, command, threads, n, time_max, max_step, point_mass=0.0):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    more = None
    if point_mass:
        ics = root / ("ics_%d.dat" % n)
        if not ics.exists():
            write_ics_with_point_mass(ics, n, point_mass)
        more = POINT_MASS_SOFTENING
    work = prepare(root, n, label, time_max=time_max, max_step=max_step, more=more)
    timed_run(command, work, env)
    clock = work / "kernel_clock.txt"
    return (active_counts(work / "output" / "timings.txt"), step_costs(work / "output" / "cpu.txt"),
            kernel_seconds(clock) if clock.exists() else None)


def kernel_seconds(clock: Path) -> dict:
    """{step: (wall seconds, seconds inside kernels, kernel calls, {phase: (wall, kernels)})} from
    kernel_clock.py's lines."""
    rows = [line.split() for line in clock.read_text().splitlines()]

    def phases(row):
        return {name: tuple(float(v) for v in value.split("/"))
                for name, value in (item.split("=") for item in row[4:])}

    steps = {}
    for a, b in zip(rows, rows[1:]):
        pa, pb = phases(a), phases(b)
        steps[int(a[0])] = (float(b[1]) - float(a[1]), float(b[2]) - float(a[2]), int(b[3]) - int(a[3]),
                            {name: (pb[name][0] - pa[name][0], pb[name][1] - pa[name][1]) for name in pb})
    return steps


def steps_in_group(steps, counts, n, lo, hi):
    """The steps of `steps` whose active fraction Nf / n lies in [lo, hi)."""
    return [s for s in steps if s in counts and lo <= counts[s] / n < hi]


def report_phases(n, counts, kernels):
    """Per group of steps: the median milliseconds of each phase outside the kernels."""
    names = list(next(iter(kernels.values()))[3])
    print("  outside the kernels, median ms per step and phase:")
    print("  %-16s" % "steps" + "".join(" %9s" % name[:9] for name in names) + " %9s" % "between")
    for lo, hi, group in GROUPS:
        steps = steps_in_group(kernels, counts, n, lo, hi)
        if not steps:
            continue
        line = "  %-16s" % group
        for name in names:
            line += " %9.2f" % (1e3 * statistics.median(kernels[s][3][name][0] - kernels[s][3][name][1]
                                                        for s in steps))
        between = [kernels[s][0] - sum(w for w, _k in kernels[s][3].values()) for s in steps]
        print(line + " %9.2f" % (1e3 * statistics.median(between)))


def report(label, n, counts, costs, kernels=None):
    print("\n%s: %d steps" % (label, len(costs)))
    head = "  %-16s %6s %12s %14s %18s" % ("steps", "count", "median Nf", "median s/step", "outside categories")
    if kernels:
        head += " %15s %16s %13s" % ("in kernels, s", "outside them, s", "kernel calls")
    print(head)
    for lo, hi, name in GROUPS:
        steps = steps_in_group(costs, counts, n, lo, hi)
        if steps:
            rows = [costs[s] for s in steps]
            line = "  %-16s %6d %12d %14.3f %17.0f%%" % (
                name, len(rows), statistics.median(counts[s] for s in steps), statistics.median(r[0] for r in rows),
                100 * statistics.median(r[1] / r[0] if r[0] else 0 for r in rows))
            clocked = [kernels[s] for s in steps if kernels and s in kernels]
            if clocked:
                line += " %15.4f %16.4f %13d" % (statistics.median(c[1] for c in clocked),
                                                 statistics.median(c[0] - c[1] for c in clocked),
                                                 statistics.median(c[2] for c in clocked))
            print(line)
    if kernels:
        report_phases(n, counts, kernels)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=10 ** 6)
    parser.add_argument("--threads", type=int, default=2, help="numba threads of pygadget2's rank")
    parser.add_argument("--time-max", default="0.01")
    parser.add_argument("--max-step", default="0.005")
    parser.add_argument("--point-mass", type=float, default=0.0,
                        help="add a particle of this mass (10^10 Msun) at the first sphere's centre")
    parser.add_argument("--kernels", action="store_true",
                        help="clock pygadget2's compiled kernels (tools/kernel_clock.py)")
    args = parser.parse_args(argv)
    binary = os.environ.get("GADGET2_BINARY")
    print("machine: %s, %d cores, load %s; %s" % (
        platform.processor() or platform.machine(), os.cpu_count(), os.getloadavg()[0],
        "GADGET-2: " + binary if binary else "no $GADGET2_BINARY: pygadget2's figures only"))
    n = args.particles
    with tempfile.TemporaryDirectory(prefix="pygadget2-bench-steps-") as tmp:
        root = Path(tmp)
        command = pygadget2_command(1)
        if args.kernels:
            clock = str(Path(__file__).resolve().parent / "kernel_clock.py")
            command = [sys.executable, clock, "kernel_clock.txt"] + command[3:]  # after `python -m pygadget2`
        layouts = [("pygadget2 1 rank x %d threads" % args.threads, command, args.threads)]
        if binary:
            layouts.append(("GADGET-2 1 rank", gadget2_command(binary, 1), 1))
        run(root, "warm", pygadget2_command(1), args.threads, 1000, args.time_max, args.max_step,
            args.point_mass)  # fills numba's cache
        for k, (label, command, threads) in enumerate(layouts):
            counts, costs, kernels = run(root, "run%d" % k, command, threads, n, args.time_max,
                                         args.max_step, args.point_mass)
            report(label, n, counts, costs, kernels)


if __name__ == "__main__":
    main()
