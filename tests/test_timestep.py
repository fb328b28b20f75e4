"""Integer timeline, output times and the kick (timestep.py) on small hand-made states."""

import types

import numpy as np
import pytest

from pygadget2 import timestep
from pygadget2.allvars import TIMEBASE, Particles, SphParticles, TimeState
from pygadget2.driftfac import Timeline
from pygadget2.comm import SerialComm
from pygadget2.rng import id_words
from pygadget2.endrun import EndRun


def make_run(**params):
    defaults = dict(ComovingIntegrationOn=0, OutputListOn=0, OutputListTimes=[], TimeBegin=0.0,
                    TimeMax=1.0, TimeBetSnapshot=0.25, TimeOfFirstSnapshot=0.0)
    defaults.update(params)
    p = types.SimpleNamespace(**defaults)
    st = TimeState(time_begin=p.TimeBegin, time_max=p.TimeMax)
    if p.ComovingIntegrationOn:
        st.timebase_interval = (np.log(p.TimeMax) - np.log(p.TimeBegin)) / TIMEBASE
    else:
        st.timebase_interval = (p.TimeMax - p.TimeBegin) / TIMEBASE
    return types.SimpleNamespace(params=p, state=st, comm=SerialComm())


def test_regular_outputs_land_on_the_integer_timeline(capsys):
    run = make_run()
    assert timestep.find_next_outputtime(run, 0) == 0
    assert timestep.find_next_outputtime(run, 1) == TIMEBASE // 4
    assert timestep.find_next_outputtime(run, TIMEBASE) == TIMEBASE
    assert timestep.find_next_outputtime(run, TIMEBASE + 1) == 2 * TIMEBASE
    out = capsys.readouterr().out
    assert "\nSetting next time for snapshot file to Time_next= 0.25\n\n" in out
    assert out.endswith("\nThere is no valid time for a further snapshot file.\n")


def test_comoving_output_is_truncated_onto_the_timeline(capsys):
    run = make_run(ComovingIntegrationOn=1, TimeBegin=0.0909090909, TimeMax=1.0,
                   TimeBetSnapshot=2.0, TimeOfFirstSnapshot=0.1)
    ti = timestep.find_next_outputtime(run, 0)
    exact = np.log(0.1 / 0.0909090909) / run.state.timebase_interval
    assert ti == int(exact)  # (int) truncation: the snapshot comes slightly early
    assert timestep.time_of_ti(run.state, True, ti) <= 0.1


def test_output_list_takes_the_smallest_time_not_before_ti(capsys):
    run = make_run(OutputListOn=1, OutputListTimes=[0.75, 0.5, 2.0, -1.0, 0.5])
    assert timestep.find_next_outputtime(run, 1) == TIMEBASE // 2
    assert timestep.find_next_outputtime(run, TIMEBASE // 2 + 1) == 3 * TIMEBASE // 4


def test_nonpositive_snapshot_spacing_is_error_13123():
    run = make_run(TimeBetSnapshot=0.0)
    with pytest.raises(EndRun) as err:
        timestep.find_next_outputtime(run, 0)
    assert err.value.code == 13123
    assert err.value.message == "TimeBetSnapshot > 0.0 required for your simulation.\n"


def test_c_int_overflow_gives_int_min():
    assert timestep.c_int(3.9) == 3
    assert timestep.c_int(-3.9) == -3
    assert timestep.c_int(2.0**31) == timestep.INT_MIN
    assert timestep.c_int(float("nan")) == timestep.INT_MIN


def _run_kernel(P, soft, min_size=0.0, nostop=False, flexsteps=False, present=(1, 1), ti_current=0,
                max_size=0.01, interval=1.0 / TIMEBASE, sync=False):
    """assign_new_steps on all particles ending at ti_current: (status, failing index, steps, diag)."""
    active = np.flatnonzero(P.ti_endstep == ti_current).astype(np.int64)
    steps = np.zeros(active.size, np.int32)
    diag = np.zeros(5)
    config = timestep.StepConfig(
        err_tol_int=0.025,
        courant_fac=0.15, max_size=max_size, min_size=min_size, dt_displacement=max_size,
        interval=interval, time=0.0, ti_current=ti_current, present_min_step=present[0],
        present_max_step=present[1], fac1=1.0, fac2=1.0, fac3=1.0, hubble_a=1.0, atime=1.0,
        comoving=False, use_pm=False, adaptive_gas_soft=False, nostop=nostop,
        synchronization=sync, flexsteps=flexsteps, pseudosymmetric=False)
    status, failing = timestep.assign_new_steps(active, P.arrays(), id_words(P.id), SphParticles.empty(0).arrays(),
                                                np.asarray(soft, np.float64), np.zeros(3000), config,
                                                steps, diag)
    return status, failing, steps, diag


def test_steps_are_power_of_two_floors_of_the_acceleration_criterion():
    P = Particles.empty(3)
    P.type[:] = 1
    P.grav_accel[:, 0] = [100.0, 1000.0, 10.0]
    soft = np.array([0, 1.0, 0, 0, 0, 0])
    status, _, steps, _ = _run_kernel(P, soft)
    assert status == 0
    for k, a in enumerate([100.0, 1000.0, 10.0]):
        dt = min(np.sqrt(2 * 0.025 * 1.0 / a), 0.01)
        ti = int(dt * TIMEBASE)
        expected = 1 << int(np.floor(np.log2(ti)))
        assert steps[k] == expected


def test_synchronization_keeps_old_step_when_not_commensurate():
    P = Particles.empty(1)
    P.type[:] = 1
    P.grav_accel[:, 0] = 1e-6  # wants the largest step
    P.ti_begstep[:] = 0
    P.ti_endstep[:] = 3 * 1024  # odd multiple: TIMEBASE - 3072 is not divisible by big steps
    soft = np.array([0, 1.0, 0, 0, 0, 0])
    status, _, steps, _ = _run_kernel(P, soft, max_size=0.5, sync=True, ti_current=3 * 1024)
    assert status == 0 and steps[0] == 3 * 1024
    P.ti_endstep[:] = 3 * 1024
    status, _, steps, _ = _run_kernel(P, soft, max_size=0.5, sync=False, ti_current=3 * 1024)
    assert steps[0] == TIMEBASE // 2


def test_step_of_the_whole_run_is_error_818():
    P = Particles.empty(2)
    P.type[:] = 1
    P.grav_accel[:, 0] = 1e-9
    soft = np.array([0, 1.0, 0, 0, 0, 0])
    status, failing, _, diag = _run_kernel(P, soft, max_size=2.0)
    assert status == timestep._ZERO_STEP and failing == 0
    assert diag[4] == TIMEBASE * 2


def test_kick_rounds_dv_to_float_before_adding():
    P = Particles.empty(1)
    P.type[:] = 1
    P.vel[:] = np.float32(1.0)
    P.grav_accel[:] = np.float32(3.3333333)
    active = np.array([0], np.int64)
    steps = np.array([1024], np.int32)
    interval = 1e-3 / 3 / 512  # the kick runs from tick 0 to the new midpoint, tick 512
    dv = np.zeros((1, 3), np.float32)
    table = np.zeros(1)
    kick = timestep.KickConfig(timeline=Timeline(False, interval, table, table, table, 0.0, 1.0),
                               dt_gravkick_b=0.0, min_egy_spec=0.0, gamma_minus1=2.0 / 3, a3inv=1.0,
                               use_pm=False)
    timestep.kick_particles(active, steps, P.arrays(), SphParticles.empty(0).arrays(), kick, dv)
    expected_dv = np.float32(np.float64(np.float32(3.3333333)) * (512 * interval))
    assert dv[0, 0] == expected_dv
    assert P.vel[0, 0] == np.float32(np.float32(1.0) + expected_dv)
    assert P.ti_begstep[0] == 0 and P.ti_endstep[0] == 1024


def test_below_min_timestep_is_888_unless_nostop_clamps_it():
    P = Particles.empty(1)
    P.type[:] = 1
    P.grav_accel[:, 0] = 1e6  # dt = sqrt(0.05/1e6) ~ 2.2e-4
    soft = np.array([0, 1.0, 0, 0, 0, 0])
    status, failing, _, _ = _run_kernel(P, soft, min_size=1e-3)
    assert status == timestep._BELOW_MIN and failing == 0
    status, _, steps, _ = _run_kernel(P, soft, min_size=1e-3, nostop=True)
    assert status == 0
    assert steps[0] == 1 << int(np.floor(np.log2(1e-3 * TIMEBASE)))


def test_flexsteps_puts_each_particle_on_its_group_grid():
    P = Particles.empty(3)
    P.type[:] = 1
    P.grav_accel[:, 0] = 1e-6  # all want the largest allowed step
    P.flex_step_grp[:] = [0, 5000, 123456]
    soft = np.array([0, 1.0, 0, 0, 0, 0])
    min_step, max_step = 1024, 1 << 20
    status, _, steps, _ = _run_kernel(P, soft, flexsteps=True, present=(min_step, max_step), max_size=2.0 ** -9)
    assert status == 0
    wanted = 1 << 19  # power-of-two floor of MaxSizeTimestep / interval
    for k in range(3):
        grp = (P.flex_step_grp[k] % max_step) // min_step * min_step
        assert (P.ti_endstep[k] + grp + steps[k]) % wanted == 0  # ends on the group's grid
        assert 0 < steps[k] <= wanted


def test_doubleprecision_kick_keeps_the_double_velocity_change():
    """With DOUBLEPRECISION GADGET's FLOAT is double: dv is not rounded to float32."""
    P = Particles.empty(1, np.float64)
    P.type[:] = 1
    P.vel[:] = 1.0
    P.grav_accel[:] = 3.3333333333333335
    interval = 1e-3 / 3 / 512
    dv = np.zeros((1, 3), np.float64)
    table = np.zeros(1)
    kick = timestep.KickConfig(timeline=Timeline(False, interval, table, table, table, 0.0, 1.0),
                               dt_gravkick_b=0.0, min_egy_spec=0.0, gamma_minus1=2.0 / 3, a3inv=1.0,
                               use_pm=False)
    timestep.kick_particles(np.array([0], np.int64), np.array([1024], np.int32), P.arrays(),
                            SphParticles.empty(0, np.float64).arrays(), kick, dv)
    expected = 3.3333333333333335 * (512 * interval)
    assert dv[0, 0] == expected and float(np.float32(expected)) != expected
    assert P.vel[0, 0] == 1.0 + expected
