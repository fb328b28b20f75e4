"""`pygadget2-plot-profile SNAPSHOT -o profile.png`: spherically averaged radial profiles of a
snapshot around its centre: density of each particle type (and of all), circular velocity
v_c = sqrt(G M(<r) / r) of all the mass and of each type, and — when there is gas — the
mass-weighted mean gas temperature in K from U with GADGET-2's conventions (read_ic.c,
InitGasTemp): T = (gamma - 1) u mu m_p / k_B, mu = 4 / (1 + 3 X) for neutral gas or
4 / (8 - 5 (1 - X)) above 1e4 K (X = 0.76, gamma = 5/3).

Radii: logarithmic shells from --rmin to --rmax (defaults: the radii holding 0.5 % and 99 % of
the mass) around --centre (default: density centre by shrinking spheres).  G and the
temperature scale come from the unit options (defaults kpc/h, 1e10 Msun/h, km/s; GADGET-2's
gassphere example uses --gravity-constant-internal 1 with cgs units of 1).
"""

import argparse

import numpy as np

from ..ics import common as ics_common
from ..ics.powerspec import parse_types
from . import common


def _mass_radii(r, mass, fractions):
    order = np.argsort(r)
    cumulative = np.cumsum(mass[order])
    idx = np.searchsorted(cumulative, np.asarray(fractions) * cumulative[-1])
    return r[order][np.minimum(idx, len(r) - 1)]


def radial_profiles(components, centre_point, edges, G, units):
    """Per-shell arrays: {"r": shell centres (geometric), "edges", "density_<t>", "density_all",
    "vc_<t>", "vc_all" (at the outer edges), "temperature" (gas, NaN where empty)}."""
    out = {"edges": edges, "r": np.sqrt(edges[1:] * edges[:-1])}
    volume = 4.0 / 3.0 * np.pi * (edges[1:] ** 3 - edges[:-1] ** 3)
    all_r, all_m = [], []
    for c in components:
        r = np.linalg.norm(c.pos - centre_point, axis=1)
        shell_mass = np.histogram(r, bins=edges, weights=c.mass)[0]
        out["density_%d" % c.ptype] = shell_mass / volume
        enclosed = np.array([c.mass[r < e].sum() for e in edges[1:]])
        out["vc_%d" % c.ptype] = np.sqrt(G * enclosed / edges[1:])
        all_r.append(r)
        all_m.append(c.mass)
        if c.ptype == 0 and c.u is not None:
            temperature = ics_common.temperature_from_u(c.u, units)
            weighted = np.histogram(r, bins=edges, weights=c.mass * temperature)[0]
            with np.errstate(invalid="ignore", divide="ignore"):
                out["temperature"] = np.where(shell_mass > 0, weighted / np.where(shell_mass > 0, shell_mass, 1), np.nan)
    r, m = np.concatenate(all_r), np.concatenate(all_m)
    out["density_all"] = np.histogram(r, bins=edges, weights=m)[0] / volume
    out["vc_all"] = np.sqrt(G * np.array([m[r < e].sum() for e in edges[1:]]) / edges[1:])
    return out


def plot_profiles(snapshot, png=None, types=None, centre="density", rmin=None, rmax=None, nbins=40,
                  units=ics_common.Units()):
    """Figure with the density, circular-velocity and (gas) temperature panels; returns it."""
    plt = common.pyplot()
    components, snap = ics_common.read_components(snapshot)
    chosen = [c for c in components if types is None or c.ptype in types]
    if not chosen:
        raise ValueError("%s has no particles of type(s) %s" % (snapshot, types))
    pos = np.concatenate([c.pos for c in chosen])
    mass = np.concatenate([c.mass for c in chosen])
    middle = common.find_centre(pos, mass, centre)
    r = np.linalg.norm(pos - middle, axis=1)
    lo, hi = _mass_radii(r, mass, [0.005, 0.99])
    rmin, rmax = rmin or max(lo, 1e-6 * hi), rmax or hi
    edges = np.geomspace(rmin, rmax, nbins + 1)
    prof = radial_profiles(chosen, middle, edges, units.G, units)
    has_gas = "temperature" in prof
    fig, axes = plt.subplots(1, 3 if has_gas else 2, figsize=(13 if has_gas else 9, 4))
    dens, vc = axes[0], axes[1]
    for c in chosen:
        colour = common.TYPE_COLOURS[c.ptype]
        name = common.TYPE_NAMES[c.ptype]
        dens.loglog(prof["r"], prof["density_%d" % c.ptype], "o-", ms=2, color=colour, label=name)
        vc.semilogx(edges[1:], prof["vc_%d" % c.ptype], "-", color=colour, label=name)
    if len(chosen) > 1:
        dens.loglog(prof["r"], prof["density_all"], "k-", label="all")
    vc.semilogx(edges[1:], prof["vc_all"], "k-", lw=2, label="all")
    dens.set_xlabel("r")
    dens.set_ylabel("density [mass / length^3]")
    vc.set_xlabel("r")
    vc.set_ylabel("v_c = sqrt(G M(<r) / r)")
    dens.legend(fontsize="small")
    vc.legend(fontsize="small")
    if has_gas:
        axes[2].semilogx(prof["r"], prof["temperature"], "o-", ms=2, color=common.TYPE_COLOURS[0], label="gas")
        axes[2].set_xlabel("r")
        axes[2].set_ylabel("T [K] (mass-weighted)")
        axes[2].set_yscale("log")
    fig.suptitle("%s  t = %g  centre (%.4g, %.4g, %.4g)" % ((snapshot, snap.time) + tuple(middle)), fontsize="small")
    fig.tight_layout()
    return common.finish(fig, png)


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-plot-profile", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("snapshot", help="snapshot or IC file")
    parser.add_argument("--output", "-o", default="profile.png", help="PNG file (default profile.png)")
    parser.add_argument("--types", type=parse_types, default=None, help="particle types (default all)")
    parser.add_argument("--centre", default="density", help="density (default), com, origin or x,y,z")
    parser.add_argument("--rmin", type=ics_common.positive, default=None)
    parser.add_argument("--rmax", type=ics_common.positive, default=None)
    parser.add_argument("--bins", type=int, default=40, help="radial shells (default 40)")
    ics_common.add_unit_arguments(parser)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        plot_profiles(args.snapshot, args.output, args.types, args.centre, args.rmin, args.rmax, args.bins,
                      ics_common.units_from_args(args))
    except (ValueError, OSError, ImportError) as exc:
        parser.exit(1, "%s: error: %s\n" % (parser.prog, exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
