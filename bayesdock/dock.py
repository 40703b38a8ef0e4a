r"""The docking planner: a goal pose in front of the target and the move command.

Target (:class:`bayesdock.target.Target`): among the scene objects of the target's kind
(default ``box``) that fit its size, if it has one (:func:`bayesdock.target.size_consistency`),
the one likeliest to give a good dock: its probability of existing as that kind (for RJMCMC this
is already averaged over the posterior model set by :mod:`bayesdock.interpret`), times the
chance that the goal at its best face lies within :data:`GOAL_TOLERANCE` of the true one
(:func:`p_goal_within`), and -- with a size -- times how well its seen sides and height fit the
size (``target.log_likelihood`` of the object, near a log Bayes factor of "the target" against
"another box").  Below the target's ``min_probability`` (default
:data:`bayesdock.target.MIN_PROBABILITY`, ``--min-probability``) nothing is commanded:
``dock.found`` is false with the reason.  A scene without an object of that kind, or with none
that fits the size, gives ``found: false`` too, and the reason names the rule and why each box
failed it; a wall is never docked at unless asked for.  Every object of the target's kind gets
a verdict (a :class:`~bayesdock.values.TargetCheck`: ``rule``, ``consistent``, ``why``,
``front_faces``; the plan's ``targets``, RESULT.json's ``target`` of the object), and ``dock``
says ``rule`` and ``target_spec``.  The objects come as :class:`~bayesdock.values.SceneObject`
values (or RESULT.json dictionaries, read as those) and the answer is a
:class:`~bayesdock.values.DockPlan` (its entry a :class:`~bayesdock.values.Dock`); the planner
changes none of the objects.

Docking face (walls and boxes): among the faces that may be docked (with a target size: the
faces whose width fits W, the box's front; without: every seen face) the one whose goal is
likeliest within the tolerance (a face whose ends were both seen, or met the box's other face at
a corner, against one that goes on past a hidden end: :func:`hidden_end_var`); among faces
within :data:`SAME_CHANCE` of the best, the one whose normal (already turned toward the robot)
makes the smallest angle with the direction from the face's centre to the robot (the face seen
most squarely).  For a leg: the point on its circle nearest the robot.  ``dock`` reports
``p_goal_within`` (that chance, given that the object is what it is said to be), the
``goal_tolerance`` it is for and ``goal_sd_face`` (the goal's sd along and across the face).

Goal: ``standoff`` metres in front of the face centre along the normal,
heading :math:`\psi = \operatorname{atan2}(-n_y, -n_x)` (facing the face).

The move command (``command``) and the staged approach of the closed loop are
:mod:`bayesdock.motion`'s (re-exported here: :func:`command_to`, :func:`compose`,
:func:`approach`, ...).  :class:`FaceViews` keeps the goal's position along the face from the views
that saw all of it when a later view sees only part.

``goal_sd`` (EM): the delta method on the face's line fit: offset sd
:math:`\sigma_r/\sqrt{n}`, yaw sd :math:`\sigma_r/\sqrt{\sum t^2}`
(:math:`\sigma_r` the residual sd across the face, :math:`t` the positions
along it; for a box seen on two faces both faces' residuals enter), the
centre along the face from the point spacing at its two ends; the standoff
turns the yaw sd into a lateral sd.  Under RJMCMC the goal is computed for
every model of the model set and ``goal_sd`` combines the spread of the goals
across the models (weighted) with the within-model (EM-style) sd.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bayesdock.geometry import extents
from bayesdock.interpret import CORNER_GAP
from bayesdock.motion import (
    NEAR_LATERAL,
    STAGE_DISTANCE,
    approach,
    command_to,
    compose,
    goal_frame_offset,
    slide_to_depth,
)
from bayesdock.plane import wrap_angle
from bayesdock.result import fill_plan, objects_from_result
from bayesdock.target import (
    BOX_SIDES,
    MIN_PROBABILITY,  # the default least target probability (re-exported)
    Target,
    size_consistency,
)
from bayesdock.values import Dock, DockFace, DockPlan, Face, FaceSD, Pose, SceneObject, TargetCheck, Tolerance

__all__ = ["MIN_PROBABILITY", "wrap_angle", "command_to", "compose", "goal_from_face", "plan", "plan_dock",
           "plan_into_result", "approach", "goal_frame_offset", "slide_to_depth", "FaceViews", "STAGE_DISTANCE",
           "NEAR_LATERAL", "WIDTH_SLACK", "ODOMETRY_TURN", "FUSE_GATE", "GOAL_TOLERANCE", "p_goal_within",
           "goal_axes_sd", "hidden_end_var", "anchored_face", "FaceOption"]



#: a previous goal keeps its face when a face's goal lies within this pose distance of it
PREFER_RADIUS = 0.6


#: two views of a face whose widths differ by at most this (m) saw the same extent of it
WIDTH_SLACK = 0.04
#: the odometry's heading noise per turn, for carrying a goal's heading from one scan to the next:
#: sd = relative share of the turn, plus an additive sd (rad) -- issue #8's robot (2 %, 0.5 deg)
ODOMETRY_TURN = (0.02, math.radians(0.5))
#: two headings of the face more than this many sds apart are not fused (the new one is taken)
FUSE_GATE = 3.0



#: a wall of the last scan, carried here by odometry, and one of this scan are the same wall when
#: their yaws differ by at most this (deg) and their planes by at most this (m): odometry's error
#: over one move is well inside both (2 % of a few metres, a degree or two of turn)
REGISTER_MAX_DEG, REGISTER_MAX_M = 10.0, 0.35
#: a wall this wide (m) or more anchors the frame (a box face may be seen from one scan only)
REGISTER_MIN_WIDTH = 0.5


def _wall_width(c: dict) -> float:
    (lo, hi), _ = extents(c)
    return hi - lo


def _is_wall(c: dict) -> bool:
    lp = c.get("label_probs") or {}
    p = float(lp.get("wall", 0.0)) if lp else (1.0 if c.get("label") == "wall" else 0.0)
    return p > 0.5 and _wall_width(c) >= REGISTER_MIN_WIDTH


def register_walls(previous: list[dict], components: list[dict]) -> dict | None:
    r"""The odometry's error over the last move, read off the walls both scans saw.

    ``previous``: the last scan's components carried into this frame by odometry (where the robot
    believes it is); ``components``: this scan's.  Where the belief is off, a point the belief puts
    at :math:`\hat p` is truly at :math:`p = R(\delta)\hat p + t`.  A wall carried as the line
    :math:`\hat n \cdot \hat p = \hat c` (direction :math:`\hat\psi`) is then seen at yaw
    :math:`\hat\psi + \delta`, on the line :math:`n \cdot p = \hat c + n \cdot t` with
    :math:`n = R(\delta)\hat n`.  So each wall matched (:data:`REGISTER_MAX_DEG`,
    :data:`REGISTER_MAX_M`; wall probability over a half and at least :data:`REGISTER_MIN_WIDTH`
    wide in both scans) gives the turn error (its yaw difference; weighted by the narrower of its two
    seen widths)
    and one equation :math:`n \cdot t = c - \hat c` for the shift.  The shift is their least-squares
    solution; along walls that are all parallel it is not observed, and is taken as zero (the
    minimum-norm solution).  None where no wall matches.

    Returns ``{"dyaw", "dx", "dy", "walls"}`` (rad, m, m, how many matched), for :func:`correct_goal`.
    """
    pairs = []
    for q in previous or ():
        if not _is_wall(q):
            continue
        yq = float(q["yaw"])
        nq = np.array([-math.sin(yq), math.cos(yq)])
        mq = np.asarray(q["mean"][:2], float)
        best = None
        for c in components or ():
            if not _is_wall(c):
                continue
            dy = float(wrap_angle(2.0 * (float(c["yaw"]) - yq))) / 2.0  # axial: yaw is mod pi
            off = float(nq @ (np.asarray(c["mean"][:2], float) - mq))
            if abs(dy) > math.radians(REGISTER_MAX_DEG) or abs(off) > REGISTER_MAX_M:
                continue
            if best is None or abs(off) < abs(best[2]):
                best = (c, dy, off)
        if best is not None:
            pairs.append((q, *best, nq, mq))
    if not pairs:
        return None
    w = np.array([float(min(_wall_width(p[0]), _wall_width(p[1]))) for p in pairs])
    dyaw = float(np.sum(w * np.array([p[2] for p in pairs])) / np.sum(w))
    R = np.array([[math.cos(dyaw), -math.sin(dyaw)], [math.sin(dyaw), math.cos(dyaw)]])
    A, b = [], []
    for (_, c, _, _, nq, mq), wi in zip(pairs, w, strict=True):
        n = R @ nq
        A.append(math.sqrt(wi) * n)
        b.append(math.sqrt(wi) * (float(n @ np.asarray(c["mean"][:2], float)) - float(nq @ mq)))
    t = np.linalg.lstsq(np.array(A), np.array(b), rcond=0.1)[0]  # walls all parallel: no shift along them
    return {"dyaw": dyaw, "dx": float(t[0]), "dy": float(t[1]), "walls": len(pairs)}


def correct_goal(goal: dict, reg: dict | None) -> dict:
    """``goal`` (carried by odometry) moved by :func:`register_walls`'s correction: where it truly is."""
    if not reg:
        return goal
    d = float(reg["dyaw"])
    x, y = float(goal["x"]), float(goal["y"])
    return {**goal, "x": math.cos(d) * x - math.sin(d) * y + float(reg["dx"]),
            "y": math.sin(d) * x + math.cos(d) * y + float(reg["dy"]), "yaw": wrap_angle(float(goal["yaw"]) + d)}


class FaceViews:
    """What a docking loop remembers of the face it docks at, from one scan to the next.

    Any view determines the face's offset and heading well; its centre
    *along* the face comes from the ends of its visible extent, and that
    extent only shrinks when part of the face is missing from a view: a leg
    in front of it casts a shadow, or the fit gives part of the face to
    another component (closed loop, seeds 7000-7219: five such views, 10-29
    cm narrower than the face, their goals 4-16 cm off along it; the full
    views' goals planned with instead were 0.2-1.5 cm off).  So the
    *confirmed width* is the widest extent two views agree on (within
    ``slack``), and a view more than ``slack`` narrower than that is
    *truncated*: the loop plans with the goal of the last full view, moved
    along its approach axis to the truncated view's distance from the face
    (:func:`slide_to_depth`; a shorter line also fits the heading worse).
    With no two views agreeing yet, a view more than ``slack`` narrower than
    *every* one of at least two earlier views is truncated too (seed 7301: views
    of 0.34 and 0.39 m, then 0.25 m from 0.5 m away, part of the face given to
    another component, its heading 4.7 deg off); the narrowest earlier view,
    not the widest, so that one spuriously wide view cannot discard good ones.
    Any other view is a full one and replaces the remembered goal.

    **The face's heading is fused across views** where a view gives its sd (``goal_sd["yaw"]``
    of the plan): the heading remembered from the earlier views, carried by odometry with its
    variance grown by each turn's noise (:data:`ODOMETRY_TURN`), and the new view's heading are
    combined by their inverse variances (a Kalman update of a constant heading), and the goal is
    turned about the face's centre to the fused heading.  A view from 1 m that sees a low face
    on a single ring measures its heading worse than the view from 2.5 m before it that saw it
    on two (closed loop, shifted 6037: 3.4 deg off at the staging pose against 0.2 deg).  A new
    heading more than :data:`FUSE_GATE` combined sds from the remembered one replaces it.

    The remembered goal is in the robot's frame: :meth:`carry` moves it with
    the robot (odometry); :meth:`reset` when the robot turns to another face.
    """

    def __init__(self, slack: float = WIDTH_SLACK, *, standoff: float = 0.5, odometry_turn=ODOMETRY_TURN):
        self.slack = float(slack)
        self.standoff = float(standoff)
        self.odometry_turn = (float(odometry_turn[0]), float(odometry_turn[1]))
        self.reset()

    def reset(self) -> None:
        """Forget the face (another face is the target now)."""
        self.widths: list[float] = []
        self.full_goal: dict | None = None
        self.heading: tuple[float, float] | None = None  # the fused heading and its variance

    def _fuse_heading(self, goal: dict, sd: dict | None) -> dict:
        """The goal turned about its face's centre to the heading fused with the remembered one."""
        if not sd or not math.isfinite(float(sd.get("yaw", math.nan))):
            return goal
        v_new = max(float(sd["yaw"]), 1e-4) ** 2
        psi = float(goal["yaw"])
        if self.heading is None:
            self.heading = (psi, v_new)
            return goal
        h_old, v_old = self.heading
        d = wrap_angle(psi - h_old)
        if abs(d) > FUSE_GATE * math.sqrt(v_old + v_new):
            self.heading = (psi, v_new)
            return goal
        k = v_old / (v_old + v_new)
        fused = wrap_angle(h_old + k * d)  # the Kalman gain k on the innovation d
        self.heading = (fused, v_old * v_new / (v_old + v_new))
        # the face's centre stays where this view saw it; the goal stands off it along the fused heading
        cx = float(goal["x"]) + self.standoff * math.cos(psi)
        cy = float(goal["y"]) + self.standoff * math.sin(psi)
        return {**goal, "x": cx - self.standoff * math.cos(fused), "y": cy - self.standoff * math.sin(fused),
                "yaw": fused}

    def confirmed_width(self) -> float | None:
        """Return the widest extent two of the views agree on (within ``slack``), or None."""
        w = self.widths
        agreed = [min(w[i], w[j]) for i in range(len(w)) for j in range(i + 1, len(w))
                  if abs(w[i] - w[j]) <= self.slack]
        return max(agreed) if agreed else None

    def update(self, goal: dict, width: float | None, sd: dict | None = None) -> tuple[dict, bool]:
        """Take one view: ``(goal to plan with, whether the view was truncated)``.

        ``sd``: the plan's ``goal_sd``; with it a full view's heading is fused with the remembered one.
        """
        if width is None or not math.isfinite(float(width)):
            return self._fuse_heading(goal, sd), False
        ref = self.confirmed_width()
        if ref is None and len(self.widths) >= 2:
            ref = min(self.widths)
        truncated = (ref is not None and self.full_goal is not None
                     and float(width) < ref - self.slack)
        self.widths.append(float(width))
        if truncated:
            return slide_to_depth(self.full_goal, goal), True
        goal = self._fuse_heading(goal, sd)
        self.full_goal = dict(goal)
        return goal, False

    def carry(self, move, command: dict | None = None) -> None:
        """Move the remembered goal into the robot's next frame: ``move(goal) -> goal``.

        ``command``: the move executed (``turn``, ``final_turn``); the remembered heading's
        variance grows by the odometry's noise of both turns.
        """
        if self.heading is not None:
            h, v = self.heading
            moved = move({"x": 0.0, "y": 0.0, "yaw": h})
            if command is not None:
                rel, add = self.odometry_turn
                for t in (command.get("turn", 0.0), command.get("final_turn", 0.0)):
                    v += (rel * float(t)) ** 2 + add**2
            self.heading = (float(moved["yaw"]), v)
        if self.full_goal is not None:
            self.full_goal = move(self.full_goal)


def _squareness(face: Face) -> float:
    """cos of the angle between the face's normal and the direction from its centre to the robot."""
    c = np.asarray(face.center[:2], dtype=float)
    n = np.asarray(face.normal[:2], dtype=float)
    return float(n @ -c / max(np.linalg.norm(c), 1e-12) / max(np.linalg.norm(n), 1e-12))


#: the docking tolerance (m, rad) the planner aims for: the issue's dock success, within 5 cm and 3 deg
#: (the closed loop's and the domain-shift benchmark's too)
GOAL_TOLERANCE = (0.05, math.radians(3.0))
#: faces whose chance of a goal within tolerance is this close to the best are equally good
#: (then the one seen most squarely)
SAME_CHANCE = 0.01
_TOLERANCE_OUT = {"m": GOAL_TOLERANCE[0], "deg": math.degrees(GOAL_TOLERANCE[1])}
_GL_X, _GL_W = np.polynomial.legendre.leggauss(48)


def p_goal_within(s_along: float, s_across: float, s_yaw: float, tolerance=GOAL_TOLERANCE) -> float:
    r"""P(the goal lies within ``tolerance`` (metres, radians) of the true one) under its sds.

    The position error is Gaussian, independent along the face (sd :math:`s_\parallel`) and
    across it (:math:`s_\perp`), the heading error independent of it (:math:`s_\psi`):

    .. math::

        P = P\big(\sqrt{e_\parallel^2 + e_\perp^2} < t_m\big)\, P(|e_\psi| < t_\psi),\qquad
        P(r < t) = \int_{-t}^{t} \phi(x; s_\parallel)\,
        \operatorname{erf}\Big(\frac{\sqrt{t^2 - x^2}}{\sqrt 2\, s_\perp}\Big)\,dx

    (48-point Gauss-Legendre over the position's integral, cut at 8 sd of the error along).
    An sd of 0 is an exact value.
    """
    from scipy.special import erf

    t_m, t_y = (float(v) for v in tolerance)
    s1, s2 = max(float(s_along), 1e-9), max(float(s_across), 1e-9)
    h = min(t_m, 8.0 * s1)  # the along error's density is nil past 8 sd: resolve it, however narrow
    x = h * _GL_X
    dens = np.exp(-0.5 * (x / s1) ** 2) / (s1 * math.sqrt(2.0 * math.pi))
    inner = erf(np.sqrt(np.maximum(t_m**2 - x**2, 0.0)) / (math.sqrt(2.0) * s2))
    p_pos = float(min(max(h * float(_GL_W @ (dens * inner)), 0.0), 1.0))
    p_yaw = 1.0 if s_yaw <= 0.0 else math.erf(t_y / (math.sqrt(2.0) * float(s_yaw)))
    return p_pos * p_yaw


@dataclass(frozen=True, eq=False)
class FaceOption(Mapping):
    """A face the planner may dock at (:class:`~bayesdock.values.Face`) with what it knows of the
    face's whole width, for :func:`hidden_end_var`: the target's width W (``known_width``) and its
    tolerance (``width_tolerance``), or a box's largest side (``max_width``); for a face seen in
    part and extended to W from its seen end (:func:`anchored_face`), which end (``anchored``) and
    the ``seen_width``.  Reads as the face's entry with those keys added (None: left out)."""

    face: Face
    known_width: float | None = None
    max_width: float | None = None
    width_tolerance: float | None = None
    anchored: str | None = None
    seen_width: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "face", Face.from_mapping(self.face))
        view = dict(self.face)
        view.update({k: getattr(self, k) for k in _OPTION_KEYS if getattr(self, k) is not None})
        object.__setattr__(self, "_view", view)

    def __getitem__(self, key):
        return self._view[key]

    def __iter__(self):
        return iter(self._view)

    def __len__(self):
        return len(self._view)

    __hash__ = None

    @classmethod
    def of(cls, face) -> FaceOption:
        """An option of a :class:`FaceOption`, a :class:`~bayesdock.values.Face` or a face dictionary
        (its option keys, where it has any, taken out of it)."""
        if isinstance(face, cls):
            return face
        if isinstance(face, Face):
            return cls(face)
        opts = {k: face[k] for k in _OPTION_KEYS if face.get(k) is not None}
        return cls(Face.from_mapping({k: v for k, v in face.items() if k not in _OPTION_KEYS}), **opts)


_OPTION_KEYS = ("known_width", "max_width", "width_tolerance", "anchored", "seen_width")


def _or0(v) -> float:
    return 0.0 if v is None else float(v)


def _dock_face(options: list[FaceOption], standoff: float):
    """``(option, goal, sd, p_within)``: the face likeliest to give a goal within
    :data:`GOAL_TOLERANCE` (:func:`p_goal_within` of its :func:`goal_axes_sd`); among the faces
    within :data:`SAME_CHANCE` of the best, the one seen most squarely.  None without faces."""
    rows = []
    for f in options:
        goal, sd = goal_from_face(f, standoff)
        rows.append((p_goal_within(*goal_axes_sd(f, standoff)), _squareness(f.face), f, goal, sd))
    if not rows:
        return None
    best = max(r[0] for r in rows)
    q, _, f, goal, sd = max((r for r in rows if r[0] >= best - SAME_CHANCE), key=lambda r: r[1])
    return f, goal, sd, q


def hidden_end_var(face) -> float:
    """The variance (m^2) a face's hidden ends add to its centre along the face.

    The goal stands in front of the middle of the part seen.  Where an end is hidden the face
    goes on past it by an unknown amount: with the face's whole width known (``known_width``,
    a target's W) and both ends hidden, the centre lies uniformly within (W - w) / 2 of the seen
    part's, variance (W - w)^2 / 12; a face extended from its seen end (``anchored``) has its
    centre W/2 from that end, and W is the target's within its tolerance (``width_tolerance``,
    uniform: tol^2 / 12).  Without a width, each hidden end of a box face may hide up to its largest side
    (``max_width``: :data:`bayesdock.target.BOX_SIDES`'s) less the seen width, uniformly, and the
    centre moves half of it: variance (L - w)^2 / 48 each (about the shift's mean, which the goal
    does not take).  Faces without either (a wall's) add nothing.  ``face``: a :class:`FaceOption`,
    a :class:`~bayesdock.values.Face` or a face dictionary with those keys.
    """
    opt = FaceOption.of(face)
    if opt.anchored:  # W from the seen end: W itself is known to the tolerance
        return _or0(opt.width_tolerance) ** 2 / 12.0
    hidden = sum(1 for v in opt.face.end_status or () if v == "hidden")
    if not hidden:
        return 0.0
    w = opt.face.width
    if opt.known_width is not None:
        if hidden < 2:
            return 0.0
        return max(float(opt.known_width) - w, 0.0) ** 2 / 12.0
    if opt.max_width is None:  # not a box face (a wall's extent says nothing here)
        return 0.0
    return hidden * max(float(opt.max_width) - w, 0.0) ** 2 / 48.0


def goal_axes_sd(face, standoff: float) -> tuple[float, float, float]:
    """The goal's sds (m, m, rad) along the face, across it and in heading, for a face of
    :mod:`bayesdock.interpret` (:func:`hidden_end_var`'s ``face``): the line fit's delta-method
    sds (``sd_offset``, ``sd_yaw``, the yaw's lateral share at the standoff), the ends' lattice
    columns (``sd_along``) and the hidden ends (:func:`hidden_end_var`)."""
    opt = FaceOption.of(face)
    s_off = _or0(opt.face.sd_offset)
    s_yaw = _or0(opt.face.sd_yaw)
    s_al = math.sqrt(_or0(opt.face.sd_along) ** 2 + hidden_end_var(opt))
    return math.hypot(s_al, standoff * s_yaw), s_off, s_yaw


def goal_from_face(face, standoff: float) -> tuple[dict, dict]:
    """Goal pose and its sd (x, y, yaw) for a face of :mod:`bayesdock.interpret`
    (:func:`hidden_end_var`'s ``face``; :func:`goal_axes_sd` turned into the scan's frame)."""
    opt = FaceOption.of(face)
    c = np.asarray(opt.face.center[:2], dtype=float)
    n = np.asarray(opt.face.normal[:2], dtype=float)
    n = n / max(np.linalg.norm(n), 1e-12)
    g = c + standoff * n
    goal = {"x": float(g[0]), "y": float(g[1]), "yaw": wrap_angle(math.atan2(-n[1], -n[0]))}
    s_lat, s_off, s_yaw = goal_axes_sd(opt, standoff)
    d = np.array([n[1], -n[0]])
    cov = s_off**2 * np.outer(n, n) + s_lat**2 * np.outer(d, d)
    sd = {"x": float(math.sqrt(cov[0, 0])), "y": float(math.sqrt(cov[1, 1])), "yaw": s_yaw}
    return goal, sd


def _leg_goal(obj: SceneObject, standoff: float):
    c = np.asarray(obj.center[:2], dtype=float)
    r = 0.5 * float((obj.extent or [0.0])[0])
    dist = float(np.linalg.norm(c))
    u = c / max(dist, 1e-12)
    g = c - (r + standoff) * u
    goal = {"x": float(g[0]), "y": float(g[1]), "yaw": wrap_angle(math.atan2(u[1], u[0]))}
    n = max(int(obj.n_points if obj.n_points is not None else 1), 1)
    s = 0.02 / math.sqrt(n)
    return goal, {"x": s, "y": s, "yaw": s / max(dist, 0.1)}


def _goal_distance(g, ref) -> float:
    """A pose distance: metres plus 0.5 m per radian of heading (poses as ``{"x", "y", "yaw"}``)."""
    return math.hypot(g["x"] - ref["x"], g["y"] - ref["y"]) + 0.5 * abs(wrap_angle(g["yaw"] - ref["yaw"]))


def _preferred(cands, prefer: dict, standoff: float, min_probability: float):
    """The (object, face option) whose goal is nearest to ``prefer`` (the last plan carried by
    odometry); ``cands``: ``[(index, object, its face options)]``."""
    best = None
    for i, o, options in cands:
        if o.probability < min_probability or o.kind == "leg" or not options:
            continue
        for f in options:
            g, _ = goal_from_face(f, standoff)
            d = _goal_distance(g, prefer)
            if best is None or d < best[0]:
                best = (d, i, o, f)
    return best if best is not None and best[0] < PREFER_RADIUS else None


def _target_candidates(objects, target) -> tuple[list, list, list]:
    """``(candidates, rejected, checks)``: ``(index, object, check)`` of the objects of the target's
    kind consistent with its size, of the others of its kind, and every object's
    :class:`~bayesdock.values.TargetCheck` (None for the objects of other kinds)."""
    cands, rejected, checks = [], [], [None] * len(objects)
    for i, o in enumerate(objects):
        if o.kind != target.kind:
            continue
        if target.kind == "box":
            m = size_consistency(o, target)
        else:
            m = TargetCheck(target.rule, True, f"any {target.kind}", tuple(range(len(o.faces or ()))))
        checks[i] = m
        (cands if m.consistent else rejected).append((i, o, m))
    return cands, rejected, checks


def _at_corner(face, others) -> list[bool]:
    """For each end of ``face`` (at ``center -/+ width/2`` along its yaw), whether another face of
    the box (``others``) ends within :data:`bayesdock.interpret.CORNER_GAP` of it: the end is the
    box's corner, where the two faces' lines meet, and so is seen whatever its beams did."""
    fv = Face.from_mapping(face)
    c = np.asarray(fv.center[:2], dtype=float)
    d = np.array([math.cos(fv.yaw), math.sin(fv.yaw)])
    w = fv.width
    out = []
    for e in (c - 0.5 * w * d, c + 0.5 * w * d):
        hit = False
        for f in others:
            if f is face:
                continue
            f = Face.from_mapping(f)
            fc = np.asarray(f.center[:2], dtype=float)
            fd = np.array([math.cos(f.yaw), math.sin(f.yaw)])
            fh = 0.5 * f.width
            hit |= bool(min(np.linalg.norm(e - (fc - fh * fd)), np.linalg.norm(e - (fc + fh * fd))) <= CORNER_GAP)
        out.append(hit)
    return out


def _corner_ends_seen(face, others):
    """``face`` with its ends at a corner with another face (:func:`_at_corner`) counted seen in
    ``end_status`` (a new :class:`~bayesdock.values.Face` where that changes anything; else ``face``
    as it came)."""
    fv = Face.from_mapping(face)
    st = fv.end_status
    if not st or "hidden" not in st:
        return face
    new = ["seen" if at else v for v, at in zip(st, _at_corner(face, others), strict=True)]
    return face if new == list(st) else dataclasses.replace(fv, end_status=new)


def anchored_face(face, width: float, others=()):
    """A box face seen in part, extended to its known ``width`` from the end that was seen.

    With a target size the front's width W is known; where the seen face is narrower (one end
    lost to an occluder, to the field of view's edge or to grazing incidence: its
    ``end_status``, :func:`bayesdock.faces.with_ends_seen`) and exactly one end was seen
    -- or meets another face of the box (``others``) at a corner: their ends within
    :data:`bayesdock.interpret.CORNER_GAP` -- the face's centre is put
    W/2 from that end, towards the lost one, so that the goal stands in front of the middle of
    the whole face, not of its seen part: a :class:`FaceOption` that says which end it is
    anchored at (``"-"`` or ``"+"`` along the yaw) and the ``seen_width``.  Otherwise the face is
    returned as it came.
    """
    fv = Face.from_mapping(face)
    w = fv.width
    if width - w <= max(_or0(fv.cell_along), 0.02):
        return face
    c = np.asarray(fv.center[:2], dtype=float)
    d = np.array([math.cos(fv.yaw), math.sin(fv.yaw)])
    ends = (c - 0.5 * w * d, c + 0.5 * w * d)
    seen = [a or b for a, b in zip((s == "seen" for s in (fv.end_status or (None, None))),
                                   _at_corner(face, others), strict=True)]
    if seen.count(True) != 1:
        return face
    k = seen.index(True)
    sgn = 1.0 if k == 0 else -1.0  # from the seen end towards the lost one
    mid = ends[k] + sgn * 0.5 * width * d
    moved = dataclasses.replace(fv, center=(float(mid[0]), float(mid[1]), fv.center[2]), width=float(width))
    return FaceOption(moved, anchored="-" if k == 0 else "+", seen_width=w)


def _faces_for(obj: SceneObject, check: TargetCheck, target) -> list[FaceOption]:
    """The faces of ``obj`` the target may be docked at (with a size: its W-wide faces, ``check``'s
    ``front_faces``, each extended to W from its seen end where it was seen in part:
    :func:`anchored_face`), with the width they may have (``known_width`` W, or a box's largest
    side ``max_width``) for :func:`hidden_end_var`."""
    faces = obj.faces or ()
    if target.size is None or target.kind != "box":
        if obj.kind == "box":
            return [FaceOption(_corner_ends_seen(f, faces), max_width=float(BOX_SIDES[1])) for f in faces]
        return [FaceOption(f) for f in faces]
    out = []
    for k in check.front_faces:
        if k < len(faces):
            opt = FaceOption.of(anchored_face(faces[k], float(target.size[0]), faces))
            out.append(dataclasses.replace(opt, known_width=float(target.size[0]),
                                           width_tolerance=float(target.tolerance)))
    return out


def plan(objects, *, standoff: float = 0.5, target="box", min_probability: float | None = None,
         prefer: dict | None = None) -> dict:
    """The ``dock`` entry (a dictionary) for a script's list of objects (RESULT.json ``objects``):
    :func:`plan_dock` without a posterior.  Each object of the target's kind that is a dictionary
    gets the planner's verdict on it (``target``) in place, as RESULT.json has it."""
    objects = list(objects or [])
    p = plan_dock(objects, None, standoff=standoff, target=target, min_probability=min_probability, prefer=prefer)
    return fill_plan({"objects": objects}, p)["dock"]


def _plan(objects: tuple[SceneObject, ...], tg: Target, standoff: float, prefer) -> tuple[Dock, list]:
    """The dock entry in the representative model and the verdict on each object (see :func:`plan_dock`)."""
    kind = tg.kind
    pmin = tg.min_probability
    cands, rejected, checks = _target_candidates(objects, tg)
    spec = {"target": kind, "rule": tg.rule, "target_spec": tg.to_dict()}

    if prefer is not None and cands:
        hit = _preferred([(i, o, _faces_for(o, c, tg)) for i, o, c in cands], prefer, standoff, pmin)
        if hit is not None:
            _, i, obj, face = hit
            goal, sd = goal_from_face(face, standoff)
            return _found((i, objects[i]), (face, goal, sd), standoff, spec, preferred=True), checks
    if not cands:
        return _no_candidate(objects, rejected, tg, spec), checks
    # the box likeliest to give a good dock: its probability of being a box times the chance of a
    # goal within the tolerance at its best face, and with a size times how well its seen sides and
    # height fit the size (size_consistency's log likelihood, near a Bayes factor against another box)
    # each candidate's best face, once: (face, goal, sd, p_within), or None (a leg, or a box whose
    # dockable face does not show)
    best = {i: None if o.kind == "leg" or not o.faces else _dock_face(_faces_for(o, c, tg), standoff)
            for i, o, c in cands}

    def chance(i):
        # the target seen without its front face stays the target (and is refused below): a box
        # that shows its front is not thereby likelier the target
        return 1.0 if best[i] is None else best[i][3]

    i, obj, _ = max(cands, key=lambda t: math.log(max(t[1].probability, 1e-300))
                    + (0.0 if t[2].log_likelihood is None else t[2].log_likelihood)
                    + math.log(max(chance(t[0]), 1e-300)))
    p = float(obj.probability)
    if p < pmin:
        which = f"the {kind} likeliest the target" if tg.size is not None else f"the {kind} likeliest a good dock"
        return Dock(reason=f"weak evidence: {which} (object {i}) has probability {p:.3f} "
                           f"< {pmin:g} (--min-probability)", **spec, probability=p, candidate=i), checks
    if obj.kind == "leg" or not obj.faces:
        goal, sd = _leg_goal(obj, standoff)
        face = None
    else:
        if best[i] is None:
            return Dock(reason=f"the target box (object {i}) is seen, but not its {tg.size[0]:g} m wide front face",
                        **spec, probability=p, candidate=i), checks
        face, goal, sd, _ = best[i]
    return _found((i, obj), (face, goal, sd), standoff, spec), checks


def _found(target, dock, standoff: float, spec: dict, preferred: bool | None = None) -> Dock:
    """The ``dock`` entry of a found target: ``target`` (index, object), ``dock`` (face option or None
    for a leg, goal, goal sd); ``spec`` the target's rule, ``preferred`` where the face was kept
    for the last plan's goal."""
    (i, obj), (face, goal, sd) = target, dock
    docked = None
    if face is not None:
        s_al, s_ac, s_y = goal_axes_sd(face, standoff)
        f = face.face
        docked = DockFace(center=f.center, normal=f.normal, yaw=f.yaw, width=f.width, anchored=face.anchored,
                          seen_width=face.seen_width)
    else:  # a leg: the goal's sd is the same every way
        s_al, s_ac, s_y = sd["x"], sd["y"], sd["yaw"]
    return Dock(found=True, object=i, probability=float(obj.probability), goal=goal, goal_sd=sd,
                command=command_to(goal), reason=None, standoff=float(standoff), **spec,
                goal_sd_face=FaceSD(float(s_al), float(s_ac)), p_goal_within=p_goal_within(s_al, s_ac, s_y),
                goal_tolerance=Tolerance(**_TOLERANCE_OUT), preferred=preferred, face=docked)


def _no_candidate(objects, rejected, tg, spec: dict) -> Dock:
    """The refusal when no object is a target: none of the kind, or none consistent with its size."""
    kind = tg.kind
    kinds = sorted({o.kind for o in objects})
    if rejected:
        why = "; ".join(f"object {i}: {m.why}" for i, _, m in rejected)
        return Dock(reason=f"no {kind} consistent with the target ({tg.rule}): {why}", **spec)
    return Dock(reason=f"no {kind} in the scene (objects found: {', '.join(kinds) if kinds else 'none'})", **spec)


def plan_dock(objects, posterior=None, *, standoff: float = 0.5, target="box", min_probability: float | None = None,
              prefer: dict | None = None) -> DockPlan:
    """The dock plan for a scene's objects (an :class:`~bayesdock.values.Interpretation`'s
    :class:`~bayesdock.values.SceneObject` values, or RESULT.json ``objects`` dictionaries): a new
    :class:`~bayesdock.values.DockPlan`, its verdict on each object in ``targets``.

    ``target``: a kind name or a :class:`bayesdock.target.Target` (with a size, only boxes
    consistent with it are targets and the goal is in front of a W-wide face).
    ``min_probability``: overrides the target's.  ``prefer`` — the previous scan's goal
    carried into this frame by odometry — keeps the robot on the face it was already
    approaching (a box shows other faces as the robot moves) when a face gives a goal within
    :data:`PREFER_RADIUS` of it.  With a ``posterior``, the goal's standard deviations add the
    spread of the goal over the models of its model set (:func:`_posterior_goals`).
    """
    objects = tuple(SceneObject.from_mapping(o) for o in objects or ())
    tg = Target.of(target)
    if min_probability is not None:
        tg = tg.with_(min_probability=float(min_probability))
    dock, checks = _plan(objects, tg, standoff, prefer)
    method = ("EM: delta method on the dock face's line fit (residual sd across the face -> yaw and offset), "
              "the face's ends each within one azimuth column -> centre along the face, and a hidden end's "
              "unseen part (dock.hidden_end_var); no parameter uncertainty of the mixture itself")
    goals = _posterior_goals(objects, dock, posterior, standoff) if dock.found else []
    if goals:
        dock = _with_model_spread(dock, goals)
        method = (f"posterior: spread of the goal over {len(goals)} models of the model set (weighted) "
                  "combined with the within-model delta-method sd")
    return DockPlan(dock, method if dock.found else None, tuple(checks))


def _with_model_spread(dock: Dock, goals) -> Dock:
    """``dock`` with its goal sds (and the chance of arriving within tolerance) widened by the spread
    of the goal over the models (``goals``: ``[(weight, goal)]``) added to the within-model sds."""
    w = np.array([g[0] for g in goals])
    w = w / w.sum()
    xs = np.array([g[1]["x"] for g in goals])
    ys = np.array([g[1]["y"] for g in goals])
    hs = np.array([g[1]["yaw"] for g in goals])
    mx, my = float(w @ xs), float(w @ ys)
    mh = math.atan2(float(w @ np.sin(hs)), float(w @ np.cos(hs)))
    dh = np.array([wrap_angle(h - mh) for h in hs])
    within = dock.goal_sd
    sd = Pose(x=math.sqrt(float(w @ (xs - mx) ** 2) + within.x ** 2),
              y=math.sqrt(float(w @ (ys - my) ** 2) + within.y ** 2),
              yaw=math.sqrt(float(w @ dh**2) + within.yaw ** 2))
    if dock.p_goal_within is None:
        return dataclasses.replace(dock, goal_sd=sd)
    # the models' spread along and across the goal's heading, added to the within-model sds
    u = np.array([math.cos(mh), math.sin(mh)])  # across the face (the goal faces it)
    e_ac = (xs - mx) * u[0] + (ys - my) * u[1]
    e_al = -(xs - mx) * u[1] + (ys - my) * u[0]
    s_al, s_ac = dock.goal_sd_face.along, dock.goal_sd_face.across
    s_al, s_ac = math.sqrt(float(w @ e_al**2) + s_al**2), math.sqrt(float(w @ e_ac**2) + s_ac**2)
    return dataclasses.replace(dock, goal_sd=sd, goal_sd_face=FaceSD(s_al, s_ac),
                               p_goal_within=p_goal_within(s_al, s_ac, sd.yaw))


def plan_into_result(res: dict, posterior=None, **options) -> dict:
    """:func:`plan_dock` for a RESULT.json dictionary: fills ``res["dock"]``, for a found target
    ``diagnostics.goal_sd_method``, and each object's ``target`` in place from ``res["objects"]``
    (for scripts that hold a result file; the pipeline passes values).  ``options``: :func:`plan_dock`'s."""
    return fill_plan(res, plan_dock(objects_from_result(res), posterior, **options))


def _posterior_goals(objects, dock: Dock, posterior, standoff):
    """``[(weight, goal)]``: the target's goal in every model of the model set that has it.

    Uses the faces that :func:`bayesdock.interpret.find_objects` matched in every model
    (``model_faces`` of the target object); in each model the face whose goal is nearest the
    planned one (the same face of the box).
    """
    if posterior is None:
        return []
    obj = objects[dock.object]
    ref = dock.goal
    out = []
    for mf in obj.model_faces or ():
        if not mf.faces:
            continue
        goals = [goal_from_face(f, standoff)[0] for f in mf.faces]
        out.append((float(mf.weight), min(goals, key=lambda g: _goal_distance(g, ref))))
    return out
