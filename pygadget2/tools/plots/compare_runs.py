"""`pygadget2-plot-compare RUN REFERENCE -o compare.png`: one run's OutputDir against a reference
run's (e.g. pygadget2 against GADGET-2's reference run of the same case), as a picture; the
numbers behind it are those of :mod:`pygadget2.tools.compare` (particles matched by ID).

Panels: (1) the energies of both runs against time (energy.txt: kinetic, potential where
computed, total); (2) the relative difference of the run's total energy from the reference's
at the reference's times; (3) for every snapshot present in both directories, the median and
maximum relative difference |d| / |reference| of each field (POS, VEL, and whatever else both
have: MASS, U, POT, ACCE, ...) against the snapshot time (log scale; 0 is drawn at 1e-17).
"""

import argparse
import os

import numpy as np

from .. import compare as compare_tool
from ... import snapformat as sf
from . import common
from .energy import read_energy

FLOOR = 1e-17  # where identical values are drawn on the log axis


def snapshot_differences(dir_a, dir_b):
    """{field: (times, median_rel, max_rel)} over the snapshot sets present in both directories."""
    common_sets = sorted(set(compare_tool.snapshot_sets(dir_a)) & set(compare_tool.snapshot_sets(dir_b)))
    rows = {}
    for name in common_sets:
        a, b = os.path.join(dir_a, name), os.path.join(dir_b, name)
        snap_b = sf.read_snapshot(b)
        report = compare_tool.compare_snapshots(snap_b, a)  # relative to the reference
        for f in report.fields:
            rows.setdefault(f.name, []).append((snap_b.time, f.median_rel, f.max_rel))
    return {name: tuple(np.array(column) for column in zip(*sorted(values))) for name, values in rows.items()}


def energy_difference(energy_a, energy_b):
    """(times, relative difference of the total) at the times both files have."""
    times, ia, ib = np.intersect1d(energy_a["time"], energy_b["time"], return_indices=True)
    ref = energy_b["total"][ib]
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(ref != 0, (energy_a["total"][ia] - ref) / np.abs(ref), 0.0)
    return times, rel


def compare_runs(dir_a, dir_b, png=None, labels=("run", "reference")):
    """Figure of run `dir_a` against reference `dir_b` (OutputDirs); returns it."""
    plt = common.pyplot()
    fig, (ax_e, ax_de, ax_s) = plt.subplots(3, 1, figsize=(8, 10))
    energies = []
    for directory, label, ls in ((dir_a, labels[0], "-"), (dir_b, labels[1], "--")):
        path = os.path.join(directory, "energy.txt")
        if not os.path.exists(path):
            common.warn("%s: no energy.txt" % directory)
            energies.append(None)
            continue
        data = read_energy(path)
        energies.append(data)
        for name, colour in (("kinetic", "tab:red"), ("potential", "tab:blue"), ("total", "black")):
            if name == "potential" and not np.any(data[name]):
                continue
            ax_e.plot(data["time"], data[name], ls, color=colour, label="%s %s" % (label, name))
    ax_e.set_ylabel("energy")
    ax_e.legend(fontsize="small", ncol=2)
    if energies[0] is not None and energies[1] is not None:
        times, rel = energy_difference(*energies)
        ax_de.plot(times, rel, "k.-", label="(E_%s - E_%s) / |E_%s|" % (labels[0], labels[1], labels[1]))
        ax_de.legend(fontsize="small")
    ax_de.set_ylabel("relative difference of the total")
    ax_de.set_xlabel("time")
    diffs = snapshot_differences(dir_a, dir_b)
    for k, (name, (times, median, maximum)) in enumerate(sorted(diffs.items())):
        colour = "C%d" % k
        ax_s.semilogy(times, np.maximum(median, FLOOR), "o-", color=colour, label="%s median" % name)
        ax_s.semilogy(times, np.maximum(maximum, FLOOR), "s--", color=colour, label="%s max" % name)
    if not diffs:
        common.warn("no snapshot present in both %s and %s" % (dir_a, dir_b))
    ax_s.set_xlabel("snapshot time")
    ax_s.set_ylabel("|d| / |%s| per particle" % labels[1])
    if diffs:
        ax_s.legend(fontsize="x-small", ncol=3)
    fig.suptitle("%s vs %s" % (dir_a, dir_b), fontsize="small")
    fig.tight_layout()
    return common.finish(fig, png)


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-plot-compare", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="OutputDir of the run")
    parser.add_argument("reference", help="OutputDir of the reference run")
    parser.add_argument("--output", "-o", default="compare.png", help="PNG file (default compare.png)")
    parser.add_argument("--labels", default="run,reference", help="two comma-separated names")
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    labels = args.labels.split(",")
    if len(labels) != 2:
        parser.error("--labels needs two names")
    for directory in (args.run, args.reference):
        if not os.path.isdir(directory):
            parser.exit(2, "%s: error: %s is not a directory\n" % (parser.prog, directory))
    try:
        compare_runs(args.run, args.reference, args.output, labels)
    except (ValueError, OSError, ImportError) as exc:
        parser.exit(1, "%s: error: %s\n" % (parser.prog, exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
