"""`pygadget2-ic-gassphere`: Evrard's (1988) cold collapsing gas sphere, the initial conditions of
GADGET-2's `gassphere` example (its `ICs/gassphere_littleendian.dat`, parameterfiles/gassphere.param).

Density rho ∝ 1/r inside radius R (so M(<r) = M (r/R)^2), gas at rest, specific internal
energy u = 0.05 G M / R everywhere.  Total energies: W = -2/3 G M^2 / R, thermal 0.05 G M^2/R,
kinetic 0.

Sampling `grid` (default) is that of GADGET-2's file: a cell-centred cubic lattice cut to the
unit sphere, each point stretched radially r -> r^(3/2) to turn the uniform density into 1/r;
the lattice spacing is chosen so the count is the one closest to --n (1472 particles for the
default, as GADGET-2's file).  Sampling `random` places exactly --n particles at random (seeded).
GADGET-2's example uses G = 1, M = 1, R = 1 (`--gravity-constant-internal 1`); the default here
is GADGET-2's usual unit system (kpc/h, 1e10 Msun/h, km/s).
"""

import argparse

import numpy as np

from . import common

U_FACTOR = 0.05


def lattice_in_sphere(cells_per_diameter):
    """Cell-centred lattice points of a cube of side 2 with `cells_per_diameter` cells per side,
    inside the unit sphere."""
    d = 2.0 / cells_per_diameter
    axis = -1.0 + (np.arange(cells_per_diameter) + 0.5) * d
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")  # x fastest, as GADGET-2's file
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    return points[np.sum(points ** 2, axis=1) < 1.0]


def grid_unit_sphere(n):
    """Lattice points of the unit sphere (count closest to n), stretched to rho ∝ 1/r."""
    guess = (6.0 * n / np.pi) ** (1.0 / 3.0)  # cells across the diameter
    best = min(range(max(1, int(guess) - 3), int(guess) + 4), key=lambda m: abs(len(lattice_in_sphere(m)) - n))
    points = lattice_in_sphere(best)
    r = np.sqrt(np.sum(points ** 2, axis=1))
    return points * np.sqrt(r)[:, None]  # |x| -> |x|^(3/2)


def random_unit_sphere(n, rng):
    return common.isotropic(np.sqrt(rng.random(n)), rng)  # M(<r) ∝ r^2


def evrard_sphere(n=1472, mass=1.0, radius=1.0, units=common.Units(), sampling="grid", seed=42,
                  u_factor=U_FACTOR):
    """The gas sphere as a type-0 :class:`~.common.Component`."""
    if sampling == "grid":
        unit = grid_unit_sphere(n)
    elif sampling == "random":
        unit = random_unit_sphere(n, np.random.default_rng(seed))
    else:
        raise ValueError("unknown sampling %r (grid or random)" % sampling)
    pos = unit * radius
    u = np.full(len(pos), u_factor * units.G * mass / radius)
    return common.equal_mass_component(0, pos, np.zeros_like(pos), mass, u)


def analytic_energies(mass, radius, G, u_factor=U_FACTOR):
    """(potential, thermal) energy of the continuous sphere."""
    return -2.0 / 3.0 * G * mass ** 2 / radius, u_factor * G * mass ** 2 / radius


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-ic-gassphere", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_output_arguments(parser, "ICs/gassphere.dat")
    parser.add_argument("--n", type=int, default=1472, help="number of gas particles (default %(default)s)")
    parser.add_argument("--mass", type=common.positive, default=1.0, help="total mass (default %(default)s)")
    parser.add_argument("--radius", type=common.positive, default=1.0, help="radius R (default %(default)s)")
    parser.add_argument("--sampling", choices=("grid", "random"), default="grid",
                        help="stretched lattice as GADGET-2's file (default) or random positions")
    common.add_unit_arguments(parser)
    return parser


def main(argv=None):
    parser = build_parser()

    def body(args):
        if args.n < 1:
            raise ValueError("--n must be >= 1")
        gas = evrard_sphere(args.n, args.mass, args.radius, common.units_from_args(args), args.sampling, args.seed)
        common.write_from_args(args, [gas])

    return common.run_main(body, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
