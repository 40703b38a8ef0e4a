"""The paper's feedback loop: an ``error`` component makes EM re-run, and the Figure-3 case is separated."""

import numpy as np
from internals import _feedback  # tests/internals.py

from bayesdock.em import fit_em
from bayesdock.pipeline import Request, interpret_result
from bayesdock.priors import PlanePriors
from bayesdock.result import new_result
from sim import simulate


def _bad_fit():
    """EM started with one component between the box and the wall (Figure 3)."""
    sc = simulate("box-wall", seed=0)
    X = sc.points
    mu0 = np.array([[0.4, 2.6, -0.1], [-1.5, 3.2, 0.1]])
    init = (mu0, np.array([0.0, 0.0]), np.array([0.5, 0.5]), np.array([0.1, 0.1]))
    return sc, X, fit_em(X, 2, n_init=1, init=init, seed=0, warn=False)


def _result(X, f):
    res = new_result("em", X.shape[0], f.components(), f.k, {f.k: 1.0}, f.junk_weight, {"gamma": f.gamma})
    interpret_result(res, X, standoff=0.5, target="box")
    return res


def test_figure3_is_separated_after_feedback():
    sc, X, f = _bad_fit()
    before = _result(X, f)
    assert "error" in [c["label"] for c in before["components"]]
    assert not before["dock"]["found"] or before["dock"]["probability"] < 0.9
    after = _feedback(before, X, f, PlanePriors(), np.random.default_rng(0), Request(0.5, "box"), 2)
    log = after["diagnostics"]["feedback"]
    assert log and log[0]["kept"] and log[0]["errors_before"]
    assert "error" not in [c["label"] for c in after["components"]]
    # the box now has its own component, which holds no wall points to speak of
    box = next(i for i, t in enumerate(sc.truth) if t["kind"] == "box")
    mu = np.array([c["mean"] for c in after["components"]])
    d2 = np.sum((X[:, None, :2] - mu[None, :, :2]) ** 2, axis=2)
    lab = d2.argmin(axis=1)
    jb = np.bincount(lab[sc.labels == box]).argmax()
    assert after["components"][jb]["label"] == "box"
    assert np.mean(sc.labels[lab == jb] == box) > 0.8
    assert after["dock"]["found"]
    goal = next(t for t in sc.truth if t["kind"] == "box")["goal"]
    g = after["dock"]["goal"]
    assert np.hypot(g["x"] - goal["x"], g["y"] - goal["y"]) < 0.05


def test_feedback_keeps_a_good_fit():
    sc = simulate("corner-box", seed=0)
    from bayesdock.pipeline import fit_scan

    r = fit_scan(sc.points, method="em", seed=0, family="gaussian")
    for step in r["diagnostics"]["feedback"]:
        assert len(step["errors_after"]) < len(step["errors_before"]) or not step["kept"]
    assert r["dock"]["found"]
