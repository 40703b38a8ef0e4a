"""The stages' values (bayesdock.values) and the one converter to and from RESULT.json (bayesdock.result)."""

import copy
import dataclasses

import numpy as np
import pytest
from fakes import FakeModel, FakePosterior  # tests/fakes.py

from bayesdock import classify, dock, interpret
from bayesdock.result import LABELS, fit_from_result, labelling_from_result, new_result, to_result
from bayesdock.values import Component, Extent, Fit, Labelling, family_of, has_free_thickness

PATCH = {"family": "patch", "mean": [0.1, 2.0, -0.2], "yaw": 0.3, "a": 0.0833, "b": 0.03, "t": 4e-4,
         "weight": 0.4, "extent": {"along": [-0.5, 0.5], "up": [-0.3, 0.3]}}
FIXED = {"mean": [1.0, 3.0, 0.0], "yaw": 1.2, "a": 0.2, "b": 0.1, "weight": 0.3}
FREE = dict(FIXED, t=1e-4, sd={"yaw": 0.01, "a": 0.002})


@pytest.mark.parametrize("d", [PATCH, FIXED, FREE], ids=["patch", "gaussian-fixed", "gaussian-free"])
def test_component_round_trips_its_result_entry(d):
    c = Component.from_mapping(d)
    assert c.as_dict() == d
    assert dict(c) == d and len(c) == len(d)
    assert Component.from_mapping(c) is c
    assert Component.from_mapping(c.as_dict()) == c


def test_family_is_a_field():
    p, g, f = (Component.from_mapping(d) for d in (PATCH, FIXED, FREE))
    assert (p.family, g.family, f.family) == ("patch", "gaussian", "gaussian")
    assert p.extent == Extent((-0.5, 0.5), (-0.3, 0.3))
    assert (has_free_thickness(g), has_free_thickness(f), has_free_thickness(p)) == (False, True, True)
    assert family_of([g, p]) == "patch" and family_of([g, f]) == "gaussian" and family_of([]) == "gaussian"
    assert family_of([PATCH]) == "patch" and family_of([FREE]) == "gaussian"  # dictionaries alike
    with pytest.raises(ValueError, match="unknown component family"):
        Component("plane", (0.0, 0.0, 0.0), 0.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="not a component"):
        Component.from_mapping({"mean": [0, 1, 2], "yaw": 0.1})


def test_values_are_frozen():
    c = Component.from_mapping(PATCH)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.yaw = 0.0
    with pytest.raises(TypeError):
        c["yaw"] = 0.0
    out = c.as_dict()
    out["mean"][0] = 99.0
    out["extent"]["along"][0] = -99.0
    assert c["mean"][0] == 0.1 and c.extent.along[0] == -0.5  # a copy, not the value's own lists
    sd = {"yaw": 0.01}
    f = Component.from_mapping(dict(FIXED, sd=sd))
    sd["yaw"] = 9.0
    f.as_dict()["sd"]["yaw"] = 9.0
    assert f.sd == {"yaw": 0.01} and f["sd"] == {"yaw": 0.01}  # neither the caller's nor a reader's change reaches it
    lab = Labelling(np.eye(4)[[0, 1]])
    with pytest.raises(ValueError):
        lab.probs[0, 0] = 0.5


def test_result_round_trips_through_values():
    fit = Fit("rjmcmc", 120, [PATCH, PATCH], 2, {1: 0.25, 2: 0.75}, 0.1, {"seed": 3})
    assert all(isinstance(c, Component) for c in fit.components) and fit.family == "patch"
    P = np.array([[0.7, 0.1, 0.1, 0.1], [0.05, 0.9, 0.03, 0.02]])
    res = to_result(fit, Labelling(P, {"labels_from": "em"}))
    assert res["schema"] == "bayesdock.result/1" and res["k"] == {"map": 2, "posterior": {"1": 0.25, "2": 0.75}}
    assert [c["label"] for c in res["components"]] == ["wall", "box"]
    assert res["components"][1]["label_probs"] == dict(zip(LABELS, P[1], strict=True))
    assert res["diagnostics"] == {"seed": 3, "classifier": {"labels_from": "em"}}
    assert res["dock"]["found"] is False and res["objects"] == []
    back = fit_from_result(res)
    assert back.components == fit.components and back.k_map == 2 and back.k_posterior == {1: 0.25, 2: 0.75}
    assert np.array_equal(labelling_from_result(res).probs, P)
    # the older builder gives the same dictionary for the same fit
    old = new_result("rjmcmc", 120, [dict(PATCH), dict(PATCH)], 2, {1: 0.25, 2: 0.75}, 0.1, {"seed": 3})
    assert to_result(fit) == old


def _fit_em():
    from bayesdock.pipeline import fit_scan
    from sim import simulate

    sc = simulate("box-wall", seed=0)
    return sc, fit_scan(sc.points, method="em", seed=0, n_init=2, family="patch", feedback_rounds=0)


def test_stages_return_new_values_and_leave_their_inputs_alone():
    sc, res = _fit_em()
    before = copy.deepcopy(res)
    fit = fit_from_result(res)
    diag_before = copy.deepcopy(dict(fit.diagnostics))
    comps = [dict(c) for c in res["components"]]
    post = FakePosterior([FakeModel(comps, 0.6, res["junk_weight"]), FakeModel(comps[:-1], 0.4, res["junk_weight"])])
    lab = classify.label_fit(fit, sc.points, post)
    found = interpret.find_objects(fit, lab, sc.points, post)
    plan = dock.plan_dock(found.objects, post)
    assert res == before and dict(fit.diagnostics) == diag_before
    assert lab.probs.shape == (len(fit.components), len(LABELS))
    assert "posterior model set" in lab.classifier["labels_from"]
    assert found.objects and "posterior model set" in found.info["probability_from"]
    # the pipeline's result is what the values give when assembled
    lab0 = classify.label_fit(fit, sc.points)
    found0 = interpret.find_objects(fit, lab0, sc.points)
    again = to_result(fit, lab0, found0, dock.plan_dock(found0.objects))
    assert [c["label_probs"] for c in again["components"]] == [c["label_probs"] for c in res["components"]]
    assert again["objects"] == res["objects"] and again["dock"] == res["dock"]
    assert plan.found == bool(plan.dock["found"])
