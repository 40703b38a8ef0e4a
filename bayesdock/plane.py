r"""The plane parameterisation of a Gaussian component.

A component is :math:`(\mu, \theta, a, b)` with a fixed aspect ratio
:math:`\gamma`:

.. math::

    \Sigma = R(\theta)\,\mathrm{diag}(a, \gamma a, b)\,R(\theta)^\top,

where :math:`R(\theta)` rotates about z.  Its first column is the plane's
horizontal in-plane direction :math:`d = (\cos\theta, \sin\theta, 0)`, the
second the horizontal normal :math:`n = (-\sin\theta, \cos\theta, 0)`, the
third z.  With :math:`u = x - \mu`,

.. math::

    u^\top \Sigma^{-1} u = \frac{|u_{xy}|^2 + (1/\gamma - 1)(u\cdot n)^2}{a}
                           + \frac{u_z^2}{b},
    \qquad |\Sigma| = \gamma a^2 b .

:math:`\theta` is an axis: :math:`\theta` and :math:`\theta + \pi` give the same
:math:`\Sigma`; we report it in :math:`[0, \pi)`.

The *visibility prior* (a surface returns light only when its normal is close
to the beam) is a von Mises density in :math:`2\theta` about the yaw
:math:`\phi(\mu)` of the plane perpendicular to the bearing of :math:`\mu`:

.. math::

    p(\theta \mid \mu) = \frac{\exp\{\kappa \cos 2(\theta - \phi(\mu))\}}{\pi I_0(\kappa)},
    \qquad \phi(\mu) = \operatorname{atan2}(\mu_y, \mu_x) + \pi/2 ,

a proper density on :math:`[0, \pi)` whose normaliser does not depend on
:math:`\mu`.

This module knows nothing of EM, samplers or files: arrays in, arrays out.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_inline, pjit, prange

LOG_2PI = math.log(2.0 * math.pi)

__all__ = [
    "covariance",
    "from_covariance",
    "plane_from_scatter",
    "wrap_yaw",
    "wrap_angle",
    "yaw_difference",
    "visibility_yaw",
    "log_visibility_prior",
    "logpdf",
    "log_norm_const",
    "log_norm_free",
    "quad_form",
    "thickness_factor",
]


def wrap_yaw(theta):
    """Map yaw angles (axes) to ``[0, pi)``."""
    t = np.mod(np.asarray(theta, dtype=float), np.pi)
    return np.where(t >= np.pi, 0.0, t) if np.ndim(t) else (0.0 if t >= np.pi else float(t))


def wrap_angle(a: float) -> float:
    """A heading (not an axis) wrapped to ``(-pi, pi]``."""
    a = math.fmod(float(a), 2.0 * math.pi)
    if a <= -math.pi:
        a += 2.0 * math.pi
    elif a > math.pi:
        a -= 2.0 * math.pi
    return a


def yaw_difference(t1, t2):
    """Smallest angle between two axes, in ``[0, pi/2]``."""
    d = np.mod(np.asarray(t1, dtype=float) - np.asarray(t2, dtype=float), np.pi)
    return np.minimum(d, np.pi - d)


def covariance(theta: float, a: float, b: float, gamma: float) -> np.ndarray:
    """Full covariance of a plane component.

    Returns
    -------
    ndarray of shape (3, 3)
    """
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R @ np.diag([a, gamma * a, b]) @ R.T


def plane_from_scatter(sxx: float, sxy: float, syy: float, szz: float, gamma: float):
    """Maximum-likelihood ``(theta, a, b)`` for a centred weighted scatter.

    The scatter entries are per unit weight (i.e. already divided by the
    total weight).  ``d`` is the leading eigenvector of the 2x2 horizontal
    scatter, ``a = (tr S + (1/gamma - 1) n'Sn) / 2`` and ``b = szz``.
    """
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    s, c = math.sin(theta), math.cos(theta)
    nsn = sxx * s * s - 2.0 * sxy * s * c + syy * c * c
    a = 0.5 * (sxx + syy + (1.0 / gamma - 1.0) * nsn)
    return float(wrap_yaw(theta)), float(a), float(szz)


def plane_from_scatter_free(sxx: float, sxy: float, syy: float, szz: float):
    """Maximum-likelihood ``(theta, a, t, b)`` of the free-thickness family for a centred scatter.

    Per unit weight, as :func:`plane_from_scatter`: ``d`` the leading eigenvector,
    ``a = d'Sd``, ``t = n'Sn`` (the variance across the plane), ``b = szz``.
    """
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    s, c = math.sin(theta), math.cos(theta)
    nsn = sxx * s * s - 2.0 * sxy * s * c + syy * c * c
    return float(wrap_yaw(theta)), float(max(sxx + syy - nsn, 0.0)), float(max(nsn, 0.0)), float(szz)


def from_covariance(cov: np.ndarray, gamma: float):
    """The plane component ``(theta, a, b)`` closest in likelihood to ``cov``.

    For a covariance of the plane form this inverts :func:`covariance`
    exactly; for any other it gives the M-step's answer for data with that
    second moment.
    """
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (3, 3):
        raise ValueError(f"covariance must have shape (3, 3), got {cov.shape}")
    return plane_from_scatter(cov[0, 0], cov[0, 1], cov[1, 1], cov[2, 2], gamma)


def visibility_yaw(mu) -> np.ndarray:
    """Yaw of the plane perpendicular to the beam from the origin to ``mu``.

    Parameters
    ----------
    mu : array_like of shape (..., 3) or (..., 2)
    """
    mu = np.asarray(mu, dtype=float)
    return wrap_yaw(np.arctan2(mu[..., 1], mu[..., 0]) + 0.5 * np.pi)


def log_visibility_prior(theta, mu, kappa: float):
    """Log of the normalised visibility prior ``p(theta | mu)`` on ``[0, pi)``."""
    from scipy.special import i0e

    phi = visibility_yaw(mu)
    # log(pi I0(k)) = log(pi) + log(i0e(k)) + k, stable for large k
    return kappa * np.cos(2.0 * (np.asarray(theta) - phi)) - (
        math.log(math.pi) + math.log(i0e(kappa)) + kappa
    )


# ----------------------------------------------------------------------------
# the density: written here once; EM's kernels, the plane sampler, the emcee
# cross-check and the classifier call these
# ----------------------------------------------------------------------------


@njit_inline
def log_norm_const(a: float, b: float, gamma: float) -> float:
    """``-0.5 * (3 log 2pi + log |Sigma|)`` for a component of the fixed family (t = gamma a)."""
    return -0.5 * (3.0 * LOG_2PI + math.log(gamma) + 2.0 * math.log(a) + math.log(b))


@njit_inline
def log_norm_free(a: float, t: float, b: float) -> float:
    """``-0.5 * (3 log 2pi + log |Sigma|)`` for a component with its own thickness t, |Sigma| = a t b."""
    return -0.5 * (3.0 * LOG_2PI + math.log(a) + math.log(t) + math.log(b))


@njit_inline
def quad_form(ux: float, uy: float, uz: float, c: float, s: float, inv_a: float, inv_b: float,
              g1: float) -> float:
    r"""The squared Mahalanobis distance :math:`u^\top \Sigma^{-1} u` of ``u = x - mu``.

    ``(c, s)`` are the cosine and sine of the yaw, ``inv_a = 1/a``, ``inv_b = 1/b`` and
    ``g1 = a/t - 1`` (:func:`thickness_factor`): with :math:`u_d, u_n` the components along the plane
    and across it,

    .. math::  \frac{u_d^2}{a} + \frac{u_n^2}{t} + \frac{u_z^2}{b}
               = \frac{|u_{xy}|^2 + (a/t - 1)\, u_n^2}{a} + \frac{u_z^2}{b},

    the form that needs one projection.  Every kernel that evaluates a plane component calls this
    one; it is inlined into each (:data:`bayesdock.jit.njit_inline`), so EM's fast-math kernels and the
    samplers' exact ones each round it their own way.
    """
    un = c * uy - s * ux
    return (ux * ux + uy * uy + g1 * un * un) * inv_a + uz * uz * inv_b


@njit_inline
def thickness_factor(a: float, t: float) -> float:
    """``g1 = a/t - 1`` of :func:`quad_form` (the fixed family: t = gamma a, ``g1 = 1/gamma - 1``)."""
    return a / t - 1.0


def mahalanobis2(point, mean, shape):
    """:func:`quad_form` of ``point - mean`` with ``shape = (c, s, inv_a, inv_b, g1)``."""
    x, y, z = point
    mx, my, mz = mean
    return quad_form(x - mx, y - my, z - mz, *shape)


@pjit
def _logpdf_kernel(X, comps, out):
    """``out[i, j]`` = log density of point i under component j; ``comps = (mu, cs, sn, inv_a, inv_b,
    g1, logc)``, ``logc`` the log normalisers."""
    mu, cs, sn, inv_a, inv_b, g1, logc = comps
    n = X.shape[0]
    for j in range(mu.shape[0]):
        mx, my, mz = mu[j, 0], mu[j, 1], mu[j, 2]
        for i in prange(n):
            out[i, j] = logc[j] - 0.5 * quad_form(X[i, 0] - mx, X[i, 1] - my, X[i, 2] - mz, cs[j], sn[j],
                                                  inv_a[j], inv_b[j], g1[j])


def logpdf(X, mu, theta, a, b, gamma: float | None = None, *, t=None) -> np.ndarray:
    """Log densities of points under plane components.

    Parameters
    ----------
    X : ndarray of shape (N, 3)
    mu : ndarray of shape (K, 3)
    theta, a, b : ndarray of shape (K,)
    gamma : float, optional
        The fixed family's aspect ratio (t = gamma a).
    t : ndarray of shape (K,), optional
        Each component's own thickness (the free family); give this or ``gamma``.

    Returns
    -------
    ndarray of shape (N, K)
    """
    if (gamma is None) == (t is None):
        raise ValueError("give either gamma (the fixed family) or t (each component's thickness)")
    f64 = np.float64
    X = np.ascontiguousarray(X, dtype=f64)
    mu = np.ascontiguousarray(np.atleast_2d(mu), dtype=f64)
    theta = np.atleast_1d(np.asarray(theta, dtype=f64))
    a = np.atleast_1d(np.asarray(a, dtype=f64))
    b = np.atleast_1d(np.asarray(b, dtype=f64))
    if t is None:
        g1 = np.full(a.shape, 1.0 / float(gamma) - 1.0)
        logc = -0.5 * (3.0 * LOG_2PI + math.log(gamma) + 2.0 * np.log(a) + np.log(b))
    else:
        t = np.atleast_1d(np.asarray(t, dtype=f64))
        g1 = a / t - 1.0
        logc = -0.5 * (3.0 * LOG_2PI + np.log(a) + np.log(t) + np.log(b))
    out = np.empty((X.shape[0], mu.shape[0]))
    comps = (mu, np.cos(theta), np.sin(theta), 1.0 / a, 1.0 / b, np.ascontiguousarray(g1), np.ascontiguousarray(logc))
    _logpdf_kernel(X, comps, out)
    return out
