r"""The paper's feedback for the patch family: EM re-runs where a component is a clustering error.

Williamson et al. re-run EM where the classifier calls a component a clustering error.  In the
patch family the common error is one patch over two surfaces: a box's corner, or two faces of a
small box, fitted as one rectangle whose returns scatter across its plane far more than the range
noise (shifted 6056, decoy 6233).  :func:`refit_after_errors` takes such a component (labelled
``error``, or a surface whose returns' scatter across its plane, the geometry's ``thickness``,
exceeds :data:`bayesdock.geometry.PLANE_MAX_SD`), cuts its returns in two where two lines fit
them best, and runs patch MAP-EM from the fit with that component replaced by the two pieces.
The refit is kept only where the EM's own model choice prefers it -- a lower BIC than the fit it
came from, refitted from its own rows for the same iterations -- so the feedback supplies a
start the K search missed and never overrules the criterion that chose K.  Under RJMCMC the refit
kept joins the EM fits the chains start from (``bayesdock.pipeline._with_feedback_start``): the
sampler, not the feedback, then weighs it against the fit it came from.

The cut: the returns in azimuth order, split at the index :math:`b` that minimises the summed
residual variance of total-least-squares lines through the two sides,

.. math::

    b^\star = \arg\min_b \; n_1 \lambda_{\min}(S_{1:b}) + n_2 \lambda_{\min}(S_{b+1:n}),

with :math:`S` the sides' horizontal scatter matrices (prefix sums make it one pass); each side
becomes a patch along its line over its returns' extent plus half a lattice cell
(:func:`samplers.families.patch.select.rows_from_components` builds the rows).
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock import classify, interpret
from bayesdock.geometry import PLANE_MAX_SD, SIDE_MIN_POINTS, azimuth_order, best_cut, split_in_two
from bayesdock.priors import PatchPriors
from bayesdock.result import new_result
from bayesdock.sensor import scan_sensor
from samplers.families.patch.em import fit_em
from samplers.families.patch.layout import NGLOB, Col, Glob
from samplers.families.patch.select import component_dicts, make_problem, rows_from_components

__all__ = ["refit_after_errors", "split_in_two", "best_cut", "azimuth_order", "SPLIT_MIN_POINTS", "SIDE_MIN_POINTS"]

#: a component with fewer returns is not cut (each side needs enough for a line and its edges)
SPLIT_MIN_POINTS = 10
#: EM iterations of the refit and of the fit it is compared with
REFIT_ITER = 40


def _piece(P: np.ndarray, weight: float, t: float, az_step: float, el_step: float) -> dict:
    """A component dict (``mean``, ``yaw``, ``extent``, ``weight``, ``t``) along the TLS line of ``P``."""
    m = P[:, :2].mean(axis=0)
    w, V = np.linalg.eigh(np.cov((P[:, :2] - m).T, bias=True))
    d = V[:, 1]
    th = math.atan2(d[1], d[0]) % math.pi
    d = np.array([math.cos(th), math.sin(th)])
    r = float(np.median(np.hypot(P[:, 0], P[:, 1])))
    s = (P[:, :2] - m) @ d
    pad_s, pad_z = 0.5 * az_step * r, 0.5 * el_step * r
    zc = float(np.median(P[:, 2]))
    return {"mean": [float(m[0]), float(m[1]), zc], "yaw": th, "weight": float(weight), "t": float(t),
            "extent": {"along": [float(s.min()) - pad_s, float(s.max()) + pad_s],
                       "up": [float(P[:, 2].min()) - zc - pad_z, float(P[:, 2].max()) - zc + pad_z]}}


def _suspects(res: dict, X: np.ndarray) -> tuple[list[int], np.ndarray]:
    """The components the feedback cuts, most returns first, and each point's component."""
    comps = res.get("components") or []
    diag = res.get("diagnostics") or {}
    labels = classify.assign_points(X, comps, res.get("junk_weight", 0.05), diag)
    gs = interpret.component_geometries(X, comps, labels, diag)
    out = [j for j, (c, g) in enumerate(zip(comps, gs, strict=True))
           if g["n_points"] >= SPLIT_MIN_POINTS and (c.get("label") == "error" or g["thickness"] > PLANE_MAX_SD)]
    return sorted(out, key=lambda j: -gs[j]["n_points"]), labels


def refit_after_errors(res: dict, X, *, rounds: int = 2, priors=None, sensor=None, reinterpret=None,
                       return_fit: bool = False):
    """Re-run patch EM where a component is a clustering error (the module doc); returns the result
    kept (``res`` itself where nothing was), and with ``return_fit`` also the kept
    :class:`samplers.families.patch.em.PatchFit` (None where nothing was kept): RJMCMC starts a
    chain from it (:func:`bayesdock.pipeline.fit_scan`).

    ``res``: an interpreted patch EM result (labels in its components) of the points ``X``;
    ``priors`` (:class:`bayesdock.priors.PatchPriors`) and ``sensor`` (:class:`bayesdock.sensor.Sensor`)
    as the fit had them (defaults: the fit's own, from its diagnostics).  ``reinterpret(new)``
    labels, joins and plans a new result: it returns the interpreted result (or None, having
    interpreted ``new`` in place).  Each round cuts the suspects one at a time,
    most returns first, and keeps the first refit with a lower BIC; ``diagnostics["feedback"]`` logs
    every try (round, component, its returns, BIC before and after, kept).
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    log = []
    if not rounds or not res.get("components"):
        res.setdefault("diagnostics", {})["feedback"] = log
        return (res, None) if return_fit else res
    diag = res.get("diagnostics") or {}
    pre = diag.get("preprocess") or {}
    priors = priors or PatchPriors()
    sen = scan_sensor(X, sensor, pre)
    prob = make_problem(X, sen, priors, floor_z=pre.get("floor_z"), ceiling_z=pre.get("ceiling_z"))
    kap = diag.get("kappa", 0.5)

    def refit(rows, glob):
        return fit_em(prob.pts, prob.grid, prob.prior, rows, glob, max_iter=REFIT_ITER, init_edges=False,
                      start="feedback")

    glob = np.zeros(NGLOB)
    glob[Glob.W0] = float(res.get("junk_weight", 0.05))
    glob[Glob.KAPPA] = float(kap.get("mean", 0.5) if isinstance(kap, dict) else kap)
    glob[Glob.BETA_T] = priors.t_expected * priors.t_shape
    base = None
    last = None
    for r in range(int(rounds)):
        suspects, labels = _suspects(res, X)
        if not suspects:
            break
        comps = res["components"]
        rows = rows_from_components(comps)
        if base is None:
            base = refit(rows, glob)
        kept = None
        for j in suspects:
            P = azimuth_order(X[labels == j])
            b = split_in_two(P)
            if b is None or base.k + 1 > priors.k_max:
                continue
            wj, tj = float(rows[j, Col.W]), math.exp(float(rows[j, Col.LT]))
            kids = [_piece(Q, wj * len(Q) / len(P), tj, sen.azimuth_step, sen.elevation_step) for Q in (P[:b], P[b:])]
            start = np.vstack([np.delete(base.comp, j, axis=0), rows_from_components(kids)])
            start[:, Col.W] = np.maximum(start[:, Col.W], 1e-4)
            g0 = base.glob.copy()
            tot = start[:, Col.W].sum() + g0[Glob.W0]
            start[:, Col.W] /= tot
            g0[Glob.W0] /= tot
            new = refit(start, g0)
            step = {"round": r + 1, "component": int(j), "returns": int(P.shape[0]), "k_before": int(base.k),
                    "bic_before": float(base.bic()), "bic_after": float(new.bic()),
                    "kept": bool(new.bic() < base.bic())}
            log.append(step)
            if step["kept"]:
                kept = new
                break
        if kept is None:
            break
        nd = dict(diag)
        nd.update(converged=bool(kept.converged), iterations=int(kept.n_iter), log_posterior=kept.log_post,
                  log_likelihood=kept.log_lik, kappa=float(kept.glob[Glob.KAPPA]))
        new_res = new_result(res.get("method", "em"), X.shape[0], component_dicts(kept.comp), kept.k,
                             {kept.k: 1.0}, kept.junk_weight, nd)
        if reinterpret is not None:
            out = reinterpret(new_res)
            new_res = new_res if out is None else out
        res, base, diag, last = new_res, kept, nd, kept
    res.setdefault("diagnostics", {})["feedback"] = log
    return (res, last) if return_fit else res
