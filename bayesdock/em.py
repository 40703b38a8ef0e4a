r"""MAP-EM for the plane-constrained Gaussian mixture with a junk component.

The model (``docs/derivations.md`` §1 has the derivation):

.. math::

    p(x) = \pi_0 J(x) + \sum_{i=1}^K \pi_i\, N(x \mid \mu_i, \Sigma(\theta_i, a_i, b_i)),

with :math:`J` a fixed broad Gaussian centred on the data (the *junk*
component, paper §2.1) and the priors of :mod:`bayesdock.priors`.

One iteration is

1. **E-step and sufficient statistics in one fused pass** over the points
   (:func:`_estep_stats`): per component :math:`N_i = \sum_n h_{in}`, the
   first moments and the horizontal/vertical second moments of
   :math:`u = x - r_i` about a reference point :math:`r_i` (the current mean,
   so nothing cancels catastrophically), and the log likelihood.  Points are
   processed in fixed blocks of :data:`CHUNK`; every block writes its own
   partial sums, which are then added in block order, so the result does not
   depend on the number of threads.
2. **Conditional M-steps** (an ECM sequence; each step maximises the expected
   complete-data log posterior over one group given the others, so the log
   posterior never decreases): weights; means (the weighted mean, backtracked
   toward the old mean if the visibility prior, which depends on the bearing
   of :math:`\mu`, would make the step lose); yaw (closed form: the argument
   of a sum of two phasors in :math:`2\theta`, the data's scatter and the
   visibility prior's pull); :math:`a` and :math:`b` (closed form, truncated
   at :math:`a_{crit}`, :math:`b_{crit}`).

:func:`select_k`'s free-thickness criterion (:meth:`EMResult.free_thickness_log_lik`)
is two compiled passes with the same fixed blocks; on large scans the search
over K runs on a fixed subsample and only the best K are refined on all the
points (see :func:`select_k`).

The exponential of the E-step is a branch-free polynomial (:func:`_exp_neg`)
that LLVM vectorises; its relative error is below 2e-15 on :math:`[-10, 0]` and below 5e-14 on
:math:`[-708, -10]` (fast-math re-association loosens the range reduction there).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from bayesdock._jit import njit, pjit, prange, set_threads
from bayesdock.errors import InputError
from bayesdock.plane import plane_from_scatter, plane_from_scatter_free, wrap_yaw
from bayesdock.priors import PlanePriors
from bayesdock.runtime import configure

__all__ = ["EMResult", "EMSelection", "fit_em", "select_k", "ConvergenceWarning", "log_prior", "junk_params",
           "split_starts",
           "exp_neg_block"]

CHUNK = 2048  # points per parallel block (fixed: results independent of threads)
SUB = 128  # points per vectorised sub-block
NSTAT = 8  # N, sx, sy, sz, sxx, sxy, syy, szz
#: below this many chunks (of CHUNK points) the E-step runs on one thread: a
#: parallel launch costs more than it saves there, and far more on a busy machine
PARALLEL_MIN_CHUNKS = 8
#: most threads that screen EM starts at once (on data small enough for the serial E-step)
SCREEN_THREADS = 8


class ConvergenceWarning(UserWarning):
    """EM stopped at its iteration limit before reaching the tolerance."""


# ----------------------------------------------------------------------------
# compiled kernels
# ----------------------------------------------------------------------------

_LOG2E = 1.4426950408889634
_LN2_HI = 0.6931471803691238
_LN2_LO = 1.9082149292705877e-10


@njit
def exp_neg_block(buf, ibuf, n):
    """In place ``buf[:n] = exp(buf[:n])`` for arguments <= 0 (vectorisable).

    ``ibuf`` is an int64 scratch array of length >= n whose memory is *not*
    ``buf``.  Arguments below -600 are treated as -600 (exp(-600) ~ 3e-261): far
    below anything that changes a responsibility, and it keeps the arithmetic out
    of subnormal numbers, which are two orders of magnitude slower.
    """
    for i in range(n):
        x = buf[i]
        x = x if x > -600.0 else -600.0  # keeps results and products away from subnormals (slow)
        t = math.floor(x * _LOG2E + 0.5)
        f = x - t * _LN2_HI - t * _LN2_LO
        # exp(f) on |f| <= ln2/2 by a degree-13 Taylor polynomial (Horner)
        p = 1.6059043836821613e-10
        p = p * f + 2.08767569878681e-09
        p = p * f + 2.505210838544172e-08
        p = p * f + 2.755731922398589e-07
        p = p * f + 2.7557319223985893e-06
        p = p * f + 2.48015873015873e-05
        p = p * f + 0.0001984126984126984
        p = p * f + 0.001388888888888889
        p = p * f + 0.008333333333333333
        p = p * f + 0.041666666666666664
        p = p * f + 0.16666666666666666
        p = p * f + 0.5
        p = p * f + 1.0
        p = p * f + 1.0
        buf[i] = p
        ibuf[i] = (np.int64(t) + 1023) << 52
    scale = ibuf.view(np.float64)
    for i in range(n):
        buf[i] *= scale[i]


@njit
def _estep_chunk(c, xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, ref, stats, ll):
    """One fixed block of CHUNK points of the fused E-step (see :func:`_estep_stats`)."""
    n = xs.shape[0]
    k1 = logc.shape[0]
    lo = c * 2048
    hi = min(n, lo + 2048)
    acc = np.zeros((k1, 8))
    buf = np.empty((k1, 128))
    flat = np.empty(k1 * 128)
    ibuf = np.empty(k1 * 128, dtype=np.int64)
    mx = np.empty(128)
    tot = np.empty(128)
    llc = 0.0
    for s0 in range(lo, hi, 128):
        m = min(128, hi - s0)
        # junk
        for i in range(m):
            dx = xs[s0 + i] - jm[0]
            dy = ys[s0 + i] - jm[1]
            dz = zs[s0 + i] - jm[2]
            v = logc[0] - 0.5 * (dx * dx * jinv[0] + dy * dy * jinv[1] + dz * dz * jinv[2])
            buf[0, i] = v
            mx[i] = v
        for j in range(1, k1):
            mxj = mu[j - 1, 0]
            myj = mu[j - 1, 1]
            mzj = mu[j - 1, 2]
            c0 = cs[j - 1]
            s1 = sn[j - 1]
            ia = inv_a[j - 1]
            ib = inv_b[j - 1]
            gj = g1[j - 1]
            lcj = logc[j]
            for i in range(m):
                ux = xs[s0 + i] - mxj
                uy = ys[s0 + i] - myj
                uz = zs[s0 + i] - mzj
                un = c0 * uy - s1 * ux
                v = lcj - 0.5 * ((ux * ux + uy * uy + gj * un * un) * ia + uz * uz * ib)
                buf[j, i] = v
                mx[i] = max(mx[i], v)
        for j in range(k1):
            for i in range(m):
                flat[j * m + i] = buf[j, i] - mx[i]
        exp_neg_block(flat, ibuf, k1 * m)
        for i in range(m):
            tot[i] = 0.0
        for j in range(k1):
            for i in range(m):
                tot[i] += flat[j * m + i]
        for i in range(m):
            llc += mx[i] + math.log(tot[i])
            tot[i] = 1.0 / tot[i]
        for j in range(k1):
            rx = ref[j, 0]
            ry = ref[j, 1]
            rz = ref[j, 2]
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            a3 = 0.0
            a4 = 0.0
            a5 = 0.0
            a6 = 0.0
            a7 = 0.0
            for i in range(m):
                h = flat[j * m + i] * tot[i]
                ux = xs[s0 + i] - rx
                uy = ys[s0 + i] - ry
                uz = zs[s0 + i] - rz
                hx = h * ux
                hy = h * uy
                a0 += h
                a1 += hx
                a2 += hy
                a3 += h * uz
                a4 += hx * ux
                a5 += hx * uy
                a6 += hy * uy
                a7 += h * uz * uz
            acc[j, 0] += a0
            acc[j, 1] += a1
            acc[j, 2] += a2
            acc[j, 3] += a3
            acc[j, 4] += a4
            acc[j, 5] += a5
            acc[j, 6] += a6
            acc[j, 7] += a7
    for j in range(k1):
        for q in range(8):
            stats[c, j, q] = acc[j, q]
    ll[c] = llc


@pjit
def _estep_stats(xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, ref, stats, ll):
    """Fused E-step: log likelihood and per-component sufficient statistics.

    Parameters
    ----------
    xs, ys, zs : ndarray of shape (N,)
        Point coordinates (structure of arrays).
    mu : ndarray of shape (K, 3)
    cs, sn, inv_a, inv_b : ndarray of shape (K,)
        cos and sin of yaw, 1/a, 1/b.
    logc : ndarray of shape (K + 1,)
        log weight + log normaliser; index 0 is the junk component.
    g1 : ndarray of shape (K,)
        ``a/t - 1`` per component, t its variance across the plane (the
        fixed family's t = gamma a makes it ``1/gamma - 1`` for all).
    jm, jinv : ndarray of shape (3,)
        Junk mean and inverse variances (diagonal).
    ref : ndarray of shape (K + 1, 3)
        Reference points for the moments (index 0 unused).
    stats : ndarray of shape (n_chunks, K + 1, NSTAT)
        Out: partial sums per chunk.
    ll : ndarray of shape (n_chunks,)
        Out: log likelihood per chunk.
    """
    for c in prange(stats.shape[0]):
        _estep_chunk(c, xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, ref, stats, ll)


@njit
def _estep_stats_serial(xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, ref, stats, ll):
    """:func:`_estep_stats` on one thread (small scans: no parallel launch cost)."""
    for c in range(stats.shape[0]):
        _estep_chunk(c, xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, ref, stats, ll)


@pjit
def _log_resp(xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, out):
    """Log responsibilities (N, K+1), column 0 the junk; normalised per row."""
    n = xs.shape[0]
    k1 = logc.shape[0]
    for i in prange(n):
        dx = xs[i] - jm[0]
        dy = ys[i] - jm[1]
        dz = zs[i] - jm[2]
        m = logc[0] - 0.5 * (dx * dx * jinv[0] + dy * dy * jinv[1] + dz * dz * jinv[2])
        out[i, 0] = m
        for j in range(1, k1):
            ux = xs[i] - mu[j - 1, 0]
            uy = ys[i] - mu[j - 1, 1]
            uz = zs[i] - mu[j - 1, 2]
            un = cs[j - 1] * uy - sn[j - 1] * ux
            v = logc[j] - 0.5 * ((ux * ux + uy * uy + g1[j - 1] * un * un) * inv_a[j - 1] + uz * uz * inv_b[j - 1])
            out[i, j] = v
            m = max(m, v)
        s = 0.0
        for j in range(k1):
            s += math.exp(out[i, j] - m)
        lse = m + math.log(s)
        for j in range(k1):
            out[i, j] -= lse


@njit
def _ft_chunk_moments(c, xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, mom):
    """Pass 1 of :func:`_free_thickness`: per component sum h, sum h (u.d)^2, sum h (u.n)^2 of one block."""
    n = xs.shape[0]
    k1 = logc.shape[0]
    lo = c * 2048
    hi = min(n, lo + 2048)
    acc = np.zeros((k1, 3))
    v = np.empty(k1)
    for i in range(lo, hi):
        x, y, z = xs[i], ys[i], zs[i]
        dx = x - jm[0]
        dy = y - jm[1]
        dz = z - jm[2]
        m = logc[0] - 0.5 * (dx * dx * jinv[0] + dy * dy * jinv[1] + dz * dz * jinv[2])
        v[0] = m
        for j in range(1, k1):
            ux = x - mu[j - 1, 0]
            uy = y - mu[j - 1, 1]
            uz = z - mu[j - 1, 2]
            un = cs[j - 1] * uy - sn[j - 1] * ux
            q = logc[j] - 0.5 * ((ux * ux + uy * uy + g1[j - 1] * un * un) * inv_a[j - 1] + uz * uz * inv_b[j - 1])
            v[j] = q
            m = max(m, q)
        s = 0.0
        for j in range(k1):
            v[j] = math.exp(v[j] - m)
            s += v[j]
        s = 1.0 / s
        for j in range(1, k1):
            h = v[j] * s
            ux = x - mu[j - 1, 0]
            uy = y - mu[j - 1, 1]
            ud = cs[j - 1] * ux + sn[j - 1] * uy
            un = cs[j - 1] * uy - sn[j - 1] * ux
            acc[j, 0] += h
            acc[j, 1] += h * ud * ud
            acc[j, 2] += h * un * un
    for j in range(k1):
        for q in range(3):
            mom[c, j, q] = acc[j, q]


@njit
def _ft_chunk_loglik(c, xs, ys, zs, mu, cs, sn, jm, jinv, lc_free, inv_ad, inv_t, inv_b, ll):
    """Pass 2 of :func:`_free_thickness`: the free-thickness log likelihood of one block."""
    n = xs.shape[0]
    k1 = lc_free.shape[0]
    lo = c * 2048
    hi = min(n, lo + 2048)
    v = np.empty(k1)
    tot = 0.0
    for i in range(lo, hi):
        x, y, z = xs[i], ys[i], zs[i]
        dx = x - jm[0]
        dy = y - jm[1]
        dz = z - jm[2]
        m = lc_free[0] - 0.5 * (dx * dx * jinv[0] + dy * dy * jinv[1] + dz * dz * jinv[2])
        v[0] = m
        for j in range(1, k1):
            ux = x - mu[j - 1, 0]
            uy = y - mu[j - 1, 1]
            uz = z - mu[j - 1, 2]
            ud = cs[j - 1] * ux + sn[j - 1] * uy
            un = cs[j - 1] * uy - sn[j - 1] * ux
            q = lc_free[j] - 0.5 * (ud * ud * inv_ad[j - 1] + un * un * inv_t[j - 1] + uz * uz * inv_b[j - 1])
            v[j] = q
            m = max(m, q)
        s = 0.0
        for j in range(k1):
            s += math.exp(v[j] - m)
        tot += m + math.log(s)
    ll[c] = tot


@pjit
def _ft_moments_par(xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, mom):
    for c in prange(mom.shape[0]):
        _ft_chunk_moments(c, xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, mom)


@njit
def _ft_moments_serial(xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, mom):
    for c in range(mom.shape[0]):
        _ft_chunk_moments(c, xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv, mom)


@pjit
def _ft_loglik_par(xs, ys, zs, mu, cs, sn, jm, jinv, lc_free, inv_ad, inv_t, inv_b, ll):
    for c in prange(ll.shape[0]):
        _ft_chunk_loglik(c, xs, ys, zs, mu, cs, sn, jm, jinv, lc_free, inv_ad, inv_t, inv_b, ll)


@njit
def _ft_loglik_serial(xs, ys, zs, mu, cs, sn, jm, jinv, lc_free, inv_ad, inv_t, inv_b, ll):
    for c in range(ll.shape[0]):
        _ft_chunk_loglik(c, xs, ys, zs, mu, cs, sn, jm, jinv, lc_free, inv_ad, inv_t, inv_b, ll)


@njit
def _prep(mu, theta, a, b, t, free, w_all, gamma, jvar, cs, sn, inv_a, inv_b, g1, logc, jinv, ref):
    """:func:`_kernel_args` in place (arrays of a :class:`_Workspace`), and the moments' reference points.

    ``free``: the thickness ``t`` is each component's own; otherwise t = gamma a.
    """
    k = a.shape[0]
    l2pi = 1.8378770664093453
    logc[0] = math.log(w_all[0]) - 0.5 * (3.0 * l2pi + (math.log(jvar[0]) + math.log(jvar[1]) + math.log(jvar[2])))
    for d in range(3):
        jinv[d] = 1.0 / jvar[d]
    lg = math.log(gamma)
    for j in range(k):
        cs[j] = math.cos(theta[j])
        sn[j] = math.sin(theta[j])
        inv_a[j] = 1.0 / a[j]
        inv_b[j] = 1.0 / b[j]
        if free:
            g1[j] = a[j] / t[j] - 1.0
            logc[j + 1] = math.log(w_all[j + 1]) - 0.5 * (3.0 * l2pi + math.log(a[j]) + math.log(t[j])
                                                          + math.log(b[j]))
        else:
            g1[j] = 1.0 / gamma - 1.0
            logc[j + 1] = math.log(w_all[j + 1]) - 0.5 * (3.0 * l2pi + lg + 2.0 * math.log(a[j]) + math.log(b[j]))
        for d in range(3):
            ref[j + 1, d] = mu[j, d]


@njit
def _log_prior_terms(mu, theta, a, b, t, free, w_all, alpha, sa, ba, sb, bb, st, bt, kappa):
    """The parameter-dependent terms of :func:`log_prior` (its constants are :func:`_log_prior_const`)."""
    lp = 0.0
    if alpha != 1.0:
        for j in range(w_all.shape[0]):
            lp += (alpha - 1.0) * math.log(w_all[j])
    for j in range(a.shape[0]):
        lp -= (sa + 1.0) * math.log(a[j]) + ba / a[j]
        lp -= (sb + 1.0) * math.log(b[j]) + bb / b[j]
        if free:
            lp -= (st + 1.0) * math.log(t[j]) + bt / t[j]
        if kappa > 0.0:
            lp += kappa * math.cos(2.0 * (theta[j] - _vis_yaw(mu[j, 0], mu[j, 1])))
    return lp


@njit
def _vis_yaw(mx, my):
    # yaw of the plane perpendicular to the bearing of (mx, my)
    return math.atan2(my, mx) + 0.5 * math.pi


@njit
def _log_ig(x, shape, scale):
    return shape * math.log(scale) - math.lgamma(shape) - (shape + 1.0) * math.log(x) - scale / x


@njit
def _mstep(stats_tot, ref, mu, theta, a, b, t, free, w, gamma, alpha, sa, a_bar, a_crit, sb, b_bar, b_crit,
           st_, t_bar, t_crit, kappa):
    """Conditional M-steps in place (weights, means, yaw, a, [t,] b); see module doc.

    ``free``: t is a parameter with the IG(st_, st_ t_bar) prior truncated at
    ``t_crit`` (``docs/derivations.md`` §1b); otherwise t = gamma a.
    """
    k = mu.shape[0]
    g1f = 1.0 / gamma - 1.0
    ntot = 0.0
    for j in range(k + 1):
        ntot += stats_tot[j, 0]
    # weights (index 0 = junk), Dirichlet(alpha) with alpha >= 1
    den = ntot + (k + 1) * (alpha - 1.0)
    for j in range(k + 1):
        w[j] = (stats_tot[j, 0] + alpha - 1.0) / den
    for j in range(k):
        st = stats_tot[j + 1]
        nj = st[0]
        if nj < 1e-10:
            continue  # no data: keep the component where it is
        rx, ry, rz = ref[j + 1, 0], ref[j + 1, 1], ref[j + 1, 2]
        # (u.d^2 + g1 u.n^2) / a = u.d^2 / a + u.n^2 / t: the same forms serve both families
        g1 = a[j] / t[j] - 1.0 if free else g1f
        # --- mean: weighted mean, backtracked if the visibility prior loses
        cx = rx + st[1] / nj
        cy = ry + st[2] / nj
        cz = rz + st[3] / nj
        ox, oy, oz = mu[j, 0], mu[j, 1], mu[j, 2]
        if kappa > 0.0:
            c0 = math.cos(theta[j])
            s0 = math.sin(theta[j])
            ia = 1.0 / a[j]
            ib = 1.0 / b[j]
            # Q(mu) = -N/2 (mu - c)' Sigma^-1 (mu - c) + kappa cos 2(theta - phi(mu))
            dx, dy, dz = ox - cx, oy - cy, oz - cz
            dn = c0 * dy - s0 * dx
            q_old = -0.5 * nj * ((dx * dx + dy * dy + g1 * dn * dn) * ia + dz * dz * ib) + kappa * math.cos(
                2.0 * (theta[j] - _vis_yaw(ox, oy))
            )
            step = 1.0
            nx, ny, nz = cx, cy, cz
            for _ in range(30):
                nx = ox + step * (cx - ox)
                ny = oy + step * (cy - oy)
                nz = oz + step * (cz - oz)
                dx, dy, dz = nx - cx, ny - cy, nz - cz
                dn = c0 * dy - s0 * dx
                q_new = -0.5 * nj * ((dx * dx + dy * dy + g1 * dn * dn) * ia + dz * dz * ib) + kappa * math.cos(
                    2.0 * (theta[j] - _vis_yaw(nx, ny))
                )
                if q_new >= q_old:
                    break
                step *= 0.5
            else:
                nx, ny, nz = ox, oy, oz
            mu[j, 0], mu[j, 1], mu[j, 2] = nx, ny, nz
        else:
            mu[j, 0], mu[j, 1], mu[j, 2] = cx, cy, cz
        # centred (total) scatter about the new mean: S = sum h (u - d)(u - d)'
        ddx = mu[j, 0] - rx
        ddy = mu[j, 1] - ry
        ddz = mu[j, 2] - rz
        sxx = st[4] - 2.0 * ddx * st[1] + nj * ddx * ddx
        sxy = st[5] - ddx * st[2] - ddy * st[1] + nj * ddx * ddy
        syy = st[6] - 2.0 * ddy * st[2] + nj * ddy * ddy
        szz = st[7] - 2.0 * ddz * st[3] + nj * ddz * ddz
        sxx = max(sxx, 0.0)
        syy = max(syy, 0.0)
        szz = max(szz, 0.0)
        # --- yaw: maximise c * [(Sxx - Syy)/2 cos 2t + Sxy sin 2t] + kappa cos 2(t - phi)
        cc = g1 / (2.0 * a[j])
        px = cc * 0.5 * (sxx - syy)
        py = cc * sxy
        if kappa > 0.0:
            phi = _vis_yaw(mu[j, 0], mu[j, 1])
            px += kappa * math.cos(2.0 * phi)
            py += kappa * math.sin(2.0 * phi)
        if px != 0.0 or py != 0.0:
            th = 0.5 * math.atan2(py, px)
            if th < 0.0:
                th += math.pi
            theta[j] = th
        c0 = math.cos(theta[j])
        s0 = math.sin(theta[j])
        nsn = sxx * s0 * s0 - 2.0 * sxy * s0 * c0 + syy * c0 * c0
        srho = sxx + syy + g1 * nsn
        # --- sizes (inverse-gamma priors, truncated below)
        if free:
            sdd = sxx * c0 * c0 + 2.0 * sxy * s0 * c0 + syy * s0 * s0
            a[j] = max(a_crit, (0.5 * max(sdd, 0.0) + sa * a_bar) / (0.5 * nj + sa + 1.0))
            t[j] = max(t_crit, (0.5 * max(nsn, 0.0) + st_ * t_bar) / (0.5 * nj + st_ + 1.0))
        else:
            a[j] = max(a_crit, (0.5 * srho + sa * a_bar) / (nj + sa + 1.0))
        b[j] = max(b_crit, (0.5 * szz + sb * b_bar) / (0.5 * nj + sb + 1.0))


# ----------------------------------------------------------------------------
# Python driver
# ----------------------------------------------------------------------------


@dataclass
class EMResult:
    """One MAP-EM fit with K object components (plus the junk component).

    Attributes
    ----------
    mu : ndarray of shape (K, 3)
    theta, a, b : ndarray of shape (K,)
        Yaw in [0, pi), sizes in m^2.
    weights : ndarray of shape (K,)
        Object component weights (the junk's is ``junk_weight``).
    log_lik, log_post : float
        At the returned parameters.
    history : ndarray of shape (n_iter + 1,)
        Log posterior at each iteration's parameters (non-decreasing).
    search_points : int
        0 when EM iterated on all ``n_points`` points.  Otherwise
        :func:`select_k` found this fit on its search subsample of that many
        points and did not refine it: ``log_lik``, ``log_post`` and the scores
        are still those of all the points, but ``history`` and ``n_iter`` are
        the subsample's.
    """

    mu: np.ndarray
    theta: np.ndarray
    a: np.ndarray
    b: np.ndarray
    weights: np.ndarray
    junk_weight: float
    junk_mean: np.ndarray
    junk_var: np.ndarray
    gamma: float
    log_lik: float
    log_post: float
    n_iter: int
    converged: bool
    history: np.ndarray
    priors: PlanePriors
    n_points: int
    n_init: int = 1
    best_init: int = 0
    all_log_post: list = field(default_factory=list)
    seconds: float = 0.0
    search_points: int = 0
    #: variance across the plane per component (m^2) in the free-thickness family; None in the
    #: paper's family (t = gamma a)
    t: np.ndarray | None = None

    @property
    def k(self) -> int:
        """Number of object components."""
        return int(self.mu.shape[0])

    @property
    def free(self) -> bool:
        """Whether the thickness is a free parameter of each component."""
        return self.t is not None

    @property
    def thickness(self) -> str:
        """``"free"`` (t is each component's own) or ``"fixed"`` (the paper's t = gamma a)."""
        return "free" if self.free else "fixed"

    @property
    def thickness_var(self) -> np.ndarray:
        """Variance across each plane (m^2): ``t``, or ``gamma a`` in the fixed family."""
        return np.asarray(self.t) if self.free else self.gamma * np.asarray(self.a)

    @property
    def n_params(self) -> int:
        """Free parameters: 3 mean + 3 shape (4 with a free thickness) + 1 weight per object component."""
        return (8 if self.free else 7) * self.k

    def bic(self) -> float:
        """Bayesian information criterion (lower is better)."""
        return -2.0 * self.log_lik + self.n_params * math.log(self.n_points)

    def free_thickness_log_lik(self, points, floor: float = 0.015**2) -> float:
        """Log likelihood of the fitted partition with each plane's thickness re-estimated.

        Same means, yaws, weights and vertical sizes; along the plane and
        across it the variances are the responsibility-weighted ML values
        (across: at least ``floor``, the sensor's range variance).  See
        :func:`select_k` for why this is the right likelihood for choosing K.
        """
        xs, ys, zs = _soa(points)
        w_all = np.concatenate([[self.junk_weight], self.weights])
        mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv = _kernel_args(self.mu, self.theta, self.a, self.b, w_all,
                                                                    self.gamma, self.junk_mean, self.junk_var,
                                                                    self.t if self.free else None)
        nchunks = max(1, -(-xs.shape[0] // CHUNK))
        par = nchunks >= PARALLEL_MIN_CHUNKS
        mom = np.empty((nchunks, self.k + 1, 3))
        (_ft_moments_par if par else _ft_moments_serial)(xs, ys, zs, mu, cs, sn, inv_a, inv_b, logc, g1, jm, jinv,
                                                         mom)
        mom = mom.sum(axis=0)[1:]  # chunk order: independent of the number of threads
        nj = np.maximum(mom[:, 0], 1e-12)
        t = np.maximum(floor, mom[:, 2] / nj)
        ad = np.maximum(self.priors.a_crit, mom[:, 1] / nj)
        lc = np.empty(self.k + 1)
        lc[0] = logc[0]
        lc[1:] = (np.log(np.maximum(self.weights, 1e-300))
                  - 0.5 * (3 * math.log(2 * math.pi) + np.log(ad) + np.log(t) + np.log(self.b)))
        ll = np.empty(nchunks)
        (_ft_loglik_par if par else _ft_loglik_serial)(xs, ys, zs, mu, cs, sn, jm, jinv, lc, 1.0 / ad, 1.0 / t,
                                                       inv_b, ll)
        return float(ll.sum())

    def fbic(self, points) -> float:
        """BIC under the free-thickness likelihood (8 parameters per component)."""
        return -2.0 * self.free_thickness_log_lik(points) + 8 * self.k * math.log(self.n_points)

    def log_responsibilities(self, points) -> np.ndarray:
        """Log responsibilities, ndarray of shape (N, K + 1); column 0 is the junk."""
        xs, ys, zs = _soa(points)
        args = _kernel_args(self.mu, self.theta, self.a, self.b,
                            np.concatenate([[self.junk_weight], self.weights]),
                            self.gamma, self.junk_mean, self.junk_var, self.t if self.free else None)
        out = np.empty((xs.shape[0], self.k + 1))
        _log_resp(xs, ys, zs, args[0], args[1], args[2], args[3], args[4], args[5], args[6], args[7], args[8], out)
        return out

    def labels(self, points) -> np.ndarray:
        """Most responsible component per point: 0..K-1, or -1 for the junk."""
        return np.argmax(self.log_responsibilities(points), axis=1) - 1

    def components(self) -> list[dict]:
        """Components as dictionaries (mean, yaw, a, b, weight; and t when the thickness is free)."""
        out = []
        for j in range(self.k):
            c = {"mean": [float(v) for v in self.mu[j]], "yaw": float(self.theta[j]),
                 "a": float(self.a[j]), "b": float(self.b[j]), "weight": float(self.weights[j])}
            if self.free:
                c["t"] = float(self.t[j])
            out.append(c)
        return out

    def start(self) -> tuple:
        """This fit as a full EM start ``(mu, theta, a, b, w_all, t)``."""
        return (self.mu, self.theta, self.a, self.b, np.concatenate([[self.junk_weight], self.weights]),
                self.thickness_var)


@dataclass
class EMSelection:
    """EM fits across a range of K and the one the criterion picks."""

    fits: dict
    scores: dict
    criterion: str
    best_k: int
    #: points the search over K ran on (the input's size when there was no subsample)
    search_points: int = 0
    #: the K whose fits were refined on all the points after a subsample search
    refined: tuple = ()

    @property
    def best(self) -> EMResult:
        """The selected fit."""
        return self.fits[self.best_k]


def _soa(points):
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {X.shape}")
    return (np.ascontiguousarray(X[:, 0]), np.ascontiguousarray(X[:, 1]), np.ascontiguousarray(X[:, 2]))


def _kernel_args(mu, theta, a, b, w_all, gamma, jm, jvar, t=None):
    """The kernels' arguments (by :func:`_prep`); ``t`` (free thickness per component) or None (t = gamma a)."""
    f64 = np.float64
    mu = np.ascontiguousarray(mu, dtype=f64)
    a, b, theta = (np.ascontiguousarray(v, dtype=f64) for v in (a, b, theta))
    k = a.shape[0]
    cs, sn, inv_a, inv_b, g1 = (np.empty(k) for _ in range(5))
    logc, jinv = np.empty(k + 1), np.empty(3)
    free = t is not None
    _prep(mu, theta, a, b, np.ascontiguousarray(t, dtype=f64) if free else a, free,
          np.ascontiguousarray(w_all, dtype=f64), gamma, np.ascontiguousarray(jvar, dtype=f64), cs, sn, inv_a,
          inv_b, g1, logc, jinv, np.zeros((k + 1, 3)))
    return mu, cs, sn, inv_a, inv_b, logc, g1, np.ascontiguousarray(jm, dtype=f64), jinv


def log_prior(mu, theta, a, b, w_all, priors: PlanePriors, t=None) -> float:
    """Log prior density of the MAP-EM model (up to the truncation constants).

    Dirichlet(alpha) on all K + 1 weights, truncated IG on a and b (and on
    the thickness t when it is free: ``t`` not None), the visibility prior
    on each yaw; the means' flat prior is a constant.
    """
    p = priors
    w_all = np.asarray(w_all)
    a = np.asarray(a)
    b = np.asarray(b)
    kk = len(w_all)
    lp = math.lgamma(kk * p.alpha) - kk * math.lgamma(p.alpha)
    if p.alpha != 1.0:
        lp += (p.alpha - 1.0) * float(np.sum(np.log(w_all)))
    sa, sb = p.a_shape, p.b_shape
    ba, bb = sa * p.a_expected, sb * p.b_expected
    lp += float(np.sum(sa * math.log(ba) - math.lgamma(sa) - (sa + 1.0) * np.log(a) - ba / a))
    lp += float(np.sum(sb * math.log(bb) - math.lgamma(sb) - (sb + 1.0) * np.log(b) - bb / b))
    if t is not None:
        t = np.asarray(t)
        st, bt = p.t_shape, p.t_shape * p.t_expected
        lp += float(np.sum(st * math.log(bt) - math.lgamma(st) - (st + 1.0) * np.log(t) - bt / t))
    if p.kappa_vis > 0:
        phi = np.arctan2(mu[:, 1], mu[:, 0]) + 0.5 * math.pi
        lp += float(np.sum(p.kappa_vis * np.cos(2.0 * (theta - phi)))) - len(a) * _log_vm_norm(p.kappa_vis)
    return lp


def _log_prior_const(k: int, priors: PlanePriors, free: bool = False) -> float:
    """The terms of :func:`log_prior` that depend on K only."""
    p = priors
    kk = k + 1
    sa, sb = p.a_shape, p.b_shape
    ba, bb = sa * p.a_expected, sb * p.b_expected
    c = math.lgamma(kk * p.alpha) - kk * math.lgamma(p.alpha)
    c += k * (sa * math.log(ba) - math.lgamma(sa)) + k * (sb * math.log(bb) - math.lgamma(sb))
    if free:
        st = p.t_shape
        c += k * (st * math.log(st * p.t_expected) - math.lgamma(st))
    if p.kappa_vis > 0:
        c -= k * _log_vm_norm(p.kappa_vis)
    return c


def _log_vm_norm(kappa: float) -> float:
    """log(pi I0(kappa)): normaliser of the visibility prior on [0, pi)."""
    from scipy.special import i0e

    return math.log(math.pi) + math.log(float(i0e(kappa))) + kappa


class _Workspace:
    """Arrays reused across EM iterations for one data set."""

    def __init__(self, points, k):
        self._points(*_soa(points))
        self._scratch(k)

    def _points(self, xs, ys, zs):
        self.xs, self.ys, self.zs = xs, ys, zs
        self.n = self.xs.shape[0]
        self.nchunks = max(1, -(-self.n // CHUNK))
        self.kern = _estep_stats if self.nchunks >= PARALLEL_MIN_CHUNKS else _estep_stats_serial

    def _scratch(self, k):
        self.k = k
        self.stats = np.empty((self.nchunks, k + 1, NSTAT))
        self.ll = np.empty(self.nchunks)
        self.ref = np.zeros((k + 1, 3))
        self.cs, self.sn, self.inv_a, self.inv_b, self.g1 = (np.empty(k) for _ in range(5))
        self.logc = np.empty(k + 1)
        self.jinv = np.empty(3)

    def twin(self) -> "_Workspace":
        """A workspace over the same points (shared, read-only) with scratch arrays of its own."""
        new = object.__new__(_Workspace)
        new._points(self.xs, self.ys, self.zs)
        new._scratch(self.k)
        return new

    def estep(self, mu, theta, a, b, w_all, gamma, jm, jvar, t=None):
        """Log likelihood and the summed sufficient statistics (K + 1, NSTAT) at these parameters.

        ``t``: the free thickness per component (None: the fixed family, t = gamma a).
        """
        free = t is not None
        _prep(mu, theta, a, b, t if free else a, free, w_all, gamma, jvar, self.cs, self.sn, self.inv_a,
              self.inv_b, self.g1, self.logc, self.jinv, self.ref)
        self.kern(self.xs, self.ys, self.zs, mu, self.cs, self.sn, self.inv_a, self.inv_b, self.logc,
                  self.g1, jm, self.jinv, self.ref, self.stats, self.ll)
        return float(self.ll.sum()), self.stats.sum(axis=0)


def junk_params(points, priors):
    """The Gaussian family's junk: the points' mean and ``junk_scale`` times their variance per
    axis (at least 10 cm sd per axis)."""
    X = np.asarray(points)
    jm = X.mean(axis=0)
    var = X.var(axis=0)
    # never thinner than 10 cm per axis, so flat scenes keep a proper junk
    jvar = priors.junk_scale * np.maximum(var, 0.01)
    return jm, jvar


def _validate(points, k):
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise InputError("points contain NaN or inf")
    if k < 1:
        raise InputError(f"the number of components must be >= 1, got {k}")
    if X.shape[0] < 2 * k:
        raise InputError(f"{X.shape[0]} points are too few for {k} components (need at least {2 * k})")
    if np.all(np.ptp(X, axis=0) == 0):
        raise InputError("all points are identical")
    return np.ascontiguousarray(X)


def _random_init(rng, X, k, priors):
    n = X.shape[0]
    idx = rng.choice(n, size=k, replace=False)
    mu = X[idx].copy()
    theta = rng.uniform(0.0, math.pi, size=k)
    # large covariances: the spread of the whole scan (paper §2.1)
    hv = max(float(X[:, 0].var() + X[:, 1].var()) / 2.0, priors.a_crit)
    zv = max(float(X[:, 2].var()), priors.b_crit)
    a = np.full(k, hv)
    b = np.full(k, max(zv, priors.b_expected))
    w0 = priors.junk_weight_init
    w_all = np.concatenate([[w0], np.full(k, (1.0 - w0) / k)])
    return mu, theta, a, b, w_all


def _two_means(P, iters: int = 10):
    """Lloyd's 2-means on the horizontal coordinates, started at the two extremes along the main axis."""
    xy = P[:, :2]
    c = xy.mean(axis=0)
    w, V = np.linalg.eigh(np.cov(xy.T, bias=True))
    t = (xy - c) @ V[:, -1]
    cent = np.array([xy[np.argmin(t)], xy[np.argmax(t)]])
    lab = np.zeros(len(P), dtype=bool)
    for _ in range(iters):
        lab = np.sum((xy - cent[1]) ** 2, axis=1) < np.sum((xy - cent[0]) ** 2, axis=1)
        if lab.all() or not lab.any():
            break
        cent = np.array([xy[~lab].mean(axis=0), xy[lab].mean(axis=0)])
    return lab


def split_starts(fit: "EMResult", X, max_children: int, only=None):
    """Starts for K+1 components: each of the heaviest components cut in two.

    The points a component is most responsible for are cut three ways: at the
    median along its in-plane direction; by the side of the fitted plane they
    lie on (the short leg of an L); and by 2-means in the horizontal plane
    (two faces of a box at a corner).  Each part gets its own mean and plane
    fit.  This is how EM escapes the paper's Figure-3 optimum (one component
    over two faces of a box, or a box and part of a wall).
    """
    lab = fit.labels(X)
    order = np.argsort(-fit.weights)[:max_children] if only is None else [int(j) for j in only]
    starts = []
    p = fit.priors
    k1 = fit.k + 1
    w0 = p.junk_weight_init
    w_all = np.concatenate([[w0], np.full(k1, (1 - w0) / k1)])
    for j in order:
        P = X[lab == j]
        if P.shape[0] < 8:
            continue
        c0, s0 = math.cos(fit.theta[j]), math.sin(fit.theta[j])
        u = P[:, :2] - fit.mu[j, :2]
        t = u @ np.array([c0, s0])
        r = u @ np.array([-s0, c0])
        cuts = [t > np.median(t), r > 0, _two_means(P)]
        for cut in cuts:
            halves = [P[~cut], P[cut]]
            if min(h.shape[0] for h in halves) < 4:
                continue
            mu = [np.delete(fit.mu, j, axis=0)]
            th, aa, bb = [np.delete(fit.theta, j)], [np.delete(fit.a, j)], [np.delete(fit.b, j)]
            tt = [np.delete(fit.thickness_var, j)]
            for h in halves:
                c = np.cov(h.T, bias=True)
                t_, a_, b_ = plane_from_scatter(c[0, 0], c[0, 1], c[1, 1], c[2, 2], p.gamma)
                # a free family's start thickness: the half's scatter across its plane, at least t_expected
                # (its a stays the fixed family's, wider than d'Sd: EM's first M-step sets it)
                tt.append([max(plane_from_scatter_free(c[0, 0], c[0, 1], c[1, 1], c[2, 2])[2], p.t_expected)])
                mu.append(h.mean(axis=0)[None])
                th.append([t_])
                aa.append([max(a_, p.a_crit)])
                bb.append([max(b_, p.b_crit)])
            starts.append((np.vstack(mu), np.concatenate(th), np.concatenate(aa), np.concatenate(bb), w_all,
                           np.concatenate(tt)))
    return starts


def _run_em(ws, X, init, priors, jm, jvar, max_iter, tol, free=False):
    """EM from one start ``(mu, theta, a, b, w_all[, t])`` (a start without t begins at t = gamma a)."""
    mu, theta, a, b, w_all = (np.array(v, dtype=np.float64, copy=True) for v in init[:5])
    p = priors
    if free:
        t = (np.array(init[5], dtype=np.float64, copy=True) if len(init) > 5 and init[5] is not None
             else p.gamma * a)
        t = np.maximum(t, p.t_crit)
    else:
        t = a  # not a parameter (t = gamma a); only fills the kernels' argument, never read
    hist = []
    converged = False
    ll = -np.inf
    lp_prev = -np.inf
    lp0 = _log_prior_const(len(a), p, free)
    sa, sb, stt = p.a_shape, p.b_shape, p.t_shape
    ba, bb, bt = sa * p.a_expected, sb * p.b_expected, stt * p.t_expected
    for it in range(max_iter + 1):
        ll, st = ws.estep(mu, theta, a, b, w_all, p.gamma, jm, jvar, t if free else None)
        lp = ll + lp0 + _log_prior_terms(mu, theta, a, b, t, free, w_all, p.alpha, sa, ba, sb, bb, stt, bt,
                                         p.kappa_vis)
        hist.append(lp)
        if it > 0 and (lp - lp_prev) <= tol * ws.n:
            converged = True
            break
        if it == max_iter:
            break
        lp_prev = lp
        _mstep(st, ws.ref, mu, theta, a, b, t, free, w_all, p.gamma, p.alpha, p.a_shape, p.a_expected, p.a_crit,
               p.b_shape, p.b_expected, p.b_crit, p.t_shape, p.t_expected, p.t_crit, p.kappa_vis)
    return mu, theta, a, b, (t if free else None), w_all, ll, hist[-1], np.array(hist), converged, len(hist) - 1


def fit_em(points, k: int, priors: PlanePriors | None = None, *, n_init: int = 10, max_iter: int = 300,
           tol: float = 1e-6, seed=0, init=None, threads: int | None = None, warn: bool = True,
           extra_starts=None, score=None, screen_iter: int | None = 60, junk=None,
           thickness: str = "fixed") -> EMResult:
    """Fit the plane mixture by MAP-EM with random restarts.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    k : int
        Number of object components (the junk component is extra).
    priors : PlanePriors, optional
    n_init : int
        Random starts (means at distinct random data points, large
        covariances); the fit with the highest log posterior is kept.
    max_iter : int
        Iteration limit per start.
    tol : float
        Stop when the log posterior gains less than ``tol * N`` in an iteration.
    seed : int or numpy.random.Generator
    init : tuple, optional
        ``(mu (K,3), theta (K,), a (K,), b (K,)[, t (K,)])`` to start from (in
        addition to ``n_init - 1`` random starts), e.g. the previous scan's fit
        moved by odometry.
    threads : int, optional
        Numba threads (results do not depend on it).
    extra_starts : list of tuple, optional
        Further full starts ``(mu, theta, a, b, w_all[, t])`` (``w_all`` with
        the junk's weight first), e.g. from :func:`split_starts`.
    score : callable, optional
        ``score(EMResult) -> float``, higher is better, to choose among the
        starts' fits (default: the log posterior).
    screen_iter : int or None
        With several starts, each runs this many iterations and only the
        best continues to convergence (None: every start runs to the end).
    junk : tuple, optional
        ``(mean (3,), var (3,))`` of the junk component (default: from
        ``points``, see ``docs/derivations.md`` §2); :func:`select_k` passes
        the full scan's when it searches on a subsample.
    thickness : {"fixed", "free"}
        ``"fixed"``: the paper's family, variance gamma a across the plane;
        ``"free"``: each component's own thickness t with a truncated
        inverse-gamma prior (``priors.t_expected``, ``t_shape``, ``t_crit``;
        ``docs/derivations.md`` §1b), so a long wall is one thin component.

    Returns
    -------
    EMResult
    """
    configure()
    t0 = time.perf_counter()
    if thickness not in ("fixed", "free"):
        raise InputError(f"unknown thickness {thickness!r} (use fixed or free)")
    priors = priors or PlanePriors()
    if priors.alpha < 1.0:
        raise InputError(f"MAP-EM needs alpha >= 1 (got {priors.alpha}); use the RJ sampler for alpha < 1")
    X = _validate(points, k)
    set_threads(threads)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    jm, jvar = junk_params(X, priors) if junk is None else (np.asarray(junk[0], float), np.asarray(junk[1], float))
    ws = _Workspace(X, k)
    starts = []
    if init is not None:
        mu0, th0, a0, b0 = (np.asarray(v, dtype=np.float64) for v in init[:4])
        if mu0.shape != (k, 3):
            raise InputError(f"init means must have shape ({k}, 3), got {mu0.shape}")
        w0 = priors.junk_weight_init
        t0_ = None if len(init) < 5 or init[4] is None else np.asarray(init[4], dtype=np.float64)
        starts.append((mu0, th0, np.maximum(a0, priors.a_crit), np.maximum(b0, priors.b_crit),
                       np.concatenate([[w0], np.full(k, (1 - w0) / k)]), t0_))
    while len(starts) < max(1, n_init):
        starts.append(_random_init(rng, X, k, priors))
    starts.extend(extra_starts or [])
    best = _best_of_starts(ws, X, starts, priors, jm, jvar, max_iter, tol, screen_iter, score,
                           thickness == "free")
    if warn and not best.converged:
        warnings.warn(f"EM did not converge in {max_iter} iterations (K={k}); raise max_iter or tol",
                      ConvergenceWarning, stacklevel=2)
    best.seconds = time.perf_counter() - t0
    return best


def _best_of_starts(ws, X, starts, priors, jm, jvar, max_iter, tol, screen_iter, score, free=False) -> EMResult:
    """Screen ``starts`` and run the best to convergence (the body of :func:`fit_em`)."""

    def as_result(out):
        return _as_result(out, X, priors, jm, jvar, free)

    # Every start runs `screen_iter` iterations; the best of them (by `score`)
    # is then run to convergence.  Short runs rank starts almost as well as
    # full ones (the ranking is settled once the components have found their
    # planes) at a fraction of the cost.
    short = max_iter if (screen_iter is None or len(starts) == 1) else min(screen_iter, max_iter)
    best, best_score, bi, best_out = None, -np.inf, 0, None
    all_lp = []
    for s_i, out in enumerate(_screen(ws, X, starts, priors, jm, jvar, short, tol, free)):
        res = as_result(out)
        all_lp.append(res.log_post)
        sc = res.log_post if score is None else score(res)
        if best is None or sc > best_score:
            best, best_score, bi, best_out = res, sc, s_i, out
    if not best.converged and short < max_iter:
        mu, theta, a, b, t, w_all, _, _, hist0, _, nit0 = best_out
        out = _run_em(ws, X, (mu, theta, a, b, w_all, t), priors, jm, jvar, max_iter - short, tol, free)
        best = as_result(out)
        best.history = np.concatenate([hist0[:-1], best.history])
        best.n_iter += nit0
    best.n_init, best.best_init, best.all_log_post = len(starts), bi, all_lp
    return best


def _screen(ws, X, starts, priors, jm, jvar, iters, tol, free):
    """``_run_em`` from every start, in start order; the runs share nothing, so on small data
    (the E-step's serial path) they go to a pool of threads (the compiled kernels release the
    GIL): thread w runs starts w, w + T, w + 2T, ... in its own workspace.  The outputs are
    those of the serial loop, bit for bit: each run is deterministic and independent of the
    others (``tests/unit/test_em.py``).
    """
    import numba

    workers = min(len(starts), numba.get_num_threads(), SCREEN_THREADS)
    if workers < 2 or ws.nchunks >= PARALLEL_MIN_CHUNKS:  # parallel kernels must not run concurrently
        return [_run_em(ws, X, st, priors, jm, jvar, iters, tol, free) for st in starts]
    from concurrent.futures import ThreadPoolExecutor

    out = [None] * len(starts)

    def run(w):
        wsw = ws if w == 0 else ws.twin()
        for i in range(w, len(starts), workers):
            out[i] = _run_em(wsw, X, starts[i], priors, jm, jvar, iters, tol, free)

    with ThreadPoolExecutor(max_workers=workers) as ex:
        list(ex.map(run, range(workers)))
    return out


def _as_result(out, X, priors, jm, jvar, free, **extra) -> EMResult:
    """An :class:`EMResult` from :func:`_run_em`'s output."""
    mu, theta, a, b, t, w_all, ll, lp, hist, conv, nit = out
    return EMResult(mu=mu, theta=wrap_yaw(theta), a=a, b=b, weights=w_all[1:].copy(),
                    junk_weight=float(w_all[0]), junk_mean=jm, junk_var=jvar, gamma=priors.gamma, log_lik=ll,
                    log_post=lp, n_iter=nit, converged=conv, history=hist, priors=priors, n_points=X.shape[0],
                    t=t, **extra)


#: :func:`select_k` searches over K on a fixed subsample of this many points when
#: the scan has more than twice as many (then refines the best K on all of them)
SEARCH_POINTS = 5000
#: how many K (best scores first) :func:`select_k` refines on all points after a subsample search
REFINE_K = 2
_SUBSAMPLE_SEED = 20240607  # the search subsample depends on the data's size only, never on `seed`


def _search_subsample(n: int, m: int) -> np.ndarray:
    """Sorted indices of a fixed pseudo-random subset of ``m`` of ``n`` points.

    Random rather than strided: preprocessed scans come voxel-ordered, and every
    s-th voxel of a regular grid aliases with the grid.  Sorting keeps the
    scan's spatial order (the E-step's blocks stay local).
    """
    idx = np.random.default_rng(_SUBSAMPLE_SEED).choice(n, size=m, replace=False)
    idx.sort()
    return idx


def _on_points(fit: EMResult, X, search_points: int) -> EMResult:
    """``fit`` (found on a subsample) with its log likelihood and log posterior on all of ``X``."""
    w_all = np.concatenate([[fit.junk_weight], fit.weights])
    ws = _Workspace(X, fit.k)
    tf = fit.t if fit.free else None
    ll, _ = ws.estep(fit.mu, fit.theta, fit.a, fit.b, w_all, fit.gamma, fit.junk_mean, fit.junk_var, tf)
    lp = ll + log_prior(fit.mu, fit.theta, fit.a, fit.b, w_all, fit.priors, tf)
    return EMResult(mu=fit.mu, theta=fit.theta, a=fit.a, b=fit.b, weights=fit.weights, junk_weight=fit.junk_weight,
                    junk_mean=fit.junk_mean, junk_var=fit.junk_var, gamma=fit.gamma, log_lik=ll, log_post=lp,
                    n_iter=fit.n_iter, converged=fit.converged, history=fit.history, priors=fit.priors,
                    n_points=X.shape[0], n_init=fit.n_init, best_init=fit.best_init, all_log_post=fit.all_log_post,
                    seconds=fit.seconds, search_points=search_points, t=fit.t)


def _refine(fit: EMResult, X, S, prev: EMResult | None, extra, max_iter: int, tol: float, screen_iter,
            score) -> EMResult:
    """The fit for K on all of ``X`` after the search on the subsample ``S``.

    Candidates: the search's fit (``fit``), the ``extra`` starts and, when the
    refined fit for K - 1 (``prev``) is at hand, the cuts of its heaviest
    components (:func:`split_starts`, cut by its labels on all the points).
    With several, each runs ``screen_iter`` iterations on ``S`` and ``score``
    (on all the points) picks one; that one runs EM on all the points to
    convergence.
    """
    t0 = time.perf_counter()
    p = fit.priors
    starts = [fit.start()]
    starts += list(extra)
    if prev is not None and prev.k == fit.k - 1:
        starts += split_starts(prev, X, max_children=6)
    start, bi = starts[0], 0
    if len(starts) > 1:
        c = _best_of_starts(_Workspace(S, fit.k), S, starts, p, fit.junk_mean, fit.junk_var,
                            screen_iter or max_iter, tol, None, score, fit.free)
        start, bi = c.start(), c.best_init
    out = _run_em(_Workspace(X, fit.k), X, start, p, fit.junk_mean, fit.junk_var, max_iter, tol, fit.free)
    return _as_result(out, X, p, fit.junk_mean, fit.junk_var, fit.free, n_init=len(starts), best_init=bi,
                      seconds=fit.seconds + time.perf_counter() - t0)


def _previous_start(previous, priors):
    """A full start ``(mu, theta, a, b, w_all[, t])`` from ``select_k``'s ``previous``."""
    pm, pt, pa, pb = (np.asarray(v, dtype=np.float64) for v in previous[:4])
    k = len(pm)
    w0 = priors.junk_weight_init
    tt = None if len(previous) < 5 or previous[4] is None else np.asarray(previous[4], dtype=np.float64)
    return (pm, pt, np.maximum(pa, priors.a_crit), np.maximum(pb, priors.b_crit),
            np.concatenate([[w0], np.full(k, (1 - w0) / k)]), tt)


def select_k(points, k_range=None, priors: PlanePriors | None = None, *, criterion: str = "fbic",
             n_init: int = 4, seed=0, progress=None, patience: int | None = 4, previous=None,
             search_points: int | None = SEARCH_POINTS, refine_k: int = REFINE_K, thickness: str = "fixed",
             **kw) -> EMSelection:
    """Fit EM for every K in ``k_range`` and pick K by a BIC.

    ``criterion="bic"`` is the textbook ``-2 log L + 7K log N`` of the fitted
    model.  With the aspect ratio gamma fixed, though, a plane's thickness is
    tied to its length (``gamma a``), and cutting a long uniform plane into m
    collinear pieces shrinks ``|Sigma| = gamma a^2 b`` by ``m^4``: the
    likelihood gains about ``log m`` per point (weights cost ``log m``, the
    determinant gives ``2 log m``), so plain BIC keeps adding pieces until K
    hits its limit (``docs/derivations.md`` §3 has the arithmetic).  The
    default ``"fbic"`` scores each fitted partition with the thickness
    re-estimated per component (one more parameter each,
    :meth:`EMResult.free_thickness_log_lik`), which removes that artefact and
    leaves the criterion sensitive to what a piece really explains.

    The fit for K starts from ``n_init`` random starts and from every
    three-way cut of the heaviest components of the fit for K - 1
    (:func:`split_starts`).  The search stops once the criterion has not
    improved for ``patience`` consecutive K (None: try them all).

    ``thickness`` (``"fixed"`` or ``"free"``) is :func:`fit_em`'s: the
    component family.

    ``previous`` — ``(mu (K,3), theta, a, b[, t])`` of an earlier fit moved into this
    scan's frame (the last scan's posterior carried by odometry) — is one more
    start at its K, and that K is always tried.

    Large scans: with more than twice ``search_points`` points (None: never)
    the search over K runs on a fixed random subsample of ``search_points``
    points (the junk component is still the whole scan's), and every K's fit
    is scored on *all* the points (the criterion's likelihood and its
    ``log N`` are the scan's).  The ``refine_k`` best K are then refined,
    smallest first: the search's fit and, when the refined K - 1 is at hand,
    the cuts of its components (cut by its labels on all the points) are
    screened on the subsample and ranked on all the points, and the winner
    runs EM on all the points to convergence and is scored again.  Should an
    unrefined K then score best, it is refined too, so the selected fit is
    always one EM ran on all the points.  Fits left unrefined carry
    ``search_points`` (see :class:`EMResult`).  The search's E-steps are linear
    in N, so on 20,000 points it costs about a quarter of the full search;
    over seeds and scans its criterion values scatter about the full
    search's by about as much as the full search's own scatter over seeds
    (``tests/unit/test_em.py`` checks the coverage of the scenes' faces).
    """
    configure()
    priors = priors or PlanePriors()
    X = np.ascontiguousarray(points, dtype=np.float64)
    if k_range is None:
        k_range = range(1, int(priors.k_max) + 1)
    k_range = [k for k in k_range if 2 * k <= X.shape[0]]
    if not k_range:
        raise InputError(f"{X.shape[0]} points are too few for any number of components")
    if criterion not in ("bic", "fbic"):
        raise InputError(f"unknown criterion {criterion!r} (known: fbic, bic)")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = X.shape[0]
    sub = search_points is not None and n > 2 * search_points
    if sub:
        if search_points < 2 * max(k_range):
            raise InputError(f"search_points = {search_points} is too few for K up to {max(k_range)}")
        Xv = _validate(X, 1)
        S = Xv[_search_subsample(n, search_points)]
        kw["junk"] = junk_params(Xv, priors)
    else:
        S = X
    fits, scores = {}, {}
    it = k_range
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(k_range, desc="EM over K", leave=False)

    def crit(f):
        return f.bic() if criterion == "bic" else f.fbic(X)

    # candidates for one K are ranked by the same criterion that compares K
    rank = None if criterion == "bic" else (lambda r: -r.fbic(S))
    prev = None
    best_score, since_best = np.inf, 0
    for k in it:
        extra = split_starts(prev, S, max_children=6) if prev is not None and prev.k == k - 1 else []
        if previous is not None and len(previous[0]) == k:
            extra.append(_previous_start(previous, priors))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            f = fit_em(S, k, priors, n_init=n_init, seed=rng, extra_starts=extra, score=rank, thickness=thickness,
                       **kw)
        prev = f
        fits[k] = _on_points(f, X, search_points) if sub else f
        scores[k] = crit(fits[k])
        if scores[k] < best_score:
            best_score, since_best = scores[k], 0
        else:
            since_best += 1
            if (patience is not None and since_best >= patience
                    and (previous is None or k >= len(previous[0]))):
                break
    refined = []
    if sub:
        max_iter, tol, screen_iter = kw.get("max_iter", 300), kw.get("tol", 1e-6), kw.get("screen_iter", 60)
        rank_all = None if criterion == "bic" else (lambda r: -r.fbic(X))
        todo = sorted(scores, key=scores.get)[:max(1, refine_k)]
        while todo:
            for k in sorted(todo):  # K - 1 first: its cuts are starts for K
                ex = [] if previous is None or len(previous[0]) != k else [_previous_start(previous, priors)]
                fits[k] = _refine(fits[k], X, S, fits[k - 1] if k - 1 in refined else None, ex, max_iter, tol,
                                  screen_iter, rank_all)
                scores[k] = crit(fits[k])
                refined.append(k)
            bk = min(scores, key=scores.get)
            todo = [] if bk in refined else [bk]
    best_k = min(scores, key=scores.get)
    return EMSelection(fits=fits, scores=scores, criterion=criterion, best_k=best_k,
                       search_points=S.shape[0], refined=tuple(sorted(refined)))
