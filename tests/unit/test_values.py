"""The stages' values (bayesdock.values) and the one converter to and from RESULT.json (bayesdock.result)."""

import copy
import dataclasses
import json

import numpy as np
import pytest
from fakes import FakeModel, FakePosterior  # tests/fakes.py

from bayesdock import classify, dock, interpret
from bayesdock.result import (
    LABELS,
    fill_plan,
    fit_from_result,
    labelling_from_result,
    new_result,
    objects_from_result,
    plan_from_result,
    to_result,
)
from bayesdock.target import Target
from bayesdock.values import (
    Component,
    Dock,
    DockPlan,
    Extent,
    Face,
    Fit,
    Interpretation,
    Labelling,
    Pose,
    SceneObject,
    TargetCheck,
    family_of,
    has_free_thickness,
)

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


# --------------------------------------------------------------------------- objects and the dock plan


@pytest.fixture(scope="module")
def em_fits():
    """box-wall fitted by patch EM (boxes with their ends seen) and by Gaussian EM (faces with kept_ends)."""
    from bayesdock.pipeline import fit_scan
    from sim import simulate

    sc = simulate("box-wall", seed=0)
    return sc, {fam: fit_scan(sc.points, method="em", seed=0, n_init=2, family=fam, feedback_rounds=0)
                for fam in ("patch", "gaussian")}


def _same_entry(value, entry):
    """A value's entry is the JSON one: equal, and the same keys in the same order (RESULT.json's bytes)."""
    out = value.as_dict()
    assert out == entry and dict(value) == entry
    assert json.dumps(out) == json.dumps(entry)


@pytest.mark.parametrize("family", ["patch", "gaussian"])
def test_objects_round_trip_the_pipelines_entries(em_fits, family):
    res = em_fits[1][family]
    objs = res["objects"]
    assert {o["kind"] for o in objs} >= {"box", "wall"}
    for o in objs:
        v = SceneObject.from_mapping(o)
        _same_entry(v, o)
        assert SceneObject.from_mapping(v) is v and SceneObject.from_mapping(v.as_dict()) == v
        assert all(isinstance(f, Face) for f in v.faces) and isinstance(v.center, tuple)
        assert v.kind == o["kind"] and v.probability == o["probability"] and list(v.components) == o["components"]
        if v.kind == "box":
            assert isinstance(v.target, TargetCheck) and v.target.consistent == o["target"]["consistent"]
            f = v.faces[0]
            assert (f.width, f.sd_offset, f.sd_yaw, f.sd_along) == tuple(o["faces"][0][k] for k in (
                "width", "sd_offset", "sd_yaw", "sd_along"))
        for f, fo in zip(v.faces, o["faces"], strict=True):
            _same_entry(f, fo)
    faces = [f for o in objs for f in o["faces"]]
    if family == "patch":  # the edges and the ends' view are typed; the rest travels in extra
        box = next(SceneObject.from_mapping(o) for o in objs if o["kind"] == "box")
        assert box.faces[0].end_status is not None and box.faces[0].top_seen is not None
        assert all("kept_ends" not in f for f in faces) and "bottom_seen" in box.faces[0].extra
    else:  # the Gaussian family's faces keep their line fit's outermost inliers, untyped
        assert all("kept_ends" in f and "kept_ends" in Face.from_mapping(f).extra for f in faces)
    assert objects_from_result(res) == tuple(SceneObject.from_mapping(o) for o in objs)


def test_dock_plans_round_trip_found_wall_and_refusals(em_fits):
    res = em_fits[1]["patch"]
    assert res["dock"]["found"] and res["objects"][res["dock"]["object"]]["kind"] == "box"
    plans = {"box": res}
    for name, opts in {"wall": {"target": "wall"}, "leg": {"target": "leg"},
                       "weak": {"min_probability": 0.999999},
                       "size": {"target": Target(size=(0.9, 0.9, 0.9))}}.items():
        r = copy.deepcopy(res)
        dock.plan_into_result(r, None, **opts)
        plans[name] = r
    assert plans["wall"]["dock"]["found"] and "face" in plans["wall"]["dock"]
    assert not plans["leg"]["dock"]["found"] and "no leg" in plans["leg"]["dock"]["reason"]
    assert "weak evidence" in plans["weak"]["dock"]["reason"] and "candidate" in plans["weak"]["dock"]
    assert "consistent with the target" in plans["size"]["dock"]["reason"]
    for name, r in plans.items():
        d = Dock.from_mapping(r["dock"])
        _same_entry(d, r["dock"])
        assert d.found == r["dock"]["found"] and d.reason == r["dock"]["reason"]
        if d.found:
            assert isinstance(d.goal, Pose) and d.goal.x == r["dock"]["goal"]["x"]
            assert d.command.forward == r["dock"]["command"]["forward"] and d.face.width == r["dock"]["face"]["width"]
            assert d.goal_sd_face.along == r["dock"]["goal_sd_face"]["along"]
        # the plan read back writes the same dock, method and verdicts
        p = plan_from_result(r)
        again = fill_plan({"objects": [{k: v for k, v in o.items() if k != "target"} for o in r["objects"]],
                           "diagnostics": {}}, p)
        assert again["dock"] == r["dock"] and again["objects"] == r["objects"], name
        assert again["diagnostics"].get("goal_sd_method") == (r["diagnostics"]["goal_sd_method"] if d.found else None)


def test_object_and_plan_values_are_frozen_and_their_own():
    face = {"center": [0.3, 2.0, -0.25], "yaw": 0.2, "normal": [0.2, -0.98, 0.0], "width": 0.5,
            "end_status": ["seen", "hidden"], "sd_offset": 0.001, "bottom_seen": True}
    obj = {"kind": "box", "center": [0.3, 2.0, -0.25], "yaw": 0.2, "probability": 0.9, "components": [0],
           "faces": [face], "colour": "red"}
    o = SceneObject.from_mapping(obj)
    assert o.extra == {"colour": "red"} and list(o)[-1] == "colour" and o.faces[0].extra == {"bottom_seen": True}
    assert o.faces[0].end_status == ("seen", "hidden") and o["faces"][0]["end_status"] == ["seen", "hidden"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.probability = 0.1
    with pytest.raises(TypeError):
        o["kind"] = "wall"
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.faces[0].width = 1.0
    face["width"] = 9.0
    obj["colour"] = "blue"
    out = o.as_dict()
    out["faces"][0]["center"][0] = 99.0
    out["center"][0] = 99.0
    assert o.faces[0].width == 0.5 and o.extra["colour"] == "red" and o["faces"][0]["center"][0] == 0.3
    assert o.center[0] == 0.3
    with pytest.raises(ValueError, match="not a SceneObject"):
        SceneObject.from_mapping({"center": [0, 1, 2]})
    with pytest.raises(ValueError, match="are fields"):
        SceneObject("box", (0.0, 1.0, 0.0), extra={"yaw": 1.0})
    spec = {"kind": "box", "size": [0.6, 0.4, 0.5]}
    d = Dock(reason="r", target_spec=spec)
    spec["size"][0] = 9.0
    assert d.target_spec["size"][0] == 0.6 and d["target_spec"]["size"][0] == 0.6
    assert list(d) == ["found", "object", "probability", "goal", "goal_sd", "command", "reason", "target_spec"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.found = True
    p = DockPlan(d.as_dict(), None, [None, {"rule": "any box", "consistent": True, "why": "w", "front_faces": [0]}])
    assert isinstance(p.dock, Dock) and p.dock == d and p.targets[1].front_faces == (0,) and not p.found
    assert Interpretation([obj]).objects[0] == SceneObject.from_mapping(obj)


def test_planning_leaves_the_objects_alone(em_fits):
    """The planner's verdicts are the plan's (DockPlan.targets): planning twice from one interpretation
    gives each result its own, and a script's dictionaries given to plan_dock stay as they were."""
    sc, res = em_fits[0], em_fits[1]["patch"]
    fit = fit_from_result(res)
    lab = classify.label_fit(fit, sc.points)
    found = interpret.find_objects(fit, lab, sc.points)
    before = [o.as_dict() for o in found.objects]
    for_box = dock.plan_dock(found.objects, target=Target(size=(0.5, 0.4, 0.5)))
    for_wall = dock.plan_dock(found.objects, target="wall")
    assert [o.as_dict() for o in found.objects] == before and all(o.target is None for o in found.objects)
    kinds = [o.kind for o in found.objects]
    assert [t is not None for t in for_box.targets] == [k == "box" for k in kinds]
    assert [t is not None for t in for_wall.targets] == [k == "wall" for k in kinds]
    res_wall = to_result(fit, lab, found, for_wall)
    assert all(("target" in o) == (o["kind"] == "wall") for o in res_wall["objects"])
    assert all(("target" in o) == (o["kind"] == "box") for o in to_result(fit, lab, found, for_box)["objects"])
    dicts = copy.deepcopy(res["objects"])
    for o in dicts:
        o.pop("target", None)
    untouched = copy.deepcopy(dicts)
    p = dock.plan_dock(dicts, target="box")
    assert dicts == untouched and p.dock == Dock.from_mapping(res["dock"])
    assert dock.plan(dicts, target="box") == res["dock"] and dicts == res["objects"]  # the script form fills in place
    with pytest.raises(ValueError, match="a plan of"):
        fill_plan({"objects": dicts[:1]}, p)


def test_fit_options_are_fit_scans_keywords():
    """``pipeline.FitOptions`` is ``fit_scan``'s signature, checked: every keyword but those folded into
    another field (the family picks the path; the target's size and least probability go into
    ``target``) is a field, and nothing else is."""
    import inspect

    from bayesdock.pipeline import FitOptions, fit_scan

    params = set(inspect.signature(fit_scan).parameters) - {"points", "family", "target_size", "min_probability"}
    assert {f.name for f in dataclasses.fields(FitOptions)} == params
