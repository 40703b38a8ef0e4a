"""Move (k): an independence jump to a whole configuration drawn from a library of modes, with the
proposal density summed over the labellings."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.labelling import log_mean_exp, log_permanent
from samplers.families.plane3d.density import mix_pass
from samplers.families.plane3d.layout import (
    JALPHA,
    JC,
    JK0,
    JKAPPA,
    JM_ALPHA0,
    JM_CONST,
    JM_K,
    JM_OFF,
    JS,
    JUMP_KMAX,
    M_JUMP,
    MX,
    MY,
    MZ,
    P_ACRIT,
    P_BCRIT,
    P_FREE,
    P_GAMMA,
    P_TCRIT,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.prior import in_box, log_prior
from samplers.families.plane3d.special import rtrunc_lognormal, rvonmises, wrap_pi


@njit
def _jump_comp_logq(p, jr, pri):
    """Log density of one component row ``p`` under library row ``jr`` (NaN-free rows only)."""
    th = jr[JC + 3]
    c = math.cos(th)
    s = math.sin(th)
    dx = p[MX] - jr[JC + 0]
    dy = p[MY] - jr[JC + 1]
    dz = p[MZ] - jr[JC + 2]
    ed = (c * dx + s * dy) / jr[JS + 0]
    en = (-s * dx + c * dy) / jr[JS + 1]
    ez = dz / jr[JS + 2]
    lq = jr[JK0] - 0.5 * (ed * ed + en * en + ez * ez) + jr[JKAPPA] * math.cos(2.0 * (p[TH] - th))
    if not (p[A] >= pri[P_ACRIT] and p[B] >= pri[P_BCRIT]):
        return -np.inf
    la = math.log(p[A])
    lb = math.log(p[B])
    ea = (la - jr[JC + 4]) / jr[JS + 4]
    eb = (lb - jr[JC + 5]) / jr[JS + 5]
    lq += -0.5 * (ea * ea + eb * eb) - la - lb
    if pri[P_FREE] != 0.0:
        if not p[T] >= pri[P_TCRIT]:
            return -np.inf
        lt = math.log(p[T])
        et = (lt - jr[JC + 6]) / jr[JS + 6]
        lq += -0.5 * et * et - lt
    return lq



@njit
def jump_logq(par, k, jlib, jmodes, pri):
    """Log density of the state ``(k, par)`` (rows 0..k, junk first) under the mode-jump proposal:
    an equal mixture over the modes with ``k`` components of Dirichlet weights times independent
    components, each symmetrised over the k! labellings (docs/rjmcmc_plane.md §15)."""
    nm = jmodes.shape[0]
    if k > JUMP_KMAX or nm == 0:
        return -np.inf
    G = np.empty((k, k))
    f = np.empty(1 << k)
    lw0 = math.log(par[0, W])
    vals = np.full(nm, -np.inf)
    for m in range(nm):
        if int(jmodes[m, JM_K]) != k:
            continue
        off = int(jmodes[m, JM_OFF])
        for j in range(k):
            lwj = math.log(par[j + 1, W])
            for l in range(k):
                jr = jlib[off + l]
                G[j, l] = _jump_comp_logq(par[j + 1], jr, pri) + (jr[JALPHA] - 1.0) * lwj - math.lgamma(jr[JALPHA])
        v = jmodes[m, JM_CONST] + (jmodes[m, JM_ALPHA0] - 1.0) * lw0 + log_permanent(G, k, f)
        vals[m] = v
    return log_mean_exp(vals)


@njit
def draw_from_mode(rng, jlib, jmodes, mi, pri, out):
    """Draw a state of mode ``mi`` into ``out`` (rows 0..k; the rest NaN), components in a uniformly
    random order. Returns k."""
    k = int(jmodes[mi, JM_K])
    off = int(jmodes[mi, JM_OFF])
    out[:, :] = np.nan
    perm = np.arange(k)
    for i in range(k - 1, 0, -1):
        r = rng.integers(0, i + 1)
        tmp = perm[i]
        perm[i] = perm[r]
        perm[r] = tmp
    g0 = rng.gamma(jmodes[mi, JM_ALPHA0], 1.0)
    tot = g0
    for j in range(k):
        jr = jlib[off + perm[j]]
        row = out[j + 1]
        th = jr[JC + 3]
        c = math.cos(th)
        s = math.sin(th)
        ed = jr[JS + 0] * rng.standard_normal()
        en = jr[JS + 1] * rng.standard_normal()
        row[MX] = jr[JC + 0] + c * ed - s * en
        row[MY] = jr[JC + 1] + s * ed + c * en
        row[MZ] = jr[JC + 2] + jr[JS + 2] * rng.standard_normal()
        row[TH] = wrap_pi(0.5 * rvonmises(rng, 2.0 * th, jr[JKAPPA]))
        row[A] = rtrunc_lognormal(rng, jr[JC + 4], jr[JS + 4], pri[P_ACRIT])
        row[B] = rtrunc_lognormal(rng, jr[JC + 5], jr[JS + 5], pri[P_BCRIT])
        if pri[P_FREE] != 0.0:
            row[T] = rtrunc_lognormal(rng, jr[JC + 6], jr[JS + 6], pri[P_TCRIT])
        else:
            row[T] = pri[P_GAMMA] * row[A]
        g = rng.gamma(jr[JALPHA], 1.0)
        row[W] = g
        tot += g
    out[0, W] = g0 / tot
    for j in range(k):
        out[j + 1, W] /= tot
    return k


@njit
def modejump_core(data, prior, prop, cfg, ll0, k2, newpar, amax2):
    """Log ratio of the mode jump from ``cfg = (k, par, hyp)`` to the drawn ``(k2, newpar)``; and the latter's
    mixture log likelihood. The ratio is p(theta') q(theta) / (p(theta) q(theta')): the proposal does not
    depend on the current state, so no Jacobian enters (the pair (theta, theta') maps to (theta', theta))."""
    k, par, hyp = cfg
    pri, logpk, box = prior.pri, prior.logpk, prior.box
    jlib, jmodes = prop.jlib, prop.jmodes
    for j in range(1, k2 + 1):
        r = newpar[j]
        if not in_box(r[MX], r[MY], r[MZ], box) or not (r[W] > 0.0):
            return -np.inf, ll0
    if not (newpar[0, W] > 0.0):
        return -np.inf, ll0
    lq2 = jump_logq(newpar, k2, jlib, jmodes, pri)
    lq1 = jump_logq(par, k, jlib, jmodes, pri)
    if not (lq2 > -np.inf) or not (lq1 > -np.inf):
        return -np.inf, ll0
    lp2pr = log_prior(k2, newpar, hyp, pri, logpk)
    if not (lp2pr > -np.inf):
        return -np.inf, ll0
    ll2 = mix_pass(data, k2, newpar, amax2)
    lp1 = ll0 + log_prior(k, par, hyp, pri, logpk)
    return (ll2 + lp2pr - lq2) - (lp1 - lq1), ll2


@njit
def modejump(rng, data, prior, prop, st, sc, counts):
    """One mode jump (k) of the chain ``st``, the current mixture log likelihood in ``sc.llc[0]``, the
    most probable components in ``sc.amax`` (both follow an accepted jump).  Like (i), it leaves z and
    stats to the caller. Returns ``(accepted, log ratio)``."""
    kk, par = st.kk, st.par
    llc, amax, amax2, newpar = sc.llc, sc.amax, sc.amax2, sc.newpar
    jlib, jmodes = prop.jlib, prop.jmodes
    nm = jmodes.shape[0]
    if nm == 0:
        return False, np.nan
    mi = rng.integers(0, nm)
    k2 = draw_from_mode(rng, jlib, jmodes, mi, prior.pri, newpar)
    k = kk[0]
    lr, ll2 = modejump_core(data, prior, prop, (k, par, st.hyp), llc[0], k2, newpar, amax2)
    counts[M_JUMP, 0] += 1
    acc = lr >= 0.0 or math.log(rng.random()) < lr
    if acc:
        par[:, :] = newpar
        kk[0] = k2
        llc[0] = ll2
        amax[:] = amax2
        counts[M_JUMP, 1] += 1
    return acc, lr
