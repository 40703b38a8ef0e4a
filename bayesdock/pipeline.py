"""The whole flow for one scan: points -> fit -> (classify -> objects -> dock) -> result dict.

``fit_scan`` is what ``bayesdock fit`` and ``bayesdock demo`` call.  Stages
that depend on later modules are looked up at run time so this module stays
at the top of the import graph (nothing below imports it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import math
import sys
import time

import numpy as np

from bayesdock import classify, dock, interpret
from bayesdock.components import component_labels
from bayesdock.em import fit_em, select_k, split_starts
from bayesdock.errors import InputError
from bayesdock.feedback import refit_after_errors
from bayesdock.priors import PatchPriors, PlanePriors
from bayesdock.result import fit_from_result, to_result
from bayesdock.runtime import configure
from bayesdock.sensor import scan_sensor
from bayesdock.target import Target
from bayesdock.values import Fit, family_of_component, has_free_thickness
from samplers.families.patch import select as patch_select
from samplers.families.patch.layout import Glob
from samplers.rjmcmc import default_burn, sample_patches, sample_planes
from samplers.warmup import compile_ahead

__all__ = ["fit_scan", "component_labels", "EM_THICKNESS", "FAMILIES", "DEFAULT_FAMILY"]

#: the component families ``fit_scan`` knows, the default first
FAMILIES = ("patch", "gaussian")
DEFAULT_FAMILY = "patch"

#: the component family of ``bayesdock fit --method em``: free thickness (``docs/derivations.md`` §1b;
#: on the simulated scenes at least as accurate as the paper's gamma a, and it lies on real rooms' walls)
EM_THICKNESS = "free"
#: the family of the EM fits that start the RJ sampler: the sampler's own (free t); on the accuracy
#: benchmark's 60 scenes free starts found more boxes and legs than the paper's family's
#: (``python benchmarks/accuracy.py --method rjmcmc-free-starts,rjmcmc-fixed-starts``)
RJ_START_THICKNESS = "free"


def fit_scan(points, *, method: str = "rjmcmc", seed=0, chains: int = 4, sweeps: int | None = None,
             standoff: float = 0.5, target="box", priors: PlanePriors | None = None,
             k_range=None, n_init: int = 10, progress=None, trace_path=None, preprocess_info=None,
             previous=None, feedback_rounds: int = 2, prefer_goal=None, checkpoint=None,
             checkpoint_every=None, resume: bool = False, thickness: str = "free",
             em_thickness: str | None = None, collapsed: bool = False, mode_jump: bool = False,
             family: str = "patch", sensor=None, target_size=None, min_probability: float | None = None,
             interpret: bool = True, junk_birth: bool = False) -> dict:
    """Fit one scan and return the RESULT.json dictionary.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        Preprocessed points (robot frame).
    method : {"em", "rjmcmc"}
    seed : int
    chains, sweeps : int
        RJMCMC settings.
    standoff : float
        Dock goal distance in front of the target face (m).
    target : str or bayesdock.target.Target
        Object kind to dock at (``"box"``, ``"wall"``, ``"leg"``), or the whole specification.
    target_size : (W, D, H), optional
        The target box's dimensions (m): only a box consistent with them is docked at, in front
        of a W-wide face (``bayesdock fit --target-size``; :mod:`bayesdock.target`).
    min_probability : float, optional
        The least target probability at which a dock is planned (default
        :data:`bayesdock.target.MIN_PROBABILITY`).
    interpret : bool
        False: the fit alone (no labels, objects or dock, no EM feedback rounds); a benchmark that
        keeps fits and reinterprets them calls :func:`interpret_result` later.
    priors : PlanePriors, optional
    prefer_goal : dict, optional
        The previous plan's goal ``{"x", "y", "yaw"}`` carried into this frame:
        the planner keeps to that face when it is still seen.
    feedback_rounds : int
        How many times a component the classifier calls ``error`` may make EM
        re-run from split starts (0: never); in the patch family also a surface
        whose returns scatter across it more than a plane's (two surfaces in one
        patch: :mod:`bayesdock.feedback`).  Gaussian family: EM only.  Patch
        family: under EM the refit kept is the result; under RJMCMC it joins
        the EM fits the chains start from (``diagnostics.feedback`` logs the
        tries either way).
    previous : list of dict, optional
        The last scan's components moved into this frame by odometry (the closed loop's): a warm
        start, EM near their K, a shorter burn-in (:func:`_patch_selection`, :func:`_gaussian_previous`,
        :func:`_warm_sampler_options`; ``diagnostics.em.warm_start`` records it).
    checkpoint, checkpoint_every, resume, thickness, collapsed, mode_jump
        RJMCMC only: passed to :func:`samplers.rjmcmc.sample_planes`.
    em_thickness : {"fixed", "free"}, optional
        The EM fits' component family (:func:`bayesdock.em.fit_em`): with
        ``method="em"`` the result's (default :data:`EM_THICKNESS`), otherwise
        the sampler's starts' (default :data:`RJ_START_THICKNESS`).
    family : {"patch", "gaussian"}
        The component family: the sensor-space flat patch (default, ``docs/patch_model.md``;
        k counts surfaces) or the paper's plane-constrained Gaussian (``thickness``,
        ``em_thickness``, ``collapsed`` and ``feedback_rounds`` are its options).  ``mode_jump`` works in
        both (the patch family's is ``docs/patch_model.md`` §9, the Gaussian family's
        ``docs/rjmcmc_plane.md`` §15; off by default in both).  ``junk_birth`` (births of small
        patches at returns the junk holds, §9; off) is the patch family's.
    sensor : bayesdock.sensor.Sensor, optional
        The patch family's sensor; default ``preprocess_info["sensor"]`` (what preprocessing read
        off the raw scan), else estimated from ``points``.
    """
    configure()
    if method not in ("em", "rjmcmc"):
        raise InputError(f"unknown method {method!r} (use em or rjmcmc)")
    target = Target.of(target).with_(size=target_size, min_probability=min_probability)
    if not (standoff > 0 and math.isfinite(standoff)):
        raise InputError(f"--standoff must be a positive number of metres, got {standoff}")
    if family not in FAMILIES:
        raise InputError(f"unknown family {family!r} (use {' or '.join(FAMILIES)})")
    o = FitOptions(method=method, seed=seed, chains=chains, sweeps=sweeps, standoff=standoff, target=target,
                   priors=priors, k_range=k_range, n_init=n_init, progress=progress, trace_path=trace_path,
                   preprocess_info=preprocess_info, previous=previous, feedback_rounds=feedback_rounds,
                   prefer_goal=prefer_goal, checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume,
                   thickness=thickness, em_thickness=em_thickness, collapsed=collapsed, mode_jump=bool(mode_jump),
                   sensor=sensor, interpret=interpret, junk_birth=junk_birth)
    X = np.ascontiguousarray(points, dtype=np.float64)
    return _fit_patch(X, o) if family == "patch" else _fit_gaussian(X, o)


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitOptions:
    """:func:`fit_scan`'s options, checked (``target`` a :class:`bayesdock.target.Target`); the
    defaults are :func:`fit_scan`'s signature's, so every field is given."""

    method: str
    seed: object
    chains: int
    sweeps: int | None
    standoff: float
    target: object
    priors: object
    k_range: object
    n_init: int
    progress: object
    trace_path: object
    preprocess_info: object
    previous: object
    feedback_rounds: int
    prefer_goal: object
    checkpoint: object
    checkpoint_every: object
    resume: bool
    thickness: str
    em_thickness: str | None
    collapsed: bool
    mode_jump: bool
    sensor: object
    interpret: bool
    junk_birth: bool

    def sampler_options(self) -> dict:
        """The sweeps and checkpoint options a sampler takes (those the caller set)."""
        kw = {} if self.sweeps is None else {"sweeps": int(self.sweeps)}
        if self.checkpoint is not None or self.resume:
            kw.update(checkpoint=self.checkpoint, checkpoint_every=self.checkpoint_every, resume=self.resume)
        return kw


def _em_fit_diagnostics(fit) -> dict:
    """A result's diagnostics of an EM fit (either family): no chains, EM's convergence and objective."""
    return {"chains": 1, "sweeps": 0, "rhat_k": None, "ess_k": None, "converged": bool(fit.converged),
            "iterations": int(fit.n_iter), "log_posterior": fit.log_post, "log_likelihood": fit.log_lik}


def _from_posterior(posterior, diag: dict, trace_path):
    """The representative model of a sampler's posterior: (components, k map, occupied-k posterior, junk
    weight); its diagnostics into ``diag``, and its trace written to ``trace_path`` if given."""
    best = posterior.best_model()
    # k: the occupied components (R&G's k, which counts empty ones too, is in diagnostics)
    k_post = posterior.k_occupied_posterior()
    k_map = int(max(k_post.items(), key=lambda kv: kv[1])[0])
    diag.update(posterior.diagnostics())
    if trace_path is not None:
        posterior.to_netcdf(trace_path)
        diag["trace"] = str(trace_path)
    return best.components(), k_map, k_post, best.junk_weight


#: the warm start's (``fit_scan(previous=...)``) random EM starts per K in the Gaussian family
#: (a cold search runs ``n_init``, 10 by default)
WARM_N_INIT = 2
#: the warm start's RJMCMC burn-in, as a share of the default's (the kept draws stay as many: the
#: chains run that many sweeps fewer)
WARM_BURN_SHARE = 0.4


def _gaussian_previous(previous, kr):
    """The previous scan's Gaussian components as an EM start ``(mu, theta, a, b, t or None)`` and the
    range of K of the warm search (priors from previous scans, paper §3): from one below their
    count up (:func:`bayesdock.em.select_k` then stops one K past its best, and past their count)."""
    prev = (np.array([c["mean"] for c in previous], float), np.array([c["yaw"] for c in previous], float),
            np.array([c["a"] for c in previous], float), np.array([c["b"] for c in previous], float),
            np.array([c["t"] for c in previous], float) if all(has_free_thickness(c) for c in previous) else None)
    k0 = len(previous)
    return prev, range(max(min(kr), k0 - 1), max(max(kr), k0) + 1)


def _warm_sampler_options(o: FitOptions, sampler) -> dict:
    """:meth:`FitOptions.sampler_options` for ``sampler`` (``sample_patches`` or ``sample_planes``), and
    with a warm start (``previous``) the burn-in cut to :data:`WARM_BURN_SHARE` of the default's, the
    sweeps cut by as many (the chains start from the EM fits of the last scan's model carried into
    this frame, :func:`patch_select.select_near`)."""
    kw = o.sampler_options()
    if not o.previous or o.checkpoint is not None or o.resume:
        return kw
    sweeps = int(kw.get("sweeps", inspect.signature(sampler).parameters["sweeps"].default))
    burn = default_burn(sweeps)
    warm = int(burn * WARM_BURN_SHARE)
    kw.update(sweeps=sweeps - (burn - warm), burn=warm)
    return kw


def _fit_gaussian(X, o: FitOptions) -> dict:
    """:func:`fit_scan` for the paper's plane-constrained Gaussian family (EM re-runs after
    clustering errors: :func:`_feedback`)."""
    priors = o.priors or PlanePriors()
    t0 = time.perf_counter()
    rng = np.random.default_rng(o.seed)
    timings = {}
    diag = {"gamma": priors.gamma, "priors": priors.to_dict(), "seed": o.seed}
    if o.preprocess_info:
        diag["preprocess"] = o.preprocess_info
    kr = o.k_range or range(1, int(priors.k_max) + 1)
    t = time.perf_counter()
    prev, search = None, {"n_init": o.n_init}
    if o.previous:
        prev, kr = _gaussian_previous(o.previous, kr)
        diag["previous_components"] = len(o.previous)
        search = {"n_init": min(o.n_init, WARM_N_INIT), "patience": 1}
    em_thickness = o.em_thickness
    if em_thickness is None:
        em_thickness = EM_THICKNESS if o.method == "em" else RJ_START_THICKNESS
    if em_thickness not in ("fixed", "free"):
        raise InputError(f"unknown thickness {em_thickness!r} (use fixed or free)")
    sel = select_k(X, kr, priors, seed=rng, progress=o.progress, previous=prev, thickness=em_thickness, **search)
    timings["em_seconds"] = time.perf_counter() - t
    diag["em"] = {"criterion": sel.criterion, "scores": {str(k): v for k, v in sel.scores.items()},
                  "best_k": sel.best_k, "n_init": o.n_init, "thickness": em_thickness}
    if prev is not None:
        diag["em"]["warm_start"] = {"from_k": len(o.previous), "k_tried": sorted(sel.scores), **search,
                                    "starts": int(sum(f.n_init for f in sel.fits.values()))}
    posterior = None
    if o.method == "em":
        fit = sel.best
        comps, k_map, k_post, junk = fit.components(), fit.k, {fit.k: 1.0}, fit.junk_weight
        diag.update(_em_fit_diagnostics(fit))
        diag["thickness"] = em_thickness
    else:
        t = time.perf_counter()
        posterior = sample_planes(X, priors, chains=o.chains, seed=rng.integers(2**63), init=sel,
                                  progress=o.progress, thickness=o.thickness, collapsed=o.collapsed,
                                  mode_jump=o.mode_jump, **_warm_sampler_options(o, sample_planes))
        timings["rjmcmc_seconds"] = time.perf_counter() - t
        diag["thickness"] = o.thickness
        comps, k_map, k_post, junk = _from_posterior(posterior, diag, o.trace_path)
    diag["seconds"] = time.perf_counter() - t0
    diag["timings"] = timings
    fit = Fit(o.method, X.shape[0], comps, k_map, k_post, junk, diag)
    if not o.interpret:
        return to_result(fit)
    req = Request(o.standoff, o.target, o.prefer_goal)
    res = _interpret(fit, X, posterior, req)
    if o.method == "em" and o.feedback_rounds:
        res = _feedback(res, X, sel.best, priors, rng, req, o.feedback_rounds)
    res["diagnostics"]["seconds"] = time.perf_counter() - t0
    return res


def _previous_patch_starts(previous, prob):
    """The previous scan's patches moved into this frame (priors from previous scans, paper §3): a start."""
    if not previous or not all(family_of_component(c) == "patch" for c in previous):
        return None
    return patch_select.start_from_components(previous, prob.priors)


def _patch_priors(priors) -> PatchPriors:
    if priors is None:
        return PatchPriors()
    if not isinstance(priors, PatchPriors):
        raise InputError("the patch family takes PatchPriors (a [priors] table of its own names; "
                         "bayesdock.priors.PatchPriors.describe() lists them)")
    return priors


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _fit_patch(X, o: FitOptions) -> dict:
    """:func:`fit_scan` for the sensor-space patch family (EM re-runs after clustering errors:
    :func:`bayesdock.feedback.refit_after_errors`)."""
    priors = _patch_priors(o.priors)
    t0 = time.perf_counter()
    rng = np.random.default_rng(o.seed)
    timings = {}
    sen = scan_sensor(X, o.sensor, o.preprocess_info)
    pre = o.preprocess_info or {}
    prob = patch_select.make_problem(X, sen, priors, floor_z=pre.get("floor_z"), ceiling_z=pre.get("ceiling_z"))
    diag = {"family": "patch", "priors": priors.to_dict(), "seed": o.seed, "sensor": prob.sensor.to_dict(),
            "measure": prob.sensor.measure}
    if o.preprocess_info:
        diag["preprocess"] = o.preprocess_info
    # on a cold cache the sampler compiles in the background while EM compiles here (samplers.warmup)
    ahead = compile_ahead("patch") if o.method == "rjmcmc" else None
    req = Request(o.standoff, o.target, o.prefer_goal, o.previous)
    with ahead or contextlib.nullcontext():
        t = time.perf_counter()
        sel = _patch_selection(prob, o, rng, diag)
        timings["em_seconds"] = time.perf_counter() - t
        if o.method != "em" and o.interpret and o.feedback_rounds:
            sel = _with_feedback_start(sel, X, prob, priors, diag, o.feedback_rounds, req, timings)
        if ahead is not None:
            ahead.wait(say=_say if o.progress else None)
            timings["compile_ahead"] = ahead.info()
    # the selection the result (EM) or the chains (RJMCMC) start from
    diag["em"] = {"criterion": sel.criterion, "scores": {str(k): v for k, v in sel.scores.items()},
                  "best_k": sel.best_k, "family": "patch"}
    if "previous_components" in diag:
        diag["em"]["warm_start"] = {"from_k": diag["previous_components"], **patch_select.em_work(sel)}
    posterior = None
    if o.method == "em":
        fit = sel.best
        comps, k_map, k_post, junk = patch_select.component_dicts(fit.comp), fit.k, {fit.k: 1.0}, fit.junk_weight
        diag.update(_em_fit_diagnostics(fit), kappa=float(fit.glob[Glob.KAPPA]))
    else:
        t = time.perf_counter()
        posterior = sample_patches(X, priors, sensor=prob.sensor, chains=o.chains, seed=rng.integers(2**63),
                                   init=sel, progress=o.progress, mode_jump=o.mode_jump, junk_birth=o.junk_birth,
                                   **_warm_sampler_options(o, sample_patches))
        timings["rjmcmc_seconds"] = time.perf_counter() - t
        comps, k_map, k_post, junk = _from_posterior(posterior, diag, o.trace_path)
    diag["seconds"] = time.perf_counter() - t0
    diag["timings"] = timings
    fit = Fit(o.method, X.shape[0], comps, k_map, k_post, junk, diag)
    if not o.interpret:
        return to_result(fit)
    res = _interpret(fit, X, posterior, req)
    if o.method == "em" and o.feedback_rounds:
        t = time.perf_counter()
        res = refit_after_errors(res, X, rounds=o.feedback_rounds, priors=priors, sensor=prob.sensor,
                                 reinterpret=lambda r: _interpret(fit_from_result(r), X, None, req))
        res["diagnostics"].setdefault("timings", {})["feedback_seconds"] = time.perf_counter() - t
    res["diagnostics"]["seconds"] = time.perf_counter() - t0
    return res


def _patch_selection(prob, o: FitOptions, rng, diag: dict):
    """The patch EM fits over K: :func:`patch_select.select_k`, or with the last scan's patches
    (``o.previous``, moved into this frame) the warm search near their K
    (:func:`patch_select.select_near`); ``diag["previous_components"]`` says when it was."""
    prev = _previous_patch_starts(o.previous, prob)
    if prev is None:
        return patch_select.select_k(prob, o.k_range, seed=rng)
    diag["previous_components"] = len(o.previous)
    try:
        return patch_select.select_near(prob, prev, o.k_range)
    except InputError:  # their K is not among those to try (k_range, too few points): the cold search
        return patch_select.select_k(prob, o.k_range, seed=rng, extra_start=prev)


def _with_feedback_start(sel, X, prob, priors, diag, rounds, req, timings):
    """``sel`` with the EM re-run after clustering errors (:func:`bayesdock.feedback.refit_after_errors`)
    of its best fit among its fits, so that RJMCMC's chains may start from it as from any EM fit
    within reach of the best (:func:`samplers.rjmcmc.patch_starts`); ``diag["feedback"]`` logs the tries."""
    t = time.perf_counter()
    fit = sel.best
    d0 = dict(diag, kappa=float(fit.glob[Glob.KAPPA]))
    res0 = _interpret(Fit("em", X.shape[0], patch_select.component_dicts(fit.comp), fit.k, {fit.k: 1.0},
                          fit.junk_weight, d0), X, None, req)
    res1, kept = refit_after_errors(res0, X, rounds=rounds, priors=priors, sensor=prob.sensor,
                                    reinterpret=lambda r: _interpret(fit_from_result(r), X, None, req),
                                    return_fit=True)
    diag["feedback"] = res1["diagnostics"].get("feedback", [])
    timings["feedback_seconds"] = time.perf_counter() - t
    if kept is None or (kept.k in sel.fits and sel.fits[kept.k].log_post >= kept.log_post):
        return sel
    fits = {**sel.fits, kept.k: kept}
    scores = {**sel.scores, kept.k: kept.bic()}
    return dataclasses.replace(sel, fits=fits, scores=scores, best_k=int(min(scores, key=scores.get)))


def _errors(res) -> list[int]:
    return [i for i, c in enumerate(res["components"]) if c.get("label") == "error"]


def _feedback(res, X, fit, priors, rng, req, rounds):
    """The paper's feedback loop: a component labelled ``error`` makes EM re-run.

    Each round cuts every error component three ways (see
    ``bayesdock.em.split_starts``), refits EM with one more component from
    those starts (and a random one), and keeps the new fit if the classifier
    then finds fewer errors.  Rounds stop when nothing improves.
    """
    log = []
    for r in range(rounds):
        errs = _errors(res)
        if not errs:
            break
        starts = split_starts(fit, X, max_children=0, only=errs)
        if not starts:
            break
        cand = fit_em(X, fit.k + 1, priors, n_init=1, seed=rng, extra_starts=starts,
                      score=lambda f: -f.fbic(X), warn=False, thickness=fit.thickness)
        nd = dict(res["diagnostics"], converged=bool(cand.converged), iterations=int(cand.n_iter),
                  log_posterior=cand.log_post, log_likelihood=cand.log_lik)
        new = _interpret(Fit("em", X.shape[0], cand.components(), cand.k, {cand.k: 1.0}, cand.junk_weight, nd),
                         X, None, req)
        step = {"round": r + 1, "errors_before": errs, "k_before": fit.k, "errors_after": _errors(new),
                "k_after": cand.k}
        if len(step["errors_after"]) < len(errs):
            step["kept"] = True
            res, fit = new, cand
        else:
            step["kept"] = False
            log.append(step)
            break
        log.append(step)
    res["diagnostics"]["feedback"] = log
    return res


def interpret_result(res: dict, points, posterior=None, *, standoff: float = 0.5, target="box", target_size=None,
                     classifier=None, previous=None, prefer_goal=None) -> dict:
    """Label, join into objects and plan the dock of a result (one made with ``fit_scan(interpret=False)``).

    In place; returns ``res``.  The arguments are :func:`fit_scan`'s; ``classifier`` a learned
    :class:`bayesdock.classify.Classifier` instead of the patch family's geometric labels.
    """
    new = _interpret(fit_from_result(res), points, posterior, Request(standoff, target, prefer_goal, previous),
                     target_size=target_size, classifier=classifier)
    res.clear()
    res.update(new)
    return res


@dataclasses.dataclass(frozen=True)
class Request:
    """What the stages after fitting are asked for: the dock's standoff (m), the target (a kind or a
    :class:`bayesdock.target.Target`), the goal to prefer (:func:`fit_scan`'s ``prefer_goal``) and the
    last scan's components carried into this frame (``previous``)."""

    standoff: float
    target: object
    prefer_goal: object = None
    previous: object = None


def _interpret(fit, X, posterior, req: Request, target_size=None, classifier=None) -> dict:
    """Classifier, objects and dock planner on a :class:`~bayesdock.values.Fit`, as ``req`` asks: the
    result dictionary (:func:`bayesdock.result.to_result`), new (:func:`interpret_result` is the
    in-place form, for a result dictionary).
    ``req.target``: a kind or a :class:`bayesdock.target.Target`; ``target_size`` (W, D, H) sets its size.
    A target box larger than the recognition's box sides widens the box class to it.  ``classifier``:
    a learned :class:`bayesdock.classify.Classifier` instead of the patch family's geometric labels.
    ``req.previous``: the last scan's components carried into this frame: their class probabilities are
    the priors of the components they match (priors from previous scans).
    """
    tg = Target.of(req.target)
    if target_size is not None:
        tg = tg.with_(size=target_size)
    X = np.ascontiguousarray(X, dtype=np.float64)
    comps, diag = list(fit.components), fit.diagnostics
    # each point's component and the geometry that the classifier and the objects both read
    labels = classify.assign_points(X, comps, fit.junk_weight, diag) if comps else None
    geoms = interpret.component_geometries(X, comps, labels, diag, box_sides=tg.box_sides) if comps else None
    shared = {"box_sides": tg.box_sides, "previous": req.previous, "labels": labels, "geoms": geoms,
              "box_target": tg.box_target}
    labelling = classify.label_fit(fit, X, posterior, classifier=classifier, **shared)
    found = interpret.find_objects(fit, labelling, X, posterior, **shared)
    plan = dock.plan_dock(found.objects, posterior, standoff=req.standoff, target=tg, prefer=req.prefer_goal)
    return to_result(fit, labelling, found, plan)
