"""The drift: GADGET-2's `predict.c` (`move_particles`, `do_box_wrapping`) (spec:
algorithms.md §8.4, §3.5; options.md PERIODIC / LONG_X).

Rounding as in GADGET-2: `Pos` (FLOAT) += `Vel`·Δd is evaluated in double and rounded once to
FLOAT.  If the tree is kept (no domain decomposition due), its nodes are drifted too and their
lengths updated (`forcetree.drift_nodes` / `update_len`).  Periodic positions are *not* wrapped
here (only before a domain decomposition and in the POS output), exactly as in GADGET-2.
"""

import math
from typing import NamedTuple

from numba import njit

from .allvars import gamma_of
from .timestep import tree_is_kept


class DriftConfig(NamedTuple):
    """The constants of one drift from ti0 to ti1, as one kernel argument."""

    dt_drift: float
    dt_gravkick: float
    dt_hydrokick: float
    ti1: int
    interval: float
    min_gas_hsml: float
    gamma: float
    use_pm: bool


@njit(cache=True)
def drift_kernel(p, s, d):
    """Drift the particle bundle `p` (and predict the gas quantities of `s`) by `d`."""
    for i in range(p.pos.shape[0]):
        for k in range(3):
            p.pos[i, k] = p.pos[i, k] + p.vel[i, k] * d.dt_drift
        if p.type[i] == 0:
            _predict_gas(i, p, s, d)


@njit(cache=True, inline="always")
def _predict_gas(i, p, s, d):
    for k in range(3):
        if d.use_pm:
            s.vel_pred[i, k] = s.vel_pred[i, k] + ((p.grav_accel[i, k] + p.grav_pm[i, k]) * d.dt_gravkick
                                                   + s.hydro_accel[i, k] * d.dt_hydrokick)
        else:
            s.vel_pred[i, k] = s.vel_pred[i, k] + (p.grav_accel[i, k] * d.dt_gravkick
                                                   + s.hydro_accel[i, k] * d.dt_hydrokick)
    s.density[i] = s.density[i] * math.exp(-s.div_vel[i] * d.dt_drift)
    s.hsml[i] = s.hsml[i] * math.exp(0.333333333333 * s.div_vel[i] * d.dt_drift)
    if s.hsml[i] < d.min_gas_hsml:
        s.hsml[i] = d.min_gas_hsml
    dt_entr = (d.ti1 - (p.ti_begstep[i] + p.ti_endstep[i]) // 2) * d.interval
    s.pressure[i] = (s.entropy[i] + s.dt_entropy[i] * dt_entr) * s.density[i] ** d.gamma


def drift_factors(run, ti0: int, ti1: int):
    """(dt_drift, dt_gravkick, dt_hydrokick) for a drift from ti0 to ti1."""
    if run.params.ComovingIntegrationOn:
        from . import driftfac

        return (driftfac.get_drift_factor(run, ti0, ti1), driftfac.get_gravkick_factor(run, ti0, ti1),
                driftfac.get_hydrokick_factor(run, ti0, ti1))
    dt = (ti1 - ti0) * run.state.timebase_interval
    return dt, dt, dt


def move_particles(run, ti0: int, ti1: int) -> None:
    """Drift all local particles (and the kept tree) from ti0 to ti1."""
    t0 = run.second()
    P = run.P
    dt_drift, dt_gravkick, dt_hydrokick = drift_factors(run, ti0, ti1)
    config = DriftConfig(dt_drift, dt_gravkick, dt_hydrokick, int(ti1), float(run.state.timebase_interval),
                         float(run.state.min_gas_hsml), gamma_of(run.cfg.ISOTHERM_EQS), bool(run.cfg.PMGRID))
    drift_kernel(P.arrays(), run.sph_arrays(), config)
    if tree_is_kept(run) and run.tree is not None:
        from . import forcetree

        forcetree.drift_nodes(run.tree, dt_drift)
        forcetree.update_len_all(run.tree, P.pos, run.comm)
        cfg = run.cfg
        forcetree.update_pseudoparticles(run.tree, run.comm, run.state.force_softening,
                                         cfg.UNEQUALSOFTENINGS, cfg.ADAPTIVE_GRAVSOFT_FORGAS)
    run.state.cpu["Predict"] += run.second() - t0
