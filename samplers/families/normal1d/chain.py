"""Running the R&G sampler: one chain (:func:`run_chain`) and several (:func:`sample`)."""

from __future__ import annotations

import time

import numpy as np

from bayesdock.errors import InputError
from samplers.chains import run_chains
from samplers.families.normal1d.data import check_data
from samplers.families.normal1d.diagnostics import ess, indicator_ess, prefetch_scipy, rhat
from samplers.families.normal1d.layout import MOVE_BIRTH, MOVE_DEATH, MOVE_MERGE, MOVE_SPLIT, Consts, Trace
from samplers.families.normal1d.priors import Normal1dPriors
from samplers.families.normal1d.result import Rj1dResult, rhat_of_k
from samplers.families.normal1d.sweep import init_state, new_state, run_sweeps


def run_chain(rng, y, sweeps, priors, *, prior_only=False, flags=0, report=None,
              chunk=5000) -> dict:
    """Run one chain of the compiled sampler from R&G's start (k = 1).

    Parameters
    ----------
    rng : numpy.random.Generator
        The chain's generator (advanced in place).
    y : ndarray
        Data, float64.
    sweeps : int
        Number of sweeps to run and record.
    priors : Normal1dPriors
    prior_only : bool
        Switch the likelihood off.
    flags : int
        Testing only: ``BUG_*`` bits select deliberately wrong variants.
    report : callable, optional
        Called with the number of sweeps just done, after each chunk.
    chunk : int
        Sweeps per compiled call (only the progress granularity; results do not
        depend on it).

    Returns
    -------
    dict
        Per-sweep traces ``k``, ``k_empty``, ``loglik``, ``beta``, ``mu_bar`` (mean of
        the means), ``sum_prec`` (sum of the precisions), ``move`` (sweeps, 2: the ids of
        moves (e) and (f)), ``accepted`` (sweeps, 3: means kept in order, (e), (f)),
        ``log_ratio`` (sweeps, 2: log acceptance ratios of (e) and (f)); the final
        state ``final`` (k, w, mu, sigma2, z, beta); ``seconds`` spent in compiled code.
    """
    y = check_data(y)
    n = y.size
    kmax = int(priors.k_max)
    P = priors.as_array()
    lik = 0.0 if prior_only else 1.0
    cst = Consts(y, P, kmax, lik, int(flags))
    st, wk = new_state(n, kmax)
    tr = Trace(k=np.zeros(sweeps, dtype=np.int16), k_empty=np.zeros(sweeps, dtype=np.int16),
               loglik=np.zeros(sweeps), beta=np.zeros(sweeps), mu_bar=np.zeros(sweeps),
               sum_prec=np.zeros(sweeps), move=np.zeros((sweeps, 2), dtype=np.int8),
               accepted=np.zeros((sweeps, 3), dtype=np.bool_), log_ratio=np.zeros((sweeps, 2)))
    t0 = time.perf_counter()
    beta = init_state(rng, cst, st)
    cur = 0
    done = 0
    chunk = max(1, int(chunk))
    while done < sweeps:
        m = min(chunk, sweeps - done)
        cur, beta = run_sweeps(rng, cst, st, wk, cur, beta, (m, done), tr)
        done += m
        if report is not None:
            report(m)
    out = tr._asdict()
    out["seconds"] = time.perf_counter() - t0
    k = int(st.K[cur])
    out["final"] = dict(k=k, w=st.W[cur, :k].copy(), mu=st.MU[cur, :k].copy(),
                        sigma2=st.V[cur, :k].copy(), z=st.Z[cur].copy(), beta=float(beta))
    return out


def _worker(rng, chain, task, report):
    return run_chain(rng, task["y"], task["sweeps"], task["priors"],
                     prior_only=task["prior_only"], flags=task["flags"], report=report)


def sample(y, sweeps, burn, seed, chains=1, priors=None, progress=None, *,
           processes=None, prior_only=False, flags=0) -> Rj1dResult:
    """Sample R&G's posterior (or prior) of a univariate normal mixture with unknown k.

    Parameters
    ----------
    y : array_like
        Data (at least 2 finite values, not all equal when ``priors`` is None).
    sweeps : int
        Sweeps per chain, burn-in included.
    burn : int
        Sweeps discarded from each chain for the summaries (``0 <= burn < sweeps``).
    seed : int, None or SeedSequence
        Chain ``c`` uses ``default_rng(seed).spawn(chains)[c]``: the same seed gives
        the same result, whatever ``processes``.
    chains : int
    priors : Normal1dPriors, optional
        Default: :meth:`Normal1dPriors.from_data` (R&G's defaults).
    progress : bool, optional
        Progress bar (default: when stderr is a terminal).
    processes : int, optional
        Worker processes (default: one per core, at most ``chains``).
    prior_only : bool
        Switch the likelihood off (prior recovery checks).
    flags : int
        Testing only; 0 is the correct sampler.

    Returns
    -------
    Rj1dResult
    """
    t0 = time.perf_counter()
    y = check_data(y)
    try:
        sweeps, burn, chains = int(sweeps), int(burn), int(chains)
    except (TypeError, ValueError):
        raise InputError("sweeps, burn and chains must be integers") from None
    if sweeps < 1:
        raise InputError(f"sweeps must be >= 1, got {sweeps}")
    if not 0 <= burn < sweeps:
        raise InputError(f"burn must be in 0..sweeps-1 (sweeps = {sweeps}), got {burn}")
    if chains < 1:
        raise InputError(f"chains must be >= 1, got {chains}")
    priors = (Normal1dPriors.from_data(y) if priors is None else priors).validate()
    task = dict(y=y, sweeps=sweeps, priors=priors, prior_only=bool(prior_only), flags=int(flags))
    if sweeps - burn >= 4:  # the diagnostics will rank-normalise: their SciPy imports meanwhile
        prefetch_scipy()
    outs = run_chains(_worker, task, seed=seed, chains=chains, processes=processes,
                      total_sweeps_per_chain=sweeps, progress=progress, desc="rj1d")

    def stack(key):  # (chains, sweeps, ...); one chain's trace as it is, without a copy
        return outs[0][key][None] if len(outs) == 1 else np.stack([o[key] for o in outs])

    k = stack("k")
    move, accd = stack("move"), stack("accepted")
    kp = k[:, burn:].astype(np.int64)
    k_post, mcse = _k_posterior(kp, int(priors.k_max))
    acceptance, proposed = _acceptance(move[:, burn:], accd[:, burn:])
    return Rj1dResult(
        n=int(y.size), sweeps=sweeps, burn=burn, chains=chains,
        seed=seed, priors=priors, prior_only=bool(prior_only),
        k=k, k_empty=stack("k_empty"), loglik=stack("loglik"), beta=stack("beta"),
        mu_bar=stack("mu_bar"), sum_prec=stack("sum_prec"), move=move, accepted=accd,
        log_ratio=stack("log_ratio"), k_posterior=k_post, acceptance=acceptance,
        proposed=proposed, rhat_k=rhat_of_k(kp, rhat), ess_k=ess(kp), mcse=mcse,
        seconds=time.perf_counter() - t0,
        kernel_seconds=[float(o["seconds"]) for o in outs],
        final=[o["final"] for o in outs],
    )


def _k_posterior(kp, k_max):
    """p(k | y) from the kept draws ``kp`` (chains, draws) and each probability's Monte Carlo
    standard error (from the ESS of its indicator)."""
    counts = np.bincount(kp.ravel(), minlength=k_max + 1)
    total = kp.size
    kmax_seen = int(kp.max())
    k_post = {j: counts[j] / total for j in range(1, kmax_seen + 1)}
    ess_of = indicator_ess(kp, [j for j, p in k_post.items() if 0.0 < p < 1.0])
    mcse = {}
    for j, p in k_post.items():
        if 0.0 < p < 1.0:
            e = ess_of[j]
            mcse[j] = float(np.sqrt(p * (1 - p) / e)) if e > 0 else float("nan")
        else:
            mcse[j] = 0.0
    return k_post, mcse


def _acceptance(mv, ac):
    """Acceptance rate and number of proposals of split, merge, birth and death (and the rate at
    which the means' draw stayed in order) from the kept sweeps' move ids ``mv`` and flags ``ac``."""
    acceptance, proposed = {}, {}
    for name, mid, col in (("split", MOVE_SPLIT, 0), ("merge", MOVE_MERGE, 0),
                           ("birth", MOVE_BIRTH, 1), ("death", MOVE_DEATH, 1)):
        sel = mv[..., col] == mid
        proposed[name] = int(sel.sum())
        acceptance[name] = float(ac[..., col + 1][sel].mean()) if sel.any() else float("nan")
    acceptance["means_in_order"] = float(ac[..., 0].mean())
    return acceptance, proposed
