"""Gravitational potential of all particles: GADGET-2's `potential.c` (spec: algorithms.md §7,
logs.md §7.5).

`compute_potential(run)`: comoving → set_softenings; rebuild the tree if flagged; a potential
walk (same opening criteria as the force walk, `forcetree.walk` with `want_pot`; the
short-range variant with PMGRID, `m·potcorr` per interaction for PERIODIC without PMGRID) for
every particle; then, in GADGET's order and with FLOAT rounding at each store:
`Potential += Mass/SofteningTable[type]` (self term), the comoving periodic constant, `*= G`,
the PM potentials (`longrange.long_range_potential`), the vacuum terms `−0.5·Ω0·H0²·|x|²` (comoving, not PERIODIC) or
`−0.5·ΩΛ·H0²·|x|²` (non-comoving, if ΩΛ ≠ 0).  NOGRAVITY: all potentials 0.
Time goes to the cpu counter Potential (tree construction also to TreeConstruction).
"""

import math
import time

import numba
import numpy as np

from . import gravtree


@numba.njit(cache=True)
def _pow_each(values, exponent):
    """C's `pow(x, e)` of each value (libm, as GADGET-2: numpy's vectorised power may round
    differently in the last bit on some CPUs)."""
    out = np.empty(values.size, np.float64)
    for i in range(values.size):
        out[i] = math.pow(np.float64(values[i]), exponent)
    return out


def compute_potential(run):
    cfg = run.cfg
    P = run.P
    st = run.state
    fdt = P.potential.dtype
    if cfg.NOGRAVITY:
        P.potential[:] = 0
        return
    t0 = time.perf_counter()
    root = run.comm.rank == 0
    p = run.params
    comoving = bool(p.ComovingIntegrationOn)
    if comoving:
        gravtree.set_softenings(run)
    if root:
        print("Start computation of potential for all particles...", flush=True)
    gravtree.rebuild_if_flagged(run)
    phi, _cost = gravtree.walk_with_exports(run, np.arange(P.n), True, gravtree.GravityWalk())
    G = float(run.units.G)
    hubble = float(run.units.Hubble)
    phi = (phi.astype(np.float64) + P.mass.astype(np.float64) / st.softening_table[P.type]).astype(fdt)
    if comoving and int(p.PeriodicBoundariesOn):
        const = math.pow(float(p.Omega0) * 3 * hubble * hubble / (8 * math.pi * G), 1.0 / 3)
        phi = (phi.astype(np.float64)
               - 2.8372975 * _pow_each(P.mass, 2.0 / 3) * const).astype(fdt)
    phi = (phi.astype(np.float64) * G).astype(fdt)
    if cfg.PMGRID:
        from .longrange import long_range_potential

        P.potential[:] = phi
        long_range_potential(run)  # adds the PM potentials (the tree is rebuilt afterwards)
        phi = P.potential.copy()
    if comoving:
        if not cfg.PERIODIC:
            fac = -0.5 * float(p.Omega0) * hubble * hubble
            phi = (phi.astype(np.float64) + fac * _r2(P.pos)).astype(fdt)
    else:
        fac = -0.5 * float(p.OmegaLambda) * hubble * hubble
        if fac != 0:
            phi = (phi.astype(np.float64) + fac * _r2(P.pos)).astype(fdt)
    P.potential[:] = phi
    if root:
        print("potential done.", flush=True)
    st.cpu["Potential"] += time.perf_counter() - t0


def _r2(pos):
    """Σ_k Pos_k·Pos_k with the FLOAT products summed in double, as potential.c does."""
    sq = pos * pos  # FLOAT products
    return sq[:, 0].astype(np.float64) + sq[:, 1] + sq[:, 2]
