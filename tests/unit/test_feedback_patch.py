"""The patch family's feedback: EM re-runs where one patch holds two surfaces (bayesdock.feedback)."""

import math

import numpy as np
import pytest
from internals import _piece  # tests/internals.py

from bayesdock.feedback import refit_after_errors
from bayesdock.geometry import SIDE_MIN_POINTS, split_in_two
from bayesdock.sensor import scan_sensor


def test_the_cut_falls_at_the_corner_of_two_lines():
    rng = np.random.default_rng(0)
    a = np.column_stack([np.linspace(-0.6, 0.0, 40), np.full(40, 2.0), rng.uniform(-0.3, 0.2, 40)])
    b = np.column_stack([np.full(25, 0.0), np.linspace(2.0, 2.5, 25), rng.uniform(-0.3, 0.2, 25)])
    P = np.vstack([a, b[1:]])
    P[:, :2] += rng.normal(0.0, 0.003, (P.shape[0], 2))
    az = np.arctan2(P[:, 1], P[:, 0])
    P = P[np.argsort(az)]
    k = split_in_two(P)
    first = set(map(tuple, np.round(P[:k], 6)))
    # one side is the first line's returns, the other the second's (within a return at the corner)
    in_a = sum(tuple(p) in first for p in np.round(a, 6))
    assert in_a >= 38 or in_a <= 2
    assert min(k, P.shape[0] - k) >= 20
    assert split_in_two(P[: 2 * SIDE_MIN_POINTS - 1]) is None


@pytest.fixture(scope="module")
def clutter():
    import bayesdock.pipeline as P
    from bayesdock.scan import Scan, preprocess
    from sim import simulate

    sc = simulate("clutter", seed=0)
    pre = preprocess(Scan(sc.points), lattice_aware=True)
    X = pre.points
    res = P.fit_scan(X, method="em", seed=0, family="patch", preprocess_info=pre.diagnostics, interpret=False)
    P.interpret_result(res, X)
    return res, X


def _blended(res, X):
    """``res``'s components with its two-faced box's faces fitted by one patch along the line
    through both faces' returns, as thick as their scatter across it."""
    import bayesdock.pipeline as P

    box = next(o for o in res["objects"] if o["kind"] == "box" and len(o["components"]) == 2)
    i, j = box["components"]
    lab = P.component_labels(X, res)
    Q = X[(lab == i) | (lab == j)]
    m = Q[:, :2].mean(axis=0)
    nrm = np.linalg.eigh(np.cov((Q[:, :2] - m).T))[1][:, 0]
    t = float(np.var((Q[:, :2] - m) @ nrm))
    w = sum(res["components"][q]["weight"] for q in (i, j))
    blend = _piece(Q, w, t, math.radians(0.2), math.radians(2.0))
    return [c for q, c in enumerate(res["components"]) if q not in (i, j)] + [blend]


def test_a_patch_over_a_boxs_two_faces_is_cut_back_into_two(clutter):
    """Fit the box's two faces with one patch (a clustering error EM can land in): the feedback
    cuts it at the corner, the refit's BIC is lower, and the box is two perpendicular faces again.
    A fit that no cut improves is left as it was."""
    import bayesdock.pipeline as P
    from bayesdock.result import new_result

    res, X = clutter
    clean = refit_after_errors(res, X, reinterpret=lambda r: P.interpret_result(r, X))
    assert clean is res and not any(t["kept"] for t in clean["diagnostics"]["feedback"])
    comps = _blended(res, X)
    bad = new_result("em", X.shape[0], comps, len(comps), {len(comps): 1.0}, res["junk_weight"],
                     dict(res["diagnostics"]))
    P.interpret_result(bad, X)
    assert not any(len(o["components"]) == 2 for o in bad["objects"] if o["kind"] == "box")
    fixed = refit_after_errors(bad, X, reinterpret=lambda r: P.interpret_result(r, X))
    log = fixed["diagnostics"]["feedback"]
    assert log and log[0]["kept"] and log[0]["bic_after"] < log[0]["bic_before"]
    assert fixed["k"]["map"] == len(comps) + 1
    boxes = [o for o in fixed["objects"] if o["kind"] == "box"]
    assert boxes and len(boxes[0]["faces"]) == 2
    y0, y1 = (f["yaw"] for f in boxes[0]["faces"])
    assert abs(abs(math.degrees((y0 - y1 + math.pi / 2) % math.pi - math.pi / 2)) - 90.0) < 5.0


def test_rjmcmc_chains_may_start_from_the_feedbacks_refit(clutter):
    """Under RJMCMC the feedback's refit joins the EM fits the chains start from: an EM selection
    whose best fit holds the box's two faces in one patch gets the refit (one more patch, lower
    BIC) as its best, and the first chain starts there."""
    import bayesdock.pipeline as P
    from bayesdock.priors import PatchPriors
    from bayesdock.result import new_result
    from samplers.families.patch.em import fit_em
    from samplers.families.patch.layout import NGLOB, Col, Glob
    from samplers.families.patch.select import PatchSelection, make_problem, rows_from_components
    from samplers.rjmcmc import patch_starts

    res, X = clutter
    comps = _blended(res, X)
    diag = res["diagnostics"]
    pre = diag["preprocess"]
    priors = PatchPriors()
    sen = scan_sensor(X, None, pre)
    prob = make_problem(X, sen, priors, floor_z=pre.get("floor_z"), ceiling_z=pre.get("ceiling_z"))
    rows = rows_from_components(comps)
    glob = np.zeros(NGLOB)
    glob[Glob.W0] = 1.0 - rows[:, Col.W].sum()
    glob[Glob.KAPPA] = 0.5
    glob[Glob.BETA_T] = priors.t_expected * priors.t_shape
    fit = fit_em(prob.pts, prob.grid, prob.prior, rows, glob, max_iter=5, init_edges=False, start="blend")
    k = fit.k
    sel = PatchSelection(fits={k: fit}, best_k=k, scores={k: fit.bic()}, problem=prob)
    d = {key: diag[key] for key in ("family", "sensor", "preprocess") if key in diag}
    bad = new_result("em", X.shape[0], comps, k, {k: 1.0}, res["junk_weight"], dict(d))
    P.interpret_result(bad, X)
    assert not any(len(o["components"]) == 2 for o in bad["objects"] if o["kind"] == "box")
    new = P._with_feedback_start(sel, X, prob, priors, d, 2, P.Request(0.5, "box"), {})
    assert any(t["kept"] for t in d["feedback"])
    assert new.best_k == k + 1 and new.scores[k + 1] < sel.scores[k]
    assert new.fits[k] is fit  # the fit it came from stays a start too
    assert patch_starts(new, 2)[0][0].shape[0] == k + 1
    # a selection the feedback cannot improve is returned as it was
    assert P._with_feedback_start(new, X, prob, priors, dict(d), 2, P.Request(0.5, "box"), {}) is new


def test_returns_behind_the_sensor_are_put_in_azimuth_order_across_pi():
    from bayesdock.geometry import azimuth_order

    # a wall 2 m behind the sensor: half its returns at azimuths just below pi, half just above -pi
    y = np.linspace(-0.5, 0.5, 10)
    P = np.column_stack([np.full(10, -2.0), y, np.zeros(10)])
    Q = azimuth_order(P[np.random.default_rng(0).permutation(10)])
    assert np.all(np.diff(Q[:, 1]) < 0) or np.all(np.diff(Q[:, 1]) > 0)  # one sweep along the wall
