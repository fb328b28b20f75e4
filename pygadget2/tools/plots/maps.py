"""`pygadget2-plot-map SNAPSHOT -o map.png`: projected (surface) density maps of a snapshot, one
row per particle type, one column per projection — the counterpart of GADGET-2's
Analysis/show_galaxy.pro (disk particles in the x-y, x-z and y-z planes) and show_gas.pro (the
gas of a periodic box in the y-z plane), as mass-weighted maps instead of dots.

Each pixel shows log10 of the mass per unit area (internal units) projected through the whole
depth of the region; empty pixels are blank.  Region: for a periodic box (header BoxSize > 0)
the whole box, otherwise a square of half-width --extent (default: the radius holding 90 % of
the shown mass) around --centre (default: the density centre by shrinking spheres).
"""

import argparse

import numpy as np

from ..ics import common as ics_common
from ..ics.powerspec import parse_types
from . import common

AXES = {"x": 0, "y": 1, "z": 2}


def _projection_axes(name):
    if len(name) != 2 or any(c not in AXES for c in name) or name[0] == name[1]:
        raise ValueError("projection %r is not two of x, y, z (e.g. xy)" % name)
    return AXES[name[0]], AXES[name[1]]


def surface_density(pos, mass, i, j, lo, hi, bins):
    """log10 of the projected mass per area on a bins x bins grid (NaN where empty)."""
    hist, xe, ye = np.histogram2d(pos[:, i], pos[:, j], bins=bins, range=[[lo[i], hi[i]], [lo[j], hi[j]]],
                                  weights=mass)
    area = (xe[1] - xe[0]) * (ye[1] - ye[0])
    with np.errstate(divide="ignore"):
        image = np.where(hist > 0, np.log10(np.where(hist > 0, hist, 1.0) / area), np.nan)
    return image.T, (xe[0], xe[-1], ye[0], ye[-1])  # rows = second axis, for imshow


def plot_density_maps(snapshot, png=None, types=None, projections=("xy", "xz", "yz"), extent=None, bins=200,
                      centre="density"):
    """Figure with one image per (type, projection); returns it."""
    plt = common.pyplot()
    components, snap = ics_common.read_components(snapshot)
    shown = [c for c in components if types is None or c.ptype in types]
    if not shown:
        raise ValueError("%s has no particles of type(s) %s" % (snapshot, types))
    box = float(snap.header["BoxSize"])
    pos_all = np.concatenate([c.pos for c in shown])
    mass_all = np.concatenate([c.mass for c in shown])
    if box > 0 and extent is None:
        lo, hi = np.zeros(3), np.full(3, box)
    else:
        middle = common.find_centre(pos_all, mass_all, centre)
        if extent is None:
            r = np.linalg.norm(pos_all - middle, axis=1)
            order = np.argsort(r)
            extent = float(r[order][np.searchsorted(np.cumsum(mass_all[order]), 0.9 * mass_all.sum())])
        lo, hi = middle - extent, middle + extent
    pairs = [_projection_axes(p) for p in projections]
    fig, axes = plt.subplots(len(shown), len(pairs), figsize=(3.6 * len(pairs), 3.4 * len(shown)), squeeze=False)
    for row, comp in enumerate(shown):
        for col, (i, j) in enumerate(pairs):
            ax = axes[row, col]
            image, ext = surface_density(comp.pos, comp.mass, i, j, lo, hi, bins)
            shown_image = ax.imshow(image, origin="lower", extent=ext, cmap="inferno", interpolation="nearest")
            ax.set_xlabel("xyz"[i])
            ax.set_ylabel("xyz"[j])
            ax.set_title("%s (type %d), %d particles" % (common.TYPE_NAMES[comp.ptype], comp.ptype, comp.n),
                         fontsize="small")
            fig.colorbar(shown_image, ax=ax, label="log10 Sigma", shrink=0.8)
    fig.suptitle("%s  t = %g" % (snapshot, snap.time), fontsize="small")
    fig.tight_layout()
    return common.finish(fig, png)


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-plot-map", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("snapshot", help="snapshot or IC file")
    parser.add_argument("--output", "-o", default="map.png", help="PNG file (default map.png)")
    parser.add_argument("--types", type=parse_types, default=None, help="particle types, e.g. 1,2 (default all)")
    parser.add_argument("--projections", default="xy,xz,yz", help="comma-separated planes (default xy,xz,yz)")
    parser.add_argument("--extent", type=ics_common.positive, default=None, help="half-width of the region")
    parser.add_argument("--centre", default="density", help="density (default), com, origin or x,y,z")
    parser.add_argument("--bins", type=int, default=200, help="pixels per side (default 200)")
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        plot_density_maps(args.snapshot, args.output, args.types, args.projections.split(","), args.extent,
                          args.bins, args.centre)
    except (ValueError, OSError, ImportError) as exc:
        parser.exit(1, "%s: error: %s\n" % (parser.prog, exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
