"""The simulator's scenes: the named layouts (:data:`SCENE_NAMES`, :func:`make_scene`), random ones
drawn from :class:`SceneRanges` (the training ranges, and :data:`SHIFTED_RANGES` for the domain-shift
benchmark), room-sized ones seen by a 360-degree sensor (:func:`room_scene`), decoy boxes
(:func:`add_box`, :func:`decoy_size`), and the footprint overlap and sight tests they are placed by.

Objects, frames and faces are in :mod:`sim.scene`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.scene import (
    DEFAULT_SENSOR_HEIGHT,
    WALL_FOOTPRINT_THICKNESS,
    Box,
    Leg,
    Scene,
    SceneObject,
    Wall,
    rotation,
    wrap_axis,
)

__all__ = [
    "SceneRanges",
    "SHIFTED_RANGES",
    "SCENE_NAMES",
    "make_scene",
    "random_scene",
    "footprint_overlap",
    "room_scene",
    "add_box",
    "decoy_size",
    "DECOY_MARGIN_TOLERANCES",
]


def _footprint(obj: SceneObject) -> tuple[str, np.ndarray, float]:
    """Return ``("rect", corners (4, 2), 0)`` or ``("circle", centre (2,), radius)``."""
    if isinstance(obj, Leg):
        return "circle", np.array([obj.x, obj.y]), float(obj.radius)
    if isinstance(obj, Wall):
        hl, hw, yaw = obj.length / 2.0, WALL_FOOTPRINT_THICKNESS / 2.0, obj.yaw
    else:
        hl, hw, yaw = obj.width / 2.0, obj.depth / 2.0, obj.yaw
    d = np.array([math.cos(yaw), math.sin(yaw)])
    n = np.array([-d[1], d[0]])
    c = np.array([obj.x, obj.y])
    corners = np.array([c + hl * d + hw * n, c - hl * d + hw * n,
                        c - hl * d - hw * n, c + hl * d - hw * n])
    return "rect", corners, 0.0


def _rect_axes(corners: np.ndarray) -> np.ndarray:
    e = np.array([corners[1] - corners[0], corners[2] - corners[1]])
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def _point_rect_distance(p: np.ndarray, corners: np.ndarray) -> float:
    c = corners.mean(axis=0)
    ax = _rect_axes(corners)
    half = np.array([np.linalg.norm(corners[1] - corners[0]),
                     np.linalg.norm(corners[2] - corners[1])]) / 2.0
    local = np.abs(ax @ (p - c))
    return float(np.linalg.norm(np.maximum(local - half, 0.0)))


def footprint_overlap(a: SceneObject, b: SceneObject, margin: float = 0.0) -> bool:
    """Whether two objects' floor footprints come closer than ``margin``.

    Walls are given a thickness of ``WALL_FOOTPRINT_THICKNESS``.  Rectangles are
    tested with the separating-axis theorem (each inflated by ``margin / 2``),
    circles exactly.

    Parameters
    ----------
    a, b : Wall, Box or Leg
        The objects.
    margin : float
        Required clearance (m).

    Returns
    -------
    bool
        True when they overlap or are closer than ``margin``.
    """
    ka, ga, ra = _footprint(a)
    kb, gb, rb = _footprint(b)
    if ka == "circle" and kb == "circle":
        return bool(np.linalg.norm(ga - gb) < ra + rb + margin)
    if ka == "circle" or kb == "circle":
        (cc, rc), corners = ((ga, ra), gb) if ka == "circle" else ((gb, rb), ga)
        return _point_rect_distance(cc, corners) < rc + margin
    for ax in np.vstack([_rect_axes(ga), _rect_axes(gb)]):
        pa, pb = ga @ ax, gb @ ax
        if pa.max() + margin / 2.0 < pb.min() - margin / 2.0 or \
                pb.max() + margin / 2.0 < pa.min() - margin / 2.0:
            return False
    return True


def _blocks(o: SceneObject, p: np.ndarray, n: int = 400) -> bool:
    """Whether the 2-D sight line from the sensor (origin) to ``p`` crosses ``o``'s footprint."""
    kind, g, r = _footprint(o)
    q = np.linspace(0.0, 1.0, n)[:, None] * np.asarray(p, dtype=float)[None, :]
    if kind == "circle":
        return bool((np.linalg.norm(q - g, axis=1) <= r).any())
    c = g.mean(axis=0)
    ax = _rect_axes(g)
    half = np.array([np.linalg.norm(g[1] - g[0]), np.linalg.norm(g[2] - g[1])]) / 2.0
    local = np.abs((q - c) @ ax.T)
    return bool((local <= half).all(axis=1).any())


def _sight_points(o: SceneObject) -> list[np.ndarray]:
    """Points of an object that should stay in sight: its centre (and a wall's quarter points)."""
    c = np.array([o.x, o.y])
    if isinstance(o, Wall):
        d = np.array([math.cos(o.yaw), math.sin(o.yaw)])
        return [c, c + 0.25 * o.length * d, c - 0.25 * o.length * d]
    return [c]


SCENE_NAMES = ("wall", "box-wall", "corner-box", "legs", "clutter")


def _base_scene(name: str, floor_z: float) -> Scene:
    s = Scene(floor_z=floor_z, name=name)
    if name == "wall":  # paper Fig. 1: a single wall ahead
        s.add(Wall(0.0, 3.0, 0.0, 5.0, 1.2), 0.8)
    elif name == "box-wall":  # Figs 3/4: a box in front of a wall
        s.add(Wall(0.0, 3.2, 0.0, 5.0, 1.2), 0.8)
        s.add(Box(0.15, 2.0, 0.12, 0.5, 0.4, 0.5), 0.85)
    elif name == "corner-box":  # Fig. 2: walls in front and right, a box in front
        s.add(Wall(-0.25, 3.5, 0.0, 5.5, 1.3), 0.8)
        s.add(Wall(2.5, 2.0, math.pi / 2.0, 3.0, 1.3), 0.75)
        s.add(Box(-0.3, 2.1, 0.3, 0.55, 0.45, 0.45), 0.85)
    elif name == "legs":  # a table's four legs with a wall behind
        s.add(Wall(0.0, 4.0, 0.0, 5.0, 1.2), 0.8)
        for dx in (-0.5, 0.5):
            for dy in (-0.35, 0.35):
                s.add(Leg(0.1 + dx, 2.0 + dy, 0.025, 0.7), 0.8)
    elif name == "clutter":
        s.add(Wall(0.0, 4.0, 0.0, 6.0, 1.4), 0.8)  # front wall
        s.add(Wall(-2.6, 2.4, math.pi / 2.0, 3.0, 1.2), 0.7)  # left wall
        s.add(Box(0.7, 2.4, 0.4, 0.5, 0.4, 0.5), 0.85)  # the docking box
        for dx in (-0.2, 0.2):  # a chair's four legs
            for dy in (-0.2, 0.2):
                s.add(Leg(-1.2 + dx, 2.0 + dy, 0.02, 0.45), 0.75)
        s.add(Box(1.7, 1.6, 0.7, 0.2, 0.2, 0.15), 0.6)  # small clutter
        s.add(Leg(-0.35, 1.5, 0.12, 0.35), 0.7)  # a bin
        s.add(Box(2.2, 3.1, 1.1, 0.3, 0.25, 0.25), 0.25)  # a dark object
    else:
        raise ValueError(f"unknown scene {name!r}; choose from {SCENE_NAMES} or 'random'")
    return s


def _rigid(obj: SceneObject, rot: float, t: np.ndarray) -> SceneObject:
    c = rotation(rot) @ np.array([obj.x, obj.y]) + t
    if isinstance(obj, Wall):
        return Wall(c[0], c[1], obj.yaw + rot, obj.length, obj.height, obj.bottom)
    if isinstance(obj, Box):
        return Box(c[0], c[1], obj.yaw + rot, obj.width, obj.depth, obj.height)
    return Leg(c[0], c[1], obj.radius, obj.height)


def make_scene(name: str, seed: int | None = None,
               sensor_height: float = DEFAULT_SENSOR_HEIGHT) -> Scene:
    """Build a named scene (world frame; the robot's default pose is ``(0, 0, pi/2)``).

    Parameters
    ----------
    name : str
        One of :data:`SCENE_NAMES` (``wall``, ``box-wall``, ``corner-box``, ``legs``,
        ``clutter``) or ``"random"`` (then :func:`random_scene` with ``seed``).
    seed : int or None
        ``None`` gives the canonical layout.  An integer perturbs it: the whole
        layout gets a small rigid motion (about 3 deg, 10 cm) and each box and leg
        a further small shift (about 5 cm, 0.1 rad), so the structure (e.g. the
        corner) is preserved.
    sensor_height : float
        Sensor height above the floor; ``floor_z = -sensor_height``.

    Returns
    -------
    Scene
        The scene.
    """
    if name == "random":
        return random_scene(0 if seed is None else seed, sensor_height=sensor_height)
    s = _base_scene(name, -float(sensor_height))
    if seed is None:
        return s
    rng = np.random.default_rng(seed)
    rot = float(rng.uniform(-1.0, 1.0) * math.radians(3.0))
    t = rng.uniform(-0.1, 0.1, size=2)
    objs = []
    for o in s.objects:
        o2 = _rigid(o, rot, t)
        if isinstance(o2, Box):
            o2.x += float(rng.uniform(-0.05, 0.05))
            o2.y += float(rng.uniform(-0.05, 0.05))
            o2.yaw += float(rng.uniform(-0.1, 0.1))
        elif isinstance(o2, Leg):
            o2.x += float(rng.uniform(-0.03, 0.03))
            o2.y += float(rng.uniform(-0.03, 0.03))
        objs.append(o2)
    return Scene(objs, list(s.reflectance), s.floor_z, s.floor_reflectance, name, int(seed))


@dataclass(frozen=True)
class SceneRanges:
    """The ranges :func:`random_scene` draws a scene from (metres, degrees; (low, high) pairs).

    The defaults are the training scenes' (the classifier's, ``benchmarks/train_classifier.py``);
    :data:`SHIFTED_RANGES` is a second parameterisation for test sets drawn from other ranges.
    """

    n_walls: tuple = (1, 3)
    wall_length: tuple = (2.0, 6.0)
    wall_height: tuple = (1.0, 1.5)
    wall_range: tuple = (2.5, 6.0)
    wall_facing_deg: float = 40.0
    n_boxes: tuple = (0, 2)
    box_width: tuple = (0.35, 0.7)
    box_depth: tuple = (0.3, 0.6)
    box_height: tuple = (0.35, 0.6)
    box_range: tuple = (1.2, 5.0)
    n_legs: tuple = (0, 4)
    leg_radius: tuple = (0.02, 0.03)
    leg_height: tuple = (0.6, 0.8)
    leg_range: tuple = (1.0, 4.0)


#: the test set's ranges: boxes 0.2-1.2 m a side, legs 1-5 cm, walls 0.8-8 m long and 0.6-2.5 m tall,
#: nearer and farther (disjoint from the training ranges in most of their span)
SHIFTED_RANGES = SceneRanges(n_walls=(1, 3), wall_length=(0.8, 8.0), wall_height=(0.6, 2.5), wall_range=(1.8, 7.0),
                             wall_facing_deg=50.0, n_boxes=(0, 3), box_width=(0.2, 1.2), box_depth=(0.2, 1.2),
                             box_height=(0.2, 1.2), box_range=(1.0, 5.0), n_legs=(0, 4), leg_radius=(0.01, 0.05),
                             leg_height=(0.4, 1.0), leg_range=(0.8, 4.0))


def _free(s: Scene, o: SceneObject, margin: float) -> bool:
    """``o`` stands clear of the sensor (a 0.8 m exclusion zone) and, by ``margin``, of every object of ``s``."""
    if footprint_overlap(o, Leg(0.0, 0.0, 0.8, 1.0), 0.0):
        return False
    return not any(footprint_overlap(o, q, margin) for q in s.objects)


def _in_sight(o: SceneObject, occluders) -> bool:
    """``o`` is not hidden by the occluders and hides none of them."""
    for q in occluders:
        if any(_blocks(q, p) for p in _sight_points(o)):
            return False
        if any(_blocks(o, p) for p in _sight_points(q)):
            return False
    return True


@dataclass(frozen=True)
class _Draws:
    """Rejection sampling of :func:`random_scene`'s objects into scene ``s``, all from ``rng``:
    bearings within ``half`` of +y, ``max_tries`` tries per object, footprints ``margin`` apart."""

    s: Scene
    rng: np.random.Generator
    half: float
    max_tries: int
    margin: float

    def bearing(self) -> float:
        """A bearing (rad) within ``half`` of +y."""
        return math.pi / 2.0 + float(self.rng.uniform(-self.half, self.half))

    def free(self, o: SceneObject) -> bool:
        """``o`` clear of the sensor and, by ``margin``, of the scene's objects."""
        return _free(self.s, o, self.margin)

    def place(self, make, g: SceneRanges, ok, reflectance: tuple) -> SceneObject | None:
        """The first of up to ``max_tries`` objects ``make(self, g)`` that ``ok`` accepts, added to the
        scene with a reflectance drawn from ``reflectance``; None when every try failed."""
        for _ in range(self.max_tries):
            o = make(self, g)
            if ok(o):
                self.s.add(o, float(self.rng.uniform(*reflectance)))
                return o
        return None


def _random_wall(d: _Draws, g: SceneRanges) -> Wall:
    """A wall at a random bearing and range, facing the robot within ``g.wall_facing_deg``."""
    b, r = d.bearing(), float(d.rng.uniform(*g.wall_range))
    yaw = b + math.pi / 2.0 + float(d.rng.uniform(-1.0, 1.0) * math.radians(g.wall_facing_deg))
    return Wall(r * math.cos(b), r * math.sin(b), wrap_axis(yaw),
                float(d.rng.uniform(*g.wall_length)), float(d.rng.uniform(*g.wall_height)))


def _random_box(d: _Draws, g: SceneRanges) -> Box:
    """A box at a random bearing and range, of any yaw."""
    b, r = d.bearing(), float(d.rng.uniform(*g.box_range))
    return Box(r * math.cos(b), r * math.sin(b), float(d.rng.uniform(0.0, math.pi)),
               float(d.rng.uniform(*g.box_width)), float(d.rng.uniform(*g.box_depth)),
               float(d.rng.uniform(*g.box_height)))


def _random_leg(d: _Draws, g: SceneRanges) -> Leg:
    """A leg at a random bearing and range."""
    b, r = d.bearing(), float(d.rng.uniform(*g.leg_range))
    return Leg(r * math.cos(b), r * math.sin(b), float(d.rng.uniform(*g.leg_radius)),
               float(d.rng.uniform(*g.leg_height)))


def random_scene(seed: int, sensor_height: float = DEFAULT_SENSOR_HEIGHT,
                 fov_deg: float = 180.0, max_tries: int = 300, ranges: SceneRanges | None = None) -> Scene:
    """A plausible random room scene.

    1-3 walls (2-6 m long, 1-1.5 m tall, 2.5-6 m away, facing the robot within
    +-40 deg), then 0-2 boxes (0.35-0.7 m wide, 0.35-0.6 m tall, any yaw) and
    0-4 legs (radius 2-3 cm, 0.6-0.8 m tall, 1-4 m away).  All object centres
    lie within 80 % of the field of view around +y.  Sight lines are kept
    clear: no wall hides another wall's centre or quarter points, no wall hides a
    box's or leg's centre, and no box hides another box's or a leg's centre.  Footprints keep at
    least 0.15 m apart and 0.8 m from the sensor (rejection sampling).

    Parameters
    ----------
    seed : int
        Seed for ``numpy.random.default_rng``.
    sensor_height : float
        Sensor height above the floor.
    fov_deg : float
        Horizontal field of view (deg) centred on +y.
    max_tries : int
        Placement attempts per object before it is dropped.
    ranges : SceneRanges, optional
        The ranges to draw from (default: the training scenes', as documented above).

    Returns
    -------
    Scene
        The scene, ``name == "random"``.
    """
    g = ranges or SceneRanges()
    rng = np.random.default_rng(seed)
    s = Scene(floor_z=-float(sensor_height), name="random", seed=int(seed))
    half = math.radians(min(fov_deg, 360.0)) / 2.0 * 0.8
    draw = _Draws(s, rng, half, max_tries, margin=0.15)
    n_walls = int(rng.integers(g.n_walls[0], g.n_walls[1] + 1))
    n_boxes = int(rng.integers(g.n_boxes[0], g.n_boxes[1] + 1))
    n_legs = int(rng.integers(g.n_legs[0], g.n_legs[1] + 1))

    def wall_ok(w: SceneObject) -> bool:
        return draw.free(w) and not footprint_overlap(w, Leg(0.0, 0.0, 1.0, 1.0)) and _in_sight(w, s.objects)

    for _ in range(n_walls):
        draw.place(_random_wall, g, wall_ok, (0.5, 0.95))
    if not s.objects:  # always at least one wall
        s.add(Wall(0.0, 4.0, 0.0, 4.0, 1.2), 0.8)
    walls = list(s.objects)
    boxes: list[SceneObject] = []

    def clear_and_visible(o: SceneObject) -> bool:
        if not draw.free(o):
            return False
        p = np.array([o.x, o.y])
        return not any(_blocks(w, p) for w in walls) and _in_sight(o, boxes)

    for _ in range(n_boxes):
        bx = draw.place(_random_box, g, clear_and_visible, (0.6, 0.95))
        if bx is not None:
            boxes.append(bx)
    for _ in range(n_legs):
        draw.place(_random_leg, g, clear_and_visible, (0.6, 0.95))
    return s


def room_scene(seed: int, sensor_height: float = DEFAULT_SENSOR_HEIGHT, max_tries: int = 300) -> Scene:
    """A random closed room around the robot, for a 360-degree sensor (``simulate("room", seed)``).

    Four floor-to-ceiling walls (2.4-3.0 m tall) of a rectangular room 3-10 m by
    3-12 m at a random yaw, the robot at least 0.8 m from each wall; then 0-3
    boxes (0.35-0.7 m wide, 0.3-0.6 m deep, 0.35-0.6 m tall, any yaw; some
    against a wall) and 0-4 legs (radius 2-3 cm, 0.6-0.8 m tall) inside it,
    footprints 0.15 m apart (0.05 m from the walls) and 0.8 m from the sensor,
    centres in sight.  The real scans this imitates (``tests/data/real``) are
    rooms seen all around, with long tall walls up to 8 m away: the random
    scenes' walls (2-6 m long, 1-1.5 m tall, in front) do not cover them.

    Returns
    -------
    Scene
        ``name == "room"``.
    """
    rng = np.random.default_rng([int(seed), 0x800])
    s = Scene(floor_z=-float(sensor_height), name="room", seed=int(seed))
    width, depth = float(rng.uniform(3.0, 10.0)), float(rng.uniform(3.0, 12.0))
    phi = float(rng.uniform(0.0, math.pi / 2.0))
    # robot at (u, v) in the room's frame, whose corner (0, 0) is at the origin before the shift
    u, v = float(rng.uniform(0.8, width - 0.8)), float(rng.uniform(0.8, depth - 0.8))
    c, sn = math.cos(phi), math.sin(phi)

    def world(p, q):
        return (c * (p - u) - sn * (q - v), sn * (p - u) + c * (q - v))

    height = float(rng.uniform(2.4, 3.0))
    for (p, q), yaw, length in (((width / 2, 0.0), phi, width), ((width / 2, depth), phi, width),
                                ((0.0, depth / 2), phi + math.pi / 2, depth),
                                ((width, depth / 2), phi + math.pi / 2, depth)):
        x, y = world(p, q)
        s.add(Wall(x, y, wrap_axis(yaw), length, height), float(rng.uniform(0.5, 0.95)))
    walls = list(s.objects)
    robot = Leg(0.0, 0.0, 0.8, 1.0)
    inside: list[SceneObject] = []

    def placeable(o: SceneObject) -> bool:
        if footprint_overlap(o, robot, 0.0) or any(footprint_overlap(o, w, 0.05) for w in walls):
            return False
        if any(footprint_overlap(o, q, 0.15) for q in inside):
            return False
        p = np.array([o.x, o.y])
        return not any(_blocks(q, p) for q in inside) and not any(_blocks(o, np.array([q.x, q.y])) for q in inside)

    def spot(margin: float):
        return world(float(rng.uniform(margin, width - margin)), float(rng.uniform(margin, depth - margin)))

    for _ in range(int(rng.integers(0, 4))):
        for _ in range(max_tries):
            x, y = spot(0.3)
            bx = Box(x, y, float(rng.uniform(0.0, math.pi)), float(rng.uniform(0.35, 0.7)),
                     float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.35, 0.6)))
            if placeable(bx):
                s.add(bx, float(rng.uniform(0.6, 0.95)))
                inside.append(bx)
                break
    for _ in range(int(rng.integers(0, 5))):
        for _ in range(max_tries):
            x, y = spot(0.2)
            lg = Leg(x, y, float(rng.uniform(0.02, 0.03)), float(rng.uniform(0.6, 0.8)))
            if placeable(lg):
                s.add(lg, float(rng.uniform(0.6, 0.95)))
                inside.append(lg)
                break
    return s


#: a decoy's sides differ from every side of the target by more than this many tolerances
DECOY_MARGIN_TOLERANCES = 2.0


def _placeable(s: Scene, o: SceneObject, margin: float = 0.15) -> bool:
    """``o`` fits in ``s``: clear of the sensor and of every object, hides none and is hidden by none."""
    return _free(s, o, margin) and _in_sight(o, s.objects)


def add_box(s: Scene, rng: np.random.Generator, size, *, fov_deg: float = 180.0, box_range=(1.0, 5.0),
            max_tries: int = 500) -> int | None:
    """Place a box of ``size`` (width, depth, height) where it is in sight (:func:`random_scene`'s rules).

    Returns its index in ``s.objects``, or None where no place was found in ``max_tries``.
    """
    half = math.radians(min(fov_deg, 360.0)) / 2.0 * 0.8
    w, d, h = (float(v) for v in size)
    for _ in range(max_tries):
        b = math.pi / 2.0 + float(rng.uniform(-half, half))
        r = float(rng.uniform(*box_range))
        bx = Box(r * math.cos(b), r * math.sin(b), float(rng.uniform(0.0, math.pi)), w, d, h)
        if _placeable(s, bx):
            return s.add(bx, float(rng.uniform(0.6, 0.95)))
    return None


def decoy_size(target, rng: np.random.Generator, tolerance: float, sides=(0.2, 1.2),
               max_tries: int = 1000) -> tuple[float, float, float]:
    """A decoy box's (width, depth, height): each of its sides differs from each of the target's
    (``target``: width, depth, height) by more than :data:`DECOY_MARGIN_TOLERANCES` x ``tolerance``,
    so that no face of it fits the target's W or D and its height does not fit H.
    """
    W, D, H = (float(v) for v in target)
    m = DECOY_MARGIN_TOLERANCES * tolerance
    lo, hi = sides
    for _ in range(max_tries):
        w, d, h = (float(v) for v in rng.uniform(lo, hi, 3))
        if min(abs(s - t) for s in (w, d) for t in (W, D)) > m and abs(h - H) > m:
            return w, d, h
    raise ValueError(f"no decoy size differs from {target} by more than {m:g} m within sides {sides}")
