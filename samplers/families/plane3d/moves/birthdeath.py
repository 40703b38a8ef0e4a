"""Move (f): birth of an empty component drawn from the prior, or death of an empty one."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.layout import (
    M_BIRTH,
    M_DEATH,
    MX,
    MY,
    MZ,
    NPAR,
    P_ACRIT,
    P_ALPHA,
    P_BCRIT,
    P_FREE,
    P_GAMMA,
    P_KAPPA,
    P_SA,
    P_SB,
    P_ST,
    P_TCRIT,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.moves.splitmerge import remove_row
from samplers.families.plane3d.prior import birth_prob, death_prob
from samplers.families.plane3d.special import PI, rtrunc_ig, rvonmises, wrap_pi


@njit
def add_component(par, stats, k, row, wstar):
    """Append ``row`` as component k+1 with weight ``wstar``, the others' weights times 1 - wstar
    (its statistics start empty)."""
    for j in range(k + 1):
        par[j, W] *= 1.0 - wstar
    par[k + 1, :] = row
    par[k + 1, W] = wstar
    stats[k + 1, :] = 0.0


@njit
def drop_component(z, par, stats, k, r, wstar):
    """Remove component ``r`` (weight ``wstar``, no points left) of a k-state; the others' weights / (1 - wstar)."""
    remove_row(z, k, par, stats, r)
    for j in range(k):
        par[j, W] /= 1.0 - wstar


@njit
def _bd_log_ratio(k, wstar, n_points, k0, pri, logpk, kmax):
    """Log ratio of a birth k -> k+1 (new empty component of weight wstar, drawn
    with its parameters from the prior; k0 empty object components before)."""
    alpha = pri[P_ALPHA]
    m = k + 1  # weights before the birth, junk included
    lr = logpk[k + 1] - logpk[k] + math.log(k + 1.0)
    lr += math.lgamma((m + 1) * alpha) - math.lgamma(alpha) - math.lgamma(m * alpha)
    lr += (alpha - 1.0) * math.log(wstar) + (n_points + m * (alpha - 1.0)) * math.log1p(-wstar)
    lr += math.log(death_prob(k + 1, kmax)) - math.log(k0 + 1.0) - math.log(birth_prob(k, kmax))
    lr += -math.log(m)  # 1/g(w*) * Jacobian (1-w*)^(m-1): g = Be(1, m)
    return lr


@njit
def draw_prior_component(rng, hyp, pri, box, row):
    """Draw a component's parameters from the prior into ``row`` (mean in the box, yaw, a, b, t)."""
    row[MX] = box[0, 0] + (box[1, 0] - box[0, 0]) * rng.random()
    row[MY] = box[0, 1] + (box[1, 1] - box[0, 1]) * rng.random()
    row[MZ] = box[0, 2] + (box[1, 2] - box[0, 2]) * rng.random()
    kappa = pri[P_KAPPA]
    phi = math.atan2(row[MY], row[MX]) + 0.5 * PI
    row[TH] = wrap_pi(0.5 * rvonmises(rng, 2.0 * phi, kappa))
    row[A] = rtrunc_ig(rng, pri[P_SA], hyp[0], pri[P_ACRIT])
    row[B] = rtrunc_ig(rng, pri[P_SB], hyp[1], pri[P_BCRIT])
    if pri[P_FREE] != 0.0:
        row[T] = rtrunc_ig(rng, pri[P_ST], hyp[2], pri[P_TCRIT])
    else:
        row[T] = pri[P_GAMMA] * row[A]


@njit
def birth_death(rng, prior, st, n_points, counts, info):
    """(f) birth or death of an empty component of the chain ``st``, in place on acceptance."""
    kk, par, z, stats, hyp = st.kk, st.par, st.z, st.stats, st.hyp
    pri, logpk, kmax, box = prior
    k = kk[0]
    bk = birth_prob(k, kmax)
    if bk == 0.0 and death_prob(k, kmax) == 0.0:
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    k0 = np.int64(0)  # not a literal: _bd_log_ratio is compiled once
    for j in range(1, k + 1):
        if stats[j, 0] == 0.0:
            k0 += 1
    if rng.random() < bk:
        wstar = rng.beta(1.0, k + 1.0)
        counts[M_BIRTH, 0] += 1
        info[0] = M_BIRTH
        if not (0.0 < wstar < 1.0):
            info[1] = 0.0
            info[2] = -np.inf
            return
        lr = _bd_log_ratio(k, wstar, n_points, k0, pri, logpk, kmax)
        info[2] = lr
        # the new component's parameters are drawn whatever the outcome, so the
        # stream does not depend on the ratio
        row = np.empty(NPAR)
        draw_prior_component(rng, hyp, pri, box, row)
        if lr >= 0.0 or math.log(rng.random()) < lr:
            add_component(par, stats, k, row, wstar)
            kk[0] = k + 1
            counts[M_BIRTH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
    else:
        counts[M_DEATH, 0] += 1
        info[0] = M_DEATH
        if k0 == 0:
            info[1] = 0.0
            info[2] = -np.inf
            return
        pick = rng.integers(0, k0)
        r = -1
        c = 0
        for j in range(1, k + 1):
            if stats[j, 0] == 0.0:
                if c == pick:
                    r = j
                    break
                c += 1
        wstar = par[r, W]
        lr = -_bd_log_ratio(k - 1, wstar, n_points, k0 - 1, pri, logpk, kmax)
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            drop_component(z, par, stats, k, r, wstar)
            kk[0] = k - 1
            counts[M_DEATH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
