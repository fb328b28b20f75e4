"""pygadget2.driftfac: the cosmological drift/kick tables (driftfac.c, algorithms.md §8.5)."""

import math
import types

import numpy as np
import pytest

from configs import full_config
from pygadget2 import driftfac
from pygadget2.allvars import TIMEBASE

HUBBLE = 0.1


def make_run(time_begin, time_max, omega0, omega_lambda, isotherm=False):
    params = types.SimpleNamespace(TimeBegin=time_begin, TimeMax=time_max, Omega0=omega0,
                                   OmegaLambda=omega_lambda, ComovingIntegrationOn=1)
    state = types.SimpleNamespace(time_begin=time_begin, time_max=time_max,
                                  timebase_interval=(math.log(time_max) - math.log(time_begin)) / TIMEBASE)
    return types.SimpleNamespace(params=params, state=state, units=types.SimpleNamespace(Hubble=HUBBLE),
                                 cfg=full_config(ISOTHERM_EQS=isotherm), drift_tables=None)


def table_ends(time_begin, time_max):
    lb, lm = math.log(time_begin), math.log(time_max)
    return np.exp(lb + ((lm - lb) / 1000) * np.arange(1, 1001))


def independent_integral(f, a0, a1, nodes=64, pieces=64):
    """Composite Gauss–Legendre in ln a (independent of the Kronrod code)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    edges = np.linspace(math.log(a0), math.log(a1), pieces + 1)
    total = 0.0
    for s0, s1 in zip(edges[:-1], edges[1:]):
        s = 0.5 * (s1 - s0) * x + 0.5 * (s1 + s0)
        a = np.exp(s)
        total += 0.5 * (s1 - s0) * np.sum(w * f(a) * a)
    return total


def test_einstein_de_sitter_closed_form():
    a0, a1 = 0.02, 1.0
    run = make_run(a0, a1, 1.0, 0.0)
    tables = driftfac.init_drift_table(run)
    assert run.drift_tables is tables
    a = table_ends(a0, a1)
    # H = Hubble a^-3/2: drift ∫a^-3/2, gravkick ∫a^-1/2, hydrokick (γ=5/3) ∫a^-3/2, all / Hubble
    drift = 2 / HUBBLE * (a0**-0.5 - a**-0.5)
    gravkick = 2 / HUBBLE * (a**0.5 - a0**0.5)
    # the closed forms lose ~eps/(relative interval) to cancellation in the first entries
    np.testing.assert_allclose(tables.drift, drift, rtol=1e-12)
    np.testing.assert_allclose(tables.gravkick, gravkick, rtol=1e-12)
    np.testing.assert_allclose(tables.hydrokick, drift, rtol=1e-12)


def test_isothermal_hydrokick_closed_form():
    a0, a1 = 0.05, 1.0
    run = make_run(a0, a1, 1.0, 0.0, isotherm=True)
    tables = driftfac.init_drift_table(run)
    a = table_ends(a0, a1)
    # γ = 1: integrand 1/(H a) = a^1/2 / Hubble
    np.testing.assert_allclose(tables.hydrokick, 2 / (3 * HUBBLE) * (a**1.5 - a0**1.5), rtol=1e-12)


@pytest.mark.parametrize("omega0,omega_lambda", [(0.3, 0.7), (0.25, 0.0)])
def test_lcdm_and_open_against_independent_quadrature(omega0, omega_lambda):
    a0, a1 = 1 / 128.0, 1.0
    tables = driftfac.init_drift_table(make_run(a0, a1, omega0, omega_lambda))

    def hubble(a):
        return HUBBLE * np.sqrt(omega0 / a**3 + (1 - omega0 - omega_lambda) / a**2 + omega_lambda)

    a = table_ends(a0, a1)
    for i in (0, 1, 7, 500, 999):
        lo = math.exp(math.log(a0))
        ref_d = independent_integral(lambda x: 1 / (hubble(x) * x**3), lo, a[i])
        ref_g = independent_integral(lambda x: 1 / (hubble(x) * x**2), lo, a[i])
        ref_h = independent_integral(lambda x: 1 / (hubble(x) * x ** (3 * (5.0 / 3 - 1)) * x), lo, a[i])
        assert tables.drift[i] == pytest.approx(ref_d, rel=1e-12)
        assert tables.gravkick[i] == pytest.approx(ref_g, rel=1e-12)
        assert tables.hydrokick[i] == pytest.approx(ref_h, rel=1e-12)
    assert np.all(np.diff(tables.drift) > 0)


def test_lookup_interpolates_and_has_gadget_quirk_below_index_two():
    a0, a1 = 0.02, 1.0
    run = make_run(a0, a1, 1.0, 0.0)
    tables = driftfac.init_drift_table(run)
    step = TIMEBASE // 1000  # integer-time span of (about) one table cell
    # u < 2: u * T[0] (linear extrapolation from the first entry, not interpolation T[0]..T[1])
    ti = int(1.5 * TIMEBASE / 1000)
    u = (ti * run.state.timebase_interval) / (math.log(a1) - math.log(a0)) * 1000
    assert driftfac.get_drift_factor(run, 0, ti) == pytest.approx(u * tables.drift[0], rel=1e-15)
    assert driftfac.get_drift_factor(run, 0, ti) != pytest.approx(
        tables.drift[0] + (tables.drift[1] - tables.drift[0]) * (u - 1), rel=1e-9)
    # u >= 2: T[i-1] + (T[i] - T[i-1]) (u - i)
    ti = 700 * step + step // 3
    u = (ti * run.state.timebase_interval) / (math.log(a1) - math.log(a0)) * 1000
    i = int(u)
    expect = tables.gravkick[i - 1] + (tables.gravkick[i] - tables.gravkick[i - 1]) * (u - i)
    assert driftfac.get_gravkick_factor(run, 0, ti) == pytest.approx(expect, rel=1e-15)
    # the end of the timeline (u = 1000) caps the index at 999: T[998] + (T[999] - T[998]) * 1
    assert driftfac.get_hydrokick_factor(run, 0, TIMEBASE) == pytest.approx(tables.hydrokick[999], rel=1e-14)
    # T[i] is the integral up to table point i+1, so at u = i the lookup gives T[i-1]
    assert driftfac.get_drift_factor(run, 0, 500 * TIMEBASE // 1000) == pytest.approx(tables.drift[499], rel=1e-12)


def test_lookup_is_difference_and_close_to_exact_integral():
    a0, a1 = 0.02, 1.0
    run = make_run(a0, a1, 1.0, 0.0)
    driftfac.init_drift_table(run)
    ti0, ti1 = TIMEBASE // 2, TIMEBASE // 2 + TIMEBASE // 64
    f01 = driftfac.get_drift_factor(run, ti0, ti1)
    assert f01 == pytest.approx(driftfac.get_drift_factor(run, 0, ti1) - driftfac.get_drift_factor(run, 0, ti0), rel=1e-12)
    t0 = a0 * math.exp(ti0 * run.state.timebase_interval)
    t1 = a0 * math.exp(ti1 * run.state.timebase_interval)
    assert f01 == pytest.approx(2 / HUBBLE * (t0**-0.5 - t1**-0.5), rel=1e-4)  # linear interpolation error
    # repeated lookups give the same value (GADGET-2.0.7 has no cache, later versions do)
    assert driftfac.get_drift_factor(run, ti0, ti1) == f01


def test_numba_kernel_form_matches_python_lookup():
    import numba

    run = make_run(0.1, 1.0, 0.3, 0.7)
    driftfac.init_drift_table(run)
    timeline = driftfac.timeline_of(run)

    @numba.njit
    def kernel(tl, ti0, ti1):
        return (driftfac.drift_factor(tl, ti0, ti1), driftfac.gravkick_factor(tl, ti0, ti1),
                driftfac.hydrokick_factor(tl, ti0, ti1))

    for ti0, ti1 in ((0, 1000), (1 << 20, 1 << 27), (TIMEBASE - 5, TIMEBASE)):
        assert kernel(timeline, ti0, ti1) == (driftfac.get_drift_factor(run, ti0, ti1),
                                              driftfac.get_gravkick_factor(run, ti0, ti1),
                                              driftfac.get_hydrokick_factor(run, ti0, ti1))
    newtonian = driftfac.Timeline(False, 0.5, timeline.drift, timeline.gravkick, timeline.hydrokick, 0.0, 1.0)
    assert kernel(newtonian, 3, 7) == (2.0, 2.0, 2.0)


def test_bad_times_raise():
    with pytest.raises(ValueError, match="TimeBegin"):
        driftfac.build_drift_tables(0.0, 1.0, HUBBLE, 1.0, 0.0)


def test_lookup_before_init_raises():
    with pytest.raises(RuntimeError, match="init_drift_table"):
        driftfac.get_drift_factor(make_run(0.1, 1.0, 1.0, 0.0), 0, 10)


def test_vectorised_lookup_equals_scalar():
    run = make_run(0.1, 1.0, 0.3, 0.7)
    driftfac.init_drift_table(run)
    ti0 = np.array([0, 5, 1 << 20, TIMEBASE - 7])
    ti1 = np.array([3, 1 << 26, 1 << 27, TIMEBASE])
    for name, scalar in (("drift", driftfac.get_drift_factor), ("gravkick", driftfac.get_gravkick_factor),
                         ("hydrokick", driftfac.get_hydrokick_factor)):
        vec = driftfac.factors(run, name, ti0, ti1)
        assert list(vec) == [scalar(run, a, b) for a, b in zip(ti0, ti1)]
    assert driftfac.factors(run, "drift", 0, ti1).shape == (4,)
