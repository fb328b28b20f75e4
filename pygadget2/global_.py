"""Energy statistics: GADGET-2's `global.c` and `energy_statistics()` of `run.c`
(spec: logs.md §2, algorithms.md §10).  (`global` is a Python keyword, hence `global_`.)

Per-type sums in double in particle order, velocities synchronised to Ti_Current with the
kick from the step midpoint (kept in double), thermal energy from the predicted entropy; the
per-rank partial sums are added with a reduction to rank 0; 28 `%g` columns.
Momentum, angular momentum and centre of mass are computed by GADGET-2 but never written, so
they are not computed here.
"""

import numpy as np
from numba import njit

from .driftfac import table_factor
from .logs import c_g


@njit(cache=True)
def _energy_sums(mass, potential, vel, grav_accel, grav_pm, ptype, ti_begstep, ti_endstep,
                 hydro_accel, entropy, dt_entropy, density, ti_current, interval, comoving,
                 gravkick_table, hydrokick_table, log_tb, log_tm, kick_pm, use_pm,
                 a1, a2, a3, gamma_minus1, isotherm):
    mass_comp = np.zeros(6)
    pot_comp = np.zeros(6)
    kin_comp = np.zeros(6)
    int_comp = np.zeros(6)
    for i in range(mass.shape[0]):
        t = ptype[i]
        mid = (ti_begstep[i] + ti_endstep[i]) // 2
        dt_entr = (ti_current - mid) * interval
        if comoving:
            kick_g = (table_factor(gravkick_table, log_tb, log_tm, interval, ti_begstep[i], ti_current)
                      - table_factor(gravkick_table, log_tb, log_tm, interval, ti_begstep[i], mid))
            kick_h = (table_factor(hydrokick_table, log_tb, log_tm, interval, ti_begstep[i], ti_current)
                      - table_factor(hydrokick_table, log_tb, log_tm, interval, ti_begstep[i], mid))
        else:
            kick_g = kick_h = dt_entr
        mass_comp[t] += mass[i]
        pot_comp[t] += 0.5 * mass[i] * potential[i] / a1
        v0 = vel[i, 0] + grav_accel[i, 0] * kick_g
        v1 = vel[i, 1] + grav_accel[i, 1] * kick_g
        v2 = vel[i, 2] + grav_accel[i, 2] * kick_g
        entr = 0.0
        if t == 0:
            v0 += hydro_accel[i, 0] * kick_h
            v1 += hydro_accel[i, 1] * kick_h
            v2 += hydro_accel[i, 2] * kick_h
            entr = entropy[i] + dt_entropy[i] * dt_entr
        if use_pm:
            v0 += grav_pm[i, 0] * kick_pm
            v1 += grav_pm[i, 1] * kick_pm
            v2 += grav_pm[i, 2] * kick_pm
        kin_comp[t] += 0.5 * mass[i] * (v0 * v0 + v1 * v1 + v2 * v2) / a2
        if t == 0:
            if isotherm:
                egyspec = entr
            else:
                egyspec = entr / gamma_minus1 * (density[i] / a3) ** gamma_minus1
            int_comp[0] += mass[i] * egyspec
    return mass_comp, pot_comp, kin_comp, int_comp


def compute_global_quantities(run):
    """(MassComp, EnergyPotComp, EnergyKinComp, EnergyIntComp) summed over all ranks (on rank 0)."""
    from .timestep import _sph_views, kick_tables

    P = run.P
    st = run.state
    comoving = bool(run.params.ComovingIntegrationOn)
    a = st.time if comoving else 1.0
    gravkick, hydrokick, log_tb, log_tm = kick_tables(run, comoving)
    sph = _sph_views(run)
    gamma = 1.0 if run.cfg.ISOTHERM_EQS else 5.0 / 3
    sums = _energy_sums(P.mass, P.potential, P.vel, P.grav_accel, P.grav_pm, P.type, P.ti_begstep,
                        P.ti_endstep, sph["hydro_accel"], sph["entropy"], sph["dt_entropy"],
                        sph["density"], st.ti_current, st.timebase_interval, comoving,
                        gravkick, hydrokick, log_tb, log_tm, _pm_sync_kick(run, comoving),
                        bool(run.cfg.PMGRID), a, a * a, a * a * a, gamma - 1, bool(run.cfg.ISOTHERM_EQS))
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
