"""Small gas runs for the SPH unit tests: an `allvars.Run` of gas particles (lattices, random
clouds) put through GADGET-2's start-up steps up to the first density and hydro forces, without
files (see `gravity_config.make_run`)."""

import types

import numpy as np

from gravity_config import make_cfg, make_run
from pygadget2 import density, domain, forcetree, gravtree, hydra, init
from pygadget2.allvars import SphParticles


def gas_params(**overrides):
    """The parameters the SPH start-up reads (gassphere's values unless overridden)."""
    params = dict(DesNumNgb=50, MaxNumNgbDeviation=1.0, ArtBulkViscConst=0.8, ComovingIntegrationOn=0,
                  BoxSize=0.0, Omega0=0.0, OmegaLambda=0.0, TreeDomainUpdateFrequency=0.1, ErrTolTheta=0.5,
                  PartAllocFactor=2.0, TreeAllocFactor=2.0, MinGasHsmlFractional=0.0, SofteningGas=0.004,
                  SofteningHalo=0, SofteningDisk=0, SofteningBulge=0, SofteningStars=0, SofteningBndry=0,
                  UnitLength_in_cm=1.0, UnitMass_in_g=1.0, UnitVelocity_in_cm_per_s=1.0,
                  GravityConstantInternal=1.0, TimeBegin=0.0, TimeMax=1.0)
    params.update(overrides)
    return types.SimpleNamespace(**params)


def gas_run(pos, vel=None, mass=None, entropy=1.0, flags=None, **params):
    """A Run of gas particles at `pos` (float32), domain decomposed, with the gas tree built and
    first smoothing lengths and densities as init() makes them (`entropy` is the entropic
    function A of every particle)."""
    n = pos.shape[0]
    vel = np.zeros((n, 3)) if vel is None else vel
    mass = np.full(n, 1.0 / n) if mass is None else mass
    cfg = make_cfg(**dict({"PEANOHILBERT": True}, **(flags or {})))
    run = make_run(np.asarray(pos, np.float32), np.asarray(vel, np.float32), np.arange(1, n + 1, dtype=np.uint32),
                   np.asarray(mass, np.float32), np.zeros(n, np.int32), gas_params(**params), cfg)
    run.SphP = SphParticles.empty(n, cfg.FLOAT_DTYPE)
    run.SphP.entropy[:] = entropy
    run.state.time_begin = run.state.time = 0.0
    run.state.timebase_interval = 1.0 / (1 << 28)
    gravtree.set_softenings(run)
    init._reset_gas(run)
    run.state.num_forces_since_last_domain_decomp = 1 + n
    domain.domain_decomposition(run)
    init.ngb_treebuild(run)
    init.setup_smoothinglengths(run)
    return run


def hydro_forces(run):
    """accel.c's gas block after the densities: force_update_hmax, then hydro_force()."""
    forcetree.update_hmax_all(run.tree, run.SphP.hsml, run.comm)
    hydra.hydro_force(run)


def lattice(n_side, spacing=1.0, origin=0.5):
    """A cubic lattice of n_side^3 points (float32), in PH-independent x-y-z order."""
    g = (np.arange(n_side) + origin) * spacing
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1).astype(np.float32)


def redo_density(run):
    """density() once more on the current smoothing lengths (all particles active)."""
    density.density(run)
