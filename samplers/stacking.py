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
:func:`samplers.families.plane3d.pointwise_log_lik`, or the patch family's
:func:`samplers.families.patch.model.pointwise_log_lik`).  The draws come from
p(theta | x); the leave-one-out posterior p(theta | x_-i) is proportional to
p(theta | x) / p(x_i | theta), so with ratios r_s = 1 / p(x_i | theta_s)

    p(x_i | x_-i) = E_loo[p(x_i | theta)] ~= sum_s r_s p(x_i | theta_s) / sum_s r_s.

The raw ratios can have a heavy right tail (a draw that explains x_i badly
gets a huge ratio), so the plain estimate may have infinite variance.  Pareto
smoothed importance sampling (PSIS; Vehtari, Gelman & Gabry 2017, "Practical
Bayesian model evaluation using leave-one-out cross-validation and WAIC",
Statistics and Computing 27; Vehtari, Simpson, Gelman, Yao & Gabry 2024,
"Pareto smoothed importance sampling", JMLR 25) fits, for each point, a
generalised Pareto distribution to the excesses of its M = ceil(min(S / 5,
3 sqrt(S / r_eff))) largest ratios over the next largest, and replaces those M
ratios by the fitted quantiles at (j - 1/2) / M, j = 1..M (capped at the largest
raw ratio); the smoothed, normalised log weights lw_s then give

    log p_loo[c, i] = logsumexp_s(lw_s + l[c, s, i]).

The fitted shape k-hat says how far the estimate can be trusted: the ratios
have finite variance for k < 1/2, and with S draws the estimate is reliable
below min(1 - 1 / log10 S, 0.7) (Vehtari et al. 2024), which is 0.5 for
the S = 100 draws used here (:func:`khat_threshold`).  The weights are
ArviZ's (:func:`bayesdock.traces.psislw`).  r_eff = 1 (:data:`R_EFF`), not
estimated: r_eff enters only through M, and with the at most
:data:`STACK_DRAWS` = 100 evenly thinned draws per chain M = S / 5 = 20 for
every r_eff <= 2.25 (for any S <= 225, every r_eff <= 1), so an estimated
r_eff (below 1 for autocorrelated draws) would change nothing.  Where no tail can be
fitted (k-hat infinite: M <= 4, i.e. S <= 20, or the fit fails) the weights
fall back to the ratios truncated at sqrt(S) times their mean (truncated
importance sampling, Ionides 2008, the estimator this module used before,
:func:`tis_loo_log_density`), and k-hat stays infinite, so the point counts as
unreliable; where all S ratios are equal the weights are uniform, the estimate
exact, and k-hat is -inf (no tail).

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

Use.  :func:`samplers.rjmcmc.sample_planes` and
:func:`samplers.rjmcmc.sample_patches` apply the weights only when
the chains disagree (R-hat of the log likelihood above
:data:`STACK_RHAT`); otherwise the draws are pooled as usual.  The stacked
p(k) and model set are then a predictive combination of the modes the
chains found, not the exact posterior: ``diagnostics`` says which one a
result carries, and ``diagnostics.chain_weighting`` holds each chain's
largest k-hat and its number of points above :func:`khat_threshold`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import logsumexp

from bayesdock import traces

__all__ = ["STACK_RHAT", "STACK_DRAWS", "R_EFF", "loo_log_density", "psis_loo", "tis_loo_log_density",
           "khat_threshold", "stacking_weights", "chain_weights", "chain_stacking"]

#: chains are stacked when the R-hat of their log likelihood exceeds this (they explore different modes)
STACK_RHAT = 1.05
#: draws per chain used for the LOO densities (evenly thinned)
STACK_DRAWS = 100
#: relative efficiency given to PSIS (the module docstring says why it is not estimated)
R_EFF = 1.0


def khat_threshold(S: int) -> float:
    """The Pareto k-hat above which a PSIS estimate from ``S`` draws is unreliable: min(1 - 1/log10 S, 0.7)."""
    return min(1.0 - 1.0 / math.log10(S), 0.7) if S > 1 else -math.inf


def _tis_log_weights(lr) -> np.ndarray:
    """Normalised truncated-importance-sampling log weights of log ratios ``lr`` (..., S)."""
    S = lr.shape[-1]
    lr_mean = logsumexp(lr, axis=-1, keepdims=True) - np.log(S)
    lr_t = np.minimum(lr, lr_mean + 0.5 * np.log(S))
    return lr_t - logsumexp(lr_t, axis=-1, keepdims=True)


def tis_loo_log_density(ll) -> np.ndarray:
    """Truncated-importance-sampling (Ionides 2008) LOO log predictive density of each point.

    The estimator before PSIS, kept for comparison (``benchmarks/stacking_loo.py``) and as
    :func:`psis_loo`'s fallback where no Pareto tail can be fitted.

    Parameters
    ----------
    ll : ndarray of shape (S, N)
        Pointwise log likelihood of S posterior draws.

    Returns
    -------
    ndarray of shape (N,)
    """
    ll = np.asarray(ll, dtype=np.float64)
    return logsumexp(_tis_log_weights(-ll.T) + ll.T, axis=1)


def psis_loo(ll, *, r_eff: float = R_EFF) -> tuple[np.ndarray, np.ndarray]:
    """Pareto-smoothed-importance-sampling LOO log predictive density of each point, and its k-hat.

    Parameters
    ----------
    ll : ndarray of shape (S, N)
        Pointwise log likelihood of S posterior draws.
    r_eff : float
        Relative efficiency of the draws (default :data:`R_EFF`).

    Returns
    -------
    lpd : ndarray of shape (N,)
        ``log p(x_i | x_-i)`` estimates.
    khat : ndarray of shape (N,)
        Pareto shape of each point's ratios (above :func:`khat_threshold` the estimate is
        unreliable; ``inf`` where no tail could be fitted, ``-inf`` where the ratios are all equal).

    Raises
    ------
    bayesdock.traces.ArvizUnavailable
        Where ArviZ's PSIS cannot be called.
    """
    ll = np.asarray(ll, dtype=np.float64)
    lr = -ll.T  # (N, S): one row of log ratios per point, the draws last as ArviZ wants them
    lw, khat = traces.psislw(lr, r_eff=r_eff)
    lw, khat = lw.copy(), khat.copy()
    flat = np.ptp(lr, axis=1) == 0
    failed = ~flat & ~(np.isfinite(khat) & np.all(np.isfinite(lw), axis=1))
    if np.any(failed):
        lw[failed] = _tis_log_weights(lr[failed])
        khat[failed] = np.inf
    lw[flat] = -np.log(lr.shape[1])
    khat[flat] = -np.inf
    return logsumexp(lw + ll.T, axis=1), khat


def loo_log_density(ll, *, return_khat: bool = False):
    """PSIS LOO log predictive density of each point (:func:`psis_loo`).

    Parameters
    ----------
    ll : ndarray of shape (S, N)
        Pointwise log likelihood of S posterior draws.
    return_khat : bool
        Also return each point's Pareto k-hat.

    Returns
    -------
    ndarray of shape (N,)
        ``log p(x_i | x_-i)`` estimates; with ``return_khat``, the pair ``(lpd, khat)``.
    """
    lpd, khat = psis_loo(ll)
    return (lpd, khat) if return_khat else lpd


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
    w, elpd, _ = chain_stacking(ll_by_chain)
    return w, elpd


def chain_stacking(ll_by_chain) -> tuple[np.ndarray, np.ndarray, dict]:
    """:func:`chain_weights` and how far their LOO densities can be trusted.

    Parameters
    ----------
    ll_by_chain : sequence of ndarray of shape (S_c, N)

    Returns
    -------
    weights : ndarray of shape (C,)
    elpd : ndarray of shape (C,)
    info : dict
        ``loo`` (the estimator), ``pareto_k_max`` (each chain's largest k-hat; None where
        undefined), ``pareto_k_threshold`` (:func:`khat_threshold` of the fewest draws) and
        ``pareto_k_bad`` (each chain's number of points above it).  Without ArviZ's PSIS the
        densities are :func:`tis_loo_log_density`'s, and the k-hat entries are missing.
    """
    lls = [np.asarray(ll, dtype=np.float64) for ll in ll_by_chain]
    try:
        fits = [psis_loo(ll) for ll in lls]
    except traces.ArvizUnavailable as exc:
        lpd = np.stack([tis_loo_log_density(ll) for ll in lls])
        return stacking_weights(lpd), lpd.sum(axis=1), {"loo": f"truncated importance sampling ({exc})"}
    lpd = np.stack([f[0] for f in fits])
    thr = khat_threshold(min(ll.shape[0] for ll in lls))
    kmax = [float(np.max(k)) if k.size else -math.inf for _, k in fits]
    info = {"loo": f"PSIS (ArviZ psislw, r_eff = {R_EFF:g})",
            "pareto_k_max": [k if math.isfinite(k) else None for k in kmax],
            "pareto_k_threshold": thr,
            "pareto_k_bad": [int(np.sum(k > thr)) for _, k in fits]}
    return stacking_weights(lpd), lpd.sum(axis=1), info
