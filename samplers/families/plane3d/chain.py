"""Running a chain from Python: one sweep, the log posterior of a state, and :func:`run_chain`."""

from __future__ import annotations

import math

import numpy as np

from samplers.families.plane3d.kernel import run_kernel, sweep_kernel
from samplers.families.plane3d.layout import CHUNK, NINFO, NMOVES, NPAR, NSTAT, NU, TH, A, B, T, W
from samplers.families.plane3d.model import PlaneModel, PlaneState
from samplers.families.plane3d.prior import log_prior
from samplers.families.plane3d.wrappers import move_info, scratch_for


def sweep(rng, model: PlaneModel, state: PlaneState):
    """One full sweep. Returns ``(new state, info)`` with the log likelihood and move records."""
    s = state.copy()
    kk = np.array([s.k], dtype=np.int64)
    n = model.n
    nch = max(1, -(-n // CHUNK))
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    info = np.empty(NINFO)
    km = model.k_max
    ll = sweep_kernel(rng, *model.kernel_args(), kk, s.par, s.z, s.stats, s.hyp, *scratch_for(model, s), np.empty(n),
                np.zeros((nch, km + 1, NSTAT)), np.zeros(nch), np.zeros((km + 1, 8)), counts, info,
                np.empty_like(s.par), np.empty_like(s.stats), np.empty_like(s.z), np.empty(NU),
                np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
                np.empty(1))
    s.k = int(kk[0])
    return s, {"log_lik": float(ll), "split_merge": move_info(*info[0:3]), "birth_death": move_info(*info[3:6]),
               "merge_split": move_info(*info[6:9]), "junk": move_info(*info[9:12]),
               "collapsed": {**move_info(info[12], info[13] > 0, info[14]), "accepted_fraction": float(info[13])},
               "mode_jump": {**move_info(info[15], info[16] > 0, info[17]), "accepted_fraction": float(info[16])},
               "counts": counts}


def log_posterior(model: PlaneModel, state: PlaneState) -> float:
    """Log prior of the state's parameters plus the mixture log likelihood (z integrated out)."""
    from scipy.special import logsumexp

    k = state.k
    lp = float(log_prior(k, state.par, state.hyp, model.pri, model.logpk))
    if model.n:
        X = model.points()
        comp = state.par[1:k + 1]
        u = X[:, None, :] - comp[None, :, 0:3]
        c, s = np.cos(comp[:, TH]), np.sin(comp[:, TH])
        ud = c * u[..., 0] + s * u[..., 1]
        un = c * u[..., 1] - s * u[..., 0]
        lf = (-0.5 * (3 * math.log(2 * math.pi) + np.log(comp[:, A]) + np.log(comp[:, T]) + np.log(comp[:, B]))
              - 0.5 * (ud ** 2 / comp[:, A] + un ** 2 / comp[:, T] + u[..., 2] ** 2 / comp[:, B]))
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
    kk = np.array([s.k], dtype=np.int64)
    km = model.k_max
    nd = max(0, -(-(sweeps - burn) // thin)) if sweeps > burn else 0
    out = {
        "k": np.zeros(sweeps, dtype=np.int64), "log_lik": np.zeros(sweeps), "log_post": np.zeros(sweeps),
        "hyp": np.zeros((sweeps, s.hyp.shape[0])), "info": np.zeros((sweeps, NINFO)),
        "par": np.full((nd, km + 1, NPAR + 1), np.nan), "counts": np.zeros((NMOVES, 2), dtype=np.int64),
    }
    it = 0
    while it < sweeps:
        nb = min(block, sweeps - it)
        run_kernel(rng, *model.kernel_args(), kk, s.par, s.z, s.stats, s.hyp, it, nb, burn, thin, out["k"],
             out["log_lik"], out["log_post"], out["hyp"], out["par"], out["info"], out["counts"])
        it += nb
        if report is not None:
            report(nb)
    s.k = int(kk[0])
    out["state"] = s
    return out
