"""`pygadget2-plot-power SNAPSHOT -o power.png`: the power spectrum of a periodic snapshot measured
by :mod:`pygadget2.tools.ics.powerspec` (CIC, window deconvolved).

The Poisson shot-noise level and k_Nyquist / 2 are marked, and optionally the linear spectrum it should follow
(--linear: Eisenstein & Hu at the snapshot's redshift with the header's Omega0, OmegaLambda,
HubbleParam and --omega-baryon / --sigma8 / --primordial-index), then with a second panel of
the ratio measured / linear.  Axes in h/Mpc and (Mpc/h)^3 for lengths in kpc/h (--no-mpc: the
file's own units).
"""

import argparse

import numpy as np

from ..ics import powerspec, spectrum
from ..ics.common import positive
from . import common


def linear_reference(snap, omega_baryon=0.04, sigma8=0.9, primordial_index=1.0, kind="eh",
                     unit_length_in_cm=3.085678e21):
    """P(k) at the snapshot's time for its header cosmology (k, P in the file's units)."""
    h = snap.header
    omega0, omega_lambda, hubble = float(h["Omega0"]), float(h["OmegaLambda"]), float(h["HubbleParam"])
    if omega0 <= 0 or hubble <= 0:
        raise ValueError("the header has no cosmology (Omega0 %g, HubbleParam %g): --linear needs one" % (omega0, hubble))
    power = spectrum.LinearSpectrum(kind, omega0, omega_baryon, hubble, sigma8, primordial_index)
    growth = spectrum.Cosmology(omega0, omega_lambda, hubble).growth(float(h["time"]))
    return lambda k: power.in_units(k, unit_length_in_cm, growth)


def plot_power(snapshot, png=None, box=None, ngrid=64, types=None, linear=False, omega_baryon=0.04, sigma8=0.9,
               primordial_index=1.0, mpc=True):
    """Figure of the measured P(k) (and the linear reference and ratio); returns it."""
    plt = common.pyplot()
    ps, snap = powerspec.snapshot_power(snapshot, types, box, ngrid)
    kf, pf = (1000.0, 1e-9) if mpc else (1.0, 1.0)
    reference = linear_reference(snap, omega_baryon, sigma8, primordial_index) if linear else None
    fig, axes = plt.subplots(2 if linear else 1, 1, figsize=(7, 7 if linear else 4.5), sharex=True, squeeze=False)
    ax = axes[0, 0]
    ax.loglog(ps.k * kf, ps.power * pf, "o-", ms=3, color="tab:blue", label="measured (CIC, deconvolved)")
    ax.axhline(ps.shot_noise * pf, color="gray", ls=":", label="Poisson shot noise V/N (not subtracted)")
    ax.axvline(0.5 * ps.k_nyquist * kf, color="gray", ls="--", lw=0.8, label="k_Nyquist / 2")
    if linear:
        kk = np.geomspace(ps.k[0], ps.k[-1], 200)
        ax.loglog(kk * kf, reference(kk) * pf, "k-", lw=1, label="linear (Eisenstein & Hu), z = %.3g"
                  % float(snap.header["redshift"]))
        ratio = axes[1, 0]
        ratio.semilogx(ps.k * kf, ps.power / reference(ps.k), "o-", ms=3, color="tab:blue")
        ratio.axhline(1.0, color="k", lw=0.8)
        ratio.fill_between(ps.k * kf, 1 - np.sqrt(2.0 / ps.modes), 1 + np.sqrt(2.0 / ps.modes), color="gray",
                           alpha=0.3, label="cosmic variance sqrt(2 / modes)")
        ratio.set_yscale("log")
        ratio.set_ylabel("measured / linear")
        ratio.set_xlabel("k [%s]" % ("h/Mpc" if mpc else "1/length"))
        ratio.legend(fontsize="small")
    else:
        ax.set_xlabel("k [%s]" % ("h/Mpc" if mpc else "1/length"))
    ax.set_ylabel("P(k) [%s]" % ("(Mpc/h)^3" if mpc else "length^3"))
    ax.set_title("%s  a = %g  ngrid %d" % (snapshot, snap.time, ngrid), fontsize="small")
    ax.legend(fontsize="small")
    fig.tight_layout()
    return common.finish(fig, png)


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-plot-power", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("snapshot", help="snapshot or IC file of a periodic box")
    parser.add_argument("--output", "-o", default="power.png", help="PNG file (default power.png)")
    parser.add_argument("--box", type=positive, default=None, help="BoxSize (default: the header's)")
    parser.add_argument("--ngrid", type=int, default=64)
    parser.add_argument("--types", type=powerspec.parse_types, default=None)
    parser.add_argument("--linear", action="store_true", help="add the linear spectrum and the ratio panel")
    parser.add_argument("--omega-baryon", type=float, default=0.04)
    parser.add_argument("--sigma8", type=positive, default=0.9)
    parser.add_argument("--primordial-index", type=float, default=1.0)
    parser.add_argument("--no-mpc", action="store_true", help="axes in the file's units instead of h/Mpc")
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        plot_power(args.snapshot, args.output, args.box, args.ngrid, args.types, args.linear, args.omega_baryon,
                   args.sigma8, args.primordial_index, not args.no_mpc)
    except (ValueError, OSError, ImportError) as exc:
        parser.exit(1, "%s: error: %s\n" % (parser.prog, exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
