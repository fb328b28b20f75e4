"""External (fixed) potentials: the hook GADGET-2's user guide describes ("it is fairly
straightforward to add a fixed potential": add its acceleration to `P[i].GravAccel` after
`gravity_tree()` in `accel.c`'s `compute_accelerations`, and its potential to `P[i].Potential`
in `potential.c`).  A pygadget2 addition, not part of GADGET-2 (spec: algorithms.md §12.2
item 4 is the place in the step).

Where it acts (and nowhere else; a run without an external potential executes none of it):

* :func:`pygadget2.accel.compute_accelerations` calls :meth:`ExternalPotential.add_accelerations`
  right after the tree force: the active particles get ``GravAccel += a_ext(x)`` (rounded to
  FLOAT as a C ``+=`` on a float member would be).  The kick and the timestep criterion
  (:mod:`pygadget2.timestep`, ``|a|`` of ``GravAccel``) therefore see it as they would in
  GADGET-2 with the recipe.
* :func:`pygadget2.potential.compute_potential` calls :meth:`ExternalPotential.add_potential`:
  ``Potential += phi_ext(x)`` for every particle (the POT block with OUTPUTPOTENTIAL).
* :func:`pygadget2.global_.compute_global_quantities` adds ``0.5 m phi_ext`` per particle to the
  potential energy of energy.txt when the potential is computed for it
  (COMPUTE_POTENTIAL_ENERGY): the self-gravity potential energy is ``0.5 sum m phi_self`` (each
  pair once), the external one ``sum m phi_ext``, and energy.txt's ``0.5 sum m Potential``
  has half of the latter.

Potentials are pure numba functions with the signature ::

    @numba.njit
    def my_potential(pos, G, params, acc, pot):
        # pos: float64 (n, 3) positions relative to the centre (internal units)
        # G: the gravitational constant in internal units (run.units.G)
        # params: float64 1-d array of the potential's own numbers
        # acc: float64 (n, 3) output, the acceleration at pos
        # pot: float64 (n,) output, the potential (energy per unit mass) at pos
        ...

No I/O, no globals that change, no MPI: each rank evaluates its own particles.  Built-ins:
:data:`BUILTINS` (Hernquist, NFW, MiyamotoNagai, Logarithmic, PointMass).  External potentials
are for Newtonian runs (ComovingIntegrationOn 0); comoving runs are refused at start-up.

The optional parameter file (``pygadget2 --external-potential FILE`` or
``Simulation(..., external="FILE")``) is pygadget2's own, never GADGET-2's: ``Tag value`` lines
like GADGET-2's (``%`` starts a comment); each ``Type NAME`` line begins a component (several
components add up), followed by that component's parameters (:data:`BUILTINS`) and optionally
``CenterX``/``CenterY``/``CenterZ``.  Unknown tags, repeated tags, missing parameters and bad
numbers are refused with file and line.
"""

import math
import os
from typing import NamedTuple, Tuple

import numpy as np
from numba import njit

from .endrun import EndRun

CENTER_TAGS = ("CenterX", "CenterY", "CenterZ")


# --- the built-in potentials (numba kernels with the documented signature) -----------------

@njit(cache=True)
def hernquist(pos, G, params, acc, pot):
    """Hernquist (1990): phi = -G M / (r + a).  params = (Mass, ScaleLength)."""
    gm, a = G * params[0], params[1]
    for i in range(pos.shape[0]):
        r = math.sqrt(pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2)
        pot[i] = -gm / (r + a)
        f = -gm / (r * (r + a) ** 2) if r > 0 else 0.0
        for k in range(3):
            acc[i, k] = f * pos[i, k]


@njit(cache=True)
def nfw(pos, G, params, acc, pot):
    """Navarro, Frenk & White (1997): rho = M / (4 pi r (r + rs)^2), phi = -G M ln(1 + r/rs) / r,
    enclosed mass M (ln(1 + x) - x / (1 + x)).  params = (Mass = 4 pi rho0 rs^3, ScaleLength)."""
    gm, rs = G * params[0], params[1]
    for i in range(pos.shape[0]):
        r = math.sqrt(pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2)
        x = r / rs
        if x < 1e-4:  # series: the differences below lose their digits
            pot[i] = -gm / rs * (1 - x / 2 + x * x / 3)
            enclosed = x * x / 2 - 2 * x * x * x / 3
        else:
            pot[i] = -gm * math.log1p(x) / r
            enclosed = math.log1p(x) - x / (1 + x)
        f = -gm * enclosed / (r * r * r) if r > 0 else 0.0
        for k in range(3):
            acc[i, k] = f * pos[i, k]


@njit(cache=True)
def miyamoto_nagai(pos, G, params, acc, pot):
    """Miyamoto & Nagai (1975) disk: phi = -G M / sqrt(R^2 + (a + sqrt(z^2 + b^2))^2), disk in
    the x-y plane.  params = (Mass, ScaleLength a, ScaleHeight b)."""
    gm, a, b = G * params[0], params[1], params[2]
    for i in range(pos.shape[0]):
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        zeta = math.sqrt(z * z + b * b)
        d2 = x * x + y * y + (a + zeta) ** 2
        d3 = d2 * math.sqrt(d2)
        pot[i] = -gm / math.sqrt(d2)
        acc[i, 0] = -gm * x / d3
        acc[i, 1] = -gm * y / d3
        acc[i, 2] = -gm * z * (a + zeta) / (zeta * d3) if zeta > 0 else 0.0


@njit(cache=True)
def logarithmic(pos, G, params, acc, pot):
    """Logarithmic potential (Binney & Tremaine eq. 2.71): phi = v0^2/2 ln(Rc^2 + R^2 + z^2/q^2).
    params = (Velocity v0, CoreRadius Rc, Flattening q); G is not used."""
    v2, rc2, q2 = params[0] * params[0], params[1] * params[1], params[2] * params[2]
    for i in range(pos.shape[0]):
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        s = rc2 + x * x + y * y + z * z / q2
        pot[i] = 0.5 * v2 * math.log(s)
        acc[i, 0] = -v2 * x / s
        acc[i, 1] = -v2 * y / s
        acc[i, 2] = -v2 * z / (q2 * s)


@njit(cache=True)
def point_mass(pos, G, params, acc, pot):
    """Point mass with Plummer softening: phi = -G M / sqrt(r^2 + eps^2).
    params = (Mass, Softening eps; 0 for a Kepler potential)."""
    gm, eps2 = G * params[0], params[1] * params[1]
    for i in range(pos.shape[0]):
        s = pos[i, 0] ** 2 + pos[i, 1] ** 2 + pos[i, 2] ** 2 + eps2
        if s > 0:
            pot[i] = -gm / math.sqrt(s)
            f = -gm / (s * math.sqrt(s))
        else:
            pot[i] = -math.inf
            f = 0.0
        for k in range(3):
            acc[i, k] = f * pos[i, k]


class Builtin(NamedTuple):
    kernel: object
    params: Tuple[str, ...]  # parameter tags in the order of the kernel's `params`
    positive: Tuple[str, ...]  # those that must be > 0 (the others must be >= 0)


BUILTINS = {
    "Hernquist": Builtin(hernquist, ("Mass", "ScaleLength"), ("ScaleLength",)),
    "NFW": Builtin(nfw, ("Mass", "ScaleLength"), ("ScaleLength",)),
    "MiyamotoNagai": Builtin(miyamoto_nagai, ("Mass", "ScaleLength", "ScaleHeight"), ()),
    "Logarithmic": Builtin(logarithmic, ("Velocity", "CoreRadius", "Flattening"), ("Flattening",)),
    "PointMass": Builtin(point_mass, ("Mass", "Softening"), ()),
}


class Component(NamedTuple):
    """One potential: its name, numba kernel, parameters (float64) and centre."""

    name: str
    kernel: object
    params: np.ndarray
    center: np.ndarray


def builtin(name: str, center=(0.0, 0.0, 0.0), **values) -> Component:
    """A built-in component, e.g. ``builtin("Hernquist", Mass=100.0, ScaleLength=10.0)``.

    Parameters
    ----------
    name : str
        One of :data:`BUILTINS`.
    center : sequence of 3 floats
        Centre of the potential (internal length units).
    **values : float
        The component's parameters, named as in :data:`BUILTINS` (internal units).
    """
    if name not in BUILTINS:
        raise ValueError("unknown external potential %r (built-ins: %s)" % (name, ", ".join(BUILTINS)))
    spec = BUILTINS[name]
    missing = [tag for tag in spec.params if tag not in values]
    unknown = sorted(set(values) - set(spec.params))
    if missing or unknown:
        raise ValueError("%s needs %s%s" % (name, ", ".join(spec.params),
                                           "; unknown: %s" % ", ".join(unknown) if unknown else ""))
    for tag in spec.params:
        value = float(values[tag])
        if not math.isfinite(value) or value < 0 or (tag in spec.positive and value == 0):
            raise ValueError("%s: %s = %r must be %s" % (name, tag, values[tag],
                                                        "> 0" if tag in spec.positive else ">= 0"))
    params = np.array([float(values[tag]) for tag in spec.params])
    return Component(name, spec.kernel, params, _center(center))


def custom(kernel, params=(), center=(0.0, 0.0, 0.0), name=None) -> Component:
    """A user's potential component.

    Parameters
    ----------
    kernel : numba dispatcher
        A ``numba.njit`` function ``kernel(pos, G, params, acc, pot)`` (see the module
        docstring): pure, writes the accelerations into `acc` and the potentials into `pot`.
    params : sequence of float
        Its numbers, passed as a float64 array.
    center : sequence of 3 floats
        Centre of the potential: `kernel` sees positions relative to it.
    name : str, optional
        For messages (default: the function's name).
    """
    if not hasattr(kernel, "py_func"):
        raise TypeError("an external potential must be a numba.njit function "
                        "kernel(pos, G, params, acc, pot); got %r" % (kernel,))
    return Component(name or getattr(kernel, "__name__", "custom"), kernel,
                     np.ascontiguousarray(params, dtype=np.float64).reshape(-1), _center(center))


def _center(center) -> np.ndarray:
    c = np.asarray(center, dtype=np.float64).reshape(-1)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError("an external potential's centre must be 3 finite numbers, got %r" % (center,))
    return c


class ExternalPotential:
    """The sum of one or more fixed potentials, added to the gravity of a run.

    Parameters
    ----------
    *components : Component
        Made by :func:`builtin`, :func:`custom` or :func:`read_external_file`.

    Examples
    --------
    >>> from pygadget2.external import ExternalPotential, builtin
    >>> halo = ExternalPotential(builtin("NFW", Mass=80.0, ScaleLength=20.0))
    """

    def __init__(self, *components):
        if not components:
            raise ValueError("an external potential needs at least one component")
        self.components = tuple(components)

    def __repr__(self):
        return "ExternalPotential(%s)" % ", ".join(
            "%s%s" % (c.name, tuple(float(v) for v in c.params)) for c in self.components)

    def evaluate(self, pos, G):
        """The external field at some positions, summed over the components.

        Parameters
        ----------
        pos : array_like, shape (n, 3)
            Positions (internal units, any float dtype).
        G : float
            The gravitational constant in internal units (``Simulation.G``).

        Returns
        -------
        acc : ndarray, float64, shape (n, 3)
            Accelerations.
        pot : ndarray, float64, shape (n,)
            Potentials (energy per unit mass).
        """
        pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
        acc = np.zeros_like(pos)
        pot = np.zeros(pos.shape[0])
        part_acc = np.empty_like(pos)
        part_pot = np.empty_like(pot)
        for c in self.components:
            c.kernel(np.ascontiguousarray(pos - c.center), float(G), c.params, part_acc, part_pot)
            acc += part_acc
            pot += part_pot
        return acc, pot

    def check(self, run) -> None:
        """Start-up checks: a Newtonian run; each component evaluates to finite numbers at a
        test point (so that a broken user function fails before anything is written)."""
        if run.params.ComovingIntegrationOn:
            raise EndRun(0, "pygadget2: external potentials are for Newtonian runs "
                            "(ComovingIntegrationOn 0)\n", collective=True)
        probe = np.array([[1.0, 0.5, 0.25]]) * (1 + np.abs(self.components[0].center).max())
        try:
            acc, pot = self.evaluate(probe, run.units.G)
        except Exception as exc:  # noqa: BLE001 -- a user's function: report what it raised
            raise EndRun(0, "pygadget2: the external potential %r fails: %s: %s\n"
                         % (self, type(exc).__name__, exc), collective=True)
        if acc.shape != (1, 3) or not (np.all(np.isfinite(acc)) and np.all(np.isfinite(pot))):
            raise EndRun(0, "pygadget2: the external potential %r gives non-finite values at %s\n"
                         % (self, probe[0].tolist()), collective=True)

    # --- the hooks --------------------------------------------------------------------------
    def add_accelerations(self, run) -> None:
        """accel.c hook: GravAccel of the active particles += the external acceleration."""
        from .gravtree import active_mask

        P = run.P
        targets = np.flatnonzero(active_mask(run))
        if targets.size == 0:
            return
        acc, _pot = self.evaluate(P.pos[targets], run.units.G)
        P.grav_accel[targets] = (P.grav_accel[targets].astype(np.float64) + acc).astype(P.grav_accel.dtype)

    def add_potential(self, run) -> None:
        """potential.c hook: Potential of every particle += the external potential."""
        P = run.P
        _acc, pot = self.evaluate(P.pos, run.units.G)
        P.potential[:] = (P.potential.astype(np.float64) + pot).astype(P.potential.dtype)

    def extra_potential_energy(self, run) -> np.ndarray:
        """Per type, sum of 0.5 m phi_ext over this rank's particles (the half of the external
        potential energy that energy.txt's 0.5 m Potential leaves out)."""
        P = run.P
        _acc, pot = self.evaluate(P.pos, run.units.G)
        return np.bincount(P.type, weights=0.5 * P.mass.astype(np.float64) * pot, minlength=6)[:6]


# --- pygadget2's external-potential parameter file ------------------------------------------

def read_external_file(path) -> ExternalPotential:
    """Read an external-potential file (format in the module docstring).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    ExternalPotential

    Raises
    ------
    ValueError
        Listing every problem with file and line (unknown or repeated tags, missing parameters,
        bad numbers, unknown types).
    """
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as handle:
            lines = handle.read().splitlines()
    except OSError as exc:
        raise ValueError("%s: cannot read the external-potential file: %s" % (path, exc.strerror))
    blocks = []  # [name, {tag: (value, line)}, line]
    problems = []
    for number, line in enumerate(lines, 1):
        words = line.split("%", 1)[0].split()
        if not words:
            continue
        where = "%s:%d" % (path, number)
        if len(words) != 2:
            problems.append("%s: expected 'Tag value', got %r" % (where, line.strip()))
            continue
        tag, value = words
        if tag == "Type":
            if value not in BUILTINS:
                problems.append("%s: unknown potential type %r (built-ins: %s)" % (where, value, ", ".join(BUILTINS)))
            blocks.append([value, {}, number])
            continue
        if not blocks:
            problems.append("%s: '%s' before the first 'Type' line" % (where, tag))
            continue
        _take_value(blocks[-1], tag, value, where, problems)
    if not blocks and not problems:
        problems.append("%s: no 'Type' line: the file defines no potential" % path)
    components = [_component_of(block, path, problems) for block in blocks]
    if problems:
        raise ValueError("\n".join(problems))
    return ExternalPotential(*components)


def _take_value(block, tag, value, where, problems):
    name, values, _line = block
    allowed = BUILTINS[name].params + CENTER_TAGS if name in BUILTINS else None
    if allowed is not None and tag not in allowed:
        problems.append("%s: tag '%s' is not a parameter of %s (allowed: %s)" % (where, tag, name, ", ".join(allowed)))
        return
    if tag in values:
        problems.append("%s: tag '%s' given again (first on line %d)" % (where, tag, values[tag][1]))
        return
    try:
        number = float(value)
    except ValueError:
        problems.append("%s: '%s %s': not a number" % (where, tag, value))
        return
    values[tag] = (number, int(where.rsplit(":", 1)[1]))


def _component_of(block, path, problems):
    name, values, line = block
    if name not in BUILTINS:
        return None
    plain = {tag: v for tag, (v, _n) in values.items() if tag not in CENTER_TAGS}
    center = [values.get(tag, (0.0, 0))[0] for tag in CENTER_TAGS]
    try:
        return builtin(name, center=center, **plain)
    except ValueError as exc:
        problems.append("%s:%d: %s" % (path, line, exc))
        return None


def as_external(spec):
    """An :class:`ExternalPotential` from what the API accepts: None, an ExternalPotential, a
    Component, a list of Components, or the path of an external-potential file."""
    if spec is None or isinstance(spec, ExternalPotential):
        return spec
    if isinstance(spec, Component):
        return ExternalPotential(spec)
    if isinstance(spec, (str, os.PathLike)):
        return read_external_file(spec)
    if isinstance(spec, (list, tuple)) and all(isinstance(c, Component) for c in spec):
        return ExternalPotential(*spec)
    raise TypeError("external: expected an ExternalPotential, Component(s) or a file path, got %r" % (spec,))
