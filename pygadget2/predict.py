"""The drift: GADGET-2's `predict.c` (`move_particles`, `do_box_wrapping`) (spec:
algorithms.md §8.4, §3.5; options.md PERIODIC / LONG_X).

Rounding as in GADGET-2: `Pos` (FLOAT) += `Vel`·Δd is evaluated in double and rounded once to
FLOAT.  If the tree is kept (no domain decomposition due), its nodes are drifted too and their
lengths updated (`forcetree.drift_nodes` / `update_len`).  Periodic positions are *not* wrapped
here (only before a domain decomposition and in the POS output), exactly as in GADGET-2.
"""

import math

from numba import njit

from .timestep import tree_is_kept


@njit(cache=True)
def drift_kernel(pos, vel, ptype, grav_accel, grav_pm, use_pm, vel_pred, hydro_accel, density,
                 hsml, div_vel, entropy, dt_entropy, pressure, ti_begstep, ti_endstep,
                 dt_drift, dt_gravkick, dt_hydrokick, time1, interval, min_gas_hsml, gamma):
    n = pos.shape[0]
    for i in range(n):
        for d in range(3):
            pos[i, d] = pos[i, d] + vel[i, d] * dt_drift
        if ptype[i] == 0:
            for d in range(3):
                if use_pm:
                    vel_pred[i, d] = vel_pred[i, d] + ((grav_accel[i, d] + grav_pm[i, d]) * dt_gravkick
                                                       + hydro_accel[i, d] * dt_hydrokick)
                else:
                    vel_pred[i, d] = vel_pred[i, d] + (grav_accel[i, d] * dt_gravkick
                                                       + hydro_accel[i, d] * dt_hydrokick)
            density[i] = density[i] * math.exp(-div_vel[i] * dt_drift)
            hsml[i] = hsml[i] * math.exp(0.333333333333 * div_vel[i] * dt_drift)
            if hsml[i] < min_gas_hsml:
                hsml[i] = min_gas_hsml
            dt_entr = (time1 - (ti_begstep[i] + ti_endstep[i]) // 2) * interval
            pressure[i] = (entropy[i] + dt_entropy[i] * dt_entr) * density[i] ** gamma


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
    t0 = run.extra["second"]()
    P = run.P
    dt_drift, dt_gravkick, dt_hydrokick = drift_factors(run, ti0, ti1)
    from .timestep import _sph_views

    sph = _sph_views(run)
    s = run.SphP
    div_vel = s.div_vel if (s is not None and s.n) else sph["hsml"]
    gamma = 1.0 if run.cfg.ISOTHERM_EQS else 5.0 / 3
    drift_kernel(P.pos, P.vel, P.type, P.grav_accel, P.grav_pm, bool(run.cfg.PMGRID), sph["vel_pred"],
                 sph["hydro_accel"], sph["density"], sph["hsml"], div_vel, sph["entropy"],
                 sph["dt_entropy"], sph["pressure"], P.ti_begstep, P.ti_endstep,
                 dt_drift, dt_gravkick, dt_hydrokick, ti1, run.state.timebase_interval,
                 run.state.min_gas_hsml, gamma)
    if tree_is_kept(run) and run.tree is not None:
        from . import forcetree

        forcetree.drift_nodes(run.tree, dt_drift)
        forcetree.update_len(run.tree, P.pos)
    run.state.cpu["Predict"] += run.extra["second"]() - t0

