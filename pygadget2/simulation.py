"""The Python API: :class:`Simulation`, a GADGET-2 run driven from Python (a pygadget2 addition;
it runs GADGET-2's `main()` -> `begrun()` -> `run()` of `main.c`/`begrun.c`/`run.c`, spec:
algorithms.md §12, through the same functions as the command line).

    import pygadget2
    sim = pygadget2.Simulation("parameterfiles/collision.param", options="Makefile.options")
    sim.step()                    # one GADGET-2 timestep (the body of run.c's loop)
    sim.run(until=0.1)            # steps until Time >= 0.1
    halo = sim.particles[1]       # numpy arrays of type 1: pos, vel, ids, mass, ...
    gas_cgs = sim.particles.physical()[0]   # astropy quantities in cgs units
    sim.run()                     # to TimeMax: final snapshot, as the command line

The files written (snapshots, energy.txt, info.txt, timings.txt, cpu.txt, restart files) are
the command line's, byte for byte: :class:`pygadget2.run.MainLoop` is the loop of both.

Under ``mpiexec -n N python script.py`` every rank creates its own :class:`Simulation`, and
every rank must call :meth:`Simulation.step` / :meth:`Simulation.run` together (they
communicate); :attr:`Simulation.particles` is *this rank's* particles (the domain
decomposition decides which; use ``sim.comm`` to combine).  An error on one rank raises there
(:class:`pygadget2.endrun.EndRun` with GADGET-2's message and error level); with several ranks
end the job then (``sim.comm.abort(code)``), as the command line does.

astropy is imported only by :meth:`ParticleSet.physical` and :meth:`UnitSystem.quantity`:
nothing in the solver uses it.
"""

import os
from dataclasses import dataclass, fields, replace
from typing import Any, Optional

import numpy as np

TYPE_NAMES = ("gas", "halo", "disk", "bulge", "stars", "bndry")

# snapshot block -> ParticleType attribute
BLOCK_ATTRIBUTES = {"POS": "pos", "VEL": "vel", "ID": "ids", "MASS": "mass", "U": "u",
                    "RHO": "rho", "HSML": "hsml", "POT": "pot", "ACCE": "acc",
                    "ENDT": "dentropy_dt", "TSTP": "timestep"}


# --- options ---------------------------------------------------------------------------------

def option_set_of(options):
    """The :class:`pygadget2.options.OptionSet` of `options`.

    Parameters
    ----------
    options : None, str, os.PathLike, list or dict
        None: ``Makefile.options`` of the current directory (as the command line).
        A path: a ``Makefile.options`` or GADGET-2 ``Makefile``.
        A list of flags (``"PMGRID=128"``, ``"-DPERIODIC"``, ``"UNEQUALSOFTENINGS"``) or a dict
        (``{"PMGRID": 128, "PERIODIC": True}``; False or None leaves a flag out).

    Raises
    ------
    pygadget2.options.OptionsError
        Unknown flags, bad values, combinations GADGET-2 does not build.
    """
    from . import options as opt

    if options is None:
        options = "Makefile.options"
    if isinstance(options, (str, os.PathLike)):
        return opt.read_options(options)
    if isinstance(options, dict):
        tokens = ["-D%s" % name if value is True else "-D%s=%s" % (name, value)
                  for name, value in options.items() if value is not None and value is not False]
        source = "<options dict>"
    elif isinstance(options, (list, tuple)):
        tokens = [flag if flag.startswith("-D") else "-D" + flag for flag in map(str, options)]
        source = "<options list>"
    else:
        raise TypeError("options: expected a file path, a list or a dict of OPT flags, got %r" % (options,))
    return opt.parse_options("".join("OPT += %s\n" % token for token in tokens), source)


# --- units -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class UnitSystem:
    """A run's units (GADGET-2's `UnitLength_in_cm` ...), and for comoving runs the Hubble
    parameter h and the scale factor a that turn snapshot values into physical ones."""

    length_in_cm: float
    mass_in_g: float
    velocity_in_cm_per_s: float
    comoving: bool = False
    hubble_param: float = 1.0
    scale_factor: float = 1.0

    @property
    def time_in_s(self) -> float:
        return self.length_in_cm / self.velocity_in_cm_per_s

    def factor(self, attribute: str):
        """(factor, cgs unit string) turning a :class:`ParticleType` attribute into physical
        cgs units, or None where no physical meaning is defined (comoving ACCE/TSTP, ENDT, IDs).

        Comoving runs (GADGET-2's conventions): positions and smoothing lengths are comoving
        in units of UnitLength/h, snapshot velocities are u = v_pec / sqrt(a), masses in
        UnitMass/h, densities comoving in h^2 UnitMass/UnitLength^3, the potential is a times
        the peculiar one.  Newtonian runs: internal units times the unit (h and a do not enter).
        """
        L, M, V = self.length_in_cm, self.mass_in_g, self.velocity_in_cm_per_s
        h, a = (self.hubble_param, self.scale_factor) if self.comoving else (1.0, 1.0)
        table = {
            "pos": (L * a / h, "cm"), "hsml": (L * a / h, "cm"),
            "vel": (V * np.sqrt(a), "cm / s"), "mass": (M / h, "g"),
            "u": (V * V, "cm2 / s2"), "rho": (M / L ** 3 * h * h / a ** 3, "g / cm3"),
            "pot": (V * V / a, "cm2 / s2"),
        }
        if not self.comoving:
            table["acc"] = (V * V / L, "cm / s2")
            table["timestep"] = (self.time_in_s, "s")
        return table.get(attribute)

    def quantity(self, attribute: str, values):
        """`values` of `attribute` as an astropy Quantity in cgs (None if :meth:`factor` is)."""
        import astropy.units as u

        spec = self.factor(attribute)
        if spec is None or values is None:
            return None
        factor, unit = spec
        return (np.asarray(values, dtype=np.float64) * factor) * u.Unit(unit)


def unit_system_of(run) -> UnitSystem:
    p = run.params
    return UnitSystem(length_in_cm=float(p.UnitLength_in_cm), mass_in_g=float(p.UnitMass_in_g),
                      velocity_in_cm_per_s=float(p.UnitVelocity_in_cm_per_s),
                      comoving=bool(p.ComovingIntegrationOn), hubble_param=float(p.HubbleParam),
                      scale_factor=float(run.state.time) if p.ComovingIntegrationOn else 1.0)


# --- particles -------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParticleType:
    """The particles of one GADGET type on this rank, with the values a snapshot written now
    would contain (float32 as in snapshots; velocities synchronised to the current time).

    Attributes
    ----------
    type : int
        GADGET particle type (0 gas, 1 halo, 2 disk, 3 bulge, 4 stars, 5 bndry).
    pos, vel : ndarray (n, 3)
    ids : ndarray (n,)
    mass : ndarray (n,)
    u, rho, hsml : ndarray (n,) or None
        Gas only: specific internal energy, density, smoothing length.
    pot, acc, dentropy_dt, timestep : ndarray or None
        Present when the options add the POT / ACCE / ENDT / TSTP blocks.
    """

    type: int
    pos: Any
    vel: Any
    ids: Any
    mass: Any
    u: Any = None
    rho: Any = None
    hsml: Any = None
    pot: Any = None
    acc: Any = None
    dentropy_dt: Any = None
    timestep: Any = None

    @property
    def n(self) -> int:
        return len(self.ids)


class ParticleSet:
    """This rank's particles by type: ``particles[1]`` or ``particles["halo"]`` is a
    :class:`ParticleType`; iterating gives the types present.  Values in internal units;
    :meth:`physical` gives them as astropy quantities in cgs units."""

    def __init__(self, by_type, units: UnitSystem, with_units: bool = False):
        self._by_type = dict(by_type)
        self.units = units
        self.with_units = with_units

    def __getitem__(self, key) -> ParticleType:
        ptype = TYPE_NAMES.index(key) if isinstance(key, str) else int(key)
        if ptype not in self._by_type:
            raise KeyError("no particles of type %r on this rank (present: %s)"
                           % (key, sorted(self._by_type)))
        return self._by_type[ptype]

    def __contains__(self, key) -> bool:
        return (TYPE_NAMES.index(key) if isinstance(key, str) else int(key)) in self._by_type

    def __iter__(self):
        return iter(self._by_type[t] for t in sorted(self._by_type))

    def __len__(self) -> int:
        return len(self._by_type)

    @property
    def types(self):
        return sorted(self._by_type)

    def physical(self) -> "ParticleSet":
        """The same particles with astropy Quantities in cgs units (see
        :meth:`UnitSystem.factor`; IDs stay integers, values without a physical unit are None)."""
        if self.with_units:
            return self
        converted = {}
        for t, part in self._by_type.items():
            values = {f.name: self.units.quantity(f.name, getattr(part, f.name))
                      for f in fields(part) if f.name not in ("type", "ids")}
            converted[t] = replace(part, **values)
        return ParticleSet(converted, self.units, with_units=True)


def particles_of(run) -> ParticleSet:
    """This rank's particles of `run` as the snapshot blocks (:func:`pygadget2.io.local_blocks`)
    would write them now, with the masses of mass-table types filled in."""
    from .io import local_blocks

    blocks = local_blocks(run)
    P = run.P
    by_type = {}
    for t in range(6):
        idx = np.flatnonzero(P.type == t)
        if idx.size == 0:
            continue
        values = {attr: blocks[name][t] for name, attr in BLOCK_ATTRIBUTES.items()
                  if t in blocks.get(name, {})}
        values.setdefault("mass", P.mass[idx].astype(np.float32))
        by_type[t] = ParticleType(type=t, **values)
    return ParticleSet(by_type, unit_system_of(run))


# --- the simulation --------------------------------------------------------------------------

class Simulation:
    """A GADGET-2 run driven from Python.

    Parameters
    ----------
    paramfile : str or os.PathLike
        A GADGET-2 parameter file (unchanged: the API needs no new tags).
    options : None, str, os.PathLike, list or dict, optional
        The compile-time options (:func:`option_set_of`); default ``Makefile.options`` of the
        current directory, as the command line.  One option set per process: a second
        Simulation with other options raises RuntimeError.
    restart_flag : int, optional
        GADGET-2's RestartFlag: 0 start from the ICs, 1 continue from the restart files, 2 from
        the snapshot named by InitCondFile.
    external : ExternalPotential, Component, list of Components or path, optional
        A fixed external potential (:mod:`pygadget2.external`) added to gravity; a path names
        an external-potential file.  Give it again when continuing (restart_flag 1).
    comm : optional
        The communication layer (:mod:`pygadget2.comm`); default MPI (mpi4py), which is one
        rank without mpiexec.

    Raises
    ------
    pygadget2.endrun.EndRun
        What ends the command line with GADGET-2's message (bad parameters, ICs, ...);
        ``str(error)`` is the message, ``error.code`` GADGET-2's error level.
    pygadget2.options.OptionsError
        Problems in the options.

    Notes
    -----
    The constructor runs GADGET-2's `begrun()`: it reads the parameters and ICs, computes
    nothing yet and opens the log files in OutputDir.  Standard output is the command line's.
    """

    def __init__(self, paramfile, options=None, restart_flag: int = 0, external=None, comm=None):
        from .external import as_external
        from .main import activate_and_list, prepare_process, start_run
        from .run import MainLoop

        prepare_process()
        if comm is None:
            from .comm import MPIComm

            comm = MPIComm()
        self.comm = comm
        cfg = activate_and_list(comm, option_set_of(options))
        self.run_state = start_run(comm, cfg, os.fspath(paramfile), int(restart_flag), as_external(external))
        self._loop = MainLoop(self.run_state)

    # --- driving ---
    def step(self) -> bool:
        """Execute one GADGET-2 timestep (the body of run.c's loop: drift to the next sync
        point writing the snapshots due, domain decomposition, forces, energy statistics, kick).

        At the end of the run (TimeMax reached) this also writes the final restart files and the
        final snapshot, exactly as the command line.  A stop file or the CPU-time limit ends
        the run as there (restart files written, nothing more).

        Returns
        -------
        bool
            True while the run goes on; False once it has ended (then step() does nothing).
        """
        going_on = self._loop.step()
        if not going_on:
            self.close()  # as the command line after run()
        return going_on

    def run(self, until: Optional[float] = None) -> "Simulation":
        """Execute timesteps to the end of the run (TimeMax), or until the simulation time is
        at least `until` (the time of the sync point reached; steps are not cut short).

        Parameters
        ----------
        until : float, optional
            Simulation time (the scale factor in comoving runs) to stop at.

        Returns
        -------
        Simulation
            self, so that ``Simulation(...).run().particles`` works.
        """
        while not self.finished and (until is None or self.time < until):
            self.step()
        return self

    def close(self) -> None:
        """Close the log files (done by :meth:`step` when the run ends; for a run left
        unfinished, call it or use the Simulation as a context manager)."""
        logs = self.run_state.logs
        if logs is not None:
            logs.close()
            self.run_state.logs = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # --- state ---
    @property
    def finished(self) -> bool:
        """True once the run has ended (TimeMax reached, stop file or CPU-time limit)."""
        return self._loop.finished

    @property
    def time(self) -> float:
        """GADGET-2's `All.Time` (the scale factor in comoving runs)."""
        return float(self.run_state.state.time)

    @property
    def step_number(self) -> int:
        """Number of timesteps done (GADGET-2's `NumCurrentTiStep`)."""
        return int(self.run_state.state.num_current_ti_step)

    @property
    def params(self):
        """The parameters read from the parameter file (attributes named as GADGET-2's tags)."""
        return self.run_state.params

    @property
    def config(self):
        """The active option set (the generated config module: one attribute per flag)."""
        return self.run_state.cfg

    @property
    def units(self) -> UnitSystem:
        """The run's :class:`UnitSystem` now (for comoving runs it includes the current a)."""
        return unit_system_of(self.run_state)

    @property
    def G(self) -> float:
        """The gravitational constant in internal units (GADGET-2's `All.G`)."""
        return float(self.run_state.units.G)

    @property
    def particles(self) -> ParticleSet:
        """This rank's particles by type, as a snapshot written now would contain them (numpy
        arrays, internal units); ``.physical()`` for astropy quantities in cgs units."""
        return particles_of(self.run_state)
