"""One compiled sweep of the plane sampler, composed of its moves, and the compiled loop over sweeps.

Every kernel takes the named tuples of :mod:`~samplers.families.plane3d.layout`: ``data``
(:class:`Data`), ``prior`` (:class:`Prior`), ``prop`` (:class:`Proposal`), ``st`` (:class:`Chain`,
changed in place), ``sc`` (:class:`Scratch`), and for the loop ``span`` (:class:`Span`) and ``rec``
(:class:`Record`).  A new move is a module in ``moves/`` that takes the same tuples, a call here and
its columns in ``layout.Info`` (and its rows in ``layout.Move``).
"""

from __future__ import annotations

import numpy as np

from bayesdock.jit import njit_exact as njit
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
    Info,
    Scratch,
)
from samplers.families.plane3d.moves.allocation import alloc_pass
from samplers.families.plane3d.moves.birthdeath import birth_death
from samplers.families.plane3d.moves.collapsed import (
    collapsed_repartition,
    collapsed_split_merge,
)
from samplers.families.plane3d.moves.fixed import (
    gibbs_weights,
    update_components,
    update_hyper,
)
from samplers.families.plane3d.moves.jump import modejump
from samplers.families.plane3d.moves.junk import junk_birth_death
from samplers.families.plane3d.moves.mergesplit import merge_split
from samplers.families.plane3d.moves.splitmerge import split_merge
from samplers.families.plane3d.prior import log_prior

# where each move's (move, accepted, log ratio) starts in the record
_SM, _BD, _MS, _JUNK = int(Info.SM_MOVE), int(Info.BD_MOVE), int(Info.MS_MOVE), int(Info.JUNK_MOVE)
_COL, _JUMP = int(Info.COLLAPSED_MOVE), int(Info.JUMP_MOVE)


def new_scratch(n: int, kmax: int) -> Scratch:
    """Work buffers for ``n`` points and ``kmax`` components (contents undefined)."""
    nch = max(1, -(-n // CHUNK))
    rows = kmax + 1
    return Scratch(newpar=np.empty((rows, NPAR)), newstats=np.empty((rows, NSTAT)),
                   idx=np.empty(n, dtype=np.int64), side=np.empty(n, dtype=np.int64), ualloc=np.empty(n),
                   u=np.empty(NU), U=np.empty(n), cstats=np.zeros((nch, rows, NSTAT)), cll=np.zeros(nch),
                   info=np.empty(NINFO), mpar=np.empty((rows, NPAR)), mstats=np.empty((rows, NSTAT)),
                   mz=np.empty(n, dtype=np.int64), pu=np.empty(NU), amax=np.empty(n, dtype=np.int64),
                   amax2=np.empty(n, dtype=np.int64), amax3=np.empty(n, dtype=np.int64), llc=np.empty(1))


@njit
def _optional_moves(rng, data, prior, prop, st, sc, counts):
    """The moves that are off by default: (k) mode jumps (``tune[T_JUMP]`` attempts, when the model
    has a mode library), (i) collapsed split/merge and (j) collapsed re-partitions (``tune[T_CSM]``
    and ``tune[T_CRP]`` attempts).  Their records go to ``sc.info``; returns how many were accepted
    (they leave the allocations behind)."""
    tune = prop.tune
    info = sc.info
    ncs = int(tune[T_CSM])
    ncr = int(tune[T_CRP])
    njp = int(tune[T_JUMP]) if prop.jmodes.shape[0] > 0 else 0
    info[_COL] = -1.0
    info[_COL + 1] = 0.0
    info[_COL + 2] = np.nan
    info[_JUMP] = -1.0
    info[_JUMP + 1] = 0.0
    info[_JUMP + 2] = np.nan
    nacc = 0
    if njp > 0 or (ncs + ncr > 0 and prior.kmax > 1):
        sc.llc[0] = mix_pass(data, st.kk[0], st.par, sc.amax)
    if njp > 0:
        nj = 0
        for _ in range(njp):
            acc, lr = modejump(rng, data, prior, prop, st, sc, counts)
            info[_JUMP + 2] = lr
            if acc:
                nj += 1
        info[_JUMP] = M_JUMP
        info[_JUMP + 1] = nj / njp
        nacc += nj
    if ncs + ncr > 0 and prior.kmax > 1:
        ncol = 0
        for r in range(ncs + ncr):
            if r < ncs:
                mid, acc, lr = collapsed_split_merge(rng, data, prior, tune, st, sc, counts)
            else:
                mid, acc, lr = collapsed_repartition(rng, data, prior, tune, st, sc, counts)
            info[_COL] = mid
            info[_COL + 2] = lr
            if acc:
                ncol += 1
        info[_COL + 1] = ncol / (ncs + ncr)
        nacc += ncol
    return nacc


@njit
def sweep_kernel(rng, data, prior, prop, st, sc, counts):
    """One sweep: (e) split/merge, (f) birth/death, (h) junk birth/death, (g) merge-split, then the
    optional moves (k), (i), (j) (:func:`_optional_moves`) and the allocations redrawn if one of them
    was accepted; (a) weights, (b) component parameters, (d) hyperparameters, (c) allocations.
    Returns the log likelihood (allocations integrated out) at the final parameters; the move
    record (:class:`~samplers.families.plane3d.layout.Info`) is left in ``sc.info``.
    """
    info = sc.info
    n = data.xs.shape[0]
    split_merge(rng, data, prior, prop.tune, st, sc, counts, info[_SM:_SM + 3])
    birth_death(rng, prior, st, float(n), counts, info[_BD:_BD + 3])
    junk_birth_death(rng, data, prior, prop, st, sc, counts, info[_JUNK:_JUNK + 3])
    merge_split(rng, data, prior, prop.tune, st, sc, counts, info[_MS:_MS + 3])
    if _optional_moves(rng, data, prior, prop, st, sc, counts) > 0:
        alloc_pass(rng, data, st, sc)  # the moves left z and stats behind: redraw them
    k = st.kk[0]
    gibbs_weights(rng, k, st.par, st.stats, prior.pri)
    counts[M_WEIGHTS, 0] += 1
    counts[M_WEIGHTS, 1] += 1
    update_components(rng, data, prior, st, counts)
    update_hyper(rng, k, st.par, st.hyp, prior.pri, counts)
    ll = alloc_pass(rng, data, st, sc)
    counts[M_ALLOC, 0] += 1
    counts[M_ALLOC, 1] += 1
    return ll


@njit
def run_kernel(rng, data, prior, prop, st, sc, span, rec):
    """Run sweeps ``span.it0 .. span.it0 + span.n_sweeps - 1`` of a chain.

    Records every sweep's k, log likelihood, log posterior, hyperparameters
    and move record (``rec.*[it]``), and the parameters of the kept draws
    (sweep ``it >= burn`` with ``(it - burn) % thin == 0`` goes to
    ``rec.par[(it - burn) // thin]``, NaN-padded beyond k; its last column,
    ``N_ALLOC``, holds the number of points allocated to the row, so empty
    components can be told apart); move counts accumulate in ``rec.counts``.
    """
    par = st.par
    for it in range(span.it0, span.it0 + span.n_sweeps):
        ll = sweep_kernel(rng, data, prior, prop, st, sc, rec.counts)
        k = st.kk[0]
        rec.k[it] = k
        rec.log_lik[it] = ll
        rec.log_post[it] = ll + log_prior(k, par, st.hyp, prior.pri, prior.logpk)
        for q in range(st.hyp.shape[0]):
            rec.hyp[it, q] = st.hyp[q]
        for q in range(NINFO):
            rec.info[it, q] = sc.info[q]
        if it >= span.burn and (it - span.burn) % span.thin == 0:
            d = (it - span.burn) // span.thin
            if d < rec.par.shape[0]:
                rec.par[d, :, :] = np.nan
                rec.par[d, : k + 1, :NPAR] = par[: k + 1, :]
                for j in range(k + 1):
                    rec.par[d, j, NPAR] = st.stats[j, 0]
