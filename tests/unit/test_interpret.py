"""Scene objects from labelled components (issue: higher level, item 3)."""

import math

import numba
import numpy as np
import pytest
from fakes import FakeModel, FakePosterior  # tests/fakes.py

from bayesdock.classify import assign_points
from bayesdock.interpret import fit_piece, match_objects, objects_into_result, scene_objects
from bayesdock.plane import yaw_difference
from bayesdock.result import LABELS
from sim import simulate


def _fit(name):
    from bayesdock.pipeline import fit_scan

    sc = simulate(name, seed=0)
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        res = fit_scan(sc.points, method="em", seed=0, n_init=4, family="gaussian")
    finally:
        numba.set_num_threads(old)
    return sc, res


@pytest.fixture(scope="module")
def fits():
    return {n: _fit(n) for n in ("corner-box", "box-wall")}


def _onehot(kinds):
    P = np.zeros((len(kinds), len(LABELS)))
    for j, k in enumerate(kinds):
        P[j, LABELS.index(k)] = 0.95
        P[j] += 0.05 / len(LABELS)
    return P


def _plane_points(rng, c, yaw, width, z=(-0.5, 0.5), n=300, sd=0.01):
    d = np.array([math.cos(yaw), math.sin(yaw)])
    nn = np.array([-d[1], d[0]])
    t = rng.uniform(-width / 2, width / 2, n)
    xy = np.asarray(c)[None, :] + t[:, None] * d + rng.normal(0, sd, n)[:, None] * nn
    return np.column_stack([xy, rng.uniform(*z, n)])


def _comp_of(P):
    m = P.mean(axis=0)
    p = fit_piece(P)
    return {"mean": m.tolist(), "yaw": p["yaw"], "a": 0.1, "b": 0.1, "weight": 0.1}


def test_contract_fields(fits):
    for sc, res in fits.values():
        assert res["objects"]
        for o in res["objects"]:
            assert o["kind"] in ("wall", "box", "leg")
            assert len(o["center"]) == 3 and all(math.isfinite(v) for v in o["center"])
            if o["kind"] == "leg":
                assert o["yaw"] is None
            else:
                assert 0.0 <= o["yaw"] < math.pi
            assert 0.0 <= o["probability"] <= 1.0
            assert o["components"] and all(0 <= j < len(res["components"]) for j in o["components"])
        used = [j for o in res["objects"] for j in o["components"]]
        assert len(used) == len(set(used)), "a component in two objects"


def test_corner_box_scene_objects(fits):
    sc, res = fits["corner-box"]
    walls = [o for o in res["objects"] if o["kind"] == "wall" and o["probability"] > 0.5]
    boxes = [o for o in res["objects"] if o["kind"] == "box" and o["probability"] > 0.5]
    true_walls = [t for t in sc.truth if t["kind"] == "wall"]
    true_box = next(t for t in sc.truth if t["kind"] == "box")
    # two walls, each one object however many pieces EM cut it into
    assert len(walls) == 2, [(o["kind"], o["center"], o["components"]) for o in res["objects"]]
    for t in true_walls:
        m = [o for o in walls if yaw_difference(o["yaw"], t["yaw"]) < math.radians(1.0)]
        assert len(m) == 1
    front = min(walls, key=lambda o: yaw_difference(o["yaw"], 0.0))
    assert len(front["components"]) >= 2  # EM cuts the 5.5 m wall; the interpreter joins it
    assert len(boxes) == 1 and boxes[0]["probability"] > 0.8
    b = boxes[0]
    P = sc.points[sc.labels == true_box["index"], :2]
    assert np.min(np.linalg.norm(P - np.asarray(b["center"][:2]), axis=1)) < 0.05
    for f in b["faces"]:
        e = min(yaw_difference(f["yaw"], true_box["yaw"]), yaw_difference(f["yaw"], true_box["yaw"] + math.pi / 2))
        assert math.degrees(e) < 2.0
        assert np.asarray(f["normal"][:2]) @ -np.asarray(f["center"][:2]) > 0  # toward the robot


def test_wall_pieces_form_one_object(fits):
    sc, res = fits["box-wall"]
    wall_comps = [j for j, c in enumerate(res["components"]) if c["label"] == "wall"]
    assert len(wall_comps) >= 2
    walls = [o for o in res["objects"] if o["kind"] == "wall"]
    assert len(walls) == 1 and sorted(walls[0]["components"]) == sorted(wall_comps)
    t = next(t for t in sc.truth if t["kind"] == "wall")
    assert walls[0]["extent"][0] == pytest.approx(t["extent"][0], abs=0.3)
    assert math.degrees(yaw_difference(walls[0]["yaw"], t["yaw"])) < 1.0


def test_synthetic_collinear_pieces_and_box_corner():
    rng = np.random.default_rng(1)
    # a 4 m wall at y = 3 cut into three pieces, a box at (0.5, 1.5) showing two faces
    wall = [_plane_points(rng, (x, 3.0), 0.0, 4.0 / 3, n=200) for x in (-4 / 3, 0.0, 4 / 3)]
    yaw = 0.5
    d = np.array([math.cos(yaw), math.sin(yaw)])
    n = np.array([-d[1], d[0]])
    c = np.array([0.5, 1.5])
    fa = _plane_points(rng, c - 0.2 * n, yaw, 0.5, z=(-0.5, -0.1), n=120, sd=0.005)
    fb = _plane_points(rng, c - 0.25 * d, yaw + math.pi / 2, 0.4, z=(-0.5, -0.1), n=90, sd=0.005)
    leg = np.column_stack([rng.normal(-1.0, 0.01, 20), rng.normal(2.0, 0.01, 20), rng.uniform(-0.5, 0.2, 20)])
    parts = wall + [fa, fb, leg]
    X = np.vstack(parts)
    lab = np.concatenate([np.full(len(p), j) for j, p in enumerate(parts)])
    comps = [_comp_of(p) for p in parts]
    objs, info = scene_objects(X, comps, _onehot(["wall"] * 3 + ["box", "box", "leg"]), lab)
    kinds = sorted(o["kind"] for o in objs)
    assert kinds == ["box", "leg", "wall"], [(o["kind"], o["components"]) for o in objs]
    w = next(o for o in objs if o["kind"] == "wall")
    assert w["components"] == [0, 1, 2] and w["extent"][0] == pytest.approx(4.0, abs=0.1)
    assert w["probability"] > 0.99  # noisy-or of three pieces
    b = next(o for o in objs if o["kind"] == "box")
    assert b["components"] == [3, 4] and len(b["faces"]) == 2
    fy = sorted(f["yaw"] for f in b["faces"])
    assert math.degrees(yaw_difference(fy[1] - fy[0], math.pi / 2)) < 1e-6  # refitted perpendicular
    assert math.degrees(yaw_difference(b["yaw"], yaw)) < 1.0
    big = b["faces"][0]
    assert big["width"] == pytest.approx(0.5, abs=0.03)
    assert np.linalg.norm(np.asarray(big["center"][:2]) - (c - 0.2 * n)) < 0.02
    lg = next(o for o in objs if o["kind"] == "leg")
    assert lg["yaw"] is None and np.linalg.norm(np.asarray(lg["center"][:2]) - [-1.0, 2.0]) < 0.01


def test_parallel_box_face_in_front_of_wall_is_not_merged():
    rng = np.random.default_rng(2)
    wall = _plane_points(rng, (0.0, 3.0), 0.0, 4.0, n=400)
    face = _plane_points(rng, (0.2, 2.7), 0.0, 0.5, z=(-0.5, -0.1), n=100, sd=0.005)
    X = np.vstack([wall, face])
    lab = np.r_[np.zeros(400, int), np.ones(100, int)]
    objs, _ = scene_objects(X, [_comp_of(wall), _comp_of(face)], _onehot(["wall", "box"]), lab)
    assert sorted(o["kind"] for o in objs) == ["box", "wall"]


def test_long_box_labelled_run_is_a_wall():
    rng = np.random.default_rng(3)
    parts = [_plane_points(rng, (x, 3.0), 0.0, 0.8, n=150) for x in (-0.4, 0.4)]
    X = np.vstack(parts)
    lab = np.r_[np.zeros(150, int), np.ones(150, int)]
    objs, _ = scene_objects(X, [_comp_of(p) for p in parts], _onehot(["box", "box"]), lab)
    assert [o["kind"] for o in objs] == ["wall"]  # 1.6 m: no box face is that long


def test_error_components_make_no_object():
    rng = np.random.default_rng(4)
    P = _plane_points(rng, (0.0, 2.0), 0.0, 1.0)
    objs, info = scene_objects(P, [_comp_of(P)], _onehot(["error"]), np.zeros(len(P), int))
    assert objs == [] and info["errors"] == [0]


def test_posterior_object_probability(fits):
    sc, res = fits["box-wall"]
    comps = [{k: c[k] for k in ("mean", "yaw", "a", "b", "weight", "t") if k in c} for c in res["components"]]
    box_obj = next(o for o in res["objects"] if o["kind"] == "box")
    no_box = [c for j, c in enumerate(comps) if j not in box_obj["components"]]
    post = FakePosterior([FakeModel(comps, 0.7, res["junk_weight"]), FakeModel(no_box, 0.3, res["junk_weight"])])
    r = {"components": [dict(c) for c in res["components"]], "junk_weight": res["junk_weight"], "diagnostics": {}}
    objects_into_result(r, sc.points, post)
    b = next(o for o in r["objects"] if o["kind"] == "box")
    w = next(o for o in r["objects"] if o["kind"] == "wall")
    assert b["probability"] == pytest.approx(0.7 * b["probability_map_model"], rel=0.02)
    assert w["probability"] > 0.99  # the wall is in both models
    assert sum(mf["weight"] for mf in b["model_faces"]) == pytest.approx(0.7)


def test_match_objects_rules():
    a = {"kind": "box", "center": [0, 2, 0], "yaw": 0.1}
    assert match_objects([a], [dict(a, yaw=0.1 + math.pi / 2)]) == [0]  # a box's other face orientation
    assert match_objects([a], [dict(a, kind="wall")]) == [None]
    assert match_objects([a], [dict(a, center=[0.5, 2, 0])]) == [None]


def test_points_of_objects_are_where_the_object_is(fits):
    sc, res = fits["corner-box"]
    lab = assign_points(sc.points, res["components"], res["junk_weight"])
    for o in res["objects"]:
        m = np.isin(lab, o["components"])
        np.testing.assert_allclose(o["center"], sc.points[m].mean(axis=0), atol=1e-9)


@pytest.mark.parametrize("tail, widened", [(1, False), (4, True)])
def test_one_stray_return_does_not_widen_a_face(tail, widened):
    """A face's end crosses a wide gap only when a run of points follows it: one stray
    return 13 cm past the end leaves the 0.5 m face 0.5 m; a run of four there extends it."""
    rng = np.random.default_rng(5)
    face = _plane_points(rng, (0.0, 1.5), 0.0, 0.5, z=(-0.5, -0.1), n=150, sd=0.004)
    extra = np.column_stack([0.25 + 0.13 + 0.01 * np.arange(tail), np.full(tail, 1.5), np.full(tail, -0.3)])
    X = np.vstack([face, extra])
    lab = np.zeros(len(X), dtype=int)
    objs, _ = scene_objects(X, [_comp_of(X)], _onehot(["box"]), lab)
    b = next(o for o in objs if o["kind"] == "box")
    w = max(f["width"] for f in b["faces"])
    if widened:
        assert w > 0.6, w
    else:
        assert w == pytest.approx(0.5, abs=0.03), w


def test_two_stray_returns_move_neither_a_legs_centre_nor_its_diameter():
    """Shifted 6022: a leg's component took in 2 returns of a box 1.2 m off; the leg object stays
    where its own returns are, as wide as they are."""
    rng = np.random.default_rng(6)
    ang = rng.uniform(math.pi, 2 * math.pi, 9)  # the near half of a 3 cm leg at (1.6, 3.0)
    leg = np.column_stack([1.6 + 0.03 * np.cos(ang), 3.0 + 0.03 * np.sin(ang), rng.uniform(-0.7, -0.4, 9)])
    strays = np.array([[1.0, 4.1, -0.6], [1.01, 4.12, -0.55]])
    X = np.vstack([leg, strays])
    objs, _ = scene_objects(X, [_comp_of(X)], _onehot(["leg"]), np.zeros(len(X), int))
    (o,) = objs
    assert o["kind"] == "leg" and o["n_points"] == 11
    np.testing.assert_allclose(o["center"][:2], leg[:, :2].mean(axis=0), atol=1e-9)
    assert o["extent"][0] <= 0.1  # 2.5 m with the strays


def _rect(rng, x, y, z, n):
    """n returns on the vertical rectangle x0..x1 at y (constant), z0..z1."""
    return np.column_stack([rng.uniform(*x, n), np.full(n, y) + rng.normal(0, 0.005, n), rng.uniform(*z, n)])


@pytest.mark.parametrize("behind_gap", ["box in front", "opening"])
def test_a_wall_goes_on_behind_the_shadow_of_what_stands_in_front(behind_gap):
    """A wall 4 m away, 1.6 m of it hidden (more than GAP_WALL) by a box 2 m away in front: one wall.
    The same two pieces with an opening between them, through which a wall farther back shows, stay
    two (decoy 6248 made two walls of one)."""
    rng = np.random.default_rng(7)
    left = _rect(rng, (-2.5, -0.8), 4.0, (-0.5, 1.0), 300)
    right = _rect(rng, (0.8, 2.5), 4.0, (-0.5, 1.0), 300)
    if behind_gap == "box in front":
        other = _rect(rng, (-0.4, 0.4), 2.0, (-0.5, 1.0), 300)
        kinds = ["wall", "wall", "box"]
    else:
        other = _rect(rng, (-1.2, 1.2), 6.0, (-0.75, 1.5), 300)
        kinds = ["wall", "wall", "wall"]
    X = np.vstack([left, right, other])
    lab = np.repeat([0, 1, 2], 300)
    objs, _ = scene_objects(X, [_comp_of(P) for P in (left, right, other)], _onehot(kinds), lab)
    walls = [o for o in objs if o["kind"] == "wall" and set(o["components"]) & {0, 1}]
    if behind_gap == "box in front":
        assert len(walls) == 1 and walls[0]["components"] == [0, 1]
    else:
        assert len(walls) == 2


def test_a_patch_piece_keeps_its_own_yaw_where_a_corner_pulls_the_returns_line():
    from bayesdock.interpret import fit_piece

    rng = np.random.default_rng(3)
    yaw = math.radians(20.0)
    d, n = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    s = rng.uniform(-0.15, 0.15, 60)
    face = s[:, None] * d + rng.normal(0, 0.01, 60)[:, None] * n
    # the neighbouring face's returns near the corner, running back from the face's end
    u = rng.uniform(0.0, 0.12, 30)
    stub = 0.15 * d + u[:, None] * (-n)
    P = np.column_stack([np.vstack([face, stub]), rng.uniform(0, 0.5, 90)])
    free = fit_piece(P)
    own = fit_piece(P, yaw)
    assert math.degrees(abs(free["yaw"] - yaw)) > 3.0  # the returns' line is pulled toward the corner
    assert own["yaw"] == pytest.approx(yaw, abs=1e-12)
    assert own["n_points"] < 90 and own["width"] == pytest.approx(0.30, abs=0.04)  # the stub past 5 cm is trimmed


def _corner_returns(rng, corner, yaw, la, lb, n=40, noise=0.005):
    """Returns of two perpendicular faces meeting at ``corner`` (x, y): face A along ``yaw`` for
    ``la`` metres, face B along ``yaw + 90 deg`` for ``lb``, heights 0..0.4 m below the sensor."""
    d = np.array([math.cos(yaw), math.sin(yaw)])
    e = np.array([-d[1], d[0]])
    c = np.asarray(corner, float)
    na = int(n * la / (la + lb))
    A = c + rng.uniform(0, la, na)[:, None] * d + rng.normal(0, noise, na)[:, None] * e
    B = c + rng.uniform(0, lb, n - na)[:, None] * e + rng.normal(0, noise, n - na)[:, None] * d
    xy = np.vstack([A, B])
    return np.column_stack([xy, rng.uniform(-0.5, -0.1, n)])


def test_one_patch_over_a_convex_box_corner_is_cut_into_its_two_faces():
    from bayesdock.interpret import corner_arms

    rng = np.random.default_rng(5)
    # the corner nearest the sensor (at the origin), both faces running away from it: a box seen
    # from outside
    P = _corner_returns(rng, (0.0, 2.0), math.radians(30.0), 0.3, 0.2)
    arms = corner_arms(P)
    assert arms is not None  # 24 returns on face A, 16 on B; one near the corner may go either way
    assert all(abs(n - m) <= 1 for n, m in zip(sorted(len(a) for a in arms), (16, 24), strict=True))
    for A in arms:  # each arm is one face: a line with the range noise's scatter
        m = A[:, :2].mean(axis=0)
        assert np.linalg.eigvalsh(np.cov((A[:, :2] - m).T))[0] < 0.01**2
    assert corner_arms(_corner_returns(rng, (0.0, 2.0), math.radians(30.0), 0.5, 0.0)) is None  # one flat face
    # a room's corner seen from inside: both faces run toward the sensor (concave), far off and
    # near, with arms five times longer than the distance to the walls
    assert corner_arms(_corner_returns(rng, (0.0, 3.0), math.radians(-120.0), 0.4, 0.4)) is None
    assert corner_arms(_corner_returns(rng, (-0.3, -0.3), 0.0, 1.5, 1.5, n=60)) is None
    # two faces at 60 degrees: not a box corner
    c = np.array([0.0, 2.0])
    d1, d2 = np.array([math.cos(math.radians(60)), math.sin(math.radians(60))]), np.array([-1.0, 0.0])
    u = rng.uniform(0, 0.3, 40)
    V = np.vstack([c + u[:20, None] * d1, c + u[20:, None] * d2])
    assert corner_arms(np.column_stack([V, rng.uniform(-0.5, -0.1, 40)])) is None


def test_a_box_seen_as_one_corner_patch_gets_two_faces_at_right_angles():
    rng = np.random.default_rng(6)
    P = _corner_returns(rng, (0.5, 2.5), math.radians(20.0), 0.35, 0.25, n=60)
    comp = {"mean": [float(v) for v in P.mean(axis=0)], "yaw": 0.3, "a": 0.01, "b": 0.02, "weight": 1.0}
    probs = np.array([[0.0, 1.0, 0.0, 0.0]])
    objs, _ = scene_objects(P, [comp], probs, np.zeros(len(P), int))
    box = next(o for o in objs if o["kind"] == "box")
    assert len(box["faces"]) == 2
    ya, yb = (f["yaw"] for f in box["faces"])
    assert abs(math.degrees(yaw_difference(ya, yb)) - 90.0) < 1.0
    # the object's yaw is a face's, not that of the line through all the corner's returns
    assert min(math.degrees(yaw_difference(box["yaw"], math.radians(t))) for t in (20.0, 110.0)) < 2.0
