"""A sparse 3-D LIDAR model: ray casting with occlusion, visibility, dropouts and noise.

The sensor sits at the robot's origin (z = 0, the floor at ``scene.floor_z``).
Beams are fired on a grid of ``channels`` elevations x azimuths spanning the
horizontal field of view centred on the robot's forward axis (+y).  For each
beam the nearest surface is found (walls, box faces, leg cylinders and caps,
the floor); that surface returns a point only when

* it is within ``max_range``;
* the angle between the beam and the surface normal is at most
  ``max_incidence_deg`` (the paper's visibility constraint; a surface seen at a
  grazing angle still *blocks* the beam, it just returns nothing);
* its reflectance is at least ``min_reflectance``; and
* a dropout draw with probability
  ``dropout_base + dropout_dark * (1 - reflectance)`` does not remove it.

Returned ranges get Gaussian noise of sd ``range_sd`` along the beam.  With
probability ``spurious_rate`` per beam the beam instead reports a spurious
return at a uniform range between ``min_range`` and the first surface (or
``max_range``): dust, mixed pixels.

Everything a scan returns -- points and truth -- is in the **robot** frame
(x right, y forward, z up); see :mod:`sim.scene` for the frame helpers.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from bayesdock.files import atomic_write
from bayesdock.target import TOLERANCE
from sim.layouts import SHIFTED_RANGES, add_box, decoy_size, make_scene, random_scene, room_scene
from sim.scene import Box, Leg, Scene, Wall, dock_face_index, goal_pose, object_faces, robot_to_world, wrap_axis

__all__ = ["LidarConfig", "SimScan", "scan", "simulate", "beam_directions", "DEFAULT_POSE", "SensorRanges",
           "SHIFTED_SENSORS", "random_sensor",
           "LABEL_SPURIOUS", "LABEL_FLOOR"]

#: the pose at which the robot frame equals the world frame
DEFAULT_POSE = (0.0, 0.0, math.pi / 2.0)
#: label of a spurious return
LABEL_SPURIOUS = -1
#: label of a floor return
LABEL_FLOOR = -2


@dataclass
class LidarConfig:
    """Sensor parameters.

    Parameters
    ----------
    channels : int
        Number of vertical channels (elevations), evenly spaced.
    elev_min_deg, elev_max_deg : float
        Lowest and highest elevation (deg above horizontal).
    hfov_deg : float
        Horizontal field of view (deg), centred on +y; 360 gives a full turn.
    hres_deg : float
        Horizontal angular step (deg).
    max_range, min_range : float
        Range limits (m).
    range_sd : float
        Standard deviation of the range noise along the beam (m).
    max_incidence_deg : float
        No return when the beam makes a larger angle with the surface normal.
    min_reflectance : float
        Surfaces darker than this never return.
    dropout_base, dropout_dark : float
        Dropout probability ``dropout_base + dropout_dark * (1 - reflectance)``.
    spurious_rate : float
        Probability per beam of a spurious return.
    seed : int or None
        Seed of the noise generator when :func:`scan` is not given ``rng``.
    """

    channels: int = 16
    elev_min_deg: float = -15.0
    elev_max_deg: float = 15.0
    hfov_deg: float = 180.0
    hres_deg: float = 0.5
    max_range: float = 12.0
    min_range: float = 0.1
    range_sd: float = 0.015
    max_incidence_deg: float = 65.0
    min_reflectance: float = 0.05
    dropout_base: float = 0.03
    dropout_dark: float = 0.4
    spurious_rate: float = 0.004
    seed: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """Return the parameters as a JSON-serialisable dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LidarConfig:
        """Inverse of :meth:`to_dict` (unknown keys are ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    @property
    def n_beams(self) -> int:
        """Number of beams in one scan."""
        return self.channels * len(_azimuths(self))


def _azimuths(cfg: LidarConfig) -> np.ndarray:
    if cfg.hfov_deg >= 360.0:
        n = max(1, int(round(360.0 / cfg.hres_deg)))
        return math.pi / 2.0 - math.pi + np.arange(n) * (2.0 * math.pi / n)
    n = int(round(cfg.hfov_deg / cfg.hres_deg)) + 1
    half = math.radians(cfg.hfov_deg) / 2.0
    return math.pi / 2.0 + np.linspace(-half, half, n)


def beam_directions(cfg: LidarConfig) -> np.ndarray:
    """Unit beam directions in the robot frame.

    Parameters
    ----------
    cfg : LidarConfig
        The sensor.

    Returns
    -------
    ndarray, shape (channels * n_azimuths, 3)
        Channel-major: beam ``c * n_az + a`` has elevation ``c`` and azimuth ``a``
        (azimuth measured from +x toward +y; pi/2 is straight ahead).
    """
    if cfg.channels == 1:
        el = np.array([math.radians((cfg.elev_min_deg + cfg.elev_max_deg) / 2.0)])
    else:
        el = np.radians(np.linspace(cfg.elev_min_deg, cfg.elev_max_deg, cfg.channels))
    az = _azimuths(cfg)
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    d = np.stack([ce * np.cos(az)[None, :], ce * np.sin(az)[None, :],
                  np.broadcast_to(se, (el.size, az.size))], axis=-1)
    return np.ascontiguousarray(d.reshape(-1, 3))


#: returns a surface needs before a fit must count it (walls, vertical box faces, legs): the
#: benchmarks' must-find rule (benchmarks/metrics.py)
SURFACE_MIN_POINTS = {"wall": 30, "face": 12, "leg": 8}


def visible_surfaces(truth: list[dict[str, Any]]) -> tuple[int, int]:
    """Count the surfaces a scan shows: what the patch family's k should be.

    Walls (an occluded wall counts once), vertical box faces and legs are surfaces; box tops are
    not.  Those with at least :data:`SURFACE_MIN_POINTS` returns must be counted, those with some
    but fewer may be, so a k is right when ``must <= k <= must + may``.

    Parameters
    ----------
    truth : list of dict
        ``SimScan.truth``.

    Returns
    -------
    (int, int)
        ``(must, may)``.
    """
    must = may = 0
    for t in truth:
        if t["kind"] == "box":
            counts = [f["n_points"] for f in t["faces"] if f["kind"] != "top"]
            need = SURFACE_MIN_POINTS["face"]
        else:
            counts = [t["n_points"]]
            need = SURFACE_MIN_POINTS["wall" if t["kind"] == "wall" else "leg"]
        must += sum(n >= need for n in counts)
        may += sum(0 < n < need for n in counts)
    return must, may


@dataclass
class SimScan:
    """One simulated scan, in the robot frame.

    Attributes
    ----------
    points : ndarray, shape (N, 3), float64
        Returns (x right, y forward, z up; m).
    labels : ndarray, shape (N,), int64
        Index of the object hit (``>= 0``), ``-1`` spurious, ``-2`` floor.
    faces : ndarray, shape (N,), int64
        Index of the face within the object, ``-1`` for floor and spurious.
    truth : list of dict
        One dict per scene object (index = label): ``kind``, ``index``,
        ``center`` (3,), ``yaw`` (``[0, pi)``; None for legs), ``extent``
        (wall ``[length, height]``, box ``[width, depth, height]``, leg
        ``[radius, height]``), ``reflectance``, ``n_points``, ``faces`` (face dicts
        with ``center``, ``yaw``, ``normal``, ``width``, ``height``, ``kind``,
        ``n_points``); boxes add ``dock_face`` and ``goal`` ``{"x","y","yaw"}``.
    pose : dict
        Robot pose ``{"x", "y", "yaw"}`` in the world frame (yaw = heading).
    config : dict
        :class:`LidarConfig` as a dict.
    floor_z : float
        Floor height in the robot frame.
    scene_name : str
        Name of the scene.
    scene_seed : int or None
        Seed of the scene.
    scene : dict
        The world-frame scene (:meth:`sim.scene.Scene.to_dict`).
    """

    points: np.ndarray
    labels: np.ndarray
    faces: np.ndarray
    truth: list[dict[str, Any]]
    pose: dict[str, float]
    config: dict[str, Any]
    floor_z: float = -0.5
    scene_name: str = ""
    scene_seed: int | None = None
    scene: dict[str, Any] = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        """Number of returns."""
        return int(self.points.shape[0])

    @property
    def pose_tuple(self) -> tuple[float, float, float]:
        """The pose as ``(x, y, heading)``."""
        return (self.pose["x"], self.pose["y"], self.pose["yaw"])

    def world_points(self) -> np.ndarray:
        """Return the points in the world frame, shape (N, 3)."""
        return robot_to_world(self.points, self.pose_tuple)

    def boxes(self) -> list[dict[str, Any]]:
        """Return the truth dicts of the boxes."""
        return [t for t in self.truth if t["kind"] == "box"]

    def surfaces(self) -> tuple[int, int]:
        """``(must, may)``: the scan's visible surfaces, as :func:`visible_surfaces` counts them."""
        return visible_surfaces(self.truth)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the scan to an ``.npz`` file atomically.

        The arrays ``points``, ``labels``, ``faces``, the JSON strings ``truth``
        and ``meta`` (pose, config, floor, scene) and ``scene_name`` /
        ``scene_seed`` (``-1`` for None) are written to a temporary file in the
        target directory, which then replaces ``path``.

        Parameters
        ----------
        path : str or path-like
            Destination (written exactly there; no suffix is added).

        Returns
        -------
        Path
            The path written.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"pose": self.pose, "config": self.config, "floor_z": float(self.floor_z),
                "scene_name": self.scene_name, "scene_seed": self.scene_seed,
                "scene": self.scene}
        with atomic_write(path, "wb") as f:
            np.savez_compressed(
                f,
                points=np.asarray(self.points, dtype=np.float64),
                labels=np.asarray(self.labels, dtype=np.int64),
                faces=np.asarray(self.faces, dtype=np.int64),
                truth=np.array(json.dumps(self.truth)),
                meta=np.array(json.dumps(meta)),
                scene_name=np.array(self.scene_name),
                scene_seed=np.array(-1 if self.scene_seed is None else int(self.scene_seed),
                                    dtype=np.int64),
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SimScan:
        """Read a scan written by :meth:`save`.

        Parameters
        ----------
        path : str or path-like
            The ``.npz`` file.

        Returns
        -------
        SimScan
            The scan.
        """
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()])) if "meta" in z else {}
            seed = int(z["scene_seed"][()]) if "scene_seed" in z else -1
            return cls(
                points=np.array(z["points"], dtype=np.float64),
                labels=np.array(z["labels"], dtype=np.int64),
                faces=np.array(z["faces"], dtype=np.int64),
                truth=json.loads(str(z["truth"][()])),
                pose=meta.get("pose", {}),
                config=meta.get("config", {}),
                floor_z=float(meta.get("floor_z", -0.5)),
                scene_name=str(z["scene_name"][()]) if "scene_name" in z else "",
                scene_seed=None if seed < 0 else seed,
                scene=meta.get("scene", {}),
            )


# --------------------------------------------------------------------------- ray casting


class _Hits:
    """Nearest-hit bookkeeping for a bundle of beams."""

    def __init__(self, n: int) -> None:
        self.t = np.full(n, np.inf)
        self.label = np.full(n, -3, dtype=np.int64)
        self.face = np.full(n, -1, dtype=np.int64)
        self.cos = np.zeros(n)
        self.refl = np.zeros(n)

    def update(self, t: np.ndarray, label: int, face: int, cos: np.ndarray | float,
               refl: float) -> None:
        m = t < self.t
        if not m.any():
            return
        self.t[m] = t[m]
        self.label[m] = label
        self.face[m] = face
        self.cos[m] = cos[m] if isinstance(cos, np.ndarray) else cos
        self.refl[m] = refl


def _ray_plane(dirs: np.ndarray, center: np.ndarray, normal: np.ndarray,
               t_min: float) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameters of beam/plane intersections (``inf`` where none), and |cos|."""
    den = dirs @ normal
    t = np.full(dirs.shape[0], np.inf)
    ok = np.abs(den) > 1e-12
    t[ok] = float(center @ normal) / den[ok]
    t[t < t_min] = np.inf
    return t, np.abs(den)


def _cast_rect(hits: _Hits, dirs, rect, tag, t_min):
    """Rays ``dirs`` against a rectangle ``rect = (center, normal, u, v, hu, hv)`` (half-extents ``hu``
    along ``u``, ``hv`` along ``v``); hits go to ``hits`` under ``tag = (label, face, reflectance)``."""
    center, normal, u, v, hu, hv = rect
    label, face, refl = tag
    t, cos = _ray_plane(dirs, center, normal, t_min)
    fin = np.isfinite(t)
    if not fin.any():
        return
    idx = np.nonzero(fin)[0]
    q = dirs[idx] * t[idx, None] - center
    inside = (np.abs(q @ u) <= hu) & (np.abs(q @ v) <= hv)
    tt = np.full_like(t, np.inf)
    tt[idx[inside]] = t[idx[inside]]
    hits.update(tt, label, face, cos, refl)


def _cast_disc(hits: _Hits, dirs, center, radius, label, face, refl, t_min):
    normal = np.array([0.0, 0.0, 1.0])
    t, cos = _ray_plane(dirs, center, normal, t_min)
    fin = np.isfinite(t)
    if not fin.any():
        return
    idx = np.nonzero(fin)[0]
    q = dirs[idx, :2] * t[idx, None] - center[:2]
    inside = np.einsum("ij,ij->i", q, q) <= radius * radius
    tt = np.full_like(t, np.inf)
    tt[idx[inside]] = t[idx[inside]]
    hits.update(tt, label, face, cos, refl)


def _cast_cylinder(hits: _Hits, dirs, leg: Leg, z0: float, label, refl, t_min):
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    a = dx * dx + dy * dy
    hb = -(dx * leg.x + dy * leg.y)
    c = leg.x * leg.x + leg.y * leg.y - leg.radius * leg.radius
    disc = hb * hb - a * c
    ok = (disc >= 0.0) & (a > 1e-12)
    t = np.full(dirs.shape[0], np.inf)
    t[ok] = (-hb[ok] - np.sqrt(disc[ok])) / a[ok]
    z = t * dz
    bad = ~np.isfinite(t) | (t < t_min) | (z < z0) | (z > z0 + leg.height)
    t[bad] = np.inf
    fin = np.isfinite(t)
    cos = np.zeros(dirs.shape[0])
    if fin.any():
        hx = t[fin] * dx[fin] - leg.x
        hy = t[fin] * dy[fin] - leg.y
        cos[fin] = np.abs(dx[fin] * hx + dy[fin] * hy) / leg.radius
    hits.update(t, label, 0, cos, refl)


def _raycast(scene_r: Scene, dirs: np.ndarray, t_min: float) -> _Hits:
    """Nearest hit of every beam against every object and the floor (robot frame)."""
    hits = _Hits(dirs.shape[0])
    for i, (obj, refl) in enumerate(zip(scene_r.objects, scene_r.reflectance, strict=True)):
        bottom = scene_r.bottom_of(obj)
        if isinstance(obj, Leg):
            _cast_cylinder(hits, dirs, obj, bottom, i, refl, t_min)
            _cast_disc(hits, dirs, np.array([obj.x, obj.y, bottom + obj.height]),
                       obj.radius, i, 1, refl, t_min)
            continue
        for j, f in enumerate(object_faces(obj, bottom)):
            c = np.asarray(f["center"])
            n = np.asarray(f["normal"])
            yaw = obj.yaw + (math.pi / 2.0 if (isinstance(obj, Box) and j in (1, 3)) else 0.0)
            u = np.array([math.cos(yaw), math.sin(yaw), 0.0])
            v = np.array([-u[1], u[0], 0.0]) if f["kind"] == "top" else np.array([0.0, 0.0, 1.0])
            _cast_rect(hits, dirs, (c, n, u, v, f["width"] / 2.0, f["height"] / 2.0), (i, j, refl), t_min)
    # the floor: an infinite plane
    t, cos = _ray_plane(dirs, np.array([0.0, 0.0, scene_r.floor_z]),
                        np.array([0.0, 0.0, 1.0]), t_min)
    hits.update(t, LABEL_FLOOR, -1, cos, scene_r.floor_reflectance)
    return hits


def _truth(scene_r: Scene, labels: np.ndarray, faces: np.ndarray,
           standoff: float) -> list[dict[str, Any]]:
    out = []
    for i, (obj, refl) in enumerate(zip(scene_r.objects, scene_r.reflectance, strict=True)):
        bottom = scene_r.bottom_of(obj)
        fl = object_faces(obj, bottom, (0.0, 0.0))
        mine = labels == i
        for j, f in enumerate(fl):
            f["n_points"] = int(np.count_nonzero(mine & (faces == j)))
        if isinstance(obj, Wall):
            d = {"kind": "wall", "center": [obj.x, obj.y, bottom + obj.height / 2.0],
                 "yaw": wrap_axis(obj.yaw), "extent": [obj.length, obj.height]}
        elif isinstance(obj, Box):
            d = {"kind": "box", "center": [obj.x, obj.y, bottom + obj.height / 2.0],
                 "yaw": wrap_axis(obj.yaw), "extent": [obj.width, obj.depth, obj.height]}
        else:
            d = {"kind": "leg", "center": [obj.x, obj.y, bottom + obj.height / 2.0],
                 "yaw": None, "extent": [obj.radius, obj.height]}
        d["center"] = [float(c) for c in d["center"]]
        d["extent"] = [float(e) for e in d["extent"]]
        d.update(index=i, reflectance=float(refl), n_points=int(np.count_nonzero(mine)),
                 faces=fl)
        if isinstance(obj, Box):
            k = dock_face_index(fl, (0.0, 0.0), [f["n_points"] for f in fl])
            d["dock_face"] = int(k)
            d["goal"] = goal_pose(fl[k], standoff)
        out.append(d)
    return out


def scan(scene: Scene, pose: tuple[float, float, float] = DEFAULT_POSE,
         config: LidarConfig | None = None, rng: np.random.Generator | None = None,
         standoff: float = 0.5) -> SimScan:
    """Simulate one LIDAR scan of a scene from a robot pose.

    Parameters
    ----------
    scene : Scene
        World-frame scene.
    pose : (float, float, float)
        Robot pose ``(x, y, heading)`` in the world frame; heading is the angle of
        the robot's forward axis from +x toward +y.  ``(0, 0, pi/2)`` makes the
        robot frame the world frame.
    config : LidarConfig, optional
        Sensor parameters (default :class:`LidarConfig()`).
    rng : numpy.random.Generator, optional
        Noise source; default ``numpy.random.default_rng(config.seed)``.  Exactly
        four uniform/normal vectors of length ``n_beams`` are drawn, so the
        noise of a beam does not depend on the scene.
    standoff : float
        Distance of each box's goal pose in front of its docking face (m).

    Returns
    -------
    SimScan
        Points (N, 3), labels (N,), faces (N,) and truth, all in the robot frame,
        in beam order (channel-major).
    """
    cfg = config if config is not None else LidarConfig()
    if rng is None:
        rng = np.random.default_rng(cfg.seed)
    pose = tuple(float(p) for p in pose)
    scene_r = scene.in_robot_frame(pose)
    dirs = beam_directions(cfg)
    nb = dirs.shape[0]
    u_drop = rng.random(nb)
    eps = rng.standard_normal(nb)
    u_spur = rng.random(nb)
    u_spur_r = rng.random(nb)

    hits = _raycast(scene_r, dirs, cfg.min_range)
    p_drop = np.clip(cfg.dropout_base + cfg.dropout_dark * (1.0 - hits.refl), 0.0, 1.0)
    ret = (
        (hits.t <= cfg.max_range)
        & (hits.cos >= math.cos(math.radians(cfg.max_incidence_deg)))
        & (hits.refl >= cfg.min_reflectance)
        & (u_drop >= p_drop)
    )
    rng_obs = np.maximum(hits.t + cfg.range_sd * eps, cfg.min_range)
    labels = hits.label.copy()
    faces = hits.face.copy()

    spur = u_spur < cfg.spurious_rate
    hi = np.minimum(hits.t, cfg.max_range)
    rng_obs[spur] = cfg.min_range + u_spur_r[spur] * (hi[spur] - cfg.min_range)
    labels[spur] = LABEL_SPURIOUS
    faces[spur] = -1
    keep = ret | spur
    points = dirs[keep] * rng_obs[keep, None]
    labels = labels[keep]
    faces = faces[keep]
    truth = _truth(scene_r, labels, faces, standoff)
    return SimScan(
        points=np.ascontiguousarray(points, dtype=np.float64),
        labels=labels.astype(np.int64),
        faces=faces.astype(np.int64),
        truth=truth,
        pose={"x": pose[0], "y": pose[1], "yaw": pose[2]},
        config=cfg.to_dict(),
        floor_z=float(scene.floor_z),
        scene_name=scene.name,
        scene_seed=scene.seed,
        scene=scene.to_dict(),
    )


@dataclass(frozen=True)
class SensorRanges:
    """The ranges :func:`random_sensor` draws a sensor from ((low, high) pairs; channels from a list)."""

    channels: tuple = (8, 16, 32)
    half_vfov_deg: tuple = (10.0, 25.0)
    hres_deg: tuple = (0.2, 1.0)
    height: tuple = (0.3, 1.0)
    range_sd: tuple = (0.005, 0.03)
    dropout_base: tuple = (0.0, 0.12)
    hfov_deg: tuple = (120.0, 240.0)


#: the test set's sensors: 8-32 channels over +-10 to +-25 degrees, 0.2-1 degree steps, 0.3-1 m above the
#: floor, 0.5-3 cm range noise, up to 12 % dropouts (the training scans: 16 channels, +-15, 0.5 deg, 0.5 m, 1.5 cm)
SHIFTED_SENSORS = SensorRanges()


def random_sensor(rng: np.random.Generator, ranges: SensorRanges = SHIFTED_SENSORS) -> tuple[LidarConfig, float]:
    """A sensor drawn from ``ranges``: its :class:`LidarConfig` and its height above the floor (m)."""
    half = float(rng.uniform(*ranges.half_vfov_deg))
    cfg = LidarConfig(channels=int(rng.choice(ranges.channels)), elev_min_deg=-half, elev_max_deg=half,
                      hfov_deg=float(rng.uniform(*ranges.hfov_deg)), hres_deg=float(rng.uniform(*ranges.hres_deg)),
                      range_sd=float(rng.uniform(*ranges.range_sd)),
                      dropout_base=float(rng.uniform(*ranges.dropout_base)))
    return cfg, float(rng.uniform(*ranges.height))


def shifted_world(seed: int):
    """The test set's second parameterisation: ``(scene, sensor config)`` drawn with ``seed`` from other
    ranges than the training scenes' (:data:`SHIFTED_SENSORS`, :data:`sim.layouts.SHIFTED_RANGES`)."""
    srng = np.random.default_rng([int(seed), 0x5EE5])
    cfg, height = random_sensor(srng)
    scene = random_scene(seed, sensor_height=height, fov_deg=cfg.hfov_deg, ranges=SHIFTED_RANGES)
    scene.name = "shifted"
    return scene, cfg


def decoy_world(seed: int, tolerance: float | None = None):
    """A test scene with a decoy: ``(scene, sensor config, target index, decoy index)``.

    The scene and sensor are :func:`shifted_world`'s; its largest box (by volume) is the
    target -- where it has none, one is drawn from :data:`sim.layouts.SHIFTED_RANGES` and placed.
    A decoy box whose sides all differ from the target's by more than twice ``tolerance``
    (:func:`sim.layouts.decoy_size`; default the target tolerance,
    :data:`bayesdock.target.TOLERANCE`) is added where it is in sight; the planner, told the
    target's size, must dock at the target and never at the decoy.  ``decoy index`` is None
    where no place for a decoy was found.
    """
    tolerance = TOLERANCE if tolerance is None else float(tolerance)
    scene, cfg = shifted_world(seed)
    rng = np.random.default_rng([int(seed), 0xDEC0])
    boxes = [i for i, o in enumerate(scene.objects) if isinstance(o, Box)]
    if boxes:
        ti = max(boxes, key=lambda i: scene.objects[i].width * scene.objects[i].depth * scene.objects[i].height)
    else:
        size = (rng.uniform(*SHIFTED_RANGES.box_width), rng.uniform(*SHIFTED_RANGES.box_depth),
                rng.uniform(*SHIFTED_RANGES.box_height))
        ti = add_box(scene, rng, size, fov_deg=cfg.hfov_deg, box_range=SHIFTED_RANGES.box_range)
        if ti is None:
            raise ValueError(f"decoy scene {seed}: no place for the target box")
    t = scene.objects[ti]
    di = add_box(scene, rng, decoy_size((t.width, t.depth, t.height), rng, tolerance, sides=SHIFTED_RANGES.box_width),
                 fov_deg=cfg.hfov_deg, box_range=SHIFTED_RANGES.box_range)
    scene.name = "decoy"
    return scene, cfg, ti, di


def simulate(name: str = "box-wall", seed: int = 0,
             pose: tuple[float, float, float] | None = None,
             config: LidarConfig | None = None, standoff: float = 0.5,
             jitter: bool = False) -> SimScan:
    """Scan a named or random scene.

    Parameters
    ----------
    name : str
        A name in :data:`sim.layouts.SCENE_NAMES`, ``"random"`` for
        :func:`sim.layouts.random_scene` with ``seed``, ``"shifted"`` for a scene and a sensor drawn
        with ``seed`` from the test set's ranges (:data:`SHIFTED_SENSORS`,
        :data:`sim.layouts.SHIFTED_RANGES`), ``"decoy"`` for that scene with a target box and a
        decoy of other dimensions (:func:`decoy_world`), or ``"room"`` for
        :func:`sim.layouts.room_scene` with ``seed`` (seen by a 360-degree sensor
        unless ``config`` says otherwise).
    seed : int
        Seeds the sensor noise (unless ``config.seed`` is set) and, for
        ``"random"`` or with ``jitter``, the scene.
    pose : (float, float, float), optional
        Robot pose in the world frame (default ``(0, 0, pi/2)``).
    config : LidarConfig, optional
        Sensor parameters.
    standoff : float
        Goal distance in front of each box's docking face (m).
    jitter : bool
        For a named scene, perturb its layout with ``seed`` (see
        :func:`sim.layouts.make_scene`); otherwise the canonical layout is used.

    Returns
    -------
    SimScan
        The scan.
    """
    if name == "shifted":
        scene, cfg0 = shifted_world(seed)
        config = config if config is not None else cfg0
    elif name == "decoy":
        scene, cfg0, _, _ = decoy_world(seed)
        config = config if config is not None else cfg0
    elif name == "random":
        scene = random_scene(seed)
    elif name == "room":
        scene = room_scene(seed)
    else:
        scene = make_scene(name, seed if jitter else None)
    cfg = config if config is not None else (LidarConfig(hfov_deg=360.0) if name == "room" else LidarConfig())
    rng = np.random.default_rng(cfg.seed if cfg.seed is not None else [int(seed), 0x51D])
    return scan(scene, DEFAULT_POSE if pose is None else pose, cfg, rng, standoff)
