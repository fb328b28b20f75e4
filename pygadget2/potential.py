"""Gravitational potential of all particles: GADGET-2's `potential.c` (spec: algorithms.md §7,
logs.md §7.5).

`compute_potential(run)`: comoving → set_softenings; rebuild the tree if flagged; a potential
walk (same opening criteria as the force walk, `forcetree.walk` with `want_pot`) for
every particle; then, in GADGET's order and with FLOAT rounding at each store:
`Potential += Mass/SofteningTable[type]` (self term), the comoving periodic constant, `*= G`,
(PM potentials: later issues), the vacuum terms `−0.5·Ω0·H0²·|x|²` (comoving, not PERIODIC) or
`−0.5·ΩΛ·H0²·|x|²` (non-comoving, if ΩΛ ≠ 0).  NOGRAVITY: all potentials 0.
Time goes to the cpu counter Potential (tree construction also to TreeConstruction).
"""

import math
import time

import numpy as np

from . import forcetree, gravtree


def compute_potential(run):
    cfg = gravtree._cfg(run)
    P = run.P
    st = run.state
    fdt = P.potential.dtype
    if getattr(cfg, "NOGRAVITY", False):
        P.potential[:] = 0
        return
    t0 = time.perf_counter()
    root = run.comm.rank == 0
    p = run.params
    comoving = bool(int(getattr(p, "ComovingIntegrationOn", 0)))
    if comoving or not np.any(st.softening_table):
        gravtree.set_softenings(run)
    if root:
        print("Start computation of potential for all particles...", flush=True)
    gravtree.rebuild_if_flagged(run)
    gravtree._check_periodic(run, cfg)
    targets = np.arange(P.n)
    hsml = run.SphP.hsml if (run.SphP is not None and run.n_gas > 0) else None
    _acc, pot, _cost, _exp = forcetree.walk(
        run.tree, P, hsml, run.n_gas, targets, st.force_softening, st.err_tol_theta,
        float(p.ErrTolForceAcc), True, getattr(cfg, "UNEQUALSOFTENINGS", False),
        getattr(cfg, "ADAPTIVE_GRAVSOFT_FORGAS", False), periodic=getattr(cfg, "PERIODIC", False),
        boxsize=float(getattr(p, "BoxSize", 0.0) or 0.0), ntask=run.comm.size,
        domain_task=run.domain.domain_task if run.domain is not None else None)
    G = float(run.units.G)
    hubble = float(run.units.Hubble)
    phi = pot.astype(fdt)
    phi = (phi.astype(np.float64) + P.mass.astype(np.float64) / st.softening_table[P.type]).astype(fdt)
    if comoving and int(getattr(p, "PeriodicBoundariesOn", 0)):
        const = math.pow(float(p.Omega0) * 3 * hubble * hubble / (8 * math.pi * G), 1.0 / 3)
        phi = (phi.astype(np.float64)
               - 2.8372975 * np.power(P.mass.astype(np.float64), 2.0 / 3) * const).astype(fdt)
    phi = (phi.astype(np.float64) * G).astype(fdt)
    if comoving:
        if not getattr(cfg, "PERIODIC", False):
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
