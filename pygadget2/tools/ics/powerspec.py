"""`pygadget2-powerspec SNAPSHOT`: the matter power spectrum P(k) of a periodic snapshot or IC file
(any GADGET-2 format, any particle types), the measurement N-GenIC's users and GADGET-2's
cosmological examples (`lcdm_gas`) are checked with.

Method: the particles' mass (or number, `--weights number`) is assigned to an ngrid^3 mesh with
cloud-in-cell (CIC), delta = rho / <rho> - 1 is Fourier transformed (numpy/scipy FFT), every
mode is divided by the CIC window W(k) = prod_i sinc^2(k_i H / 2) (H = mesh cell; no
deconvolution with `--no-deconvolve`), and |delta_k|^2 V is averaged in spherical shells of
width one fundamental mode k_F = 2 pi / BoxSize (or `--log-bins` bins per decade), up to the
mesh's Nyquist wavenumber k_N = pi ngrid / BoxSize.

Shot noise: the Poisson value P_shot = V / N_eff (N_eff = (sum m)^2 / sum m^2) is printed and
written in the header of the output, but NOT subtracted unless `--subtract-shot-noise`: it is
right for randomly placed particles (an evolved snapshot at small scales), wrong for ICs on a
grid or glass, which have far less than Poisson noise.  Trust the result up to about k_N / 2
(aliasing near k_N).

Units: k in 1/(internal length) (h/kpc by default; multiply by 1000 for h/Mpc), P in internal
length^3 ((kpc/h)^3; divide by 1e9 for (Mpc/h)^3); `--mpc` writes h/Mpc and (Mpc/h)^3 for
lengths in kpc/h.  BoxSize from the header, or `--box` (GADGET-2's lcdm_gas ICs have 0 there).

Output (stdout or `--output FILE`): '#' comment lines, then columns k, P(k), Delta^2(k) =
k^3 P / (2 pi^2), number of modes in the shell.
"""

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from . import common
from .cosmobox import fft, wavenumbers


@dataclass
class PowerSpectrum:
    k: np.ndarray  # mean |k| of the modes in each shell
    power: np.ndarray
    modes: np.ndarray
    box: float
    ngrid: int
    shot_noise: float
    shot_noise_subtracted: bool

    @property
    def delta2(self):
        return self.k ** 3 * self.power / (2.0 * np.pi ** 2)

    @property
    def k_nyquist(self):
        return np.pi * self.ngrid / self.box

    @property
    def k_fundamental(self):
        return 2.0 * np.pi / self.box


def cic_assign(pos, weights, box, ngrid):
    """Mesh of the weights assigned with cloud-in-cell (periodic), shape ngrid^3, axes x, y, z."""
    u = np.asarray(pos, np.float64) / box * ngrid
    i0 = np.floor(u).astype(np.int64)
    w1 = u - i0
    w0 = 1.0 - w1
    i0 %= ngrid
    i1 = (i0 + 1) % ngrid
    mesh = np.zeros(ngrid ** 3)
    for ix, wx in ((i0[:, 0], w0[:, 0]), (i1[:, 0], w1[:, 0])):
        for iy, wy in ((i0[:, 1], w0[:, 1]), (i1[:, 1], w1[:, 1])):
            for iz, wz in ((i0[:, 2], w0[:, 2]), (i1[:, 2], w1[:, 2])):
                flat = (ix * ngrid + iy) * ngrid + iz
                mesh += np.bincount(flat, weights * wx * wy * wz, ngrid ** 3)
    return mesh.reshape(ngrid, ngrid, ngrid)


def cic_window(ngrid, box):
    kx, ky, kz = wavenumbers(ngrid, box)
    half_cell = 0.5 * box / ngrid
    return (np.sinc(kx * half_cell / np.pi) * np.sinc(ky * half_cell / np.pi) * np.sinc(kz * half_cell / np.pi)) ** 2


def measure_power(pos, weights, box, ngrid=64, deconvolve=True, subtract_shot_noise=False, log_bins=None):
    """P(k) of the particles at `pos` (in [0, box), wrapped if outside) with `weights` (masses)."""
    pos = np.asarray(pos, np.float64) % box
    weights = np.asarray(weights, np.float64)
    mesh = cic_assign(pos, weights, box, ngrid)
    delta = mesh / mesh.mean() - 1.0
    delta_k = fft.rfftn(delta) / ngrid ** 3  # continuous convention: delta_k / V
    if deconvolve:
        delta_k = delta_k / cic_window(ngrid, box)
    power_modes = np.abs(delta_k) ** 2 * box ** 3
    kx, ky, kz = wavenumbers(ngrid, box)
    kk = np.sqrt(kx * kx + ky * ky + kz * kz)
    # rfftn stores half the modes: the kz = 0 and (even n) Nyquist planes once, the others twice
    count = np.full(kk.shape, 2.0)
    count[:, :, 0] = 1.0
    if ngrid % 2 == 0:
        count[:, :, -1] = 1.0
    k_fund, k_nyq = 2.0 * np.pi / box, np.pi * ngrid / box
    if log_bins:
        edges = 10.0 ** np.arange(np.log10(k_fund), np.log10(k_nyq) + 1e-9, 1.0 / log_bins)
        shell = np.digitize(kk, edges) - 1
        nbins = len(edges) - 1
    else:
        shell = np.rint(kk / k_fund).astype(np.int64) - 1  # shell i: |k| in [(i+0.5), (i+1.5)) k_F
        nbins = int(k_nyq / k_fund)
    use = (shell >= 0) & (shell < nbins) & (kk > 0) & (kk <= k_nyq)
    s, c = shell[use], count[use]
    modes = np.bincount(s, c, nbins)
    ksum = np.bincount(s, c * kk[use], nbins)
    psum = np.bincount(s, c * power_modes[use], nbins)
    keep = modes > 0
    k = ksum[keep] / modes[keep]
    power = psum[keep] / modes[keep]
    shot = box ** 3 * np.sum(weights ** 2) / np.sum(weights) ** 2
    if subtract_shot_noise:
        power = power - shot
    return PowerSpectrum(k, power, modes[keep], box, ngrid, shot, subtract_shot_noise)


def snapshot_power(path, types=None, box=None, ngrid=64, weights="mass", **kwargs):
    """:func:`measure_power` of a snapshot's particles of `types` (default all)."""
    components, snap = common.read_components(path)
    box = float(box or snap.header["BoxSize"])
    if box <= 0:
        raise ValueError("'%s' has BoxSize 0 in its header: give the box size (--box)" % path)
    chosen = [c for c in components if types is None or c.ptype in types]
    if not chosen:
        raise ValueError("'%s' has no particles of type(s) %s" % (path, types))
    pos = np.concatenate([c.pos for c in chosen])
    w = np.concatenate([c.mass if weights == "mass" else np.ones(c.n) for c in chosen])
    return measure_power(pos, w, box, ngrid, **kwargs), snap


def format_spectrum(ps, source, snap_time=None, mpc=False):
    kf, pf = (1000.0, 1e-9) if mpc else (1.0, 1.0)
    unit_k, unit_p = ("h/Mpc", "(Mpc/h)^3") if mpc else ("1/length", "length^3")
    lines = ["# power spectrum of %s" % source,
             "# BoxSize %.8g  ngrid %d  k_fundamental %.6g  k_nyquist %.6g (%s)%s" % (
                 ps.box, ps.ngrid, ps.k_fundamental * kf, ps.k_nyquist * kf, unit_k,
                 "" if snap_time is None else "  time %.6g" % snap_time),
             "# CIC assignment, CIC window deconvolved; Poisson shot noise %.6g %s %s" % (
                 ps.shot_noise * pf, unit_p, "subtracted" if ps.shot_noise_subtracted else "(not subtracted)"),
             "# k [%s]  P(k) [%s]  Delta^2(k)  modes" % (unit_k, unit_p)]
    for k, p, d2, m in zip(ps.k, ps.power, ps.delta2, ps.modes):
        lines.append("%.6e %.6e %.6e %d" % (k * kf, p * pf, d2, m))
    return "\n".join(lines) + "\n"


def read_spectrum_file(path):
    """(k, P, Delta^2, modes) columns of a file written by this tool."""
    table = np.loadtxt(path, comments="#", ndmin=2)
    return table[:, 0], table[:, 1], table[:, 2], table[:, 3]


def parse_types(text):
    if text is None:
        return None
    try:
        types = sorted({int(t) for t in text.split(",")})
    except ValueError:
        raise argparse.ArgumentTypeError("types are integers 0..5 separated by commas, not %r" % text) from None
    if any(not 0 <= t <= 5 for t in types):
        raise argparse.ArgumentTypeError("particle types are 0..5, not %r" % text)
    return types


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-powerspec", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("snapshot", help="snapshot or IC file (file, set member or base name)")
    parser.add_argument("--box", type=common.positive, default=None, help="BoxSize (default: the header's)")
    parser.add_argument("--ngrid", type=int, default=64, help="mesh cells per dimension (default 64)")
    parser.add_argument("--types", type=parse_types, default=None, help="particle types, e.g. 0,1 (default all)")
    parser.add_argument("--weights", choices=("mass", "number"), default="mass")
    parser.add_argument("--log-bins", type=int, default=None, help="bins per decade instead of k_F-wide shells")
    parser.add_argument("--no-deconvolve", action="store_true", help="keep the CIC window in P(k)")
    parser.add_argument("--subtract-shot-noise", action="store_true", help="subtract V / N_eff")
    parser.add_argument("--mpc", action="store_true", help="write k in h/Mpc and P in (Mpc/h)^3 (lengths in kpc/h)")
    parser.add_argument("--output", "-o", help="write to this file instead of stdout")
    return parser


def main(argv=None):
    parser = build_parser()

    def body(args):
        if args.ngrid < 4:
            raise ValueError("--ngrid must be >= 4")
        ps, snap = snapshot_power(args.snapshot, args.types, args.box, args.ngrid, args.weights,
                                  deconvolve=not args.no_deconvolve, subtract_shot_noise=args.subtract_shot_noise,
                                  log_bins=args.log_bins)
        text = format_spectrum(ps, args.snapshot, snap.time, args.mpc)
        if args.output:
            with open(args.output, "w") as fh:
                fh.write(text)
            print("pygadget2: wrote %s (%d k bins)" % (args.output, len(ps.k)))
        else:
            sys.stdout.write(text)

    return common.run_main(body, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
