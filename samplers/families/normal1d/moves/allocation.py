"""Move (c): the allocations drawn given the parameters (vectorised over points), with the log likelihood."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import MOVE_ALLOC
from samplers.families.normal1d.special import LOG2PI, exp_nonpos


@njit
def gibbs_alloc(rng, c, cst, st, wk):
    """Allocation Gibbs step; returns (move id, True, observed-data log-likelihood).

    The log-likelihood at the current (w, mu, sigma) comes from the same
    normalisers, so it is free.  Laid out component-major in ``Q`` (k_max, n) so
    that the loops over points vectorise (with :func:`exp_nonpos`).
    """
    y, lik = cst.y, cst.lik
    W, MU, V, Z, NJ, K = st
    work, Q = wk
    k = K[c]
    n = y.shape[0]
    a = work[0]
    b = work[1]
    mu = MU[c]
    w = W[c]
    v = V[c]
    z = Z[c]
    nj = NJ[c]
    mx = work[3]
    for j in range(k):
        a[j] = math.log(w[j]) - 0.5 * math.log(v[j])
        b[j] = 0.5 / v[j]
        nj[j] = 0
    for i in range(n):
        mx[i] = -np.inf
    for j in range(k):
        aj = a[j]
        bj = b[j]
        mj = mu[j]
        qj = Q[j]
        for i in range(n):
            d = y[i] - mj
            q = aj - bj * d * d
            qj[i] = q
            mx[i] = max(mx[i], q)
    for j in range(k):
        qj = Q[j]
        for i in range(n):
            qj[i] = exp_nonpos(qj[i] - mx[i])
    for j in range(1, k):
        qj = Q[j]
        qp = Q[j - 1]
        for i in range(n):
            qj[i] += qp[i]               # cumulative over components
    # The log-likelihood is summed inside the (never vectorised) sampling loop so
    # that its summation order is fixed.  Every Q[k-1, i] lies in [1, k], so
    # products of 128 of them stay far below overflow: one log per 128 points.
    ll = 0.0
    pr = 1.0
    ql = Q[k - 1]
    cum = work[2]
    s = 0.0
    if lik == 0.0:                       # prior only: P(z_i = j) = w_j
        for j in range(k):
            s += w[j]
            cum[j] = s
    for i in range(n):
        if lik == 0.0:
            u = rng.random() * s
            jj = 0
            while jj < k - 1 and cum[jj] <= u:
                jj += 1
        else:
            u = rng.random() * ql[i]
            jj = 0
            while jj < k - 1 and Q[jj, i] <= u:
                jj += 1
        z[i] = jj
        nj[jj] += 1
        ll += mx[i]
        pr *= ql[i]
        if (i & 127) == 127:
            ll += math.log(pr)
            pr = 1.0
    ll += math.log(pr)
    return MOVE_ALLOC, True, ll - 0.5 * n * LOG2PI
