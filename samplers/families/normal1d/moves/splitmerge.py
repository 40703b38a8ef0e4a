"""Move (e): split one component into two adjacent ones, or merge an adjacent pair (R&G eq. 11)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import (
    ALPHA,
    BUG_NO_ORDER_FACTOR,
    DELTA,
    KAPPA,
    MOVE_MERGE,
    MOVE_SPLIT,
    VAR_FLOOR,
    XI,
)
from samplers.families.normal1d.moves.common import birth_prob
from samplers.families.normal1d.special import LOG6, exp_nonpos, log_beta_fn, padded


@njit
def log_split_ratio(cst, k, parent, child1, child2, u, alloc, beta):
    """log A of R&G eq. (11): split of one of k components into two (k -> k+1).

    ``parent``, ``child1``, ``child2`` are (w, mu, sigma^2), ``u`` = (u1, u2, u3), ``alloc`` =
    (l1, l2, log likelihood ratio, log P_alloc): the children's point counts, the data's log
    likelihood ratio (children over parent) and the log probability of the allocations made.
    """
    w0, m0, v0 = parent
    w1, m1, v1 = child1
    w2, m2, v2 = child2
    u1, u2, u3 = u
    l1, l2, loglik_ratio, log_palloc = alloc
    P, kmax, flags = cst.P, cst.kmax, cst.flags
    xi, kappa, alpha, delta = P[XI], P[KAPPA], P[ALPHA], P[DELTA]
    lr = loglik_ratio
    # p(k+1)/p(k) = 1 (uniform prior on k)
    # weights (Dirichlet) and allocations
    lr += (delta - 1.0) * math.log(w1 * w2 / w0) - log_beta_fn(delta, k * delta)
    lr += l1 * math.log(w1 / w0) + l2 * math.log(w2 / w0)
    # means: ordered-prior normaliser ratio (k+1)!/k! and the normal densities
    if not (flags & BUG_NO_ORDER_FACTOR):
        lr += math.log(k + 1.0)
    lr += 0.5 * math.log(kappa / (2.0 * math.pi)) - 0.5 * kappa * (
        (m1 - xi) ** 2 + (m2 - xi) ** 2 - (m0 - xi) ** 2)
    # variances: densities of sigma^2 under 1/sigma^2 ~ Gamma(alpha, beta)
    lv0, lv1, lv2 = math.log(v0), math.log(v1), math.log(v2)
    lr += alpha * math.log(beta) - math.lgamma(alpha) - (alpha + 1.0) * (lv1 + lv2 - lv0)
    lr -= beta * (1.0 / v1 + 1.0 / v2 - 1.0 / v0)
    # proposal: d_{k+1} / (b_k P_alloc g22(u1) g22(u2) g11(u3))
    bk = birth_prob(k, kmax)
    lr += math.log((1.0 - birth_prob(k + 1, kmax)) / bk) - log_palloc
    lr -= 2.0 * LOG6 + math.log(u1 * (1.0 - u1)) + math.log(u2 * (1.0 - u2))
    # Jacobian
    lr += math.log(w0 * abs(m2 - m1)) + lv1 + lv2 - lv0
    lr -= math.log(u2 * (1.0 - u2 * u2) * u3 * (1.0 - u3))
    return lr


@njit
def _pair_pass(m, pair, lik, wk):
    """The terms of the ``m`` points of a split or merged pair, over their values ``wk.pair[0, :m]``
    (one pass without branches, so that it vectorises).

    ``pair`` = (log w1, mu1, h1, lv1, log w2, mu2, h2, lv2, mu0, h0, lv0): the two components and
    the merged one, with ``h = 1/(2 sigma^2)`` and ``lv = log(sigma^2)/2``.  With ``q = log w + lik *
    log N(y)`` and ``t = q2 - q1``, a point joins the first component with probability
    ``P1 = 1 / (1 + e^t)``.  Writes ``t`` to ``pair[1]``, ``e = exp(-|t|)`` to ``pair[2]`` and the
    log-likelihood ratios ``log N(y | new) - log N(y | merged)`` of the first and the second to
    ``pair[3]`` and ``pair[4]`` (over ``padded(m)`` points, the last one repeated).

    Returns ``sum log(1 + e)`` over the points.  The log probability of the allocations is then
    ``sum over points of ([second] t - max(t, 0)) - sum log(1 + e)``, since ``log P1 = -max(t, 0) -
    log(1 + e)`` and ``log P2 = log P1 + t``; each ``1 + e`` lies in [1, 2], so a product of 128 of
    them is summed per log.
    """
    lw1, m1, h1, lv1, lw2, m2, h2, lv2, m0, h0, lv0 = pair
    ys, T, E, R1, R2 = wk.pair[0], wk.pair[1], wk.pair[2], wk.pair[3], wk.pair[4]
    m8 = padded(m)                      # whole vectors: the padding repeats the last point
    for p in range(m, m8):
        ys[p] = ys[m - 1]
    for p in range(m8):
        yi = ys[p]
        d1 = yi - m1
        d2 = yi - m2
        d0 = yi - m0
        g0 = -lv0 - h0 * d0 * d0
        g1 = -lv1 - h1 * d1 * d1
        g2 = -lv2 - h2 * d2 * d2
        t = (lw2 + lik * g2) - (lw1 + lik * g1)
        T[p] = t
        E[p] = exp_nonpos(-abs(t))
        R1[p] = g1 - g0
        R2[p] = g2 - g0
    lsum = 0.0
    for b in range(0, m, 128):
        pr = 1.0
        for p in range(b, min(b + 128, m)):
            pr *= 1.0 + E[p]
        lsum += math.log(pr)
    return lsum


@njit
def _pair_params(w1, m1, v1, w2, m2, v2, m0, v0):
    """The tuple :func:`_pair_pass` takes."""
    return (math.log(w1), m1, 0.5 / v1, 0.5 * math.log(v1), math.log(w2), m2, 0.5 / v2, 0.5 * math.log(v2),
            m0, 0.5 / v0, 0.5 * math.log(v0))


@njit
def _split(rng, c, cst, beta, st, wk):
    """Split move; returns (buffer, move id, accepted, log A)."""
    y, lik, P = cst.y, cst.lik, cst.P
    W, MU, V, Z, NJ, K = st
    s = 1 - c
    k = K[c]
    n = y.shape[0]
    j = min(int(rng.random() * k), k - 1)
    w0, m0, v0 = W[c, j], MU[c, j], V[c, j]
    u1 = rng.beta(2.0, 2.0)
    u2 = rng.beta(2.0, 2.0)
    u3 = rng.beta(1.0, 1.0)
    w1 = w0 * u1
    w2 = w0 * (1.0 - u1)
    m1 = m0 - u2 * math.sqrt(v0 * w2 / w1)
    m2 = m0 + u2 * math.sqrt(v0 * w1 / w2)
    if (j > 0 and not MU[c, j - 1] < m1) or (j < k - 1 and not m2 < MU[c, j + 1]):
        return c, MOVE_SPLIT, False, -np.inf        # not adjacent: no reverse merge
    f = (1.0 - u2 * u2) * v0 * w0
    v1 = u3 * f / w1
    v2 = (1.0 - u3) * f / w2
    if not (w1 > 0.0 and w2 > 0.0 and v1 >= P[VAR_FLOOR] and v2 >= P[VAR_FLOOR] and m2 > m1):
        return c, MOVE_SPLIT, False, -np.inf        # numerically degenerate draw
    # the points of component j, in order, without a data-dependent branch
    zc = Z[c]
    ys = wk.pair[0]
    m = 0
    for i in range(n):
        ys[m] = y[i]
        m += zc[i] == j
    lsum = _pair_pass(m, _pair_params(w1, m1, v1, w2, m2, v2, m0, v0), lik, wk)
    T, E, R1, R2 = wk.pair[1], wk.pair[2], wk.pair[3], wk.pair[4]
    second = wk.second
    l2 = 0
    llr = 0.0
    lin = 0.0
    for p in range(m):                  # each point's draw: first with probability P1
        t = T[p]
        e = E[p]
        p1 = (e if t > 0.0 else 1.0) / (1.0 + e)
        sec = not rng.random() < p1
        second[p] = sec
        l2 += sec
        lin += (t if sec else 0.0) - max(t, 0.0)
        llr += lik * (R2[p] if sec else R1[p])
    l1 = m - l2
    la = log_split_ratio(cst, k, (w0, m0, v0), (w1, m1, v1), (w2, m2, v2), (u1, u2, u3),
                         (l1, l2, llr, lin - lsum), beta)
    if not math.log(rng.random()) < la:
        return c, MOVE_SPLIT, False, la
    # accepted: the proposal, in buffer s
    for jj in range(j):
        W[s, jj] = W[c, jj]
        MU[s, jj] = MU[c, jj]
        V[s, jj] = V[c, jj]
        NJ[s, jj] = NJ[c, jj]
    for jj in range(j + 1, k):
        W[s, jj + 1] = W[c, jj]
        MU[s, jj + 1] = MU[c, jj]
        V[s, jj + 1] = V[c, jj]
        NJ[s, jj + 1] = NJ[c, jj]
    W[s, j], MU[s, j], V[s, j], NJ[s, j] = w1, m1, v1, l1
    W[s, j + 1], MU[s, j + 1], V[s, j + 1], NJ[s, j + 1] = w2, m2, v2, l2
    zs = Z[s]
    p = 0
    for i in range(n):
        zi = zc[i]
        if zi == j:
            zs[i] = j + second[p]
            p += 1
        else:
            zs[i] = zi + (zi > j)
    K[s] = k + 1
    return s, MOVE_SPLIT, True, la


@njit
def _merge(rng, c, cst, beta, st, wk):
    """Merge move; returns (buffer, move id, accepted, log A_merge = -log A_split)."""
    y, lik = cst.y, cst.lik
    W, MU, V, Z, NJ, K = st
    s = 1 - c
    k = K[c]
    n = y.shape[0]
    j = min(int(rng.random() * (k - 1)), k - 2)
    w1, m1, v1 = W[c, j], MU[c, j], V[c, j]
    w2, m2, v2 = W[c, j + 1], MU[c, j + 1], V[c, j + 1]
    w0 = w1 + w2
    m0 = (w1 * m1 + w2 * m2) / w0
    v0 = w1 * w2 * ((m2 - m1) / w0) ** 2 + (w1 * v1 + w2 * v2) / w0
    u1 = w1 / w0
    u2 = (m2 - m1) * math.sqrt(w1 * w2 / v0) / w0
    u3 = w1 * v1 / (w1 * v1 + w2 * v2)
    if not (0.0 < u1 < 1.0 and 0.0 < u2 < 1.0 and 0.0 < u3 < 1.0 and v0 > 0.0):
        return c, MOVE_MERGE, False, -np.inf        # numerically degenerate pair
    # the points of components j and j + 1, in order, without a data-dependent branch
    zc = Z[c]
    ys = wk.pair[0]
    second = wk.second
    m = 0
    for i in range(n):
        d = zc[i] - j
        ys[m] = y[i]
        second[m] = d == 1
        m += (d == 0) | (d == 1)
    lsum = _pair_pass(m, _pair_params(w1, m1, v1, w2, m2, v2, m0, v0), lik, wk)
    T, R1, R2 = wk.pair[1], wk.pair[3], wk.pair[4]
    llr = 0.0
    lin = 0.0
    for p in range(m):
        t = T[p]
        sec = second[p]
        lin += (t if sec else 0.0) - max(t, 0.0)
        llr += lik * (R2[p] if sec else R1[p])
    l1 = NJ[c, j]
    l2 = NJ[c, j + 1]
    la = -log_split_ratio(cst, k - 1, (w0, m0, v0), (w1, m1, v1), (w2, m2, v2), (u1, u2, u3),
                          (l1, l2, llr, lin - lsum), beta)
    if not math.log(rng.random()) < la:
        return c, MOVE_MERGE, False, la
    # accepted: the merged state, in buffer s
    for jj in range(j):
        W[s, jj] = W[c, jj]
        MU[s, jj] = MU[c, jj]
        V[s, jj] = V[c, jj]
        NJ[s, jj] = NJ[c, jj]
    for jj in range(j + 2, k):
        W[s, jj - 1] = W[c, jj]
        MU[s, jj - 1] = MU[c, jj]
        V[s, jj - 1] = V[c, jj]
        NJ[s, jj - 1] = NJ[c, jj]
    W[s, j], MU[s, j], V[s, j], NJ[s, j] = w0, m0, v0, l1 + l2
    zs = Z[s]
    for i in range(n):
        zi = zc[i]
        zs[i] = zi - (zi > j)
    K[s] = k - 1
    return s, MOVE_MERGE, True, la


@njit
def split_merge(rng, c, cst, beta, st, wk):
    """(e) split (probability b_k) or merge; returns (buffer, move id, accepted, log A).  ``wk`` is
    the chain's :class:`~samplers.families.normal1d.layout.Work` (its ``pair`` and ``second``)."""
    if rng.random() < birth_prob(st.K[c], cst.kmax):
        return _split(rng, c, cst, beta, st, wk)
    return _merge(rng, c, cst, beta, st, wk)
