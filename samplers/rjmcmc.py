r"""Reversible-jump MCMC over plane mixtures (Richardson & Green 1997 for the plane family).

:func:`sample_planes` is the public entry point: it starts every chain from a
MAP-EM fit (different K around the BIC choice, allocations drawn from the
fit's responsibilities), runs the compiled sweeps of
:mod:`samplers.families.plane3d` in parallel threads of this process (one child generator
per chain, so the result depends only on the seed, not on the threads or processes:
:mod:`samplers.chains`) and returns a
:class:`~samplers.posterior.PlanePosterior`.

Each sweep is (e) split/merge, (f) birth/death, (h) junk birth/death, (g)
merge-split (off by default), (i) split/merge and (j) re-partition with the
allocations summed out (off by default, ``collapsed=True``), (a) weights, (b) means, yaws and sizes, (d) the
hyperparameters, (c) allocations; the derivations are in
``docs/rjmcmc_plane.md``.

Long runs: each chain runs in blocks of ``checkpoint_every`` sweeps and hands
every finished block (outputs, sampler state, generator state) to the parent,
which can keep them in a checkpoint file (:mod:`samplers.checkpoint`).  A
block boundary is invisible to the chain (the compiled sweeps draw from the
chain's own ``numpy.random.Generator``, whose state is carried along with the
sampler state), so a run resumed from a checkpoint (``resume=True``) is
bit-identical to an uninterrupted one.  Ctrl-C stops the workers, keeps every
finished block and raises :class:`SamplingInterrupted`.

Six options of :func:`sample_planes` in full (its docstring sums them up):

thickness : {"free", "fixed"}
    The component family: ``"free"`` (default) samples each component's
    thickness t; ``"fixed"`` is the paper's t = gamma a, whose p(k) runs to
    k_max on real scenes (``docs/rjmcmc_plane.md`` §8, §10).
checkpoint : str or Path, optional
    Checkpoint file (see :mod:`samplers.checkpoint`), rewritten as the
    chains go (after every ``checkpoint_every`` sweeps of a chain), when
    the run ends, and on Ctrl-C.  Without ``resume`` it must not exist yet.
checkpoint_every : int, optional
    Sweeps per block.  Default :data:`DEFAULT_CHECKPOINT_EVERY`, with the
    file then rewritten at most every :data:`DEFAULT_CHECKPOINT_SECONDS`
    seconds; given, the file is rewritten after every block.  Blocks do
    not change the chains.
resume : bool
    Continue the run in ``checkpoint``: the result equals that of one
    uninterrupted run with these arguments, bit for bit.  The data, seed,
    chains, priors, ``prior_only``, box, ``thickness`` and the EM fits (through
    the model they shape) must be the checkpoint's (else ``InputError``);
    ``sweeps`` may be larger than the checkpoint's (the run is extended) but
    not smaller than a chain's finished sweeps; ``burn`` and ``thin`` may
    change when the draws the checkpoint kept cover the new ones.
collapsed : bool
    Also run the split/merge and re-partition moves with the allocations
    summed out, with the vertical split map (``docs/rjmcmc_plane.md`` §14).
    Off by default: they let the chains leave their EM starts, and under
    the default priors the chains then climb to pieces of single scan rings
    (p(k) towards k_max), at an O(NK) pass per attempt.
mode_jump : bool
    Also run the mode jump (k) of ``docs/rjmcmc_plane.md`` §15: before the chains, a
    short pilot run of the chains' sampler (with the collapsed moves when
    ``collapsed``) from each distinct EM start (:data:`JUMP_PILOT_SWEEPS` sweeps, one
    after another in this process, on generator ``chains`` of the seed's children)
    gives one mode each (:func:`plane3d.jump_library`); every sweep of every chain
    then proposes a whole new state from one of those modes, so chains started in
    different modes can meet in the best of them.  Modes the pilots did not find
    are out of its reach.  The pilots are a function of the data, the seed and
    ``chains``, so a resumed run rebuilds the same library.  Off by default (§15).
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numba
import numpy as np

from bayesdock import __version__
from bayesdock.em import ConvergenceWarning, EMResult, EMSelection, select_k
from bayesdock.errors import InputError
from bayesdock.jit import set_threads
from bayesdock.priors import PatchPriors, PlanePriors
from bayesdock.runtime import configure, cores
from samplers import checkpoint as ckpt
from samplers import stacking
from samplers.chains import ChainsInterrupted, chain_generators, chain_workers, default_workers, run_chains
from samplers.families import plane3d
from samplers.families.patch import model as pm
from samplers.families.patch import modes
from samplers.families.patch import select as patch_select
from samplers.posterior import PatchPosterior, PlanePosterior

__all__ = ["sample_planes", "em_starts", "stack_chains", "chain_loo", "SamplingInterrupted"]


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


def _block(rng, model, state, start: int, nb: int, burn: int, thin: int, report):
    """Sweeps ``start .. start + nb - 1`` of a chain as one :func:`plane3d.run_chain` call.

    The draws it keeps are those of the whole run (sweep ``it >= burn`` with
    ``(it - burn) % thin == 0``): inside the block they start at the first such
    sweep at or after ``start``.
    """
    first = burn if start <= burn else burn + -(-(start - burn) // thin) * thin
    return plane3d.run_chain(rng, model, state, nb, burn=first - start, thin=thin, report=report)


def _worker(rng, chain, task, report):
    """One chain in blocks of ``task["every"]`` sweeps, each sent to the parent when done.

    Starts from its EM fit (or from ``task["resume"][chain]``: the state after
    sweep ``done``, ``rng`` already moved on to match).  A block's message holds
    its outputs, the state and generator state at its end and the sweep count.
    """
    prev = numba.get_num_threads()
    set_threads(task["threads"])
    try:
        model, sweeps, burn, thin = task["model"], task["sweeps"], task["burn"], task["thin"]
        res = task["resume"][chain]
        if res is not None and res["done"] > 0:
            state, done, start_k = res["state"], int(res["done"]), int(res["start_k"])
        else:
            fit = task["starts"][chain % len(task["starts"])]
            state, done, start_k = plane3d.state_from_em(rng, model, fit), 0, int(fit.k)
        while done < sweeps:
            nb = min(task["every"], sweeps - done)
            t0 = time.perf_counter()
            out = _block(rng, model, state, done, nb, burn, thin, report)
            state = out.pop("state")
            for key, v in out.items():
                rows = np.shape(v)[0] if np.ndim(v) else None
                if key not in ckpt.SUM_KEYS and key not in ckpt.DRAW_KEYS and rows != nb:
                    raise RuntimeError(f"run_chain output {key!r} is neither per sweep nor known to "
                                       "samplers.checkpoint (add it to SUM_KEYS or DRAW_KEYS)")
            done += nb
            report.send({"done": done, "start_k": start_k, "seconds": time.perf_counter() - t0,
                         "rng": rng.bit_generator.state, "state": state, "block": out})
    finally:
        set_threads(prev)
    return {"done": done}


#: sweeps per block (and per checkpoint) when ``checkpoint_every`` is not given
DEFAULT_CHECKPOINT_EVERY = 200
#: with the default block size, the checkpoint file is rewritten at most this often (seconds)
DEFAULT_CHECKPOINT_SECONDS = 30.0


class SamplingInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) stopped :func:`sample_planes`; what was sampled is kept.

    Attributes
    ----------
    done : list of int
        Sweeps each chain finished.
    sweeps : int
        Sweeps per chain the run was asked for.
    checkpoint : str or None
        The checkpoint holding every finished sweep (None when none was asked for).
    posterior : PlanePosterior or None
        The chains up to the sweep all of them reached (None if that is not past burn-in).
    """

    def __init__(self, message, *, done, sweeps, checkpoint, posterior):
        super().__init__(message)
        self.done, self.sweeps, self.checkpoint, self.posterior = done, sweeps, checkpoint, posterior


def _settings(X, model, priors, *, seed, chains, sweeps, burn, thin, prior_only, thickness) -> dict:
    return {"sampler": "samplers.rjmcmc/plane3d", "seed": ckpt.seed_key(seed), "chains": int(chains),
            "sweeps": int(sweeps), "burn": int(burn), "thin": int(thin), "priors": priors.to_dict(),
            "prior_only": bool(prior_only), "thickness": str(thickness), "n_points": int(X.shape[0]),
            "data_sha256": ckpt.data_digest(X), "model_sha256": ckpt.model_digest(model)}


class _Checkpointer:
    """Collects the chains' blocks in the parent and writes the checkpoint file when due."""

    def __init__(self, path, settings, records, min_interval):
        self.path, self.settings, self.records = path, settings, records
        self.min_interval = float(min_interval)
        self.dirty, self.last = False, time.monotonic()

    def on_message(self, chain, msg):
        self.records[chain].add_block(msg)
        self.dirty = True

    def maybe_write(self):
        if self.dirty and self.path is not None and time.monotonic() - self.last >= self.min_interval:
            self.write()

    def write(self):
        if self.path is None:
            return

        ckpt.save(self.path, self.settings, self.records, info={"bayesdock": __version__})
        self.dirty, self.last = False, time.monotonic()


@dataclasses.dataclass(frozen=True)
class _Run:
    """How the chains of :func:`sample_planes` or :func:`sample_patches` run: their arguments, checked."""

    seed: object
    chains: int
    sweeps: int
    burn: int
    thin: int
    prior_only: bool
    threads: int | None
    processes: int | None
    progress: bool | None
    checkpoint: object
    checkpoint_every: int | None
    resume: bool


def default_burn(sweeps: int) -> int:
    """The burn-in of a run that names none: a quarter of the sweeps."""
    return int(sweeps) // 4


def _run_args(*, family, seed, chains, sweeps, burn, thin, prior_only, processes, progress, checkpoint,
              checkpoint_every, resume, thickness=None, threads=None) -> _Run:
    """The run's arguments, checked in turn (``InputError`` on the first that is wrong; the plane
    ``family``'s ``thickness`` too); ``burn`` by default ``sweeps // 4``."""
    if sweeps < 1 or chains < 1 or thin < 1:
        raise InputError("sweeps, chains and thin must be >= 1")
    burn = default_burn(sweeps) if burn is None else int(burn)
    if not 0 <= burn < sweeps:
        raise InputError(f"burn must be in [0, sweeps), got {burn}")
    if checkpoint_every is not None and int(checkpoint_every) < 1:
        raise InputError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    if family == "plane" and thickness not in plane3d.THICKNESS:
        raise InputError(f"thickness must be one of {', '.join(plane3d.THICKNESS)}, got {thickness!r}")
    if resume and checkpoint is None:
        raise InputError("resume needs a checkpoint file")
    if threads is not None and processes is not None:
        raise InputError("give threads or processes, not both")
    return _Run(seed=seed, chains=chains, sweeps=int(sweeps), burn=burn, thin=int(thin), prior_only=prior_only,
                threads=threads, processes=processes, progress=progress, checkpoint=checkpoint,
                checkpoint_every=checkpoint_every, resume=resume)


def _open_checkpoint(run: _Run, state_type):
    """``(settings, chain records)`` of the checkpoint to resume, else ``(None, None)`` (a new
    checkpoint file checked not to exist yet)."""
    if run.resume:
        return ckpt.load(run.checkpoint, state_type)
    if run.checkpoint is not None:
        ckpt.precheck(run.checkpoint, resume=False)
    return None, None


def _resumed_records(run: _Run, saved, records, settings):
    """The checkpoint's chain records, checked against this run's ``settings`` (``InputError`` where
    they differ) and their kept draws rebased onto this run's burn-in and thinning."""
    ckpt.check_settings(run.checkpoint, saved, settings)
    most = max(r.done for r in records)
    if most > run.sweeps:
        raise InputError(f"checkpoint has {most} sweeps of a chain, more than the {run.sweeps} asked for "
                         "(ask for at least as many)", run.checkpoint)
    for r in records:
        if not r.rebase_draws(int(saved["burn"]), int(saved["thin"]), run.burn, run.thin):
            raise InputError(f"checkpoint does not match this run: its draws (burn {saved['burn']}, thin "
                             f"{saved['thin']}) do not hold those of burn {run.burn}, thin {run.thin}", run.checkpoint)
    return records


def _chain_backend(n_chains: int, run: _Run) -> tuple[str, int]:
    """Where the ``n_chains`` unfinished chains run, ``(backend, workers)``
    (:func:`samplers.chains.chain_workers`; by default one thread per core, :func:`default_workers`)."""
    if run.threads is None and run.processes is None:
        return chain_workers(n_chains, threads=default_workers(n_chains))
    return chain_workers(n_chains, threads=run.threads, processes=run.processes)


def _backend_args(backend: str, workers: int) -> dict:
    """:func:`run_chains`' arguments for the choice of :func:`_chain_backend` (it was made once)."""
    return {"processes": workers} if backend == "processes" else {"threads": workers if backend == "threads" else 1}


def _run_blocks(worker, model, starts, records, settings, run: _Run) -> None:
    """The unfinished chains run (``worker`` in :func:`run_chains`' threads or processes, in blocks of
    ``checkpoint_every`` sweeps, into ``records``), then the checkpoint file is written; on Ctrl-C it
    is written and :class:`ChainsInterrupted` raised again."""
    every = int(run.checkpoint_every) if run.checkpoint_every is not None else DEFAULT_CHECKPOINT_EVERY
    min_interval = 0.0 if run.checkpoint_every is not None else DEFAULT_CHECKPOINT_SECONDS
    writer = _Checkpointer(run.checkpoint, settings, records, min_interval)
    todo = [r.done < run.sweeps for r in records]
    if any(todo):
        backend, nw = _chain_backend(sum(todo), run)
        # the cores shared out: each chain's parallel kernels get cores / concurrent chains threads
        threads = max(1, cores() // nw)
        task = {"model": model, "starts": starts, "sweeps": run.sweeps, "burn": run.burn, "thin": run.thin,
                "threads": threads, "every": every,
                "resume": [{"done": r.done, "state": r.state, "start_k": r.start_k} if r.done else None
                           for r in records]}
        try:
            run_chains(worker, task, seed=run.seed, chains=run.chains, **_backend_args(backend, nw),
                       total_sweeps_per_chain=run.sweeps, progress=run.progress, desc="RJMCMC",
                       rng_states=[r.rng for r in records], initial_sweeps=[r.done for r in records],
                       on_message=writer.on_message, on_idle=writer.maybe_write)
        except ChainsInterrupted:
            writer.write()
            raise
    writer.write()  # the finished run: resumable to extend it


def _plane_model(X, priors, init, run: _Run, *, box, thickness, collapsed, mode_jump):
    """``(model, EM starts, generators)`` of :func:`sample_planes`: the model's junk library from the
    EM fits, its mode jump's from pilot runs when ``mode_jump``; the seed's children."""
    starts = em_starts(X, priors, init, seed=run.seed)
    # the junk birth/death move proposes components like those of the EM fits
    library = plane3d.library_from_fits(X, _all_fits(init, starts), priors)
    model = plane3d.make_model(X, priors, box=box, prior_only=run.prior_only, thickness=thickness, library=library,
                               tune=plane3d.collapsed_tune() if collapsed else None)
    # one spawn of the seed: child c drives chain c; child `chains`, the mode jump's pilots
    chains = run.chains
    gens = chain_generators(run.seed, chains + 1 if mode_jump else chains)
    if mode_jump:
        library = jump_pilots(model, [starts[c % len(starts)] for c in range(chains)], gens[chains])
        if library[1].shape[0] == 0:  # stacklevel: sample_planes' caller
            warnings.warn("mode_jump: no pilot run gave a mode (too few draws at one k, or k above "
                          f"{plane3d.JUMP_KMAX}); sampling without the jump", RuntimeWarning, stacklevel=3)
        model = plane3d.with_jump(model, library)
    return model, starts, gens


def sample_planes(points, priors: PlanePriors | None = None, *, chains: int = 4, sweeps: int = 2000,
                  burn: int | None = None, thin: int = 1, seed=0, init=None, threads: int | None = None,
                  processes: int | None = None, progress: bool | None = None, prior_only: bool = False, box=None,
                  thickness: str = "free", checkpoint=None, checkpoint_every: int | None = None,
                  resume: bool = False, collapsed: bool = False, mode_jump: bool = False) -> PlanePosterior:
    """Sample the posterior of the plane mixture with an unknown number of components.

    The module docstring describes the last six options in full.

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
        The run's seed: EM restarts and chain c's generator (``default_rng(seed).spawn(chains)[c]``) derive from it.
    init : EMSelection or list of EMResult, optional
        EM fits to start from (default: :func:`em_starts`).
    threads, processes : int, optional
        Chains in threads of this process, one per core by default (``threads=1``: one after another), or
        in ``processes`` spawned processes (scripts then need the main guard); the same result each way.
    progress : bool, optional
        Progress bar (default: when stderr is a terminal).
    prior_only : bool
        Switch the likelihood off: the chains then sample the prior (a check).
    box : ndarray of shape (2, 3), optional
        The means' uniform prior box (default: the bounding box enlarged by 10 % of the range + 0.1 m per side).
    thickness : {"free", "fixed"}
        ``"free"`` (default) samples each component's thickness t; ``"fixed"``: the paper's t = gamma a.
    checkpoint : str or Path, optional
        Checkpoint file, rewritten as the chains go, at the end and on Ctrl-C; new unless ``resume``.
    checkpoint_every : int, optional
        Sweeps per block (default :data:`DEFAULT_CHECKPOINT_EVERY`); blocks do not change the chains.
    resume : bool
        Continue the run in ``checkpoint``, bit for bit as one uninterrupted run would have gone.
    collapsed : bool
        Also the split/merge and re-partition moves with the allocations summed out (off by default).
    mode_jump : bool
        Also the mode jump (k) from pilot runs (``docs/rjmcmc_plane.md`` §15; off by default).

    Returns
    -------
    PlanePosterior

    Raises
    ------
    SamplingInterrupted
        On Ctrl-C (SIGINT) while the chains run: the workers are stopped, every finished block is kept
        (in ``checkpoint`` when given) and the exception says how far each chain got.
    """
    configure()
    t0 = time.perf_counter()
    X = _validate(points)
    priors = priors or PlanePriors()
    run = _run_args(family="plane", seed=seed, chains=chains, sweeps=sweeps, burn=burn, thin=thin,
                    prior_only=prior_only, processes=processes, progress=progress, checkpoint=checkpoint,
                    checkpoint_every=checkpoint_every, resume=resume, thickness=thickness, threads=threads)
    saved, records = _open_checkpoint(run, plane3d.PlaneState)  # before EM: a wrong or damaged file fails at once
    model, starts, gens = _plane_model(X, priors, init, run, box=box, thickness=thickness, collapsed=collapsed,
                                       mode_jump=mode_jump)
    settings = _settings(X, model, priors, seed=seed, chains=chains, sweeps=run.sweeps, burn=run.burn, thin=run.thin,
                         prior_only=prior_only, thickness=thickness)
    records = (_resumed_records(run, saved, records, settings) if resume
               else [ckpt.ChainRecord(rng=g.bit_generator.state) for g in gens[:chains]])
    try:
        _run_blocks(_worker, model, starts, records, settings, run)
    except ChainsInterrupted:
        raise _interrupted(records, (run.sweeps, run.burn, run.thin, seed, prior_only), checkpoint, model, t0) from None
    post = PlanePosterior.from_chains([r.result() for r in records], model=model, burn=run.burn, thin=run.thin,
                                      seed=seed, seconds=time.perf_counter() - t0, prior_only=prior_only)
    return stack_chains(post, model)


#: sweeps of each pilot run of the mode jump (the first third is its burn-in)
JUMP_PILOT_SWEEPS = 300


def jump_pilots(model, fits, rng, sweeps: int = JUMP_PILOT_SWEEPS):
    """The mode jump's library (``docs/rjmcmc_plane.md`` §15) from pilot runs of ``model``'s sampler.

    One run of ``sweeps`` sweeps from each distinct fit in ``fits`` (in order, all on ``rng``),
    its last two thirds kept; :func:`plane3d.jump_library` turns each into a mode.
    """
    seen, runs = set(), []
    for fit in fits:
        if id(fit) in seen:
            continue
        seen.add(id(fit))
        state = plane3d.state_from_em(rng, model, fit)
        runs.append(plane3d.run_chain(rng, model, state, int(sweeps), burn=int(sweeps) // 3))
    return plane3d.jump_library(model, runs)


def stack_chains(post: PlanePosterior, model, *, rhat_threshold: float | None = None) -> PlanePosterior:
    """Weight chains that explore different modes by stacking (:mod:`samplers.stacking`).

    When the R-hat of the log likelihood exceeds ``rhat_threshold`` (default
    :data:`samplers.stacking.STACK_RHAT`) the chains are given the stacking
    weights of their LOO predictive densities (from up to
    :data:`samplers.stacking.STACK_DRAWS` kept draws each); otherwise, with one
    chain, or with the likelihood off, they keep equal weights.  Returns
    ``post`` (weighted in place); ``post.chain_weighting`` then holds each chain's LOO elpd and
    the PSIS diagnostics of :func:`samplers.stacking.chain_stacking` (its largest Pareto k-hat and
    its number of points whose LOO estimate is unreliable).
    """
    thr = stacking.STACK_RHAT if rhat_threshold is None else float(rhat_threshold)
    if post.chains < 2 or post.prior_only or model.n == 0 or post.par.shape[1] < 2:
        return post
    rhat = float(post.rhat_log_lik)
    if not (rhat > thr):  # NaN (constant log likelihood) counts as agreeing
        return post
    return _stacked(post, _plane_chain_ll(post, model), f"chains disagree: R-hat(log lik) = {rhat:.3f} > {thr}")


def _stack_draws(post) -> np.ndarray:
    """Indices of the up to ``STACK_DRAWS`` kept draws (evenly spaced) each chain's LOO densities use."""
    D = post.par.shape[1]
    return np.unique(np.linspace(0, D - 1, min(D, stacking.STACK_DRAWS)).astype(int))


def _plane_chain_ll(post: PlanePosterior, model) -> list[np.ndarray]:
    """Each chain's pointwise log likelihood (S, N) at its :func:`_stack_draws`."""
    sel = _stack_draws(post)
    return [plane3d.pointwise_log_lik(model, post.par[c, sel]) for c in range(post.chains)]


def _stacked(post, ll: list[np.ndarray], why: str):
    """``post`` weighted by the stacking of the chains' pointwise log likelihoods ``ll``, with the diagnostics."""
    w, elpd, info = stacking.chain_stacking(ll)
    post.set_chain_weights(w, {"method": "stacking of the chains' LOO predictive densities (samplers/stacking.py)",
                               "why": why, "loo_elpd": [float(e) for e in elpd],
                               "draws_per_chain": int(ll[0].shape[0]), **info})
    return post


def chain_loo(post: PlanePosterior, model):
    """Each chain's stacking weight and LOO elpd, from up to ``STACK_DRAWS`` of its kept draws (evenly spaced).

    Returns ``(weights (C,), elpd (C,), draws used per chain)``; :func:`stack_chains` applies
    the weights (and records the LOO's Pareto k-hat, :func:`samplers.stacking.chain_stacking`),
    this only computes them.
    """
    ll = _plane_chain_ll(post, model)
    w, elpd = stacking.chain_weights(ll)
    return w, elpd, int(ll[0].shape[0])


def _interrupted(records, run, checkpoint, model, t0):
    """The SamplingInterrupted of a Ctrl-C: the chains' progress, the posterior of the sweeps every
    chain finished (past the burn-in), where the checkpoint is; ``run = (sweeps, burn, thin, seed,
    prior_only)`` as sample_planes was called."""
    sweeps, burn, thin, seed, prior_only = run
    done = [r.done for r in records]
    m = min(done)
    post = None
    if m > burn:
        post = PlanePosterior.from_chains([r.result(m, burn, thin) for r in records], model=model, burn=burn,
                                          thin=thin, seed=seed, seconds=time.perf_counter() - t0,
                                          prior_only=prior_only)
        post = stack_chains(post, model)
    msg = f"interrupted: chains finished {', '.join(map(str, done))} of {sweeps} sweeps; "
    if checkpoint is not None:
        msg += f"kept in checkpoint {checkpoint} (continue with the same settings and resume)"
    else:
        msg += "not kept in a file (no checkpoint was asked for)"
    return SamplingInterrupted(msg, done=done, sweeps=sweeps, checkpoint=None if checkpoint is None else
                               str(checkpoint), posterior=post)


# --------------------------------------------------------------------------- the patch family


def _patch_worker(rng, chain, task, report):
    """One chain of the patch sampler in blocks of ``task["every"]`` sweeps (as :func:`_worker`)."""
    prev = numba.get_num_threads()
    set_threads(task["threads"])
    try:
        model, sweeps, burn, thin = task["model"], task["sweeps"], task["burn"], task["thin"]
        res = task["resume"][chain]
        if res is not None and res["done"] > 0:
            state, done, start_k = res["state"], int(res["done"]), int(res["start_k"])
        else:
            comp, glob = task["starts"][chain % len(task["starts"])]
            state, done, start_k = pm.state_from_fit(model, comp, glob), 0, int(comp.shape[0])
        while done < sweeps:
            nb = min(task["every"], sweeps - done)
            t0 = time.perf_counter()
            first = burn if done <= burn else burn + -(-(done - burn) // thin) * thin
            out = pm.run_chain(rng, model, state, nb, burn=first - done, thin=thin, report=report, it0=done)
            state = out.pop("state")
            done += nb
            report.send({"done": done, "start_k": start_k, "seconds": time.perf_counter() - t0,
                         "rng": rng.bit_generator.state, "state": state, "block": out})
    finally:
        set_threads(prev)
    return {"done": done}


#: chains start only from EM fits whose BIC is within this of the best (the BIC's nats x 2)
START_BIC_WINDOW = 10.0


def patch_starts(selection, chains: int):
    """Chain starts from a patch EM selection (rows, glob), one per chain.

    The chosen K first, then the other K whose BIC is within :data:`START_BIC_WINDOW` of the best
    (nearest K first); chains left over start again from the chosen K (their generators differ).
    A fit far worse by BIC is a mode of negligible posterior mass, but one the sampler may take
    long to leave (measured by hand on the demo's scene, not by a benchmark): the K = 4 box-wall
    fit that cuts the occluded wall into a strip above the box
    and two pieces beside it is 43 BIC-nats worse yet only 1 nat lower in log posterior, and the
    path out of it (merge the two side pieces, then merge up) crosses a valley 14 nats deep.
    Starting there would report a chain stuck in it, not the posterior.
    """
    fits = selection.fits
    best = selection.best_k
    b0 = fits[best].bic()
    near = [k for k in fits if k != best and fits[k].bic() <= b0 + START_BIC_WINDOW]
    n = max(1, int(chains))
    ks = ([best] + sorted(near, key=lambda k: (abs(k - best), -k)))[:n]
    ks += [best] * (n - len(ks))
    return [(np.array(fits[k].comp), np.array(fits[k].glob)) for k in ks]


def _patch_digest(model) -> str:
    import hashlib

    h = hashlib.sha256()
    for name, v in model.digest_fields().items():
        h.update(name.encode())
        a = np.ascontiguousarray(np.asarray(v))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _patch_model(X, sensor, priors, init, run: _Run, *, k_range, mode_jump, junk_birth):
    """``(model, chain starts)`` of :func:`sample_patches`: from the patch EM selection ``init`` (made
    here when None), with the junk birth and the mode jump (from pilot runs) when asked for."""
    if init is None:
        prob = patch_select.make_problem(X, sensor, priors)
        init = patch_select.select_k(prob, k_range, seed=run.seed)
    prob = init.problem
    model = pm.make_model(None, problem=prob, prior_only=run.prior_only, fits=list(init.fits.values()))
    if junk_birth:
        model = dataclasses.replace(model, tune=model.tune._replace(p_junk=pm.JUNK_BIRTH_P))
    starts = patch_starts(init, run.chains)
    if mode_jump:
        # the pilots' generator is the child after the chains' (theirs are the same with the jump or without)
        pilot_rng = chain_generators(run.seed, run.chains + 1)[run.chains]
        fits = modes.pilot_fits(model, init, [c.shape[0] for c, _ in starts])
        model = modes.with_jump(model, modes.jump_library(model, modes.run_pilots(model, fits, pilot_rng)))
        if model.jump.k.shape[0] == 0:  # stacklevel: sample_patches' caller
            warnings.warn("mode_jump: no pilot run gave a mode (too few draws at one k, or k above "
                          f"{modes.JUMP_KMAX}); sampling without the jump", RuntimeWarning, stacklevel=3)
    return model, starts


def _patch_settings(X, model, priors, run: _Run, *, mode_jump, junk_birth) -> dict:
    """The settings a patch checkpoint records (and a resumed run must match)."""
    settings = {"sampler": "samplers.rjmcmc/patch", "seed": ckpt.seed_key(run.seed), "chains": int(run.chains),
                "sweeps": int(run.sweeps), "burn": int(run.burn), "thin": int(run.thin), "priors": priors.to_dict(),
                "prior_only": bool(run.prior_only), "family": "patch", "n_points": int(X.shape[0]),
                "data_sha256": ckpt.data_digest(X), "model_sha256": _patch_digest(model)}
    settings.update(mode_jump=bool(mode_jump), junk_birth=bool(junk_birth))
    return settings


def _patch_interrupted(records, run: _Run, model, t0):
    """The SamplingInterrupted of a Ctrl-C in :func:`sample_patches` (as :func:`_interrupted`; the
    posterior of the sweeps every chain finished is not stacked)."""
    done = [r.done for r in records]
    m = min(done)
    post = None
    if m > run.burn:
        post = PatchPosterior.from_chains([r.result(m, run.burn, run.thin) for r in records], model=model,
                                          burn=run.burn, thin=run.thin, seed=run.seed,
                                          seconds=time.perf_counter() - t0, prior_only=run.prior_only)
    msg = f"interrupted: chains finished {', '.join(map(str, done))} of {run.sweeps} sweeps; "
    msg += (f"kept in checkpoint {run.checkpoint} (continue with the same settings and resume)" if run.checkpoint
            else "not kept in a file (no checkpoint was asked for)")
    return SamplingInterrupted(msg, done=done, sweeps=run.sweeps, checkpoint=None if run.checkpoint is None else
                               str(run.checkpoint), posterior=post)


def sample_patches(points, priors=None, *, sensor=None, chains: int = 4, sweeps: int = 2000, burn: int | None = None,
                   thin: int = 1, seed=0, init=None, threads: int | None = None, processes: int | None = None,
                   progress: bool | None = None, prior_only: bool = False, checkpoint=None,
                   checkpoint_every: int | None = None, resume: bool = False, k_range=None, mode_jump: bool = False,
                   junk_birth: bool = False):
    """Sample the posterior of the sensor-space patch mixture with an unknown number of components.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        The scan (metres; x right, y forward, z up, sensor at the origin).
    priors : bayesdock.priors.PatchPriors, optional
    sensor : bayesdock.sensor.Sensor, optional
        The scan's sensor (default: estimated from ``points``; better from the raw scan).
    chains, sweeps, burn, thin, seed, threads, processes, progress, prior_only, checkpoint, checkpoint_every, resume
        As :func:`sample_planes`.
    init : samplers.families.patch.select.PatchSelection, optional
        The patch EM fits to start from (default: :func:`samplers.families.patch.select.select_k`).
    mode_jump : bool
        Also run the mode jump (``docs/patch_model.md`` §9; off by default): before the chains, short
        pilot runs from the EM fits (:func:`samplers.families.patch.modes.pilot_fits`, on the seed's
        child number ``chains``) give the modes of an independence proposal of whole configurations,
        tried once per sweep by every chain.  It lets a chain started in a poor mode (an EM fit at
        another K) join a better one; on the benchmark scenes it also takes chains to modes with
        more components than surfaces, which is why it is off (§9).
    junk_birth : bool
        Also propose births of small patches at returns the junk holds (``moves/birthdeath.py``), with
        probability ``samplers.families.patch.model.JUNK_BIRTH_P`` of a birth; off by default
        (``docs/patch_model.md`` §9: the posterior then puts patches on single stray returns).

    Returns
    -------
    samplers.posterior.PatchPosterior
    """
    configure()
    t0 = time.perf_counter()
    X = _validate(points)
    priors = priors or PatchPriors()
    run = _run_args(family="patch", seed=seed, chains=chains, sweeps=sweeps, burn=burn, thin=thin,
                    prior_only=prior_only, processes=processes, progress=progress, checkpoint=checkpoint,
                    checkpoint_every=checkpoint_every, resume=resume, threads=threads)
    saved, records = _open_checkpoint(run, pm.ChainState)
    model, starts = _patch_model(X, sensor, priors, init, run, k_range=k_range, mode_jump=mode_jump,
                                 junk_birth=junk_birth)
    settings = _patch_settings(X, model, priors, run, mode_jump=mode_jump, junk_birth=junk_birth)
    records = (_resumed_records(run, saved, records, settings) if resume
               else [ckpt.ChainRecord(rng=g.bit_generator.state) for g in chain_generators(seed, chains)])
    try:
        _run_blocks(_patch_worker, model, starts, records, settings, run)
    except ChainsInterrupted:
        raise _patch_interrupted(records, run, model, t0) from None
    post = PatchPosterior.from_chains([r.result() for r in records], model=model, burn=run.burn, thin=run.thin,
                                      seed=seed, seconds=time.perf_counter() - t0, prior_only=prior_only)
    return stack_patch_chains(post, model)


def stack_patch_chains(post, model, *, rhat_threshold: float | None = None):
    """:func:`stack_chains` for the patch family (the chains' pointwise log likelihoods from its density)."""
    thr = stacking.STACK_RHAT if rhat_threshold is None else float(rhat_threshold)
    if post.chains < 2 or post.prior_only or model.n == 0 or post.par.shape[1] < 2:
        return post
    rhat = float(post.rhat_log_lik)
    if not (rhat > thr):
        return post
    sel = _stack_draws(post)
    ll = [pm.pointwise_log_lik(model, post.rows[c, sel], post.globs[c, sel]) for c in range(post.chains)]
    return _stacked(post, ll, f"chains disagree: R-hat(log lik) = {rhat:.3f} > {thr}")


__all__ += ["sample_patches", "patch_starts", "stack_patch_chains"]
