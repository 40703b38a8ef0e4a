"""The plane family's prior: the visibility prior on the yaw, each component's prior, p(k) and
the birth/death probabilities b_k, d_k, and the log prior of a whole state."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from bayesdock.priors import PlanePriors
from samplers.families.plane3d.layout import (
    MX,
    MY,
    MZ,
    P_ACRIT,
    P_ALPHA,
    P_BCRIT,
    P_FREE,
    P_G,
    P_GAMMA,
    P_HA,
    P_HB,
    P_HT,
    P_KAPPA,
    P_LOGV,
    P_LVNORM,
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
from samplers.families.plane3d.special import PI, log_tig


@njit
def log_vis(th, mx, my, kappa, lnorm):
    """Log visibility prior of yaw ``th`` at mean (mx, my): von Mises in 2 theta about the beam's normal."""
    if kappa == 0.0:
        return -lnorm
    phi = math.atan2(my, mx) + 0.5 * PI
    return kappa * math.cos(2.0 * (th - phi)) - lnorm


@njit
def log_comp_prior(p, hyp, pri):
    """Log prior of one component's (mu, theta, a, b[, t]) given the hyperparameters."""
    if p[A] < pri[P_ACRIT] or p[B] < pri[P_BCRIT]:
        return -np.inf
    lp = (-pri[P_LOGV] + log_vis(p[TH], p[MX], p[MY], pri[P_KAPPA], pri[P_LVNORM])
          + log_tig(p[A], pri[P_SA], hyp[0], pri[P_ACRIT])
          + log_tig(p[B], pri[P_SB], hyp[1], pri[P_BCRIT]))
    if pri[P_FREE] != 0.0:
        if not p[T] >= pri[P_TCRIT]:
            return -np.inf
        lp += log_tig(p[T], pri[P_ST], hyp[2], pri[P_TCRIT])
    return lp


@njit
def tie_thickness(p, pri):
    """Fixed family: the thickness follows a (``t = gamma a``); free: nothing."""
    if pri[P_FREE] == 0.0:
        p[T] = pri[P_GAMMA] * p[A]


@njit
def in_box(mx, my, mz, box):
    """Whether the mean (mx, my, mz) is inside the means' box."""
    return (box[0, 0] <= mx <= box[1, 0]) and (box[0, 1] <= my <= box[1, 1]) and (box[0, 2] <= mz <= box[1, 2])


@njit
def children_ok(c1, c2, pri, box):
    """Both children of a split inside the prior's support (size floors, the means' box)."""
    if c1[A] < pri[P_ACRIT] or c2[A] < pri[P_ACRIT] or c1[B] < pri[P_BCRIT] or c2[B] < pri[P_BCRIT]:
        return False
    if pri[P_FREE] != 0.0 and (c1[T] < pri[P_TCRIT] or c2[T] < pri[P_TCRIT]):
        return False
    return in_box(c1[MX], c1[MY], c1[MZ], box) and in_box(c2[MX], c2[MY], c2[MZ], box)


@njit
def birth_prob(k, kmax):
    """b_k: the probability of proposing a split (or birth) at k."""
    if kmax <= 1 or k >= kmax:
        return 0.0
    if k <= 1:
        return 1.0
    return 0.5


@njit
def death_prob(k, kmax):
    """d_k = 1 - b_k: the probability of proposing a merge (or death) at k."""
    if kmax <= 1 or k <= 1:
        return 0.0
    if k >= kmax:
        return 1.0
    return 0.5


@njit
def log_prior(k, par, hyp, pri, logpk):
    """Log prior of a state: p(k), the weights' Dirichlet, every component's prior and the hyperpriors."""
    alpha = pri[P_ALPHA]
    lp = logpk[k]
    lp += math.lgamma((k + 1) * alpha) - (k + 1) * math.lgamma(alpha)
    for j in range(k + 1):
        lp += (alpha - 1.0) * math.log(par[j, W])
    for j in range(1, k + 1):
        lp += log_comp_prior(par[j], hyp, pri)
    nq = 3 if pri[P_FREE] != 0.0 else 2
    g = pri[P_G]
    for q in range(nq):
        h = pri[P_HA] if q == 0 else (pri[P_HB] if q == 1 else pri[P_HT])
        lp += g * math.log(h) - math.lgamma(g) + (g - 1.0) * math.log(hyp[q]) - h * hyp[q]
    return lp


def log_k_prior(priors: PlanePriors) -> np.ndarray:
    """Log prior of k on 0..k_max: uniform, or Poisson(``k_poisson``) truncated to 1..k_max."""
    km = int(priors.k_max)
    lp = np.full(km + 1, -np.inf)
    ks = np.arange(1, km + 1)
    lam = float(getattr(priors, "k_poisson", 0.0))
    if lam > 0:
        v = ks * math.log(lam) - np.array([math.lgamma(k + 1.0) for k in ks])
    else:
        v = np.zeros(km)
    v = v - (np.max(v) + np.log(np.sum(np.exp(v - np.max(v)))))
    lp[1:] = v
    return lp
