"""Geweke's (2004) joint-distribution checks of the sampler: the marginal-conditional simulator
(i.i.d. draws of parameters and data from the prior) and the successive-conditional one (sweeps of
the sampler alternating with fresh data)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import ALPHA, DELTA, KAPPA, VAR_FLOOR, XI, Consts, G, H, Trace
from samplers.families.normal1d.sweep import new_state, run_sweeps

# number of statistics recorded per Geweke draw (see geweke_marginal)
GEWEKE_STATS = ("k", "k_empty", "mu_bar", "log_beta", "log_mean_prec", "y_bar", "w_first")


@njit
def _draw_prior_state(rng, cst, c, st):
    """Draw (k, w, mu, sigma^2, beta, z) from the prior into buffer ``c`` and y | z, theta into
    ``cst.y``; returns beta.

    The target is R&G's joint density restricted to sigma_j^2 >= var_floor, so a
    draw with a variance below the floor is discarded whole (practically never).
    """
    y, P, kmax = cst.y, cst.P, cst.kmax
    W, MU, V, Z, NJ, K = st
    n = y.shape[0]
    xi, kappa, alpha, g, h, delta, vmin = P[XI], P[KAPPA], P[ALPHA], P[G], P[H], P[DELTA], P[VAR_FLOOR]
    while True:
        k = min(1 + int(rng.random() * kmax), kmax)
        K[c] = k
        s = 0.0
        for j in range(k):
            W[c, j] = rng.standard_gamma(delta)
            s += W[c, j]
        for j in range(k):
            W[c, j] /= s
            MU[c, j] = xi + rng.standard_normal() / math.sqrt(kappa)
        MU[c, :k] = np.sort(MU[c, :k])
        beta = rng.standard_gamma(g) / h
        ok = True
        for j in range(k):
            V[c, j] = beta / rng.standard_gamma(alpha)
            NJ[c, j] = 0
            if not V[c, j] >= vmin:
                ok = False
        if ok:
            break
    for i in range(n):
        u = rng.random()
        acc = 0.0
        jj = k - 1
        for j in range(k):
            acc += W[c, j]
            if u < acc:
                jj = j
                break
        Z[c, i] = jj
        NJ[c, jj] += 1
        y[i] = MU[c, jj] + math.sqrt(V[c, jj]) * rng.standard_normal()
    return beta


@njit
def _geweke_stats(c, y, st, beta, out, r):
    """The statistics GEWEKE_STATS of buffer ``c`` and the data ``y`` into ``out[r]``."""
    W, MU, V, NJ, K = st.W, st.MU, st.V, st.NJ, st.K
    k = K[c]
    n = y.shape[0]
    k0 = 0
    mb = 0.0
    pr = 0.0
    for j in range(k):
        if NJ[c, j] == 0:
            k0 += 1
        mb += MU[c, j]
        pr += 1.0 / V[c, j]
    yb = 0.0
    for i in range(n):
        yb += y[i]
    out[r, 0] = k
    out[r, 1] = k0
    out[r, 2] = mb / k
    out[r, 3] = math.log(beta)
    out[r, 4] = math.log(pr / k)
    out[r, 5] = yb / n
    out[r, 6] = W[c, 0]


@njit
def _geweke_mc(rng, cst, st, m, out):
    """``m`` draws of the marginal-conditional simulator into ``out`` (the data drawn into ``cst.y``)."""
    for r in range(m):
        beta = _draw_prior_state(rng, cst, 0, st)
        _geweke_stats(0, cst.y, st, beta, out, r)


@njit
def _geweke_sc(rng, cst, st, wk, m, sweeps_per_draw, out):
    """``m`` draws of the successive-conditional simulator into ``out`` (the data drawn into ``cst.y``)."""
    y = cst.y
    n = y.shape[0]
    tr = Trace(np.zeros(1, dtype=np.int16), np.zeros(1, dtype=np.int16), np.zeros(1), np.zeros(1), np.zeros(1),
               np.zeros(1), np.zeros((1, 2), dtype=np.int8), np.zeros((1, 3), dtype=np.bool_), np.zeros((1, 2)))
    cur = 0
    beta = _draw_prior_state(rng, cst, cur, st)
    Z, MU, V = st.Z, st.MU, st.V
    for r in range(m):
        for _ in range(sweeps_per_draw):
            cur, beta = run_sweeps(rng, cst, st, wk, cur, beta, (1, 0), tr)
        for i in range(n):
            j = Z[cur, i]
            y[i] = MU[cur, j] + math.sqrt(V[cur, j]) * rng.standard_normal()
        _geweke_stats(cur, y, st, beta, out, r)


def draw_prior(rng, n, priors, draws):
    """Marginal-conditional simulator: i.i.d. draws of (theta, y) from the joint.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Data size.
    priors : Normal1dPriors
    draws : int

    Returns
    -------
    ndarray, (draws, 7)
        The statistics :data:`GEWEKE_STATS` of each draw.
    """
    out = np.zeros((int(draws), len(GEWEKE_STATS)))
    st, _ = new_state(int(n), int(priors.k_max))
    _geweke_mc(rng, Consts(np.zeros(int(n)), priors.as_array(), int(priors.k_max), 1.0, 0), st, int(draws), out)
    return out


geweke_marginal = draw_prior


def geweke_successive(rng, n, priors, draws, sweeps_per_draw=1, flags=0):
    """Successive-conditional simulator of Geweke (2004).

    Starts from a draw of the joint, then alternates ``sweeps_per_draw`` sweeps of
    the sampler given y with a fresh draw of y given (z, mu, sigma).  If the sampler
    leaves the posterior invariant, the draws have the joint distribution of
    :func:`draw_prior`.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
    priors : Normal1dPriors
        Fixed priors (not data-based: y changes).
    draws : int
    sweeps_per_draw : int
    flags : int
        Testing only (deliberately wrong sampler variants).

    Returns
    -------
    ndarray, (draws, 7)
        The statistics :data:`GEWEKE_STATS` after each y draw.
    """
    out = np.zeros((int(draws), len(GEWEKE_STATS)))
    st, wk = new_state(int(n), int(priors.k_max))
    cst = Consts(np.zeros(int(n)), priors.as_array(), int(priors.k_max), 1.0, int(flags))
    _geweke_sc(rng, cst, st, wk, int(draws), int(sweeps_per_draw), out)
    return out
