"""Shared pieces of the IC generators: GADGET-2's unit system and physical constants
(`allvars.h`, `begrun.c` set_units), its gas-temperature convention (`read_ic.c`, InitGasTemp),
particle components, and writing / reading IC files with GADGET-2's header conventions
(spec formats.md §1–§5, §9) through :mod:`pygadget2.snapformat`.

Header conventions (as GADGET-2's own ICs and `io.c`): particles are stored by type; a type
whose particles all have the same mass gets it in the header mass table and has no MASS block
entry (``--mass-block`` writes the MASS block instead, as GADGET-2's gassphere file does);
`npart` = `npartTotal` (one file, `num_files` 1); flags 0; `flag_entropy_instead_u` 0 (the U
block holds the specific internal energy); time, redshift, box and cosmology as given.
"""

import argparse
import os
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ... import snapformat as sf

# allvars.h
GRAVITY_CGS = 6.672e-8
HUBBLE_CGS = 3.2407789e-18  # h / s
BOLTZMANN = 1.3806e-16
PROTONMASS = 1.6726e-24
HYDROGEN_MASSFRAC = 0.76
GAMMA = 5.0 / 3.0
SOLAR_MASS = 1.989e33


@dataclass(frozen=True)
class Units:
    """GADGET-2's internal unit system, given as in the parameter file (`UnitLength_in_cm`, ...).

    The defaults are the usual ones: 1 kpc/h, 1e10 Msun/h, 1 km/s (with lengths and masses in
    h-units the Hubble constant is 100 h km/s/Mpc = 0.1 in these units)."""

    length_in_cm: float = 3.085678e21
    mass_in_g: float = 1.989e43
    velocity_in_cm_per_s: float = 1e5
    gravity: Optional[float] = None  # GravityConstantInternal; None: from the units (begrun.c)

    @property
    def time_in_s(self):
        return self.length_in_cm / self.velocity_in_cm_per_s

    @property
    def G(self):
        if self.gravity:
            return float(self.gravity)
        return GRAVITY_CGS / self.length_in_cm ** 3 * self.mass_in_g * self.time_in_s ** 2

    @property
    def hubble(self):
        """H0 / h in internal units (All.Hubble)."""
        return HUBBLE_CGS * self.time_in_s

    @property
    def energy_per_mass_in_cgs(self):
        return self.velocity_in_cm_per_s ** 2


def molecular_weight(temperature):
    """GADGET-2's mean molecular weight for a temperature (read_ic.c): fully ionised above
    1e4 K, neutral otherwise (hydrogen mass fraction 0.76)."""
    ionised = np.asarray(temperature) > 1.0e4
    return np.where(ionised, 4.0 / (8.0 - 5.0 * (1.0 - HYDROGEN_MASSFRAC)), 4.0 / (1.0 + 3.0 * HYDROGEN_MASSFRAC))


def u_from_temperature(temperature, units=Units()):
    """Specific internal energy (internal units) of gas at `temperature` K, as InitGasTemp."""
    u = BOLTZMANN / PROTONMASS * np.asarray(temperature, dtype=np.float64) / (GAMMA - 1.0)
    return u / molecular_weight(temperature) / units.energy_per_mass_in_cgs


def temperature_from_u(u, units=Units()):
    """Temperature in K of specific energy `u` (the inverse of :func:`u_from_temperature`:
    neutral mean molecular weight, or ionised where that gives more than 1e4 K)."""
    u_cgs = np.asarray(u, dtype=np.float64) * units.energy_per_mass_in_cgs
    per_mu = (GAMMA - 1.0) * u_cgs * PROTONMASS / BOLTZMANN
    neutral = per_mu * 4.0 / (1.0 + 3.0 * HYDROGEN_MASSFRAC)
    ionised = per_mu * 4.0 / (8.0 - 5.0 * (1.0 - HYDROGEN_MASSFRAC))
    return np.where(ionised > 1.0e4, ionised, neutral)


@dataclass
class Component:
    """Particles of one GADGET type: positions (n, 3), velocities (n, 3), masses (n,), and for
    gas (type 0) the specific internal energy `u` (n,)."""

    ptype: int
    pos: np.ndarray
    vel: np.ndarray
    mass: np.ndarray
    u: Optional[np.ndarray] = None

    @property
    def n(self):
        return len(self.pos)

    @property
    def total_mass(self):
        return float(np.sum(self.mass, dtype=np.float64))


def equal_mass_component(ptype, pos, vel, total_mass, u=None):
    n = len(pos)
    return Component(ptype, pos, vel, np.full(n, total_mass / n), u)


@dataclass
class HeaderInfo:
    """The non-count header fields of an IC file."""

    time: float = 0.0
    redshift: float = 0.0
    box_size: float = 0.0
    omega0: float = 0.0
    omega_lambda: float = 0.0
    hubble_param: float = 0.0


def _by_type(components):
    by_type = {}
    for c in components:
        if not 0 <= c.ptype < sf.NTYPES:
            raise ValueError("particle type %r is not one of GADGET's 0..5" % c.ptype)
        if c.n:
            by_type.setdefault(c.ptype, []).append(c)
    if 0 in by_type and any(c.u is None for c in by_type[0]):
        raise ValueError("gas particles (type 0) need a specific internal energy u")
    return by_type


def build_snapshot(components, header=HeaderInfo(), mass_block=False, fmt=1):
    """A :class:`pygadget2.snapformat.Snapshot` of the components (IDs 1..N in type order)."""
    by_type = _by_type(components)
    npart = [sum(c.n for c in by_type.get(t, [])) for t in range(sf.NTYPES)]
    mass_table = np.zeros(sf.NTYPES)
    data = {"POS": {}, "VEL": {}, "ID": {}}
    next_id = 1
    for t in sorted(by_type):
        parts = by_type[t]
        masses = np.concatenate([c.mass for c in parts]).astype(np.float32)
        data["POS"][t] = np.concatenate([c.pos for c in parts]).astype(np.float32)
        data["VEL"][t] = np.concatenate([c.vel for c in parts]).astype(np.float32)
        data["ID"][t] = np.arange(next_id, next_id + npart[t], dtype=np.uint32)
        next_id += npart[t]
        if not mass_block and np.all(masses == masses[0]) and masses[0] > 0:
            mass_table[t] = np.concatenate([c.mass for c in parts])[0]
        else:
            data.setdefault("MASS", {})[t] = masses
        if t == 0:
            data["U"] = {0: np.concatenate([c.u for c in parts]).astype(np.float32)}
    if next_id - 1 >= 2 ** 32:
        raise ValueError("%d particles need 64-bit IDs (LONGIDS), not written by these tools" % (next_id - 1))
    raw = sf.make_header(bytes(sf.HEADER_SIZE), npart, npart, mass=mass_table, time=header.time,
                         redshift=header.redshift, BoxSize=header.box_size, Omega0=header.omega0,
                         OmegaLambda=header.omega_lambda, HubbleParam=header.hubble_param)
    return sf.Snapshot(header=np.frombuffer(raw, sf.HEADER_DTYPE, 1)[0], header_raw=raw, data=data,
                       format=fmt, byteorder="<", file_npart=[npart], file_headers=[raw])


def write_ics(path, components, header=HeaderInfo(), fmt=1, byteorder="<", mass_block=False, force=False):
    """Write the components as one GADGET IC file; returns the names written.

    Refuses to overwrite an existing file unless `force` (the file is written under a temporary
    name and renamed, so a failed write never destroys an older file)."""
    names = sf.snapshot_names(path, 1, fmt)
    existing = [n for n in names if os.path.exists(n)]
    if existing and not force:
        raise FileExistsError("%s exists; not overwritten (use --force)" % existing[0])
    os.makedirs(os.path.dirname(os.path.abspath(names[0])), exist_ok=True)
    snap = build_snapshot(components, header, mass_block, fmt)
    return sf.write_snapshot(snap, path, fmt=fmt, byteorder=byteorder)


def read_components(path):
    """The particles of a GADGET snapshot / IC file as a list of :class:`Component` (float64),
    plus the snapshot (header fields, IDs)."""
    snap = sf.read_snapshot(path)
    components = []
    for t in range(sf.NTYPES):
        if snap.npart[t] == 0:
            continue
        u = snap.get("U", t)
        components.append(Component(t, np.asarray(snap.get("POS", t), np.float64),
                                    np.asarray(snap.get("VEL", t), np.float64),
                                    snap.masses(t), None if u is None else np.asarray(u, np.float64)))
    return components, snap


# --- sampling helpers ----------------------------------------------------------------------
def isotropic(lengths, rng):
    """Vectors of the given lengths in uniformly random directions."""
    lengths = np.asarray(lengths, dtype=np.float64)
    cos_theta = rng.uniform(-1.0, 1.0, lengths.size)
    phi = rng.uniform(0.0, 2.0 * np.pi, lengths.size)
    sin_theta = np.sqrt(1.0 - cos_theta ** 2)
    return lengths[:, None] * np.stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi), cos_theta], axis=1)


# --- command line --------------------------------------------------------------------------
FORMAT_HELP = "SnapFormat of the file: 1 (default), 2 (labelled blocks) or 3 (HDF5)"


def add_output_arguments(parser, default_output):
    parser.add_argument("output", nargs="?", default=default_output,
                        help="IC file to write (default %(default)s; '.hdf5' is appended for format 3)")
    parser.add_argument("--format", type=int, choices=(1, 2, 3), default=1, help=FORMAT_HELP)
    parser.add_argument("--byteorder", choices=("little", "big"), default="little",
                        help="byte order of formats 1 and 2 (default little)")
    parser.add_argument("--mass-block", action="store_true",
                        help="write every particle mass in a MASS block, even when a type's masses are "
                             "equal (default: equal masses go into the header mass table, as GADGET-2's ICs)")
    parser.add_argument("--seed", type=int, default=42, help="random seed (default %(default)s); same seed, same file")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output file")


def add_unit_arguments(parser, gravity=True):
    group = parser.add_argument_group("units (as the parameter-file tags; defaults kpc/h, 1e10 Msun/h, km/s)")
    group.add_argument("--unit-length-in-cm", type=float, default=Units.length_in_cm)
    group.add_argument("--unit-mass-in-g", type=float, default=Units.mass_in_g)
    group.add_argument("--unit-velocity-in-cm-per-s", type=float, default=Units.velocity_in_cm_per_s)
    if gravity:
        group.add_argument("--gravity-constant-internal", type=float, default=0.0,
                           help="G in internal units; 0 (default): from the unit system, as GADGET-2")


def units_from_args(args):
    return Units(args.unit_length_in_cm, args.unit_mass_in_g, args.unit_velocity_in_cm_per_s,
                 getattr(args, "gravity_constant_internal", 0.0) or None)


def write_from_args(args, components, header=HeaderInfo()):
    """Write the file the parsed command line asks for; prints one `pygadget2:` line."""
    names = write_ics(args.output, components, header, fmt=args.format,
                      byteorder="<" if args.byteorder == "little" else ">",
                      mass_block=args.mass_block, force=args.force)
    counts = [sum(c.n for c in components if c.ptype == t) for t in range(sf.NTYPES)]
    print("pygadget2: wrote %s (format %d): particles per type %s" % (names[0], args.format,
                                                                       " ".join(map(str, counts))))
    return names


def positive(text):
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError("must be > 0, not %s" % text)
    return value


def run_main(main_body, parser, argv):
    """Parse, run, and turn bad input into a clear message and exit status 1."""
    args = parser.parse_args(argv)
    try:
        main_body(args)
    except (ValueError, FileExistsError, FileNotFoundError, sf.SnapshotFormatError) as exc:
        parser.exit(1, "%s: error: %s\n" % (parser.prog, exc))
    return 0
