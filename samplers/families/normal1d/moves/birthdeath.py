"""Move (f): birth of an empty component drawn from the prior, or death of an empty one."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit
from samplers.families.normal1d.layout import (
    ALPHA,
    BUG_BIRTH_JACOBIAN,
    BUG_NO_ORDER_FACTOR,
    DELTA,
    KAPPA,
    MOVE_BIRTH,
    MOVE_DEATH,
    VAR_FLOOR,
    XI,
)
from samplers.families.normal1d.moves.common import birth_prob
from samplers.families.normal1d.special import log_beta_fn


@njit
def log_birth_ratio(cst, k, k0, wstar, n):
    """log A for the birth of an empty component of weight ``wstar`` at k components, k0 of them
    empty, n data points."""
    kmax, flags = cst.kmax, cst.flags
    delta = cst.P[DELTA]
    lr = (delta - 1.0) * math.log(wstar) + (n + k * (delta - 1.0)) * math.log1p(-wstar)
    lr -= log_beta_fn(k * delta, delta)
    if not (flags & BUG_NO_ORDER_FACTOR):
        lr += math.log(k + 1.0)
    lr += math.log((1.0 - birth_prob(k + 1, kmax)) / (birth_prob(k, kmax) * (k0 + 1.0)))
    # proposal density of w*: g_{1,k}(w) = k (1-w)^(k-1)
    lr -= math.log(k) + (k - 1.0) * math.log1p(-wstar)
    # Jacobian (1-w*)^(k-1)
    if flags & BUG_BIRTH_JACOBIAN:
        lr += k * math.log1p(-wstar)
    else:
        lr += (k - 1.0) * math.log1p(-wstar)
    return lr


@njit
def birth_death(rng, c, cst, beta, st):
    """(f) birth (probability b_k) or death of an empty component; returns (buffer, move id,
    accepted, log A)."""
    y, P, kmax = cst.y, cst.P, cst.kmax
    W, MU, V, Z, NJ, K = st
    s = 1 - c
    k = K[c]
    n = y.shape[0]
    xi, kappa, alpha = P[XI], P[KAPPA], P[ALPHA]
    k0 = 0
    for j in range(k):
        if NJ[c, j] == 0:
            k0 += 1
    if rng.random() < birth_prob(k, kmax):
        ws = rng.beta(1.0, float(k))
        ms = xi + rng.standard_normal() / math.sqrt(kappa)
        vs = beta / rng.standard_gamma(alpha)
        if not (0.0 < ws < 1.0 and vs >= P[VAR_FLOOR]):
            return c, MOVE_BIRTH, False, -np.inf
        la = log_birth_ratio(cst, k, k0, ws, n)
        if not math.log(rng.random()) < la:
            return c, MOVE_BIRTH, False, la
        pos = 0
        while pos < k and MU[c, pos] < ms:
            pos += 1
        sc = 1.0 - ws
        for jj in range(k):
            t = jj if jj < pos else jj + 1
            W[s, t] = W[c, jj] * sc
            MU[s, t] = MU[c, jj]
            V[s, t] = V[c, jj]
            NJ[s, t] = NJ[c, jj]
        W[s, pos], MU[s, pos], V[s, pos], NJ[s, pos] = ws, ms, vs, 0
        for i in range(n):
            zi = Z[c, i]
            Z[s, i] = zi if zi < pos else zi + 1
        K[s] = k + 1
        return s, MOVE_BIRTH, True, la
    # death
    if k0 == 0:
        return c, MOVE_DEATH, False, -np.inf
    r = min(int(rng.random() * k0), k0 - 1)
    pos = -1
    for j in range(k):
        if NJ[c, j] == 0:
            if r == 0:
                pos = j
                break
            r -= 1
    ws = W[c, pos]
    la = -log_birth_ratio(cst, k - 1, k0 - 1, ws, n)
    if not math.log(rng.random()) < la:
        return c, MOVE_DEATH, False, la
    sc = 1.0 / (1.0 - ws)
    for jj in range(k):
        if jj == pos:
            continue
        t = jj if jj < pos else jj - 1
        W[s, t] = W[c, jj] * sc
        MU[s, t] = MU[c, jj]
        V[s, t] = V[c, jj]
        NJ[s, t] = NJ[c, jj]
    for i in range(n):
        zi = Z[c, i]
        Z[s, i] = zi if zi < pos else zi - 1
    K[s] = k - 1
    return s, MOVE_DEATH, True, la
