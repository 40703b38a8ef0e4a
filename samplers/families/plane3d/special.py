"""Numerics the plane family's kernels share: angle wrapping, special functions, random variates."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit

PI = math.pi


HALF_LOG_2PI = 0.9189385332046727


_NEG_INF = -np.inf


@njit
def log_gammainc_p(s, x):
    """Log of the regularised lower incomplete gamma ``P(s, x)`` (s > 0, x >= 0)."""
    if x <= 0.0:
        return -np.inf
    if x < s + 1.0:
        ap = s
        term = 1.0 / s
        tot = term
        for _ in range(2000):
            ap += 1.0
            term *= x / ap
            tot += term
            if abs(term) < abs(tot) * 1e-16:
                break
        return math.log(tot) - x + s * math.log(x) - math.lgamma(s)
    # continued fraction for Q (modified Lentz)
    tiny = 1e-300
    bb = x + 1.0 - s
    c = 1.0 / tiny
    d = 1.0 / bb
    h = d
    for i in range(1, 2000):
        an = -i * (i - s)
        bb += 2.0
        d = an * d + bb
        if abs(d) < tiny:
            d = tiny
        c = bb + an / c
        if abs(c) < tiny:
            c = tiny
        d = 1.0 / d
        de = d * c
        h *= de
        if abs(de - 1.0) < 1e-16:
            break
    log_q = math.log(h) - x + s * math.log(x) - math.lgamma(s)
    return math.log1p(-math.exp(log_q))


@njit
def log_tig(x, shape, scale, crit):
    """Log density of IG(shape, scale) truncated to ``x >= crit``."""
    if not (x >= crit):
        return -np.inf
    return (shape * math.log(scale) - math.lgamma(shape) - (shape + 1.0) * math.log(x) - scale / x
            - log_gammainc_p(shape, scale / crit))


@njit
def rtrunc_ig(rng, shape, scale, crit):
    """Exact draw from IG(shape, scale) truncated to ``>= crit``.

    Samples ``y = 1/x ~ Gamma(shape, rate=scale)`` on ``(0, 1/crit]``:
    power-law proposal when ``scale/crit <= 1``; otherwise plain rejection
    from the gamma, falling back to an exponential envelope tangent at the
    bound (exact for a log-concave density, ``shape >= 1``) when the bound cuts
    off most of the mass.  Each branch is an exact sampler of the same target,
    so switching between them after failures keeps the draw exact.
    """
    c = 1.0 / crit
    m = shape
    r = scale
    if r * c <= 1.0:
        for _ in range(1000000):
            v = rng.random()
            if v <= 0.0:
                continue
            y = c * v ** (1.0 / m)
            if rng.random() <= math.exp(-r * y):
                return 1.0 / y
        return crit
    for _ in range(16):
        y = rng.gamma(m, 1.0 / r)
        if 0.0 < y <= c:
            return 1.0 / y
    lam = (m - 1.0) / c - r
    if m >= 1.0 and lam > 0.0:
        e = -math.expm1(-lam * c)
        for _ in range(1000000):
            t = -math.log1p(-rng.random() * e) / lam
            y = c - t
            if y <= 0.0:
                continue
            la = (m - 1.0) * (math.log1p(-t / c) + t / c)
            if math.log(rng.random()) <= la:
                return 1.0 / y
        return crit
    for _ in range(1000000):
        y = rng.gamma(m, 1.0 / r)
        if 0.0 < y <= c:
            return 1.0 / y
    return crit


@njit
def rvonmises(rng, mu, kappa):
    """Von Mises draw on the circle (NumPy's algorithm), returned in ``[0, 2 pi)``."""
    if kappa < 1e-8:
        return 2.0 * PI * rng.random()
    if kappa > 1e6:
        res = mu + rng.standard_normal() / math.sqrt(kappa)
    else:
        if kappa < 1e-5:
            s = 1.0 / kappa + kappa
        else:
            rr = 1.0 + math.sqrt(1.0 + 4.0 * kappa * kappa)
            rho = (rr - math.sqrt(2.0 * rr)) / (2.0 * kappa)
            s = (1.0 + rho * rho) / (2.0 * rho)
        wv = 0.0
        for _ in range(1000000):
            uu = rng.random()
            zz = math.cos(PI * uu)
            wv = (1.0 + s * zz) / (s + zz)
            y = kappa * (s - wv)
            v = rng.random()
            if (y * (2.0 - y) - v >= 0.0) or (math.log(y / v) + 1.0 - y >= 0.0):
                break
        wv = min(1.0, max(-1.0, wv))
        res = math.acos(wv)
        if rng.random() < 0.5:
            res = -res
        res += mu
    res = res - 2.0 * PI * math.floor(res / (2.0 * PI))
    if res >= 2.0 * PI or res < 0.0:
        res = 0.0
    return res


@njit
def wrap_pi(t):
    """An angle wrapped to [0, pi) (a yaw is an axis)."""
    t = t - PI * math.floor(t / PI)
    if t >= PI or t < 0.0:
        t = 0.0
    return t


@njit
def wrap_half(t):
    """Map to ``[-pi/2, pi/2)``."""
    return wrap_pi(t + 0.5 * PI) - 0.5 * PI


@njit
def log_gamma_pdf(x, shape, rate):
    """Log density of Gamma(shape, rate) at x."""
    return shape * math.log(rate) - math.lgamma(shape) + (shape - 1.0) * math.log(x) - rate * x


@njit
def beta_logpdf(x, a, b):
    """Log density of Beta(a, b) at x (-inf outside (0, 1))."""
    if not (0.0 < x < 1.0):
        return -np.inf
    return ((a - 1.0) * math.log(x) + (b - 1.0) * math.log1p(-x)
            + math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b))


@njit
def rtrunc_lognormal(rng, m, s, lo):
    """exp(x), x ~ N(m, s^2) truncated to x >= log(lo), by rejection (the library keeps m >= log lo)."""
    llo = math.log(lo)
    for _ in range(100000):
        x = m + s * rng.standard_normal()
        if x >= llo:
            return max(math.exp(x), lo)  # exp(log lo) may round below lo
    return lo  # not reached when m >= log lo (acceptance >= 1/2)
