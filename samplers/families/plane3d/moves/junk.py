"""Move (h): birth of a component from points the junk holds (proposed from a library of EM
components), or its reverse death, sending the component's points back to the junk."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.density import add_stats, logf
from samplers.families.plane3d.layout import (
    M_JBIRTH,
    M_JDEATH,
    MX,
    MY,
    MZ,
    NPAR,
    NSTAT,
    P_ACRIT,
    P_ALPHA,
    P_BCRIT,
    P_FREE,
    P_GAMMA,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.moves.birthdeath import add_component, drop_component
from samplers.families.plane3d.moves.datadriven import points_of
from samplers.families.plane3d.prior import (
    birth_prob,
    death_prob,
    in_box,
    log_comp_prior,
)
from samplers.families.plane3d.special import HALF_LOG_2PI, PI, wrap_half, wrap_pi


@njit
def _lib_logq(p, lib, libsd, pri):
    """Log density of component row ``p`` under the library proposal (equal mixture of the candidates).

    Candidate c: mean ~ N(lib mean, diag(sd_xy, sd_xy, sd_z)^2), yaw ~ wrapped
    normal (axial, period pi; three images) about its yaw, log a, log b (and
    log t, free family) ~ normal about its values.  Weights are not part of it.
    """
    L = lib.shape[0]
    if L == 0:
        return -np.inf
    free = pri[P_FREE] != 0.0
    tot = -np.inf
    for c in range(L):
        q = lib[c]
        sd = libsd[c]
        dx = p[MX] - q[MX]
        dy = p[MY] - q[MY]
        dz = p[MZ] - q[MZ]
        v = (-0.5 * (dx * dx + dy * dy) / (sd[0] * sd[0]) - 2.0 * math.log(sd[0])
             - 0.5 * dz * dz / (sd[1] * sd[1]) - math.log(sd[1]) - 3.0 * HALF_LOG_2PI)
        dth = wrap_half(p[TH] - q[TH])
        wn = 0.0
        for img in (-1.0, 0.0, 1.0):
            e = (dth + img * PI) / sd[2]
            wn += math.exp(-0.5 * e * e)
        v += math.log(wn) - math.log(sd[2]) - HALF_LOG_2PI
        la = math.log(p[A] / q[A]) / sd[3]
        lb = math.log(p[B] / q[B]) / sd[4]
        v += (-0.5 * la * la - math.log(sd[3]) - math.log(p[A]) - 0.5 * lb * lb - math.log(sd[4]) - math.log(p[B])
              - 2.0 * HALF_LOG_2PI)
        if free:
            lt = math.log(p[T] / q[T]) / sd[5]
            v += -0.5 * lt * lt - math.log(sd[5]) - math.log(p[T]) - HALF_LOG_2PI
        if v > tot:
            tot = v + math.log1p(math.exp(tot - v)) if tot > -np.inf else v
        else:
            tot = tot + math.log1p(math.exp(v - tot))
    return tot - math.log(L)


@njit
def lib_draw(rng, lib, libsd, pri, row):
    """Draw a component's (mu, theta, a, b[, t]) from the library proposal into ``row``."""
    c = rng.integers(0, lib.shape[0])
    q = lib[c]
    sd = libsd[c]
    row[MX] = q[MX] + sd[0] * rng.standard_normal()
    row[MY] = q[MY] + sd[0] * rng.standard_normal()
    row[MZ] = q[MZ] + sd[1] * rng.standard_normal()
    row[TH] = wrap_pi(q[TH] + sd[2] * rng.standard_normal())
    row[A] = q[A] * math.exp(sd[3] * rng.standard_normal())
    row[B] = q[B] * math.exp(sd[4] * rng.standard_normal())
    if pri[P_FREE] != 0.0:
        row[T] = q[T] * math.exp(sd[5] * rng.standard_normal())
    else:
        row[T] = pri[P_GAMMA] * row[A]


@njit
def _jb_log_ratio(prior, prop, hyp, k, row, wstar, terms):
    """Log ratio of a birth from the junk (k -> k+1): component ``row`` of weight ``wstar``
    takes ``n_new`` of the junk's points (log likelihood gain ``llr``, allocation
    proposal log probability ``lpa``); ``w0`` the junk's weight before, ``n_points`` all points;
    ``terms = (w0, n_points, n_new, llr, lpa)`` (docs/rjmcmc_plane.md §12)."""
    w0, n_points, n_new, llr, lpa = terms
    pri, logpk, kmax = prior.pri, prior.logpk, prior.kmax
    lib, libsd = prop.lib, prop.libsd
    alpha = pri[P_ALPHA]
    m = k + 1
    lr = logpk[k + 1] - logpk[k] + math.log(k + 1.0)
    lr += math.lgamma((m + 1) * alpha) - math.lgamma(alpha) - math.lgamma(m * alpha)
    lr += (alpha - 1.0) * math.log(wstar) + (alpha - 1.0) * m * math.log1p(-wstar)
    lr += (n_points - n_new) * math.log1p(-wstar) + n_new * (math.log(wstar) - math.log(w0))
    lr += llr + log_comp_prior(row, hyp, pri)
    lr += math.log(death_prob(k + 1, kmax)) - math.log(birth_prob(k, kmax)) - math.log(k + 1.0)
    lr += -_lib_logq(row, lib, libsd, pri) - math.log(m) - lpa
    return lr


@njit
def jbirth_core(data, prior, prop, cfg, row, wstar, sc):
    """Deterministic junk birth of ``row`` with weight ``wstar`` into the configuration ``cfg`` (a
    :class:`~samplers.families.plane3d.layout.Chain`) given the junk points' uniforms ``sc.ualloc``.

    ``sc.idx[:m]`` gets the junk's points, ``sc.side[:m]`` 1 for those that move to
    the new component.  Returns ``(log ratio, m)``.
    """
    xs, ys, zs, lj = data.xs, data.ys, data.zs, data.lj
    z, k, par, hyp = cfg.z, cfg.kk[0], cfg.par, cfg.hyp
    pri, box = prior.pri, prior.box
    ualloc, idx, side = sc.ualloc, sc.idx, sc.side
    m = points_of(z, np.int64(0), idx)
    if (not (0.0 < wstar < 1.0) or not (row[A] >= pri[P_ACRIT] and row[B] >= pri[P_BCRIT])
            or not in_box(row[MX], row[MY], row[MZ], box)):
        return -np.inf, m
    w0 = par[0, W]
    lw1 = math.log(wstar)
    lw0 = math.log(w0) + math.log1p(-wstar)
    llr = 0.0
    lpa = 0.0
    n_new = 0
    for t in range(m):
        i = idx[t]
        lf = logf(xs[i], ys[i], zs[i], row)
        v1 = lw1 + lf
        v0 = lw0 + lj[i]
        mx = max(v1, v0)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v0 - mx))
        if ualloc[t] < math.exp(v1 - lse):
            side[t] = 1
            lpa += v1 - lse
            llr += lf - lj[i]
            n_new += 1
        else:
            side[t] = 0
            lpa += v0 - lse
    lr = _jb_log_ratio(prior, prop, hyp, k, row, wstar, (w0, float(xs.shape[0]), float(n_new), llr, lpa))
    return lr, m


@njit
def jdeath_core(data, prior, prop, cfg, r):
    """Log ratio of giving component ``r``'s points back to the junk (k -> k-1) in the configuration
    ``cfg`` (a :class:`~samplers.families.plane3d.layout.Chain`): minus the ratio of the junk birth
    that would recreate it."""
    xs, ys, zs, lj = data.xs, data.ys, data.zs, data.lj
    z, k, par, hyp = cfg.z, cfg.kk[0], cfg.par, cfg.hyp
    row = par[r]
    wstar = row[W]
    w0 = par[0, W] / (1.0 - wstar)  # the junk's weight after the death
    lw1 = math.log(wstar)
    lw0 = math.log(par[0, W])
    llr = 0.0
    lpa = 0.0
    n_new = 0
    for i in range(xs.shape[0]):
        zi = z[i]
        if zi != 0 and zi != r:
            continue
        lf = logf(xs[i], ys[i], zs[i], row)
        v1 = lw1 + lf
        v0 = lw0 + lj[i]
        mx = max(v1, v0)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v0 - mx))
        if zi == r:
            lpa += v1 - lse
            llr += lf - lj[i]
            n_new += 1
        else:
            lpa += v0 - lse
    return -_jb_log_ratio(prior, prop, hyp, k - 1, row, wstar, (w0, float(xs.shape[0]), float(n_new), llr, lpa))


@njit
def junk_birth_death(rng, data, prior, prop, st, sc, counts, info):
    """(h) birth of a component from the junk's points, or death of one into the junk.

    Birth: a component drawn from the library proposal (candidates from the
    EM fits), weight w* ~ Be(1, k + 1) with the others scaled by 1 - w*; each
    junk point moves to it with its conditional probability.  Death: a
    component chosen uniformly gives all its points back to the junk.  Unlike
    (f), this creates and removes *occupied* components, so a chain can gain
    a surface whose points sit in the junk (a leg, a box face) or lose one.
    """
    xc, yc, zc = data.xc, data.yc, data.zc
    kk, par, z, stats = st.kk, st.par, st.z, st.stats
    pri, kmax = prior.pri, prior.kmax
    lib, libsd = prop.lib, prop.libsd
    idx, side, ualloc = sc.idx, sc.side, sc.ualloc
    k = kk[0]
    bk = birth_prob(k, kmax)
    dk = death_prob(k, kmax)
    if lib.shape[0] == 0 or (bk == 0.0 and dk == 0.0):
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    if rng.random() < bk:
        counts[M_JBIRTH, 0] += 1
        info[0] = M_JBIRTH
        row = np.empty(NPAR)
        lib_draw(rng, lib, libsd, pri, row)
        wstar = rng.beta(1.0, k + 1.0)
        m = int(stats[0, 0])
        for t in range(m):
            ualloc[t] = rng.random()
        lr, m = jbirth_core(data, prior, prop, st, row, wstar, sc)
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            add_component(par, stats, k, row, wstar)
            for t in range(m):
                if side[t] == 1:
                    i = idx[t]
                    z[i] = k + 1
                    add_stats(stats[0], xc[i], yc[i], zc[i], -1.0)
                    add_stats(stats[k + 1], xc[i], yc[i], zc[i], 1.0)
            kk[0] = k + 1
            counts[M_JBIRTH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
    else:
        counts[M_JDEATH, 0] += 1
        info[0] = M_JDEATH
        r = 1 + rng.integers(0, k)
        wstar = par[r, W]
        lr = jdeath_core(data, prior, prop, st, r)
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            for i in range(z.shape[0]):
                if z[i] == r:
                    z[i] = 0
            for q in range(NSTAT):
                stats[0, q] += stats[r, q]
            stats[r, :] = 0.0
            drop_component(z, par, stats, k, r, wstar)
            kk[0] = k - 1
            counts[M_JDEATH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
