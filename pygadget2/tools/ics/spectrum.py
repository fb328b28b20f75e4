"""Linear power spectra and growth for the cosmological ICs (N-GenIC's `power.c` counterpart):
Eisenstein & Hu (1998, ApJ 496, 605) transfer functions with baryon wiggles (their eqs. 2–24)
and without (the zero-baryon-oscillation fit, eqs. 26–31), or a tabulated spectrum; normalised
to sigma8 at z = 0 with a top-hat of 8 Mpc/h; the linear growth factor D(a) of a
matter + Lambda (+ curvature) universe (Heath 1977 integral) and f = dlnD/dlna.

Wavenumbers here are in h/Mpc and P(k) in (Mpc/h)^3 unless a function says otherwise;
:class:`LinearSpectrum` converts to the IC file's length unit.
"""

import numpy as np

T_CMB = 2.728  # K, as Eisenstein & Hu use
MPC_IN_CM = 3.085678e24


def _t0_tilde(q, alpha_c, beta_c):
    ln = np.log(np.e + 1.8 * beta_c * q)
    c = 14.2 / alpha_c + 386.0 / (1.0 + 69.9 * q ** 1.08)
    return ln / (ln + c * q * q)


def eisenstein_hu(k, omega0, omega_baryon, hubble_param, wiggles=True):
    """Transfer function T(k) (k in h/Mpc, T -> 1 for k -> 0) of cold dark matter + baryons."""
    k = np.asarray(k, dtype=np.float64) * hubble_param  # 1/Mpc
    h2 = hubble_param ** 2
    theta = T_CMB / 2.7
    om, ob = omega0 * h2, omega_baryon * h2
    fb = omega_baryon / omega0
    if not wiggles or omega_baryon <= 0:
        s = 44.5 * np.log(9.83 / om) / np.sqrt(1.0 + 10.0 * ob ** 0.75)
        alpha_gamma = 1.0 - 0.328 * np.log(431.0 * om) * fb + 0.38 * np.log(22.3 * om) * fb * fb
        gamma_eff = omega0 * hubble_param * (alpha_gamma + (1.0 - alpha_gamma) / (1.0 + (0.43 * k * s) ** 4))
        q = k / hubble_param * theta ** 2 / gamma_eff
        l0 = np.log(2.0 * np.e + 1.8 * q)
        c0 = 14.2 + 731.0 / (1.0 + 62.5 * q)
        return l0 / (l0 + c0 * q * q)
    fc = 1.0 - fb
    z_eq = 2.50e4 * om * theta ** -4
    k_eq = 7.46e-2 * om * theta ** -2
    b1 = 0.313 * om ** -0.419 * (1.0 + 0.607 * om ** 0.674)
    b2 = 0.238 * om ** 0.223
    z_d = 1291.0 * om ** 0.251 / (1.0 + 0.659 * om ** 0.828) * (1.0 + b1 * ob ** b2)
    r_d = 31.5 * ob * theta ** -4 * (1.0e3 / z_d)
    r_eq = 31.5 * ob * theta ** -4 * (1.0e3 / z_eq)
    s = 2.0 / (3.0 * k_eq) * np.sqrt(6.0 / r_eq) * np.log((np.sqrt(1.0 + r_d) + np.sqrt(r_d + r_eq))
                                                          / (1.0 + np.sqrt(r_eq)))
    k_silk = 1.6 * ob ** 0.52 * om ** 0.73 * (1.0 + (10.4 * om) ** -0.95)
    q = k / (13.41 * k_eq)
    a1 = (46.9 * om) ** 0.670 * (1.0 + (32.1 * om) ** -0.532)
    a2 = (12.0 * om) ** 0.424 * (1.0 + (45.0 * om) ** -0.582)
    alpha_c = a1 ** -fb * a2 ** -(fb ** 3)
    bb1 = 0.944 / (1.0 + (458.0 * om) ** -0.708)
    bb2 = (0.395 * om) ** -0.0266
    beta_c = 1.0 / (1.0 + bb1 * (fc ** bb2 - 1.0))
    f = 1.0 / (1.0 + (k * s / 5.4) ** 4)
    t_c = f * _t0_tilde(q, 1.0, beta_c) + (1.0 - f) * _t0_tilde(q, alpha_c, beta_c)
    y = (1.0 + z_eq) / (1.0 + z_d)
    sy = np.sqrt(1.0 + y)
    g = y * (-6.0 * sy + (2.0 + 3.0 * y) * np.log((sy + 1.0) / (sy - 1.0)))
    alpha_b = 2.07 * k_eq * s * (1.0 + r_d) ** -0.75 * g
    beta_node = 8.41 * om ** 0.435
    ks = np.maximum(k * s, 1e-30)
    s_tilde = s / (1.0 + (beta_node / ks) ** 3) ** (1.0 / 3.0)
    beta_b = 0.5 + fb + (3.0 - 2.0 * fb) * np.sqrt((17.2 * om) ** 2 + 1.0)
    x = k * s_tilde
    j0 = np.where(x > 1e-8, np.sin(x) / np.where(x > 1e-8, x, 1.0), 1.0)
    t_b = (_t0_tilde(q, 1.0, 1.0) / (1.0 + (k * s / 5.2) ** 2)
           + alpha_b / (1.0 + (beta_b / ks) ** 3) * np.exp(-(k / k_silk) ** 1.4)) * j0
    return fb * t_b + fc * t_c


def tophat_window(x):
    x = np.asarray(x, dtype=np.float64)
    small = x < 1e-3
    xs = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x * x / 10.0, 3.0 * (np.sin(xs) - xs * np.cos(xs)) / xs ** 3)


def sigma_r(power, radius, kmin=1e-5, kmax=1e3, n=4000):
    """rms of the field smoothed with a top hat of `radius` (1/k units of `power`)."""
    lnk = np.linspace(np.log(kmin), np.log(kmax), n)
    k = np.exp(lnk)
    integrand = k ** 3 * power(k) * tophat_window(k * radius) ** 2 / (2.0 * np.pi ** 2)
    return float(np.sqrt(np.trapezoid(integrand, lnk)))


def read_table(path, layout="k-p"):
    """A tabulated spectrum: `k-p` (columns k [h/Mpc], P(k) [(Mpc/h)^3]) or `ngenic` (N-GenIC's
    WhichSpectrum 2 file: log10 k [h/Mpc], log10 Delta^2(k)).  Lines starting with '#' are skipped.
    Returns (k, P) in h/Mpc and (Mpc/h)^3."""
    try:
        table = np.loadtxt(path, comments="#", ndmin=2)
    except ValueError as exc:
        raise ValueError("spectrum file '%s': not two numeric columns (%s)" % (path, exc)) from None
    if table.shape[1] < 2 or len(table) < 2:
        raise ValueError("spectrum file '%s': need at least two rows of two columns" % path)
    if layout == "ngenic":
        k = 10.0 ** table[:, 0]
        power = 10.0 ** table[:, 1] * 2.0 * np.pi ** 2 / k ** 3
    elif layout == "k-p":
        k, power = table[:, 0], table[:, 1]
    else:
        raise ValueError("unknown spectrum table layout %r (k-p or ngenic)" % layout)
    if np.any(k <= 0) or np.any(power <= 0) or np.any(np.diff(k) <= 0):
        raise ValueError("spectrum file '%s': k must increase and k, P be > 0" % path)
    return k, power


class Cosmology:
    """Omega0, OmegaLambda, h (as the parameter file); E(a) = H(a)/H0, growth D(a), f(a)."""

    def __init__(self, omega0=0.3, omega_lambda=0.7, hubble_param=0.7):
        self.omega0, self.omega_lambda, self.hubble_param = omega0, omega_lambda, hubble_param

    def efunc(self, a):
        ok = 1.0 - self.omega0 - self.omega_lambda
        return np.sqrt(self.omega0 / a ** 3 + ok / a ** 2 + self.omega_lambda)

    def _growth_unnormalised(self, a, n=4000):
        x = np.linspace(0.0, a, n + 1)[1:]
        integrand = 1.0 / (x * self.efunc(x)) ** 3
        # the integrand ~ x^(3/2)/Omega0^(3/2) near 0: add the analytic first interval
        head = (2.0 / 5.0) * x[0] ** 2.5 / self.omega0 ** 1.5
        return 2.5 * self.omega0 * self.efunc(a) * (head + np.trapezoid(integrand, x))

    def growth(self, a):
        """Linear growth factor D(a), D(1) = 1."""
        return self._growth_unnormalised(a) / self._growth_unnormalised(1.0)

    def growth_rate(self, a, eps=1e-4):
        """f = dlnD/dlna."""
        up, down = self._growth_unnormalised(a * (1 + eps)), self._growth_unnormalised(a * (1 - eps))
        return float((np.log(up) - np.log(down)) / (np.log1p(eps) - np.log1p(-eps)))


class LinearSpectrum:
    """P(k) at z = 0, normalised to sigma8, callable with k in h/Mpc (P in (Mpc/h)^3).

    `kind`: "eh" (Eisenstein & Hu with wiggles), "eh-nowiggle", or "table" (then `table` =
    (k, P) from :func:`read_table`, interpolated in log-log and extrapolated as power laws).
    `sigma8` None keeps a table's own amplitude."""

    def __init__(self, kind="eh", omega0=0.3, omega_baryon=0.04, hubble_param=0.7, sigma8=0.9,
                 primordial_index=1.0, table=None):
        self.kind = kind
        self.omega0, self.omega_baryon, self.hubble_param = omega0, omega_baryon, hubble_param
        self.primordial_index = primordial_index
        if kind == "table":
            if table is None:
                raise ValueError("a tabulated spectrum needs a table")
            self._lnk, self._lnp = np.log(table[0]), np.log(table[1])
        elif kind not in ("eh", "eh-nowiggle"):
            raise ValueError("unknown spectrum %r (eh, eh-nowiggle, table)" % kind)
        self.amplitude = 1.0
        if sigma8 is not None:
            self.amplitude = (sigma8 / sigma_r(self, 8.0)) ** 2
        self.sigma8 = sigma_r(self, 8.0)

    def _shape(self, k):
        if self.kind == "table":
            lnk = np.log(k)
            inside = np.interp(lnk, self._lnk, self._lnp)
            lo = self._lnp[0] + (lnk - self._lnk[0]) * (self._lnp[1] - self._lnp[0]) / (self._lnk[1] - self._lnk[0])
            hi = self._lnp[-1] + (lnk - self._lnk[-1]) * (self._lnp[-1] - self._lnp[-2]) / (self._lnk[-1] - self._lnk[-2])
            return np.exp(np.where(lnk < self._lnk[0], lo, np.where(lnk > self._lnk[-1], hi, inside)))
        t = eisenstein_hu(k, self.omega0, self.omega_baryon, self.hubble_param, self.kind == "eh")
        return k ** self.primordial_index * t * t

    def __call__(self, k):
        k = np.asarray(k, dtype=np.float64)
        return self.amplitude * self._shape(np.maximum(k, 1e-30))

    def in_units(self, k_internal, unit_length_in_cm, growth=1.0):
        """P at wavenumbers given in 1/(internal length, h-units), in internal length^3, times D^2."""
        mpc = MPC_IN_CM / unit_length_in_cm  # internal lengths per Mpc
        return self(np.asarray(k_internal) * mpc) * mpc ** 3 * growth ** 2
