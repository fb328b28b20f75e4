"""`pygadget2-plot-energy energy.txt [more.txt ...] -o energy.png`: the energies of a run against
time, as GADGET-2's Analysis/energy_galaxy.pro and energy_gassphere.pro show them.

energy.txt (spec logs.md §2, written by `energy_statistics()`): 28 columns per line: time,
total internal, potential and kinetic energy, then (internal, potential, kinetic) for each of
the six particle types, then the six types' masses.  Top panel: kinetic, potential, internal
and total energy (with --by-type also each type's kinetic and potential energy); bottom panel:
the relative error of the total, (E(t) - E(t0)) / |E(t0)|.  The potential column is 0 unless the
run had COMPUTE_POTENTIAL_ENERGY (or OUTPUTPOTENTIAL at that time): the tool then says so and
the total is kinetic + internal only.
"""

import argparse

import numpy as np

from . import common

COLUMN_NAMES = ["time", "internal", "potential", "kinetic"] + [
    "%s_%s" % (kind, common.TYPE_NAMES[t]) for t in range(6) for kind in ("internal", "potential", "kinetic")
] + ["mass_%s" % name for name in common.TYPE_NAMES]


def read_energy(path):
    """energy.txt as {column name: array} (names in :data:`COLUMN_NAMES`, plus "total")."""
    try:
        table = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise ValueError("%s: not an energy.txt file (%s)" % (path, exc)) from None
    if table.shape[1] != len(COLUMN_NAMES):
        raise ValueError("%s: %d columns per line, energy.txt has %d" % (path, table.shape[1], len(COLUMN_NAMES)))
    data = {name: table[:, i] for i, name in enumerate(COLUMN_NAMES)}
    data["total"] = data["internal"] + data["potential"] + data["kinetic"]
    return data


def relative_error(total):
    if total[0] == 0:
        return np.zeros_like(total)
    return (total - total[0]) / abs(total[0])


def plot_energy(paths, png=None, labels=None, by_type=False):
    """Figure of the energies of one or more energy.txt files (two axes: energies, error)."""
    plt = common.pyplot()
    paths = [paths] if isinstance(paths, (str, bytes)) or hasattr(paths, "__fspath__") else list(paths)
    labels = labels or [str(p) for p in paths]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    styles = ["-", "--", ":", "-."]
    for i, (path, label) in enumerate(zip(paths, labels)):
        data = read_energy(path)
        ls = styles[i % len(styles)]
        prefix = "" if len(paths) == 1 else label + ": "
        if not np.any(data["potential"]):
            common.warn("%s: potential energy column is 0 (run without COMPUTE_POTENTIAL_ENERGY); "
                        "the total is kinetic + internal only" % path)
        for name, colour in (("kinetic", "tab:red"), ("potential", "tab:blue"), ("internal", "tab:orange"),
                             ("total", "black")):
            if name != "total" and not np.any(data[name]):
                continue
            top.plot(data["time"], data[name], ls, color=colour, label=prefix + name)
        if by_type:
            for t in range(6):
                for kind in ("kinetic", "potential"):
                    column = "%s_%s" % (kind, common.TYPE_NAMES[t])
                    if np.any(data[column]):
                        top.plot(data["time"], data[column], ls, color=common.TYPE_COLOURS[t], alpha=0.6,
                                 lw=0.8, label=prefix + column)
        bottom.plot(data["time"], relative_error(data["total"]), ls, color="black", label=prefix + "total")
    top.set_ylabel("energy [internal units]")
    top.legend(fontsize="small", ncol=2)
    bottom.set_xlabel("time")
    bottom.set_ylabel("(E - E0) / |E0|")
    bottom.axhline(0.0, color="gray", lw=0.5)
    if len(paths) > 1:
        bottom.legend(fontsize="small")
    fig.tight_layout()
    return common.finish(fig, png)


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-plot-energy", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("energy_files", nargs="+", help="energy.txt file(s) (or OutputDirs holding one)")
    parser.add_argument("--output", "-o", default="energy.png", help="PNG file (default energy.png)")
    parser.add_argument("--labels", help="comma-separated legend labels, one per file")
    parser.add_argument("--by-type", action="store_true", help="also each type's kinetic and potential energy")
    return parser


def main(argv=None):
    import os

    parser = build_parser()
    args = parser.parse_args(argv)
    paths = [os.path.join(p, "energy.txt") if os.path.isdir(p) else p for p in args.energy_files]
    labels = args.labels.split(",") if args.labels else None
    if labels and len(labels) != len(paths):
        parser.error("--labels needs one label per file")
    try:
        plot_energy(paths, args.output, labels, args.by_type)
    except (ValueError, OSError, ImportError) as exc:
        parser.exit(1, "%s: error: %s\n" % (parser.prog, exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
