"""Mass models of the galaxy generators (MakeDiskGalaxy's ingredients; Hernquist 1990, Freeman
1970, Mo, Mao & White 1998): Hernquist spheres, the exponential disk's rotation curve (with the
modified Bessel functions in their Abramowitz & Stegun 9.8.1–9.8.8 polynomial forms, scaled by
exp(-+x) so large arguments do not overflow), and the spherical Jeans equation.
"""

import numpy as np


def _poly(t, coefficients):
    return sum(c * t ** i for i, c in enumerate(coefficients))


_I0_SMALL = (1.0, 3.5156229, 3.0899424, 1.2067492, 0.2659732, 0.0360768, 0.0045813)
_I0_LARGE = (0.39894228, 0.01328592, 0.00225319, -0.00157565, 0.00916281, -0.02057706, 0.02635537,
             -0.01647633, 0.00392377)
_I1_SMALL = (0.5, 0.87890594, 0.51498869, 0.15084934, 0.02658733, 0.00301532, 0.00032411)
_I1_LARGE = (0.39894228, -0.03988024, -0.00362018, 0.00163801, -0.01031555, 0.02282967, -0.02895312,
             0.01787654, -0.00420059)
_K0_SMALL = (-0.57721566, 0.42278420, 0.23069756, 0.03488590, 0.00262698, 0.00010750, 0.0000074)
_K0_LARGE = (1.25331414, -0.07832358, 0.02189568, -0.01062446, 0.00587872, -0.00251540, 0.00053208)
_K1_SMALL = (1.0, 0.15443144, -0.67278579, -0.18156897, -0.01919402, -0.00110404, -0.00004686)
_K1_LARGE = (1.25331414, 0.23498619, -0.03655620, 0.01504268, -0.00780353, 0.00325614, -0.00068245)


def bessel_i0e(x):
    """exp(-x) I0(x), x >= 0."""
    x = np.asarray(x, dtype=np.float64)
    small = x <= 3.75
    xs, xl = np.where(small, x, 3.75), np.where(small, 3.75, x)
    return np.where(small, _poly((xs / 3.75) ** 2, _I0_SMALL) * np.exp(-xs),
                    _poly(3.75 / xl, _I0_LARGE) / np.sqrt(xl))


def bessel_i1e(x):
    """exp(-x) I1(x), x >= 0."""
    x = np.asarray(x, dtype=np.float64)
    small = x <= 3.75
    xs, xl = np.where(small, x, 3.75), np.where(small, 3.75, x)
    return np.where(small, xs * _poly((xs / 3.75) ** 2, _I1_SMALL) * np.exp(-xs),
                    _poly(3.75 / xl, _I1_LARGE) / np.sqrt(xl))


def bessel_k0e(x):
    """exp(x) K0(x), x > 0."""
    x = np.asarray(x, dtype=np.float64)
    small = x <= 2.0
    xs, xl = np.where(small, x, 2.0), np.where(small, 2.0, x)
    i0 = bessel_i0e(xs) * np.exp(xs)
    return np.where(small, (-np.log(xs / 2.0) * i0 + _poly((xs / 2.0) ** 2, _K0_SMALL)) * np.exp(xs),
                    _poly(2.0 / xl, _K0_LARGE) / np.sqrt(xl))


def bessel_k1e(x):
    """exp(x) K1(x), x > 0."""
    x = np.asarray(x, dtype=np.float64)
    small = x <= 2.0
    xs, xl = np.where(small, x, 2.0), np.where(small, 2.0, x)
    i1 = bessel_i1e(xs) * np.exp(xs)
    return np.where(small, (xs * np.log(xs / 2.0) * i1 + _poly((xs / 2.0) ** 2, _K1_SMALL)) / xs * np.exp(xs),
                    _poly(2.0 / xl, _K1_LARGE) / np.sqrt(xl))


# --- Hernquist sphere -----------------------------------------------------------------------
def hernquist_mass(r, mass, a):
    return mass * r ** 2 / (r + a) ** 2


def hernquist_density(r, mass, a):
    return mass * a / (2.0 * np.pi * r * (r + a) ** 3)


def truncated_hernquist_mass(r, mass, a, r_max=None):
    """Mass within r of a Hernquist sphere cut at r_max and rescaled to total `mass`."""
    if r_max is None:
        return hernquist_mass(r, mass, a)
    return hernquist_mass(np.minimum(r, r_max), mass, a) / hernquist_mass(r_max, 1.0, a)


def truncated_hernquist_density(r, mass, a, r_max=None):
    if r_max is None:
        return hernquist_density(r, mass, a)
    rho = hernquist_density(r, mass, a) / hernquist_mass(r_max, 1.0, a)
    return np.where(np.asarray(r) <= r_max, rho, 0.0)


def hernquist_radii(n, a, rng, r_max=None):
    """Radii of n particles drawn from a Hernquist sphere of scale a (truncated at r_max)."""
    top = 1.0 if r_max is None else (r_max / (r_max + a)) ** 2
    s = np.sqrt(rng.random(n) * top)
    return a * s / (1.0 - s)


def hernquist_scale_from_nfw(r200, concentration):
    """Hernquist a with the NFW halo's inner density (Springel, Di Matteo & Hernquist 2005 eq. 2)."""
    rs = r200 / concentration
    c = concentration
    return rs * np.sqrt(2.0 * (np.log(1.0 + c) - c / (1.0 + c)))


# --- exponential disk -----------------------------------------------------------------------
def exponential_disk_vc2(R, mass, scale_length, G):
    """v_c^2 in the plane of a razor-thin exponential disk (Freeman 1970)."""
    y = np.maximum(np.asarray(R, np.float64) / (2.0 * scale_length), 1e-12)
    bessel = bessel_i0e(y) * bessel_k0e(y) - bessel_i1e(y) * bessel_k1e(y)
    return 2.0 * G * mass / scale_length * y * y * bessel


def bessel_j1(x):
    """J1(x), x >= 0 (rational approximation below 8, asymptotic form with polynomial corrections above)."""
    x = np.asarray(x, dtype=np.float64)
    small = x < 8.0
    xs, xl = np.where(small, x, 1.0), np.where(small, 8.0, x)
    y = xs * xs
    num = xs * (72362614232.0 + y * (-7895059235.0 + y * (242396853.1 + y * (-2972611.439 + y * (15704.48260
                                                                                               + y * (-30.16036606))))))
    den = 144725228442.0 + y * (2300535178.0 + y * (18583304.74 + y * (99447.43394 + y * (376.9991397 + y))))
    z = 8.0 / xl
    y = z * z
    shifted = xl - 2.356194491
    p1 = 1.0 + y * (0.183105e-2 + y * (-0.3516396496e-4 + y * (0.2457520174e-5 + y * (-0.240337019e-6))))
    p2 = 0.04687499995 + y * (-0.2002690873e-3 + y * (0.8449199096e-5 + y * (-0.88228987e-6 + y * 0.105787412e-6)))
    large = np.sqrt(0.636619772 / xl) * (np.cos(shifted) * p1 - z * np.sin(shifted) * p2)
    return np.where(small, num / den, large)


def _sech2_layer_factor(q, zeta):
    """I(q, zeta) = int sech^2(u) exp(-q |zeta - u|) du / 2 for q = k z0, zeta = z / z0: the
    vertical factor of a sech^2 layer in the Hankel integral at height z."""
    u = np.linspace(-30.0, 30.0, 6001)
    w = 0.5 / np.cosh(u) ** 2
    q = np.asarray(q)[:, None]
    return np.stack([np.trapezoid(w * np.exp(-q * np.abs(z - u)), u, axis=1) for z in np.atleast_1d(zeta)], axis=1)


def thick_exponential_disk_vc2(R, z, mass, scale_length, z0, G):
    """R times the radial force, at (R, z) for each pair of the grids R x z, of an exponential
    disk with sech^2(z/z0) layers (Hankel integral):
    v_c^2 = 2 pi G Sigma0 Rd^2 R int_0^inf k J1(kR) I(k z0, z/z0) (1 + k^2 Rd^2)^(-3/2) dk, I = 1 for
    a razor-thin disk at z = 0 (Freeman's formula).  The thin formula overestimates the rotation
    of a disk of thickness z0, most in its inner part."""
    R = np.atleast_1d(np.asarray(R, np.float64))
    zeta = np.atleast_1d(np.abs(np.asarray(z, np.float64))) / z0
    q_table = np.concatenate([[0.0], np.geomspace(1e-4, 1e4, 300)])
    i_table = _sech2_layer_factor(q_table, zeta)
    sigma0 = mass / (2.0 * np.pi * scale_length ** 2)
    k_max = 200.0 / scale_length
    out = np.empty((len(R), len(zeta)))
    for n, r in enumerate(R):
        dk = min(0.05 / max(r, 1e-6), 0.02 / scale_length)
        k = np.arange(0.0, k_max + dk, dk)
        base = k * bessel_j1(k * r) / (1.0 + (k * scale_length) ** 2) ** 1.5
        layers = np.stack([np.interp(k * z0, q_table, i_table[:, j]) for j in range(len(zeta))])
        out[n] = 2.0 * np.pi * G * sigma0 * scale_length ** 2 * r * np.trapezoid(base[None, :] * layers, k, axis=1)
    return out


def exponential_disk_mass(R, mass, scale_length):
    x = np.asarray(R, np.float64) / scale_length
    return mass * (1.0 - (1.0 + x) * np.exp(-x))


def exponential_disk_radii(n, scale_length, rng):
    """Cylindrical radii of n particles of an exponential disk (inverse of the cumulative mass)."""
    x = np.concatenate([np.linspace(0.0, 1.0, 2001)[:-1], np.geomspace(1.0, 60.0, 4000)])
    cumulative = 1.0 - (1.0 + x) * np.exp(-x)
    return np.interp(rng.random(n), cumulative, x) * scale_length


# --- spherical Jeans equation ---------------------------------------------------------------
def jeans_dispersion(r, density, enclosed_mass, G, r_grid):
    """Isotropic sigma^2(r) = 1/rho(r) int_r^inf rho G M(r') / r'^2 dr' for a tracer `density(r)`
    in the total mass `enclosed_mass(r)`, integrated on the increasing log grid `r_grid`
    (beyond its end rho ~ r^-4 and M constant are assumed)."""
    rho = density(r_grid)
    integrand = rho * G * enclosed_mass(r_grid) / r_grid ** 2 * r_grid  # d ln r
    lnr = np.log(r_grid)
    steps = 0.5 * (integrand[1:] + integrand[:-1]) * np.diff(lnr)
    outer = np.concatenate([np.cumsum(steps[::-1])[::-1], [0.0]])
    outer += integrand[-1] / 5.0  # the r^-6 tail beyond the grid
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma2 = np.where(rho > 0, outer / np.where(rho > 0, rho, 1.0), 0.0)
    return np.interp(np.log(r), lnr, sigma2)


def spherical_potential(r, enclosed_mass, G, r_grid):
    """Phi(r) of a spherical mass distribution with cumulative mass `enclosed_mass`."""
    m = enclosed_mass(r_grid)
    integrand = G * m / r_grid  # G M / r^2 dr = G M / r dlnr
    lnr = np.log(r_grid)
    steps = 0.5 * (integrand[1:] + integrand[:-1]) * np.diff(lnr)
    outer = np.concatenate([np.cumsum(steps[::-1])[::-1], [0.0]])
    phi = -G * m[-1] / r_grid[-1] - outer
    return np.interp(np.log(r), lnr, phi)
