"""Timesteps, kicks and output times: GADGET-2's `timestep.c` and `find_next_outputtime()` of
`run.c` (spec: algorithms.md §8.1–§8.3, §8.6; logs.md §7.1 item 14, §7.2 item 10, §7.6).

The integer timeline has TIMEBASE = 2^28 ticks; a particle's step is a power-of-two number of
ticks; `Vel` is the half-step velocity valid at the midpoint `(Ti_begstep + Ti_endstep)/2`
(C integer division).  `advance_and_find_timesteps` closes the old half step and opens the new
one in one kick, exactly as GADGET-2 does, with GADGET's float32 rounding: the kick `dv` is
rounded to FLOAT before it is added to the FLOAT velocity.

The step selection kernel takes the option switches as arguments (not as frozen config
constants) so that it can be tested under several option sets in one process; the cost is nil.
Deliberate difference from GADGET-2: none in the numbers.  A `(int)` conversion of a step that
does not fit into an int gives C's x86 result (INT_MIN), so the 818 abort happens as in GADGET.
"""

import math

import numpy as np
from numba import njit

from .allvars import TIMEBASE
from .driftfac import table_factor
from .endrun import EndRun
from .logs import c_g, print_root

INT_MIN = -2147483648

# error codes returned by the step kernel
_OK, _BELOW_MIN, _ZERO_STEP = 0, 1, 2


def time_of_ti(state, comoving: bool, ti: int) -> float:
    """`All.Time` for integer time `ti` (algorithms.md §8.1), the exact expressions of GADGET."""
    if comoving:
        return state.time_begin * math.exp(ti * state.timebase_interval)
    return state.time_begin + ti * state.timebase_interval


def c_int(value: float) -> int:
    """C's `(int)` of a double on x86-64: truncation, INT_MIN when out of range or NaN."""
    if not (-2147483648.0 <= value < 2147483648.0):
        return INT_MIN
    return int(value)


def _ti_of_time(run, time: float) -> int:
    p = run.params
    if p.ComovingIntegrationOn:
        return c_int(math.log(time / run.state.time_begin) / run.state.timebase_interval)
    return c_int((time - run.state.time_begin) / run.state.timebase_interval)


def find_next_outputtime(run, ti_curr: int) -> int:
    """The first output time on the integer timeline that is >= ti_curr (2*TIMEBASE if none);
    prints GADGET's `Setting next time ...` / `There is no valid time ...` message."""
    p = run.params
    comoving = bool(p.ComovingIntegrationOn)
    ti_next = -1
    if p.OutputListOn:
        for time in p.OutputListTimes:
            if run.state.time_begin <= time <= run.state.time_max:
                ti = _ti_of_time(run, time)
                if ti >= ti_curr and (ti_next == -1 or ti_next > ti):
                    ti_next = ti
    else:
        ti_next = _next_regular_output(run, ti_curr, comoving)
    if ti_next == -1:
        ti_next = 2 * TIMEBASE
        print_root(run, "\nThere is no valid time for a further snapshot file.\n")
    else:
        print_root(run, "\nSetting next time for snapshot file to Time_next= %s\n\n"
                    % c_g(time_of_ti(run.state, comoving, ti_next)))
    return ti_next


def _next_regular_output(run, ti_curr: int, comoving: bool) -> int:
    p = run.params
    if comoving and p.TimeBetSnapshot <= 1.0:
        raise EndRun(13123, "TimeBetSnapshot > 1.0 required for your simulation.\n")
    if not comoving and p.TimeBetSnapshot <= 0.0:
        raise EndRun(13123, "TimeBetSnapshot > 0.0 required for your simulation.\n")

    def advance(t):
        return t * p.TimeBetSnapshot if comoving else t + p.TimeBetSnapshot

    time = p.TimeOfFirstSnapshot
    iterations = 0
    while time < run.state.time_begin:
        time = advance(time)
        iterations += 1
        if iterations > 1000000:
            raise EndRun(110, "Can't determine next output time.\n")
    while time <= run.state.time_max:
        ti = _ti_of_time(run, time)
        if ti >= ti_curr:
            return ti
        time = advance(time)
        iterations += 1
        if iterations > 1000000:
            raise EndRun(111, "Can't determine next output time.\n")
    return -1



# --------------------------------------------------------------------------------------
# cosmological factors and the displacement constraint


def cosmo_factors(run, gamma: float):
    """fac1, fac2, fac3, hubble_a, a3inv, atime of `advance_and_find_timesteps` (all 1 for
    Newtonian runs)."""
    if not run.params.ComovingIntegrationOn:
        return 1.0, 1.0, 1.0, 1.0, 1.0, 1.0
    a = run.state.time
    p = run.params
    fac1 = 1 / (a * a)
    fac2 = 1 / a ** (3 * gamma - 2)
    fac3 = a ** (3 * (1 - gamma) / 2.0)
    hubble_a = p.Omega0 / (a * a * a) + (1 - p.Omega0 - p.OmegaLambda) / (a * a) + p.OmegaLambda
    hubble_a = run.units.Hubble * math.sqrt(hubble_a)
    return fac1, fac2, fac3, hubble_a, 1 / (a * a * a), a


def find_dt_displacement_constraint(run, hfac: float) -> float:
    """GADGET's rms-displacement limit on every step in comoving runs (algorithms.md §8.2);
    MaxSizeTimestep for Newtonian runs.  Prints the `type=... dmean=...` lines."""
    p = run.params
    dt_displacement = p.MaxSizeTimestep
    if not p.ComovingIntegrationOn:
        return dt_displacement
    P = run.P
    vel = P.vel.astype(np.float64)
    v2 = vel[:, 0] * vel[:, 0] + vel[:, 1] * vel[:, 1] + vel[:, 2] * vel[:, 2]
    v_local = np.zeros(6)
    count_local = np.zeros(6, np.int64)
    min_local = np.full(6, 1.0e30)
    for t in range(6):
        sel = P.type == t
        v_local[t] = _c_order_sum(v2[sel])
        count_local[t] = int(sel.sum())
        if count_local[t]:
            min_local[t] = min(1.0e30, float(P.mass[sel].min()))
    v_sum = run.comm.allreduce_sum(v_local)
    min_mass = run.comm.allreduce_min(min_local)
    count = run.comm.allreduce_sum(count_local)
    rho_crit = 3 * run.units.Hubble * run.units.Hubble / (8 * math.pi * run.units.G)
    asmth = 0.0
    for t in range(6):
        if count[t] == 0:
            continue
        omega = p.OmegaBaryon if t == 0 else p.Omega0 - p.OmegaBaryon
        dmean = (min_mass[t] / (omega * rho_crit)) ** (1.0 / 3)
        rms = math.sqrt(v_sum[t] / count[t])
        dt = p.MaxRMSDisplacementFac * hfac * dmean / rms
        asmth = _pm_smoothing_scale(run, t)
        if run.cfg.PMGRID and asmth < dmean:
            dt = p.MaxRMSDisplacementFac * hfac * asmth / rms
        print_root(run, "type=%d  dmean=%s asmth=%s minmass=%s a=%s  sqrt(<p^2>)=%s  dlogmax=%s\n"
                    % (t, c_g(dmean), c_g(asmth), c_g(min_mass[t]), c_g(run.state.time), c_g(rms), c_g(dt)))
        if dt < dt_displacement:
            dt_displacement = dt
    print_root(run, "displacement time constraint: %s  (%s)\n" % (c_g(dt_displacement), c_g(p.MaxSizeTimestep)))
    return dt_displacement


def _pm_smoothing_scale(run, ptype: int) -> float:
    if not run.cfg.PMGRID:
        return 0.0
    asmth = run.extra.get("asmth", (0.0, 0.0))
    if run.cfg.PLACEHIGHRESREGION and ((1 << ptype) & run.cfg.PLACEHIGHRESREGION):
        return asmth[1]
    return asmth[0]


def _c_order_sum(values: np.ndarray) -> float:
    """Sequential double sum in array order (what a C loop computes)."""
    return float(_sequential_sum(np.ascontiguousarray(values, dtype=np.float64)))


@njit(cache=True)
def _sequential_sum(values):
    total = 0.0
    for v in values:
        total += v
    return total


# --------------------------------------------------------------------------------------
# the step kernel (get_timestep + power-of-two + SYNCHRONIZATION / FLEXSTEPS / PSEUDOSYMMETRIC)


@njit(cache=True)
def _int_of(value):
    if not (-2147483648.0 <= value < 2147483648.0):
        return -2147483648
    return np.int32(value)


@njit(cache=True)
def _power_of_two_floor(ti_step):
    ti_min = 1 << 28
    while ti_min > ti_step:
        ti_min >>= 1
    return ti_min


@njit(cache=True)
def _physical_acceleration(p, grav_accel, grav_pm, hydro_accel, ptype, fac1, fac2, use_pm):
    ax = fac1 * grav_accel[p, 0]
    ay = fac1 * grav_accel[p, 1]
    az = fac1 * grav_accel[p, 2]
    if use_pm:
        ax += fac1 * grav_pm[p, 0]
        ay += fac1 * grav_pm[p, 1]
        az += fac1 * grav_pm[p, 2]
    if ptype[p] == 0:
        ax += fac2 * hydro_accel[p, 0]
        ay += fac2 * hydro_accel[p, 1]
        az += fac2 * hydro_accel[p, 2]
    return math.sqrt(ax * ax + ay * ay + az * az)


@njit(cache=True)
def _get_timestep(p, ac, ptype, softening_table, hsml, pressure, density, max_signal_vel,
                  gamma, err_tol_int, atime, hubble_a, fac3, comoving, time, courant_fac,
                  max_size, dt_displacement, min_size, interval, adaptive_gas_soft, nostop,
                  diag):
    """Return (ti_step, status); diag receives (dt, dt_courant*hubble_a, ac, dt0) for messages."""
    if ac == 0:
        ac = 1.0e-30
    if adaptive_gas_soft and ptype[p] == 0:
        dt = math.sqrt(2 * err_tol_int * atime * hsml[p] / 2.8 / ac)
    else:
        dt = math.sqrt(2 * err_tol_int * atime * softening_table[ptype[p]] / ac)
    dt_courant = 0.0
    if ptype[p] == 0:
        if comoving:
            dt_courant = 2 * courant_fac * time * hsml[p] / (fac3 * max_signal_vel[p])
        else:
            dt_courant = 2 * courant_fac * hsml[p] / max_signal_vel[p]
        if dt_courant < dt:
            dt = dt_courant
    dt *= hubble_a
    if dt >= max_size:
        dt = max_size
    if dt >= dt_displacement:
        dt = dt_displacement
    diag[0] = dt
    diag[1] = dt_courant * hubble_a
    diag[2] = ac
    diag[3] = math.sqrt(2 * err_tol_int * atime * softening_table[ptype[p]] / ac) * hubble_a
    if dt < min_size:
        if not nostop:
            return 0, 1
        dt = min_size
    ti_step = _int_of(dt / interval)
    diag[0] = dt
    if not (ti_step > 0 and ti_step < (1 << 28)):
        diag[4] = ti_step
        return ti_step, 2
    return ti_step, 0


@njit(cache=True)
def _aphys_for_step(flag_step, ptype_p, softening_table, err_tol_int, atime, hubble_a, interval):
    """get_timestep(p, &aphys, flag>0): the acceleration that would give step `flag_step`."""
    dt = flag_step * interval
    dt /= hubble_a
    return 2 * err_tol_int * atime * softening_table[ptype_p] / (dt * dt)


@njit(cache=True)
def assign_new_steps(active, ti_endstep, ti_begstep, ptype, ids, grav_accel, grav_pm,
                     hydro_accel, hsml, pressure, density, max_signal_vel, aphys_old,
                     flex_step_grp, rnd_table, softening_table, gamma, err_tol_int,
                     fac1, fac2, fac3, hubble_a, atime, comoving, time, courant_fac,
                     max_size, dt_displacement, min_size, interval, ti_current,
                     present_min_step, present_max_step,
                     use_pm, adaptive_gas_soft, nostop, synchronization, flexsteps,
                     pseudosymmetric, out_steps, diag):
    """New integer steps of the active particles (in particle order, as GADGET's loop).

    Returns (status, index of the failing particle).  out_steps[k] is the step of active[k].
    """
    for k in range(active.shape[0]):
        i = active[k]
        aphys = _physical_acceleration(i, grav_accel, grav_pm, hydro_accel, ptype, fac1, fac2, use_pm)
        ti_step, status = _get_timestep(i, aphys, ptype, softening_table, hsml, pressure, density,
                                        max_signal_vel, gamma, err_tol_int, atime, hubble_a, fac3,
                                        comoving, time, courant_fac, max_size, dt_displacement,
                                        min_size, interval, adaptive_gas_soft, nostop, diag)
        if status != 0:
            return status, i
        ti_step = _power_of_two_floor(ti_step)
        old_step = ti_endstep[i] - ti_begstep[i]
        if flexsteps:
            ti_grp = flex_step_grp[i] % present_max_step
            ti_grp = (ti_grp // present_min_step) * present_min_step
            ti_step = ((ti_endstep[i] + ti_grp + ti_step) // ti_step) * ti_step - (ti_endstep[i] + ti_grp)
        else:
            if pseudosymmetric and ptype[i] != 0:
                if ti_endstep[i] > ti_begstep[i]:
                    ti_step = _pseudosymmetric_step(i, ti_step, aphys, old_step, ptype, ids, aphys_old,
                                                    rnd_table, softening_table, err_tol_int, atime,
                                                    hubble_a, fac3, comoving, time, courant_fac,
                                                    max_size, dt_displacement, min_size, interval,
                                                    hsml, pressure, density, max_signal_vel, gamma,
                                                    adaptive_gas_soft, nostop, diag)
                aphys_old[i] = aphys
            if synchronization:
                if ti_step > old_step and ((1 << 28) - ti_endstep[i]) % ti_step > 0:
                    ti_step = old_step
        if ti_current == (1 << 28):
            ti_step = 0
        if (1 << 28) - ti_current < ti_step:
            ti_step = (1 << 28) - ti_current
        out_steps[k] = ti_step
    return 0, -1


@njit(cache=True)
def _pseudosymmetric_step(i, ti_step, aphys, old_step, ptype, ids, aphys_old, rnd_table,
                          softening_table, err_tol_int, atime, hubble_a, fac3, comoving, time,
                          courant_fac, max_size, dt_displacement, min_size, interval, hsml,
                          pressure, density, max_signal_vel, gamma, adaptive_gas_soft, nostop, diag):
    apred = aphys + ((aphys - aphys_old[i]) / old_step) * ti_step
    if abs(apred - aphys) < 0.5 * aphys:
        ti_step2, _ = _get_timestep(i, apred, ptype, softening_table, hsml, pressure, density,
                                    max_signal_vel, gamma, err_tol_int, atime, hubble_a, fac3,
                                    comoving, time, courant_fac, max_size, dt_displacement,
                                    min_size, interval, adaptive_gas_soft, nostop, diag)
        ti_step2 = _power_of_two_floor(ti_step2)
        if ti_step2 < ti_step:
            apred = _aphys_for_step(ti_step, ptype[i], softening_table, err_tol_int, atime, hubble_a, interval)
            prob = ((apred - aphys) / (aphys - aphys_old[i]) * old_step) / ti_step
            if prob < rnd_table[np.int32(ids[i]) % 3000]:
                ti_step //= 2
        elif ti_step2 > ti_step:
            apred = _aphys_for_step(2 * ti_step, ptype[i], softening_table, err_tol_int, atime, hubble_a, interval)
            prob = ((apred - aphys) / (aphys - aphys_old[i]) * old_step) / ti_step
            if prob < rnd_table[(np.int32(ids[i]) + 1) % 3000]:
                ti_step *= 2
    return ti_step


@njit(cache=True)
def _kick_factor(comoving, table, log_tb, log_tm, interval, ti0, ti1):
    """Kick/drift factor from ti0 to ti1: a table lookup (comoving) or (ti1-ti0)*interval."""
    if comoving:
        return table_factor(table, log_tb, log_tm, interval, ti0, ti1)
    return (ti1 - ti0) * interval


@njit(cache=True)
def kick_particles(active, steps, ti_endstep, ti_begstep, ptype, vel, grav_accel,
                   comoving, gravkick_table, hydrokick_table, log_tb, log_tm,
                   hydro_accel, vel_pred, grav_pm, dt_gravkick_b, use_pm,
                   entropy, dt_entropy, density, min_egy_spec, gamma_minus1, a3inv, interval,
                   dv_out):
    """Apply the new steps and GADGET's kick to the active particles.

    The kick runs from the old step's midpoint to the new step's midpoint (C integer
    divisions); dv_out[k] receives the FLOAT velocity change used for the dynamic tree update.
    """
    for k in range(active.shape[0]):
        i = active[k]
        ti_step = steps[k]
        tstart = (ti_begstep[i] + ti_endstep[i]) // 2
        tend = ti_endstep[i] + ti_step // 2
        dt_gravkick = _kick_factor(comoving, gravkick_table, log_tb, log_tm, interval, tstart, tend)
        ti_begstep[i] = ti_endstep[i]
        ti_endstep[i] = ti_begstep[i] + ti_step
        for d in range(3):
            dv = np.float32(grav_accel[i, d] * dt_gravkick)
            dv_out[k, d] = dv
            vel[i, d] = vel[i, d] + dv
        if ptype[i] == 0:
            dt_hydrokick = _kick_factor(comoving, hydrokick_table, log_tb, log_tm, interval, tstart, tend)
            dt_gravkick2 = _kick_factor(comoving, gravkick_table, log_tb, log_tm, interval, ti_begstep[i], tend)
            dt_hydrokick2 = _kick_factor(comoving, hydrokick_table, log_tb, log_tm, interval, ti_begstep[i], tend)
            for d in range(3):
                dv_out[k, d] = dv_out[k, d] + hydro_accel[i, d] * dt_hydrokick
                vel[i, d] = vel[i, d] + hydro_accel[i, d] * dt_hydrokick
                vel_pred[i, d] = vel[i, d] - dt_gravkick2 * grav_accel[i, d] - dt_hydrokick2 * hydro_accel[i, d]
                if use_pm:
                    vel_pred[i, d] = vel_pred[i, d] + grav_pm[i, d] * dt_gravkick_b
            dt_entr = (tend - tstart) * interval
            if dt_entropy[i] * dt_entr > -0.5 * entropy[i]:
                entropy[i] = entropy[i] + dt_entropy[i] * dt_entr
            else:
                entropy[i] = entropy[i] * 0.5
            if min_egy_spec != 0:
                minentropy = min_egy_spec * gamma_minus1 / (density[i] * a3inv) ** gamma_minus1
                if entropy[i] < minentropy:
                    entropy[i] = minentropy
                    dt_entropy[i] = 0
            dt_entr = (ti_step // 2) * interval
            if entropy[i] + dt_entropy[i] * dt_entr < 0.5 * entropy[i]:
                dt_entropy[i] = -0.5 * entropy[i] / dt_entr


def kick_tables(run, comoving):
    """(gravkick table, hydrokick table, log TimeBegin, log TimeMax) for the kick kernels;
    empty tables for Newtonian runs."""
    if not comoving:
        empty = np.zeros(1)
        return empty, empty, 0.0, 1.0
    from . import driftfac

    drift, gravkick, hydrokick, log_tb, log_tm, _ = driftfac.kernel_arguments(run)
    return gravkick, hydrokick, log_tb, log_tm


# --------------------------------------------------------------------------------------
# driver


def advance_and_find_timesteps(run) -> None:
    """GADGET-2's `advance_and_find_timesteps()`: new steps and the kick of the active particles."""
    cfg = run.cfg
    p = run.params
    st = run.state
    P = run.P
    t0 = run.extra["second"]()
    gamma = 1.0 if cfg.ISOTHERM_EQS else 5.0 / 3
    fac1, fac2, fac3, hubble_a, a3inv, atime = cosmo_factors(run, gamma)
    comoving = bool(p.ComovingIntegrationOn)
    if cfg.NOPMSTEPADJUSTMENT:
        st.dt_displacement = p.MaxSizeTimestep
    elif st.flag_full_step or st.dt_displacement == 0:
        st.dt_displacement = find_dt_displacement_constraint(run, hubble_a * atime * atime)
    if cfg.PMGRID or cfg.MAKEGLASS:
        raise EndRun(1, "pygadget2: PMGRID/MAKEGLASS kicks are not implemented yet.\n")

    active = np.flatnonzero(P.ti_endstep == st.ti_current).astype(np.int64)
    sph = _sph_views(run)
    rnd_table = run.extra.get("rnd_table", np.zeros(3000))
    cosmo = (fac1, fac2, fac3, hubble_a, atime)
    if cfg.FLEXSTEPS:
        _update_present_steps(run, active, sph, rnd_table, gamma, cosmo)
    steps = _new_steps(run, active, sph, rnd_table, gamma, cosmo, plain=False)
    _kick(run, active, steps, sph, comoving, gamma, a3inv)
    st.cpu["TimeLine"] += run.extra["second"]() - t0


def _new_steps(run, active, sph, rnd_table, gamma, cosmo, plain):
    """The new integer steps of the `active` particles (assign_new_steps on the Run); aborts
    with GADGET's 818/888 messages.  `plain`: only get_timestep and the power-of-two floor, on
    copies of the particle state (the FLEXSTEPS pre-pass), with the step rules switched off."""
    cfg = run.cfg
    p = run.params
    st = run.state
    P = run.P
    fac1, fac2, fac3, hubble_a, atime = cosmo
    ti_endstep, ti_begstep, aphys_old = P.ti_endstep, P.ti_begstep, P.aphys_old
    ti_current, present = st.ti_current, (st.present_min_step, max(st.present_max_step, 1))
    rules = (bool(cfg.SYNCHRONIZATION), bool(cfg.FLEXSTEPS), bool(cfg.PSEUDOSYMMETRIC))
    if plain:
        ti_endstep, ti_begstep, aphys_old = ti_endstep.copy(), ti_begstep.copy(), aphys_old.copy()
        ti_current, present, rules = -1, (1, 1), (False, False, False)
    steps = np.zeros(active.shape[0], np.int32)
    diag = np.zeros(5)
    status, failing = assign_new_steps(
        active, ti_endstep, ti_begstep, P.type, P.id, P.grav_accel, P.grav_pm,
        sph["hydro_accel"], sph["hsml"], sph["pressure"], sph["density"], sph["max_signal_vel"],
        aphys_old, P.flex_step_grp, rnd_table, np.asarray(st.softening_table, np.float64), gamma,
        p.ErrTolIntAccuracy, fac1, fac2, fac3, hubble_a, atime, bool(p.ComovingIntegrationOn),
        st.time, p.CourantFac, p.MaxSizeTimestep, st.dt_displacement, p.MinSizeTimestep,
        st.timebase_interval, ti_current, present[0], present[1], bool(cfg.PMGRID),
        bool(cfg.ADAPTIVE_GRAVSOFT_FORGAS), bool(cfg.NOSTOP_WHEN_BELOW_MINTIMESTEP), *rules, steps, diag)
    if status != _OK:
        raise EndRun(818 if status == _ZERO_STEP else 888, _step_error_message(run, status, failing, diag),
                     collective=False)
    return steps


def _sph_views(run):
    """SPH arrays indexable by particle index (gas first); empty stand-ins without gas."""
    f = run.cfg.FLOAT_DTYPE
    if run.SphP is not None and run.SphP.n > 0:
        s = run.SphP
        return {"hydro_accel": s.hydro_accel, "hsml": s.hsml, "pressure": s.pressure,
                "density": s.density, "max_signal_vel": s.max_signal_vel, "vel_pred": s.vel_pred,
                "entropy": s.entropy, "dt_entropy": s.dt_entropy}
    empty1 = np.zeros(0, f)
    empty3 = np.zeros((0, 3), f)
    return {"hydro_accel": empty3, "hsml": empty1, "pressure": empty1, "density": empty1,
            "max_signal_vel": empty1, "vel_pred": empty3, "entropy": empty1, "dt_entropy": empty1}


def _kick(run, active, steps, sph, comoving, gamma, a3inv):
    st = run.state
    P = run.P
    gravkick, hydrokick, log_tb, log_tm = kick_tables(run, comoving)
    dv = np.zeros((active.shape[0], 3), run.cfg.FLOAT_DTYPE)
    kick_particles(active, steps, P.ti_endstep, P.ti_begstep, P.type, P.vel, P.grav_accel,
                   comoving, gravkick, hydrokick, log_tb, log_tm,
                   sph["hydro_accel"], sph["vel_pred"], P.grav_pm, 0.0, bool(run.cfg.PMGRID),
                   sph["entropy"], sph["dt_entropy"], sph["density"], run.units.MinEgySpec,
                   gamma - 1, a3inv, st.timebase_interval, dv)
    if tree_is_kept(run) and run.tree is not None:
        from . import forcetree

        forcetree.kick_nodes(run.tree, active, dv, P.mass)


def tree_is_kept(run) -> bool:
    """GADGET's test for dynamic tree updates: no rebuild pending at the next force computation."""
    return run.state.num_forces_since_last_domain_decomp < run.state.tot_num_part * run.params.TreeDomainUpdateFrequency


def _update_present_steps(run, active, sph, rnd_table, gamma, cosmo):
    """FLEXSTEPS: PresentMinStep / PresentMaxStep and the `Syn Range` line."""
    st = run.state
    p = run.params
    if st.ti_current % (4 * st.present_min_step) == 0 and st.present_min_step < TIMEBASE:
        st.present_min_step *= 2
    steps = _new_steps(run, active, sph, rnd_table, gamma, cosmo, plain=True)
    local_min = int(min(st.present_min_step, steps.min())) if steps.size else st.present_min_step
    st.present_min_step = int(run.comm.allreduce_min(local_min))
    if st.dt_displacement < p.MaxSizeTimestep:
        ti_step = c_int(st.dt_displacement / st.timebase_interval)
    else:
        ti_step = c_int(p.MaxSizeTimestep / st.timebase_interval)
    st.present_max_step = int(_power_of_two_floor(ti_step))
    print_root(run, "Syn Range = %s  PresentMinStep = %d  PresentMaxStep = %d \n"
               % (c_g(st.present_max_step / st.present_min_step), st.present_min_step, st.present_max_step))


def _step_error_message(run, status, i, diag) -> str:
    P = run.P
    pos = [c_g(x) for x in P.pos[i]]
    pid = np.int64(P.id[i]).astype(np.int32)
    if status == _BELOW_MIN:
        text = "warning: Timestep wants to be below the limit `MinSizeTimestep'\n"
        if P.type[i] == 0:
            s = run.SphP
            text += ("Part-ID=%d  dt=%s dtc=%s ac=%s xyz=(%s|%s|%s)  hsml=%s  maxsignalvel=%s dt0=%s eps=%s\n"
                     % (pid, c_g(diag[0]), c_g(diag[1]), c_g(diag[2]), *pos, c_g(s.hsml[i]),
                        c_g(s.max_signal_vel[i]), c_g(diag[3]), c_g(run.state.softening_table[P.type[i]])))
        else:
            text += "Part-ID=%d  dt=%s ac=%s xyz=(%s|%s|%s)\n" % (pid, c_g(diag[0]), c_g(diag[2]), *pos)
        return text
    acc = [c_g(x) for x in P.grav_accel[i]]
    text = ("\nError: A timestep of size zero was assigned on the integer timeline!\n"
            "We better stop.\n"
            "Task=%d Part-ID=%d dt=%s tibase=%s ti_step=%d ac=%s xyz=(%s|%s|%s) tree=(%s|%s%s)\n\n"
            % (run.comm.rank, pid, c_g(diag[0]), c_g(run.state.timebase_interval), int(diag[4]),
               c_g(diag[2]), *pos, *acc))
    if run.cfg.PMGRID:
        text += "pm_force=(%s|%s|%s)\n" % tuple(c_g(x) for x in P.grav_pm[i])
    if P.type[i] == 0:
        text += "hydro-frc=(%s|%s|%s)\n" % tuple(c_g(x) for x in run.SphP.hydro_accel[i])
    return text
