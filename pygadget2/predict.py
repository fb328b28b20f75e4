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
    pos, vel, ptype, ga, gpm, ti_beg, ti_end = p.pos, p.vel, p.type, p.grav_accel, p.grav_pm, p.ti_begstep, p.ti_endstep
    vel_pred, hyd, density, hsml, div_vel = s.vel_pred, s.hydro_accel, s.density, s.hsml, s.div_vel
    entropy, dt_entropy, pressure = s.entropy, s.dt_entropy, s.pressure
    for i in range(pos.shape[0]):
        for k in range(3):
            pos[i, k] = pos[i, k] + vel[i, k] * d.dt_drift
        if ptype[i] != 0:
            continue
        for k in range(3):
            if d.use_pm:
                vel_pred[i, k] = vel_pred[i, k] + ((ga[i, k] + gpm[i, k]) * d.dt_gravkick
                                                   + hyd[i, k] * d.dt_hydrokick)
            else:
                vel_pred[i, k] = vel_pred[i, k] + (ga[i, k] * d.dt_gravkick + hyd[i, k] * d.dt_hydrokick)
        density[i] = density[i] * math.exp(-div_vel[i] * d.dt_drift)
        hsml[i] = hsml[i] * math.exp(0.333333333333 * div_vel[i] * d.dt_drift)
        if hsml[i] < d.min_gas_hsml:
            hsml[i] = d.min_gas_hsml
        dt_entr = (d.ti1 - (ti_beg[i] + ti_end[i]) // 2) * d.interval
        pressure[i] = (entropy[i] + dt_entropy[i] * dt_entr) * density[i] ** d.gamma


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
