"""The E-step kernels of the Gaussian plane family's EM: responsibilities and their sufficient
statistics over fixed blocks of points (in parallel, results independent of the thread count), the
free-thickness moments and log likelihood, and the branch-free exponential they share."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit, pjit, prange
from bayesdock.plane import quad_form

CHUNK = 2048  # points per parallel block (fixed: results independent of threads)


SUB = 128  # points per vectorised sub-block


NSTAT = 8  # N, sx, sy, sz, sxx, sxy, syy, szz


#: below this many chunks (of CHUNK points) the E-step runs on one thread: a
#: parallel launch costs more than it saves there, and far more on a busy machine
PARALLEL_MIN_CHUNKS = 8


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
def _block_log_dens(s0, m, cloud, comps, junk, buf, mx):
    """Step 1 of a sub-block of :func:`_estep_chunk`: the log densities ``buf[j, :m]`` of the ``m``
    points from ``s0`` (row 0 the junk) and their maximum over the components ``mx[:m]``."""
    jm, jinv = junk
    mu, cs, sn, inv_a, inv_b, logc, g1 = comps
    xs, ys, zs = cloud
    k1 = logc.shape[0]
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
            v = lcj - 0.5 * quad_form(ux, uy, uz, c0, s1, ia, ib, gj)
            buf[j, i] = v
            mx[i] = max(mx[i], v)


@njit
def _estep_chunk(c, cloud, comps, junk, ref, stats, ll):
    """One fixed block of CHUNK points of the fused E-step (see :func:`estep_stats`), in sub-blocks of
    SUB points: their log densities (:func:`_block_log_dens`), the responsibilities and the block's log
    likelihood, the moments.

    The normalisation and the moments stay in this kernel: with fast-math, a kernel of their own
    changes the order LLVM sums them in, and so the last bits.
    """
    xs, ys, zs = cloud
    n = xs.shape[0]
    k1 = comps[5].shape[0]  # logc: the junk and the K components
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
        _block_log_dens(s0, m, cloud, comps, junk, buf, mx)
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
def estep_stats(cloud, comps, junk, ref, stats, ll):
    """Fused E-step: log likelihood and per-component sufficient statistics.

    Parameters
    ----------
    cloud : (xs, ys, zs), ndarrays of shape (N,)
        Point coordinates (structure of arrays).
    comps : (mu, cs, sn, inv_a, inv_b, logc, g1)
        The components' constants (:func:`bayesdock.em.m_step.prep`): ``mu`` (K, 3); ``cs``, ``sn``,
        ``inv_a``, ``inv_b`` (K,): cos and sin of yaw, 1/a, 1/b; ``logc`` (K + 1,): log weight + log
        normaliser, index 0 the junk component; ``g1`` (K,): ``a/t - 1`` per component, t its
        variance across the plane (the fixed family's t = gamma a makes it ``1/gamma - 1`` for all).
    junk : (jm, jinv), ndarrays of shape (3,)
        Junk mean and inverse variances (diagonal).
    ref : ndarray of shape (K + 1, 3)
        Reference points for the moments (index 0 unused).
    stats : ndarray of shape (n_chunks, K + 1, NSTAT)
        Out: partial sums per chunk.
    ll : ndarray of shape (n_chunks,)
        Out: log likelihood per chunk.
    """
    for c in prange(stats.shape[0]):
        _estep_chunk(c, cloud, comps, junk, ref, stats, ll)


@njit
def estep_stats_serial(cloud, comps, junk, ref, stats, ll):
    """:func:`estep_stats` on one thread (small scans: no parallel launch cost)."""
    for c in range(stats.shape[0]):
        _estep_chunk(c, cloud, comps, junk, ref, stats, ll)


@pjit
def log_resp(cloud, comps, junk, out):
    """Log responsibilities (N, K+1), column 0 the junk; normalised per row."""
    jm, jinv = junk
    mu, cs, sn, inv_a, inv_b, logc, g1 = comps
    xs, ys, zs = cloud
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
            v = logc[j] - 0.5 * quad_form(ux, uy, uz, cs[j - 1], sn[j - 1], inv_a[j - 1], inv_b[j - 1], g1[j - 1])
            out[i, j] = v
            m = max(m, v)
        s = 0.0
        for j in range(k1):
            s += math.exp(out[i, j] - m)
        lse = m + math.log(s)
        for j in range(k1):
            out[i, j] -= lse


@njit
def _ft_chunk_moments(c, cloud, comps, junk, mom):
    """Pass 1 of :func:`_free_thickness`: per component sum h, sum h (u.d)^2, sum h (u.n)^2 of one block."""
    jm, jinv = junk
    mu, cs, sn, inv_a, inv_b, logc, g1 = comps
    xs, ys, zs = cloud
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
            q = logc[j] - 0.5 * quad_form(ux, uy, uz, cs[j - 1], sn[j - 1], inv_a[j - 1], inv_b[j - 1], g1[j - 1])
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
def _ft_chunk_loglik(c, cloud, frame, junk, terms, ll):
    """Pass 2 of :func:`_free_thickness`: the free-thickness log likelihood of one block."""
    lc_free, inv_ad, inv_b, g1 = terms
    mu, cs, sn = frame
    jm, jinv = junk
    xs, ys, zs = cloud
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
            q = lc_free[j] - 0.5 * quad_form(ux, uy, uz, cs[j - 1], sn[j - 1], inv_ad[j - 1], inv_b[j - 1], g1[j - 1])
            v[j] = q
            m = max(m, q)
        s = 0.0
        for j in range(k1):
            s += math.exp(v[j] - m)
        tot += m + math.log(s)
    ll[c] = tot


@pjit
def ft_moments_par(cloud, comps, junk, mom):
    """Free-thickness moments of every block (in parallel); see :func:`_ft_chunk_moments`."""
    for c in prange(mom.shape[0]):
        _ft_chunk_moments(c, cloud, comps, junk, mom)


@njit
def ft_moments_serial(cloud, comps, junk, mom):
    """The same, one thread (small data)."""
    for c in range(mom.shape[0]):
        _ft_chunk_moments(c, cloud, comps, junk, mom)


@pjit
def ft_loglik_par(cloud, frame, junk, terms, ll):
    """Free-thickness log likelihood of every block (in parallel); see :func:`_ft_chunk_loglik`."""
    for c in prange(ll.shape[0]):
        _ft_chunk_loglik(c, cloud, frame, junk, terms, ll)


@njit
def ft_loglik_serial(cloud, frame, junk, terms, ll):
    """The same, one thread (small data)."""
    for c in range(ll.shape[0]):
        _ft_chunk_loglik(c, cloud, frame, junk, terms, ll)
