"""Running a chain from Python: one sweep, the log posterior of a state, and :func:`run_chain`."""

from __future__ import annotations

import math

import numpy as np

from bayesdock import plane
from samplers.families.plane3d.kernel import new_scratch, run_kernel, sweep_kernel
from samplers.families.plane3d.layout import (
    NINFO,
    NMOVES,
    NPAR,
    TH,
    A,
    B,
    Info,
    Record,
    Span,
    T,
    W,
)
from samplers.families.plane3d.model import PlaneModel, PlaneState
from samplers.families.plane3d.prior import log_prior
from samplers.families.plane3d.wrappers import move_info


def sweep(rng, model: PlaneModel, state: PlaneState):
    """One full sweep. Returns ``(new state, info)`` with the log likelihood and move records."""
    s = state.copy()
    st = s.chain()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    sc = new_scratch(model.n, model.k_max)
    ll = sweep_kernel(rng, *model.kernel_inputs(), st, sc, counts)
    s.k = int(st.kk[0])
    info = sc.info
    return s, {"log_lik": float(ll), "split_merge": _record_of(info, Info.SM_MOVE),
               "birth_death": _record_of(info, Info.BD_MOVE), "merge_split": _record_of(info, Info.MS_MOVE),
               "junk": _record_of(info, Info.JUNK_MOVE),
               "collapsed": _fraction_record_of(info, Info.COLLAPSED_MOVE),
               "mode_jump": _fraction_record_of(info, Info.JUMP_MOVE), "counts": counts}


def _record_of(info, col) -> dict:
    """A move's (move, accepted, log ratio) from the columns ``col, col + 1, col + 2`` of a record."""
    return move_info(info[col], info[col + 1], info[col + 2])


def _fraction_record_of(info, col) -> dict:
    """The same for a move tried several times a sweep: its second column is the fraction accepted."""
    return {**move_info(info[col], info[col + 1] > 0, info[col + 2]), "accepted_fraction": float(info[col + 1])}


def log_posterior(model: PlaneModel, state: PlaneState) -> float:
    """Log prior of the state's parameters plus the mixture log likelihood (z integrated out)."""
    from scipy.special import logsumexp

    k = state.k
    lp = float(log_prior(k, state.par, state.hyp, model.pri, model.logpk))
    if model.n:
        comp = state.par[1:k + 1]
        lf = plane.logpdf(model.points(), comp[:, 0:3], comp[:, TH], comp[:, A], comp[:, B], t=comp[:, T])
        lf = lf + np.log(comp[:, W])
        lf = np.column_stack([model.lj + math.log(state.par[0, W]), lf])
        lp += float(np.sum(logsumexp(lf, axis=1)))
    return lp


def run_chain(rng, model: PlaneModel, state: PlaneState, sweeps: int, *, burn: int = 0, thin: int = 1,
              report=None, block: int = 200) -> dict:
    """Run one chain from ``state``; the compiled loop runs in blocks of ``block`` sweeps.

    Parameters
    ----------
    rng : numpy.random.Generator
    model : PlaneModel
    state : PlaneState
        The start (not changed).
    sweeps : int
    burn, thin : int
        Parameter draws are kept from sweep ``burn`` on, every ``thin``-th.
    report : callable, optional
        ``report(n)`` after each block of ``n`` sweeps (progress).

    Returns
    -------
    dict
        ``k`` (S,), ``log_lik`` (S,), ``log_post`` (S,), ``hyp`` (S, 3),
        ``info`` (S, 9) (split/merge, birth/death, merge-split: move id,
        accepted, log ratio), ``par`` (D, k_max + 1, NPAR + 1) kept draws (the last column
        ``N_ALLOC`` the points allocated to each row), ``counts`` (NMOVES, 2)
        proposed/accepted per move, ``state`` the final PlaneState.
    """
    s = state.copy()
    st = s.chain()
    km = model.k_max
    nd = max(0, -(-(sweeps - burn) // thin)) if sweeps > burn else 0
    out = {
        "k": np.zeros(sweeps, dtype=np.int64), "log_lik": np.zeros(sweeps), "log_post": np.zeros(sweeps),
        "hyp": np.zeros((sweeps, s.hyp.shape[0])), "info": np.zeros((sweeps, NINFO)),
        "par": np.full((nd, km + 1, NPAR + 1), np.nan), "counts": np.zeros((NMOVES, 2), dtype=np.int64),
    }
    rec = Record(out["k"], out["log_lik"], out["log_post"], out["hyp"], out["info"], out["par"], out["counts"])
    data, prior, prop = model.kernel_inputs()
    it = 0
    while it < sweeps:
        nb = min(block, sweeps - it)
        run_kernel(rng, data, prior, prop, st, new_scratch(model.n, km), Span(it, nb, burn, thin), rec)
        it += nb
        if report is not None:
            report(nb)
    s.k = int(st.kk[0])
    out["state"] = s
    return out
