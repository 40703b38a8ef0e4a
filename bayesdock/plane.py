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

from bayesdock.jit import njit, pjit, prange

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


@njit
def log_norm_const(a: float, b: float, gamma: float) -> float:
    """``-0.5 * (3 log 2pi + log |Sigma|)`` for a plane component."""
    return -0.5 * (3.0 * 1.8378770664093453 + math.log(gamma) + 2.0 * math.log(a) + math.log(b))


@njit
def mahalanobis2(point, mean, shape):
    """Squared Mahalanobis distance of ``point = (x, y, z)`` from ``mean = (mx, my, mz)`` under
    ``shape = (c, s, inv_a, inv_b, g1)``: ``(c, s)`` = cos, sin of yaw, 1/a, 1/b, ``g1 = 1/gamma - 1``."""
    x, y, z = point
    mx, my, mz = mean
    c, s, inv_a, inv_b, g1 = shape
    ux = x - mx
    uy = y - my
    uz = z - mz
    un = -s * ux + c * uy
    return (ux * ux + uy * uy + g1 * un * un) * inv_a + uz * uz * inv_b


@pjit
def _logpdf_kernel(X, mu, theta, a, b, gamma, out):
    n = X.shape[0]
    k = mu.shape[0]
    g1 = 1.0 / gamma - 1.0
    for j in range(k):
        c = math.cos(theta[j])
        s = math.sin(theta[j])
        ia = 1.0 / a[j]
        ib = 1.0 / b[j]
        lc = log_norm_const(a[j], b[j], gamma)
        mx, my, mz = mu[j, 0], mu[j, 1], mu[j, 2]
        for i in prange(n):
            out[i, j] = lc - 0.5 * mahalanobis2((X[i, 0], X[i, 1], X[i, 2]), (mx, my, mz), (c, s, ia, ib, g1))


def logpdf(X, mu, theta, a, b, gamma: float) -> np.ndarray:
    """Log densities of points under plane components.

    Parameters
    ----------
    X : ndarray of shape (N, 3)
    mu : ndarray of shape (K, 3)
    theta, a, b : ndarray of shape (K,)
    gamma : float

    Returns
    -------
    ndarray of shape (N, K)
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    mu = np.ascontiguousarray(np.atleast_2d(mu), dtype=np.float64)
    theta = np.ascontiguousarray(np.atleast_1d(theta), dtype=np.float64)
    a = np.ascontiguousarray(np.atleast_1d(a), dtype=np.float64)
    b = np.ascontiguousarray(np.atleast_1d(b), dtype=np.float64)
    out = np.empty((X.shape[0], mu.shape[0]))
    _logpdf_kernel(X, mu, theta, a, b, float(gamma), out)
    return out
