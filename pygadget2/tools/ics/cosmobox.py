"""`pygadget2-ic-cosmo`: a periodic cosmological box by the Zel'dovich approximation, as N-GenIC
makes them for GADGET-2 (its `main.c` displacement fields, `power.c` spectra; GADGET-2's
`lcdm_gas` example ICs are of this kind).

A Gaussian random density field with the linear spectrum P(k) (Eisenstein & Hu 1998 with or
without baryon wiggles, or a tabulated file; sigma8 at z = 0) grown to the starting redshift
with D(a) is made on an n^3 mesh (white noise, numpy FFTs, modes on the Nyquist planes set to
zero); the displacement field Psi(k) = i k / k^2 delta(k) moves the particles from a cubic grid
(n^3 particles per species) or from a glass file (tiled --glass-tiles times per dimension, the
field read off the mesh by cloud-in-cell interpolation):

    x = q + Psi(q)                   comoving, periodic in [0, BoxSize)
    v = sqrt(a) H(a) f(a) Psi(q)     GADGET's velocity variable: peculiar velocity / sqrt(a)

With --gas every point carries a gas particle (type 0) and a dark-matter particle (type 1) of
masses OmegaBaryon/Omega0 and 1 - OmegaBaryon/Omega0 of the point's mass, shifted apart by half
a grid cell on each axis about their common centre of mass, the gas with u from
--gas-temperature (GADGET-2's InitGasTemp convention).  Without it all matter is type 1.
Masses go into the header mass table; the header gets time = a, redshift, BoxSize, Omega0,
OmegaLambda, HubbleParam.  Lengths in kpc/h by default (so H0 = 0.1 km/s per kpc/h).
"""

import argparse

import numpy as np

from . import common, spectrum

try:  # scipy's FFTs are faster and take several threads; numpy's are the fallback
    from scipy import fft
except ImportError:  # pragma: no cover - scipy absent
    fft = np.fft


def wavenumbers(n, box):
    """(kx, ky, kz) broadcastable arrays of the rfftn layout of an n^3 mesh of side `box`."""
    k = 2.0 * np.pi / box * np.fft.fftfreq(n, 1.0 / n)
    kz = 2.0 * np.pi / box * np.arange(n // 2 + 1)
    return k[:, None, None], k[None, :, None], kz[None, None, :]


def nyquist_mask(n):
    """True for modes with a component on a Nyquist plane (n even), which are set to zero."""
    idx = np.fft.fftfreq(n, 1.0 / n)
    mask = np.zeros((n, n, n // 2 + 1), dtype=bool)
    if n % 2 == 0:
        nyq = -n // 2
        mask |= (idx == nyq)[:, None, None]
        mask |= (idx == nyq)[None, :, None]
        mask[:, :, -1] = True
    return mask


def gaussian_field_k(n, box, power_of_k, rng):
    """delta(k) (unnormalised DFT of the density contrast on the mesh) with <|delta_k|^2> =
    n^6 P(k) / box^3; `power_of_k` takes k in 1/box-units."""
    white = rng.standard_normal((n, n, n))
    delta_k = fft.rfftn(white)
    kx, ky, kz = wavenumbers(n, box)
    kk = np.sqrt(kx * kx + ky * ky + kz * kz)
    amplitude = np.zeros_like(kk)
    nonzero = kk > 0
    amplitude[nonzero] = np.sqrt(power_of_k(kk[nonzero]) * n ** 3 / box ** 3)
    amplitude[nyquist_mask(n)] = 0.0
    return delta_k * amplitude


def displacement_fields(delta_k, n, box):
    """The three components Psi_i(x) on the mesh (real arrays n^3), div Psi = -delta."""
    kx, ky, kz = wavenumbers(n, box)
    k2 = kx * kx + ky * ky + kz * kz
    k2[0, 0, 0] = 1.0
    fields = []
    for ki in (kx, ky, kz):
        fields.append(fft.irfftn(1j * ki / k2 * delta_k, s=(n, n, n)))
    return fields


def cic_interpolate(field, pos, box):
    """Trilinear (cloud-in-cell) value of a periodic mesh field at positions in [0, box)."""
    n = field.shape[0]
    u = pos / box * n
    i0 = np.floor(u).astype(np.int64)
    w1 = u - i0
    w0 = 1.0 - w1
    i0 %= n
    i1 = (i0 + 1) % n
    out = np.zeros(len(pos))
    for dx, wx in ((i0[:, 0], w0[:, 0]), (i1[:, 0], w1[:, 0])):
        for dy, wy in ((i0[:, 1], w0[:, 1]), (i1[:, 1], w1[:, 1])):
            for dz, wz in ((i0[:, 2], w0[:, 2]), (i1[:, 2], w1[:, 2])):
                out += wx * wy * wz * field[dx, dy, dz]
    return out


def grid_points(n, box):
    """Cell corners q = (i, j, k) box/n, x fastest."""
    axis = np.arange(n) * (box / n)
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def glass_points(path, tiles, box):
    """Positions of a glass file (all types), tiled `tiles` times per dimension onto the box."""
    components, snap = common.read_components(path)
    glass_box = float(snap.header["BoxSize"])
    if glass_box <= 0:
        raise ValueError("glass file '%s' has BoxSize 0 in its header" % path)
    unit = np.concatenate([c.pos for c in components]) / glass_box % 1.0
    shifts = np.stack(np.meshgrid(*[np.arange(tiles)] * 3, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    return ((unit[None, :, :] + shifts) / tiles).reshape(-1, 3) * box


class ZeldovichBox:
    """The box's parameters and its realisation (:meth:`components`)."""

    def __init__(self, n=32, box=50000.0, redshift=10.0, cosmology=None, power=None, units=common.Units(),
                 omega_baryon=0.04, gas=False, gas_temperature=1000.0, seed=42, glass=None, glass_tiles=1,
                 nmesh=None):
        self.n, self.box, self.redshift = n, box, redshift
        self.cosmology = cosmology or spectrum.Cosmology()
        self.power = power or spectrum.LinearSpectrum(omega0=self.cosmology.omega0, omega_baryon=omega_baryon,
                                                      hubble_param=self.cosmology.hubble_param)
        self.units, self.omega_baryon, self.gas = units, omega_baryon, gas
        self.gas_temperature, self.seed = gas_temperature, seed
        self.glass, self.glass_tiles = glass, glass_tiles
        self.nmesh = nmesh or (n if glass is None else 2 * n)
        if gas and not 0 < omega_baryon < self.cosmology.omega0:
            raise ValueError("--gas needs 0 < OmegaBaryon < Omega0")

    @property
    def scale_factor(self):
        return 1.0 / (1.0 + self.redshift)

    def input_power(self, k):
        """The linear P(k) at the starting redshift, k in 1/internal length."""
        growth = self.cosmology.growth(self.scale_factor)
        return self.power.in_units(k, self.units.length_in_cm, growth)

    def total_mass(self):
        rho_crit = 3.0 * self.units.hubble ** 2 / (8.0 * np.pi * self.units.G)
        return self.cosmology.omega0 * rho_crit * self.box ** 3

    def velocity_factor(self):
        """v = factor * Psi: sqrt(a) H(a) f(a) (GADGET's velocity variable)."""
        a = self.scale_factor
        hubble_a = self.units.hubble * self.cosmology.efunc(a)
        return np.sqrt(a) * hubble_a * self.cosmology.growth_rate(a)

    def displacements(self, q):
        rng = np.random.default_rng(self.seed)
        delta_k = gaussian_field_k(self.nmesh, self.box, self.input_power, rng)
        fields = displacement_fields(delta_k, self.nmesh, self.box)
        if self.glass is None and self.nmesh == self.n:
            return np.stack([f.ravel(order="F") for f in fields], axis=1)  # grid point = mesh point
        return np.stack([cic_interpolate(f, q, self.box) for f in fields], axis=1)

    def points(self):
        if self.glass is None:
            return grid_points(self.n, self.box)
        return glass_points(self.glass, self.glass_tiles, self.box)

    def components(self):
        q = self.points()
        psi = self.displacements(q)
        vel = self.velocity_factor() * psi
        mass = self.total_mass() / len(q)
        if not self.gas:
            return [common.equal_mass_component(1, (q + psi) % self.box, vel, mass * len(q))]
        fb = self.omega_baryon / self.cosmology.omega0
        half_cell = 0.5 * self.box / round(len(q) ** (1.0 / 3.0))  # apart by half a cell per axis,
        gas_pos = (q + psi + half_cell * (1.0 - fb)) % self.box  # about the centre of mass
        dm_pos = (q + psi - half_cell * fb) % self.box
        u = np.full(len(q), float(common.u_from_temperature(self.gas_temperature, self.units)))
        return [common.equal_mass_component(0, gas_pos, vel, fb * mass * len(q), u),
                common.equal_mass_component(1, dm_pos, vel.copy(), (1.0 - fb) * mass * len(q))]

    def header(self):
        return common.HeaderInfo(time=self.scale_factor, redshift=self.redshift, box_size=self.box,
                                 omega0=self.cosmology.omega0, omega_lambda=self.cosmology.omega_lambda,
                                 hubble_param=self.cosmology.hubble_param)


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-ic-cosmo", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_output_arguments(parser, "ICs/cosmobox.dat")
    parser.add_argument("--n", type=int, default=32, help="particles per dimension and species (default 32)")
    parser.add_argument("--box", type=common.positive, default=50000.0, help="BoxSize (default 50000 = 50 Mpc/h)")
    parser.add_argument("--redshift", type=float, default=10.0, help="starting redshift (default 10)")
    parser.add_argument("--omega0", type=common.positive, default=0.3)
    parser.add_argument("--omega-lambda", type=float, default=0.7)
    parser.add_argument("--omega-baryon", type=float, default=0.04)
    parser.add_argument("--hubble-param", type=common.positive, default=0.7, help="h (default 0.7)")
    parser.add_argument("--sigma8", type=common.positive, default=0.9, help="sigma8 at z = 0 (default 0.9)")
    parser.add_argument("--primordial-index", type=float, default=1.0, help="n_s (default 1)")
    parser.add_argument("--spectrum", choices=("eh", "eh-nowiggle", "table"), default="eh",
                        help="Eisenstein & Hu with (default) or without wiggles, or --spectrum-file")
    parser.add_argument("--spectrum-file", help="tabulated spectrum (with --spectrum table)")
    parser.add_argument("--spectrum-file-layout", choices=("k-p", "ngenic"), default="k-p",
                        help="k [h/Mpc] and P [(Mpc/h)^3] (default), or N-GenIC's log10 k, log10 Delta^2")
    parser.add_argument("--gas", action="store_true", help="add a gas particle (type 0) to every point")
    parser.add_argument("--gas-temperature", type=float, default=1000.0,
                        help="initial gas temperature in K (default 1000; u as GADGET-2's InitGasTemp)")
    parser.add_argument("--glass", help="glass file (any GADGET snapshot with BoxSize) instead of the grid")
    parser.add_argument("--glass-tiles", type=int, default=1, help="glass copies per dimension (default 1)")
    parser.add_argument("--nmesh", type=int, default=None,
                        help="FFT mesh per dimension (default: n on a grid, 2n with a glass)")
    common.add_unit_arguments(parser, gravity=False)
    return parser


def box_from_args(args):
    if args.n < 2:
        raise ValueError("--n must be >= 2")
    if args.spectrum == "table" and not args.spectrum_file:
        raise ValueError("--spectrum table needs --spectrum-file")
    table = spectrum.read_table(args.spectrum_file, args.spectrum_file_layout) if args.spectrum == "table" else None
    power = spectrum.LinearSpectrum(args.spectrum, args.omega0, args.omega_baryon, args.hubble_param, args.sigma8,
                                    args.primordial_index, table)
    cosmology = spectrum.Cosmology(args.omega0, args.omega_lambda, args.hubble_param)
    return ZeldovichBox(args.n, args.box, args.redshift, cosmology, power, common.units_from_args(args),
                        args.omega_baryon, args.gas, args.gas_temperature, args.seed, args.glass,
                        args.glass_tiles, args.nmesh)


def main(argv=None):
    parser = build_parser()

    def body(args):
        box = box_from_args(args)
        common.write_from_args(args, box.components(), box.header())

    return common.run_main(body, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
