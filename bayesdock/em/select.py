"""Choosing K (:func:`select_k`): EM over a range of K on a subsample, the best refined on all points,
starts from a previous scan's fit."""

from __future__ import annotations

import time
import warnings

import numpy as np

from bayesdock.em.fit import EMSetup, best_of_starts, fit_em, result_from_run, run_em, split_starts, validate
from bayesdock.em.m_step import log_prior
from bayesdock.em.result import ConvergenceWarning, EMResult, EMSelection
from bayesdock.em.workspace import Workspace, junk_params
from bayesdock.errors import InputError
from bayesdock.priors import PlanePriors
from bayesdock.runtime import configure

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
    ws = Workspace(X, fit.k)
    tf = fit.t if fit.free else None
    ll, _ = ws.estep((fit.mu, fit.theta, fit.a, fit.b, w_all), fit.gamma, (fit.junk_mean, fit.junk_var), tf)
    lp = ll + log_prior(fit.mu, fit.theta, fit.a, fit.b, w_all, fit.priors, tf)
    return EMResult(mu=fit.mu, theta=fit.theta, a=fit.a, b=fit.b, weights=fit.weights, junk_weight=fit.junk_weight,
                    junk_mean=fit.junk_mean, junk_var=fit.junk_var, gamma=fit.gamma, log_lik=ll, log_post=lp,
                    n_iter=fit.n_iter, converged=fit.converged, history=fit.history, priors=fit.priors,
                    n_points=X.shape[0], n_init=fit.n_init, best_init=fit.best_init, all_log_post=fit.all_log_post,
                    seconds=fit.seconds, search_points=search_points, t=fit.t)


def _refine(fit: EMResult, points, prev: EMResult | None, extra, schedule, score) -> EMResult:
    """The fit for K on all of ``X`` after the search on the subsample ``S`` (``points = (X, S)``;
    ``schedule = (max_iter, tol, screen_iter)``).

    Candidates: the search's fit (``fit``), the ``extra`` starts and, when the
    refined fit for K - 1 (``prev``) is at hand, the cuts of its heaviest
    components (:func:`split_starts`, cut by its labels on all the points).
    With several, each runs ``screen_iter`` iterations on ``S`` and ``score``
    (on all the points) picks one; that one runs EM on all the points to
    convergence.
    """
    X, S = points
    max_iter, tol, screen_iter = schedule
    t0 = time.perf_counter()
    p = fit.priors
    starts = [fit.start()]
    starts += list(extra)
    if prev is not None and prev.k == fit.k - 1:
        starts += split_starts(prev, X, max_children=6)
    start, bi = starts[0], 0
    if len(starts) > 1:
        c = best_of_starts(Workspace(S, fit.k), EMSetup(S, p, fit.junk_mean, fit.junk_var, fit.free), starts,
                           (screen_iter or max_iter, tol, None), score)
        start, bi = c.start(), c.best_init
    setup = EMSetup(X, p, fit.junk_mean, fit.junk_var, fit.free)
    out = run_em(Workspace(X, fit.k), setup, start, max_iter, tol)
    return result_from_run(out, setup, n_init=len(starts), best_init=bi, seconds=fit.seconds + time.perf_counter() - t0)


def _previous_start(previous, priors):
    """A full start ``(mu, theta, a, b, w_all[, t])`` from ``select_k``'s ``previous``."""
    pm, pt, pa, pb = (np.asarray(v, dtype=np.float64) for v in previous[:4])
    k = len(pm)
    w0 = priors.junk_weight_init
    tt = None if len(previous) < 5 or previous[4] is None else np.asarray(previous[4], dtype=np.float64)
    return (pm, pt, np.maximum(pa, priors.a_crit), np.maximum(pb, priors.b_crit),
            np.concatenate([[w0], np.full(k, (1 - w0) / k)]), tt)


def _score(fit: EMResult, criterion: str, X) -> float:
    """``fit``'s criterion on the points ``X``: ``"bic"`` or ``"fbic"`` (see :func:`select_k`)."""
    return fit.bic() if criterion == "bic" else fit.fbic(X)


def _k_values(X, k_range, priors: PlanePriors, criterion: str) -> list:
    """The K that :func:`select_k` may try (at least 2 points per component), its arguments checked."""
    if k_range is None:
        k_range = range(1, int(priors.k_max) + 1)
    k_range = [k for k in k_range if 2 * k <= X.shape[0]]
    if not k_range:
        raise InputError(f"{X.shape[0]} points are too few for any number of components")
    if criterion not in ("bic", "fbic"):
        raise InputError(f"unknown criterion {criterion!r} (known: fbic, bic)")
    return k_range


def _search_set(X, k_range, priors: PlanePriors, search_points, kw: dict):
    """``(S, sub)``: the points the search over K runs on and whether they are a subsample of ``X``
    (then the whole scan's junk goes into ``kw``)."""
    n = X.shape[0]
    sub = search_points is not None and n > 2 * search_points
    if not sub:
        return X, False
    if search_points < 2 * max(k_range):
        raise InputError(f"search_points = {search_points} is too few for K up to {max(k_range)}")
    Xv = validate(X, 1)
    kw["junk"] = junk_params(Xv, priors)
    return Xv[_search_subsample(n, search_points)], True


def _search(points, k_range, priors: PlanePriors, rng, *, criterion, n_init, patience, previous, thickness,
            progress, search_points, kw) -> tuple[dict, dict]:
    """``(fits, scores)`` of the search over K on ``S`` (``points = (X, S, sub)``, ``sub``: S a
    subsample of X), each fit scored on all of ``X``; it stops after ``patience`` K without a better score
    (past the K of ``previous``)."""
    X, S, sub = points
    fits, scores = {}, {}
    it = k_range
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(k_range, desc="EM over K", leave=False)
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
        scores[k] = _score(fits[k], criterion, X)
        if scores[k] < best_score:
            best_score, since_best = scores[k], 0
        else:
            since_best += 1
            if (patience is not None and since_best >= patience
                    and (previous is None or k >= len(previous[0]))):
                break
    return fits, scores


def _refine_best(fits: dict, scores: dict, points, previous, priors: PlanePriors, *, criterion, refine_k,
                 kw) -> list:
    """The K refined on all of ``X`` after a search on the subsample ``S`` (``points = (X, S)``): the
    ``refine_k`` best, smallest first, then any unrefined K that scores best; ``fits`` and ``scores``
    are updated in place."""
    X, S = points
    refined = []
    max_iter, tol, screen_iter = kw.get("max_iter", 300), kw.get("tol", 1e-6), kw.get("screen_iter", 60)
    rank_all = None if criterion == "bic" else (lambda r: -r.fbic(X))
    todo = sorted(scores, key=scores.get)[:max(1, refine_k)]
    while todo:
        for k in sorted(todo):  # K - 1 first: its cuts are starts for K
            ex = [] if previous is None or len(previous[0]) != k else [_previous_start(previous, priors)]
            fits[k] = _refine(fits[k], (X, S), fits[k - 1] if k - 1 in refined else None, ex,
                              (max_iter, tol, screen_iter), rank_all)
            scores[k] = _score(fits[k], criterion, X)
            refined.append(k)
        bk = min(scores, key=scores.get)
        todo = [] if bk in refined else [bk]
    return refined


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
    k_range = _k_values(X, k_range, priors, criterion)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    S, sub = _search_set(X, k_range, priors, search_points, kw)
    fits, scores = _search((X, S, sub), k_range, priors, rng, criterion=criterion, n_init=n_init, patience=patience,
                           previous=previous, thickness=thickness, progress=progress, search_points=search_points,
                           kw=kw)
    refined = (_refine_best(fits, scores, (X, S), previous, priors, criterion=criterion, refine_k=refine_k, kw=kw)
               if sub else [])
    best_k = min(scores, key=scores.get)
    return EMSelection(fits=fits, scores=scores, criterion=criterion, best_k=best_k,
                       search_points=S.shape[0], refined=tuple(sorted(refined)))
