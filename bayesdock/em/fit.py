"""One MAP-EM fit at a given K (:func:`fit_em`): starts (random data points, split starts), screening
them, then the best refined to convergence."""

from __future__ import annotations

import math
import time
import warnings
from typing import NamedTuple

import numpy as np

from bayesdock.em.e_step import PARALLEL_MIN_CHUNKS
from bayesdock.em.m_step import log_prior_const, log_prior_terms, mstep, mstep_hyper
from bayesdock.em.result import ConvergenceWarning, EMResult
from bayesdock.em.workspace import Workspace, junk_params
from bayesdock.errors import InputError
from bayesdock.jit import set_threads
from bayesdock.plane import plane_from_scatter, plane_from_scatter_free, wrap_yaw
from bayesdock.priors import PlanePriors
from bayesdock.runtime import configure

#: most threads that screen EM starts at once (on data small enough for the serial E-step)
SCREEN_THREADS = 8


def validate(points, k):
    """Raise an InputError unless ``points`` is a finite (N, 3) array and ``k >= 1``."""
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


def random_init(rng, X, k, priors):
    """A random start at K = k (paper §2.1): means at k distinct data points, uniform yaws, sizes of the
    whole scan's spread, equal object weights after the junk's; returns ``(mu, theta, a, b, w_all)``."""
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


class EMSetup(NamedTuple):
    """What every EM run of one fit shares: the points, the priors, the junk component, the family."""

    X: np.ndarray  # (N, 3)
    priors: PlanePriors
    jm: np.ndarray  # (3,) the junk's mean
    jvar: np.ndarray  # (3,) and variances
    free: bool = False  # the free-thickness family (else t = gamma a)


def run_em(ws, setup: EMSetup, init, max_iter, tol):
    """EM from one start ``(mu, theta, a, b, w_all[, t])`` (a start without t begins at t = gamma a)."""
    mu, theta, a, b, w_all = (np.array(v, dtype=np.float64, copy=True) for v in init[:5])
    p, jm, jvar, free = setup.priors, setup.jm, setup.jvar, setup.free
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
    lp0 = log_prior_const(len(a), p, free)
    sa, sb, stt = p.a_shape, p.b_shape, p.t_shape
    ba, bb, bt = sa * p.a_expected, sb * p.b_expected, stt * p.t_expected
    for it in range(max_iter + 1):
        ll, st = ws.estep((mu, theta, a, b, w_all), p.gamma, (jm, jvar), t if free else None)
        lp = ll + lp0 + log_prior_terms((mu, theta, a, b, t, w_all), free,
                                        (p.alpha, sa, ba, sb, bb, stt, bt, p.kappa_vis))
        hist.append(lp)
        if it > 0 and (lp - lp_prev) <= tol * ws.n:
            converged = True
            break
        if it == max_iter:
            break
        lp_prev = lp
        mstep(st, ws.ref, (mu, theta, a, b, t, w_all), free, mstep_hyper(p))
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
    X = validate(points, k)
    set_threads(threads)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    jm, jvar = junk_params(X, priors) if junk is None else (np.asarray(junk[0], float), np.asarray(junk[1], float))
    ws = Workspace(X, k)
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
        starts.append(random_init(rng, X, k, priors))
    starts.extend(extra_starts or [])
    best = best_of_starts(ws, EMSetup(X, priors, jm, jvar, thickness == "free"), starts, (max_iter, tol, screen_iter),
                          score)
    if warn and not best.converged:
        warnings.warn(f"EM did not converge in {max_iter} iterations (K={k}); raise max_iter or tol",
                      ConvergenceWarning, stacklevel=2)
    best.seconds = time.perf_counter() - t0
    return best


def best_of_starts(ws, setup: EMSetup, starts, schedule, score) -> EMResult:
    """Screen ``starts`` and run the best to convergence (the body of :func:`fit_em`); ``schedule =
    (max_iter, tol, screen_iter)``, ``score`` as :func:`fit_em`'s."""
    max_iter, tol, screen_iter = schedule

    def as_result(out):
        return result_from_run(out, setup)

    # Every start runs `screen_iter` iterations; the best of them (by `score`)
    # is then run to convergence.  Short runs rank starts almost as well as
    # full ones (the ranking is settled once the components have found their
    # planes) at a fraction of the cost.
    short = max_iter if (screen_iter is None or len(starts) == 1) else min(screen_iter, max_iter)
    best, best_score, bi, best_out = None, -np.inf, 0, None
    all_lp = []
    for s_i, out in enumerate(_screen(ws, setup, starts, short, tol)):
        res = as_result(out)
        all_lp.append(res.log_post)
        sc = res.log_post if score is None else score(res)
        if best is None or sc > best_score:
            best, best_score, bi, best_out = res, sc, s_i, out
    if not best.converged and short < max_iter:
        mu, theta, a, b, t, w_all, _, _, hist0, _, nit0 = best_out
        out = run_em(ws, setup, (mu, theta, a, b, w_all, t), max_iter - short, tol)
        best = as_result(out)
        best.history = np.concatenate([hist0[:-1], best.history])
        best.n_iter += nit0
    best.n_init, best.best_init, best.all_log_post = len(starts), bi, all_lp
    return best


def _screen(ws, setup, starts, iters, tol):
    """``run_em`` from every start, in start order; the runs share nothing, so on small data
    (the E-step's serial path) they go to a pool of threads (the compiled kernels release the
    GIL): thread w runs starts w, w + T, w + 2T, ... in its own workspace.  The outputs are
    those of the serial loop, bit for bit: each run is deterministic and independent of the
    others (``tests/unit/test_em.py``).
    """
    import numba

    workers = min(len(starts), numba.get_num_threads(), SCREEN_THREADS)
    if workers < 2 or ws.nchunks >= PARALLEL_MIN_CHUNKS:  # parallel kernels must not run concurrently
        return [run_em(ws, setup, st, iters, tol) for st in starts]
    from concurrent.futures import ThreadPoolExecutor

    out = [None] * len(starts)

    def run(w):
        wsw = ws if w == 0 else ws.twin()
        for i in range(w, len(starts), workers):
            out[i] = run_em(wsw, setup, starts[i], iters, tol)

    with ThreadPoolExecutor(max_workers=workers) as ex:
        list(ex.map(run, range(workers)))
    return out


def result_from_run(out, setup: EMSetup, **extra) -> EMResult:
    """An :class:`EMResult` from :func:`run_em`'s output."""
    X, priors, jm, jvar = setup.X, setup.priors, setup.jm, setup.jvar
    mu, theta, a, b, t, w_all, ll, lp, hist, conv, nit = out
    return EMResult(mu=mu, theta=wrap_yaw(theta), a=a, b=b, weights=w_all[1:].copy(),
                    junk_weight=float(w_all[0]), junk_mean=jm, junk_var=jvar, gamma=priors.gamma, log_lik=ll,
                    log_post=lp, n_iter=nit, converged=conv, history=hist, priors=priors, n_points=X.shape[0],
                    t=t, **extra)
