"""Scene geometry for the LIDAR simulator: the objects, the scene, frames, faces and goal poses.

The scenes themselves (named, random, room-sized, with decoys) are made in :mod:`sim.layouts`.

Frame conventions follow ``PAPER.md``: metres, z up, the sensor at z = 0, so the
floor is the plane ``z = floor_z = -sensor_height`` (default -0.5).  Objects are
stored in the **world** frame; :func:`robot_to_world` / :func:`world_to_robot`
convert to and from the frame of a robot at pose ``(x, y, heading)``, whose
axes are x right, y forward, z up.  At pose ``(0, 0, pi/2)`` the two frames
coincide.

Objects
-------
* :class:`Wall` -- a vertical rectangle of zero thickness (both sides reflect).
* :class:`Box` -- a cuboid standing on the floor.
* :class:`Leg` -- a vertical cylinder standing on the floor (table leg, bin).

Planar faces
------------
Every planar face is described by a dict with keys ``center`` (3,), ``yaw``
(the in-plane horizontal direction ``d = (cos yaw, sin yaw, 0)``, wrapped to
``[0, pi)``), ``normal`` (3,) the outward unit normal, ``width`` (extent along
``d``), ``height`` (vertical extent; for a horizontal top face the extent along
the second horizontal axis) and ``kind`` (``"wall"``, ``"side"``, ``"top"`` or
``"cylinder"``).  Box faces are indexed ``0: +n side, 1: +d side, 2: -n side,
3: -d side, 4: top`` with ``d = (cos yaw, sin yaw)`` and ``n = (-sin yaw, cos yaw)``
of the box's *unwrapped* yaw, so a face index names the same physical face
from every robot pose.  A leg has faces ``0: cylinder side, 1: top cap``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from bayesdock.plane import wrap_angle, wrap_yaw

__all__ = [
    "Wall",
    "Box",
    "Leg",
    "Scene",
    "DEFAULT_SENSOR_HEIGHT",
    "wrap_axis",
    "wrap_angle",
    "world_to_robot",
    "robot_to_world",
    "pose_world_to_robot",
    "pose_robot_to_world",
    "object_faces",
    "dock_face_index",
    "goal_pose",
]


#: default height of the sensor above the floor (m); ``floor_z = -DEFAULT_SENSOR_HEIGHT``
DEFAULT_SENSOR_HEIGHT = 0.5


#: thickness given to a wall when testing footprints for overlap (m)
WALL_FOOTPRINT_THICKNESS = 0.1


def wrap_axis(theta: float) -> float:
    """Wrap an axial angle (a direction modulo pi) to ``[0, pi)`` (:func:`bayesdock.plane.wrap_yaw`)."""
    return float(wrap_yaw(theta))


@dataclass
class Wall:
    """A vertical rectangular wall of zero thickness.

    Parameters
    ----------
    x, y : float
        Centre of the wall's footprint (m).
    yaw : float
        Direction of the wall's horizontal extent, radians from +x toward +y.
    length : float
        Horizontal extent along ``(cos yaw, sin yaw)`` (m).
    height : float
        Vertical extent (m).
    bottom : float or None
        z of the bottom edge; ``None`` means standing on the scene's floor.
    """

    x: float
    y: float
    yaw: float
    length: float
    height: float
    bottom: float | None = None
    kind: str = field(default="wall", init=False)


@dataclass
class Box:
    """A cuboid standing on the floor.

    Parameters
    ----------
    x, y : float
        Centre of the footprint (m).
    yaw : float
        Direction of the ``width`` axis, radians from +x toward +y.
    width : float
        Extent along ``(cos yaw, sin yaw)`` (m).
    depth : float
        Extent along ``(-sin yaw, cos yaw)`` (m).
    height : float
        Vertical extent from the floor (m).
    """

    x: float
    y: float
    yaw: float
    width: float
    depth: float
    height: float
    kind: str = field(default="box", init=False)


@dataclass
class Leg:
    """A vertical cylinder standing on the floor (a table leg, a bin).

    Parameters
    ----------
    x, y : float
        Axis position (m).
    radius : float
        Radius (m).
    height : float
        Height above the floor (m).
    """

    x: float
    y: float
    radius: float
    height: float
    kind: str = field(default="leg", init=False)


SceneObject = Wall | Box | Leg


_KINDS = {"wall": Wall, "box": Box, "leg": Leg}


def _obj_to_dict(obj: SceneObject) -> dict[str, Any]:
    d = asdict(obj)
    return {k: (float(v) if isinstance(v, (int, float, np.floating)) else v) for k, v in d.items()}


def _obj_from_dict(d: dict[str, Any]) -> SceneObject:
    d = dict(d)
    cls = _KINDS[d.pop("kind")]
    return cls(**d)


@dataclass
class Scene:
    """A static scene: objects in the world frame, the floor and reflectances.

    Parameters
    ----------
    objects : list of Wall, Box or Leg
        The objects; a return's label is the index into this list.
    reflectance : list of float
        Per-object reflectance in ``[0, 1]`` (same length as ``objects``).
    floor_z : float
        z of the floor plane (the sensor is at z = 0).
    floor_reflectance : float
        Reflectance of the floor.
    name : str
        Scene name (``make_scene`` name or ``"random"``).
    seed : int or None
        Seed the scene was made with.
    """

    objects: list[SceneObject] = field(default_factory=list)
    reflectance: list[float] = field(default_factory=list)
    floor_z: float = -DEFAULT_SENSOR_HEIGHT
    floor_reflectance: float = 0.5
    name: str = ""
    seed: int | None = None

    def __post_init__(self) -> None:
        if len(self.reflectance) == 0 and self.objects:
            self.reflectance = [0.8] * len(self.objects)
        if len(self.reflectance) != len(self.objects):
            raise ValueError("reflectance must have one entry per object")
        for r in self.reflectance:
            if not 0.0 <= r <= 1.0:
                raise ValueError(f"reflectance {r} outside [0, 1]")

    def add(self, obj: SceneObject, reflectance: float = 0.8) -> int:
        """Append an object and return its index.

        Parameters
        ----------
        obj : Wall, Box or Leg
            The object (world frame).
        reflectance : float
            Its reflectance in ``[0, 1]``.

        Returns
        -------
        int
            The object's index (its label in scans).
        """
        if not 0.0 <= reflectance <= 1.0:
            raise ValueError(f"reflectance {reflectance} outside [0, 1]")
        self.objects.append(obj)
        self.reflectance.append(float(reflectance))
        return len(self.objects) - 1

    def bottom_of(self, obj: SceneObject) -> float:
        """Return the z of an object's bottom edge (the floor unless a wall says otherwise)."""
        if isinstance(obj, Wall) and obj.bottom is not None:
            return float(obj.bottom)
        return float(self.floor_z)

    def in_robot_frame(self, pose: tuple[float, float, float]) -> Scene:
        """Return a copy of the scene with every object expressed in a robot's frame.

        Parameters
        ----------
        pose : (float, float, float)
            Robot pose ``(x, y, heading)`` in the world frame.

        Returns
        -------
        Scene
            Same objects, reflectances and floor, positions rotated and translated
            into the robot frame; yaws are shifted but **not** wrapped, so face
            indices keep naming the same physical faces.
        """
        phi = float(pose[2]) - math.pi / 2.0
        objs: list[SceneObject] = []
        for o in self.objects:
            px, py = (float(v) for v in world_to_robot(np.array([[o.x, o.y]]), pose)[0])
            if isinstance(o, Wall):
                objs.append(Wall(px, py, o.yaw - phi, o.length, o.height, self.bottom_of(o)))
            elif isinstance(o, Box):
                objs.append(Box(px, py, o.yaw - phi, o.width, o.depth, o.height))
            else:
                objs.append(Leg(px, py, o.radius, o.height))
        return Scene(objs, list(self.reflectance), self.floor_z, self.floor_reflectance,
                     self.name, self.seed)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-serialisable description of the scene."""
        return {
            "objects": [_obj_to_dict(o) for o in self.objects],
            "reflectance": [float(r) for r in self.reflectance],
            "floor_z": float(self.floor_z),
            "floor_reflectance": float(self.floor_reflectance),
            "name": self.name,
            "seed": self.seed,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scene:
        """Inverse of :meth:`to_dict`."""
        return cls(
            [_obj_from_dict(o) for o in d["objects"]],
            list(d["reflectance"]),
            d["floor_z"],
            d["floor_reflectance"],
            d.get("name", ""),
            d.get("seed"),
        )


def rotation(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def world_to_robot(xyz: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Convert world-frame points to the frame of a robot at ``pose``.

    Parameters
    ----------
    xyz : ndarray, shape (N, 3) or (N, 2)
        World coordinates (z, when present, is unchanged).
    pose : (float, float, float)
        Robot pose ``(x, y, heading)``; heading is the forward direction's angle
        from +x toward +y.

    Returns
    -------
    ndarray, shape like ``xyz``
        Robot-frame coordinates: x right, y forward.
    """
    p = np.array(xyz, dtype=np.float64, copy=True)
    x0, y0, h = (float(v) for v in pose)
    r = rotation(-(h - math.pi / 2.0))
    p[:, :2] = (p[:, :2] - np.array([x0, y0])) @ r.T
    return p


def robot_to_world(xyz: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Convert robot-frame points to the world frame (inverse of :func:`world_to_robot`).

    Parameters
    ----------
    xyz : ndarray, shape (N, 3) or (N, 2)
        Robot-frame coordinates.
    pose : (float, float, float)
        Robot pose ``(x, y, heading)`` in the world frame.

    Returns
    -------
    ndarray, shape like ``xyz``
        World coordinates.
    """
    p = np.array(xyz, dtype=np.float64, copy=True)
    x0, y0, h = (float(v) for v in pose)
    r = rotation(h - math.pi / 2.0)
    p[:, :2] = p[:, :2] @ r.T + np.array([x0, y0])
    return p


def pose_world_to_robot(goal: dict[str, float], pose: tuple[float, float, float]) -> dict:
    """Express a world-frame pose dict ``{"x","y","yaw"}`` in a robot's frame.

    Parameters
    ----------
    goal : dict
        ``{"x", "y", "yaw"}`` in the world frame (yaw = heading from +x toward +y).
    pose : (float, float, float)
        Robot pose in the world frame.

    Returns
    -------
    dict
        ``{"x", "y", "yaw"}`` in the robot frame, yaw in ``(-pi, pi]``.
    """
    p = world_to_robot(np.array([[goal["x"], goal["y"]]]), pose)[0]
    return {"x": float(p[0]), "y": float(p[1]),
            "yaw": wrap_angle(goal["yaw"] - (pose[2] - math.pi / 2.0))}


def pose_robot_to_world(goal: dict[str, float], pose: tuple[float, float, float]) -> dict:
    """Express a robot-frame pose dict ``{"x","y","yaw"}`` in the world frame.

    Parameters
    ----------
    goal : dict
        ``{"x", "y", "yaw"}`` in the frame of the robot at ``pose``.
    pose : (float, float, float)
        Robot pose in the world frame.

    Returns
    -------
    dict
        ``{"x", "y", "yaw"}`` in the world frame, yaw in ``(-pi, pi]``.
    """
    p = robot_to_world(np.array([[goal["x"], goal["y"]]]), pose)[0]
    return {"x": float(p[0]), "y": float(p[1]),
            "yaw": wrap_angle(goal["yaw"] + (pose[2] - math.pi / 2.0))}


def _face(center, yaw_dir: float, normal, width, height, kind) -> dict[str, Any]:
    return {
        "center": [float(c) for c in center],
        "yaw": None if yaw_dir is None else wrap_axis(yaw_dir),
        "normal": None if normal is None else [float(c) for c in normal],
        "width": float(width),
        "height": float(height),
        "kind": kind,
    }


def object_faces(obj: SceneObject, bottom: float,
                 sensor_xy: tuple[float, float] = (0.0, 0.0)) -> list[dict[str, Any]]:
    """Describe an object's faces in the object's own frame of reference.

    Parameters
    ----------
    obj : Wall, Box or Leg
        The object.
    bottom : float
        z of its bottom (the floor for boxes and legs).
    sensor_xy : (float, float)
        Sensor position in the same frame; a wall's single face gets the normal
        that points toward it.

    Returns
    -------
    list of dict
        Face dicts (see the module docstring).  Walls: 1 face; boxes: 5 (4 sides,
        top); legs: 2 (cylinder side with ``yaw``/``normal`` None, top cap).
    """
    if isinstance(obj, Wall):
        d = np.array([math.cos(obj.yaw), math.sin(obj.yaw), 0.0])
        n = np.array([-d[1], d[0], 0.0])
        c = np.array([obj.x, obj.y, bottom + obj.height / 2.0])
        if n[0] * (sensor_xy[0] - c[0]) + n[1] * (sensor_xy[1] - c[1]) < 0.0:
            n = -n
        return [_face(c, obj.yaw, n, obj.length, obj.height, "wall")]
    if isinstance(obj, Box):
        d = np.array([math.cos(obj.yaw), math.sin(obj.yaw), 0.0])
        n = np.array([-d[1], d[0], 0.0])
        zc = bottom + obj.height / 2.0
        c = np.array([obj.x, obj.y, zc])
        hw, hd = obj.width / 2.0, obj.depth / 2.0
        return [
            _face(c + hd * n, obj.yaw, n, obj.width, obj.height, "side"),
            _face(c + hw * d, obj.yaw + math.pi / 2, d, obj.depth, obj.height, "side"),
            _face(c - hd * n, obj.yaw, -n, obj.width, obj.height, "side"),
            _face(c - hw * d, obj.yaw + math.pi / 2, -d, obj.depth, obj.height, "side"),
            _face([obj.x, obj.y, bottom + obj.height], obj.yaw, [0.0, 0.0, 1.0],
                  obj.width, obj.depth, "top"),
        ]
    if isinstance(obj, Leg):
        return [
            _face([obj.x, obj.y, bottom + obj.height / 2.0], None, None,
                  2.0 * obj.radius, obj.height, "cylinder"),
            _face([obj.x, obj.y, bottom + obj.height], 0.0, [0.0, 0.0, 1.0],
                  2.0 * obj.radius, 2.0 * obj.radius, "top"),
        ]
    raise TypeError(f"unknown object {obj!r}")


def dock_face_index(faces: list[dict[str, Any]], sensor_xy: tuple[float, float] = (0.0, 0.0),
                    n_points: list[int] | None = None) -> int:
    """Pick a box's docking face: the visible side face most squarely facing the sensor.

    Parameters
    ----------
    faces : list of dict
        The box's faces from :func:`object_faces` (only ``kind == "side"`` count).
    sensor_xy : (float, float)
        Sensor position in the faces' frame.
    n_points : list of int, optional
        Returns per face in the current scan.  When given, faces that face the
        sensor *and* have returns are preferred over occluded ones.

    Returns
    -------
    int
        Index into ``faces`` of the face whose outward normal has the largest
        cosine with the direction from the face centre to the sensor.
    """
    s = np.asarray(sensor_xy, dtype=float)
    best, best_key = -1, None
    for i, f in enumerate(faces):
        if f["kind"] != "side":
            continue
        c = np.asarray(f["center"][:2])
        n = np.asarray(f["normal"][:2])
        v = s - c
        cosang = float(n @ v / max(np.linalg.norm(v), 1e-12))
        seen = 1 if (n_points is not None and n_points[i] > 0 and cosang > 0) else 0
        key = (seen, cosang)
        if best_key is None or key > best_key:
            best, best_key = i, key
    return best


def goal_pose(face: dict[str, Any], standoff: float = 0.5) -> dict[str, float]:
    """Docking goal: ``standoff`` in front of a face along its normal, facing it.

    Parameters
    ----------
    face : dict
        A vertical face dict (``normal`` horizontal).
    standoff : float
        Distance from the face centre (m).

    Returns
    -------
    dict
        ``{"x", "y", "yaw"}``; ``yaw`` is the heading (from +x toward +y) that
        looks along ``-normal``, in ``(-pi, pi]``.
    """
    c = face["center"]
    n = face["normal"]
    return {
        "x": float(c[0] + standoff * n[0]),
        "y": float(c[1] + standoff * n[1]),
        "yaw": wrap_angle(math.atan2(-n[1], -n[0])),
    }
