"""A result's components read back as densities: each point's most responsible component.

Works for both families from the ``bayesdock.result/1`` dict alone: patch components through
:func:`samplers.families.patch.select.component_labels`, Gaussian ones (either thickness) through
:meth:`bayesdock.em.EMResult.labels`.
"""

from __future__ import annotations

import numpy as np

from bayesdock.em import EMResult, junk_params
from bayesdock.priors import PlanePriors
from bayesdock.values import has_free_thickness, is_patch
from samplers.families.patch.select import component_labels as patch_labels

__all__ = ["component_labels"]


def component_labels(points, result: dict) -> np.ndarray:
    """Most responsible component per point for a result's components (-1 = junk).

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    result : dict
        A RESULT.json dictionary.

    Returns
    -------
    ndarray of shape (N,) of int
    """
    comps = result.get("components") or []
    X = np.ascontiguousarray(points, dtype=np.float64)
    if not comps:
        return np.full(X.shape[0], -1)
    diag = result.get("diagnostics", {}) or {}
    if is_patch(comps):
        kap = diag.get("kappa", 0.5)
        kap = kap.get("mean", 0.5) if isinstance(kap, dict) else float(kap)
        return patch_labels(X, comps, float(result.get("junk_weight", 0.05)), kappa=kap, sensor=diag.get("sensor"))
    pri = PlanePriors.from_result(diag.get("priors"))
    jm, jv = junk_params(X, pri)
    gamma = float(diag.get("gamma", pri.gamma))
    t = None
    if any(has_free_thickness(c) for c in comps):
        # free-thickness components (RJMCMC, EM's free family); one without t in the list is the
        # fixed family's, t = gamma a
        t = np.array([c["t"] if has_free_thickness(c) else gamma * c["a"] for c in comps], float)
    fit = EMResult(mu=np.array([c["mean"] for c in comps], float), theta=np.array([c["yaw"] for c in comps], float),
                   a=np.array([c["a"] for c in comps], float), b=np.array([c["b"] for c in comps], float),
                   weights=np.array([c["weight"] for c in comps], float),
                   junk_weight=max(float(result.get("junk_weight", 0.05)), 1e-300), junk_mean=jm, junk_var=jv,
                   gamma=gamma, log_lik=0.0, log_post=0.0, n_iter=0, converged=True, history=np.zeros(1),
                   priors=pri, n_points=X.shape[0], t=t)
    return fit.labels(X)
