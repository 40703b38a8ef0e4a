r"""Robot motion for docking: the move command to a goal pose, and the staged approach of the closed loop.

Command from the current pose (origin, heading +y = pi/2): ``turn`` to face
the goal, drive ``forward`` = |goal|, ``final_turn`` to the goal heading:

.. math::

    \beta = \operatorname{atan2}(g_y, g_x),\quad
    \text{turn} = \mathrm{wrap}(\beta - \pi/2),\quad
    \text{final\_turn} = \mathrm{wrap}(\psi - \beta),

all in (-pi, pi]; :func:`compose` applies a command to a pose.

Docking in stages (the closed loop, :mod:`sim.closed_loop`): :func:`approach` turns the goal into
a command to a *staging pose* :data:`STAGE_DISTANCE` behind the goal, then the final straight
approach, then straight corrections along the dock axis (backing out to the staging pose for a
near miss).  Poses are ``(x, y, heading)`` in the robot frame at the scan (x right, y forward);
headings from +x toward +y.
"""

from __future__ import annotations

import math

from bayesdock.plane import wrap_angle

__all__ = ["command_to", "compose", "goal_frame_offset", "approach", "slide_to_depth", "STAGE_DISTANCE",
           "NEAR_LATERAL"]


def command_to(goal: dict, start_heading: float = math.pi / 2) -> dict:
    """``{"turn", "forward", "final_turn"}`` taking the robot from the origin to ``goal``."""
    gx, gy, psi = float(goal["x"]), float(goal["y"]), float(goal["yaw"])
    dist = math.hypot(gx, gy)
    if dist < 1e-9:
        return {"turn": 0.0, "forward": 0.0, "final_turn": wrap_angle(psi - start_heading)}
    beta = math.atan2(gy, gx)
    return {"turn": wrap_angle(beta - start_heading), "forward": dist, "final_turn": wrap_angle(psi - beta)}


def _reverse_command(goal: dict, start_heading: float = math.pi / 2) -> dict:
    """Like :func:`command_to`, but backing up to the goal (``forward`` < 0, turns below 90 deg)."""
    gx, gy, psi = float(goal["x"]), float(goal["y"]), float(goal["yaw"])
    back = math.atan2(-gy, -gx)  # the heading whose rear points at the goal
    return {"turn": wrap_angle(back - start_heading), "forward": -math.hypot(gx, gy),
            "final_turn": wrap_angle(psi - back)}


def compose(command: dict, start=(0.0, 0.0, math.pi / 2)) -> tuple[float, float, float]:
    """The pose ``(x, y, heading)`` after executing a command from ``start``."""
    x, y, h = (float(v) for v in start)
    h = h + float(command["turn"])
    x += float(command["forward"]) * math.cos(h)
    y += float(command["forward"]) * math.sin(h)
    h = wrap_angle(h + float(command["final_turn"]))
    return x, y, h


#: the staging pose lies this far behind the goal on the approach axis (m): with the default
#: 0.5 m standoff the robot stops 1 m from the face, where the 16-line LIDAR still puts 4 lines on
#: a box 0.35 m tall (at the goal, 0.5 m from the face, the lowest line passes above such a box)
STAGE_DISTANCE = 0.5
#: the final straight approach starts within this share of the stage distance behind the goal ...
_FINAL_ALONG = (0.3, 1.6)
#: ... the lateral offset at most this fraction of the distance to go (a turn of about 17 deg) ...
_FINAL_LATERAL = 0.3
#: ... and the heading within this of the goal's (rad)
_FINAL_HEADING = math.radians(25.0)
#: near the goal (m): corrections are straight moves along the dock axis, never a turn toward a
#: point a few centimetres away (a 90-degree turn there costs more heading than it gains)
_NEAR = 0.15
#: near the goal, a lateral offset above this (m) backs out to the staging pose and approaches
#: again (a docking server's retry): opennav_docking's 0.05 m docking threshold less a 0.015 m
#: margin for the error of the goal estimate at the goal (closed loop: median 0.4 cm)
NEAR_LATERAL = 0.035
#: reversing is only used for moves up to this length (m): backing out of a near miss
_MAX_REVERSE = 1.0
def goal_frame_offset(goal: dict, start_heading: float = math.pi / 2) -> tuple[float, float, float]:
    """Where the robot (at the origin, heading ``start_heading``) is relative to ``goal``.

    Returns ``(along, lateral, heading)``: ``along`` the distance still to drive on the approach
    axis (positive when the robot is behind the goal), ``lateral`` its offset across that axis
    (positive to the left of the goal's heading), ``heading`` the robot's heading minus the
    goal's, in (-pi, pi].
    """
    gx, gy, psi = float(goal["x"]), float(goal["y"]), float(goal["yaw"])
    ux, uy = math.cos(psi), math.sin(psi)
    return gx * ux + gy * uy, gx * uy - gy * ux, wrap_angle(start_heading - psi)


def approach(goal: dict, *, stage_distance: float = STAGE_DISTANCE,
             near_lateral: float = NEAR_LATERAL) -> dict:
    r"""Plan a staged docking command toward ``goal`` (robot frame: origin, heading +y).

    A robot docks in stages, as a docking server does: a coarse move to a
    *staging pose* ``stage_distance`` behind the goal on its approach axis,
    facing the goal's heading; a rescan there (close enough for a good view
    of the face, far enough that the sensor still sees all of it); then a
    *final* short straight approach; a small straight correction along the
    dock axis when the robot is already near the goal.  ``phase`` says which:

    * ``"final"``: the robot is on the approach axis behind the goal
      (``along`` within :data:`_FINAL_ALONG` times the stage distance, the
      lateral offset within :data:`_FINAL_LATERAL` of ``along``, heading
      within :data:`_FINAL_HEADING`): :func:`command_to` the goal;
    * ``"correct"``: within :data:`_NEAR` of the goal, heading within
      :data:`_FINAL_HEADING` and lateral offset within ``near_lateral``:
      turn to the goal's heading, drive the remaining ``along`` (either
      sign), no final turn -- what is left is the lateral offset;
    * ``"stage"``: anywhere else: go to the staging pose, backing up to it
      when it lies behind the robot within :data:`_MAX_REVERSE` (backing out
      of a near miss costs two small turns, not two half turns).

    Returns ``{"phase", "command", "via", "offset"}`` with ``via`` the pose the
    command drives to and ``offset`` the robot's ``{"along", "lateral",
    "heading"}`` relative to the goal (:func:`goal_frame_offset`).
    """
    along, lateral, dh = goal_frame_offset(goal)
    gx, gy, psi = float(goal["x"]), float(goal["y"]), float(goal["yaw"])
    aligned = abs(dh) <= _FINAL_HEADING
    lo, hi = _FINAL_ALONG[0] * stage_distance, _FINAL_ALONG[1] * stage_distance
    if math.hypot(gx, gy) <= _NEAR and aligned and abs(lateral) <= near_lateral:
        phase, via = "correct", {"x": gx, "y": gy, "yaw": psi}
        cmd = {"turn": wrap_angle(psi - math.pi / 2), "forward": along, "final_turn": 0.0}
    elif lo <= along <= hi and aligned and abs(lateral) <= _FINAL_LATERAL * along:
        phase, via = "final", {"x": gx, "y": gy, "yaw": psi}
        cmd = command_to(via)
    else:
        phase = "stage"
        via = {"x": gx - stage_distance * math.cos(psi), "y": gy - stage_distance * math.sin(psi),
               "yaw": psi}
        cmd = command_to(via)
        if abs(cmd["turn"]) > math.pi / 2 and cmd["forward"] <= _MAX_REVERSE:
            cmd = _reverse_command(via)
    return {"phase": phase, "command": cmd, "via": via,
            "offset": {"along": along, "lateral": lateral, "heading": dh}}


def slide_to_depth(ref: dict, goal: dict) -> dict:
    """Move ``ref`` along its own approach axis to ``goal``'s distance from the face.

    The result keeps ``ref``'s heading and position along the face and takes ``goal``'s depth:
    a view that saw only part of a face (``goal``) still measures how far away the face is.
    """
    psi = float(ref["yaw"])
    ux, uy = math.cos(psi), math.sin(psi)
    s = (float(goal["x"]) - float(ref["x"])) * ux + (float(goal["y"]) - float(ref["y"])) * uy
    return {"x": float(ref["x"]) + s * ux, "y": float(ref["y"]) + s * uy, "yaw": psi}
