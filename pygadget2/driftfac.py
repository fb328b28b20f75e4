"""Cosmological drift and kick factors: GADGET-2's `driftfac.c` (spec: algorithms.md §8.5).

For comoving runs GADGET-2 tabulates, at the end of `begrun`, for i = 0..999

    DriftTable[i]     = ∫ da / (H(a) a^3)
    GravKickTable[i]  = ∫ da / (H(a) a^2)
    HydroKickTable[i] = ∫ da / (H(a) a^(3(γ-1)) a)

from `exp(log TimeBegin)` to `exp(log TimeBegin + (log TimeMax - log TimeBegin)/1000 · (i+1))`
with GSL's `gsl_integration_qag` (epsabs 0, epsrel 1e-8, GSL_INTEG_GAUSS41), where
`H(a) = Hubble·sqrt(Ω0/a³ + (1−Ω0−ΩΛ)/a² + ΩΛ)`.  The factor between two points of the integer
timeline is read from the table by linear interpolation in log a, with GADGET's quirk that
for table index i ≤ 1 the value is `u·T[0]` (a linear extrapolation from the first entry).

The integrator here is QUADPACK's QAG as GSL implements it, written anew: the 41-point
Gauss–Kronrod rule (Fullerton's abscissae and weights), GSL's error estimate
(`rescale_error`) and acceptance tests, bisection of the interval with the largest error and
the final sum over the intervals in GSL's storage order.  It therefore reproduces GSL's
results to the last bit or nearly so (the only possible difference is the order of equal
error estimates, which never occurs for these smooth integrands); in any case it is accurate
to ~1e-14 relative, far below the 1e-8 requested.

GADGET-2.0.7's lookups do *not* cache the previous result (later GADGET versions do); each
call evaluates the table afresh, which gives the same value anyway.
"""

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from .allvars import DRIFT_TABLE_LENGTH, gamma_of

# 41-point Kronrod rule (xgk[1], xgk[3], ... are the 20-point Gauss abscissae),
# as evaluated by L. W. Fullerton (Bell Labs, 1981) and used by QUADPACK and GSL.
_XGK = np.array([
    0.998859031588277663838315576545863, 0.993128599185094924786122388471320,
    0.981507877450250259193342994720217, 0.963971927277913791267666131197277,
    0.940822633831754753519982722212443, 0.912234428251325905867752441203298,
    0.878276811252281976077442995113078, 0.839116971822218823394529061701521,
    0.795041428837551198350638833272788, 0.746331906460150792614305070355642,
    0.693237656334751384805490711845932, 0.636053680726515025452836696226286,
    0.575140446819710315342946036586425, 0.510867001950827098004364050955251,
    0.443593175238725103199992213492640, 0.373706088715419560672548177024927,
    0.301627868114913004320555356858592, 0.227785851141645078080496195368575,
    0.152605465240922675505220241022678, 0.076526521133497333754640409398838,
    0.0,
])
_WG = np.array([
    0.017614007139152118311861962351853, 0.040601429800386941331039952274932,
    0.062672048334109063569506535187042, 0.083276741576704748724758143222046,
    0.101930119817240435036750135480350, 0.118194531961518417312377377711382,
    0.131688638449176626898494499748163, 0.142096109318382051329298325067165,
    0.149172986472603746787828737001969, 0.152753387130725850698084331955098,
])
_WGK = np.array([
    0.003073583718520531501218293246031, 0.008600269855642942198661787950102,
    0.014626169256971252983787960308868, 0.020388373461266523598010231432755,
    0.025882133604951158834505067096153, 0.031287306777032798958543119323801,
    0.036600169758200798030557240707211, 0.041668873327973686263788305936895,
    0.046434821867497674720231880926108, 0.050944573923728691932707670050345,
    0.055195105348285994744832372419777, 0.059111400880639572374967220648594,
    0.062653237554781168025870122174255, 0.065834597133618422111563556969398,
    0.068648672928521619345623411885368, 0.071054423553444068305790361723210,
    0.073030690332786667495189417658913, 0.074582875400499188986581418362488,
    0.075704497684556674659542775376617, 0.076377867672080736705502835038061,
    0.076600711917999656445049901530102,
])

KIND_DRIFT, KIND_GRAVKICK, KIND_HYDROKICK = 0, 1, 2
_DBL_EPSILON = 2.2204460492503131e-16
_DBL_MIN = 2.2250738585072014e-308
_EPSREL = 1.0e-8
_LIMIT = 100000


@dataclass
class DriftTables:
    """GADGET's DriftTable / GravKickTable / HydroKickTable and the static log-times."""

    drift: np.ndarray
    gravkick: np.ndarray
    hydrokick: np.ndarray
    log_time_begin: float
    log_time_max: float


# --- integrands (driftfac.c's drift_integ, gravkick_integ, hydrokick_integ) ---------------
@numba.njit(cache=True)
def _integrand(kind, a, hubble, omega0, omega_lambda, three_gamma_minus1):
    h = omega0 / (a * a * a) + (1 - omega0 - omega_lambda) / (a * a) + omega_lambda
    h = hubble * math.sqrt(h)
    if kind == 0:
        return 1 / (h * a * a * a)
    if kind == 1:
        return 1 / (h * a * a)
    return 1 / (h * a ** three_gamma_minus1 * a)


@numba.njit(cache=True)
def _rescale_error(err, result_abs, result_asc):
    err = abs(err)
    if result_asc != 0 and err != 0:
        scale = (200 * err / result_asc) ** 1.5
        err = result_asc * scale if scale < 1 else result_asc
    if result_abs > _DBL_MIN / (50 * _DBL_EPSILON):
        min_err = 50 * _DBL_EPSILON * result_abs
        if min_err > err:
            err = min_err
    return err


@numba.njit(cache=True)
def _gauss_kronrod41(kind, lo, hi, args, xgk, wg, wgk, out):
    """41-point Gauss–Kronrod on [lo, hi]; out = (result, abserr, resabs, resasc)."""
    hubble, omega0, omega_lambda, tgm1 = args[0], args[1], args[2], args[3]
    center = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    f_center = _integrand(kind, center, hubble, omega0, omega_lambda, tgm1)
    res_gauss = 0.0
    res_kron = f_center * wgk[20]
    res_abs = abs(res_kron)
    fv1 = np.empty(21)
    fv2 = np.empty(21)
    for j in range(10):  # Gauss points (odd xgk indices)
        k = 2 * j + 1
        dx = half * xgk[k]
        f1 = _integrand(kind, center - dx, hubble, omega0, omega_lambda, tgm1)
        f2 = _integrand(kind, center + dx, hubble, omega0, omega_lambda, tgm1)
        fv1[k] = f1
        fv2[k] = f2
        res_gauss += wg[j] * (f1 + f2)
        res_kron += wgk[k] * (f1 + f2)
        res_abs += wgk[k] * (abs(f1) + abs(f2))
    for j in range(10):  # Kronrod extension points (even xgk indices)
        k = 2 * j
        dx = half * xgk[k]
        f1 = _integrand(kind, center - dx, hubble, omega0, omega_lambda, tgm1)
        f2 = _integrand(kind, center + dx, hubble, omega0, omega_lambda, tgm1)
        fv1[k] = f1
        fv2[k] = f2
        res_kron += wgk[k] * (f1 + f2)
        res_abs += wgk[k] * (abs(f1) + abs(f2))
    mean = res_kron * 0.5
    res_asc = wgk[20] * abs(f_center - mean)
    for k in range(20):
        res_asc += wgk[k] * (abs(fv1[k] - mean) + abs(fv2[k] - mean))
    err = (res_kron - res_gauss) * half
    out[0] = res_kron * half
    out[2] = res_abs * abs(half)
    out[3] = res_asc * abs(half)
    out[1] = _rescale_error(err, out[2], out[3])


@numba.njit(cache=True)
def _largest_error(elist, size):
    best = 0
    for k in range(1, size):
        if elist[k] > elist[best]:
            best = k
    return best


@numba.njit(cache=True)
def _subinterval_too_small(a1, a2, b2):
    e = _DBL_EPSILON
    u = _DBL_MIN
    tmp = (1 + 100 * e) * (abs(a2) + 1000 * u)
    return abs(a1) <= tmp and abs(b2) <= tmp


@numba.njit(cache=True)
def qag41(kind, lo, hi, args, epsrel, limit, xgk, wg, wgk):
    """GSL's `gsl_integration_qag` with epsabs 0 and GAUSS41 for integrand `kind`.

    Returns (result, abserr, status); status 0 = converged, 1 = limit reached,
    2 = round-off, 3 = bad integrand behaviour (GSL would print an error and abort).
    """
    out = np.empty(4)
    _gauss_kronrod41(kind, lo, hi, args, xgk, wg, wgk, out)
    result0, abserr0, resabs0, resasc0 = out[0], out[1], out[2], out[3]
    tolerance = epsrel * abs(result0)
    round_off = 50 * _DBL_EPSILON * resabs0
    if abserr0 <= round_off and abserr0 > tolerance:
        return result0, abserr0, 2
    if (abserr0 <= tolerance and abserr0 != resasc0) or abserr0 == 0.0:
        return result0, abserr0, 0
    if limit == 1:
        return result0, abserr0, 1
    alist = np.empty(limit)
    blist = np.empty(limit)
    rlist = np.empty(limit)
    elist = np.empty(limit)
    alist[0], blist[0], rlist[0], elist[0] = lo, hi, result0, abserr0
    size = 1
    area = result0
    errsum = abserr0
    roundoff1 = 0
    roundoff2 = 0
    status = 0
    iteration = 1
    while True:
        i = _largest_error(elist, size)
        a_i, b_i, r_i, e_i = alist[i], blist[i], rlist[i], elist[i]
        a1 = a_i
        b1 = 0.5 * (a_i + b_i)
        a2 = b1
        b2 = b_i
        _gauss_kronrod41(kind, a1, b1, args, xgk, wg, wgk, out)
        area1, error1, resasc1 = out[0], out[1], out[3]
        _gauss_kronrod41(kind, a2, b2, args, xgk, wg, wgk, out)
        area2, error2, resasc2 = out[0], out[1], out[3]
        area12 = area1 + area2
        error12 = error1 + error2
        errsum += error12 - e_i
        area += area12 - r_i
        if resasc1 != error1 and resasc2 != error2:
            delta = r_i - area12
            if abs(delta) <= 1.0e-5 * abs(area12) and error12 >= 0.99 * e_i:
                roundoff1 += 1
            if iteration >= 10 and error12 > e_i:
                roundoff2 += 1
        tolerance = epsrel * abs(area)
        if errsum > tolerance:
            if roundoff1 >= 6 or roundoff2 >= 20:
                status = 2
            if _subinterval_too_small(a1, a2, b2):
                status = 3
        # GSL's update(): the half with the larger error takes slot i, the other is appended
        if error2 > error1:
            alist[i], blist[i], rlist[i], elist[i] = a2, b2, area2, error2
            alist[size], blist[size], rlist[size], elist[size] = a1, b1, area1, error1
        else:
            alist[i], blist[i], rlist[i], elist[i] = a1, b1, area1, error1
            alist[size], blist[size], rlist[size], elist[size] = a2, b2, area2, error2
        size += 1
        iteration += 1
        if not (iteration < limit and status == 0 and errsum > tolerance):
            break
    result = 0.0
    for k in range(size):
        result += rlist[k]
    if status == 0 and errsum > tolerance:
        status = 1
    return result, errsum, status


@numba.njit(cache=True)
def _build_tables(log_tb, log_tm, args, xgk, wg, wgk, tables, status):
    n = tables.shape[1]
    lo = math.exp(log_tb)
    for i in range(n):
        hi = math.exp(log_tb + ((log_tm - log_tb) / n) * (i + 1))
        for kind in range(3):
            value, _err, st = qag41(kind, lo, hi, args, _EPSREL, _LIMIT, xgk, wg, wgk)
            tables[kind, i] = value
            if st != 0 and status[0] == 0:
                status[0] = st
                status[1] = i


def build_drift_tables(time_begin, time_max, hubble, omega0, omega_lambda, isotherm_eqs=False) -> DriftTables:
    """The three tables of `init_drift_table()` for the given cosmology (pure function)."""
    if not (time_begin > 0 and time_max > 0):
        raise ValueError("comoving drift tables need TimeBegin > 0 and TimeMax > 0 (got %g, %g)"
                         % (time_begin, time_max))
    log_tb = math.log(time_begin)
    log_tm = math.log(time_max)
    gamma_minus1 = gamma_of(bool(isotherm_eqs)) - 1
    args = np.array([hubble, omega0, omega_lambda, 3 * gamma_minus1], np.float64)
    tables = np.zeros((3, DRIFT_TABLE_LENGTH))
    status = np.zeros(2, np.int64)
    _build_tables(log_tb, log_tm, args, _XGK, _WG, _WGK, tables, status)
    if status[0] != 0:
        reason = {1: "maximum number of subdivisions reached", 2: "roundoff error detected",
                  3: "bad integrand behavior found in the integration interval"}[int(status[0])]
        raise ValueError("init_drift_table: integration failed at table entry %d: %s"
                         % (int(status[1]), reason))
    return DriftTables(tables[0].copy(), tables[1].copy(), tables[2].copy(), log_tb, log_tm)


def _time_limits(run):
    state = run.state
    if getattr(state, "time_max", 0.0) > 0:
        return state.time_begin, state.time_max
    return run.params.TimeBegin, run.params.TimeMax


def init_drift_table(run) -> DriftTables:
    """GADGET's `init_drift_table()`: build the tables and keep them in
    `run.drift_tables` (comoving runs; called at the end of begrun)."""
    time_begin, time_max = _time_limits(run)
    tables = build_drift_tables(time_begin, time_max, run.units.Hubble, run.params.Omega0,
                                run.params.OmegaLambda, bool(run.cfg.ISOTHERM_EQS))
    run.drift_tables = tables
    return tables


# --- lookups --------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _table_point(table, log_tb, log_tm, interval, ti):
    a = log_tb + ti * interval
    u = (a - log_tb) / (log_tm - log_tb) * table.shape[0]
    i = int(u)
    if i >= table.shape[0]:
        i = table.shape[0] - 1
    if i <= 1:
        return u * table[0]
    return table[i - 1] + (table[i] - table[i - 1]) * (u - i)


@numba.njit(cache=True, inline="always")
def table_factor(table, log_tb, log_tm, interval, ti0, ti1):
    """The factor between integer times ti0 and ti1 from one table (numba-callable)."""
    return (_table_point(table, log_tb, log_tm, interval, ti1)
            - _table_point(table, log_tb, log_tm, interval, ti0))


@numba.njit(cache=True)
def table_factors(table, log_tb, log_tm, interval, ti0, ti1):
    """`table_factor` for arrays of integer times (elementwise); float64 array."""
    out = np.empty(ti0.shape[0])
    for k in range(ti0.shape[0]):
        out[k] = table_factor(table, log_tb, log_tm, interval, ti0[k], ti1[k])
    return out


def _tables(run) -> DriftTables:
    tables = run.drift_tables
    if tables is None:
        raise RuntimeError("drift tables requested before init_drift_table (comoving runs only)")
    return tables


def _lookup(run, name, ti0, ti1) -> float:
    tables = _tables(run)
    return float(table_factor(getattr(tables, name), tables.log_time_begin, tables.log_time_max,
                              float(run.state.timebase_interval), int(ti0), int(ti1)))


def get_drift_factor(run, ti0, ti1) -> float:
    """∫ da/(H a³) between integer times ti0 and ti1 (GADGET's `get_drift_factor`)."""
    return _lookup(run, "drift", ti0, ti1)


def get_gravkick_factor(run, ti0, ti1) -> float:
    """∫ da/(H a²) between integer times ti0 and ti1 (GADGET's `get_gravkick_factor`)."""
    return _lookup(run, "gravkick", ti0, ti1)


def get_hydrokick_factor(run, ti0, ti1) -> float:
    """∫ da/(H a^(3γ-2)) between ti0 and ti1 (GADGET's `get_hydrokick_factor`)."""
    return _lookup(run, "hydrokick", ti0, ti1)


def factors(run, name, ti0, ti1) -> np.ndarray:
    """Vectorised lookup: table `name` ("drift", "gravkick", "hydrokick") between the integer
    times of the arrays `ti0` and `ti1`; the same values as the scalar functions."""
    tables = _tables(run)
    ti0, ti1 = np.broadcast_arrays(np.asarray(ti0, np.int64), np.asarray(ti1, np.int64))
    shape = ti0.shape
    out = table_factors(getattr(tables, name), tables.log_time_begin, tables.log_time_max,
                        float(run.state.timebase_interval), ti0.ravel(), ti1.ravel())
    return out.reshape(shape)


class Timeline(NamedTuple):
    """What a kernel needs to turn two integer times into a drift or kick factor: the table
    lookups for comoving runs, `(ti1 - ti0)·Timebase_interval` otherwise."""

    comoving: bool
    interval: float
    drift: np.ndarray
    gravkick: np.ndarray
    hydrokick: np.ndarray
    log_time_begin: float
    log_time_max: float


_NO_TABLE = np.zeros(1)


def timeline_of(run) -> Timeline:
    """The :class:`Timeline` bundle of the Run (empty tables for Newtonian runs)."""
    interval = float(run.state.timebase_interval)
    if not run.params.ComovingIntegrationOn:
        return Timeline(False, interval, _NO_TABLE, _NO_TABLE, _NO_TABLE, 0.0, 1.0)
    tables = _tables(run)
    return Timeline(True, interval, tables.drift, tables.gravkick, tables.hydrokick,
                    tables.log_time_begin, tables.log_time_max)


@numba.njit(cache=True, inline="always")
def timeline_factor(comoving, table, log_tb, log_tm, interval, ti0, ti1):
    """The factor from ti0 to ti1 of one table (comoving) or `(ti1 - ti0)·interval`, for the
    kernels; they unpack their Timeline once (numba passes a tuple of arrays to a helper with
    reference counting on every array at every call, which costs more than the lookup).
    Inlined, as are table_factor and _table_point: a call that passes an array costs an atomic
    increment and decrement of its reference count (the kick loop ran twice as fast inlined)."""
    if comoving:
        return table_factor(table, log_tb, log_tm, interval, ti0, ti1)
    return (ti1 - ti0) * interval


@numba.njit(cache=True)
def drift_factor(tl, ti0, ti1):
    """`get_drift_factor(ti0, ti1)` (comoving) or the time difference (numba-callable, for
    code outside per-particle loops)."""
    return timeline_factor(tl.comoving, tl.drift, tl.log_time_begin, tl.log_time_max, tl.interval, ti0, ti1)


@numba.njit(cache=True)
def gravkick_factor(tl, ti0, ti1):
    """`get_gravkick_factor(ti0, ti1)` (comoving) or the time difference."""
    return timeline_factor(tl.comoving, tl.gravkick, tl.log_time_begin, tl.log_time_max, tl.interval, ti0, ti1)


@numba.njit(cache=True)
def hydrokick_factor(tl, ti0, ti1):
    """`get_hydrokick_factor(ti0, ti1)` (comoving) or the time difference."""
    return timeline_factor(tl.comoving, tl.hydrokick, tl.log_time_begin, tl.log_time_max, tl.interval, ti0, ti1)
