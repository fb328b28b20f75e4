#!/usr/bin/env python3
"""Make the bundled example's initial conditions: two Plummer spheres on a collision orbit.

Writes a GADGET-2 format-1 IC file (default `ICs/collision.dat`) with pygadget2's own snapshot
writer.  Sphere A is particle type 1 ("halo"), sphere B type 2 ("disk"), each with equal
particle masses given in the header mass table, so the example exercises UNEQUALSOFTENINGS
with the softenings of `parameterfiles/collision.param`.

Units: kpc, 1e10 solar masses, km/s (G = 43007.1).  The sampling follows Aarseth, Henon &
Wielen (1974): radii from the inverted cumulative mass, velocities by rejection from the
isotropic distribution function.  Deterministic for a given seed.
"""

import argparse
import os
import sys

import numpy as np

G_KPC_KMS_1E10MSUN = 43007.1


def plummer_sphere(n, total_mass, scale_radius, rng, r_max_factor=20.0):
    """Positions and velocities of an isotropic Plummer sphere centred on the origin at rest."""
    radius = np.empty(n)
    filled = 0
    while filled < n:
        x = rng.random(n - filled)
        r = scale_radius / np.sqrt(x ** (-2.0 / 3.0) - 1.0)
        r = r[r < r_max_factor * scale_radius]
        radius[filled:filled + r.size] = r
        filled += r.size
    pos = _isotropic(radius, rng)
    speed = np.empty(n)
    for k in range(n):
        while True:
            q = rng.random()
            if 0.1 * rng.random() < q * q * (1 - q * q) ** 3.5:
                break
        escape = np.sqrt(2 * G_KPC_KMS_1E10MSUN * total_mass) * (radius[k] ** 2 + scale_radius ** 2) ** -0.25
        speed[k] = q * escape
    vel = _isotropic(speed, rng)
    pos -= pos.mean(axis=0)
    vel -= vel.mean(axis=0)
    return pos, vel


def _isotropic(length, rng):
    cos_theta = rng.uniform(-1, 1, length.size)
    phi = rng.uniform(0, 2 * np.pi, length.size)
    sin_theta = np.sqrt(1 - cos_theta ** 2)
    return np.stack([length * sin_theta * np.cos(phi), length * sin_theta * np.sin(phi),
                     length * cos_theta], axis=1)


def collision_ics(n_per_sphere=4000, mass=10.0, scale_radius=5.0, separation=60.0,
                  impact_parameter=8.0, approach_speed=250.0, seed=20261213):
    """Arrays (pos, vel, ids, types, mass_table) of the two-sphere collision."""
    rng = np.random.default_rng(seed)
    pos_a, vel_a = plummer_sphere(n_per_sphere, mass, scale_radius, rng)
    pos_b, vel_b = plummer_sphere(n_per_sphere, mass, scale_radius, rng)
    offset = np.array([separation / 2, impact_parameter / 2, 0.0])
    kick = np.array([approach_speed / 2, 0.0, 0.0])
    pos = np.concatenate([pos_a - offset, pos_b + offset]).astype(np.float32)
    vel = np.concatenate([vel_a + kick, vel_b - kick]).astype(np.float32)
    ids = np.arange(1, 2 * n_per_sphere + 1, dtype=np.uint32)
    types = np.repeat(np.array([1, 2], np.int32), n_per_sphere)
    mass_table = np.zeros(6)
    mass_table[1] = mass_table[2] = mass / n_per_sphere
    return pos, vel, ids, types, mass_table


def write_format1_ics(path, pos, vel, ids, types, mass_table):
    """Write the particles (sorted by type) as a single GADGET-2 format-1 IC file."""
    from pygadget2 import snapformat

    npart = [int(np.sum(types == t)) for t in range(6)]
    header = snapformat.make_header(bytes(256), npart, npart, mass=mass_table, time=0.0)
    data = {name: {t: array[types == t] for t in range(6) if npart[t]}
            for name, array in (("POS", pos), ("VEL", vel), ("ID", ids))}
    snap = snapformat.Snapshot(header=np.frombuffer(header, snapformat.HEADER_DTYPE, 1)[0],
                               header_raw=header, data=data, format=1, byteorder="<",
                               file_npart=[npart], file_headers=[header])
    return snapformat.write_snapshot(snap, path, fmt=1)


def _make_output_dir(path):
    if path and not os.path.isdir(path):
        os.makedirs(path)
        print("created the example's OutputDir %s/" % path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", nargs="?", default=os.path.join("ICs", "collision.dat"))
    parser.add_argument("--n", type=int, default=4000, help="particles per sphere (default 4000)")
    parser.add_argument("--seed", type=int, default=20261213)
    parser.add_argument("--force", action="store_true", help="overwrite an existing file")
    parser.add_argument("--output-dir", default=os.path.join("output", "collision"),
                        help="the example's OutputDir, created if missing (GADGET-2 needs it to exist)")
    args = parser.parse_args(argv)
    if os.path.exists(args.output) and not args.force:
        print("%s exists; keeping it (use --force to remake it)" % args.output)
        _make_output_dir(args.output_dir)
        return 0
    pos, vel, ids, types, mass_table = collision_ics(args.n, seed=args.seed)
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    write_format1_ics(args.output, pos, vel, ids, types, mass_table)
    print("wrote %s: %d particles (types 1 and 2)" % (args.output, ids.size))
    _make_output_dir(args.output_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
