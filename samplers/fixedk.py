r"""The plane-mixture posterior at a fixed number of components, sampled with emcee.

A cross-check of the RJ sampler's within-model posterior (``tests/statistical/test_fixedk_crosscheck.py``):
the allocations are summed out, so the target is

.. math::

    p(\Theta \mid X, k) \propto \prod_n \Bigl[\pi_0 J(x_n) + \sum_{j=1}^k \pi_j
        N(x_n \mid \mu_j, \Sigma(\theta_j, a_j, b_j))\Bigr]\; p(\Theta \mid k),

with the same priors as :mod:`samplers.families.plane3d` at fixed scales
(Dirichlet(α) weights, uniform means on the data's box, the visibility prior on
θ, truncated inverse-gamma a and b with scales ``s ā`` and ``s b̄``), in either
thickness family: ``"fixed"`` (Σ = R diag(a, γa, b) Rᵀ, the paper's) or
``"free"`` (Σ = R diag(a, t, b) Rᵀ with t truncated IG, scale ``s_t t̄``).

emcee works on an unconstrained vector per walker; for component j:
``(mu_x, mu_y, mu_z, v, log a, log b[, log t])`` with θ = v mod π (the density
is π-periodic in v, so no boundary), and the weights by the additive log-ratio
transform ``pi_j = exp(eta_j) / sum exp(eta)`` with ``eta_0 = 0`` (junk).  The
log-Jacobians are ``log a + log b [+ log t]`` per component and ``sum_j log pi_j``
for the weights (the alr transform's determinant is ``prod_{j=0}^{k} pi_j``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bayesdock import plane
from bayesdock.em import EMResult, junk_params
from bayesdock.priors import PlanePriors

__all__ = ["FixedKPosterior", "sample_fixed_k", "log_posterior_fixed_k", "pack", "unpack"]


def pack(mu, theta, a, b, weights_all, t=None) -> np.ndarray:
    """Unconstrained vector from parameters (``weights_all`` with the junk first; ``t`` for the free family)."""
    w = np.asarray(weights_all, float)
    eta = np.log(w[1:]) - math.log(w[0])
    cols = [np.asarray(mu, float), np.asarray(theta, float), np.log(a), np.log(b)]
    if t is not None:
        cols.append(np.log(t))
    return np.concatenate([np.column_stack(cols).ravel(), eta])


def unpack(v, k: int, free: bool = False):
    """Parameters from an unconstrained vector: ``mu (k,3), theta, a, b, w_all (k+1,), t`` (t None if fixed)."""
    d = 7 if free else 6
    comp = v[: d * k].reshape(k, d)
    eta = np.concatenate([[0.0], v[d * k:]])
    m = eta.max()
    w = np.exp(eta - m)
    w /= w.sum()
    t = np.exp(comp[:, 6]) if free else None
    return comp[:, :3], np.mod(comp[:, 3], math.pi), np.exp(comp[:, 4]), np.exp(comp[:, 5]), w, t


class _Target:
    """Picklable log-posterior for emcee."""

    def __init__(self, X, k, priors: PlanePriors, box_lo, box_hi, thickness: str = "fixed"):
        if thickness not in ("fixed", "free"):
            raise ValueError(f"thickness must be 'fixed' or 'free', got {thickness!r}")
        self.free = thickness == "free"
        self.X = np.ascontiguousarray(X, float)
        self.k = k
        self.p = priors
        self.lo, self.hi = box_lo, box_hi
        jm, jv = junk_params(self.X, priors)
        self.junk = (-0.5 * np.sum((self.X - jm) ** 2 / jv, axis=1)
                     - 0.5 * (3 * math.log(2 * math.pi) + float(np.sum(np.log(jv)))))
        from scipy.special import i0e

        self.vm_norm = math.log(math.pi) + math.log(float(i0e(priors.kappa_vis))) + priors.kappa_vis
        from math import lgamma

        kk = k + 1
        self.dir_const = lgamma(kk * priors.alpha) - kk * lgamma(priors.alpha)

    def __call__(self, v):
        k, p = self.k, self.p
        mu, th, a, b, w, t = unpack(v, k, self.free)
        if np.any(mu < self.lo) or np.any(mu > self.hi):
            return -np.inf
        if np.any(a < p.a_crit) or np.any(b < p.b_crit) or np.any(w <= 0):
            return -np.inf
        if self.free and np.any(t < p.t_crit):
            return -np.inf
        lp = self.dir_const + (p.alpha - 1.0) * float(np.sum(np.log(w))) + float(np.sum(np.log(w)))
        sa, ba = p.a_shape, p.a_shape * p.a_expected
        sb, bb = p.b_shape, p.b_shape * p.b_expected
        lp += float(np.sum(-(sa + 1) * np.log(a) - ba / a + np.log(a)))
        lp += float(np.sum(-(sb + 1) * np.log(b) - bb / b + np.log(b)))
        if self.free:
            st, bt = p.t_shape, p.t_shape * p.t_expected
            lp += float(np.sum(-(st + 1) * np.log(t) - bt / t + np.log(t)))
        if p.kappa_vis > 0:
            phi = np.arctan2(mu[:, 1], mu[:, 0]) + 0.5 * math.pi
            lp += float(np.sum(p.kappa_vis * np.cos(2 * (th - phi)))) - k * self.vm_norm
        L = np.empty((self.X.shape[0], k + 1))
        L[:, 0] = math.log(w[0]) + self.junk
        if self.free:
            L[:, 1:] = np.log(w[1:]) + plane.logpdf(self.X, mu, th, a, b, t=t)
        else:
            L[:, 1:] = np.log(w[1:]) + plane.logpdf(self.X, mu, th, a, b, p.gamma)
        m = L.max(axis=1)
        ll = float(np.sum(m + np.log(np.exp(L - m[:, None]).sum(axis=1))))
        return lp + ll


def log_posterior_fixed_k(v, X, k, priors=None, thickness: str = "fixed"):
    """The target density (for tests): log p(Theta | X, k) up to a constant."""
    X = np.asarray(X, float)
    lo, hi = _box(X)
    return _Target(X, k, priors or PlanePriors(), lo, hi, thickness)(np.asarray(v, float))


def _box(X, pad=0.1):
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = np.maximum(hi - lo, 1e-3)
    return lo - pad * span, hi + pad * span


@dataclass
class FixedKPosterior:
    """emcee draws at fixed k, in natural parameters.

    Attributes
    ----------
    mu : ndarray of shape (draws, k, 3)
    theta, a, b : ndarray of shape (draws, k)
    weights : ndarray of shape (draws, k + 1)
        Junk first.
    acceptance : float
        Mean acceptance fraction of the walkers.
    t : ndarray of shape (draws, k)
        Thicknesses (gamma a in the fixed family).
    """

    mu: np.ndarray
    theta: np.ndarray
    a: np.ndarray
    b: np.ndarray
    weights: np.ndarray
    acceptance: float
    autocorr: np.ndarray | None
    t: np.ndarray | None = None


def sample_fixed_k(points, init: EMResult, priors: PlanePriors | None = None, *, walkers: int | None = None,
                   steps: int = 3000, burn: int = 1000, thin: int = 5, seed=0, progress=False,
                   thickness: str = "fixed") -> FixedKPosterior:
    """Sample the fixed-k plane-mixture posterior with emcee, starting around an EM fit.

    Components are ordered as in ``init``; walkers start in a small ball
    around it, so (for separated components) they stay in one labelling mode.
    ``thickness="free"`` samples each component's t too, starting from the
    scatter along its normal of the points it is most responsible for.
    """
    import emcee

    priors = priors or init.priors
    X = np.ascontiguousarray(points, float)
    k = init.k
    lo, hi = _box(X)
    target = _Target(X, k, priors, lo, hi, thickness)
    t0 = None
    if target.free:
        lab = init.labels(X)
        t0 = np.empty(k)
        for j in range(k):
            u = X[lab == j, :2] - init.mu[j, :2]
            un = np.cos(init.theta[j]) * u[:, 1] - np.sin(init.theta[j]) * u[:, 0]
            t0[j] = max(float(np.mean(un ** 2)) if un.size else priors.t_expected, priors.t_crit * 1.01)
    v0 = pack(init.mu, init.theta, np.maximum(init.a, priors.a_crit * 1.01),
              np.maximum(init.b, priors.b_crit * 1.01), np.concatenate([[init.junk_weight], init.weights]), t0)
    ndim = v0.size
    nw = walkers or max(2 * ndim + 2, 32)
    rng = np.random.default_rng(seed)
    per = [0.01, 0.01, 0.01, 0.005, 0.01, 0.01] + ([0.01] if target.free else [])
    scale = np.concatenate([np.tile(per, k), np.full(k, 0.01)])
    p0 = v0 + scale * rng.standard_normal((nw, ndim))
    sampler = emcee.EnsembleSampler(nw, ndim, target)
    # emcee keeps its own RandomState; seed it from our Generator (never the global one)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**31))).get_state()
    sampler.run_mcmc(p0, steps, progress=progress)
    chain = sampler.get_chain(discard=burn, thin=thin, flat=True)
    parts = [unpack(v, k, target.free) for v in chain]
    try:
        tau = sampler.get_autocorr_time(discard=burn, quiet=True)
    except Exception:  # noqa: BLE001 - too short a chain for an estimate
        tau = None
    return FixedKPosterior(mu=np.array([q[0] for q in parts]), theta=np.array([q[1] for q in parts]),
                           a=np.array([q[2] for q in parts]), b=np.array([q[3] for q in parts]),
                           weights=np.array([q[4] for q in parts]),
                           acceptance=float(np.mean(sampler.acceptance_fraction)), autocorr=tau,
                           t=(np.array([q[5] for q in parts]) if target.free
                              else priors.gamma * np.array([q[2] for q in parts])))
