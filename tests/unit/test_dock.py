"""The docking planner (issue: higher level, item 4)."""

import math

import numba
import numpy as np
import pytest

from bayesdock.dock import (
    MIN_PROBABILITY,
    NEAR_LATERAL,
    STAGE_DISTANCE,
    WIDTH_SLACK,
    FaceViews,
    approach,
    command_to,
    compose,
    goal_frame_offset,
    plan,
    plan_into_result,
    slide_to_depth,
    wrap_angle,
)
from sim import simulate


def _fit(name, **kw):
    from bayesdock.pipeline import fit_scan

    sc = simulate(name, seed=0)
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        res = fit_scan(sc.points, method="em", seed=0, n_init=4, family="gaussian", **kw)
    finally:
        numba.set_num_threads(old)
    return sc, res


@pytest.fixture(scope="module")
def fits():
    return {n: _fit(n) for n in ("box-wall", "wall")}


def _box(p=0.9, center=(0.3, 2.0), yaw=0.2):
    n = np.array([math.sin(yaw), -math.cos(yaw)])  # toward the robot for a face ahead
    c = np.asarray(center)
    face = {"center": [c[0], c[1], -0.25], "yaw": yaw, "normal": [n[0], n[1], 0.0], "width": 0.5,
            "sd_offset": 0.001, "sd_yaw": 0.002, "sd_along": 0.004}
    return {"kind": "box", "center": [c[0], c[1], -0.25], "yaw": yaw, "probability": p, "components": [0],
            "faces": [face]}


def test_wrap_angle_range():
    for a in np.linspace(-10, 10, 2001):
        w = wrap_angle(a)
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi


def test_command_composes_to_goal_exactly():
    rng = np.random.default_rng(0)
    goals = [{"x": float(x), "y": float(y), "yaw": float(h)}
             for x, y, h in zip(rng.uniform(-4, 4, 500), rng.uniform(-4, 4, 500), rng.uniform(-math.pi, math.pi, 500),
                                strict=True)]
    goals += [{"x": 0.0, "y": 0.0, "yaw": 0.3}, {"x": 0.0, "y": -2.0, "yaw": math.pi}, {"x": 0.0, "y": 1.0, "yaw": 1.5}]
    for g in goals:
        cmd = command_to(g)
        assert cmd["forward"] >= 0
        for k in ("turn", "final_turn"):
            assert -math.pi < cmd[k] <= math.pi
        x, y, h = compose(cmd)
        assert x == pytest.approx(g["x"], abs=1e-12) and y == pytest.approx(g["y"], abs=1e-12)
        assert abs(wrap_angle(h - g["yaw"])) < 1e-12
    # straight ahead: no turn
    c = command_to({"x": 0.0, "y": 2.0, "yaw": math.pi / 2})
    assert c == pytest.approx({"turn": 0.0, "forward": 2.0, "final_turn": 0.0})


def test_goal_is_standoff_in_front_of_face_facing_it():
    d = plan([_box()], standoff=0.5)
    assert d["found"]
    f = d["face"]
    g = np.array([d["goal"]["x"], d["goal"]["y"]])
    c = np.asarray(f["center"][:2])
    n = np.asarray(f["normal"][:2])
    np.testing.assert_allclose(g, c + 0.5 * n, atol=1e-12)
    hdg = np.array([math.cos(d["goal"]["yaw"]), math.sin(d["goal"]["yaw"])])
    np.testing.assert_allclose(hdg, -n, atol=1e-12)
    x, y, h = compose(d["command"])
    assert (x, y) == pytest.approx((d["goal"]["x"], d["goal"]["y"]), abs=1e-12)
    assert all(v > 0 for v in d["goal_sd"].values())


def test_no_box_or_weak_evidence_gives_no_command():
    wall = {"kind": "wall", "center": [0, 3, 0], "yaw": 0.0, "probability": 1.0, "components": [0],
            "faces": [_box()["faces"][0]]}
    d = plan([wall], target="box")
    assert d["found"] is False and d["command"] is None and d["goal"] is None
    assert "no box" in d["reason"]
    d = plan([_box(p=MIN_PROBABILITY - 0.01)])
    assert d["found"] is False and d["command"] is None and d["goal"] is None
    assert "weak evidence" in d["reason"] and d["probability"] == pytest.approx(MIN_PROBABILITY - 0.01)
    d = plan([])
    assert d["found"] is False and "no box" in d["reason"]
    # the most probable box is the target
    d = plan([_box(0.6, (1.0, 2.0)), _box(0.95, (-0.5, 1.5))])
    assert d["found"] and d["object"] == 1


def test_wall_scene_gives_no_dock(fits):
    sc, res = fits["wall"]
    d = res["dock"]
    assert d["found"] is False and d["reason"] and d["command"] is None and d["goal"] is None


def test_box_wall_goal_matches_truth(fits):
    sc, res = fits["box-wall"]
    d = res["dock"]
    assert d["found"], d
    obj = res["objects"][d["object"]]
    assert obj["kind"] == "box" and d["probability"] > 0.8
    tg = next(t for t in sc.truth if t["kind"] == "box")["goal"]
    assert math.hypot(d["goal"]["x"] - tg["x"], d["goal"]["y"] - tg["y"]) < 0.03
    assert abs(math.degrees(wrap_angle(d["goal"]["yaw"] - tg["yaw"]))) < 2.0
    x, y, h = compose(d["command"])
    assert (x, y) == pytest.approx((d["goal"]["x"], d["goal"]["y"]), abs=1e-12)
    assert abs(wrap_angle(h - d["goal"]["yaw"])) < 1e-12
    assert "goal_sd_method" in res["diagnostics"] and res["diagnostics"]["goal_sd_method"].startswith("EM")
    sd = d["goal_sd"]
    assert all(0 < sd[k] < 0.05 for k in ("x", "y")) and 0 < sd["yaw"] < math.radians(3)


def test_target_and_standoff_arguments(fits):
    sc, res = fits["box-wall"]
    r = {k: v for k, v in res.items()}
    plan_into_result(r, None, standoff=1.0, target="box")
    tg = next(t for t in sc.truth if t["kind"] == "box")["goal"]
    g1 = np.array([res["dock"]["goal"]["x"], res["dock"]["goal"]["y"]])
    g2 = np.array([r["dock"]["goal"]["x"], r["dock"]["goal"]["y"]])
    assert np.linalg.norm(g2 - g1) == pytest.approx(0.5, abs=1e-9)
    assert np.linalg.norm(g1 - [tg["x"], tg["y"]]) < 0.03
    plan_into_result(r, None, standoff=0.5, target="wall")
    assert r["dock"]["found"] and res["objects"][r["dock"]["object"]]["kind"] == "wall"
    plan_into_result(r, None, standoff=0.5, target="leg")
    assert not r["dock"]["found"] and "no leg" in r["dock"]["reason"]


class _FakePosterior:
    def model_set(self):
        return []


def test_posterior_goal_sd_combines_models():
    b1, b2 = _box(0.9, (0.3, 2.0)), _box(0.9, (0.34, 2.0))
    obj = dict(b1, model_faces=[{"weight": 0.5, "faces": b1["faces"]}, {"weight": 0.5, "faces": b2["faces"]}])
    res = {"objects": [obj], "diagnostics": {}}
    plan_into_result(res, _FakePosterior(), standoff=0.5)
    d = res["dock"]
    assert d["found"]
    # the two models' goals differ by 4 cm along x: sd about 2 cm
    assert d["goal_sd"]["x"] == pytest.approx(math.hypot(0.02, plan([b1])["goal_sd"]["x"]), rel=1e-6)
    assert res["diagnostics"]["goal_sd_method"].startswith("posterior")


def _aligned_goal(along, lateral, heading_error=0.0):
    """Return the goal (robot frame) ``along`` ahead on its axis, the robot ``lateral`` to its left.

    The robot's heading (+y) is ``heading_error`` more than the goal's.
    """
    psi = math.pi / 2 - heading_error
    u = np.array([math.cos(psi), math.sin(psi)])
    left = np.array([-u[1], u[0]])
    g = along * u - lateral * left  # the robot, at the origin, is g - along * u + lateral * left
    return {"x": float(g[0]), "y": float(g[1]), "yaw": float(psi)}


def _moved(goal, pose):
    """Return ``goal`` (frame of the robot at the origin, heading +y) seen from ``pose``."""
    x, y, h = pose
    dx, dy = goal["x"] - x, goal["y"] - y
    rot = math.pi / 2 - h
    c, s_ = math.cos(rot), math.sin(rot)
    return {"x": c * dx - s_ * dy, "y": s_ * dx + c * dy, "yaw": wrap_angle(goal["yaw"] + rot)}


def test_goal_frame_offset_signs():
    assert goal_frame_offset({"x": 0.0, "y": 1.0, "yaw": math.pi / 2}) == pytest.approx((1, 0, 0))
    # goal ahead and to the right, same heading: the robot is to the goal's left
    got = goal_frame_offset({"x": 0.1, "y": 0.5, "yaw": math.pi / 2})
    assert got == pytest.approx((0.5, 0.1, 0))
    got = goal_frame_offset({"x": 0.0, "y": 0.0, "yaw": math.pi / 2 - 0.1})
    assert got == pytest.approx((0.0, 0.0, 0.1))
    for along, lat, he in ((2.0, 0.7, 0.5), (-0.1, -0.03, -0.2), (0.5, 0.0, 0.0)):
        got = goal_frame_offset(_aligned_goal(along, lat, he))
        assert got == pytest.approx((along, lat, he), abs=1e-12)


def test_far_goal_goes_to_the_staging_pose_first():
    g = {"x": -2.0, "y": 3.0, "yaw": 2.5}
    ap = approach(g)
    assert ap["phase"] == "stage" and ap["command"]["forward"] > 0
    x, y, h = compose(ap["command"])
    # the staging pose: STAGE_DISTANCE behind the goal on its axis, with the goal's heading
    stage = (g["x"] - STAGE_DISTANCE * math.cos(2.5), g["y"] - STAGE_DISTANCE * math.sin(2.5))
    assert (x, y) == pytest.approx(stage, abs=1e-12)
    assert abs(wrap_angle(h - 2.5)) < 1e-12
    # and from there the final approach is one straight drive of STAGE_DISTANCE
    fin = approach({"x": 0.0, "y": STAGE_DISTANCE, "yaw": math.pi / 2})
    assert fin["phase"] == "final"
    want = {"turn": 0.0, "forward": STAGE_DISTANCE, "final_turn": 0.0}
    assert fin["command"] == pytest.approx(want, abs=1e-12)


def test_final_approach_tolerates_a_small_offset_only():
    g = _aligned_goal(0.5, 0.06, math.radians(4.0))
    ap = approach(g)
    assert ap["phase"] == "final"
    x, y, h = compose(ap["command"])
    assert (x, y) == pytest.approx((g["x"], g["y"]), abs=1e-12)
    assert abs(wrap_angle(h - g["yaw"])) < 1e-12
    assert abs(ap["command"]["turn"]) < math.radians(12)
    assert abs(ap["command"]["final_turn"]) < math.radians(12)
    # too far to the side, turned away, or much too far back: stage again
    for bad in (_aligned_goal(0.5, 0.3), _aligned_goal(0.5, 0.0, math.radians(40)),
                _aligned_goal(2.0, 0.0)):
        assert approach(bad)["phase"] == "stage"


def test_near_the_goal_corrections_are_straight_and_turn_little():
    # 2 cm short, 1.5 cm to the side, 2 degrees off: turn to the goal heading, drive 2 cm
    g = _aligned_goal(0.02, 0.015, math.radians(2.0))
    ap = approach(g)
    assert ap["phase"] == "correct"
    c = ap["command"]
    assert c["turn"] == pytest.approx(-math.radians(2.0)) and c["forward"] == pytest.approx(0.02)
    assert c["final_turn"] == 0.0
    x, y, h = compose(c)
    assert abs(wrap_angle(h - g["yaw"])) < 1e-12
    # what is left is the lateral offset, unchanged
    assert goal_frame_offset(_moved(g, (x, y, h)))[:2] == pytest.approx((0.0, 0.015), abs=1e-12)
    # overshot: back up, no half turn
    ap = approach(_aligned_goal(-0.04, 0.0, 0.0))
    assert ap["phase"] == "correct" and ap["command"]["forward"] == pytest.approx(-0.04)
    assert abs(ap["command"]["turn"]) < 1e-12


def test_near_miss_backs_out_to_the_staging_pose():
    g = _aligned_goal(0.01, NEAR_LATERAL + 0.02, math.radians(1.0))
    ap = approach(g)
    assert ap["phase"] == "stage"
    c = ap["command"]
    # backing up: two small turns, not two half turns
    assert c["forward"] < 0
    assert abs(c["turn"]) < math.radians(20) and abs(c["final_turn"]) < math.radians(20)
    x, y, h = compose(c)
    assert (x, y) == pytest.approx((ap["via"]["x"], ap["via"]["y"]), abs=1e-12)
    assert abs(wrap_angle(h - g["yaw"])) < 1e-12
    a, lat, dh = goal_frame_offset(_moved(g, (x, y, h)))
    assert a == pytest.approx(STAGE_DISTANCE) and lat == pytest.approx(0.0, abs=1e-12)
    # a staging pose far behind is driven to forwards
    far = approach(_aligned_goal(-3.0, 0.0, 0.0))
    assert far["phase"] == "stage" and far["command"]["forward"] > 0


def test_a_narrower_view_of_the_face_keeps_the_full_views_centre():
    full = _aligned_goal(0.5, 0.0, 0.0)
    v = FaceViews()
    assert v.update(full, 0.45) == (full, False)  # nothing to compare with yet
    g2 = _aligned_goal(0.5, 0.004, 0.001)
    assert v.update(g2, 0.452) == (g2, False)
    assert v.confirmed_width() == pytest.approx(0.45)
    # part of the face hidden: 9 cm narrower, 5 cm off along the face, 2 degrees off, 1 cm deeper
    bad = _aligned_goal(0.51, 0.05, math.radians(2.0))
    got, truncated = v.update(bad, 0.36)
    assert truncated
    a, lat, dh = goal_frame_offset(got)
    a2, lat2, dh2 = goal_frame_offset(g2)
    # the full view's position along the face and heading, the new view's distance to the face
    assert lat == pytest.approx(lat2, abs=1e-12) and dh == pytest.approx(dh2, abs=1e-12)
    assert a == pytest.approx(goal_frame_offset(bad)[0], abs=2e-3)
    # a view within the slack of the confirmed width, or a wider one, is taken as it is
    for w in (0.45 - WIDTH_SLACK + 0.005, 0.6):
        g = _aligned_goal(0.5, 0.02, 0.0)
        assert v.update(g, w) == (g, False)
    # one earlier view confirms nothing
    v.reset()
    v.update(full, 0.6)
    assert v.update(bad, 0.3) == (bad, False)


def test_a_view_narrower_than_every_earlier_one_is_truncated():
    """Two earlier views that disagree (no confirmed width): narrower than both by the slack is truncated."""
    v = FaceViews()
    g1, g2 = _aligned_goal(2.0, 0.01, 0.0), _aligned_goal(0.5, 0.0, 0.001)
    v.update(g1, 0.338)
    assert v.update(g2, 0.392) == (g2, False)
    assert v.confirmed_width() is None  # 5.4 cm apart: more than the slack
    bad = _aligned_goal(0.0, 0.03, math.radians(4.7))  # seed 7301's close-up view
    got, truncated = v.update(bad, 0.252)
    assert truncated and goal_frame_offset(got)[2] == pytest.approx(goal_frame_offset(g2)[2], abs=1e-12)
    # within the slack of the narrowest earlier view: taken as it is
    v2 = FaceViews()
    v2.update(g1, 0.338)
    v2.update(g2, 0.392)
    ok = _aligned_goal(0.0, 0.0, 0.0)
    assert v2.update(ok, 0.338 - WIDTH_SLACK + 0.005) == (ok, False)
    # one spuriously wide first view and a normal one: the normal one is not discarded
    v3 = FaceViews()
    v3.update(g1, 0.6)
    assert v3.update(g2, 0.4) == (g2, False)


def test_face_views_carry_the_full_goal_with_the_robot():
    v = FaceViews()
    g = _aligned_goal(0.5, 0.0, 0.0)
    v.update(g, 0.5)
    v.update(g, 0.5)
    v.carry(lambda goal: {"x": goal["x"], "y": goal["y"] - 0.5, "yaw": goal["yaw"]})  # 0.5 m ahead
    got, truncated = v.update(_aligned_goal(0.0, 0.08, 0.0), 0.3)
    assert truncated and (got["x"], got["y"]) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_face_views_fuse_the_heading_by_inverse_variance_and_grow_it_with_odometry():
    """The Kalman update of a constant heading: the carried heading's variance grows by the turns' noise."""
    from bayesdock.dock import FUSE_GATE, ODOMETRY_TURN

    v = FaceViews(standoff=0.5)
    g1 = _aligned_goal(1.0, 0.0, 0.0)
    assert v.update(g1, 0.5, {"x": 0.01, "y": 0.01, "yaw": 0.01}) == (g1, False)  # the first view is kept
    turn = 0.4
    v.carry(lambda g: dict(g), {"turn": turn, "forward": 0.5, "final_turn": -turn})
    rel, add = ODOMETRY_TURN
    v_old = 0.01**2 + 2 * ((rel * turn) ** 2 + add**2)
    assert v.heading[1] == pytest.approx(v_old)
    sd_new = 0.02
    g2 = _aligned_goal(0.5, 0.0, math.radians(2.0))  # this view's heading is 2 degrees off
    got, truncated = v.update(g2, 0.5, {"x": 0.01, "y": 0.01, "yaw": sd_new})
    assert not truncated
    k = v_old / (v_old + sd_new**2)
    assert got["yaw"] == pytest.approx(g2["yaw"] + (1.0 - k) * math.radians(2.0), abs=1e-12)
    assert v.heading[1] == pytest.approx(v_old * sd_new**2 / (v_old + sd_new**2))
    # the goal turns about the face's centre: the centre, standoff ahead along the heading, is kept
    c2 = (g2["x"] + 0.5 * math.cos(g2["yaw"]), g2["y"] + 0.5 * math.sin(g2["yaw"]))
    c = (got["x"] + 0.5 * math.cos(got["yaw"]), got["y"] + 0.5 * math.sin(got["yaw"]))
    assert c == pytest.approx(c2, abs=1e-12)
    # a heading far outside both sds replaces the remembered one (another face, or a bad view)
    far = _aligned_goal(0.5, 0.0, 6 * FUSE_GATE * math.sqrt(v.heading[1] + sd_new**2))
    assert v.update(far, 0.5, {"yaw": sd_new})[0] == far and v.heading == (far["yaw"], sd_new**2)
    # without sds nothing is fused (the views as before), and reset forgets the heading
    v.reset()
    assert v.heading is None and v.update(g2, 0.5) == (g2, False) and v.heading is None


def test_slide_to_depth_keeps_the_reference_axis():
    ref = {"x": 0.3, "y": 1.0, "yaw": 1.2}
    got = slide_to_depth(ref, {"x": 0.0, "y": 2.0, "yaw": 0.0})
    assert got["yaw"] == 1.2
    u = (math.cos(1.2), math.sin(1.2))
    d = (got["x"] - ref["x"], got["y"] - ref["y"])
    assert abs(d[0] * u[1] - d[1] * u[0]) < 1e-12  # on ref's axis
    assert d[0] * u[0] + d[1] * u[1] == pytest.approx((0.0 - 0.3) * u[0] + (2.0 - 1.0) * u[1])


def test_a_hidden_end_widens_the_goal_along_the_face():
    """The goal stands in front of the seen part's middle; a hidden end may hide more of the face,
    so the centre is uncertain along it: by (L - w)^2 / 48 per hidden end without a size (L the
    largest box side), by (W - w)^2 / 12 with the target's W known and both ends hidden, and not at
    all for a face extended from its seen end."""
    from bayesdock.dock import goal_from_face, hidden_end_var
    from bayesdock.target import BOX_SIDES

    face = {"center": [0.0, 2.0, -0.3], "normal": [0.0, -1.0, 0.0], "yaw": 0.0, "width": 0.5,
            "sd_offset": 0.001, "sd_yaw": 0.0, "sd_along": 0.004, "end_status": ["seen", "seen"]}
    _, sd0 = goal_from_face(face, 0.5)
    assert sd0["x"] == pytest.approx(0.004) and hidden_end_var(face) == 0.0
    one = dict(face, end_status=["seen", "hidden"], max_width=BOX_SIDES[1])
    assert hidden_end_var(dict(face, end_status=["seen", "hidden"])) == 0.0  # not a box face: no bound
    assert hidden_end_var(one) == pytest.approx((BOX_SIDES[1] - 0.5) ** 2 / 48)
    _, sd1 = goal_from_face(one, 0.5)
    assert sd1["x"] == pytest.approx(math.sqrt(0.004 ** 2 + (BOX_SIDES[1] - 0.5) ** 2 / 48))
    assert sd1["y"] == pytest.approx(0.001)  # across the face (the goal's y here) nothing changes
    both = dict(face, end_status=["hidden", "hidden"], known_width=0.9)
    assert hidden_end_var(both) == pytest.approx(0.4 ** 2 / 12)
    assert hidden_end_var(dict(both, end_status=["seen", "hidden"])) == 0.0  # W known from the seen end
    assert hidden_end_var(dict(one, anchored="+")) == 0.0
    assert hidden_end_var(dict(one, anchored="+", width_tolerance=0.1)) == pytest.approx(0.1 ** 2 / 12)


def test_p_goal_within_matches_monte_carlo():
    """The chance of a goal within the tolerance: a disc of radius t_m under independent normal
    errors along and across the face, times the heading's |e| < t_psi."""
    from bayesdock.dock import GOAL_TOLERANCE, p_goal_within

    rng = np.random.default_rng(3)
    t_m, t_y = GOAL_TOLERANCE
    for s_al, s_ac, s_y in ((0.03, 0.01, 0.0), (0.08, 0.002, 0.02), (0.01, 0.04, 0.05), (0.2, 0.2, 0.1)):
        e = rng.normal(size=(400_000, 3)) * [s_al, s_ac, s_y]
        mc = np.mean((np.hypot(e[:, 0], e[:, 1]) < t_m) & (np.abs(e[:, 2]) < t_y))
        assert p_goal_within(s_al, s_ac, s_y) == pytest.approx(mc, abs=0.003)
    assert p_goal_within(0.0, 0.0, 0.0) == pytest.approx(1.0)
    assert p_goal_within(10.0, 10.0, 0.0) < 1e-4


def _face_at(center, yaw, width, status, n_toward=True):
    n = np.array([math.sin(yaw), -math.cos(yaw)])
    if n @ -np.asarray(center) < 0 and n_toward:
        n = -n
    return {"center": [center[0], center[1], -0.3], "yaw": yaw, "normal": [n[0], n[1], 0.0], "width": width,
            "sd_offset": 0.002, "sd_yaw": 0.002, "sd_along": 0.005, "end_status": status}


def test_the_dock_face_is_the_one_likeliest_within_tolerance():
    """Without a size, a face seen whole beats a squarer one that goes on past a hidden end (its
    centre is unknown along it); of two faces seen alike, the squarer one is docked at; and an end
    at the box's corner with its other face counts as seen."""
    yaw = math.radians(35.0)
    c = np.array([0.0, 2.0])
    d, n = np.array([math.cos(yaw), math.sin(yaw)]), np.array([math.sin(yaw), -math.cos(yaw)])
    # the face square to the robot at 35 deg; its "+" end (centre + w/2 along the yaw) is the corner
    # and its "-" end is hidden
    square = _face_at(c, yaw, 0.5, ["hidden", "seen"])
    corner = c + 0.25 * d
    side_c = corner - 0.3 * n  # the other face runs back from the corner
    side = _face_at(side_c, yaw + math.pi / 2, 0.6, ["seen", "seen"])
    box = {"kind": "box", "center": [0.0, 2.2, -0.3], "yaw": yaw, "probability": 0.95, "components": [0, 1],
           "faces": [square, side]}
    dk = plan([box])
    assert dk["found"] and dk["face"]["width"] == pytest.approx(0.6)  # the whole face, not the squarer part
    assert 0.9 < dk["p_goal_within"] <= 1.0 and dk["goal_tolerance"] == {"m": 0.05, "deg": pytest.approx(3.0)}
    # hidden at the corner instead: the end is the corner, both faces are seen whole, the squarer wins
    from internals import _corner_ends_seen

    at_corner = dict(square, end_status=["seen", "hidden"])
    assert _corner_ends_seen(at_corner, [at_corner, side])["end_status"] == ["seen", "seen"]
    assert plan([dict(box, faces=[at_corner, side])])["face"]["width"] == pytest.approx(0.5)
    # without the corner (the other face far off) the hidden end counts: the whole side face wins
    far = dict(side, center=[side_c[0] + 1.0, side_c[1], -0.3])
    assert _corner_ends_seen(at_corner, [at_corner, far]) is at_corner
    assert plan([dict(box, faces=[at_corner, far])])["face"]["width"] == pytest.approx(0.6)


def test_the_box_docked_at_is_the_likeliest_good_dock():
    """Of two boxes, a slightly less probable one seen whole beats one whose only face was seen in
    part (probability times the chance of a goal within tolerance); a much less probable one does not."""
    part = _box(0.97, (0.5, 2.0))
    part["faces"][0].update(end_status=["hidden", "hidden"], width=0.3)
    whole = _box(0.9, (-0.6, 1.8))
    whole["faces"][0]["end_status"] = ["seen", "seen"]
    dk = plan([part, whole])
    assert dk["found"] and dk["object"] == 1
    assert dk["p_goal_within"] > 0.9
    # a face seen nearly whole (0.9 m, one end hidden) on a box much likelier than the other
    most = _box(0.97, (0.5, 2.0))
    most["faces"][0].update(end_status=["seen", "hidden"], width=0.9)
    weak = _box(0.55, (-0.6, 1.8))
    weak["faces"][0]["end_status"] = ["seen", "seen"]
    p_most = plan([most])["p_goal_within"]
    assert 0.55 < 0.97 * p_most < 0.97  # the test's premise
    assert plan([most, weak])["object"] == 0


def _wall(x, y, yaw, width=3.0, p_wall=0.95):
    return {"family": "patch", "mean": [x, y, 0.0], "yaw": yaw % math.pi, "a": width**2 / 12, "b": 0.1,
            "extent": {"along": [-width / 2, width / 2], "up": [-0.5, 0.5]},
            "label_probs": {"wall": p_wall, "box": 1 - p_wall, "leg": 0.0, "error": 0.0}}


def _seen_off_by(c, dyaw, t):
    """``c`` as the scan sees it when the robot's belief is off by the turn ``dyaw`` and shift ``t``."""
    R = np.array([[math.cos(dyaw), -math.sin(dyaw)], [math.sin(dyaw), math.cos(dyaw)]])
    m = R @ np.asarray(c["mean"][:2]) + np.asarray(t)
    return {**c, "mean": [float(m[0]), float(m[1]), c["mean"][2]], "yaw": (c["yaw"] + dyaw) % math.pi}


def test_register_walls_recovers_the_odometrys_turn_and_shift():
    """Two walls at right angles fix the turn and both shifts; one wall the turn and the shift
    across it (none along it); a box face, a narrow surface or a wall too far off is not used."""
    from bayesdock.dock import correct_goal, register_walls

    dyaw, t = math.radians(3.0), (0.04, -0.06)
    prev = [_wall(0.0, 4.0, 0.0), _wall(-2.5, 2.0, math.pi / 2), _wall(1.0, 1.5, 0.3, width=0.6, p_wall=0.1)]
    now = [_seen_off_by(c, dyaw, t) for c in prev]
    reg = register_walls(prev, now)
    assert reg["walls"] == 2
    assert reg["dyaw"] == pytest.approx(dyaw, abs=1e-9)
    assert (reg["dx"], reg["dy"]) == pytest.approx(t, abs=1e-9)
    # the goal the odometry carried, corrected, is where the scan would put it
    g = {"x": 0.3, "y": 3.2, "yaw": 1.5}
    seen = _seen_off_by({"mean": [g["x"], g["y"], 0.0], "yaw": g["yaw"]}, dyaw, t)
    c = correct_goal(g, reg)
    assert (c["x"], c["y"]) == pytest.approx(tuple(seen["mean"][:2]), abs=1e-9)
    assert c["yaw"] == pytest.approx(g["yaw"] + dyaw, abs=1e-12)
    # one wall: the turn, and the shift across it only
    one = register_walls(prev[:1], now[:1])
    R = np.array([[math.cos(dyaw), -math.sin(dyaw)], [math.sin(dyaw), math.cos(dyaw)]])
    n = R @ np.array([0.0, 1.0])
    assert one["dyaw"] == pytest.approx(dyaw, abs=1e-9)
    assert one["dx"] * n[0] + one["dy"] * n[1] == pytest.approx(float(n @ np.asarray(t)), abs=1e-9)
    assert abs(one["dx"] * n[1] - one["dy"] * n[0]) < 1e-9  # nothing along the wall
    # nothing to go by: no wall matched (turned too far, or shifted too far), or no wall at all
    assert register_walls(prev[:1], [_seen_off_by(prev[0], math.radians(15.0), t)]) is None
    assert register_walls(prev[:1], [_seen_off_by(prev[0], 0.0, (0.0, 0.5))]) is None
    assert register_walls(prev[2:], [_seen_off_by(prev[2], dyaw, t)]) is None
    assert correct_goal(g, None) is g
