"""Closed-loop docking in simulation: scan -> fit -> plan -> move (with odometry noise) -> scan ...

The robot starts at the world pose (0, 0, pi/2) (its frame is then the world
frame).  Each step it scans from its true pose, fits the scan with the last
scan's components carried into the new frame by *odometry* (the commanded
motion, which is what the robot knows) as the fit's warm start (``fit_scan``'s
``previous``: EM near their K; ``use_previous=False`` fits every scan cold), plans (keeping
to the face it was approaching: the last goal, carried the same way, is the
planner's preference), turns the goal into a staged command
(:func:`bayesdock.dock.approach`: a staging pose first, then the final straight
approach, then straight corrections) and executes it with noise.  It stops when
it believes it has docked (the correction near the goal is below
``stop_distance`` and ``stop_angle``, or the face is out of sight after the
final approach) or after ``max_scans`` scans; success is judged against the
simulator's truth: within
``tol_distance`` (0.05 m, opennav_docking's default threshold) and
``tol_angle`` (3 degrees) of the true goal pose of the box face the robot
chose to dock at in its first plan (the true face nearest to that plan: two
faces of a box seen at about 45 degrees are both fair targets).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bayesdock.dock import (
    GOAL_TOLERANCE,
    NEAR_LATERAL,
    STAGE_DISTANCE,
    FaceViews,
    approach,
    correct_goal,
    register_walls,
)
from bayesdock.io import Scan
from bayesdock.pipeline import fit_scan
from bayesdock.preprocess import preprocess
from bayesdock.target import TOLERANCE
from sim.layouts import make_scene, random_scene
from sim.lidar import decoy_world, shifted_world
from sim.lidar import scan as lidar_scan
from sim.scene import Scene, goal_pose, pose_robot_to_world, pose_world_to_robot, world_to_robot, wrap_angle

__all__ = ["OdometryNoise", "execute", "run_closed_loop", "move_components"]


@dataclass(frozen=True)
class OdometryNoise:
    """Multiplicative and additive noise of the executed motion."""

    turn_rel: float = 0.02  #: relative sd of each turn
    turn_abs: float = math.radians(0.3)  #: additive sd of each turn (rad)
    dist_rel: float = 0.02  #: relative sd of the distance driven
    dist_abs: float = 0.003  #: additive sd of the distance (m)
    lateral: float = 0.003  #: sideways slip sd per metre driven (m)


def execute(pose, command, rng, noise: OdometryNoise = OdometryNoise()):
    """The true world pose after executing ``command`` from ``pose`` with noise."""
    x, y, h = pose
    t1 = command["turn"] * (1 + noise.turn_rel * rng.standard_normal()) + noise.turn_abs * rng.standard_normal()
    d = command["forward"]
    dd = d * (1 + noise.dist_rel * rng.standard_normal()) + noise.dist_abs * rng.standard_normal()
    h = h + t1
    lat = noise.lateral * abs(d) * rng.standard_normal()
    x += dd * math.cos(h) - lat * math.sin(h)
    y += dd * math.sin(h) + lat * math.cos(h)
    t2 = (command["final_turn"] * (1 + noise.turn_rel * rng.standard_normal())
          + noise.turn_abs * rng.standard_normal())
    return (x, y, wrap_angle(h + t2))


def _intended_pose_in_old_frame(command):
    """Where the robot believes it is, in the frame it planned in (heading +y = pi/2)."""
    h = math.pi / 2 + command["turn"]
    d = command["forward"]
    return (d * math.cos(h), d * math.sin(h), h + command["final_turn"])


def move_components(components, command):
    """Carry components (mean, yaw, a, b; the thickness t of a patch or a free-thickness Gaussian; a
    patch's family, extent and weight; the class probabilities) into the frame the robot believes it
    is in after ``command``."""
    pose = _intended_pose_in_old_frame(command)
    dyaw = pose[2] - math.pi / 2
    out = []
    for c in components:
        m = world_to_robot(np.array([c["mean"]], float), pose)[0]
        moved = {"mean": m.tolist(), "yaw": float(np.mod(c["yaw"] - dyaw, math.pi)), "a": c["a"], "b": c["b"]}
        if "t" in c:  # the thickness is the component's own (the frame moves, not it); EM's start uses it
            moved["t"] = c["t"]
        if c.get("family") == "patch":  # a patch keeps its extents and weight too
            moved.update({k: c[k] for k in ("family", "extent", "weight") if k in c})
        if c.get("label_probs"):  # what it was taken for: the prior of what matches it next scan
            moved["label_probs"] = dict(c["label_probs"])
        out.append(moved)
    return out


def move_goal(goal, command):
    """Carry a goal pose into the frame the robot believes it is in after ``command``."""
    return pose_world_to_robot(goal, _intended_pose_in_old_frame(command))


def dock_faces(box: dict, width=None, tolerance: float = TOLERANCE, min_points: int = 1) -> list[dict]:
    """The vertical faces of true box ``box`` (a ``SimScan.truth`` entry) a dock may aim at: those
    with at least ``min_points`` returns, and with ``width`` (the target's W) those whose width
    fits it within ``tolerance`` (both kinds of face where W and D agree within it)."""
    return [f for f in box["faces"] if f.get("kind") != "top" and f.get("normal") is not None
            and f.get("yaw") is not None and f.get("n_points", 0) >= min_points
            and (width is None or abs(float(f["width"]) - float(width)) <= float(tolerance) + 1e-9)]


def _scene(name, seed):
    """``(scene, sensor config or None)`` for a scene name (``random``/``shifted``/``decoy`` with ``seed``)
    or a Scene."""
    if isinstance(name, Scene):
        return name, None
    if name == "shifted":
        return shifted_world(seed)
    if name == "decoy":
        return decoy_world(seed)[:2]
    return (random_scene(seed) if name == "random" else make_scene(name)), None


def _goal_error(goal, pose, goal_world):
    """Compare a planned goal (robot frame at ``pose``) with the truth: ``{distance, heading}``."""
    g = pose_robot_to_world(goal, pose)
    return {"distance": math.hypot(g["x"] - goal_world["x"], g["y"] - goal_world["y"]),
            "heading": abs(wrap_angle(g["yaw"] - goal_world["yaw"]))}


def _errors(pose, goal):
    dx, dy = pose[0] - goal["x"], pose[1] - goal["y"]
    return math.hypot(dx, dy), abs(wrap_angle(pose[2] - goal["yaw"]))


@dataclass(frozen=True)
class _Options:
    """What :func:`run_closed_loop` was asked for, as each step of the loop uses it."""

    method: str
    chains: int
    standoff: float
    target: str
    noise: OdometryNoise
    stop_distance: float
    stop_angle: float
    use_previous: bool
    progress: bool
    fit_kwargs: dict
    stage_distance: float
    near_lateral: float
    target_index: int | None


class _Loop:
    """The docking loop from scan to scan: the robot's true pose, what it carries by odometry (the
    last scan's components and goal, the views of the face), the true goals and the steps' records."""

    def __init__(self, world: Scene, config, name: str, rng: np.random.Generator, opts: _Options):
        self.world, self.config, self.name, self.rng, self.o = world, config, name, rng, opts
        self.pose = (0.0, 0.0, math.pi / 2)
        self.goal_world = None
        self.true_goals = []
        self.previous = None
        self.prev_goal = None
        self.last_phase = None  # the phase of the last command executed
        self.views = FaceViews(standoff=opts.standoff, odometry_turn=(opts.noise.turn_rel, opts.noise.turn_abs))
        self.steps = []
        self.docked_belief = False
        self.stop_reason = None

    def step(self, i: int) -> bool:
        """Scan ``i``: scan, fit, plan and move; True when the robot believes it has docked."""
        sc = lidar_scan(self.world, pose=self.pose, config=self.config,
                        rng=np.random.default_rng(self.rng.integers(2**63)), standoff=self.o.standoff)
        if i == 0:
            self.true_goals = self._true_goals(sc)
        fitted = self._fit(i, sc)
        if fitted is None:
            return False
        res, n_points = fitted
        d = res["dock"]
        rec = {"scan": i + 1, "pose": list(self.pose), "n_points": n_points, "k": res["k"]["map"],
               "found": bool(d["found"])}
        self._judge(d, rec)
        lost = not d["found"] or (self.o.use_previous and not d.get("preferred"))
        lost_reason = d.get("reason") if not d["found"] else "the plan is for another face"
        if self.last_phase in ("final", "correct") and lost:
            # just made the final approach: the face it docked at is out of sight (or another face
            # or object is the planner's pick); the odometry says the robot is at the goal: stay
            rec["reason"] = lost_reason
            self.steps.append(rec)
            self.docked_belief = True
            self.stop_reason = f"after the final approach: {rec['reason']}; docked by odometry"
            return True
        if lost and self.last_phase == "stage" and self.prev_goal is not None \
                and self._final_by_odometry(rec, res, lost_reason):
            return False
        if not d["found"]:
            rec["reason"] = d.get("reason")
            self.steps.append(rec)
            # the robot does not move: the last components and goal still hold in this frame
            return False
        return self._plan(i, d, rec, res)

    def _true_goals(self, sc) -> list:
        """Every vertical face of every box seen (only the target's with ``target_index``), with its
        true goal, in the world frame."""
        fk = self.o.fit_kwargs
        W = (fk.get("target_size") or (None,))[0] if self.o.target_index is not None else None
        tol_w = fk.get("target_tolerance") or TOLERANCE  # faces that fit W are fronts
        return [pose_robot_to_world(goal_pose(f, self.o.standoff), self.pose)
                for t_i, o in enumerate(sc.truth) if o["kind"] == "box"
                and (self.o.target_index is None or t_i == self.o.target_index)
                for f in dock_faces(o, W, tol_w)]

    def _fit(self, i: int, sc):
        """``(fit_scan's result, points fitted)`` of scan ``i``, or None when the scan was unusable
        (recorded as a step with its error: the robot rescans)."""
        o = self.o
        try:
            pre = preprocess(Scan(points=sc.points, source=f"{self.name}#scan{i}"),
                             lattice_aware=o.fit_kwargs.get("family", "patch") == "patch")
        except Exception as e:  # noqa: BLE001 - an unusable scan: record it and rescan
            self.steps.append({"scan": i + 1, "pose": list(self.pose), "error": str(e)})
            return None
        pts = pre.points
        res = fit_scan(pts, method=o.method, seed=int(self.rng.integers(2**31)), chains=o.chains,
                       standoff=o.standoff, target=o.target, previous=self.previous if o.use_previous else None,
                       progress=o.progress, prefer_goal=self.prev_goal if o.use_previous else None,
                       preprocess_info=pre.diagnostics, **o.fit_kwargs)
        return res, int(pts.shape[0])

    def _judge(self, d: dict, rec: dict) -> None:
        """The step's errors against the truth, into ``rec`` (the first plan picks the true goal)."""
        if d["found"] and self.goal_world is None and self.true_goals:
            # judge against the true goal of the face the robot chose to dock at
            planned = pose_robot_to_world(d["goal"], self.pose)
            self.goal_world = min(self.true_goals, key=lambda g: math.hypot(g["x"] - planned["x"],
                                                                            g["y"] - planned["y"])
                                  + 0.5 * abs(wrap_angle(g["yaw"] - planned["yaw"])))
        if self.goal_world is not None:
            rec["distance_error"], rec["heading_error"] = _errors(self.pose, self.goal_world)
            if d["found"]:
                rec["goal_error"] = _goal_error(d["goal"], self.pose, self.goal_world)

    def _final_by_odometry(self, rec: dict, res: dict, lost_reason) -> bool:
        """At the staging pose with the target lost: the final approach to the last goal, carried by
        odometry and corrected by the walls both scans saw; False when that goal asks for no final
        approach (the step then goes on as any other)."""
        # at the staging pose the target is out of view (a low box passes under the lowest beam
        # of a high sensor), and the planner finds nothing or only another box (shifted 6027:
        # switching to it there left the robot 69 cm off): the goal the last scan gave,
        # carried by odometry, still holds -- make the final approach to it
        # -- corrected by the walls both scans saw (the odometry's error over the move)
        reg = register_walls(self.previous, res["components"]) if self.o.use_previous else None
        if reg is not None:
            self.prev_goal = correct_goal(self.prev_goal, reg)
            rec["registration"] = reg
        ap = approach(self.prev_goal, stage_distance=self.o.stage_distance, near_lateral=self.o.near_lateral)
        if ap["phase"] != "final":
            return False
        cmd = ap["command"]
        rec.update(reason=lost_reason, command=cmd, phase="final", by_odometry=True, offset=ap["offset"])
        self.steps.append(rec)
        self._move(cmd, "final", self.prev_goal, self.previous or [])
        return True

    def _plan(self, i: int, d: dict, rec: dict, res: dict) -> bool:
        """The step of a plan: its goal (through the face views), the command, the move; True when
        the correction is below the stop thresholds (the robot then stays)."""
        o = self.o
        if not d.get("preferred"):
            self.views.reset()  # the first plan, or a plan for another face than the last one
        width = (d.get("face") or {}).get("width")
        goal, truncated = self.views.update(d["goal"], width, d.get("goal_sd"))
        if truncated and self.goal_world is not None:
            rec["used_goal_error"] = _goal_error(goal, self.pose, self.goal_world)
        ap = approach(goal, stage_distance=o.stage_distance, near_lateral=o.near_lateral)
        cmd = ap["command"]
        rec.update(command=cmd, phase=ap["phase"], offset=ap["offset"], probability=d["probability"],
                   preferred=bool(d.get("preferred")), face_width=width, truncated_view=truncated)
        self.steps.append(rec)
        if i > 0 and ap["phase"] == "correct" and abs(cmd["forward"]) < o.stop_distance \
                and abs(cmd["turn"]) < o.stop_angle:
            self.docked_belief = True
            self.stop_reason = "the correction is below the stop thresholds"
            return True
        self._move(cmd, ap["phase"], goal, res["components"])
        return False

    def _move(self, cmd: dict, phase: str, goal, components) -> None:
        """Execute ``cmd`` (with noise) and carry ``goal``, ``components`` and the face views by odometry."""
        self.pose = execute(self.pose, cmd, self.rng, self.o.noise)
        self.last_phase = phase
        self.previous = move_components(components, cmd)
        self.prev_goal = move_goal(goal, cmd)
        self.views.carry(lambda g, c=cmd: move_goal(g, c), cmd)

    def outcome(self, seed, max_scans: int, tol_distance: float, tol_angle: float) -> dict:
        """:func:`run_closed_loop`'s result: the steps, and whether the robot docked, judged against the truth."""
        name, goal_world, steps = self.name, self.goal_world, self.steps
        out = {"scene": name, "seed": seed, "method": self.o.method, "scans": len(steps), "max_scans": max_scans,
               "believes_docked": self.docked_belief, "stop_reason": self.stop_reason, "steps": steps,
               "final_pose": list(self.pose),
               "goal": goal_world, "tolerance": {"distance": tol_distance, "angle": tol_angle},
               "stage_distance": self.o.stage_distance}
        if goal_world is None:
            last = next((r.get("reason") for r in reversed(steps) if r.get("reason")), None)
            why = ("no box in the scene" if not self.true_goals else
                   "no dock planned in any scan" + (f" (the planner, last: {last})" if last else ""))
            out.update(docked=False, summary=f"closed loop on {name!r}: {why}, nothing docked at")
            return out
        de, he = _errors(self.pose, goal_world)
        ok = de <= tol_distance and he <= tol_angle
        out.update(docked=bool(ok), final_distance_error=de, final_heading_error=he)
        out["summary"] = (f"closed loop on {name!r}: {'docked' if ok else 'NOT docked'} after {len(steps)} scan(s); "
                          f"final error {de * 100:.1f} cm, {math.degrees(he):.1f} deg "
                          f"(tolerance {tol_distance * 100:.0f} cm, {math.degrees(tol_angle):.0f} deg)")
        return out


def run_closed_loop(scene="box-wall", *, seed=0, method="em", chains=4, max_scans=6, standoff=0.5,
                    target="box", noise: OdometryNoise = OdometryNoise(), tol_distance=GOAL_TOLERANCE[0],
                    tol_angle=GOAL_TOLERANCE[1], stop_distance=0.03, stop_angle=math.radians(1.5),
                    use_previous=True, progress=False, fit_kwargs=None, stage_distance=None,
                    near_lateral=None, config=None, target_index=None) -> dict:
    """Run the docking loop on a simulated scene and say how it went.

    ``scene`` is a scene name (``"random"``, ``"shifted"`` or ``"decoy"`` with ``seed``) or a
    :class:`sim.scene.Scene`; ``config`` the sensor (:class:`sim.lidar.LidarConfig`; default the
    simulator's, or the shifted scene's own sensor).  ``target_index``: the object that is the
    target (its faces only are judged as goals -- with ``fit_kwargs["target_size"]``, only its
    faces that fit W within the target tolerance); default: any face of any box.

    The robot docks in stages (:func:`bayesdock.dock.approach`): from afar it
    drives to a staging pose ``stage_distance`` (default
    :data:`bayesdock.dock.STAGE_DISTANCE`) behind the goal, rescans, then
    makes the final short straight approach; near the goal only straight
    corrections along the dock axis, or, with a lateral offset above
    ``near_lateral`` (default :data:`bayesdock.dock.NEAR_LATERAL`), a retry
    from the staging pose.  A view that saw less of the face than two
    earlier views agreed on keeps their centre along the face, and every view's
    heading of the face is fused with the one carried from the earlier views, its
    variance grown by the odometry's turn noise (:class:`bayesdock.dock.FaceViews`).  It believes it
    has docked when a plan's
    correction is below ``stop_distance`` and ``stop_angle``,
    or when, after a final approach or a correction, the scan no longer
    shows the face it was docking at (a low box passes under the LIDAR's
    lowest line at the goal; a different face or no box there is no reason
    to leave the pose odometry says is the goal).  When the target is out of
    view already at the staging pose (a high sensor with a narrow field of view
    over a low box), or the plan there is not the preferred face (none within
    ``bayesdock.dock.PREFER_RADIUS`` of the staged goal: another box in view,
    shifted 6027; also the same face re-seen that far from the far view's goal),
    the goal of the last plan, carried by odometry and corrected by the walls
    both scans saw (:func:`bayesdock.dock.register_walls`, ``registration`` in the step's
    record), is approached (``by_odometry`` in the step's record).

    Returns
    -------
    dict
        ``docked`` (bool, judged against truth), ``scans`` used, per-step
        records (pose, plan, ``phase``, errors, ``goal_error``: the plan's
        goal against the truth, ``face_width`` and ``truncated_view``: see
        :class:`bayesdock.dock.FaceViews`, with ``used_goal_error`` for the
        goal planned with instead), ``stop_reason``, final errors,
        ``summary`` (one line).
    """
    stage_distance = STAGE_DISTANCE if stage_distance is None else float(stage_distance)
    near_lateral = NEAR_LATERAL if near_lateral is None else float(near_lateral)
    rng = np.random.default_rng(seed)
    world, scene_config = _scene(scene, seed)
    opts = _Options(method=method, chains=chains, standoff=standoff, target=target, noise=noise,
                    stop_distance=stop_distance, stop_angle=stop_angle, use_previous=use_previous, progress=progress,
                    fit_kwargs=dict(fit_kwargs or {}), stage_distance=stage_distance, near_lateral=near_lateral,
                    target_index=target_index)
    loop = _Loop(world, config if config is not None else scene_config,
                 world.name if isinstance(scene, Scene) else scene, rng, opts)
    for i in range(max_scans):
        if loop.step(i):
            break
    return loop.outcome(seed, max_scans, tol_distance, tol_angle)
