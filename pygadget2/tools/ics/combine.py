"""`pygadget2-ic-combine GAL1 GAL2`: two galaxies (files of `pygadget2-ic-disk` or any GADGET
snapshot / IC file) set on a parabolic or elliptic Kepler orbit with chosen spin orientations,
as CombineGalaxies does for GADGET-2's `galaxy` example (two disk galaxies about to collide).

Each galaxy is first moved so that its centre of mass is at rest at the origin (--keep-centre:
only its mean velocity is removed, positions stay relative to the file's origin), then rotated so that its spin axis (the file's +z) points along the polar angles
(theta, phi) in degrees: R = Rz(phi) Ry(theta).  The two are then placed as point masses
M1, M2 (their total masses) on the orbit of eccentricity e (1: parabolic) and pericentre
distance r_p, at separation --separation before pericentre, in the x-y plane, the orbital
angular momentum along +z:

    p = r_p (1 + e),  cos f = (p / r - 1) / e  (f < 0: approaching),
    relative position r (cos f, sin f, 0),  relative velocity sqrt(G M / p) (-sin f, e + cos f, 0),
    galaxy 1 at -M2/M of it, galaxy 2 at +M1/M (centre of mass at rest at the origin).

Orbit energy per reduced mass G M (e^2 - 1) / (2 p).  Particles keep their types (galaxy 1's
before galaxy 2's within each type); IDs are renumbered 1..N; masses go into the header mass
table where a type's masses are equal in both galaxies, into the MASS block otherwise.
"""

import argparse

import numpy as np

from . import common


def rotation_matrix(theta_deg, phi_deg):
    """R = Rz(phi) Ry(theta): maps +z to the direction of polar angles (theta, phi)."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    ry = np.array([[np.cos(t), 0.0, np.sin(t)], [0.0, 1.0, 0.0], [-np.sin(t), 0.0, np.cos(t)]])
    rz = np.array([[np.cos(p), -np.sin(p), 0.0], [np.sin(p), np.cos(p), 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry


def kepler_state(total_mass, G, pericentre, separation, eccentricity):
    """Relative position and velocity (2 before pericentre, in the x-y plane) of the orbit."""
    if pericentre <= 0 or eccentricity <= 0:
        raise ValueError("the pericentre distance and the eccentricity must be > 0")
    if separation < pericentre:
        raise ValueError("the separation %g is smaller than the pericentre distance %g" % (separation, pericentre))
    if eccentricity < 1:
        apocentre = pericentre * (1 + eccentricity) / (1 - eccentricity)
        if separation > apocentre * (1 + 1e-12):
            raise ValueError("the separation %g is beyond the apocentre %g of the elliptic orbit"
                             % (separation, apocentre))
    p = pericentre * (1.0 + eccentricity)
    cos_f = np.clip((p / separation - 1.0) / eccentricity, -1.0, 1.0)
    f = -np.arccos(cos_f)
    rel_pos = separation * np.array([np.cos(f), np.sin(f), 0.0])
    rel_vel = np.sqrt(G * total_mass / p) * np.array([-np.sin(f), eccentricity + np.cos(f), 0.0])
    return rel_pos, rel_vel


def orbit_elements(rel_pos, rel_vel, total_mass, G):
    """(pericentre, eccentricity, energy per reduced mass) of a two-body relative state."""
    mu = G * total_mass
    r = np.linalg.norm(rel_pos)
    energy = 0.5 * np.dot(rel_vel, rel_vel) - mu / r
    h = np.linalg.norm(np.cross(rel_pos, rel_vel))
    e = np.sqrt(max(1.0 + 2.0 * energy * h * h / (mu * mu), 0.0))
    return h * h / (mu * (1.0 + e)), e, energy


def prepare_galaxy(components, theta, phi, recentre=True):
    """The galaxy at rest, rotated; returns (components, total mass)."""
    mass = np.concatenate([c.mass for c in components])
    total = mass.sum()
    mean_vel = sum((c.mass[:, None] * c.vel).sum(0) for c in components) / total
    com = sum((c.mass[:, None] * c.pos).sum(0) for c in components) / total if recentre else np.zeros(3)
    rot = rotation_matrix(theta, phi)
    out = [common.Component(c.ptype, (c.pos - com) @ rot.T, (c.vel - mean_vel) @ rot.T, c.mass, c.u)
           for c in components]
    return out, total


def combine(galaxy1, galaxy2, G, pericentre, separation, eccentricity=1.0, spin1=(0.0, 0.0), spin2=(0.0, 0.0),
            recentre=True):
    """Components of both galaxies on the orbit (galaxy 1's components first)."""
    g1, m1 = prepare_galaxy(galaxy1, *spin1, recentre=recentre)
    g2, m2 = prepare_galaxy(galaxy2, *spin2, recentre=recentre)
    rel_pos, rel_vel = kepler_state(m1 + m2, G, pericentre, separation, eccentricity)
    total = m1 + m2
    for comps, sign, other in ((g1, -1.0, m2), (g2, 1.0, m1)):
        for c in comps:
            c.pos = c.pos + sign * other / total * rel_pos
            c.vel = c.vel + sign * other / total * rel_vel
    return g1 + g2


def build_parser():
    parser = argparse.ArgumentParser(prog="pygadget2-ic-combine", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("galaxy1", help="first galaxy (any GADGET snapshot / IC file)")
    parser.add_argument("galaxy2", help="second galaxy")
    common.add_output_arguments(parser, "ICs/merger.dat")
    parser.add_argument("--pericentre", type=common.positive, required=True, help="pericentre distance r_p")
    parser.add_argument("--separation", type=common.positive, required=True, help="initial distance of the centres")
    parser.add_argument("--eccentricity", type=common.positive, default=1.0, help="1 parabolic (default), < 1 elliptic")
    parser.add_argument("--theta1", type=float, default=0.0, help="spin polar angle of galaxy 1 in degrees")
    parser.add_argument("--phi1", type=float, default=0.0, help="spin azimuth of galaxy 1 in degrees")
    parser.add_argument("--theta2", type=float, default=0.0)
    parser.add_argument("--phi2", type=float, default=0.0)
    parser.add_argument("--keep-centre", action="store_true",
                        help="do not move each galaxy's centre of mass to the origin first (its velocity still is)")
    common.add_unit_arguments(parser)
    return parser


def main(argv=None):
    parser = build_parser()

    def body(args):
        if args.eccentricity > 1:
            raise ValueError("--eccentricity must be <= 1 (parabolic or elliptic orbits)")
        g1, _ = common.read_components(args.galaxy1)
        g2, _ = common.read_components(args.galaxy2)
        parts = combine(g1, g2, common.units_from_args(args).G, args.pericentre, args.separation,
                        args.eccentricity, (args.theta1, args.phi1), (args.theta2, args.phi2), not args.keep_centre)
        common.write_from_args(args, parts)

    return common.run_main(body, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
