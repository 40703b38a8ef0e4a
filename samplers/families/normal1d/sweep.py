"""One sweep of the R&G sampler, composed of its moves (a)-(f), the compiled loop over sweeps, and
the chain's start."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import ALPHA, DELTA, KAPPA, VAR_FLOOR, XI, G, H, State, Work
from samplers.families.normal1d.moves.allocation import gibbs_alloc
from samplers.families.normal1d.moves.birthdeath import birth_death
from samplers.families.normal1d.moves.fixed import gibbs_beta, gibbs_means, gibbs_variances, gibbs_weights
from samplers.families.normal1d.moves.splitmerge import split_merge
from samplers.families.normal1d.special import padded


@njit
def run_sweeps(rng, cst, st, wk, cur, beta, span, tr):
    """Run ``n_sweeps`` sweeps (``span = (n_sweeps, offset)``), recording sweep ``t`` at row
    ``offset + t`` of the :class:`~samplers.families.normal1d.layout.Trace` ``tr``.

    Returns the final buffer index and beta (the state lives in the arrays of ``st``).
    """
    n_sweeps, offset = span
    P, kmax = cst.P, cst.kmax
    MU, V, NJ, K = st.MU, st.V, st.NJ, st.K
    alpha, g, h, delta = P[ALPHA], P[G], P[H], P[DELTA]
    for t in range(n_sweeps):
        r = offset + t
        gibbs_weights(rng, cur, st, delta)                                          # (a)
        _, acc_mu, _ = gibbs_means(rng, cur, cst, st, wk)
        _, _, sp = gibbs_variances(rng, cur, cst, st, beta, wk)                      # (b)
        _, _, ll = gibbs_alloc(rng, cur, cst, st, wk)                                # (c)
        beta = gibbs_beta(rng, K[cur], sp, alpha, g, h)                             # (d)
        tr.accepted[r, 0] = acc_mu
        if kmax > 1:
            cur, mv, acc, la = split_merge(rng, cur, cst, beta, st, wk)              # (e)
            tr.move[r, 0] = mv
            tr.accepted[r, 1] = acc
            tr.log_ratio[r, 0] = la
            cur, mv, acc, la = birth_death(rng, cur, cst, beta, st)                  # (f)
            tr.move[r, 1] = mv
            tr.accepted[r, 2] = acc
            tr.log_ratio[r, 1] = la
        else:
            tr.move[r, 0] = -1
            tr.move[r, 1] = -1
            tr.log_ratio[r, 0] = np.nan
            tr.log_ratio[r, 1] = np.nan
        k = K[cur]
        k0 = 0
        mb = 0.0
        pr = 0.0
        for j in range(k):
            if NJ[cur, j] == 0:
                k0 += 1
            mb += MU[cur, j]
            pr += 1.0 / V[cur, j]
        tr.k[r] = k
        tr.k_empty[r] = k0
        tr.loglik[r] = ll
        tr.beta[r] = beta
        tr.mu_bar[r] = mb / k
        tr.sum_prec[r] = pr
    return cur, beta


@njit
def init_state(rng, cst, st):
    """R&G / Nmix start in buffer 0: k = 1, all points in it, beta = g/h, then mu, sigma from
    their conditionals.  Returns beta."""
    y, P, lik = cst.y, cst.P, cst.lik
    W, MU, V, Z, NJ, K = st
    n = y.shape[0]
    xi, kappa, alpha, g, h = P[XI], P[KAPPA], P[ALPHA], P[G], P[H]
    beta = g / h
    K[0] = 1
    K[1] = 1
    W[0, 0] = 1.0
    NJ[0, 0] = n
    for i in range(n):
        Z[0, i] = 0
    s = 0.0
    for i in range(n):
        s += y[i]
    v0 = beta / alpha
    prec = lik * n / v0 + kappa
    MU[0, 0] = (lik * s / v0 + kappa * xi) / prec + rng.standard_normal() / math.sqrt(prec)
    ss = 0.0
    for i in range(n):
        ss += (y[i] - MU[0, 0]) ** 2
    V[0, 0] = max(P[VAR_FLOOR], (beta + lik * 0.5 * ss) / rng.standard_gamma(alpha + lik * 0.5 * n))
    return beta


def new_state(n, kmax) -> tuple[State, Work]:
    """A chain's buffers for ``n`` points and ``kmax`` components, and its scratch."""
    st = State(W=np.zeros((2, kmax)), MU=np.zeros((2, kmax)), V=np.ones((2, kmax)),
               Z=np.zeros((2, n), dtype=np.int64), NJ=np.zeros((2, kmax), dtype=np.int64),
               K=np.ones(2, dtype=np.int64))
    n8 = padded.py_func(n)  # (plain Python: no compiled call for a length)
    return st, Work(work=np.zeros((5, max(kmax, n8))), Q=np.zeros((kmax, n8)), pair=np.zeros((5, n8)),
                    second=np.zeros(n, dtype=np.int64), acc=np.zeros((4, kmax)))
