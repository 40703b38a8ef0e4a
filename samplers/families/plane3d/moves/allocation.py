"""Move (c): the allocations redrawn given the parameters (blocked over points, in parallel), with
the sufficient statistics and the log likelihood they imply."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.em import exp_neg_block
from bayesdock.jit import njit_exact as njit
from bayesdock.jit import pjit_exact as pjit
from bayesdock.jit import prange
from samplers.families.plane3d.density import add_stats, block_logdens, comp_consts
from samplers.families.plane3d.layout import SUB


@njit
def _alloc_chunk(ch, data, U, cc, z, cstats, cll):
    """Allocations of one fixed block of points (its partial sums to ``cstats[ch]``)."""
    xc, yc, zc = data.xc, data.yc, data.zc
    n = xc.shape[0]
    k1 = cc.logc.shape[0]
    lo = ch * 2048
    hi = min(n, lo + 2048)
    acc = np.zeros((k1, 8))
    flat = np.empty(k1 * SUB)
    ibuf = np.empty(k1 * SUB, dtype=np.int64)
    mx = np.empty(SUB)
    noarg = np.empty(0, dtype=np.int64)
    llc = 0.0
    for s0 in range(lo, hi, SUB):
        m = min(SUB, hi - s0)
        block_logdens(data, s0, m, cc, flat, mx, noarg)
        exp_neg_block(flat, ibuf, k1 * m)
        for i in range(m):
            tot = 0.0
            for j in range(k1):
                tot += flat[j * m + i]
            llc += mx[i] + math.log(tot)
            u = U[s0 + i] * tot
            sel = k1 - 1
            cum = 0.0
            for j in range(k1):
                cum += flat[j * m + i]
                if u < cum:
                    sel = j
                    break
            z[s0 + i] = sel
            px = xc[s0 + i]
            py = yc[s0 + i]
            pz = zc[s0 + i]
            add_stats(acc[sel], px, py, pz, 1.0)
    for j in range(k1):
        for q in range(8):
            cstats[ch, j, q] = acc[j, q]
    cll[ch] = llc


@pjit
def _alloc_kernel(data, U, cc, z, cstats, cll):
    """All chunks in parallel (results independent of the thread count)."""
    for ch in prange(cll.shape[0]):
        _alloc_chunk(ch, data, U, cc, z, cstats, cll)


@njit
def alloc_pass(rng, data, st, sc):
    """Gibbs update of all allocations; refreshes ``stats``; returns the log likelihood.

    ``st`` is the :class:`~samplers.families.plane3d.layout.Chain` (its z and stats change);
    ``sc.U`` (N,), ``sc.cstats`` (n_chunks, k_max + 1, 8) and ``sc.cll`` (n_chunks,) are
    scratch.  The uniforms are drawn serially first, so the result does not depend on the
    number of threads.
    """
    k, par, z, stats = st.kk[0], st.par, st.z, st.stats
    U, cstats, cll = sc.U, sc.cstats, sc.cll
    n = data.xs.shape[0]
    for i in range(n):
        U[i] = rng.random()
    k1 = k + 1
    cc = comp_consts(k, par)
    nch = cll.shape[0]
    if n == 0:
        stats[:, :] = 0.0
        return 0.0
    if nch == 1:  # no thread launch for small data
        _alloc_chunk(np.int64(0), data, U, cc, z, cstats, cll)
    else:
        _alloc_kernel(data, U, cc, z, cstats, cll)
    stats[:, :] = 0.0
    ll = 0.0
    for ch in range(nch):
        ll += cll[ch]
        for j in range(k1):
            for q in range(8):
                stats[j, q] += cstats[ch, j, q]
    return ll
