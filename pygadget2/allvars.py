"""Shapes of the run state: GADGET-2's `allvars.h` / `allvars.c` (spec: formats.md §7 and
Appendix A for the C structs, algorithms.md §1 for the constants).

GADGET-2 keeps everything in globals (`All`, `P[]`, `SphP[]`).  Here:

* :class:`Particles` – the local particles of one rank as a structure of numpy arrays (GADGET's
  `struct particle_data`), gas first (indices `0 .. n_gas-1`), as in GADGET-2;
* :class:`SphParticles` – the SPH fields of the local gas particles (`struct sph_particle_data`);
* :class:`TimeState` – the mutable scalars of `All` that the run loop advances (time, integer
  timeline, counters, CPU accounting);
* :class:`Run` – the one run object handed to every driver: parameters, compiled options,
  units, the particle arrays, the time state, the log files and the communicator.

Field names follow GADGET-2's names in snake_case (`Ti_endstep` -> `ti_endstep`).  Storage
precision is GADGET's `FLOAT` (float32, float64 with DOUBLEPRECISION); integer timeline values
are int32 as in GADGET-2.  Nothing here is a module-level mutable global.
"""

import time
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Optional

import numba
import numpy as np

# --- constants of allvars.h (spec algorithms.md §1) -------------------------------------
GRAVITY = 6.672e-8
BOLTZMANN = 1.3806e-16
PROTONMASS = 1.6726e-24
HYDROGEN_MASSFRAC = 0.76
HUBBLE = 3.2407789e-18
SEC_PER_MEGAYEAR = 3.155e13
SEC_PER_YEAR = 3.155e7
SOLAR_MASS = 1.989e33
CM_PER_MPC = 3.085678e24

TIMEBASE = 1 << 28
MAXTOPNODES = 200000
BITS_PER_DIMENSION = 18
PEANOCELLS = 1 << (3 * BITS_PER_DIMENSION)
RNDTABLE = 3000
MAX_REAL_NUMBER = 1e37
MIN_REAL_NUMBER = 1e-37
MAXLEN_FILENAME = 100
MAX_NGB = 20000
MAXLEN_OUTPUTLIST = 500
DRIFT_TABLE_LENGTH = 1000
MAXITER = 150
NTAB = 1000
EN = 64
TOPNODEFACTOR = 20.0
REDUC_FAC = 0.98

TYPE_NAMES = ("gas", "halo", "disk", "bulge", "stars", "bndry")


def gamma_of(isotherm_eqs: bool) -> float:
    """GADGET's GAMMA: 5/3, or 1 with ISOTHERM_EQS."""
    return 1.0 if isotherm_eqs else 5.0 / 3


# pygadget2's elementwise double-precision formulas over particles (snapshot blocks, PM kicks)
# run this many rows at a time: bounded temporaries, the same bits as all rows at once
ROW_SLICE = 1 << 16


def row_slices(n: int, size: int = ROW_SLICE):
    """slice(0, size), slice(size, 2 size), ... covering n rows."""
    return (slice(start, min(n, start + size)) for start in range(0, n, size))


# particle fields that exist only with an option (GADGET-2's struct members under #ifdef)
OPTIONAL_FIELDS = {"grav_pm": "PMGRID", "grav_accel_direct": "FORCETEST",
                   "flex_step_grp": "FLEXSTEPS", "aphys_old": "PSEUDOSYMMETRIC"}


class ParticleArrays(NamedTuple):
    """The arrays of :class:`Particles` as one argument for the numba kernels (numba compiles
    a NamedTuple of arrays into a struct of arrays: a new field is added here and in
    `Particles`, not in every kernel signature).  The IDs are not in the bundle: their type
    changes with LONGIDS, and the two kernels that read them take them as `rng.IdWords`
    (32-bit words, one type with or without LONGIDS), so that LONGIDS compiles nothing again."""

    pos: np.ndarray
    mass: np.ndarray
    vel: np.ndarray
    grav_accel: np.ndarray
    grav_pm: np.ndarray
    grav_accel_direct: np.ndarray
    potential: np.ndarray
    old_acc: np.ndarray
    type: np.ndarray
    ti_endstep: np.ndarray
    ti_begstep: np.ndarray
    grav_cost: np.ndarray
    flex_step_grp: np.ndarray
    aphys_old: np.ndarray


class SphArrays(NamedTuple):
    """The arrays of :class:`SphParticles` as one kernel argument (indexed by particle index:
    gas comes first in `P`)."""

    entropy: np.ndarray
    density: np.ndarray
    hsml: np.ndarray
    left: np.ndarray
    right: np.ndarray
    num_ngb: np.ndarray
    pressure: np.ndarray
    dt_entropy: np.ndarray
    hydro_accel: np.ndarray
    vel_pred: np.ndarray
    div_vel: np.ndarray
    curl_vel: np.ndarray
    rot: np.ndarray
    dhsml_density_factor: np.ndarray
    max_signal_vel: np.ndarray


_VECTOR_FIELDS = {"pos", "vel", "grav_accel", "grav_pm", "grav_accel_direct",
                  "hydro_accel", "vel_pred", "rot"}


PARALLEL_GATHER_MIN = 1 << 13  # rows below which a threaded gather does not pay


def permuted_rows(array, order):
    """`array[order]` (rows; `order` an int64 permutation): a threaded gather for 1-d and
    contiguous 2-d arrays of many rows, else np.take (for an (n, 3) field 2-5x faster than
    fancy indexing).  The same rows either way."""
    if order.shape[0] >= PARALLEL_GATHER_MIN and array.ndim in (1, 2) and array.flags.c_contiguous:
        out = np.empty((order.shape[0],) + array.shape[1:], array.dtype)
        if array.ndim == 1:
            _gather_1d(array, order, out)
        else:
            _gather_2d(array, order, out)
        return out
    return np.take(array, order, axis=0)


@numba.njit(cache=True, parallel=True)
def _gather_1d(array, order, out):
    for k in numba.prange(order.shape[0]):
        out[k] = array[order[k]]


@numba.njit(cache=True, parallel=True)
def _gather_2d(array, order, out):
    ncol = array.shape[1]
    for k in numba.prange(order.shape[0]):
        i = order[k]
        for c in range(ncol):
            out[k, c] = array[i, c]


class _Rows:
    """Row operations shared by the particle containers: every field is an array whose first
    axis is the particle index (fields of options that are off have no rows and stay so)."""

    def fields(self):
        return list(self.__dataclass_fields__)

    def _has_rows(self, array) -> bool:
        return array.shape[0] == self.n

    def take(self, index):
        """A new container with the rows `index` (a permutation, a mask or a slice)."""
        return type(self)(**{name: (array[index] if self._has_rows(array) else array)
                             for name, array in ((name, getattr(self, name)) for name in self.fields())})

    def reorder(self, order) -> None:
        """Permute all arrays (used by the Peano-Hilbert sort)."""
        for name in self.fields():
            array = getattr(self, name)
            if self._has_rows(array):
                setattr(self, name, permuted_rows(array, order))

    def concatenate(self, other):
        """Rows of `self` followed by the rows of `other` (same field set)."""
        return type(self)(**{name: (np.concatenate((getattr(self, name), getattr(other, name)))
                                    if self._has_rows(getattr(self, name)) else getattr(self, name))
                             for name in self.fields()})

    def keep_and_append(self, kept, records) -> None:
        """In place: the rows `kept` (an index array) followed by `records` (of a
        :meth:`record_dtype`), field by field, so that only one field is held twice at a time
        (the particle exchange; the same rows as ``take(kept).concatenate(unpacked(records))``)."""
        names = [name for name in self.fields() if self._has_rows(getattr(self, name))]
        missing = [name for name in names if name not in records.dtype.names]
        if missing and self.n > 0:
            raise ValueError("particle records without the fields %s" % ", ".join(missing))
        # an empty container cannot tell the fields of options that are off (no rows) from the
        # others: those the records do not carry are the former and keep their empty arrays
        names = [name for name in names if name in records.dtype.names]
        k = kept.shape[0]
        # `kept` is the identity but for the few places the exchange refilled (GADGET-2's
        # exchange moves the last particles into the gaps): a block copy and a gather of those
        moved = np.flatnonzero(kept != np.arange(k))
        sources = kept[moved]
        for name in names:
            array = getattr(self, name)
            new = np.empty((k + records.shape[0],) + array.shape[1:], array.dtype)
            new[:k] = array[:k]
            new[moved] = array[sources]
            new[k:] = records[name]
            setattr(self, name, new)

    def record_dtype(self) -> np.dtype:
        """A structured dtype with one record per particle (the fields that have rows): the
        unit of the particle exchange between ranks.  (Take it from a container with rows:
        with none, fields of options that are off cannot be told from the others.)"""
        return np.dtype([(name, getattr(self, name).dtype, getattr(self, name).shape[1:])
                         for name in self.fields() if self._has_rows(getattr(self, name))])

    def pack(self, index, dtype) -> np.ndarray:
        """The rows `index` (an index array) as records of `dtype` (a :meth:`record_dtype`)."""
        index = np.asarray(index, np.int64)
        out = np.empty(index.shape[0], dtype)
        for name in out.dtype.names:
            out[name] = getattr(self, name)[index]
        return out

    def unpacked(self, records: np.ndarray):
        """A new container (the field set of `self`) holding `records` (the fields missing from
        the records, those of options that are off, get no rows)."""
        values = {}
        for name in self.fields():
            array = getattr(self, name)
            if name in records.dtype.names:
                values[name] = np.ascontiguousarray(records[name], dtype=array.dtype)
            else:  # a field of an option that is off: no rows
                values[name] = array[:0]
        return type(self)(**values)


@dataclass
class Particles(_Rows):
    """Local particles (GADGET's `P[]`), gas first.  All arrays have length `n`."""

    pos: np.ndarray  # (n,3) FLOAT
    mass: np.ndarray  # (n,)  FLOAT
    vel: np.ndarray  # (n,3) FLOAT, the internal velocity u = a^2 dx/dt, half-step value
    grav_accel: np.ndarray  # (n,3) FLOAT
    grav_pm: np.ndarray  # (n,3) FLOAT (PMGRID)
    grav_accel_direct: np.ndarray  # (n,3) FLOAT (FORCETEST)
    potential: np.ndarray  # (n,)  FLOAT
    old_acc: np.ndarray  # (n,)  FLOAT
    id: np.ndarray  # (n,)  uint32, uint64 with LONGIDS
    type: np.ndarray  # (n,)  int32
    ti_endstep: np.ndarray  # (n,)  int32
    ti_begstep: np.ndarray  # (n,)  int32
    grav_cost: np.ndarray  # (n,)  float32
    flex_step_grp: np.ndarray  # (n,)  int32 (FLEXSTEPS)
    aphys_old: np.ndarray  # (n,)  float32 (PSEUDOSYMMETRIC)

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    @classmethod
    def empty(cls, n: int, float_dtype=np.float32, id_dtype=np.uint32, cfg=None) -> "Particles":
        """n particles, zeroed.  With an option set `cfg`, the fields of options that are off
        (OPTIONAL_FIELDS) get no rows at all: GADGET-2's struct has no such members either."""
        f = float_dtype

        def rows(name):
            flag = OPTIONAL_FIELDS.get(name)
            return 0 if (cfg is not None and flag is not None and not getattr(cfg, flag)) else n

        return cls(
            pos=np.zeros((n, 3), f),
            mass=np.zeros(n, f),
            vel=np.zeros((n, 3), f),
            grav_accel=np.zeros((n, 3), f),
            grav_pm=np.zeros((rows("grav_pm"), 3), f),
            grav_accel_direct=np.zeros((rows("grav_accel_direct"), 3), f),
            potential=np.zeros(n, f),
            old_acc=np.zeros(n, f),
            id=np.zeros(n, id_dtype),
            type=np.zeros(n, np.int32),
            ti_endstep=np.zeros(n, np.int32),
            ti_begstep=np.zeros(n, np.int32),
            grav_cost=np.ones(n, np.float32),
            flex_step_grp=np.zeros(rows("flex_step_grp"), np.int32),
            aphys_old=np.zeros(rows("aphys_old"), np.float32),
        )

    def arrays(self) -> ParticleArrays:
        """The kernel bundle of these arrays (views, no copies)."""
        return ParticleArrays(**{name: getattr(self, name) for name in ParticleArrays._fields})


@dataclass
class SphParticles(_Rows):
    """SPH data of the local gas particles (GADGET's `SphP[]`), length `n_gas`."""

    entropy: np.ndarray
    density: np.ndarray
    hsml: np.ndarray
    left: np.ndarray
    right: np.ndarray
    num_ngb: np.ndarray
    pressure: np.ndarray
    dt_entropy: np.ndarray
    hydro_accel: np.ndarray  # (n,3)
    vel_pred: np.ndarray  # (n,3)
    div_vel: np.ndarray
    curl_vel: np.ndarray
    rot: np.ndarray  # (n,3)
    dhsml_density_factor: np.ndarray
    max_signal_vel: np.ndarray

    @property
    def n(self) -> int:
        return self.entropy.shape[0]

    @classmethod
    def empty(cls, n: int, float_dtype=np.float32) -> "SphParticles":
        f = float_dtype
        return cls(**{name: np.zeros((n, 3) if name in _VECTOR_FIELDS else n, f)
                      for name in cls.__dataclass_fields__})

    def arrays(self) -> SphArrays:
        """The kernel bundle of these arrays (views, no copies)."""
        return SphArrays(**{name: getattr(self, name) for name in SphArrays._fields})


@dataclass
class Allocation:
    """GADGET-2's allocation sizes `All.MaxPart`, `All.MaxPartSph` and `MaxNodes`, in one place.

    GADGET-2 aborts when they are exceeded; pygadget2 grows them instead (and says so): they
    still decide what GADGET-2 prints and where it splits the domain (`maxload`)."""

    max_part: int = 0
    max_part_sph: int = 0
    max_nodes: int = 0

    @classmethod
    def of(cls, part_alloc_factor: float, tree_alloc_factor: float, tot_num_part: int,
           tot_n_gas: int, ntask: int) -> "Allocation":
        """`MaxPart = PartAllocFactor·(TotNumPart/NTask)` (integer division, C int conversion),
        `MaxPartSph` likewise for gas, `MaxNodes = TreeAllocFactor·MaxPart`."""
        max_part = int(part_alloc_factor * (int(tot_num_part) // ntask))
        max_part_sph = int(part_alloc_factor * (int(tot_n_gas) // ntask))
        return cls(max_part, max_part_sph, int(tree_alloc_factor * max_part))


@dataclass
class Units:
    """The unit system and derived constants of `set_units()` (algorithms.md §1)."""

    UnitLength_in_cm: float
    UnitMass_in_g: float
    UnitVelocity_in_cm_per_s: float
    UnitTime_in_s: float
    UnitTime_in_Megayears: float
    G: float
    UnitDensity_in_cgs: float
    UnitPressure_in_cgs: float
    UnitCoolingRate_in_cgs: float
    UnitEnergy_in_cgs: float
    Hubble: float
    MinEgySpec: float


@dataclass
class TimeState:
    """The scalars of GADGET's `All` that change while the run advances."""

    time: float = 0.0
    time_begin: float = 0.0
    time_max: float = 0.0
    time_step: float = 0.0
    timebase_interval: float = 0.0
    ti_current: int = 0
    ti_nextoutput: int = 0
    num_current_ti_step: int = 0
    snapshot_file_count: int = 0
    time_last_statistics: float = 0.0
    time_last_restart_file: float = 0.0
    pm_ti_begstep: int = 0
    pm_ti_endstep: int = 0
    present_min_step: int = 0
    present_max_step: int = 0
    dt_displacement: float = 0.0
    err_tol_theta: float = 0.0  # zeroed after the first walk with TypeOfOpeningCriterion 1
    tot_num_of_forces: int = 0
    num_forces_since_last_domain_decomp: int = 0
    num_force_update: int = 0
    flag_full_step: bool = False
    tree_reconstruct_flag: bool = True
    time_of_last_tree_construction: float = 0.0
    softening_table: np.ndarray = field(default_factory=lambda: np.zeros(6))
    force_softening: np.ndarray = field(default_factory=lambda: np.zeros(6))
    min_gas_hsml: float = 0.0
    mass_table: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tot_num_part: int = 0
    tot_n_gas: int = 0
    # cumulative timers of cpu.txt, in logs.md §4 column order
    cpu: dict = field(default_factory=lambda: dict.fromkeys(CPU_COUNTERS, 0.0))
    cpu_this_run: float = 0.0


CPU_COUNTERS = (
    "Total", "Gravity", "Hydro", "Domain", "Potential", "Predict", "TimeLine", "Snapshot",
    "TreeWalk", "TreeConstruction", "CommSum", "Imbalance", "HydCompWalk", "HydCommSumm",
    "HydImbalance", "EnsureNgb", "PM", "Peano",
)


@dataclass
class BunchSizes:
    """`allocate_commbuffers()`'s capacities of the communication buffer (particles per bunch)."""

    force: int = 0
    density: int = 0
    hydro: int = 0
    domain: int = 0


@dataclass
class Run:
    """The run object: everything a driver needs, passed explicitly.

    `params` is the parsed parameter file (attributes named as GADGET-2's tags), `cfg` the
    active compiled option set (the generated config module), `comm` the communication layer
    (:mod:`pygadget2.comm`).  The rest is what GADGET-2 keeps in globals: the particles, the
    time state, the allocation sizes, the random table, the tree and the domain, the drift
    tables, the open log files.
    """

    params: Any
    cfg: Any
    comm: Any
    parameter_file: str = ""
    restart_flag: int = 0
    second: Callable[[], float] = time.perf_counter  # GADGET's second(): the timer of cpu.txt
    units: Optional[Units] = None
    P: Optional[Particles] = None
    SphP: Optional[SphParticles] = None
    state: TimeState = field(default_factory=TimeState)
    alloc: Allocation = field(default_factory=Allocation)
    bunch_sizes: BunchSizes = field(default_factory=BunchSizes)
    rng: Any = None  # the ranlxd1 generator (rng.Ranlxd1), seeded 42 by begrun
    rnd_table: Any = None  # GADGET's RndTable (rng.RandomTable: drawn when read)
    drift_tables: Any = None  # driftfac.DriftTables (comoving runs)
    header_carry: bytes = bytes(64)  # header bytes 192..255 of the last IC header read
    flag_entropy_instead_u: int = 0  # the IC header's flag (carried into snapshots)
    checkpoint: Any = None  # restart.CheckpointInfo: run id, checkpoints written (restart files)
    logs: Any = None  # the open log files (energy/info/timings/cpu), rank 0 only
    tree: Any = None  # the current gravity tree (forcetree.Tree), rebuilt when flagged
    domain: Any = None  # the last domain decomposition (domain.DomainState)
    # ewald.EwaldTables (PERIODIC without PMGRID, or with FORCETEST): read or computed in begrun
    ewald: Any = field(default=None, metadata={"restart": "rebuilt"})
    pm: Any = None  # longrange.PMState (PMGRID): the split scales and mesh regions of All
    # longrange.PMMeshes (PMGRID): slab layout, Green's functions, set up in begrun
    pm_mesh: Any = field(default=None, metadata={"restart": "rebuilt"})
    # external.ExternalPotential (pygadget2 addition), given at start-up by the API or the
    # command line (also when continuing from restart files: it is not saved in them)
    external: Any = field(default=None, metadata={"restart": "rebuilt"})

    @property
    def n_gas(self) -> int:
        return 0 if self.SphP is None else self.SphP.n

    def sph_arrays(self) -> SphArrays:
        """The SPH kernel bundle; empty arrays of the FLOAT type when there is no gas."""
        if self.SphP is None:
            self.SphP = SphParticles.empty(0, self.cfg.FLOAT_DTYPE)
        return self.SphP.arrays()
