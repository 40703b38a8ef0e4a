"""Move (c): the allocations drawn given the parameters (vectorised over points), with the log likelihood."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import MOVE_ALLOC
from samplers.families.normal1d.special import LOG2PI, exp_nonpos, padded


@njit
def _probabilities(c, cst, st, wk):
    """Each point's unnormalised probabilities of the k components into ``wk.Q[:k]`` (relative to
    the largest, whose log is ``wk.work[3]``) and their sums into ``wk.work[4]``, over a multiple of 8
    points (:func:`~samplers.families.normal1d.special.padded`: a loop's scalar remainder costs as
    much as several vectors; the padding repeats the last point)."""
    y = cst.y
    W, MU, V = st.W, st.MU, st.V
    work, Q = wk.work, wk.Q
    k = st.K[c]
    n = y.shape[0]
    n8 = padded(n)
    a = work[0]
    b = work[1]
    yp = work[2]
    mx = work[3]
    tot = work[4]
    mu = MU[c]
    w = W[c]
    v = V[c]
    for j in range(k):
        a[j] = math.log(w[j]) - 0.5 * math.log(v[j])
        b[j] = 0.5 / v[j]
    for i in range(n8):
        yp[i] = y[min(i, n - 1)]
        mx[i] = -np.inf
    for j in range(k):
        aj = a[j]
        bj = b[j]
        mj = mu[j]
        qj = Q[j]
        for i in range(n8):
            d = yp[i] - mj
            q = aj - bj * d * d
            qj[i] = q
            mx[i] = max(mx[i], q)
    q0 = Q[0]
    for i in range(n8):
        e = exp_nonpos(q0[i] - mx[i])
        q0[i] = e
        tot[i] = e
    for j in range(1, k):
        qj = Q[j]
        for i in range(n8):
            e = exp_nonpos(qj[i] - mx[i])
            qj[i] = e
            tot[i] += e


@njit
def gibbs_alloc(rng, c, cst, st, wk):
    """Allocation Gibbs step; returns (move id, True, observed-data log-likelihood).

    The log-likelihood at the current (w, mu, sigma) comes from the same
    normalisers, so it is free.  Laid out component-major in ``Q`` (k_max, n) so
    that the loops over points vectorise (with :func:`exp_nonpos`; :func:`_probabilities`).
    """
    lik = cst.lik
    Q, work = wk.Q, wk.work
    k = st.K[c]
    n = cst.y.shape[0]
    w = st.W[c]
    z = st.Z[c]
    nj = st.NJ[c]
    _probabilities(c, cst, st, wk)
    mx = work[3]
    tot = work[4]
    for j in range(k):
        nj[j] = 0
    # The log-likelihood is summed inside the (never vectorised) sampling loop so
    # that its summation order is fixed.  Every tot[i] lies in [1, k], so
    # products of 128 of them stay far below overflow: one log per 128 points.
    ll = 0.0
    pr = 1.0
    cum = work[1]                        # (its halved precisions are no longer needed)
    s = 0.0
    if lik == 0.0:                       # prior only: P(z_i = j) = w_j
        for j in range(k):
            s += w[j]
            cum[j] = s
    for i in range(n):
        # jj = the number of cumulative probabilities <= u below the last (they increase in jj,
        # so it is the first index whose one exceeds u), counted without a data-dependent branch;
        # the cumulative sums are tot[i]'s partial sums, added in the same order
        jj = 0
        if lik == 0.0:
            u = rng.random() * s
            for j in range(k - 1):
                jj += cum[j] <= u
        else:
            u = rng.random() * tot[i]
            cq = 0.0
            for j in range(k - 1):
                cq += Q[j, i]
                jj += cq <= u
        z[i] = jj
        nj[jj] += 1
        ll += mx[i]
        pr *= tot[i]
        if (i & 127) == 127:
            ll += math.log(pr)
            pr = 1.0
    ll += math.log(pr)
    return MOVE_ALLOC, True, ll - 0.5 * n * LOG2PI
