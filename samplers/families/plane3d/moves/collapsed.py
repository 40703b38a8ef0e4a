"""Moves (i) and (j): split/merge and re-partition scored on the likelihood with the allocations
summed out (off by default; :func:`~samplers.families.plane3d.layout.collapsed_tune`)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.density import mix_pass
from samplers.families.plane3d.layout import (
    M_CMERGE,
    M_CREPART,
    M_CSPLIT,
    NPAR,
    NU,
    T_VERT,
)
from samplers.families.plane3d.moves.datadriven import (
    cdd_fill,
    draw_dd_or_blind,
    log_q_mix,
    points_of,
)
from samplers.families.plane3d.moves.splitmap import (
    merge_map_any,
    split_logjac_any,
    split_map_any,
)
from samplers.families.plane3d.moves.splitmerge import (
    choose_pair,
    pair_logq,
    sm_log_ratio,
)
from samplers.families.plane3d.prior import birth_prob, children_ok, death_prob


@njit
def csplit_core(data, prior, tune, cfg, split, ll0, out):
    """Collapsed split of component ``j`` of a k-state ``cfg = (k, par, hyp)`` given ``u``: log ratio
    and the proposal; ``split = (j, u, dd, vert)``, ``out = (newpar, amax2)``.

    ``ll0`` is the current state's mixture log likelihood, ``dd`` the
    data-driven target of j's points (those whose most probable component is
    j; :func:`dd_fill`).  The proposed (k+1)-state goes to ``newpar`` (child 1
    at row j, child 2 at row k+1), its mixture log likelihood is returned
    second and its most probable components are left in ``amax2``.  ``vert``: the map
    (0 horizontal, 1 vertical; :func:`split_map_any`), ``dd`` must be its target.
    """
    k, par, hyp = cfg
    j, u, dd, vert = split
    newpar, amax2 = out
    pri, box = prior.pri, prior.box
    newpar[:, :] = par
    p = par[j]
    c1 = newpar[j]
    c2 = newpar[k + 1]
    if not split_map_any(p, u, pri, tune, c1, c2, vert):
        return -np.inf, ll0
    if not children_ok(c1, c2, pri, box):
        return -np.inf, ll0
    ll1 = mix_pass(data, k + 1, newpar, amax2)
    logjac = split_logjac_any(p, u, pri, tune, vert)
    lq = pair_logq(k + 1, newpar, j, k + 1, tune)
    lqu = log_q_mix(u, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    lr = sm_log_ratio(prior, tune, hyp, k, p, c1, c2, (lqu, logjac, ll1 - ll0, 0.0, 0.0, 0.0, lq))
    return lr, ll1


@njit
def cmerge_core(data, prior, tune, cfg, pair, ll0, out, idx):
    """Collapsed merge of the pair {i, l} of a k-state ``cfg = (k, par, hyp)`` with map ``vert``
    (``pair = (i, l, vert)``): log ratio and the proposal; ``out = (mpar, pu, amax2)``.

    The merged (k-1)-state goes to ``mpar`` (the parent at row min(i, l),
    row max(i, l) replaced by the last), the split variables to ``pu``; the
    reverse split's data-driven target is computed from the merged state's
    points of the parent, as the split computes it.  Returns
    ``(log ratio, merged mixture log likelihood)``.
    """
    k, par, hyp = cfg
    i, l, vert = pair
    mpar, pu, amax2 = out
    pri = prior.pri
    lo = min(i, l)
    hi = max(i, l)
    p = np.empty(NPAR)
    first, second = i, l
    if not merge_map_any(par[i], par[l], pri, tune, p, pu, vert):
        first, second = l, i
        if not merge_map_any(par[l], par[i], pri, tune, p, pu, vert):
            return -np.inf, ll0
    mpar[:, :] = par
    mpar[lo, :] = p
    if hi != k:
        mpar[hi, :] = mpar[k, :]
    mpar[k, :] = np.nan
    llm = mix_pass(data, k - 1, mpar, amax2)
    m = points_of(amax2, lo, idx)
    dd = np.empty(2 * NU + 1)
    cdd_fill(data, idx[:m], p, pri, tune, dd, vert)
    logjac = split_logjac_any(p, pu, pri, tune, vert)
    lq = pair_logq(k, par, i, l, tune)
    lqu = log_q_mix(pu, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    lr = sm_log_ratio(prior, tune, hyp, k - 1, p, par[first], par[second], (lqu, logjac, ll0 - llm, 0.0, 0.0, 0.0, lq))
    return -lr, llm


@njit
def collapsed_split_merge(rng, data, prior, tune, st, sc, counts):
    """One split-or-merge of (i) on the target with the allocations summed out.

    ``sc.llc[0]`` holds the current mixture log likelihood and ``sc.amax`` the
    current most probable components; both follow an accepted move.  The
    allocations (``z``, ``stats``) are *not* updated: the caller redraws them
    (Gibbs) after an accepted move.  Returns ``(move id, accepted, log ratio)``.
    """
    kk, par, hyp = st.kk, st.par, st.hyp
    llc, amax, amax2, idx, u, newpar = sc.llc, sc.amax, sc.amax2, sc.idx, sc.u, sc.newpar
    kmax = prior.kmax
    k = kk[0]
    bk = birth_prob(k, kmax)
    if bk == 0.0 and death_prob(k, kmax) == 0.0:
        return -1, False, np.nan
    vert = 1 if rng.random() < tune[T_VERT] else 0
    if rng.random() < bk:
        j = 1 + rng.integers(0, k)
        m = points_of(amax, j, idx)
        dd = np.empty(2 * NU + 1)
        cdd_fill(data, idx[:m], par[j], prior.pri, tune, dd, vert)
        draw_dd_or_blind(rng, tune, dd, u)
        lr, ll1 = csplit_core(data, prior, tune, (k, par, hyp), (j, u, dd, vert), llc[0], (newpar, amax2))
        counts[M_CSPLIT, 0] += 1
        acc = lr >= 0.0 or math.log(rng.random()) < lr
        if acc:
            par[:, :] = newpar
            kk[0] = k + 1
            llc[0] = ll1
            amax[:] = amax2
            counts[M_CSPLIT, 1] += 1
        return M_CSPLIT, acc, lr
    i, l = choose_pair(rng, k, par, tune)
    lr, llm = cmerge_core(data, prior, tune, (k, par, hyp), (i, l, vert), llc[0], (newpar, u, amax2), idx)
    counts[M_CMERGE, 0] += 1
    acc = lr >= 0.0 or math.log(rng.random()) < lr
    if acc:
        par[:, :] = newpar
        kk[0] = k - 1
        llc[0] = llm
        amax[:] = amax2
        counts[M_CMERGE, 1] += 1
    return M_CMERGE, acc, lr


@njit
def crepart_core(data, prior, tune, cfg, pair, ll0, sc, rng):
    """Collapsed re-partition (j) of the pair {i, l} of ``cfg = (k, par, hyp)``: merge it, then split
    the merged parent again (``u = sc.u`` drawn here from the merged state's proposal when ``rng``
    is given, else used as is); ``pair = (i, l, vmerge, vsplit)``.

    The intermediate merged state is the same in both directions (split then merge is the
    identity), so the log ratio is the merge's plus the split's: the k prior, the Dirichlet
    constants and the move-choice probabilities cancel, leaving the two pair-choice
    probabilities, both u densities, both Jacobians and the posterior ratio.  The merge
    uses map ``vmerge`` and the split map ``vsplit`` (0 horizontal, 1 vertical); the reverse
    exchanges them, and both are drawn with the same probabilities, so a horizontal pair
    can become a vertical one (a band cut along the wall becomes two stacked bands).  Returns
    ``(log ratio, new mixture log likelihood)``; the proposal is in ``newpar`` (children at rows
    min(i, l) and k) in ``sc.newpar``, its most probable components in ``sc.amax3``; the merged
    state in ``sc.mpar``.
    """
    k, _, hyp = cfg
    i, l, vmerge, vsplit = pair
    u, mpar, idx = sc.u, sc.mpar, sc.idx
    lr_m, llm = cmerge_core(data, prior, tune, cfg, (i, l, vmerge), ll0, (mpar, sc.pu, sc.amax2), idx)
    if not lr_m > -np.inf:
        return -np.inf, ll0
    lo = min(i, l)
    m = points_of(sc.amax2, lo, idx)
    dd = np.empty(2 * NU + 1)
    cdd_fill(data, idx[:m], mpar[lo], prior.pri, tune, dd, vsplit)
    if rng is not None:
        draw_dd_or_blind(rng, tune, dd, u)
    lr_s, ll1 = csplit_core(data, prior, tune, (k - 1, mpar, hyp), (lo, u, dd, vsplit), llm, (sc.newpar, sc.amax3))
    return lr_m + lr_s, ll1


@njit
def collapsed_repartition(rng, data, prior, tune, st, sc, counts):
    """One collapsed re-partition (j) of a pair chosen as the merge chooses it. Returns
    ``(move id, accepted, log ratio)``; like (i), it leaves z and stats to the caller."""
    par = st.par
    k = st.kk[0]
    if k < 2:
        return -1, False, np.nan
    i, l = choose_pair(rng, k, par, tune)
    vm = 1 if rng.random() < tune[T_VERT] else 0
    vs = 1 if rng.random() < tune[T_VERT] else 0
    lr, ll1 = crepart_core(data, prior, tune, (k, par, st.hyp), (i, l, vm, vs), sc.llc[0], sc, rng)
    counts[M_CREPART, 0] += 1
    acc = lr >= 0.0 or math.log(rng.random()) < lr
    if acc:
        par[:, :] = sc.newpar
        sc.llc[0] = ll1
        sc.amax[:] = sc.amax3
        counts[M_CREPART, 1] += 1
    return M_CREPART, acc, lr
