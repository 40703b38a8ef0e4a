"""Move (g): a fixed-k merge-then-split of a pair (off by default; ``tune[T_MSPROB]``)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.layout import M_MERGESPLIT, NSTAT, NU, T_MSPROB, Chain
from samplers.families.plane3d.moves.datadriven import draw_split_u
from samplers.families.plane3d.moves.splitmerge import (
    choose_pair,
    merge_core,
    remove_row,
    split_core,
)


@njit
def merge_split(rng, data, prior, tune, st, sc, counts, info):
    """(g) fixed-k merge-then-split: merge a pair, split a component of the result.

    Its ratio is the sum of the two log ratios (the k-prior and the b/d move
    probabilities cancel; docs/rjmcmc_plane.md §3).  It moves a piece from
    one place to another (or re-partitions a pair) at fixed k, which the
    one-step moves cannot do when every merge alone is very unlikely.  The merged intermediate
    state is in ``sc.mpar``, ``sc.mstats``, ``sc.mz``.
    """
    kk, par, z, stats, hyp = st.kk, st.par, st.z, st.stats, st.hyp
    mpar, mstats, mz, newpar, newstats = sc.mpar, sc.mstats, sc.mz, sc.newpar, sc.newstats
    idx, side, ualloc = sc.idx, sc.side, sc.ualloc
    k = kk[0]
    if k < 2 or tune[T_MSPROB] <= 0.0 or (tune[T_MSPROB] < 1.0 and rng.random() >= tune[T_MSPROB]):
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    i, l = choose_pair(rng, k, par, tune)
    lr_m, order = merge_core(data, prior, tune, st, i, l, mpar, sc.pu)
    lo = min(i, l)
    hi = max(i, l)
    mstats[:, :] = stats
    mz[:] = z
    for q in range(NSTAT):
        mstats[lo, q] += mstats[hi, q]
    for t in range(mz.shape[0]):
        if mz[t] == hi:
            mz[t] = lo
    mstats[hi, :] = 0.0
    remove_row(mz, k, mpar, mstats, hi)
    j = 1 + rng.integers(0, k - 1)
    dd = np.empty(2 * NU + 1)
    merged = Chain(np.array([k - 1], dtype=np.int64), mpar, mz, mstats, hyp)
    draw_split_u(rng, data, prior.pri, tune, merged, j, sc, dd)
    for t in range(int(mstats[j, 0])):
        ualloc[t] = rng.random()
    lr_s, m = split_core(data, prior, tune, merged, j, dd, sc)
    lr = lr_m + lr_s
    counts[M_MERGESPLIT, 0] += 1
    info[0] = M_MERGESPLIT
    info[2] = lr
    if lr >= 0.0 or math.log(rng.random()) < lr:
        par[:, :] = newpar
        stats[:, :] = newstats
        z[:] = mz
        for t in range(m):
            if side[t] == 1:
                z[idx[t]] = k
        counts[M_MERGESPLIT, 1] += 1
        info[1] = 1.0
    else:
        info[1] = 0.0
