"""What EM returns: :class:`EMResult` (one fit) and :class:`EMSelection` (the fits over K and the
chosen one)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bayesdock.em.e_step import (
    CHUNK,
    PARALLEL_MIN_CHUNKS,
    ft_loglik_par,
    ft_loglik_serial,
    ft_moments_par,
    ft_moments_serial,
    log_resp,
)
from bayesdock.em.workspace import kernel_args, soa
from bayesdock.priors import PlanePriors


class ConvergenceWarning(UserWarning):
    """EM stopped at its iteration limit before reaching the tolerance."""


@dataclass
class EMResult:
    """One MAP-EM fit with K object components (plus the junk component).

    Attributes
    ----------
    mu : ndarray of shape (K, 3)
    theta, a, b : ndarray of shape (K,)
        Yaw in [0, pi), sizes in m^2.
    weights : ndarray of shape (K,)
        Object component weights (the junk's is ``junk_weight``).
    log_lik, log_post : float
        At the returned parameters.
    history : ndarray of shape (n_iter + 1,)
        Log posterior at each iteration's parameters (non-decreasing).
    search_points : int
        0 when EM iterated on all ``n_points`` points.  Otherwise
        :func:`select_k` found this fit on its search subsample of that many
        points and did not refine it: ``log_lik``, ``log_post`` and the scores
        are still those of all the points, but ``history`` and ``n_iter`` are
        the subsample's.
    """

    mu: np.ndarray
    theta: np.ndarray
    a: np.ndarray
    b: np.ndarray
    weights: np.ndarray
    junk_weight: float
    junk_mean: np.ndarray
    junk_var: np.ndarray
    gamma: float
    log_lik: float
    log_post: float
    n_iter: int
    converged: bool
    history: np.ndarray
    priors: PlanePriors
    n_points: int
    n_init: int = 1
    best_init: int = 0
    all_log_post: list = field(default_factory=list)
    seconds: float = 0.0
    search_points: int = 0
    #: variance across the plane per component (m^2) in the free-thickness family; None in the
    #: paper's family (t = gamma a)
    t: np.ndarray | None = None

    @property
    def k(self) -> int:
        """Number of object components."""
        return int(self.mu.shape[0])

    @property
    def free(self) -> bool:
        """Whether the thickness is a free parameter of each component."""
        return self.t is not None

    @property
    def thickness(self) -> str:
        """``"free"`` (t is each component's own) or ``"fixed"`` (the paper's t = gamma a)."""
        return "free" if self.free else "fixed"

    @property
    def thickness_var(self) -> np.ndarray:
        """Variance across each plane (m^2): ``t``, or ``gamma a`` in the fixed family."""
        return np.asarray(self.t) if self.free else self.gamma * np.asarray(self.a)

    @property
    def n_params(self) -> int:
        """Free parameters: 3 mean + 3 shape (4 with a free thickness) + 1 weight per object component."""
        return (8 if self.free else 7) * self.k

    def bic(self) -> float:
        """Bayesian information criterion (lower is better)."""
        return -2.0 * self.log_lik + self.n_params * math.log(self.n_points)

    def free_thickness_log_lik(self, points, floor: float = 0.015**2) -> float:
        """Log likelihood of the fitted partition with each plane's thickness re-estimated.

        Same means, yaws, weights and vertical sizes; along the plane and
        across it the variances are the responsibility-weighted ML values
        (across: at least ``floor``, the sensor's range variance).  See
        :func:`select_k` for why this is the right likelihood for choosing K.
        """
        xs, ys, zs = soa(points)
        w_all = np.concatenate([[self.junk_weight], self.weights])
        comps, junk = kernel_args((self.mu, self.theta, self.a, self.b, w_all), self.gamma,
                                  (self.junk_mean, self.junk_var), self.t if self.free else None)
        mu, cs, sn, inv_a, inv_b, logc, g1 = comps
        nchunks = max(1, -(-xs.shape[0] // CHUNK))
        par = nchunks >= PARALLEL_MIN_CHUNKS
        mom = np.empty((nchunks, self.k + 1, 3))
        (ft_moments_par if par else ft_moments_serial)((xs, ys, zs), comps, junk, mom)
        mom = mom.sum(axis=0)[1:]  # chunk order: independent of the number of threads
        nj = np.maximum(mom[:, 0], 1e-12)
        t = np.maximum(floor, mom[:, 2] / nj)
        ad = np.maximum(self.priors.a_crit, mom[:, 1] / nj)
        lc = np.empty(self.k + 1)
        lc[0] = logc[0]
        lc[1:] = (np.log(np.maximum(self.weights, 1e-300))
                  - 0.5 * (3 * math.log(2 * math.pi) + np.log(ad) + np.log(t) + np.log(self.b)))
        ll = np.empty(nchunks)
        (ft_loglik_par if par else ft_loglik_serial)((xs, ys, zs), (mu, cs, sn), junk,
                                                     (lc, 1.0 / ad, inv_b, ad / t - 1.0), ll)
        return float(ll.sum())

    def fbic(self, points) -> float:
        """BIC under the free-thickness likelihood (8 parameters per component)."""
        return -2.0 * self.free_thickness_log_lik(points) + 8 * self.k * math.log(self.n_points)

    def log_responsibilities(self, points) -> np.ndarray:
        """Log responsibilities, ndarray of shape (N, K + 1); column 0 is the junk."""
        xs, ys, zs = soa(points)
        w_all = np.concatenate([[self.junk_weight], self.weights])
        comps, junk = kernel_args((self.mu, self.theta, self.a, self.b, w_all), self.gamma,
                                  (self.junk_mean, self.junk_var), self.t if self.free else None)
        out = np.empty((xs.shape[0], self.k + 1))
        log_resp((xs, ys, zs), comps, junk, out)
        return out

    def labels(self, points) -> np.ndarray:
        """Most responsible component per point: 0..K-1, or -1 for the junk."""
        return np.argmax(self.log_responsibilities(points), axis=1) - 1

    def components(self) -> list[dict]:
        """Components as dictionaries (mean, yaw, a, b, weight; and t when the thickness is free)."""
        out = []
        for j in range(self.k):
            c = {"mean": [float(v) for v in self.mu[j]], "yaw": float(self.theta[j]),
                 "a": float(self.a[j]), "b": float(self.b[j]), "weight": float(self.weights[j])}
            if self.free:
                c["t"] = float(self.t[j])
            out.append(c)
        return out

    def start(self) -> tuple:
        """This fit as a full EM start ``(mu, theta, a, b, w_all, t)``."""
        return (self.mu, self.theta, self.a, self.b, np.concatenate([[self.junk_weight], self.weights]),
                self.thickness_var)


@dataclass
class EMSelection:
    """EM fits across a range of K and the one the criterion picks."""

    fits: dict
    scores: dict
    criterion: str
    best_k: int
    #: points the search over K ran on (the input's size when there was no subsample)
    search_points: int = 0
    #: the K whose fits were refined on all the points after a subsample search
    refined: tuple = ()

    @property
    def best(self) -> EMResult:
        """The selected fit."""
        return self.fits[self.best_k]
