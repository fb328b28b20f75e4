"""Driver of the long-range PM force: GADGET-2's `longrange.c` (`long_range_init`,
`long_range_init_regionsize`, `long_range_force`) and the PM part of `potential.c` (spec:
algorithms.md §5, §6, §7; options.md PMGRID, PLACEHIGHRESREGION).

* PERIODIC: the periodic mesh (`pm_periodic`), with PLACEHIGHRESREGION also the non-periodic
  high-resolution mesh on the zoom region (`pm_nonperiodic`, grid 1);
* otherwise the non-periodic coarse mesh (grid 0) and with PLACEHIGHRESREGION grid 1; a particle
  outside a mesh region makes the region (and its Green's functions) be set up again and the
  mesh computed once more (endrun 68687/68688 if that fails too); then the vacuum background
  terms `+0.5·H0²·Ω0·x` (comoving) or `+ΩΛ·H0²·x` (Newtonian) are added to `GravPM`.

The split scales `Asmth`, `Rcut` and the mesh regions live in `run.pm` (:class:`PMState`, saved
in restart files as GADGET-2 saves them in All), the meshes themselves in `run.pm_mesh`
(:class:`PMMeshes`, set up at every start); the tree's short-range walk gets the split per
target type through :func:`shortrange_walk_fields`.
"""

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .endrun import EndRun


@dataclass
class PMState:
    """GADGET-2's All.Asmth[2], All.Rcut[2] and the mesh regions (All.Xmintot, Xmaxtot, Corner,
    UpperCorner, TotalMeshSize): part of the run state (restart files)."""

    asmth: list = field(default_factory=lambda: [0.0, 0.0])
    rcut: list = field(default_factory=lambda: [0.0, 0.0])
    xmintot: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    xmaxtot: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    corner: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    uppercorner: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    total_mesh_size: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass
class PMMeshes:
    """The statics of the PM files, set up at every start (GADGET-2's FFTW plans, slab layout,
    Green's functions, first-allocation flags) and the short-range walk's erfc tables."""

    periodic: Any = None  # pm_periodic.PeriodicPM
    nonperiodic: Any = None  # pm_nonperiodic.NonPeriodicPM
    first_alloc: dict = field(default_factory=dict)  # allocation messages printed once
    buffers: Any = None  # pm_mesh.MeshBuffers: the meshes' memory, kept between PM steps
    shortrange: tuple = None  # (force, potential) tables of forcetree.shortrange_tables


def check_gravity_setup(run) -> None:
    """Set-ups GADGET-2 cannot run (it divides by zero, reads outside its tables or silently
    drops forces), refused before anything is written: PERIODIC with BoxSize ≤ 0; with PMGRID
    ASMTH ≤ 0 (the short-range table index `(int)(0.5/Asmth·NTAB/3·r)` becomes infinite or
    negative) or RCUT ≤ 0 (every node of the short-range walk is discarded)."""
    cfg = run.cfg
    problems = []
    if cfg.PERIODIC and not float(run.params.BoxSize) > 0:
        problems.append("PERIODIC needs a positive BoxSize (the parameter file %s has BoxSize %s)"
                        % (run.parameter_file or "", run.params.BoxSize))
    if cfg.PMGRID:
        problems.extend(_split_problems(cfg))
    if problems:
        raise EndRun(1, "".join("pygadget2: %s. Nothing was written.\n" % p for p in problems), collective=True)


def _split_problems(cfg):
    problems = []
    if not float(cfg.ASMTH) > 0:
        problems.append("ASMTH=%g: the split scale must be positive (GADGET-2 would index its "
                        "short-range table with an infinite or negative value and crash)" % float(cfg.ASMTH))
    if not float(cfg.RCUT) > 0:
        problems.append("RCUT=%g: the short-range cut-off must be positive (GADGET-2's tree walk "
                        "would discard every node)" % float(cfg.RCUT))
    return problems


def long_range_init(run) -> None:
    """`long_range_init()` (begrun, before the ICs are read)."""
    from .forcetree import shortrange_tables

    cfg = run.cfg
    run.pm = PMState()  # a restart (after this) puts the saved one in its place
    from .pm_mesh import MeshBuffers

    run.pm_mesh = PMMeshes(shortrange=shortrange_tables(), buffers=MeshBuffers())
    if cfg.PERIODIC:
        from .pm_periodic import pm_init_periodic

        run.pm_mesh.periodic = pm_init_periodic(run)
    if not cfg.PERIODIC or cfg.PLACEHIGHRESREGION:
        from .pm_nonperiodic import pm_init_nonperiodic

        run.pm_mesh.nonperiodic = pm_init_nonperiodic(run)


def long_range_init_regionsize(run) -> None:
    """`long_range_init_regionsize()` (begrun, after the ICs): the non-periodic mesh regions
    and their Green's functions."""
    if run.pm_mesh.nonperiodic is None:
        return
    from .pm_nonperiodic import pm_init_regionsize, pm_setup_nonperiodic_kernel

    if run.restart_flag != 1:
        pm_init_regionsize(run)
    pm_setup_nonperiodic_kernel(run)


def _nonperiodic_with_retry(run, grid, compute, code, kernels=True):
    """Run `compute(grid)`; if a particle lies outside the region: new regions (and kernels),
    once more; still outside -> endrun(code)."""
    from .pm_nonperiodic import pm_init_regionsize, pm_setup_nonperiodic_kernel

    if compute(grid):
        pm_init_regionsize(run)
        if kernels:
            pm_setup_nonperiodic_kernel(run)
        if compute(grid):
            raise EndRun(code, "", collective=True)


def long_range_force(run) -> None:
    """`long_range_force()`: GravPM of every local particle."""
    cfg = run.cfg
    P = run.P
    P.grav_pm[:] = 0
    if cfg.NOGRAVITY:
        return
    highres = bool(cfg.PLACEHIGHRESREGION)
    if cfg.PERIODIC:
        from .pm_periodic import pmforce_periodic

        pmforce_periodic(run)
        if highres:
            _force_grid(run, 1, 68686)
        return
    _force_grid(run, 0, 68687)
    if highres:
        from .pm_nonperiodic import pm_init_regionsize, pm_setup_nonperiodic_kernel, pmforce_nonperiodic

        if pmforce_nonperiodic(run, 1):  # both meshes again on the new regions
            pm_init_regionsize(run)
            pm_setup_nonperiodic_kernel(run)
            P.grav_pm[:] = 0
            if pmforce_nonperiodic(run, 0) + pmforce_nonperiodic(run, 1):
                raise EndRun(68688, "", collective=True)
    _background_terms(run)


def _force_grid(run, grid, code):
    from .pm_nonperiodic import pmforce_nonperiodic

    _nonperiodic_with_retry(run, grid, lambda g: pmforce_nonperiodic(run, g), code)


def _background_terms(run) -> None:
    """Vacuum boundaries: `GravPM += 0.5·H0²·Ω0·x` (comoving) or `ΩΛ·H0²·x` (FLOAT)."""
    p = run.params
    hubble = float(run.units.Hubble)
    if p.ComovingIntegrationOn:
        fac = 0.5 * hubble * hubble * float(p.Omega0)
    else:
        fac = float(p.OmegaLambda) * hubble * hubble
    P = run.P
    P.grav_pm[:] = (P.grav_pm.astype(np.float64) + fac * P.pos.astype(np.float64)).astype(P.grav_pm.dtype)


def long_range_potential(run) -> None:
    """The PM part of `compute_potential()`: the mesh potentials added to `Potential`."""
    cfg = run.cfg
    if cfg.PERIODIC:
        from .pm_periodic import pmpotential_periodic

        pmpotential_periodic(run)
        if cfg.PLACEHIGHRESREGION:
            _potential_grid(run, 1, 88686, kernels=True)
        return
    _potential_grid(run, 0, 88687, kernels=True)
    if cfg.PLACEHIGHRESREGION:
        _potential_grid(run, 1, 88688, kernels=False)


def _potential_grid(run, grid, code, kernels):
    from .pm_nonperiodic import pmpotential_nonperiodic

    _nonperiodic_with_retry(run, grid, lambda g: pmpotential_nonperiodic(run, g), code, kernels=kernels)


def shortrange_walk_fields(run) -> dict:
    """The WalkParams fields of the short-range walk: Rcut, Rcut² and 0.5/Asmth·(NTAB/3.0) of
    each target type (index 1 for the PLACEHIGHRESREGION types), and the erfc tables."""
    from .forcetree import NTAB

    mask = int(run.cfg.PLACEHIGHRESREGION)
    rcut = np.zeros(6)
    rcut2 = np.zeros(6)
    asmthfac = np.zeros(6)
    for t in range(6):
        k = 1 if (1 << t) & mask else 0
        rcut[t] = run.pm.rcut[k]
        rcut2[t] = rcut[t] * rcut[t]
        asmthfac[t] = 0.5 / run.pm.asmth[k] * (NTAB / 3.0)
    force, potential = run.pm_mesh.shortrange
    return dict(rcut=rcut, rcut2=rcut2, asmthfac=asmthfac, shortrange_force=force, shortrange_pot=potential)
