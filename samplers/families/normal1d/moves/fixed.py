"""The fixed-k moves: (a) the weights, (b) the means and the variances, (d) beta (all Gibbs)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import ALPHA, KAPPA, MOVE_MEANS, MOVE_VARIANCES, MOVE_WEIGHTS, VAR_FLOOR, XI


@njit
def _by_component(y, z, k, mu, squares, out, acc):
    """``out[j]`` = the sum over the points with ``z[i] = j`` (j < k) of ``y[i]``, or of ``(y[i] -
    mu[j])^2`` when ``squares``.  Summed into four interleaved rows of ``acc`` (point i into row
    i % 4), then the rows added: a single sum would chain each point's add to the last one's
    through memory, several cycles a point."""
    for r in range(4):
        for j in range(k):
            acc[r, j] = 0.0
    n = y.shape[0]
    for i in range(n):
        x = y[i]
        if squares:
            x = (x - mu[z[i]]) ** 2
        acc[i & 3, z[i]] += x
    for j in range(k):
        out[j] = (acc[0, j] + acc[1, j]) + (acc[2, j] + acc[3, j])


@njit
def gibbs_weights(rng, c, st, delta):
    """(a) w ~ Dirichlet(delta + n_1, ..., delta + n_k) into buffer ``c``."""
    W, NJ, K = st.W, st.NJ, st.K
    k = K[c]
    s = 0.0
    for j in range(k):
        g = rng.standard_gamma(delta + NJ[c, j])
        W[c, j] = g
        s += g
    if s > 0.0:
        for j in range(k):
            W[c, j] /= s
    return MOVE_WEIGHTS, True, 0.0


@njit
def gibbs_means(rng, c, cst, st, wk):
    """(b) Draw all means from their unrestricted conditionals; keep iff still ordered."""
    y, lik, xi, kappa = cst.y, cst.lik, cst.P[XI], cst.P[KAPPA]
    MU, V, Z, NJ, K = st.MU, st.V, st.Z, st.NJ, st.K
    k = K[c]
    sums = wk.work[0]
    prop = wk.work[1]
    _by_component(y, Z[c], k, MU[c], False, sums, wk.acc)
    for j in range(k):
        ip = lik / V[c, j]
        prec = ip * NJ[c, j] + kappa
        m = (ip * sums[j] + kappa * xi) / prec
        prop[j] = m + rng.standard_normal() / math.sqrt(prec)
    ok = True
    for j in range(1, k):
        if not prop[j] > prop[j - 1]:
            ok = False
            break
    if ok:
        for j in range(k):
            MU[c, j] = prop[j]
        return MOVE_MEANS, True, 0.0
    return MOVE_MEANS, False, -np.inf


@njit
def gibbs_variances(rng, c, cst, st, beta, wk):
    """(b) Variances from their conditionals; a draw below the floor ``v_min`` (outside the
    support) is rejected and the old value kept.  Returns (move id, True, sum of the precisions)."""
    y, lik, alpha, vmin = cst.y, cst.lik, cst.P[ALPHA], cst.P[VAR_FLOOR]
    MU, V, Z, NJ, K = st.MU, st.V, st.Z, st.NJ, st.K
    k = K[c]
    ss = wk.work[0]
    _by_component(y, Z[c], k, MU[c], True, ss, wk.acc)
    sp = 0.0                             # sum of precisions, for the beta step; summed
    for j in range(k):                   # here, in a loop with draws, in a fixed order
        v = (beta + lik * 0.5 * ss[j]) / rng.standard_gamma(alpha + lik * 0.5 * NJ[c, j])
        if v >= vmin:
            V[c, j] = v
        sp += 1.0 / V[c, j]
    return MOVE_VARIANCES, True, sp


@njit
def gibbs_beta(rng, k, sum_prec, alpha, g, h):
    """(d) beta ~ Gamma(g + k alpha, h + sum of the precisions)."""
    return rng.standard_gamma(g + k * alpha) / (h + sum_prec)
