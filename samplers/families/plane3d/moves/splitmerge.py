"""Move (e): split one component in two or merge a pair (Richardson & Green), with the allocations
of the parent's points drawn and the pair chosen by proximity."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.density import add_stats, logf
from samplers.families.plane3d.layout import (
    M_MERGE,
    M_SPLIT,
    MX,
    MY,
    MZ,
    NSTAT,
    NU,
    P_ALPHA,
    T_JACW,
    T_QFLOOR,
    TH,
    A,
    B,
    W,
)
from samplers.families.plane3d.moves.datadriven import (
    dd_fill,
    draw_split_u,
    log_q_mix,
    points_of,
)
from samplers.families.plane3d.moves.splitmap import merge_map, split_logjac, split_map
from samplers.families.plane3d.prior import (
    birth_prob,
    children_ok,
    death_prob,
    log_comp_prior,
)
from samplers.families.plane3d.special import wrap_half


@njit
def pair_logq(k, par, i, l, tune):
    """Log probability that the merge proposes the unordered pair {i, l}."""
    tot = 0.0
    wil = 0.0
    for p in range(1, k + 1):
        for q in range(p + 1, k + 1):
            om = _pair_weight(par, p, q, tune)
            tot += om
            if (p == i and q == l) or (p == l and q == i):
                wil = om
    return math.log(wil) - math.log(tot)


@njit
def _pair_weight(par, p, q, tune):
    dx = par[p, MX] - par[q, MX]
    dy = par[p, MY] - par[q, MY]
    dz = par[p, MZ] - par[q, MZ]
    dth = abs(wrap_half(par[p, TH] - par[q, TH]))
    dd = (dx * dx + dy * dy) / (par[p, A] + par[q, A]) + dz * dz / (par[p, B] + par[q, B]) + (dth / 0.5) ** 2
    return math.exp(-0.5 * min(dd, 700.0)) + tune[T_QFLOOR]


@njit
def sm_log_ratio(prior, tune, hyp, k, p, c1, c2, terms):
    """Log acceptance ratio of the split (k -> k+1) of ``p`` into ``c1``, ``c2`` in the split direction.

    ``terms`` = (lq_u, logjac, llr, logpalloc, n1, n2, logq_pair): ``lq_u`` the log proposal
    density of u, ``logjac`` the log Jacobian, ``llr`` the log likelihood ratio of the
    reallocated points (children over parent), ``logpalloc`` the log probability of their
    allocation proposal, ``n1``, ``n2`` the children's point counts, ``logq_pair`` the log
    probability of the reverse merge choosing this pair in the (k+1)-state.
    """
    lq_u, logjac, llr, logpalloc, n1, n2, logq_pair = terms
    pri, logpk, kmax = prior.pri, prior.logpk, prior.kmax
    alpha = pri[P_ALPHA]
    w = p[W]
    w1 = c1[W]
    w2 = c2[W]
    lr = logpk[k + 1] - logpk[k] + math.log(k + 1.0)
    lr += math.lgamma((k + 2) * alpha) - math.lgamma(alpha) - math.lgamma((k + 1) * alpha)
    lr += (alpha - 1.0) * (math.log(w1) + math.log(w2) - math.log(w))
    lr += n1 * math.log(w1 / w) + n2 * math.log(w2 / w)  # p(z | w)
    lr += llr
    lr += log_comp_prior(c1, hyp, pri) + log_comp_prior(c2, hyp, pri) - log_comp_prior(p, hyp, pri)
    lr += math.log(death_prob(k + 1, kmax)) + logq_pair - math.log(birth_prob(k, kmax)) + math.log(k)
    lr += -lq_u - logpalloc + tune[T_JACW] * logjac
    return lr


@njit
def split_core(data, prior, tune, cfg, j, dd, sc):
    """Deterministic split of component ``j`` of the configuration ``cfg`` (a
    :class:`~samplers.families.plane3d.layout.Chain`) given ``u = sc.u`` (NU,) and the allocation
    uniforms ``ualloc = sc.ualloc``.

    ``dd`` holds the data-driven proposal's target for j (from
    :func:`draw_split_u`), or ``dd[0] < 0`` to compute it here.

    Writes the proposed state to ``sc.newpar``/``sc.newstats`` (child 1 at row j,
    child 2 at row k+1) and, for the ``m`` points of j (``sc.idx[:m]``), their
    child in ``sc.side[:m]`` (0 or 1).  ``ualloc[i]`` is the uniform of the i-th
    point of j.  Returns ``(log ratio, m)``; the ratio is -inf if the
    proposal is outside the support.
    """
    xs, ys, zs, xc, yc, zc = data.xs, data.ys, data.zs, data.xc, data.yc, data.zc
    z, k, par, stats, hyp = cfg.z, cfg.kk[0], cfg.par, cfg.stats, cfg.hyp
    pri, box = prior.pri, prior.box
    u, ualloc, newpar, newstats, idx, side = sc.u, sc.ualloc, sc.newpar, sc.newstats, sc.idx, sc.side
    newpar[:, :] = par
    newstats[:, :] = stats
    p = par[j]
    c1 = newpar[j]
    c2 = newpar[k + 1]
    m = points_of(z, j, idx)
    if not split_map(p, u, pri, tune, c1, c2):
        return -np.inf, m
    if not children_ok(c1, c2, pri, box):
        return -np.inf, m
    lw1 = math.log(c1[W])
    lw2 = math.log(c2[W])
    llr = 0.0
    lpa = 0.0
    for q in range(NSTAT):
        newstats[j, q] = 0.0
        newstats[k + 1, q] = 0.0
    for t in range(m):
        i = idx[t]
        x, y, zz = xs[i], ys[i], zs[i]
        l1 = logf(x, y, zz, c1)
        l2 = logf(x, y, zz, c2)
        lp = logf(x, y, zz, p)
        v1 = lw1 + l1
        v2 = lw2 + l2
        mx = max(v1, v2)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v2 - mx))
        if ualloc[t] < math.exp(v1 - lse):
            side[t] = 0
            lpa += v1 - lse
            llr += l1 - lp
            row = j
        else:
            side[t] = 1
            lpa += v2 - lse
            llr += l2 - lp
            row = k + 1
        px, py, pz = xc[i], yc[i], zc[i]
        add_stats(newstats[row], px, py, pz, 1.0)
    logjac = split_logjac(p, u, pri, tune)
    lq = pair_logq(k + 1, newpar, j, k + 1, tune)
    if dd[0] < 0.0:
        dd_fill(data, idx[:m], p, pri, tune, dd, np.int64(0), np.int64(0))
    lqu = log_q_mix(u, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    lr = sm_log_ratio(prior, tune, hyp, k, p, c1, c2, (lqu, logjac, llr, lpa, newstats[j, 0], newstats[k + 1, 0], lq))
    return lr, m


@njit
def remove_row(z, kcur, par, stats, r):
    """Delete object row ``r`` of a kcur-state: move the last row into it (arrays in place)."""
    last = kcur
    if r != last:
        par[r, :] = par[last, :]
        stats[r, :] = stats[last, :]
        for i in range(z.shape[0]):
            if z[i] == last:
                z[i] = r
    par[last, :] = np.nan
    stats[last, :] = 0.0


@njit
def merge_core(data, prior, tune, cfg, i, l, newpar, pu):
    """Deterministic merge of the pair {i, l} of the configuration ``cfg`` (a k-state, a
    :class:`~samplers.families.plane3d.layout.Chain`).

    Writes the merged parent into ``newpar`` row ``min(i, l)`` (other rows
    unchanged; the caller removes ``max(i, l)``), the split variables in
    ``pu`` (NU,).  Returns ``(log ratio, order)`` with ``order`` 0 when ``i`` is
    the first child, 1 when ``l`` is.
    """
    xs, ys, zs = data.xs, data.ys, data.zs
    z, k, par, stats, hyp = cfg.z, cfg.kk[0], cfg.par, cfg.stats, cfg.hyp
    pri = prior.pri
    newpar[:, :] = par
    lo = min(i, l)
    p = newpar[lo]
    ci = par[i]
    cl = par[l]
    order = 0
    if not merge_map(ci, cl, pri, tune, p, pu):
        order = 1
        if not merge_map(cl, ci, pri, tune, p, pu):
            return -np.inf, order
    first = i if order == 0 else l
    second = l if order == 0 else i
    c1 = par[first]
    c2 = par[second]
    lw1 = math.log(c1[W])
    lw2 = math.log(c2[W])
    llr = 0.0
    lpa = 0.0
    n = xs.shape[0]
    pts = np.empty(int(stats[first, 0] + stats[second, 0]), dtype=np.int64)
    m = 0
    for t in range(n):
        zt = z[t]
        if zt != first and zt != second:
            continue
        pts[m] = t
        m += 1
        x, y, zz = xs[t], ys[t], zs[t]
        l1 = logf(x, y, zz, c1)
        l2 = logf(x, y, zz, c2)
        lp = logf(x, y, zz, p)
        v1 = lw1 + l1
        v2 = lw2 + l2
        mx = max(v1, v2)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v2 - mx))
        if zt == first:
            lpa += v1 - lse
            llr += l1 - lp
        else:
            lpa += v2 - lse
            llr += l2 - lp
    logjac = split_logjac(p, pu, pri, tune)
    lq = pair_logq(k, par, i, l, tune)
    dd = np.empty(2 * NU + 1)
    dd_fill(data, pts[:m], p, pri, tune, dd, np.int64(0), np.int64(0))
    lqu = log_q_mix(pu, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    terms = (lqu, logjac, llr, lpa, stats[first, 0], stats[second, 0], lq)
    lr = sm_log_ratio(prior, tune, hyp, k - 1, p, c1, c2, terms)
    return -lr, order


@njit
def choose_pair(rng, k, par, tune):
    """Draw a pair (p, q), p < q, with probability proportional to their proximity weight."""
    tot = 0.0
    for p in range(1, k + 1):
        for q in range(p + 1, k + 1):
            tot += _pair_weight(par, p, q, tune)
    r = rng.random() * tot
    cum = 0.0
    for p in range(1, k + 1):
        for q in range(p + 1, k + 1):
            cum += _pair_weight(par, p, q, tune)
            if r < cum:
                return p, q
    return k - 1, k


@njit
def split_merge(rng, data, prior, tune, st, sc, counts, info):
    """(e) split or merge of the chain ``st``, in place on acceptance; ``info`` = (move, accepted, log ratio)."""
    kk, par, z, stats = st.kk, st.par, st.z, st.stats
    newpar, newstats, idx, side, ualloc = sc.newpar, sc.newstats, sc.idx, sc.side, sc.ualloc
    kmax = prior.kmax
    k = kk[0]
    bk = birth_prob(k, kmax)
    if bk == 0.0 and death_prob(k, kmax) == 0.0:
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    if rng.random() < bk:
        j = 1 + rng.integers(0, k)
        dd = np.empty(2 * NU + 1)
        draw_split_u(rng, data, prior.pri, tune, st, j, sc, dd)
        for t in range(int(stats[j, 0])):
            ualloc[t] = rng.random()
        lr, m = split_core(data, prior, tune, st, j, dd, sc)
        counts[M_SPLIT, 0] += 1
        info[0] = M_SPLIT
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            par[:, :] = newpar
            stats[:, :] = newstats
            for t in range(m):
                if side[t] == 1:
                    z[idx[t]] = k + 1
            kk[0] = k + 1
            counts[M_SPLIT, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
    else:
        i, l = choose_pair(rng, k, par, tune)
        lr, order = merge_core(data, prior, tune, st, i, l, newpar, sc.u)
        counts[M_MERGE, 0] += 1
        info[0] = M_MERGE
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            lo = min(i, l)
            hi = max(i, l)
            par[:, :] = newpar
            for q in range(NSTAT):
                stats[lo, q] += stats[hi, q]
            for t in range(z.shape[0]):
                if z[t] == hi:
                    z[t] = lo
            stats[hi, :] = 0.0
            remove_row(z, k, par, stats, hi)
            kk[0] = k - 1
            counts[M_MERGE, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
