"""The component classifier (issue: higher level, item 1)."""

import json
import math
from importlib import resources

import numba
import numpy as np
import pytest
from fakes import FakeModel, FakePosterior  # tests/fakes.py

from bayesdock.classify import (
    FEATURES,
    Classifier,
    assign_points,
    classify_components,
    component_features,
    label_result,
    load_classifier,
)
from bayesdock.em import fit_em
from bayesdock.plane import plane_from_scatter
from bayesdock.result import LABELS
from sim import simulate


def _fit(name, thickness=None):
    from bayesdock.pipeline import fit_scan

    sc = simulate(name, seed=0)
    old = numba.get_num_threads()
    numba.set_num_threads(1)  # results do not depend on threads; one is fastest for ~1500 points
    try:
        res = fit_scan(sc.points, method="em", seed=0, n_init=4, em_thickness=thickness, family="gaussian")
    finally:
        numba.set_num_threads(old)
    return sc, res


@pytest.fixture(scope="module")
def fits():
    return {n: _fit(n) for n in ("box-wall", "legs", "wall")}


def _main_component(sc, res, obj, face=None):
    lab = assign_points(sc.points, res["components"], res["junk_weight"])
    m = sc.labels == obj
    if face is not None:
        m &= sc.faces == face
    lj = lab[m & (lab >= 0)]
    return int(np.bincount(lj).argmax()), lab


def test_shipped_model_is_json_and_consistent():
    txt = resources.files("bayesdock").joinpath("data/classifier.json").read_text()
    d = json.loads(txt)
    assert d["schema"] == "bayesdock.classifier/1"
    assert tuple(d["features"]) == FEATURES and set(d["labels"]) == set(LABELS)
    clf = load_classifier()
    assert clf.temperature >= 1.0
    assert math.isclose(sum(clf.prior.values()), 1.0)
    for c in LABELS:
        np.linalg.cholesky(clf.cov[c])  # positive definite
    # trained on seeds outside the benchmark range
    assert "seeds" in d["meta"]["trained_on"] and "5000" not in d["meta"]["trained_on"]


def test_every_component_labelled(fits):
    for sc, res in fits.values():
        for c in res["components"]:
            assert c["label"] in LABELS
            assert set(c["label_probs"]) == set(LABELS)
            assert math.isclose(sum(c["label_probs"].values()), 1.0, abs_tol=1e-9)
            assert c["label"] == max(c["label_probs"], key=c["label_probs"].get)


def test_box_in_box_wall_is_box(fits):
    sc, res = fits["box-wall"]
    box = next(i for i, t in enumerate(sc.truth) if t["kind"] == "box")
    j, _ = _main_component(sc, res, box)
    c = res["components"][j]
    assert c["label"] == "box" and c["label_probs"]["box"] > 0.8, c


@pytest.mark.parametrize("scene", ["box-wall", "wall"])
def test_walls_are_walls(fits, scene):
    sc, res = fits[scene]
    lab = assign_points(sc.points, res["components"], res["junk_weight"])
    walls = [i for i, t in enumerate(sc.truth) if t["kind"] == "wall"]
    n_wall = 0
    for j, c in enumerate(res["components"]):
        m = lab == j
        if m.sum() >= 30 and np.isin(sc.labels[m], walls).mean() > 0.9:
            n_wall += 1
            assert c["label"] == "wall" and c["label_probs"]["wall"] > 0.8, (j, c)
    assert n_wall >= 1


def test_legs_are_legs(fits):
    sc, res = fits["legs"]
    n = 0
    for i, t in enumerate(sc.truth):
        if t["kind"] != "leg" or t["n_points"] < 10:
            continue
        j, _ = _main_component(sc, res, i)
        assert res["components"][j]["label"] == "leg", (i, res["components"][j])
        n += 1
    assert n == 4


def test_spurious_component_is_not_an_object(fits):
    # EM on the wall scene can fit a component to spurious returns near the robot
    sc, res = fits["wall"]
    lab = assign_points(sc.points, res["components"], res["junk_weight"])
    for j, c in enumerate(res["components"]):
        m = lab == j
        if m.sum() and np.mean(sc.labels[m] == -1) > 0.5:
            assert c["label"] == "error"


def _merged_box_wall():
    """The paper's Figure 3: one component over the box and the part of the wall behind it."""
    sc = simulate("box-wall", seed=0)
    box = next(i for i, t in enumerate(sc.truth) if t["kind"] == "box")
    wall = next(i for i, t in enumerate(sc.truth) if t["kind"] == "wall")
    X = sc.points
    sel = (sc.labels == box) | ((sc.labels == wall) & (np.abs(X[:, 0] - 0.15) < 1.0))
    P = X[sel]
    c = np.cov(P.T, bias=True)
    th, a, b = plane_from_scatter(c[0, 0], c[0, 1], c[1, 1], c[2, 2], 0.1)
    comp = {"mean": P.mean(axis=0).tolist(), "yaw": th, "a": a, "b": b, "weight": 0.5}
    return sc, comp, P


def test_figure3_merged_component_is_error():
    sc, comp, P = _merged_box_wall()
    p = classify_components(P, [comp], np.zeros(len(P), dtype=int))[0][0]
    probs = dict(zip(LABELS, p, strict=True))
    assert max(probs, key=probs.get) == "error" and probs["error"] > 0.8, probs


def test_figure3_from_a_bad_em_start_is_error():
    """EM with K too small, started with one component between the box and the wall."""
    sc = simulate("box-wall", seed=0)
    X = sc.points
    box = next(i for i, t in enumerate(sc.truth) if t["kind"] == "box")
    mu0 = np.array([[0.4, 2.6, -0.1], [-1.5, 3.2, 0.1]])
    init = (mu0, np.array([0.0, 0.0]), np.array([0.5, 0.5]), np.array([0.1, 0.1]))
    f = fit_em(X, 2, n_init=1, init=init, seed=0, warn=False)
    lab = f.labels(X)
    j = int(np.bincount(lab[(sc.labels == box) & (lab >= 0)]).argmax())
    m = lab == j
    # the component really does hold the box and a good part of the wall
    assert np.sum(sc.labels[m] == box) > 150 and np.sum(sc.labels[m] == 0) > 150
    P, _ = classify_components(X, f.components(), lab, junk_weight=f.junk_weight)
    assert LABELS[int(np.argmax(P[j]))] == "error" and P[j, LABELS.index("error")] > 0.8, P[j]


def test_features_are_finite_for_degenerate_components():
    comp = {"mean": [0.0, 2.0, 0.0], "yaw": 0.0, "a": 1e-4, "b": 1e-4, "weight": 0.1}
    for P in (np.zeros((0, 3)), np.array([[0.0, 2.0, 0.0]]), np.array([[0.0, 2.0, 0.0]] * 5)):
        f = component_features(comp, P)
        assert f.shape == (len(FEATURES),) and np.all(np.isfinite(f))


def test_fit_recovers_separated_classes():
    rng = np.random.default_rng(0)
    F = np.vstack([rng.normal(m, 1.0, size=(200, len(FEATURES))) for m in (0, 4, 8, 12)])
    y = np.repeat(LABELS, 200)
    clf = Classifier.fit(F, y)
    acc = np.mean(np.array(clf.labels)[clf.predict_proba(F).argmax(axis=1)] == y)
    assert acc > 0.99
    clf2 = Classifier.from_dict(json.loads(json.dumps(clf.to_dict())))
    np.testing.assert_allclose(clf2.predict_proba(F[:20]), clf.predict_proba(F[:20]))


def test_posterior_averages_class_probabilities(fits):
    sc, res = fits["box-wall"]
    box = next(i for i, t in enumerate(sc.truth) if t["kind"] == "box")
    comps = [{k: c[k] for k in ("mean", "yaw", "a", "b", "weight", "t") if k in c} for c in res["components"]]
    j, lab = _main_component(sc, res, box)
    # model B (Figure 3): one component over the box and the part of the wall behind it, in place
    # of the box's component and of the wall pieces with much of their points in that part
    _, merged, _ = _merged_box_wall()
    region = (sc.labels == box) | ((sc.labels >= 0) & (np.abs(sc.points[:, 0] - 0.15) < 1.0))
    gone = {i for i in range(len(comps)) if i != j and np.mean(region[lab == i]) > 0.4}
    comps_b = [merged if i == j else dict(c) for i, c in enumerate(comps) if i not in gone]
    jb = sum(1 for i in range(j) if i not in gone)
    lab_b = assign_points(sc.points, comps_b, res["junk_weight"])
    held = sc.labels[lab_b == jb]
    assert np.mean(held == box) < 0.75  # it really holds the box and the wall behind it
    post = FakePosterior([FakeModel(comps, 0.75, res["junk_weight"]), FakeModel(comps_b, 0.25, res["junk_weight"])])
    r1 = {"components": [dict(c) for c in comps], "junk_weight": res["junk_weight"], "diagnostics": {}}
    label_result(r1, sc.points, None)
    r2 = {"components": [dict(c) for c in comps], "junk_weight": res["junk_weight"], "diagnostics": {}}
    label_result(r2, sc.points, post)
    pb_em = r1["components"][j]["label_probs"]["box"]
    pb_post = r2["components"][j]["label_probs"]["box"]
    assert pb_em > 0.8
    # a quarter of the posterior mass calls those points part of an error component
    assert 0.6 * pb_em < pb_post < 0.9 * pb_em
    assert r2["components"][j]["label_probs"]["error"] > 0.1
    assert "posterior model set" in r2["diagnostics"]["classifier"]["labels_from"]
    # the walls are walls in both models
    for i, c in enumerate(r2["components"]):
        if i != j and r1["components"][i]["label"] == "wall":
            assert c["label"] == "wall"


def test_broken_posterior_falls_back_to_map_components(fits):
    sc, res = fits["box-wall"]

    class Broken:
        def model_set(self):
            raise RuntimeError("no models")

    r = {"components": [dict(c) for c in res["components"]], "junk_weight": res["junk_weight"], "diagnostics": {}}
    label_result(r, sc.points, Broken())
    assert [c["label"] for c in r["components"]] == [c["label"] for c in res["components"]]


@pytest.mark.slow
def test_training_script_runs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "clf.json"
    # one room, not the default 60 (at k_max 24 each takes ~30 s)
    r = subprocess.run([sys.executable, str(root / "benchmarks" / "train_classifier.py"), "--seeds", "1000-1003",
                        "--named", "", "--rooms", "1000", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    clf = load_classifier(out)
    assert clf.labels == tuple(json.loads(out.read_text())["labels"])
