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

from typing import NamedTuple

from .allvars import RNDTABLE, TIMEBASE, gamma_of, row_slices
from .driftfac import Timeline, timeline_factor, timeline_of
from .endrun import EndRun
from .logs import c_div, c_g, c_int32, print_root
from .rng import id_words, low_id, random_table, rnd_index

INT_MIN = -2147483648

# error codes returned by the step kernel
_OK, _BELOW_MIN, _ZERO_STEP = 0, 1, 2
_NO_TABLE = np.zeros(RNDTABLE)  # for assign_new_steps without PSEUDOSYMMETRIC (never read)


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
    vel = P.vel  # Vel·Vel summed in FLOAT (C: float products and sums), then added in double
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
    hubble = run.units.Hubble
    asmth = 0.0
    for t in range(6):
        if count[t] == 0:
            continue
        omega = p.OmegaBaryon if t == 0 else p.Omega0 - p.OmegaBaryon
        dmean = math.pow(min_mass[t] / (omega * 3 * hubble * hubble / (8 * math.pi * run.units.G)), 1.0 / 3)
        rms = math.sqrt(v_sum[t] / count[t])
        dt = c_div(p.MaxRMSDisplacementFac * hfac * dmean, rms)  # particles at rest: inf, as C
        asmth = _pm_smoothing_scale(run, t)
        if run.cfg.PMGRID and asmth < dmean:
            dt = c_div(p.MaxRMSDisplacementFac * hfac * asmth, rms)
        print_root(run, "type=%d  dmean=%s asmth=%s minmass=%s a=%s  sqrt(<p^2>)=%s  dlogmax=%s\n"
                    % (t, c_g(dmean), c_g(asmth), c_g(min_mass[t]), c_g(run.state.time), c_g(rms), c_g(dt)))
        if dt < dt_displacement:
            dt_displacement = dt
    print_root(run, "displacement time constraint: %s  (%s)\n" % (c_g(dt_displacement), c_g(p.MaxSizeTimestep)))
    return dt_displacement


def _pm_smoothing_scale(run, ptype: int) -> float:
    if not run.cfg.PMGRID:
        return 0.0
    asmth = run.pm.asmth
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


class StepConfig(NamedTuple):
    """The constants of one `advance_and_find_timesteps` step selection, as one kernel argument
    (scalars only, so that the per-particle helpers can take it by value for free)."""

    err_tol_int: float
    courant_fac: float
    max_size: float  # MaxSizeTimestep
    min_size: float  # MinSizeTimestep
    dt_displacement: float
    interval: float  # Timebase_interval
    time: float
    ti_current: int
    present_min_step: int  # FLEXSTEPS
    present_max_step: int
    fac1: float  # cosmological factors (all 1 for Newtonian runs)
    fac2: float
    fac3: float
    hubble_a: float
    atime: float
    comoving: bool
    use_pm: bool
    adaptive_gas_soft: bool
    nostop: bool
    synchronization: bool
    flexsteps: bool
    pseudosymmetric: bool


# Numba passes arrays to a function that is not inlined with reference counting at each call
# (and tuples of arrays by value): the per-particle helpers below take scalars only.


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
def _timestep_of(ac, is_gas, eps, hsml, max_signal_vel, c):
    """GADGET's `get_timestep(i, &aphys, 0)` for a particle with physical acceleration `ac`,
    softening `eps` (SofteningTable of its type): (ti_step, status, dt, dt_courant·hubble_a,
    ac, dt0), the last four for the error messages."""
    if ac == 0:
        ac = 1.0e-30
    if c.adaptive_gas_soft and is_gas:
        dt = math.sqrt(2 * c.err_tol_int * c.atime * hsml / 2.8 / ac)
    else:
        dt = math.sqrt(2 * c.err_tol_int * c.atime * eps / ac)
    dt_courant = 0.0
    if is_gas:
        if c.comoving:
            dt_courant = 2 * c.courant_fac * c.time * hsml / (c.fac3 * max_signal_vel)
        else:
            dt_courant = 2 * c.courant_fac * hsml / max_signal_vel
        if dt_courant < dt:
            dt = dt_courant
    dt *= c.hubble_a
    if dt >= c.max_size:
        dt = c.max_size
    if dt >= c.dt_displacement:
        dt = c.dt_displacement
    dt0 = math.sqrt(2 * c.err_tol_int * c.atime * eps / ac) * c.hubble_a
    if dt < c.min_size:
        if not c.nostop:
            return 0, _BELOW_MIN, dt, dt_courant * c.hubble_a, ac, dt0
        dt = c.min_size
    ti_step = _int_of(dt / c.interval)
    if not (ti_step > 0 and ti_step < (1 << 28)):
        return ti_step, _ZERO_STEP, dt, dt_courant * c.hubble_a, ac, dt0
    return ti_step, _OK, dt, dt_courant * c.hubble_a, ac, dt0


@njit(cache=True)
def _aphys_for_step(flag_step, eps, c):
    """get_timestep(p, &aphys, flag>0): the acceleration that would give step `flag_step`."""
    dt = flag_step * c.interval
    dt /= c.hubble_a
    return 2 * c.err_tol_int * c.atime * eps / (dt * dt)


@njit(cache=True)
def assign_new_steps(active, p, ids, s, softening_table, rnd_table, c, out_steps, diag):
    """New integer steps of the `active` particles (in particle order, as GADGET's loop), for
    the particle bundle `p` (and the IdWords `ids`), the SPH bundle `s`, SofteningTable, RndTable
    and the step constants `c` (StepConfig).

    Returns (status, index of the failing particle); `diag` then holds (dt, dt_courant, ac,
    dt0, ti_step) for the message.  out_steps[k] is the step of active[k].
    """
    ptype_a, ga, gpm = p.type, p.grav_accel, p.grav_pm
    ti_end, ti_beg, aphys_old, flex_grp = p.ti_endstep, p.ti_begstep, p.aphys_old, p.flex_step_grp
    hyd, hsml_a, maxsig_a = s.hydro_accel, s.hsml, s.max_signal_vel
    for k in range(active.shape[0]):
        i = active[k]
        ptype = ptype_a[i]
        is_gas = ptype == 0
        ax = c.fac1 * ga[i, 0]
        ay = c.fac1 * ga[i, 1]
        az = c.fac1 * ga[i, 2]
        if c.use_pm:
            ax += c.fac1 * gpm[i, 0]
            ay += c.fac1 * gpm[i, 1]
            az += c.fac1 * gpm[i, 2]
        hsml = 0.0
        maxsig = 0.0
        if is_gas:
            ax += c.fac2 * hyd[i, 0]
            ay += c.fac2 * hyd[i, 1]
            az += c.fac2 * hyd[i, 2]
            hsml = hsml_a[i]
            maxsig = maxsig_a[i]
        aphys = math.sqrt(ax * ax + ay * ay + az * az)
        eps = softening_table[ptype]
        ti_step, status, dt, dtc, ac, dt0 = _timestep_of(aphys, is_gas, eps, hsml, maxsig, c)
        if status != _OK:
            diag[0], diag[1], diag[2], diag[3], diag[4] = dt, dtc, ac, dt0, ti_step
            return status, i
        ti_step = _power_of_two_floor(ti_step)
        old_step = ti_end[i] - ti_beg[i]
        if c.flexsteps:
            ti_grp = flex_grp[i] % c.present_max_step
            ti_grp = (ti_grp // c.present_min_step) * c.present_min_step
            ti_step = ((ti_end[i] + ti_grp + ti_step) // ti_step) * ti_step - (ti_end[i] + ti_grp)
        else:
            if c.pseudosymmetric and not is_gas:
                if ti_end[i] > ti_beg[i]:
                    pid = low_id(ids, i)  # (rnd_index reads only the low 32 bits of ID and ID + 1)
                    ti_step = _pseudosymmetric_step(ti_step, aphys, aphys_old[i], old_step, eps,
                                                    rnd_table[rnd_index(pid)],
                                                    rnd_table[rnd_index(pid + 1)], hsml, maxsig, c)
                aphys_old[i] = aphys
            if c.synchronization:
                if ti_step > old_step and ((1 << 28) - ti_end[i]) % ti_step > 0:
                    ti_step = old_step
        if c.ti_current == (1 << 28):
            ti_step = 0
        if (1 << 28) - c.ti_current < ti_step:
            ti_step = (1 << 28) - c.ti_current
        out_steps[k] = ti_step
    return _OK, -1


@njit(cache=True)
def _pseudosymmetric_step(ti_step, aphys, aphys_old, old_step, eps, rnd_down, rnd_up, hsml, maxsig, c):
    """PSEUDOSYMMETRIC: halve or double the step at random when the predicted acceleration
    wants another step (`rnd_down`/`rnd_up`: get_random_number(ID) and (ID + 1))."""
    apred = aphys + ((aphys - aphys_old) / old_step) * ti_step
    if abs(apred - aphys) < 0.5 * aphys:
        ti_step2 = _timestep_of(apred, False, eps, hsml, maxsig, c)[0]
        ti_step2 = _power_of_two_floor(ti_step2)
        if ti_step2 < ti_step:
            apred = _aphys_for_step(ti_step, eps, c)
            prob = ((apred - aphys) / (aphys - aphys_old) * old_step) / ti_step
            if prob < rnd_down:
                ti_step //= 2
        elif ti_step2 > ti_step:
            apred = _aphys_for_step(2 * ti_step, eps, c)
            prob = ((apred - aphys) / (aphys - aphys_old) * old_step) / ti_step
            if prob < rnd_up:
                ti_step *= 2
    return ti_step


class KickConfig(NamedTuple):
    """The constants of the kick of `advance_and_find_timesteps`, as one kernel argument."""

    timeline: Timeline
    dt_gravkick_b: float  # PMGRID: the PM half-kick of the predicted gas velocity
    min_egy_spec: float
    gamma_minus1: float
    a3inv: float
    use_pm: bool


@njit(cache=True)
def kick_particles(active, steps, p, s, k, dv_out):
    """Apply the new steps and GADGET's kick to the active particles (`k`: KickConfig).

    The kick runs from the old step's midpoint to the new step's midpoint (C integer
    divisions); dv_out[q] (FLOAT) receives the velocity change used for the dynamic tree
    update, and the FLOAT `dv` is what is added to the FLOAT velocity, as in GADGET-2.
    """
    tl = k.timeline
    comoving, interval, lb, lm = tl.comoving, tl.interval, tl.log_time_begin, tl.log_time_max
    gk, hk = tl.gravkick, tl.hydrokick
    ti_beg, ti_end, vel, ga, ptype = p.ti_begstep, p.ti_endstep, p.vel, p.grav_accel, p.type
    hyd, vel_pred, gpm = s.hydro_accel, s.vel_pred, p.grav_pm
    entropy, dt_entropy, density = s.entropy, s.dt_entropy, s.density
    for q in range(active.shape[0]):
        i = np.uint64(active[q])  # unsigned: no negative-index wrap test on each access
        ti_step = steps[q]
        tstart = (ti_beg[i] + ti_end[i]) // 2
        tend = ti_end[i] + ti_step // 2
        if comoving:  # (the table helper takes an array: not called for Newtonian runs)
            dt_gravkick = timeline_factor(True, gk, lb, lm, interval, tstart, tend)
        else:
            dt_gravkick = (tend - tstart) * interval
        ti_beg[i] = ti_end[i]
        ti_end[i] = ti_beg[i] + ti_step
        for d in range(3):
            dv_out[q, d] = ga[i, d] * dt_gravkick
            vel[i, d] = vel[i, d] + dv_out[q, d]
        if ptype[i] != 0:
            continue
        dt_hydrokick = timeline_factor(comoving, hk, lb, lm, interval, tstart, tend)
        dt_gravkick2 = timeline_factor(comoving, gk, lb, lm, interval, ti_beg[i], tend)
        dt_hydrokick2 = timeline_factor(comoving, hk, lb, lm, interval, ti_beg[i], tend)
        for d in range(3):
            dv_out[q, d] = dv_out[q, d] + hyd[i, d] * dt_hydrokick
            vel[i, d] = vel[i, d] + hyd[i, d] * dt_hydrokick
            vel_pred[i, d] = vel[i, d] - dt_gravkick2 * ga[i, d] - dt_hydrokick2 * hyd[i, d]
            if k.use_pm:
                vel_pred[i, d] = vel_pred[i, d] + gpm[i, d] * k.dt_gravkick_b
        # entropy: stored as FLOAT at every step (array stores round, as GADGET-2's struct does)
        dt_entr = (tend - tstart) * interval
        if dt_entropy[i] * dt_entr > -0.5 * entropy[i]:
            entropy[i] = entropy[i] + dt_entropy[i] * dt_entr
        else:
            entropy[i] = entropy[i] * 0.5
        if k.min_egy_spec != 0:
            minentropy = k.min_egy_spec * k.gamma_minus1 / math.pow(density[i] * k.a3inv, k.gamma_minus1)
            if entropy[i] < minentropy:
                entropy[i] = minentropy
                dt_entropy[i] = 0
        dt_entr = (ti_step // 2) * interval
        if entropy[i] + dt_entropy[i] * dt_entr < 0.5 * entropy[i]:
            dt_entropy[i] = -0.5 * entropy[i] / dt_entr


# --------------------------------------------------------------------------------------
# driver


def advance_and_find_timesteps(run) -> None:
    """GADGET-2's `advance_and_find_timesteps()`: new steps and the kick of the active particles."""
    cfg = run.cfg
    p = run.params
    st = run.state
    P = run.P
    t0 = run.second()
    gamma = gamma_of(cfg.ISOTHERM_EQS)
    fac1, fac2, fac3, hubble_a, a3inv, atime = cosmo_factors(run, gamma)
    if cfg.NOPMSTEPADJUSTMENT:
        st.dt_displacement = p.MaxSizeTimestep
    elif st.flag_full_step or st.dt_displacement == 0:
        st.dt_displacement = find_dt_displacement_constraint(run, hubble_a * atime * atime)
    dt_gravkick_b = 0.0
    if cfg.PMGRID:
        dt_gravkick_b = _pm_kick_b_before(run)
        if st.pm_ti_endstep == st.ti_current:  # no tree-node kicks: the tree is rebuilt next time
            st.num_forces_since_last_domain_decomp = int(1 + st.tot_num_part * float(p.TreeDomainUpdateFrequency))
    if cfg.MAKEGLASS:
        from .glass import glass_displacement

        glass_displacement(run)

    active = np.flatnonzero(P.ti_endstep == st.ti_current).astype(np.int64, copy=False)
    config = step_config(run, (fac1, fac2, fac3, hubble_a, atime))
    if cfg.FLEXSTEPS:
        _update_present_steps(run, active, config)
        config = config._replace(present_min_step=st.present_min_step,
                                 present_max_step=max(st.present_max_step, 1))
    steps = _new_steps(run, active, run.P.arrays(), config)
    _kick(run, active, steps, gamma, a3inv, dt_gravkick_b)
    if cfg.PMGRID and st.pm_ti_endstep == st.ti_current:
        pm_kick(run)
    st.cpu["TimeLine"] += run.second() - t0


def step_config(run, cosmo) -> StepConfig:
    """The :class:`StepConfig` of this step (`cosmo` = fac1, fac2, fac3, hubble_a, atime)."""
    cfg = run.cfg
    p = run.params
    st = run.state
    fac1, fac2, fac3, hubble_a, atime = cosmo
    return StepConfig(
        err_tol_int=float(p.ErrTolIntAccuracy), courant_fac=float(p.CourantFac),
        max_size=float(p.MaxSizeTimestep), min_size=float(p.MinSizeTimestep),
        dt_displacement=float(st.dt_displacement), interval=float(st.timebase_interval),
        time=float(st.time), ti_current=int(st.ti_current),
        present_min_step=int(st.present_min_step), present_max_step=max(int(st.present_max_step), 1),
        fac1=fac1, fac2=fac2, fac3=fac3, hubble_a=hubble_a, atime=atime,
        comoving=bool(p.ComovingIntegrationOn), use_pm=bool(cfg.PMGRID),
        adaptive_gas_soft=bool(cfg.ADAPTIVE_GRAVSOFT_FORGAS),
        nostop=bool(cfg.NOSTOP_WHEN_BELOW_MINTIMESTEP), synchronization=bool(cfg.SYNCHRONIZATION),
        flexsteps=bool(cfg.FLEXSTEPS), pseudosymmetric=bool(cfg.PSEUDOSYMMETRIC))


def _new_steps(run, active, parts, config):
    """The new integer steps of the `active` particles (assign_new_steps on the Run); aborts
    with GADGET's 818/888 messages."""
    steps = np.zeros(active.shape[0], np.int32)
    diag = np.zeros(5)
    if config.pseudosymmetric:
        rnd_table = random_table(run)
    else:
        rnd_table = _NO_TABLE  # not read
    status, failing = assign_new_steps(active, parts, id_words(run.P.id), run.sph_arrays(),
                                       np.asarray(run.state.softening_table, np.float64), rnd_table,
                                       config, steps, diag)
    if status != _OK:
        raise EndRun(818 if status == _ZERO_STEP else 888, _step_error_message(run, status, failing, diag),
                     collective=False)
    return steps


def _kick(run, active, steps, gamma, a3inv, dt_gravkick_b):
    P = run.P
    kick = KickConfig(timeline=timeline_of(run), dt_gravkick_b=dt_gravkick_b,
                      min_egy_spec=float(run.units.MinEgySpec), gamma_minus1=gamma - 1,
                      a3inv=a3inv, use_pm=bool(run.cfg.PMGRID))
    dv = np.zeros((active.shape[0], 3), run.cfg.FLOAT_DTYPE)
    kick_particles(active, steps, P.arrays(), run.sph_arrays(), kick, dv)
    if tree_is_kept(run) and run.tree is not None:
        from . import forcetree

        forcetree.kick_nodes(run.tree, active, dv, P.mass)


def _kick_factor(run, comoving, ti0, ti1) -> float:
    """`get_gravkick_factor(ti0, ti1)` (comoving) or `(ti1 - ti0)·Timebase_interval`."""
    if comoving:
        from .driftfac import get_gravkick_factor

        return get_gravkick_factor(run, ti0, ti1)
    return (ti1 - ti0) * run.state.timebase_interval


def _pm_kick_b_before(run) -> float:
    """dt_gravkickB before the particle kicks: the PM kick from the PM step's midpoint to now
    (it enters the gas particles' predicted velocities)."""
    st = run.state
    mid = (st.pm_ti_begstep + st.pm_ti_endstep) // 2
    if run.params.ComovingIntegrationOn:
        return _kick_factor(run, True, st.pm_ti_begstep, st.ti_current) - _kick_factor(run, True, st.pm_ti_begstep, mid)
    return (st.ti_current - mid) * st.timebase_interval


def pm_step(st) -> int:
    """The new PM step: the power of two below dt_displacement/Timebase_interval, the old step
    kept unless an integer number of new steps reaches TIMEBASE, 0 at TIMEBASE."""
    ti_step = TIMEBASE
    while ti_step > (st.dt_displacement / st.timebase_interval):
        ti_step >>= 1
    if ti_step > (st.pm_ti_endstep - st.pm_ti_begstep):
        if ((TIMEBASE - st.pm_ti_endstep) % ti_step) > 0:
            ti_step = st.pm_ti_endstep - st.pm_ti_begstep
    if st.ti_current == TIMEBASE:
        ti_step = 0
    return ti_step


def pm_kick(run) -> None:
    """The long-range kick of a PM step (all particles): `Vel += GravPM·K(mid_old, mid_new)`,
    the new PM step, and the gas particles' predicted velocities."""
    st = run.state
    P = run.P
    comoving = bool(run.params.ComovingIntegrationOn)
    ti_step = pm_step(st)
    tstart = (st.pm_ti_begstep + st.pm_ti_endstep) // 2
    tend = st.pm_ti_endstep + ti_step // 2
    dt_gravkick = _kick_factor(run, comoving, tstart, tend)
    st.pm_ti_begstep = st.pm_ti_endstep
    st.pm_ti_endstep = st.pm_ti_begstep + ti_step
    mid = (st.pm_ti_begstep + st.pm_ti_endstep) // 2
    if comoving:
        dt_gravkick_b = -_kick_factor(run, True, st.pm_ti_begstep, mid)
    else:
        dt_gravkick_b = -(mid - st.pm_ti_begstep) * st.timebase_interval
    fdt = P.vel.dtype
    for rows in row_slices(P.n):  # double-precision temporaries of a slice, not of all particles
        kicked = P.vel[rows].astype(np.float64) + P.grav_pm[rows].astype(np.float64) * dt_gravkick
        P.vel[rows] = kicked.astype(fdt)
    n_gas = run.n_gas
    if n_gas:
        _pm_gas_velpred(run, comoving, dt_gravkick_b)


def _pm_gas_velpred(run, comoving, dt_gravkick_b) -> None:
    """`VelPred = Vel + GravAccel·ΔkA + HydroAccel·ΔkhA + GravPM·ΔkB` of the gas after a PM
    kick (ΔkA, ΔkhA: from each particle's step midpoint to now)."""
    st = run.state
    P = run.P
    s = run.SphP
    for g in row_slices(run.n_gas):  # double-precision temporaries of a slice of the gas
        beg = P.ti_begstep[g].astype(np.int64)
        mid = (P.ti_begstep[g].astype(np.int64) + P.ti_endstep[g]) // 2
        now = np.full(beg.shape, st.ti_current, np.int64)
        if comoving:
            from .driftfac import factors

            kick_a = factors(run, "gravkick", beg, now) - factors(run, "gravkick", beg, mid)
            kick_h = factors(run, "hydrokick", beg, now) - factors(run, "hydrokick", beg, mid)
        else:
            kick_a = kick_h = (st.ti_current - mid) * st.timebase_interval
        vel = (P.vel[g].astype(np.float64) + P.grav_accel[g].astype(np.float64) * kick_a[:, None]
               + s.hydro_accel[g].astype(np.float64) * kick_h[:, None]
               + P.grav_pm[g].astype(np.float64) * dt_gravkick_b)
        s.vel_pred[g] = vel.astype(s.vel_pred.dtype)


def tree_is_kept(run) -> bool:
    """GADGET's test for dynamic tree updates: no rebuild pending at the next force computation."""
    return run.state.num_forces_since_last_domain_decomp < run.state.tot_num_part * run.params.TreeDomainUpdateFrequency


def _update_present_steps(run, active, config):
    """FLEXSTEPS: PresentMinStep / PresentMaxStep and the `Syn Range` line.  The candidate
    steps are those of get_timestep and the power-of-two floor alone (the step rules off, on
    copies of the timeline fields)."""
    st = run.state
    p = run.params
    if st.ti_current % (4 * st.present_min_step) == 0 and st.present_min_step < TIMEBASE:
        st.present_min_step *= 2
    P = run.P
    parts = P.arrays()._replace(ti_endstep=P.ti_endstep.copy(), ti_begstep=P.ti_begstep.copy(),
                                aphys_old=P.aphys_old.copy())
    plain = config._replace(ti_current=-1, present_min_step=1, present_max_step=1,
                            synchronization=False, flexsteps=False, pseudosymmetric=False)
    steps = _new_steps(run, active, parts, plain)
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
    pid = c_int32(int(P.id[i]))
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
