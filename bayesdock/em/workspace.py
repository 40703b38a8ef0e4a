"""The EM's work arrays (:class:`Workspace`: the points as columns and the E-step's scratch, allocated
once per fit) and the junk component's parameters."""

from __future__ import annotations

import numpy as np

from bayesdock.em.e_step import CHUNK, NSTAT, PARALLEL_MIN_CHUNKS, estep_stats, estep_stats_serial
from bayesdock.em.m_step import prep
from bayesdock.errors import InputError


def soa(points):
    """The points as three contiguous float64 columns (x, y, z)."""
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {X.shape}")
    return (np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(X[:, 1]), np.ascontiguousarray(X[:, 2]))


def kernel_args(params, gamma, junk, t=None):
    """The kernels' arguments (by :func:`prep`) at ``params = (mu, theta, a, b, w_all)`` with the junk
    ``junk = (jm, jvar)``: ``(comps, (jm, jinv))``, ``comps = (mu, cs, sn, inv_a, inv_b, logc, g1)``;
    ``t`` (free thickness per component) or None (t = gamma a)."""
    mu, theta, a, b, w_all = params
    jm, jvar = junk
    f64 = np.float64
    mu = np.ascontiguousarray(mu, dtype=f64)
    a, b, theta = (np.ascontiguousarray(v, dtype=f64) for v in (a, b, theta))
    k = a.shape[0]
    cs, sn, inv_a, inv_b, g1 = (np.empty(k) for _ in range(5))
    logc, jinv = np.empty(k + 1), np.empty(3)
    free = t is not None
    tt = np.ascontiguousarray(t, dtype=f64) if free else a
    params = (mu, theta, a, b, tt, np.ascontiguousarray(w_all, dtype=f64))
    out = (cs, sn, inv_a, inv_b, g1, logc, jinv, np.zeros((k + 1, 3)))
    prep(params, free, gamma, np.ascontiguousarray(jvar, dtype=f64), out)
    return (mu, cs, sn, inv_a, inv_b, logc, g1), (np.ascontiguousarray(jm, dtype=f64), jinv)


class Workspace:
    """Arrays reused across EM iterations for one data set."""

    def __init__(self, points, k):
        self._points(*soa(points))
        self._scratch(k)

    def _points(self, xs, ys, zs):
        self.xs, self.ys, self.zs = xs, ys, zs
        self.n = self.xs.shape[0]
        self.nchunks = max(1, -(-self.n // CHUNK))
        self.kern = estep_stats if self.nchunks >= PARALLEL_MIN_CHUNKS else estep_stats_serial

    def _scratch(self, k):
        self.k = k
        self.stats = np.empty((self.nchunks, k + 1, NSTAT))
        self.ll = np.empty(self.nchunks)
        self.ref = np.zeros((k + 1, 3))
        self.cs, self.sn, self.inv_a, self.inv_b, self.g1 = (np.empty(k) for _ in range(5))
        self.logc = np.empty(k + 1)
        self.jinv = np.empty(3)

    def twin(self) -> "Workspace":
        """A workspace over the same points (shared, read-only) with scratch arrays of its own."""
        new = object.__new__(Workspace)
        new._points(self.xs, self.ys, self.zs)
        new._scratch(self.k)
        return new

    def estep(self, params, gamma, junk, t=None):
        """Log likelihood and the summed sufficient statistics (K + 1, NSTAT) at ``params = (mu, theta,
        a, b, w_all)`` with the junk ``junk = (jm, jvar)``.

        ``t``: the free thickness per component (None: the fixed family, t = gamma a).
        """
        mu, theta, a, b, w_all = params
        jm, jvar = junk
        free = t is not None
        prep((mu, theta, a, b, t if free else a, w_all), free, gamma, jvar,
             (self.cs, self.sn, self.inv_a, self.inv_b, self.g1, self.logc, self.jinv, self.ref))
        self.kern((self.xs, self.ys, self.zs), (mu, self.cs, self.sn, self.inv_a, self.inv_b, self.logc, self.g1),
                  (jm, self.jinv), self.ref, self.stats, self.ll)
        return float(self.ll.sum()), self.stats.sum(axis=0)


def junk_params(points, priors):
    """The Gaussian family's junk: the points' mean and ``junk_scale`` times their variance per
    axis (at least 10 cm sd per axis)."""
    X = np.asarray(points)
    jm = X.mean(axis=0)
    var = X.var(axis=0)
    # never thinner than 10 cm per axis, so flat scenes keep a proper junk
    jvar = priors.junk_scale * np.maximum(var, 0.01)
    return jm, jvar
