r"""Weights for chains that do not mix: stacking of their leave-one-out predictive densities.

Why.  The plane sampler's chains start from EM fits of different K and, on
real-sized scans, rarely cross between them (``docs/rjmcmc_plane.md`` §8, §13):
each chain explores one mode.  Pooling their draws then gives each mode the
weight 1/chains whatever its posterior mass — a chain at a k that explains
the data 25 nats worse than another counts as much.  Following Yao, Vehtari
and Gelman (2022, "Stacking for non-mixing Bayesian computations: the curse
and blessing of multimodal posteriors", JMLR 23) the chains are combined
with the weights that predict the data best out of sample.

Method.  For chain c with draws s = 1..S and point i, the pointwise log
density ``l[c, s, i] = log p(x_i | theta_cs)`` (all components and the junk,
:func:`samplers.families.plane3d.pointwise_log_lik`).  The chain's
leave-one-out predictive density of point i by importance sampling with
ratios r_s = 1 / p(x_i | theta_s) (the draws come from p(theta | x), the
target is p(theta | x_-i)), truncated at sqrt(S) times their mean
(truncated importance sampling, Ionides 2008, which bounds the variance):

    p_loo[c, i] = sum_s r~_s p(x_i | theta_s) / sum_s r~_s,   r~_s = min(r_s, sqrt(S) mean_s r_s).

The stacking weights maximise the log score of the mixture of the chains'
LOO predictives over the simplex,

    w* = argmax_w  sum_i log sum_c w_c p_loo[c, i],    w_c >= 0, sum_c w_c = 1,

a concave problem.  It is solved by the EM fixed point for mixture weights
with fixed components, w_c <- mean_i (w_c p_loo[c, i] / sum_c' w_c' p_loo[c', i]),
which increases the objective at every step and converges to its maximum;
at the optimum every chain with w_c > 0 has mean_i p_loo[c, i] / m_i = 1 and
every other chain <= 1, m_i the mixture (the KKT conditions, which the tests
check).  Chains that sample the same distribution have equal p_loo and keep
the uniform start.

Use.  :func:`samplers.rjmcmc.sample_planes` applies the weights only when
the chains disagree (R-hat of the log likelihood above
:data:`STACK_RHAT`); otherwise the draws are pooled as usual.  The stacked
p(k) and model set are then a predictive combination of the modes the
chains found, not the exact posterior: ``diagnostics`` says which one a
result carries.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

__all__ = ["STACK_RHAT", "loo_log_density", "stacking_weights", "chain_weights"]

#: chains are stacked when the R-hat of their log likelihood exceeds this (they explore different modes)
STACK_RHAT = 1.05
#: draws per chain used for the LOO densities (evenly thinned)
STACK_DRAWS = 100


def loo_log_density(ll) -> np.ndarray:
    """Truncated-importance-sampling LOO log predictive density of each point.

    Parameters
    ----------
    ll : ndarray of shape (S, N)
        Pointwise log likelihood of S posterior draws.

    Returns
    -------
    ndarray of shape (N,)
        ``log p(x_i | x_-i)`` estimates.
    """
    ll = np.asarray(ll, dtype=np.float64)
    S = ll.shape[0]
    lr = -ll  # log importance ratios
    lr_mean = logsumexp(lr, axis=0) - np.log(S)
    lr_t = np.minimum(lr, lr_mean + 0.5 * np.log(S))
    return logsumexp(lr_t + ll, axis=0) - logsumexp(lr_t, axis=0)


def stacking_weights(lpd, *, tol: float = 1e-12, max_iter: int = 100000) -> np.ndarray:
    """Weights on the simplex maximising ``sum_i log sum_c w_c exp(lpd[c, i])``.

    Parameters
    ----------
    lpd : ndarray of shape (C, N)
        Log predictive densities of C candidates at N points.

    Returns
    -------
    ndarray of shape (C,)
    """
    lpd = np.asarray(lpd, dtype=np.float64)
    C = lpd.shape[0]
    if C == 1:
        return np.ones(1)
    # scale per point (the weights do not change), then densities are <= 1
    p = np.exp(lpd - lpd.max(axis=0, keepdims=True))
    w = np.full(C, 1.0 / C)
    for _ in range(max_iter):
        mix = w @ p
        new = w * (p / mix).mean(axis=1)
        new /= new.sum()
        if np.max(np.abs(new - w)) < tol:
            w = new
            break
        w = new
    return w


def chain_weights(ll_by_chain) -> tuple[np.ndarray, np.ndarray]:
    """Stacking weights of chains from their pointwise log likelihoods.

    Parameters
    ----------
    ll_by_chain : sequence of ndarray of shape (S_c, N)

    Returns
    -------
    weights : ndarray of shape (C,)
    elpd : ndarray of shape (C,)
        Each chain's LOO expected log predictive density (sum over points).
    """
    lpd = np.stack([loo_log_density(ll) for ll in ll_by_chain])
    return stacking_weights(lpd), lpd.sum(axis=1)
