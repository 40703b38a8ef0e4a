"""Closed-loop docking in simulation, and the odometry bookkeeping it relies on."""

import math

import numpy as np
import pytest

from bayesdock.dock import compose
from sim.closed_loop import OdometryNoise, execute, move_components, move_goal, run_closed_loop
from sim.scene import pose_world_to_robot


def test_noise_free_execution_matches_the_plan():
    cmd = {"turn": 0.3, "forward": 1.2, "final_turn": -0.5}
    quiet = OdometryNoise(0, 0, 0, 0, 0)
    got = execute((0.0, 0.0, math.pi / 2), cmd, np.random.default_rng(0), quiet)
    want = compose(cmd)
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_moved_components_and_goal_agree_with_the_world():
    cmd = {"turn": -0.4, "forward": 0.8, "final_turn": 0.9}
    comp = [{"mean": [0.5, 3.0, 0.1], "yaw": 0.2, "a": 0.1, "b": 0.05}]
    new = move_components(comp, cmd)[0]
    pose = compose(cmd)  # where the robot believes it is, in the old frame
    ref = pose_world_to_robot({"x": 0.5, "y": 3.0, "yaw": 0.2}, pose)
    assert new["mean"][:2] == pytest.approx([ref["x"], ref["y"]])
    assert new["mean"][2] == 0.1 and new["a"] == 0.1
    assert math.isclose(new["yaw"], ref["yaw"] % math.pi, abs_tol=1e-12)
    g = move_goal({"x": 0.2, "y": 1.5, "yaw": 1.0}, cmd)
    assert g == pytest.approx(pose_world_to_robot({"x": 0.2, "y": 1.5, "yaw": 1.0}, pose))


def test_moved_components_keep_their_thickness():
    """A free-thickness Gaussian's t travels with it (the next scan's EM starts from it), as a patch's
    does; the paper's fixed family has none to carry."""
    cmd = {"turn": 0.1, "forward": 0.5, "final_turn": 0.0}
    free = {"mean": [0.5, 3.0, 0.1], "yaw": 0.2, "a": 0.1, "b": 0.05, "t": 4e-4, "weight": 0.3}
    patch = {**free, "family": "patch", "extent": {"along": [-0.3, 0.3], "up": [-0.2, 0.2]}}
    fixed = {"mean": [0.5, 3.0, 0.1], "yaw": 0.2, "a": 0.1, "b": 0.05}
    got_free, got_patch, got_fixed = move_components([free, patch, fixed], cmd)
    assert got_free["t"] == 4e-4 and "family" not in got_free
    assert got_patch["t"] == 4e-4 and got_patch["extent"] == patch["extent"] and got_patch["weight"] == 0.3
    assert "t" not in got_fixed


def test_box_wall_docks_within_tolerance():
    r = run_closed_loop("box-wall", seed=0, method="em")
    assert r["docked"], r["summary"]
    assert r["scans"] <= 6
    assert r["final_distance_error"] <= 0.05 and r["final_heading_error"] <= math.radians(3)
    assert r["steps"][0]["found"]


def test_no_box_means_no_docking():
    r = run_closed_loop("wall", seed=0, method="em", max_scans=2)
    assert not r["docked"] and "no box" in r["summary"]
    assert all(not s.get("found") for s in r["steps"])


# ------------------------------------------------------------- the staged approach, with a fake fit


class _FakePerception:
    """Stand in for ``fit_scan``: box-wall's true dock goal, seen from the robot's true pose.

    ``perturb(scan_number, goal, distance_to_goal)`` may change the goal, return
    ``(goal, face width)`` (default width 0.5 m) or None (box not found).
    """

    def __init__(self, monkeypatch, perturb=None):
        import sim.closed_loop as cl
        from sim.layouts import make_scene
        from sim.lidar import scan as real_scan

        sc = real_scan(make_scene("box-wall"))
        # from the start pose the robot frame is the world frame
        self.goal_world = next(t for t in sc.truth if t["kind"] == "box")["goal"]
        self.poses = []
        self.perturb = perturb

        def scan(world, pose, rng, standoff, config=None):
            self.poses.append(tuple(pose))
            return real_scan(world, pose=pose, config=config, rng=rng, standoff=standoff)

        monkeypatch.setattr(cl, "lidar_scan", scan)
        monkeypatch.setattr("sim.closed_loop.fit_scan", self.fit)

    def fit(self, points, *, prefer_goal=None, **kw):
        from bayesdock.dock import command_to

        g = pose_world_to_robot(self.goal_world, self.poses[-1])
        width = 0.5
        if self.perturb is not None:
            g = self.perturb(len(self.poses), g, math.hypot(g["x"], g["y"]))
            if isinstance(g, tuple):
                g, width = g
        if g is None:
            dock = {"found": False, "goal": None, "command": None,
                    "reason": "no box in the scene (fake)"}
        else:
            dock = {"found": True, "goal": g, "command": command_to(g), "probability": 0.99,
                    "reason": None, "preferred": prefer_goal is not None, "face": {"width": width}}
        return {"dock": dock, "k": {"map": 2}, "components": []}


def _not_preferred_from(monkeypatch, fake, scan_number):
    """From scan ``scan_number`` on, the fake planner's pick is not the preferred face."""
    orig = fake.fit

    def fit(points, *, prefer_goal=None, **kw):
        out = orig(points, prefer_goal=prefer_goal, **kw)
        if len(fake.poses) >= scan_number:
            out["dock"]["preferred"] = False
        return out

    monkeypatch.setattr("sim.closed_loop.fit_scan", fit)


def test_perfect_perception_docks_in_stages(monkeypatch):
    from bayesdock.dock import STAGE_DISTANCE

    fake = _FakePerception(monkeypatch)
    r = run_closed_loop("box-wall", seed=3)
    assert r["docked"] and r["believes_docked"], r["summary"]
    phases = [s.get("phase") for s in r["steps"]]
    assert phases[:2] == ["stage", "final"] and r["scans"] <= 4
    # the second scan is taken about STAGE_DISTANCE behind the goal (odometry noise: a few cm)
    assert r["steps"][1]["distance_error"] == pytest.approx(STAGE_DISTANCE, abs=0.06)
    assert len(fake.poses) == r["scans"]
    assert r["final_distance_error"] < 0.03 and r["final_heading_error"] < math.radians(2)


def test_box_out_of_sight_at_the_goal_stops_there(monkeypatch):
    # a low box passes under the LIDAR's lowest line near the goal: the robot stays where odometry
    # put it
    _FakePerception(monkeypatch, perturb=lambda n, g, dist: None if dist < 0.3 else g)
    r = run_closed_loop("box-wall", seed=4)
    assert r["docked"] and r["believes_docked"], r["summary"]
    assert r["scans"] == 3 and not r["steps"][-1]["found"] and "odometry" in r["stop_reason"]
    assert r["final_pose"] == r["steps"][-1]["pose"]


def test_box_out_of_sight_at_the_staging_pose_is_approached_by_odometry(monkeypatch):
    # a high sensor over a low box: from the staging pose on the box is below the lowest beam; the
    # last plan's goal, carried by odometry, is approached all the same
    from bayesdock.dock import STAGE_DISTANCE

    _FakePerception(monkeypatch, perturb=lambda n, g, dist: None if dist < STAGE_DISTANCE + 0.2 else g)
    r = run_closed_loop("box-wall", seed=4)
    assert r["docked"] and r["believes_docked"], r["summary"]
    assert r["steps"][1].get("by_odometry") and r["steps"][1]["phase"] == "final"
    assert r["scans"] == 3 and "odometry" in r["stop_reason"]


def test_another_face_after_the_final_approach_is_not_driven_to(monkeypatch):
    def perturb(n, g, dist):
        # after the final approach the fit's best face is another one, 0.9 m away, not the
        # preferred one
        return {"x": g["x"] + 0.9, "y": g["y"], "yaw": g["yaw"] - 1.5} if dist < 0.3 else g

    _not_preferred_from(monkeypatch, _FakePerception(monkeypatch, perturb=perturb), 3)
    r = run_closed_loop("box-wall", seed=5)
    assert r["docked"] and r["believes_docked"], r["summary"]
    assert r["scans"] == 3 and r["final_pose"] == r["steps"][-1]["pose"]
    assert "another face" in r["stop_reason"]


def test_another_box_at_the_staging_pose_does_not_take_the_target_over(monkeypatch):
    # shifted 6027: from the staging pose the low target is under the lowest beam and the planner
    # picks another box 0.9 m away (not the preferred face); the loop makes the final approach to the
    # goal it staged for, carried by odometry, instead of switching to that box
    from bayesdock.dock import STAGE_DISTANCE

    def perturb(n, g, dist):
        if dist < STAGE_DISTANCE + 0.2:
            return {"x": g["x"] + 0.9, "y": g["y"], "yaw": g["yaw"] - 1.5}
        return g

    _not_preferred_from(monkeypatch, _FakePerception(monkeypatch, perturb=perturb), 2)
    r = run_closed_loop("box-wall", seed=4)
    assert r["docked"] and r["believes_docked"], r["summary"]
    s2 = r["steps"][1]
    assert s2["found"] and s2.get("by_odometry") and s2["phase"] == "final" and "another face" in s2["reason"]
    assert r["scans"] == 3 and "odometry" in r["stop_reason"]


def test_near_miss_backs_out_and_approaches_again(monkeypatch):
    from bayesdock.dock import NEAR_LATERAL

    def perturb(n, g, dist):
        if n == 2:  # the staging scan puts the goal 6 cm to the side of the truth
            u = (math.cos(g["yaw"]), math.sin(g["yaw"]))
            return {"x": g["x"] - 0.06 * u[1], "y": g["y"] + 0.06 * u[0], "yaw": g["yaw"]}
        return g

    _FakePerception(monkeypatch, perturb=perturb)
    r = run_closed_loop("box-wall", seed=6)
    assert r["docked"], r["summary"]
    s3 = r["steps"][2]
    # at the goal it sees the miss (more than NEAR_LATERAL to the side) and backs out: a short
    # reverse
    assert abs(s3["offset"]["lateral"]) > NEAR_LATERAL and s3["phase"] == "stage"
    assert s3["command"]["forward"] < 0 and abs(s3["command"]["turn"]) < math.radians(20)
    assert [s["phase"] for s in r["steps"][3:5]] == ["final", "correct"] and r["scans"] <= 6


def test_low_box_docks_in_stages():
    # 0.38 m tall: its top is 0.12 m below the sensor, under the lowest line (-15 deg) within
    # 0.45 m, so the last look that counts is the one from the staging pose
    from sim.scene import Box, Scene, Wall

    s = Scene(floor_z=-0.5, name="low-box")
    s.add(Wall(0.0, 4.6, 0.1, 6.0, 1.2), 0.8)
    s.add(Box(-0.6, 3.6, 0.2, 0.5, 0.4, 0.38), 0.85)
    r = run_closed_loop(s, seed=1, method="em", fit_kwargs={"k_range": range(1, 9), "n_init": 4})
    assert r["docked"], r["summary"]
    assert r["scans"] <= 4 and r["steps"][0]["found"] and r["steps"][0]["phase"] == "stage"


def _shifted(g, lateral):
    u = (math.cos(g["yaw"]), math.sin(g["yaw"]))
    return {"x": g["x"] - lateral * u[1], "y": g["y"] + lateral * u[0], "yaw": g["yaw"]}


def test_a_partly_hidden_face_at_the_goal_does_not_send_the_robot_back(monkeypatch):
    # at the goal the fit sees 0.3 m of the 0.5 m face and puts its goal 10 cm along the face; the
    # two full views before it agreed on the width, so the robot keeps their centre and stays
    def hidden(n, g, dist):
        return (_shifted(g, 0.10), 0.3) if dist < 0.3 else g

    _FakePerception(monkeypatch, perturb=hidden)
    r = run_closed_loop("box-wall", seed=7)
    assert r["docked"] and r["believes_docked"], r["summary"]
    assert r["scans"] == 3 and r["steps"][2]["truncated_view"]
    assert r["steps"][2]["phase"] == "correct"
    assert abs(r["steps"][2]["offset"]["lateral"]) < 0.01

    # without two agreeing full views (the first view here is narrower) the same view is a miss
    def unconfirmed(n, g, dist):
        return hidden(n, g, dist) if dist < 0.3 else (g, 0.5 if n == 2 else 0.25)

    _FakePerception(monkeypatch, perturb=unconfirmed)
    r = run_closed_loop("box-wall", seed=7)
    assert not r["steps"][2]["truncated_view"] and r["steps"][2]["phase"] == "stage"


def test_the_shifted_world_is_the_simulators_shifted_scene():
    """The closed loop on ``"shifted"`` scans the same scene with the same sensor as simulate("shifted")."""
    from internals import _scene

    from sim import simulate
    from sim.lidar import DEFAULT_POSE, scan

    world, cfg = _scene("shifted", 6003)
    ref = simulate("shifted", 6003)
    again = scan(world, DEFAULT_POSE, cfg, np.random.default_rng([6003, 0x51D]))
    np.testing.assert_array_equal(again.points, ref.points)


def test_only_the_named_targets_w_faces_are_true_goals(monkeypatch):
    """With a target, a dock counts only at that object, and with its size only at a W-wide face."""
    from sim.layouts import make_scene
    from sim.lidar import scan as real_scan

    truth = real_scan(make_scene("box-wall")).truth
    box = next(t for t in truth if t["kind"] == "box")
    wall = next(t for t in truth if t["kind"] == "wall")
    dock_w = box["faces"][box["dock_face"]]["width"]
    _FakePerception(monkeypatch)
    assert run_closed_loop("box-wall", seed=3, target_index=box["index"])["docked"]
    r = run_closed_loop("box-wall", seed=3, target_index=wall["index"])
    assert not r["docked"] and "no box in the scene" in r["summary"]
    # told a size whose W fits the docked face: a dock; a W no face has: none to judge against
    ok = run_closed_loop("box-wall", seed=3, target_index=box["index"],
                         fit_kwargs={"target_size": (dock_w, 0.3, 0.4)})
    assert ok["docked"]
    off = run_closed_loop("box-wall", seed=3, target_index=box["index"],
                          fit_kwargs={"target_size": (dock_w + 0.5, 0.3, 0.4)})
    assert not off["docked"] and off["goal"] is None


def test_a_loop_that_never_plans_a_dock_says_why(monkeypatch):
    # a box is there, but the planner refuses it in every scan (with a size: its front does not
    # show): the summary gives the planner's reason, not "no box found"
    _FakePerception(monkeypatch, perturb=lambda n, g, dist: None)
    r = run_closed_loop("box-wall", seed=4, max_scans=2)
    assert not r["docked"] and r["goal"] is None
    assert "no dock planned in any scan" in r["summary"] and "no box in the scene (fake)" in r["summary"]
