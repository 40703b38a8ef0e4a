"""One compiled sweep of the plane sampler, composed of its moves, and the compiled loop over sweeps."""

from __future__ import annotations

import numpy as np

from bayesdock._jit import njit_exact as njit
from samplers.families.plane3d.density import mix_pass
from samplers.families.plane3d.layout import (
    CHUNK,
    M_ALLOC,
    M_JUMP,
    M_WEIGHTS,
    NINFO,
    NPAR,
    NSTAT,
    NU,
    T_CRP,
    T_CSM,
    T_JUMP,
)
from samplers.families.plane3d.moves.allocation import alloc_pass
from samplers.families.plane3d.moves.birthdeath import birth_death
from samplers.families.plane3d.moves.collapsed import collapsed_repartition, collapsed_split_merge
from samplers.families.plane3d.moves.fixed import gibbs_weights, update_components, update_hyper
from samplers.families.plane3d.moves.jump import modejump
from samplers.families.plane3d.moves.junk import junk_birth_death
from samplers.families.plane3d.moves.mergesplit import merge_split
from samplers.families.plane3d.moves.splitmerge import split_merge
from samplers.families.plane3d.prior import log_prior


@njit
def sweep_kernel(rng, xs, ys, zs, xc, yc, zc, lj, c0, box, pri, logpk, kmax, tune, lib, libsd, jlib, jmodes,
           kk, par, z, stats, hyp,
           newpar, newstats, idx, side, ualloc, u, U, cstats, cll, comp, counts, info, mpar, mstats, mz, pu,
           amax, amax2, amax3, llc):
    """One sweep: (e) split/merge, (f) birth/death, (h) junk birth/death, (g) merge-split,
    (k) mode jumps (``tune[T_JUMP]`` attempts, when the model has a mode library), (i) collapsed
    split/merge and (j) collapsed re-partitions (``tune[T_CSM]`` and ``tune[T_CRP]`` attempts);
    then the allocations redrawn if one of (i), (j), (k) was accepted; (a) weights, (b) component
    parameters, (d) hyperparameters, (c) allocations.
    Returns the log likelihood (allocations integrated out) at the final parameters.

    ``info`` (NINFO,): split/merge (move, accepted, log ratio), birth/death (same),
    merge-split (same), junk birth/death (same), collapsed split/merge (the last attempt's move,
    the fraction accepted, its log ratio), mode jump (its move id or -1, the fraction accepted,
    the last log ratio).  ``mpar``, ``mstats``, ``mz``, ``pu``, ``amax``, ``amax2``,
    ``amax3`` (N,) int and ``llc`` (1,) are scratch.
    """
    n = xs.shape[0]
    split_merge(rng, xs, ys, zs, xc, yc, zc, z, kk, par, stats, hyp, pri, logpk, kmax, tune, box,
                 newpar, newstats, idx, side, ualloc, u, counts, info[0:3])
    birth_death(rng, z, kk, par, stats, hyp, pri, logpk, kmax, box, float(n), counts, info[3:6])
    junk_birth_death(rng, xs, ys, zs, xc, yc, zc, lj, z, kk, par, stats, hyp, pri, logpk, kmax, box, lib, libsd,
               idx, side, ualloc, counts, info[9:12])
    merge_split(rng, xs, ys, zs, xc, yc, zc, z, kk, par, stats, hyp, pri, logpk, kmax, tune, box,
                 mpar, mstats, mz, newpar, newstats, idx, side, ualloc, u, pu, counts, info[6:9])
    ncs = int(tune[T_CSM])
    ncr = int(tune[T_CRP])
    njp = int(tune[T_JUMP]) if jmodes.shape[0] > 0 else 0
    info[12] = -1.0
    info[13] = 0.0
    info[14] = np.nan
    info[15] = -1.0
    info[16] = 0.0
    info[17] = np.nan
    nacc = 0
    if njp > 0 or (ncs + ncr > 0 and kmax > 1):
        llc[0] = mix_pass(xs, ys, zs, lj, kk[0], par, amax)
    if njp > 0:
        nj = 0
        for r in range(njp):
            acc, lr = modejump(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, box, jlib, jmodes, llc,
                                amax, amax2, newpar, counts)
            info[17] = lr
            if acc:
                nj += 1
        info[15] = M_JUMP
        info[16] = nj / njp
        nacc += nj
    if ncs + ncr > 0 and kmax > 1:
        ncol = 0
        for r in range(ncs + ncr):
            if r < ncs:
                mid, acc, lr = collapsed_split_merge(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, tune,
                                                      box, llc, amax, amax2, idx, u, newpar, counts)
            else:
                mid, acc, lr = collapsed_repartition(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, tune,
                                                      box, llc, amax, amax2, amax3, idx, u, pu, newpar, mpar,
                                                      counts)
            info[12] = mid
            info[14] = lr
            if acc:
                ncol += 1
        info[13] = ncol / (ncs + ncr)
        nacc += ncol
    if nacc > 0:  # the moves left z and stats behind: redraw them given the new parameters
        alloc_pass(rng, xs, ys, zs, xc, yc, zc, lj, z, kk[0], par, stats, pri, U, cstats, cll, comp)
    k = kk[0]
    gibbs_weights(rng, k, par, stats, pri)
    counts[M_WEIGHTS, 0] += 1
    counts[M_WEIGHTS, 1] += 1
    update_components(rng, k, par, stats, hyp, pri, box, c0, counts)
    update_hyper(rng, k, par, hyp, pri, counts)
    ll = alloc_pass(rng, xs, ys, zs, xc, yc, zc, lj, z, k, par, stats, pri, U, cstats, cll, comp)
    counts[M_ALLOC, 0] += 1
    counts[M_ALLOC, 1] += 1
    return ll


@njit
def run_kernel(rng, xs, ys, zs, xc, yc, zc, lj, c0, box, pri, logpk, kmax, tune, lib, libsd, jlib, jmodes,
         kk, par, z, stats, hyp, it0, n_sweeps, burn, thin,
         out_k, out_ll, out_lp, out_hyp, out_par, out_info, counts):
    """Run sweeps ``it0 .. it0 + n_sweeps - 1`` of a chain.

    Records every sweep's k, log likelihood, log posterior, hyperparameters
    and trans-dimensional move records (``out_*[it]``), and the parameters of
    the kept draws (sweep ``it >= burn`` with ``(it - burn) % thin == 0`` goes
    to ``out_par[(it - burn) // thin]``, NaN-padded beyond k; its last
    column, ``N_ALLOC``, holds the number of points allocated to the row, so
    empty components can be told apart).
    """
    n = xs.shape[0]
    nch = max(1, -(-n // CHUNK))
    newpar = np.empty_like(par)
    newstats = np.empty_like(stats)
    idx = np.empty(n, dtype=np.int64)
    side = np.empty(n, dtype=np.int64)
    ualloc = np.empty(n)
    u = np.empty(NU)
    U = np.empty(n)
    cstats = np.zeros((nch, kmax + 1, NSTAT))
    cll = np.zeros(nch)
    comp = np.zeros((kmax + 1, 8))
    info = np.empty(NINFO)
    mpar = np.empty_like(par)
    mstats = np.empty_like(stats)
    mz = np.empty_like(z)
    pu = np.empty(NU)
    amax = np.empty(n, dtype=np.int64)
    amax2 = np.empty(n, dtype=np.int64)
    amax3 = np.empty(n, dtype=np.int64)
    llc = np.empty(1)
    for it in range(it0, it0 + n_sweeps):
        ll = sweep_kernel(rng, xs, ys, zs, xc, yc, zc, lj, c0, box, pri, logpk, kmax, tune, lib, libsd, jlib, jmodes,
                    kk, par, z, stats, hyp, newpar, newstats, idx, side, ualloc, u, U, cstats, cll, comp,
                    counts, info, mpar, mstats, mz, pu, amax, amax2, amax3, llc)
        k = kk[0]
        out_k[it] = k
        out_ll[it] = ll
        out_lp[it] = ll + log_prior(k, par, hyp, pri, logpk)
        for q in range(hyp.shape[0]):
            out_hyp[it, q] = hyp[q]
        for q in range(NINFO):
            out_info[it, q] = info[q]
        if it >= burn and (it - burn) % thin == 0:
            d = (it - burn) // thin
            if d < out_par.shape[0]:
                out_par[d, :, :] = np.nan
                out_par[d, : k + 1, :NPAR] = par[: k + 1, :]
                for j in range(k + 1):
                    out_par[d, j, NPAR] = stats[j, 0]
