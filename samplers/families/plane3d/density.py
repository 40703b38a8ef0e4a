"""The plane family's density: a component's log density at a point, blocked over points and
components (the allocation pass and the likelihood with the allocations summed out), and
the per-component sufficient statistics.  The density's arithmetic is :mod:`bayesdock.plane`'s
(:func:`~bayesdock.plane.quad_form`, :func:`~bayesdock.plane.log_norm_free`), shared with EM."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.em import exp_neg_block
from bayesdock.jit import njit_exact as njit
from bayesdock.plane import log_norm_free, quad_form, thickness_factor
from samplers.families.plane3d.layout import MX, MY, MZ, SUB, TH, A, B, Consts, T, W


@njit
def pointwise_kernel(data, par, out):
    """``out[s, i]`` = log of the mixture density of point i under draw ``par[s]`` (rows beyond the
    draw's k are NaN)."""
    noarg = np.empty(0, dtype=np.int64)
    for s in range(par.shape[0]):
        k = 0
        while k + 1 < par.shape[1] and not math.isnan(par[s, k + 1, MX]):
            k += 1
        _mix_points(data, k, par[s], noarg, out[s])


@njit
def logf(x, y, zz, p):
    """Log density of a point under component row ``p`` (variances a along d, t along n, b along z):
    :func:`bayesdock.plane.quad_form` and :func:`bayesdock.plane.log_norm_free`."""
    q = quad_form(x - p[MX], y - p[MY], zz - p[MZ], math.cos(p[TH]), math.sin(p[TH]), 1.0 / p[A], 1.0 / p[B],
                  thickness_factor(p[A], p[T]))
    return log_norm_free(p[A], p[T], p[B]) - 0.5 * q


@njit
def add_stats(row, px, py, pz, sg):
    """Add (sg = 1) or remove (sg = -1) one point's sufficient statistics to a ``stats`` row."""
    row[0] += sg
    row[1] += sg * px
    row[2] += sg * py
    row[3] += sg * pz
    row[4] += sg * px * px
    row[5] += sg * px * py
    row[6] += sg * py * py
    row[7] += sg * pz * pz


@njit
def comp_consts(k, par):
    """Per-component constants of the density passes: means (k+1, 3), cos/sin of the yaw,
    inverse variances, the thickness factor a/t - 1 of :func:`bayesdock.plane.quad_form` and log(w) + log
    normaliser (row 0: the junk's log weight)."""
    k1 = k + 1
    mu = np.empty((k1, 3))
    cs = np.empty(k1)
    sn = np.empty(k1)
    ia = np.empty(k1)
    g1 = np.empty(k1)
    ib = np.empty(k1)
    logc = np.empty(k1)
    logc[0] = math.log(par[0, W])
    for j in range(1, k1):
        mu[j, 0] = par[j, MX]
        mu[j, 1] = par[j, MY]
        mu[j, 2] = par[j, MZ]
        cs[j] = math.cos(par[j, TH])
        sn[j] = math.sin(par[j, TH])
        ia[j] = 1.0 / par[j, A]
        ib[j] = 1.0 / par[j, B]
        g1[j] = thickness_factor(par[j, A], par[j, T])
        logc[j] = math.log(par[j, W]) + log_norm_free(par[j, A], par[j, T], par[j, B])
    return Consts(mu, cs, sn, ia, ib, g1, logc)


@njit
def block_logdens(data, s0, m, cc, flat, mx, amax):
    """``flat[j m + i] = log w_j f_j(x_{s0+i})`` minus the row maximum ``mx[i]``, for the ``m``
    points from ``s0`` (junk j = 0); the most probable component into ``amax[s0 + i]`` when
    ``amax`` is not empty.  ``cc`` are the components' constants (:func:`comp_consts`)."""
    xs, ys, zs, lj = data.xs, data.ys, data.zs, data.lj
    mu, cs, sn, ia, ib, g1, logc = cc
    k1 = logc.shape[0]
    track = amax.shape[0] > 0
    for i in range(m):
        v = logc[0] + lj[s0 + i]
        flat[i] = v
        mx[i] = v
        if track:
            amax[s0 + i] = 0
    for j in range(1, k1):
        mxj = mu[j, 0]
        myj = mu[j, 1]
        mzj = mu[j, 2]
        c0 = cs[j]
        s1 = sn[j]
        iaj = ia[j]
        ibj = ib[j]
        g1j = g1[j]
        lcj = logc[j]
        for i in range(m):
            ux = xs[s0 + i] - mxj
            uy = ys[s0 + i] - myj
            uz = zs[s0 + i] - mzj
            v = lcj - 0.5 * quad_form(ux, uy, uz, c0, s1, iaj, ibj, g1j)
            flat[j * m + i] = v
            if v > mx[i]:
                mx[i] = v
                if track:
                    amax[s0 + i] = j
    for j in range(k1):
        for i in range(m):
            flat[j * m + i] -= mx[i]


@njit
def _mix_points(data, k, par, amax, out):
    """Mixture log likelihood ``sum_i log sum_c w_c f_c(x_i)`` (junk c = 0, allocations summed out).

    Each point's most probable component (0..k) goes to ``amax`` and its log density to ``out``
    (both (N,), or empty to skip).  Blocks of ``SUB`` points with the allocation pass's density
    block and vectorisable exponential.
    """
    n = data.xs.shape[0]
    k1 = k + 1
    keep = out.shape[0] > 0
    cc = comp_consts(k, par)
    flat = np.empty(k1 * SUB)
    ibuf = np.empty(k1 * SUB, dtype=np.int64)
    mx = np.empty(SUB)
    tot = 0.0
    for s0 in range(0, n, SUB):
        m = min(SUB, n - s0)
        block_logdens(data, s0, m, cc, flat, mx, amax)
        exp_neg_block(flat, ibuf, k1 * m)
        for i in range(m):
            sm = 0.0
            for j in range(k1):
                sm += flat[j * m + i]
            v = mx[i] + math.log(sm)
            tot += v
            if keep:
                out[s0 + i] = v
    return tot


@njit
def mix_pass(data, k, par, amax):
    """:func:`_mix_points` without the per-point densities."""
    return _mix_points(data, k, par, amax, np.empty(0))
