"""`pygadget2-ic-disk`: an isolated disk galaxy near equilibrium, as MakeDiskGalaxy (Springel, Di
Matteo & Hernquist 2005; Springel & White 1999) makes the ICs of GADGET-2's `galaxy` example.

Components (GADGET types): dark halo 1, stellar disk 2, bulge 3 (optional), gas disk 0 (optional).

* Halo: Hernquist sphere of mass M200 (1 - md - mb) with the inner density of an NFW halo of
  concentration c: a = r_s sqrt(2 [ln(1+c) - c/(1+c)]), r_s = r200 / c, where
  r200 = V200 / (10 H0) and M200 = V200^3 / (10 G H0).
* Disk: exponential in R, sech^2 in z (its force from the Hankel integral of the thick disk): rho = Sigma(R) / (2 z0) sech^2(z / z0),
  Sigma = Md / (2 pi Rd^2) exp(-R/Rd), Md = md M200, z0 = --disk-height x Rd; a fraction
  --gas-fraction of Md is a gas disk of the same shape at --gas-temperature.  Rd is given or, as
  in MakeDiskGalaxy, from the spin parameter (Mo, Mao & White 1998):
  Rd = lambda r200 (jd/md) / sqrt(2 f_c) f_R, with f_R iterated on the rotation curve.
* Bulge: Hernquist sphere of mass mb M200, scale --bulge-size x Rd.

Velocities: halo and bulge isotropic Gaussians with the dispersion of the spherical Jeans
equation in the total (spherically averaged) mass, capped at 0.95 of the escape speed.  Disk
(epicyclic approximation): sigma_z^2 from the vertical Jeans equation (disk self-gravity of
the isothermal sheet, pi G Sigma z0, plus the vertical pull of halo and bulge); sigma_R from
the Toomre parameter, sigma_R = Q 3.36 G Sigma_stars / kappa (or sigma_R^2 = f sigma_z^2 with
--radial-dispersion-factor, MakeDiskGalaxy's choice); sigma_phi^2 = sigma_R^2 kappa^2/(4 Omega^2);
mean rotation from the asymmetric drift,
v_phi^2 = v_c^2(R, z) + sigma_R^2 (1 - kappa^2/(4 Omega^2) + dln(Sigma sigma_R^2)/dlnR), with
v_c^2(R, z) = R F_R at the particle's height (kappa, Omega from the mid-plane rotation curve).
Gas rotates with v_c^2 - c_s^2 R/Rd (c_s^2 = (gamma-1) u) and has no dispersion.

Units: GADGET-2's defaults (kpc/h, 1e10 Msun/h, km/s; H0 = 0.1).  The galaxy is centred, at rest,
with its spin along +z.  Equal masses per component go into the header mass table.
"""

import argparse
from dataclasses import dataclass

import numpy as np

from . import common
from . import profiles as prof

TOOMRE_STARS = 3.36


def nfw_fc(c):
    """Mo, Mao & White's f_c: the energy of an NFW halo relative to a singular isothermal one."""
    return c / 2.0 * (1.0 - 1.0 / (1.0 + c) ** 2 - 2.0 * np.log(1.0 + c) / (1.0 + c)) / (c / (1.0 + c) - np.log(1.0 + c)) ** 2


@dataclass
class DiskGalaxyParameters:
    v200: float = 160.0
    concentration: float = 10.0
    spin: float = 0.033
    disk_mass_fraction: float = 0.041
    bulge_mass_fraction: float = 0.0
    disk_spin_fraction: float = None  # jd; default md
    disk_scale_length: float = None  # Rd; default from the spin
    disk_height: float = 0.2  # z0 / Rd
    bulge_size: float = 0.2  # a_bulge / Rd
    gas_fraction: float = 0.0
    gas_temperature: float = 1.0e4
    toomre_q: float = 1.5
    radial_dispersion_factor: float = None  # sigma_R^2 / sigma_z^2; overrides Q when given
    halo_cutoff: float = 10.0  # halo truncation radius / r200 (0: none)
    n_halo: int = 20000
    n_disk: int = 10000
    n_bulge: int = 0
    n_gas: int = 0
    seed: int = 42


class DiskGalaxy:
    """The mass model (scales, rotation curve, dispersions) and its particle realisation."""

    def __init__(self, params=DiskGalaxyParameters(), units=common.Units()):
        self.p, self.units = params, units
        self.G = units.G
        self._check()
        h0 = units.hubble
        self.r200 = params.v200 / (10.0 * h0)
        self.m200 = params.v200 ** 3 / (10.0 * self.G * h0)
        self.m_disk_total = params.disk_mass_fraction * self.m200
        self.m_gas = params.gas_fraction * self.m_disk_total
        self.m_stars = self.m_disk_total - self.m_gas
        self.m_bulge = params.bulge_mass_fraction * self.m200
        self.m_halo = self.m200 - self.m_disk_total - self.m_bulge
        self.a_halo = prof.hernquist_scale_from_nfw(self.r200, params.concentration)
        self.halo_rmax = params.halo_cutoff * self.r200 if params.halo_cutoff else None
        self.rd = params.disk_scale_length or self.scale_length_from_spin()
        self.z0 = params.disk_height * self.rd
        self.a_bulge = params.bulge_size * self.rd
        self.r_grid = np.geomspace(1e-4 * self.rd, 1e3 * self.r200, 6000)
        self._disk_force_table()
        self._disk_grid()

    def _check(self):
        p = self.p
        if not 0 <= p.disk_mass_fraction < 1 or not 0 <= p.bulge_mass_fraction < 1 \
                or p.disk_mass_fraction + p.bulge_mass_fraction >= 1:
            raise ValueError("disk and bulge mass fractions must be >= 0 with md + mb < 1")
        if not 0 <= p.gas_fraction <= 1:
            raise ValueError("--gas-fraction must be in [0, 1]")
        for name, n, mass in (("disk", p.n_disk, p.disk_mass_fraction * (1 - p.gas_fraction)),
                              ("bulge", p.n_bulge, p.bulge_mass_fraction),
                              ("gas", p.n_gas, p.disk_mass_fraction * p.gas_fraction)):
            if mass > 0 and n <= 0:
                raise ValueError("the %s has mass but --n-%s is 0" % (name, name))
        if p.n_halo <= 0:
            raise ValueError("--n-halo must be > 0")
        if p.toomre_q is not None and p.toomre_q <= 0:
            raise ValueError("--toomre-q must be > 0")

    # --- the mass model ----------------------------------------------------------------
    def halo_mass(self, r):
        """Mass of the halo within r: Hernquist, truncated at halo_rmax, total m_halo."""
        return prof.truncated_hernquist_mass(r, self.m_halo, self.a_halo, self.halo_rmax)

    def halo_density(self, r):
        return prof.truncated_hernquist_density(r, self.m_halo, self.a_halo, self.halo_rmax)

    def halo_bulge_mass(self, r):
        return self.halo_mass(r) + \
            (prof.hernquist_mass(r, self.m_bulge, self.a_bulge) if self.m_bulge > 0 else 0.0)

    def spherical_mass(self, r):
        """Total mass within radius r, the disk counted as if spherical (for the Jeans equation)."""
        return self.halo_bulge_mass(r) + prof.exponential_disk_mass(r, self.m_disk_total, self.rd)

    def thin_circular_velocity2(self, R, rd=None):
        """v_c^2 in the plane with a razor-thin disk (Mo, Mao & White's rotation curve for the spin)."""
        R = np.maximum(np.asarray(R, np.float64), 1e-12)
        disk = prof.exponential_disk_vc2(R, self.m_disk_total, rd or self.rd, self.G) if self.m_disk_total > 0 else 0.0
        return self.G * self.halo_bulge_mass(R) / R + disk

    def _disk_force_table(self):
        """R F_R of the thick disk (stars + gas) on a (log R, z / z0) grid."""
        self._table_lnR = np.linspace(np.log(1e-3 * self.rd), np.log(20.0 * self.rd), 100)
        self._table_zeta = np.linspace(0.0, 8.0, 17)
        if self.m_disk_total > 0:
            self._table_disk = prof.thick_exponential_disk_vc2(np.exp(self._table_lnR), self._table_zeta * self.z0,
                                                               self.m_disk_total, self.rd, self.z0, self.G)
        else:
            self._table_disk = np.zeros((len(self._table_lnR), len(self._table_zeta)))

    def circular_velocity2(self, R, z=0.0):
        """R times the radial force at (R, z): spheres + the thick exponential disk (stars and gas);
        z = 0 (default): the rotation curve in the plane."""
        R = np.maximum(np.asarray(R, np.float64), 1e-12)
        z = np.abs(np.broadcast_to(np.asarray(z, np.float64), R.shape))
        r = np.sqrt(R * R + z * z)
        spheres = self.G * self.halo_bulge_mass(r) * R * R / r ** 3
        lnR = np.clip(np.log(R), self._table_lnR[0], self._table_lnR[-1])
        disk = _bilinear(self._table_disk, self._table_lnR, self._table_zeta, lnR,
                         np.clip(z / self.z0, 0.0, self._table_zeta[-1]))
        thin = prof.exponential_disk_vc2(R, self.m_disk_total, self.rd, self.G) if self.m_disk_total > 0 else 0.0
        return spheres + np.where(np.log(R) > self._table_lnR[-1], thin, disk)

    def scale_length_from_spin(self):
        p = self.p
        if p.disk_mass_fraction <= 0:
            raise ValueError("without a disk give --disk-scale-length")
        jd = p.disk_spin_fraction or p.disk_mass_fraction
        base = p.spin * self.r200 * (jd / p.disk_mass_fraction) / np.sqrt(2.0 * nfw_fc(p.concentration))
        u = np.linspace(1e-4, 30.0, 3000)
        rd = base
        for _ in range(100):
            self.a_bulge = p.bulge_size * rd  # the bulge scales with the disk
            vc = np.sqrt(self.thin_circular_velocity2(u * rd, rd))
            f_r = 2.0 / np.trapezoid(np.exp(-u) * u * u * vc / p.v200, u)
            new = base * f_r
            if abs(new - rd) < 1e-10 * rd:
                break
            rd = new
        return rd

    def _disk_grid(self):
        """Rotation curve, kappa, Omega and the disk's radial dispersion on a radial grid."""
        R = np.geomspace(1e-3 * self.rd, 60.0 * self.rd, 3000)
        vc2 = self.circular_velocity2(R)
        dvc2 = np.gradient(vc2, R)
        self._R = R
        self._vc2 = vc2
        self._omega2 = vc2 / R ** 2
        self._kappa2 = dvc2 / R + 2.0 * vc2 / R ** 2
        self._sigma_r2 = self._radial_dispersion2(R)
        sigma_sq = self.surface_density(R, self.m_stars) * self._sigma_r2
        with np.errstate(divide="ignore", invalid="ignore"):
            dln = np.gradient(np.log(np.maximum(sigma_sq, 1e-300)), np.log(R))
        self._drift = self._sigma_r2 * (1.0 - self._kappa2 / (4.0 * self._omega2) + dln)
        self._vphi2 = np.maximum(vc2 + self._drift, 0.0)

    def surface_density(self, R, mass):
        return mass / (2.0 * np.pi * self.rd ** 2) * np.exp(-np.asarray(R) / self.rd)

    def _radial_dispersion2(self, R):
        if self.p.radial_dispersion_factor is not None:
            return self.p.radial_dispersion_factor * self.vertical_dispersion2(R, np.zeros_like(R))
        kappa = np.sqrt(np.maximum(self.kappa2(R), 0.0))
        return (self.p.toomre_q * TOOMRE_STARS * self.G * self.surface_density(R, self.m_stars) / kappa) ** 2

    def kappa2(self, R):
        """kappa^2 at R (from the tabulated rotation curve)."""
        return np.interp(np.log(R), np.log(self._R), self._kappa2)

    def kappa(self, R):
        return np.sqrt(np.maximum(self.kappa2(R), 0.0))

    def vertical_dispersion2(self, R, z):
        """sigma_z^2(R, z): the isothermal sheet's pi G Sigma z0 plus the halo's and bulge's
        contribution to the vertical Jeans integral."""
        R = np.asarray(R, np.float64)
        z = np.abs(np.asarray(z, np.float64))
        sheet = np.pi * self.G * self.surface_density(R, self.m_disk_total) * self.z0
        zeta = np.linspace(0.0, 30.0, 600)
        lnR = np.log(self._R)
        rr = np.sqrt(self._R[:, None] ** 2 + (zeta[None, :] * self.z0) ** 2)
        pull = self.G * self.halo_bulge_mass(rr) * zeta[None, :] * self.z0 / rr ** 3
        weight = 1.0 / np.cosh(zeta) ** 2
        integrand = weight[None, :] * pull * self.z0
        steps = 0.5 * (integrand[:, 1:] + integrand[:, :-1]) * np.diff(zeta)[None, :]
        outer = np.concatenate([np.cumsum(steps[:, ::-1], axis=1)[:, ::-1], np.zeros((len(lnR), 1))], axis=1)
        table = outer / weight[None, :]
        return sheet + _bilinear(table, lnR, zeta, np.log(np.clip(R, self._R[0], self._R[-1])),
                                 np.clip(z / self.z0, 0.0, zeta[-1]))

    def mean_rotation(self, R, z=0.0):
        """Mean azimuthal velocity of the stars at (R, z): v_c^2(R, z) plus the asymmetric drift."""
        drift = np.interp(np.log(R), np.log(self._R), self._drift)
        return np.sqrt(np.maximum(self.circular_velocity2(R, z) + drift, 0.0))

    def radial_dispersion(self, R):
        return np.sqrt(np.interp(np.log(R), np.log(self._R), self._sigma_r2))

    def omega2(self, R):
        return np.interp(np.log(R), np.log(self._R), self._omega2)

    # --- particles ---------------------------------------------------------------------
    def _spheroid(self, ptype, n, mass, a, rng, r_max=None):
        r = prof.hernquist_radii(n, a, rng, r_max)
        pos = common.isotropic(r, rng)
        density = lambda x: prof.truncated_hernquist_density(x, mass, a, r_max)  # noqa: E731
        sigma = np.sqrt(np.maximum(prof.jeans_dispersion(r, density, self.spherical_mass, self.G, self.r_grid), 0.0))
        v_esc = np.sqrt(-2.0 * prof.spherical_potential(r, self.spherical_mass, self.G, self.r_grid))
        vel = _capped_gaussian(sigma, 0.95 * v_esc, rng)
        return common.equal_mass_component(ptype, pos, vel, mass)

    def _disk_positions(self, n, rng):
        R = prof.exponential_disk_radii(n, self.rd, rng)
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        z = self.z0 * np.arctanh(np.clip(2.0 * rng.random(n) - 1.0, -1 + 1e-15, 1 - 1e-15))
        return R, phi, z

    def _stellar_disk(self, rng):
        n = self.p.n_disk
        R, phi, z = self._disk_positions(n, rng)
        sigma_z = np.sqrt(self.vertical_dispersion2(R, z))
        if self.p.radial_dispersion_factor is not None:
            sigma_r = np.sqrt(self.p.radial_dispersion_factor) * sigma_z
        else:
            sigma_r = self.radial_dispersion(R)
        ratio = self.kappa2(R) / (4.0 * self.omega2(R))
        sigma_phi = sigma_r * np.sqrt(np.maximum(ratio, 0.0))
        v_r = rng.standard_normal(n) * sigma_r
        v_phi = self.mean_rotation(R, z) + rng.standard_normal(n) * sigma_phi
        v_z = rng.standard_normal(n) * sigma_z
        return common.equal_mass_component(2, *_cylindrical_to_cartesian(R, phi, z, v_r, v_phi, v_z), self.m_stars)

    def _gas_disk(self, rng):
        n = self.p.n_gas
        R, phi, z = self._disk_positions(n, rng)
        u = float(common.u_from_temperature(self.p.gas_temperature, self.units))
        cs2 = (common.GAMMA - 1.0) * u
        v_phi = np.sqrt(np.maximum(self.circular_velocity2(R, z) - cs2 * R / self.rd, 0.0))
        zero = np.zeros(n)
        pos, vel = _cylindrical_to_cartesian(R, phi, z, zero, v_phi, zero)
        return common.equal_mass_component(0, pos, vel, self.m_gas, np.full(n, u))

    def components(self):
        rng = np.random.default_rng(self.p.seed)
        parts = [self._spheroid(1, self.p.n_halo, self.m_halo, self.a_halo, rng, self.halo_rmax)]
        if self.m_stars > 0:
            parts.append(self._stellar_disk(rng))
        if self.m_bulge > 0:
            parts.append(self._spheroid(3, self.p.n_bulge, self.m_bulge, self.a_bulge, rng))
        if self.m_gas > 0:
            parts.append(self._gas_disk(rng))
        for c in parts:  # no net momentum; positions stay on the model's centre (a halo's
            c.vel = c.vel - c.vel.mean(axis=0)  # centre of mass is noisy: its outskirts are sparse)
        return parts

    def rotation_period(self, R):
        return 2.0 * np.pi * R / np.sqrt(np.interp(np.log(R), np.log(self._R), self._vc2))

    def summary(self):
        half = 1.678347 * self.rd
        return ("M200 %.5g  r200 %.5g  halo a %.5g  Rd %.5g  z0 %.5g  masses: halo %.5g disk %.5g bulge %.5g gas %.5g  "
                "v_c(2.2 Rd) %.4g  rotation period at the disk's half-mass radius %.4g"
                % (self.m200, self.r200, self.a_halo, self.rd, self.z0, self.m_halo, self.m_stars, self.m_bulge,
                   self.m_gas, np.sqrt(self.circular_velocity2(2.2 * self.rd)), self.rotation_period(half)))


def _bilinear(table, x_axis, y_axis, x, y):
    """table[i, j] on the increasing uniform-in-index axes, at points (x, y)."""
    fx = np.interp(x, x_axis, np.arange(len(x_axis)))
    fy = np.interp(y, y_axis, np.arange(len(y_axis)))
    i = np.minimum(fx.astype(np.int64), len(x_axis) - 2)
    j = np.minimum(fy.astype(np.int64), len(y_axis) - 2)
    tx, ty = fx - i, fy - j
    return ((1 - tx) * (1 - ty) * table[i, j] + tx * (1 - ty) * table[i + 1, j]
            + (1 - tx) * ty * table[i, j + 1] + tx * ty * table[i + 1, j + 1])


def _capped_gaussian(sigma, v_max, rng, tries=200):
    """Isotropic Gaussian velocities of 1-d dispersion sigma, redrawn while |v| >= v_max."""
    vel = rng.standard_normal((len(sigma), 3)) * sigma[:, None]
    for _ in range(tries):
        bad = np.sum(vel ** 2, axis=1) >= v_max ** 2
        if not bad.any():
            return vel
        vel[bad] = rng.standard_normal((int(bad.sum()), 3)) * sigma[bad, None]
    bad = np.sum(vel ** 2, axis=1) >= v_max ** 2
    vel[bad] *= (0.99 * v_max[bad] / np.sqrt(np.sum(vel[bad] ** 2, axis=1)))[:, None]
    return vel


def _cylindrical_to_cartesian(R, phi, z, v_r, v_phi, v_z):
    c, s = np.cos(phi), np.sin(phi)
    pos = np.stack([R * c, R * s, z], axis=1)
    vel = np.stack([v_r * c - v_phi * s, v_r * s + v_phi * c, v_z], axis=1)
    return pos, vel


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-ic-disk", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_output_arguments(parser, "ICs/disk.dat")
    d = DiskGalaxyParameters()
    parser.add_argument("--v200", type=common.positive, default=d.v200, help="circular velocity at r200 (default 160)")
    parser.add_argument("--concentration", type=common.positive, default=d.concentration, help="NFW c (default 10)")
    parser.add_argument("--spin", type=common.positive, default=d.spin, help="spin parameter lambda (default 0.033)")
    parser.add_argument("--disk-mass-fraction", type=float, default=d.disk_mass_fraction, help="md (default 0.041)")
    parser.add_argument("--bulge-mass-fraction", type=float, default=d.bulge_mass_fraction, help="mb (default 0)")
    parser.add_argument("--disk-spin-fraction", type=common.positive, default=None, help="jd (default md)")
    parser.add_argument("--disk-scale-length", type=common.positive, default=None, help="Rd (default: from lambda)")
    parser.add_argument("--disk-height", type=common.positive, default=d.disk_height, help="z0 / Rd (default 0.2)")
    parser.add_argument("--bulge-size", type=common.positive, default=d.bulge_size, help="bulge a / Rd (default 0.2)")
    parser.add_argument("--gas-fraction", type=float, default=d.gas_fraction, help="gas share of the disk (default 0)")
    parser.add_argument("--gas-temperature", type=common.positive, default=d.gas_temperature, help="K (default 1e4)")
    parser.add_argument("--toomre-q", type=common.positive, default=d.toomre_q, help="stellar Toomre Q (default 1.5)")
    parser.add_argument("--radial-dispersion-factor", type=common.positive, default=None,
                        help="sigma_R^2 / sigma_z^2 instead of a Q (MakeDiskGalaxy's RadialDispersionFactor)")
    parser.add_argument("--halo-cutoff", type=float, default=d.halo_cutoff,
                        help="truncate the halo at this many r200, keeping its mass (default 10; 0: no cut)")
    parser.add_argument("--n-halo", type=int, default=d.n_halo)
    parser.add_argument("--n-disk", type=int, default=d.n_disk)
    parser.add_argument("--n-bulge", type=int, default=d.n_bulge)
    parser.add_argument("--n-gas", type=int, default=d.n_gas)
    common.add_unit_arguments(parser)
    return parser


def galaxy_from_args(args):
    params = DiskGalaxyParameters(
        args.v200, args.concentration, args.spin, args.disk_mass_fraction, args.bulge_mass_fraction,
        args.disk_spin_fraction, args.disk_scale_length, args.disk_height, args.bulge_size, args.gas_fraction,
        args.gas_temperature, args.toomre_q, args.radial_dispersion_factor, args.halo_cutoff, args.n_halo, args.n_disk,
        args.n_bulge, args.n_gas, args.seed)
    return DiskGalaxy(params, common.units_from_args(args))


def main(argv=None):
    parser = build_parser()

    def body(args):
        galaxy = galaxy_from_args(args)
        common.write_from_args(args, galaxy.components())
        print("pygadget2: " + galaxy.summary())

    return common.run_main(body, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
