"""RESULT.json of ``bayesdock fit`` (schema ``bayesdock.result/1``, see CONTRACT.md): the one place
that turns the stages' values (:mod:`bayesdock.values`) into the dictionary and back.

:func:`to_result` assembles a result from a :class:`~bayesdock.values.Fit` and what the later
stages returned (:class:`~bayesdock.values.Labelling`, :class:`~bayesdock.values.Interpretation`,
:class:`~bayesdock.values.DockPlan`); :func:`fit_from_result`, :func:`labelling_from_result`,
:func:`objects_from_result` and :func:`plan_from_result` read a result back into values, and
:func:`fill_objects`, :func:`fill_plan` write a stage's value into a result a script holds (in
place).  Every key of the contract is filled, so a stage that has not run yet still leaves a
valid file (``dock.found`` false with a reason); :func:`write_json` writes atomically, so a crash
never leaves half a file.  :func:`new_result` is the older dictionary builder (components as
dictionaries, kept as they come).
"""

from __future__ import annotations

import json
import math
from collections.abc import MutableMapping
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.files import atomic_write_text
from bayesdock.values import Component, Dock, DockPlan, Fit, Interpretation, Labelling, SceneObject

SCHEMA = "bayesdock.result/1"
LABELS = ("wall", "box", "leg", "error")

__all__ = ["SCHEMA", "LABELS", "new_result", "to_result", "fit_from_result", "labelling_from_result",
           "objects_from_result", "plan_from_result", "fill_objects", "fill_plan", "label_fields", "empty_dock",
           "write_json", "read_json", "to_jsonable"]


def to_jsonable(obj):
    """Convert numpy scalars/arrays (recursively) and non-finite floats (to None)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def empty_dock(reason: str = "docking not planned") -> dict:
    """A ``dock`` entry that says no target was found, and why."""
    return Dock(found=False, reason=reason).as_dict()


def new_result(method: str, n_points: int, components: list[dict], k_map: int, k_posterior: dict,
               junk_weight: float, diagnostics: dict) -> dict:
    """Assemble a result with every contract key present."""
    comps = []
    for c in components:
        c = dict(c)
        c.setdefault("label", None)
        c.setdefault("label_probs", None)
        comps.append(c)
    return {
        "schema": SCHEMA,
        "method": method,
        "n_points": int(n_points),
        "k": {"map": int(k_map), "posterior": {str(int(k)): float(p) for k, p in sorted(k_posterior.items())}},
        "components": comps,
        "junk_weight": float(junk_weight),
        "objects": [],
        "dock": empty_dock(),
        "diagnostics": dict(diagnostics),
    }


def probs_dict(p) -> dict:
    """A component's ``label_probs``: class name -> probability, in the order of :data:`LABELS`."""
    return {c: float(v) for c, v in zip(LABELS, p, strict=True)}


def label_fields(p) -> dict:
    """A component's ``label_probs`` and ``label`` (the most probable class) from its class probabilities."""
    return {"label_probs": probs_dict(p), "label": LABELS[int(np.argmax(p))]}


def to_result(fit: Fit, labelling: Labelling | None = None, interpretation: Interpretation | None = None,
              plan: DockPlan | None = None) -> dict:
    """The ``bayesdock.result/1`` dictionary of a fit and of what the later stages made of it.

    A stage not given leaves its keys as :func:`new_result` does (labels None, no objects, no dock).
    """
    comps = [c.as_dict() for c in fit.components]
    if labelling is not None:
        for c, p in zip(comps, labelling.probs, strict=True):
            c.update(label_fields(p))
    res = new_result(fit.method, fit.n_points, comps, fit.k_map, fit.k_posterior, fit.junk_weight,
                     fit.diagnostics)
    if labelling is not None:
        res["diagnostics"]["classifier"] = dict(labelling.classifier)
    if interpretation is not None:
        fill_objects(res, interpretation)
    if plan is not None:
        fill_plan(res, plan)
    return res


def fill_objects(res: dict, interpretation: Interpretation) -> dict:
    """``res["objects"]`` and ``diagnostics.interpret`` from an interpretation (in place; returns ``res``)."""
    res["objects"] = [o.as_dict() for o in interpretation.objects]
    res.setdefault("diagnostics", {})["interpret"] = dict(interpretation.info)
    return res


def fill_plan(res: dict, plan: DockPlan) -> dict:
    """``res["dock"]``, for a found target ``diagnostics.goal_sd_method``, and each object's
    ``target`` (the plan's verdict on it, :attr:`~bayesdock.values.DockPlan.targets`) from a plan
    (in place; returns ``res``).  The objects are the ones planned from: ``res["objects"]``, where it
    holds any, must be as many as the plan's verdicts; an object that is not a dictionary (a
    frozen value) keeps what it holds."""
    objects = res.get("objects") or []
    if objects and plan.targets:
        if len(objects) != len(plan.targets):
            raise ValueError(f"a plan of {len(plan.targets)} objects for a result of {len(objects)}")
        for o, t in zip(objects, plan.targets, strict=True):
            if t is not None and isinstance(o, MutableMapping):
                o["target"] = t.as_dict()
    diag = res.setdefault("diagnostics", {})
    res["dock"] = plan.dock.as_dict()
    if plan.goal_sd_method is not None:
        diag["goal_sd_method"] = plan.goal_sd_method
    return res


def fit_from_result(res: dict) -> Fit:
    """The :class:`~bayesdock.values.Fit` a result holds (its labels, objects and dock left out).

    Lenient about what a script's partial result leaves out: ``method`` (em), ``n_points`` (0) and
    ``k`` (the components' count).
    """
    comps = tuple(Component.from_mapping(c) for c in res.get("components") or [])
    k = res.get("k") or {}
    post = {int(kk): float(p) for kk, p in (k.get("posterior") or {}).items()}
    return Fit(method=str(res.get("method", "em")), n_points=int(res.get("n_points", 0)), components=comps,
               k_map=int(k.get("map", len(comps))), k_posterior=post,
               junk_weight=float(res.get("junk_weight", 0.05)), diagnostics=res.get("diagnostics") or {})


def labelling_from_result(res: dict) -> Labelling:
    """The class probabilities a result's components carry (``label_probs``, else one-hot on ``label``;
    a component with neither counts as ``error``)."""
    comps = res.get("components") or []
    P = np.zeros((len(comps), len(LABELS)))
    for j, c in enumerate(comps):
        lp = c.get("label_probs") or {}
        if lp:
            P[j] = [float(lp.get(k, 0.0)) for k in LABELS]
        else:
            P[j, LABELS.index(c.get("label") or "error")] = 1.0
    return Labelling(P, (res.get("diagnostics") or {}).get("classifier") or {})


def objects_from_result(res: dict) -> tuple[SceneObject, ...]:
    """The objects a result holds, as :class:`~bayesdock.values.SceneObject` values (their ``target``
    verdicts kept)."""
    return tuple(SceneObject.from_mapping(o) for o in res.get("objects") or [])


def plan_from_result(res: dict) -> DockPlan:
    """The :class:`~bayesdock.values.DockPlan` a result holds: its ``dock`` entry (a result without
    one: :func:`empty_dock`'s), ``diagnostics.goal_sd_method`` where the dock was found, and each
    object's ``target`` verdict."""
    dock = Dock.from_mapping(res.get("dock") or empty_dock())
    method = (res.get("diagnostics") or {}).get("goal_sd_method") if dock.found else None
    return DockPlan(dock, method, tuple(o.get("target") for o in res.get("objects") or []))


def write_json(path, data) -> Path:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    text = json.dumps(to_jsonable(data), indent=1, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def read_json(path) -> dict:
    """Read a result file, with InputError on anything unusable."""
    p = Path(path)
    if p.is_dir():
        raise InputError("is a directory, expected a RESULT.json file", p)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError("no such file", p) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"not valid JSON ({e})", p) from None
    if not isinstance(d, dict) or not str(d.get("schema", "")).startswith("bayesdock.result/"):
        raise InputError("not a bayesdock result (missing or wrong 'schema')", p)
    return d
