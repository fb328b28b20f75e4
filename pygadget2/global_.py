"""Energy statistics: GADGET-2's `global.c` and `energy_statistics()` of `run.c`
(spec: logs.md §2, algorithms.md §10).  (`global` is a Python keyword, hence `global_`.)

Per-type sums in double in particle order, velocities synchronised to Ti_Current with the
kick from the step midpoint (kept in double), thermal energy from the predicted entropy; the
per-rank partial sums are added with a reduction to rank 0; 28 `%g` columns.
Momentum, angular momentum and centre of mass are computed by GADGET-2 but never written, so
they are not computed here.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from .allvars import gamma_of
from .driftfac import Timeline, timeline_factor, timeline_of
from .logs import c_g


class EnergyConfig(NamedTuple):
    """The constants of one energy sum, as one kernel argument."""

    timeline: Timeline
    ti_current: int
    kick_pm: float  # PMGRID: the PM kick from the PM step's midpoint to Ti_Current
    a1: float  # a, a^2, a^3 (1 for Newtonian runs)
    a2: float
    a3: float
    gamma_minus1: float
    isotherm: bool
    use_pm: bool


@njit(cache=True)
def _energy_sums(p, s, e):
    tl = e.timeline
    comoving, interval, lb, lm = tl.comoving, tl.interval, tl.log_time_begin, tl.log_time_max
    gk, hk = tl.gravkick, tl.hydrokick
    mass, potential, vel, ga, gpm, ptype = p.mass, p.potential, p.vel, p.grav_accel, p.grav_pm, p.type
    ti_beg, ti_end = p.ti_begstep, p.ti_endstep
    hyd, entropy, dt_entropy, density = s.hydro_accel, s.entropy, s.dt_entropy, s.density
    mass_comp = np.zeros(6)
    pot_comp = np.zeros(6)
    kin_comp = np.zeros(6)
    int_comp = np.zeros(6)
    for i in range(mass.shape[0]):
        t = ptype[i]
        mid = (ti_beg[i] + ti_end[i]) // 2
        dt_entr = (e.ti_current - mid) * interval
        kick_g = kick_h = dt_entr
        if comoving:  # the velocity kicked from the step midpoint to Ti_Current
            kick_g = (timeline_factor(True, gk, lb, lm, interval, ti_beg[i], e.ti_current)
                      - timeline_factor(True, gk, lb, lm, interval, ti_beg[i], mid))
            kick_h = (timeline_factor(True, hk, lb, lm, interval, ti_beg[i], e.ti_current)
                      - timeline_factor(True, hk, lb, lm, interval, ti_beg[i], mid))
        mass_comp[t] += mass[i]
        pot_comp[t] += 0.5 * mass[i] * potential[i] / e.a1
        v0 = vel[i, 0] + ga[i, 0] * kick_g
        v1 = vel[i, 1] + ga[i, 1] * kick_g
        v2 = vel[i, 2] + ga[i, 2] * kick_g
        entr = 0.0
        if t == 0:
            v0 += hyd[i, 0] * kick_h
            v1 += hyd[i, 1] * kick_h
            v2 += hyd[i, 2] * kick_h
            entr = entropy[i] + dt_entropy[i] * dt_entr
        if e.use_pm:
            v0 += gpm[i, 0] * e.kick_pm
            v1 += gpm[i, 1] * e.kick_pm
            v2 += gpm[i, 2] * e.kick_pm
        kin_comp[t] += 0.5 * mass[i] * (v0 * v0 + v1 * v1 + v2 * v2) / e.a2
        if t == 0:
            if e.isotherm:
                egyspec = entr
            else:
                egyspec = entr / e.gamma_minus1 * (density[i] / e.a3) ** e.gamma_minus1
            int_comp[0] += mass[i] * egyspec
    return mass_comp, pot_comp, kin_comp, int_comp


def compute_global_quantities(run):
    """(MassComp, EnergyPotComp, EnergyKinComp, EnergyIntComp) summed over all ranks (on rank 0)."""
    st = run.state
    comoving = bool(run.params.ComovingIntegrationOn)
    a = st.time if comoving else 1.0
    config = EnergyConfig(timeline=timeline_of(run), ti_current=int(st.ti_current),
                          kick_pm=_pm_sync_kick(run, comoving), a1=a, a2=a * a, a3=a * a * a,
                          gamma_minus1=gamma_of(run.cfg.ISOTHERM_EQS) - 1,
                          isotherm=bool(run.cfg.ISOTHERM_EQS), use_pm=bool(run.cfg.PMGRID))
    sums = _energy_sums(run.P.arrays(), run.sph_arrays(), config)
    if run.external is not None and run.cfg.COMPUTE_POTENTIAL_ENERGY:
        sums[1][:] += run.external.extra_potential_energy(run)  # see external.py
    return tuple(run.comm.reduce_sum(s) for s in sums)


def _pm_sync_kick(run, comoving):
    if not run.cfg.PMGRID:
        return 0.0
    st = run.state
    pm_mid = (st.pm_ti_begstep + st.pm_ti_endstep) // 2
    if comoving:
        from . import driftfac

        return (driftfac.get_gravkick_factor(run, st.pm_ti_begstep, st.ti_current)
                - driftfac.get_gravkick_factor(run, st.pm_ti_begstep, pm_mid))
    return (st.ti_current - pm_mid) * st.timebase_interval


def energy_statistics(run) -> None:
    """Append GADGET-2's 28-column line to energy.txt (rank 0)."""
    mass, pot, kin, internal = compute_global_quantities(run)
    if run.comm.rank != 0:
        return
    total_int = total_pot = total_kin = 0.0
    for t in range(6):
        total_kin += kin[t]
        total_pot += pot[t]
        total_int += internal[t]
    values = [run.state.time, total_int, total_pot, total_kin]
    for t in range(6):
        values += [internal[t], pot[t], kin[t]]
    values += list(mass)
    run.logs.write("energy", " ".join(c_g(v) for v in values) + "\n")
