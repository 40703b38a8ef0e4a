r"""Reversible-jump MCMC over plane mixtures (Richardson & Green 1997 for the plane family).

:func:`sample_planes` is the public entry point: it starts every chain from a
MAP-EM fit (different K around the BIC choice, allocations drawn from the
fit's responsibilities), runs the compiled sweeps of
:mod:`samplers.families.plane3d` in parallel processes (one child generator
per chain, so the result depends only on the seed) and returns a
:class:`~samplers.posterior.PlanePosterior`.

Each sweep is (e) split/merge, (f) birth/death, (a) weights, (b) means, yaws
and sizes, (d) the hyperparameters, (c) allocations; the derivations are in
``docs/rjmcmc_plane.md``.
"""

from __future__ import annotations

import os
import time
import warnings

import numpy as np

from bayesdock.em import ConvergenceWarning, EMResult, EMSelection, select_k
from bayesdock.errors import InputError
from bayesdock.priors import PlanePriors
from samplers.chains import default_processes, run_chains
from samplers.families import plane3d
from samplers.posterior import PlanePosterior

__all__ = ["sample_planes", "em_starts"]


def _validate(points) -> np.ndarray:
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {X.shape}")
    if X.shape[0] < 2:
        raise InputError(f"need at least 2 points, got {X.shape[0]}")
    if not np.all(np.isfinite(X)):
        raise InputError("points contain NaN or inf")
    if np.all(np.ptp(X, axis=0) == 0):
        raise InputError("all points are identical")
    return np.ascontiguousarray(X)


def em_starts(points, priors: PlanePriors, init=None, *, seed=0, n_init: int = 4,
              k_range=None) -> list[EMResult]:
    """MAP-EM fits to start chains from, best first.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    priors : PlanePriors
    init : EMSelection or list of EMResult, optional
        Fits to use (default: :func:`bayesdock.em.select_k` over
        ``k_range``, by default ``1..min(k_max, 8)`` and at most N/2).
    seed : int
    n_init : int
        EM restarts per K.

    Returns
    -------
    list of EMResult
        Ordered by distance of K from the selected one: best, best+1,
        best-1, best+2, ...  (chain c starts from entry ``c % len``).
    """
    if isinstance(init, EMSelection):
        fits, best = init.fits, init.best_k
    elif init is not None:
        lst = [init] if isinstance(init, EMResult) else list(init)
        if not lst:
            raise InputError("init: empty list of EM fits")
        return [f for f in lst if f.k <= priors.k_max] or lst[:1]
    else:
        n = np.asarray(points).shape[0]
        if k_range is None:
            k_range = range(1, max(1, min(int(priors.k_max), 8, n // 2)) + 1)
        import numba

        from bayesdock._jit import set_threads

        prev = numba.get_num_threads()
        # one thread below 64k points: a parallel launch costs more than the
        # pass, and far more on a loaded machine (select_k on 9k points: 7 s
        # with one thread, 73 s with two on a busy 2-core box); results do not
        # depend on the thread count
        threads = 1 if n < 65536 else None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                sel = select_k(points, k_range, priors, n_init=n_init, seed=seed, threads=threads)
        finally:
            set_threads(prev)
        fits, best = sel.fits, sel.best_k
    ks = sorted((k for k in fits if k <= priors.k_max), key=lambda k: (abs(k - best), -k))
    if not ks:
        raise InputError(f"no EM fit with k <= k_max = {priors.k_max}")
    return [fits[k] for k in ks]


def _all_fits(init, starts) -> list[EMResult]:
    """Every EM fit available: all K of a selection (not only the chains' starts)."""
    if isinstance(init, EMSelection):
        return [init.fits[k] for k in sorted(init.fits)]
    return list(starts)


def _worker(rng, chain, task, report):
    """One chain: start from its EM fit, run the compiled sweeps."""
    import numba

    from bayesdock._jit import set_threads

    prev = numba.get_num_threads()
    set_threads(task["threads"])
    try:
        model = task["model"]
        fit = task["starts"][chain % len(task["starts"])]
        state = plane3d.state_from_em(rng, model, fit)
        t0 = time.perf_counter()
        out = plane3d.run_chain(rng, model, state, task["sweeps"], burn=task["burn"], thin=task["thin"],
                                report=report)
    finally:
        set_threads(prev)
    out["seconds"] = time.perf_counter() - t0
    out["start_k"] = fit.k
    out.pop("state")
    return out


def sample_planes(points, priors: PlanePriors | None = None, *, chains: int = 4, sweeps: int = 2000,
                  burn: int | None = None, thin: int = 1, seed=0, init=None, processes: int | None = None,
                  progress: bool | None = None, prior_only: bool = False, box=None,
                  thickness: str = "free") -> PlanePosterior:
    """Sample the posterior of the plane mixture with an unknown number of components.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        The scan (metres; x right, y forward, z up, sensor at the origin).
    priors : PlanePriors, optional
    chains : int
        Independent chains, each from a different EM start.
    sweeps : int
        Sweeps per chain (burn-in included).
    burn : int, optional
        Sweeps discarded (default ``sweeps // 4``).
    thin : int
        Keep every ``thin``-th post-burn sweep's parameters.
    seed : int
        The run's seed: EM restarts and chain c's generator
        (``default_rng(seed).spawn(chains)[c]``) derive from it.
    init : EMSelection or list of EMResult, optional
        EM fits to start from (default: :func:`em_starts`).
    processes : int, optional
        Worker processes (default one per core, at most ``chains``).
    progress : bool, optional
        Progress bar (default: when stderr is a terminal).
    prior_only : bool
        Switch the likelihood off: the chains then sample the prior (a check).
    box : ndarray of shape (2, 3), optional
        The means' uniform prior box (default: the bounding box enlarged by
        10 % of the range + 0.1 m per side).
    thickness : {"free", "fixed"}
        The component family: ``"free"`` (default) samples each component's
        thickness t; ``"fixed"`` is the paper's t = gamma a, whose p(k) runs to
        k_max on real scenes (``docs/rjmcmc_plane.md`` §8, §10).

    Returns
    -------
    PlanePosterior
    """
    t0 = time.perf_counter()
    X = _validate(points)
    priors = priors or PlanePriors()
    if sweeps < 1 or chains < 1 or thin < 1:
        raise InputError("sweeps, chains and thin must be >= 1")
    burn = sweeps // 4 if burn is None else int(burn)
    if not 0 <= burn < sweeps:
        raise InputError(f"burn must be in [0, sweeps), got {burn}")
    if thickness not in plane3d.THICKNESS:
        raise InputError(f"thickness must be one of {', '.join(plane3d.THICKNESS)}, got {thickness!r}")
    starts = em_starts(X, priors, init, seed=seed)
    # the junk birth/death move proposes components like those of the EM fits
    library = plane3d.library_from_fits(X, _all_fits(init, starts), priors)
    model = plane3d.make_model(X, priors, box=box, prior_only=prior_only, thickness=thickness, library=library)
    nproc = default_processes(chains) if processes is None else max(1, int(processes))
    threads = max(1, (os.cpu_count() or 1) // nproc)
    task = {"model": model, "starts": starts, "sweeps": int(sweeps), "burn": burn, "thin": int(thin),
            "threads": threads}
    res = run_chains(_worker, task, seed=seed, chains=chains, processes=nproc, total_sweeps_per_chain=sweeps,
                     progress=progress, desc="RJMCMC")
    return PlanePosterior.from_chains(res, model=model, burn=burn, thin=int(thin), seed=seed,
                                      seconds=time.perf_counter() - t0, prior_only=prior_only)
