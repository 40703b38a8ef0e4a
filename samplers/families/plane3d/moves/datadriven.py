"""The data-driven proposal of a split's u: a short EM on the parent's points gives a target u*,
drawn around with Beta/normal proposals, mixed with the blind one."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.density import add_stats, logf
from samplers.families.plane3d.layout import (
    MX,
    MY,
    MZ,
    NPAR,
    NU,
    P_ACRIT,
    P_BCRIT,
    P_FREE,
    P_TCRIT,
    T_DD,
    T_SDB,
    T_SDT,
    T_SDTH,
    T_TAUN,
    T_TAUZ,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.moves.splitmap import draw_u, log_q_u
from samplers.families.plane3d.special import HALF_LOG_2PI, beta_logpdf, wrap_half

#: fewest points of a parent (each half at least 3) for the data-driven split proposal
DD_MIN_POINTS = 8


#: EM iterations of the data-driven proposal's two children, from the median cut (collapsed moves)
DD_EM_ITERS = 3


@njit
def _halves(data, pts, p, vert, acc):
    """Cut the parent's points ``pts`` at the median of their projections on the parent's direction d
    (``vert``: on z) and sum each half's statistics about the parent mean into ``acc`` (2, 10);
    False when a half has fewer than 3 points."""
    xs, ys, zs = data.xs, data.ys, data.zs
    m = pts.shape[0]
    c = math.cos(p[TH])
    s = math.sin(p[TH])
    proj = np.empty(m)
    for q in range(m):
        i = pts[q]
        proj[q] = (zs[i] - p[MZ]) if vert else (c * (xs[i] - p[MX]) + s * (ys[i] - p[MY]))
    med = np.median(proj)
    for q in range(m):
        i = pts[q]
        h = 0 if proj[q] < med else 1
        dx = xs[i] - p[MX]
        dy = ys[i] - p[MY]
        dz = zs[i] - p[MZ]
        add_stats(acc[h], dx, dy, dz, 1.0)
    return not (acc[0, 0] < 3.0 or acc[1, 0] < 3.0)


@njit
def _refine(data, pts, p, pri, em_iters, acc):
    """``em_iters`` EM iterations of two plane components from the halves in ``acc`` (soft counts in
    place), so that u* sits near the children the posterior prefers (the cut between two rings, not
    through one); False when a half falls below 3 points."""
    xs, ys, zs = data.xs, data.ys, data.zs
    m = pts.shape[0]
    free = pri[P_FREE] != 0.0
    row = np.empty((2, NPAR))
    for _ in range(em_iters):
        for h in range(2):
            n = acc[h, 0]
            mx = acc[h, 1] / n
            my = acc[h, 2] / n
            mz = acc[h, 3] / n
            sxx = max(acc[h, 4] / n - mx * mx, 0.0)
            sxy = acc[h, 5] / n - mx * my
            syy = max(acc[h, 6] / n - my * my, 0.0)
            th = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
            ch = math.cos(th)
            sh = math.sin(th)
            snn = max(sxx * sh * sh - 2.0 * sxy * sh * ch + syy * ch * ch, 0.0)
            row[h, MX] = mx
            row[h, MY] = my
            row[h, MZ] = mz
            row[h, TH] = th
            row[h, A] = max(sxx + syy - snn, pri[P_ACRIT])
            row[h, T] = max(snn, pri[P_TCRIT] if free else 1e-8)
            row[h, B] = max(acc[h, 7] / n - mz * mz, pri[P_BCRIT])
            row[h, W] = n / m
        acc[:, :] = 0.0
        for q in range(m):
            i = pts[q]
            dx = xs[i] - p[MX]
            dy = ys[i] - p[MY]
            dz = zs[i] - p[MZ]
            l0 = math.log(row[0, W]) + logf(dx, dy, dz, row[0])
            l1 = math.log(row[1, W]) + logf(dx, dy, dz, row[1])
            r1 = 1.0 / (1.0 + math.exp(min(l0 - l1, 700.0)))
            add_stats(acc[0], dx, dy, dz, 1.0 - r1)
            add_stats(acc[1], dx, dy, dz, r1)
        if acc[0, 0] < 3.0 or acc[1, 0] < 3.0:
            return False
    return True


@njit
def _target_u(acc, p, pri, tune, vert, ustar, usd):
    """The u that maps the parent ``p`` to children placed on the halves ``acc`` (``ustar``) and the
    scales of the halves' posterior (``usd``)."""
    c = math.cos(p[TH])
    s = math.sin(p[TH])
    free = pri[P_FREE] != 0.0
    n0 = acc[0, 0]
    n1 = acc[1, 0]
    mean = np.empty((2, 3))
    ah = np.empty(2)
    th_ = np.empty(2)
    bh = np.empty(2)
    tt = np.empty(2)
    for h in range(2):
        n = acc[h, 0]
        mx = acc[h, 1] / n
        my = acc[h, 2] / n
        mz = acc[h, 3] / n
        mean[h, 0] = mx
        mean[h, 1] = my
        mean[h, 2] = mz
        sxx = max(acc[h, 4] / n - mx * mx, 0.0)
        sxy = acc[h, 5] / n - mx * my
        syy = max(acc[h, 6] / n - my * my, 0.0)
        szz = max(acc[h, 7] / n - mz * mz, 0.0)
        th_[h] = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
        snn = max(sxx * s * s - 2.0 * sxy * s * c + syy * c * c, 0.0)
        ah[h] = max(sxx + syy - snn, pri[P_ACRIT])
        tt[h] = max(snn, pri[P_TCRIT] if free else 1e-12)
        bh[h] = max(szz, pri[P_BCRIT])
    r1 = math.sqrt(n1 / n0)
    r2 = math.sqrt(n0 / n1)
    dx = (mean[1, 0] - mean[0, 0]) / (r1 + r2)
    dy = (mean[1, 1] - mean[0, 1]) / (r1 + r2)
    dz = (mean[1, 2] - mean[0, 2]) / (r1 + r2)
    td = c * dx + s * dy
    tn = -s * dx + c * dy
    nmin = min(n0, n1)
    ntot = n0 + n1
    ustar[0] = min(max(n0 / ntot, 0.02), 0.98)
    ustar[3] = tn / (tune[T_TAUN] * math.sqrt(p[T]))
    if vert:  # moment-matched along z, the along-d offset and a's ratio free
        ustar[1] = min(max(dz / math.sqrt(p[B]), 0.02), 0.98)
        ustar[2] = min(max(n0 * bh[0] / (n0 * bh[0] + n1 * bh[1]), 0.02), 0.98)
        ustar[4] = td / (tune[T_TAUZ] * math.sqrt(p[A]))
        ustar[6] = math.log(ah[0] / ah[1]) / (2.0 * tune[T_SDB])
    else:
        ustar[1] = min(max(td / math.sqrt(p[A]), 0.02), 0.98)
        ustar[2] = min(max(n0 * ah[0] / (n0 * ah[0] + n1 * ah[1]), 0.02), 0.98)
        ustar[4] = dz / (tune[T_TAUZ] * math.sqrt(p[B]))
        ustar[6] = math.log(bh[0] / bh[1]) / (2.0 * tune[T_SDB])
    dl = wrap_half(th_[1] - th_[0])
    ustar[5] = dl / (2.0 * tune[T_SDTH])
    ustar[7] = math.log(tt[0] / tt[1]) / (2.0 * tune[T_SDT]) if free else 0.0
    kap = min(max(0.25 * ntot, 10.0), 400.0)
    usd[0] = kap
    usd[1] = kap
    usd[2] = kap
    usd[3] = 1.5 / (tune[T_TAUN] * math.sqrt(nmin))
    usd[4] = 1.5 / (tune[T_TAUZ] * math.sqrt(nmin))
    sdth = math.sqrt(tt[0] / (ah[0] * n0) + tt[1] / (ah[1] * n1))
    usd[5] = max(1.5 * sdth / (2.0 * tune[T_SDTH]), 0.01)
    usd[6] = 1.5 * math.sqrt(2.0 / n0 + 2.0 / n1) / (2.0 * tune[T_SDB])
    usd[7] = 1.5 * math.sqrt(2.0 / n0 + 2.0 / n1) / (2.0 * tune[T_SDT])


@njit
def dd_fill(data, pts, p, pri, tune, dd, vert=0, em_iters=0):
    """The data-driven split proposal's target into ``dd`` (2 NU + 1,): an availability flag
    (1 or 0), the centre u* (``dd[1:1 + NU]``) and the scales (``dd[1 + NU:]``).

    From the parent's points ``pts`` (ascending order) alone: they
    are cut at the median of their projections on the parent's direction d,
    ``em_iters`` EM iterations of two plane components refine the halves
    (soft counts; the collapsed moves use ``DD_EM_ITERS``, (e) and (g) none);
    each half's count, mean, scatter and principal yaw give the u that maps
    the parent to children placed on the halves (inverting the split map's
    definitions, docs/rjmcmc_plane.md §11), and the scales are those of the
    halves' posterior (1.5 x the Laplace sds; Beta concentrations for u1..u3).
    A deterministic function of (parent, point set), so the reverse merge
    evaluates the same density.  Not available
    (fewer than ``DD_MIN_POINTS`` points or a half with fewer than 3): flag 0.
    ``vert = 1``: the target of the vertical map (:func:`split_map_any`): the
    cut is at the median height and u* inverts that map's definitions.
    """
    ok = False
    if pts.shape[0] >= DD_MIN_POINTS:
        acc = np.zeros((2, 10))  # n, sx, sy, sz, sxx, sxy, syy, szz (about the parent mean)
        if _halves(data, pts, p, vert, acc) and _refine(data, pts, p, pri, em_iters, acc):
            _target_u(acc, p, pri, tune, vert, dd[1:1 + NU], dd[1 + NU:])
            ok = True
    dd[0] = 1.0 if ok else 0.0


@njit
def _log_q_dd(u, pri, ustar, usd):
    """Log density of the data-driven proposal of u (Betas for u1..u3, normals for the rest)."""
    lq = 0.0
    for q in range(3):
        kap = usd[q]
        lq += beta_logpdf(u[q], kap * ustar[q], kap * (1.0 - ustar[q]))
    nq = 8 if pri[P_FREE] != 0.0 else 7
    for q in range(3, nq):
        e = (u[q] - ustar[q]) / usd[q]
        lq += -0.5 * e * e - HALF_LOG_2PI - math.log(usd[q])
    return lq


@njit
def draw_u_dd(rng, ustar, usd, u):
    """Draw u (NU,) from the data-driven proposal about u* (``ustar``) with scales ``usd``."""
    for q in range(3):
        kap = usd[q]
        u[q] = rng.beta(kap * ustar[q], kap * (1.0 - ustar[q]))
    for q in range(3, 8):
        u[q] = ustar[q] + usd[q] * rng.standard_normal()


@njit
def log_q_mix(u, pri, tune, dd_ok, ustar, usd):
    """Log density of the split's u under the mixture: blind with 1 - rho, data-driven with rho."""
    lb = log_q_u(u, pri, tune)
    rho = tune[T_DD]
    if not dd_ok or rho <= 0.0:
        return lb
    ld = _log_q_dd(u, pri, ustar, usd)
    if rho >= 1.0:
        return ld
    x = math.log1p(-rho) + lb
    y = math.log(rho) + ld
    mx = max(x, y)
    if mx == -np.inf:
        return -np.inf
    return mx + math.log(math.exp(x - mx) + math.exp(y - mx))


@njit
def points_of(z, j, idx):
    """Indices of the points allocated to ``j`` into ``idx`` (ascending); returns their count."""
    m = 0
    for i in range(z.shape[0]):
        if z[i] == j:
            idx[m] = i
            m += 1
    return m


@njit
def cdd_fill(data, pts, p, pri, tune, dd, vert):
    """The collapsed moves' data-driven target: map ``vert``, ``DD_EM_ITERS`` EM refinements."""
    dd_fill(data, pts, p, pri, tune, dd, vert, np.int64(DD_EM_ITERS))


@njit
def draw_dd_or_blind(rng, tune, dd, u):
    """u from the data-driven target ``dd`` with probability rho (when available), else blind."""
    if dd[0] > 0.0 and rng.random() < tune[T_DD]:
        draw_u_dd(rng, dd[1:1 + NU], dd[1 + NU:], u)
    else:
        draw_u(rng, tune, u)


@njit
def draw_split_u(rng, data, pri, tune, cfg, j, sc, dd):
    """Draw the split's u (into ``sc.u``) for component ``j`` of the configuration ``cfg`` (a
    :class:`~samplers.families.plane3d.layout.Chain`) from the blind / data-driven mixture.

    The data-driven target is left in ``dd`` for :func:`split_core` (computed once); ``j``'s points
    in ``sc.idx``.
    """
    m = points_of(cfg.z, j, sc.idx)
    dd_fill(data, sc.idx[:m], cfg.par[j], pri, tune, dd, np.int64(0), np.int64(0))
    draw_dd_or_blind(rng, tune, dd, sc.u)
