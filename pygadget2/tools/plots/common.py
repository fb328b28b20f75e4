"""Shared pieces of the picture tools: matplotlib (Agg, no display needed) with a clear message
when the optional extra is missing, saving, particle-type names (GADGET-2's allvars.h order),
and finding a galaxy's centre."""

import sys

import numpy as np

TYPE_NAMES = ["gas", "halo", "disk", "bulge", "stars", "bndry"]
TYPE_COLOURS = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:gray"]


def pyplot():
    """matplotlib.pyplot with the Agg backend."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError("the picture tools need matplotlib: pip install 'pygadget2[plots]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def finish(fig, png, dpi=100):
    """Write the figure as PNG (when `png` is given) and return it."""
    if png:
        fig.savefig(png, dpi=dpi)
        print("pygadget2: wrote %s" % png)
    return fig


def shrinking_sphere_centre(pos, mass, shrink=0.8, min_particles=200):
    """Centre of the densest region (Power et al. 2003): centre of mass within a sphere shrunk
    step by step around the previous centre."""
    centre = np.average(pos, axis=0, weights=mass)
    radius = np.max(np.linalg.norm(pos - centre, axis=1))
    inside = np.ones(len(pos), dtype=bool)
    while inside.sum() > min_particles:
        radius *= shrink
        inside = np.linalg.norm(pos - centre, axis=1) < radius
        if inside.sum() < min_particles:
            break
        centre = np.average(pos[inside], axis=0, weights=mass[inside])
    return centre


def find_centre(pos, mass, how):
    """`how`: "density" (shrinking spheres), "com" (centre of mass), "origin", or "x,y,z"."""
    if how == "density":
        return shrinking_sphere_centre(pos, mass)
    if how == "com":
        return np.average(pos, axis=0, weights=mass)
    if how == "origin":
        return np.zeros(3)
    try:
        values = [float(v) for v in how.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ValueError("centre %r is not density, com, origin or x,y,z" % how)
    return np.array(values)


def warn(text):
    sys.stderr.write("pygadget2: %s\n" % text)
