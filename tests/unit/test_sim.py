"""Tests of the LIDAR simulator (``sim``): geometry, visibility, occlusion, frames, I/O."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from sim import (
    SCENE_NAMES,
    Box,
    LidarConfig,
    Scene,
    SimScan,
    Wall,
    make_scene,
    pose_robot_to_world,
    random_scene,
    robot_to_world,
    room_scene,
    scan,
    simulate,
)
from sim.scene import Leg

SD = LidarConfig().range_sd
COS_MAX_INC = math.cos(math.radians(LidarConfig().max_incidence_deg))


# --------------------------------------------------------------------------- helpers


def face_axes(face):
    """In-plane unit axes (u, v) of a planar face dict."""
    yaw = face["yaw"]
    u = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    v = np.array([-u[1], u[0], 0.0]) if face["kind"] == "top" else np.array([0.0, 0.0, 1.0])
    return u, v


def exact_cylinder_cos(dirs, center_xy, radius):
    """|cos| of the incidence angle where unit rays ``dirs`` (M, 3) first meet a cylinder."""
    dx, dy = dirs[:, 0], dirs[:, 1]
    cx, cy = center_xy
    a = dx**2 + dy**2
    hb = -(dx * cx + dy * cy)
    c = cx**2 + cy**2 - radius**2
    disc = hb**2 - a * c
    assert (disc >= -1e-12).all()
    t = (-hb - np.sqrt(np.maximum(disc, 0.0))) / a
    hx, hy = t * dx - cx, t * dy - cy
    return np.abs(dx * hx + dy * hy) / radius


def ray_box_entry(dirs, box):
    """Ray parameter where unit rays from the origin enter a box truth dict (inf if missed)."""
    cx, cy, cz = box["center"]
    w, d, h = box["extent"]
    yaw = box["yaw"]
    ax = np.array([[math.cos(yaw), math.sin(yaw), 0.0],
                   [-math.sin(yaw), math.cos(yaw), 0.0],
                   [0.0, 0.0, 1.0]])
    o = -ax @ np.array([cx, cy, cz])  # origin in box coordinates
    dl = dirs @ ax.T
    half = np.array([w, d, h]) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / dl
        t2 = (half - o) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= np.maximum(tmin, 0.0))
    return np.where(hit, tmin, np.inf)


def all_scans():
    """Scans of every named scene (plain and jittered) and some random scenes."""
    out = [simulate(name, seed=1) for name in SCENE_NAMES]
    out += [simulate(name, seed=2, jitter=True) for name in SCENE_NAMES]
    out += [simulate("random", seed=s) for s in range(8)]
    return out


@pytest.fixture(scope="module")
def scans():
    """Module-wide scans shared by the geometry tests."""
    return all_scans()


# --------------------------------------------------------------------------- basics


def test_determinism():
    """Same seed, same scan and scene; a different seed differs."""
    a = simulate("clutter", seed=7)
    b = simulate("clutter", seed=7)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert a.truth == b.truth
    c = simulate("clutter", seed=8)
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)
    assert random_scene(11).to_dict() == random_scene(11).to_dict()
    assert random_scene(11).to_dict() != random_scene(12).to_dict()
    assert make_scene("box-wall", 3).to_dict() == make_scene("box-wall", 3).to_dict()
    assert make_scene("box-wall", 3).to_dict() != make_scene("box-wall").to_dict()
    # an explicit generator is used as given
    cfg = LidarConfig()
    s1 = scan(make_scene("wall"), config=cfg, rng=np.random.default_rng(5))
    s2 = scan(make_scene("wall"), config=cfg, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(s1.points, s2.points)


def test_array_types_and_truth_counts(scans):
    """Array shapes and dtypes; truth point counts match the labels."""
    for s in scans:
        n = s.n_points
        assert s.points.shape == (n, 3) and s.points.dtype == np.float64
        assert s.labels.shape == (n,) and s.labels.dtype.kind == "i"
        assert s.faces.shape == (n,) and s.faces.dtype.kind == "i"
        assert set(np.unique(s.labels)) <= set(range(-2, len(s.truth)))
        assert ((s.faces == -1) == (s.labels < 0)).all()
        for i, t in enumerate(s.truth):
            assert t["index"] == i
            assert t["n_points"] == int((s.labels == i).sum())
            assert sum(f["n_points"] for f in t["faces"]) == t["n_points"]
            for f in t["faces"]:
                if f["yaw"] is not None:
                    assert 0.0 <= f["yaw"] < math.pi
            if t["yaw"] is not None:
                assert 0.0 <= t["yaw"] < math.pi


def test_named_scene_sizes():
    """Named scenes give 300-3000 returns; walls and dock faces are well covered."""
    for name in SCENE_NAMES:
        s = simulate(name, seed=0)
        assert 300 <= s.n_points <= 3000, (name, s.n_points)
        for t in s.truth:
            if t["kind"] == "wall":
                assert t["n_points"] > 50, (name, t)
                # seen by several channels
                z = s.points[s.labels == t["index"], 2]
                assert np.unique(np.round(np.degrees(np.arcsin(
                    z / np.linalg.norm(s.points[s.labels == t["index"]], axis=1))))).size >= 5
        boxes = s.boxes()
        if name in ("box-wall", "corner-box", "clutter"):
            assert boxes
            main = max(boxes, key=lambda b: b["n_points"])
            assert main["faces"][main["dock_face"]]["n_points"] > 40, name
        if name == "legs":
            legs = [t for t in s.truth if t["kind"] == "leg"]
            assert len(legs) == 4 and all(t["n_points"] >= 8 for t in legs)


def test_scan_is_fast():
    """A scan of several thousand beams takes well under 0.5 s."""
    scene = make_scene("clutter")
    cfg = LidarConfig()
    scan(scene, config=cfg)
    t0 = time.perf_counter()
    for _ in range(5):
        scan(scene, config=cfg)
    dt = (time.perf_counter() - t0) / 5
    assert cfg.n_beams > 3000
    assert dt < 0.25, dt


# --------------------------------------------------------------------------- geometry


def test_points_lie_on_labelled_surfaces(scans):
    """Every labelled return lies on its face (within 5 noise sd)."""
    tol = 5.0 * SD
    for s in scans:
        p = s.points
        floor = s.labels == -2
        assert np.all(np.abs(p[floor, 2] - s.floor_z) < tol)
        for t in s.truth:
            for j, f in enumerate(t["faces"]):
                m = (s.labels == t["index"]) & (s.faces == j)
                if not m.any():
                    continue
                q = p[m]
                if f["kind"] == "cylinder":
                    r = t["extent"][0]
                    dist = np.hypot(q[:, 0] - t["center"][0], q[:, 1] - t["center"][1])
                    assert np.all(np.abs(dist - r) < tol), s.scene_name
                    assert np.all(np.abs(q[:, 2] - f["center"][2]) <= f["height"] / 2 + tol)
                    continue
                c = np.asarray(f["center"])
                n = np.asarray(f["normal"])
                u, v = face_axes(f)
                assert np.all(np.abs((q - c) @ n) < tol), (s.scene_name, t["kind"], j)
                assert np.all(np.abs((q - c) @ u) <= f["width"] / 2 + tol)
                assert np.all(np.abs((q - c) @ v) <= f["height"] / 2 + tol)


def test_no_returns_beyond_max_incidence(scans):
    """No labelled return is seen at more than the maximum incidence."""
    for s in scans:
        for t in s.truth:
            for j, f in enumerate(t["faces"]):
                m = (s.labels == t["index"]) & (s.faces == j)
                if not m.any():
                    continue
                dirs = s.points[m] / np.linalg.norm(s.points[m], axis=1, keepdims=True)
                if f["kind"] == "cylinder":
                    cos = exact_cylinder_cos(dirs, t["center"][:2], t["extent"][0])
                else:
                    cos = np.abs(dirs @ np.asarray(f["normal"]))
                assert np.all(cos >= COS_MAX_INC - 1e-9), (s.scene_name, t["kind"], j)


def test_visibility_constraint_limits_a_grazing_wall():
    """A grazing wall ends where its incidence reaches the limit."""
    # a long wall along the y axis to the right: its far part is seen at grazing angles
    scene = Scene(floor_z=-0.5)
    scene.add(Wall(1.5, 6.0, math.pi / 2, 12.0, 1.2), 0.9)
    loose = scan(scene, config=LidarConfig(max_incidence_deg=89.0, seed=0))
    strict = scan(scene, config=LidarConfig(max_incidence_deg=45.0, seed=0))
    y_loose = loose.points[loose.labels == 0, 1].max()
    y_strict = strict.points[strict.labels == 0, 1].max()
    # at 45 deg the wall ends where the beam meets it at 45 deg: y = 1.5 / tan(45 deg)
    assert y_strict < 1.5 * 1.05 + 0.05
    assert y_loose > 3.0 * y_strict
    dirs = strict.points[strict.labels == 0]
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    assert np.all(np.abs(dirs[:, 0]) >= math.cos(math.radians(45.0)) - 1e-9)


def test_occlusion_box_shadows_wall():
    """A box in front of a wall leaves a shadow with no wall returns."""
    s = simulate("box-wall", seed=0)
    wall = next(t for t in s.truth if t["kind"] == "wall")
    box = next(t for t in s.truth if t["kind"] == "box")
    wp = s.points[s.labels == wall["index"]]
    dirs = wp / np.linalg.norm(wp, axis=1, keepdims=True)
    assert not np.isfinite(ray_box_entry(dirs, box)).any()
    # the same scene without the box: some wall returns lie in the box's shadow
    scene = make_scene("box-wall")
    bare = Scene([scene.objects[0]], [scene.reflectance[0]], scene.floor_z)
    b = simulate("box-wall", seed=0)
    nb = scan(bare, config=LidarConfig(), rng=np.random.default_rng([0, 0x51D]))
    bp = nb.points[nb.labels == 0]
    bdirs = bp / np.linalg.norm(bp, axis=1, keepdims=True)
    shadow = np.isfinite(ray_box_entry(bdirs, box))
    assert shadow.sum() > 50
    assert nb.truth[0]["n_points"] - b.truth[wall["index"]]["n_points"] >= shadow.sum() - 5
    # and every box return is in front of the wall
    boxp = s.points[s.labels == box["index"]]
    assert np.all(np.linalg.norm(boxp, axis=1) < np.linalg.norm(wp, axis=1).max())


def test_dark_object_returns_nothing_and_spurious_rate():
    """Dark objects are invisible but occlude; spurious rate is honoured."""
    scene = make_scene("box-wall")
    scene.reflectance[1] = 0.01  # below min_reflectance
    s = scan(scene, config=LidarConfig(seed=3))
    assert s.truth[1]["n_points"] == 0
    # the dark box still blocks the beams behind it
    box = s.truth[1]
    wp = s.points[s.labels == 0]
    dirs = wp / np.linalg.norm(wp, axis=1, keepdims=True)
    assert not np.isfinite(ray_box_entry(dirs, box)).any()
    cfg = LidarConfig(spurious_rate=0.0, seed=1)
    assert (scan(scene, config=cfg).labels == -1).sum() == 0
    cfg = LidarConfig(spurious_rate=0.1, seed=1)
    n_sp = (scan(scene, config=cfg).labels == -1).sum()
    assert abs(n_sp - 0.1 * cfg.n_beams) < 5 * math.sqrt(0.1 * 0.9 * cfg.n_beams)


def test_floor_returns_when_visible():
    """The floor returns when seen steeply enough, and lies at floor_z."""
    cfg = LidarConfig(max_incidence_deg=88.0, elev_min_deg=-30.0, seed=0)
    s = simulate("wall", seed=0, config=cfg)
    fl = s.labels == -2
    assert fl.sum() > 100
    assert np.all(np.abs(s.points[fl, 2] - s.floor_z) < 5 * SD)
    # with the default sensor the floor is seen at too grazing an angle
    assert (simulate("wall", seed=0).labels == -2).sum() == 0


def test_noise_sd_matches_config():
    """Range residuals to the true planes have the configured sd."""
    for sd in (0.01, 0.03):
        cfg = LidarConfig(range_sd=sd, spurious_rate=0.0, seed=4)
        s = simulate("wall", seed=0, config=cfg)
        f = s.truth[0]["faces"][0]
        c, n = np.asarray(f["center"]), np.asarray(f["normal"])
        p = s.points[s.labels == 0]
        r = np.linalg.norm(p, axis=1)
        dirs = p / r[:, None]
        r_true = (c @ n) / (dirs @ n)
        res = r - r_true
        assert p.shape[0] > 500
        assert abs(res.mean()) < 4 * sd / math.sqrt(res.size)
        assert abs(res.std() / sd - 1.0) < 0.08
        # perpendicular residuals to the plane are the range noise times |cos(incidence)|
        perp = (p - c) @ n
        np.testing.assert_allclose(np.abs(perp), np.abs(res * (dirs @ n)), atol=1e-9)
    s0 = simulate("wall", seed=0, config=LidarConfig(range_sd=0.0))
    f = s0.truth[0]["faces"][0]
    p0 = s0.points[s0.labels == 0]
    assert np.abs((p0 - np.asarray(f["center"])) @ np.asarray(f["normal"])).max() < 1e-9


# --------------------------------------------------------------------------- docking truth


def test_goal_pose_in_front_of_dock_face():
    """The goal is standoff in front of the dock face and faces it."""
    cases = [simulate(n, seed=0) for n in ("box-wall", "corner-box", "clutter")]
    cases += [simulate("random", seed=k) for k in range(20)]
    cases.append(simulate("box-wall", seed=0, standoff=0.8))
    n_boxes = 0
    for s in cases:
        standoff = 0.8 if s is cases[-1] else 0.5
        for b in s.boxes():
            n_boxes += 1
            k = b["dock_face"]
            f = b["faces"][k]
            assert f["kind"] == "side"
            c, n = np.asarray(f["center"][:2]), np.asarray(f["normal"][:2])
            g = b["goal"]
            gxy = np.array([g["x"], g["y"]])
            np.testing.assert_allclose(gxy, c + standoff * n, atol=1e-12)
            np.testing.assert_allclose([math.cos(g["yaw"]), math.sin(g["yaw"])], -n, atol=1e-12)
            assert -math.pi < g["yaw"] <= math.pi
            # the face centre is at the box centre + half the extent along the normal
            half = b["extent"][0] / 2 if k in (1, 3) else b["extent"][1] / 2
            np.testing.assert_allclose(c, np.asarray(b["center"][:2]) + half * n, atol=1e-12)
            # it faces the sensor, and no face with returns faces it more squarely
            to_s = -c / np.linalg.norm(c)
            assert n @ to_s > 0
            for j, o in enumerate(b["faces"]):
                if o["kind"] == "side" and (o["n_points"] > 0 or f["n_points"] == 0):
                    oc = np.asarray(o["center"][:2])
                    assert np.asarray(o["normal"][:2]) @ (-oc / np.linalg.norm(oc)) <= \
                        n @ to_s + 1e-12
            # the goal is closer to the robot than the face
            assert np.linalg.norm(gxy) < np.linalg.norm(c)
    assert n_boxes >= 15


# --------------------------------------------------------------------------- frames


def _world_truth(s):
    """Object and face geometry of a scan's truth, mapped to the world frame."""
    pose = s.pose_tuple
    phi = pose[2] - math.pi / 2
    out = []
    for t in s.truth:
        c = robot_to_world(np.array([t["center"]]), pose)[0]
        fs = []
        for f in t["faces"]:
            fc = robot_to_world(np.array([f["center"]]), pose)[0]
            fn = None
            if f["normal"] is not None:
                fn = robot_to_world(np.array([f["normal"]]), (0.0, 0.0, pose[2]))[0]
            fy = None if f["yaw"] is None else (f["yaw"] + phi) % math.pi
            fs.append((fc, fn, fy))
        g = pose_robot_to_world(t["goal"], pose) if "goal" in t else None
        out.append((c, fs, g))
    return out


def test_pose_transform_consistency():
    """Scans from moved poses give the same world-frame truth."""
    scene = make_scene("corner-box")
    ref = scan(scene, config=LidarConfig(seed=0))  # robot frame == world frame
    # robot frame equals world frame at the default pose
    for o, t in zip(scene.objects, ref.truth, strict=True):
        np.testing.assert_allclose(t["center"][:2], [o.x, o.y], atol=1e-12)
    poses = [(0.4, 0.3, math.pi / 2 + 0.3), (-0.5, 0.8, math.pi / 2 - 0.4), (0.2, -0.3, 1.2)]
    for pose in poses:
        s = scan(scene, pose=pose, config=LidarConfig(seed=1))
        assert s.pose == {"x": pose[0], "y": pose[1], "yaw": pose[2]}
        for (c0, f0, g0), (c1, f1, g1) in zip(_world_truth(ref), _world_truth(s), strict=True):
            np.testing.assert_allclose(c1, c0, atol=1e-9)
            for (fc0, fn0, fy0), (fc1, fn1, fy1) in zip(f0, f1, strict=True):
                np.testing.assert_allclose(fc1, fc0, atol=1e-9)
                if fn0 is not None:
                    np.testing.assert_allclose(fn1, fn0, atol=1e-9)
                if fy0 is not None:
                    d = abs(fy1 - fy0) % math.pi
                    assert min(d, math.pi - d) < 1e-9
            if g0 is not None:
                # the same face is the dock face from all these poses
                np.testing.assert_allclose([g1["x"], g1["y"]], [g0["x"], g0["y"]], atol=1e-9)
                assert abs(math.remainder(g1["yaw"] - g0["yaw"], 2 * math.pi)) < 1e-9
        # world-frame points of the moved scan lie on the world-frame faces
        wp = s.world_points()
        for t in ref.truth:
            for j, f in enumerate(t["faces"]):
                m = (s.labels == t["index"]) & (s.faces == j)
                if m.any() and f["normal"] is not None:
                    dist = (wp[m] - np.asarray(f["center"])) @ np.asarray(f["normal"])
                    assert np.all(np.abs(dist) < 5 * SD)
        # the robot sees the scene from a different place: different robot-frame points
        assert s.n_points > 300
        assert not np.allclose(s.truth[0]["center"], ref.truth[0]["center"])


def test_wide_field_of_view_sees_behind():
    """A 360 deg field of view sees what is behind the robot."""
    scene = make_scene("box-wall")
    back = (0.0, 0.0, -math.pi / 2)  # facing away from the wall
    s180 = scan(scene, pose=back, config=LidarConfig(seed=0))
    assert s180.truth[0]["n_points"] == 0
    s360 = scan(scene, pose=back, config=LidarConfig(hfov_deg=360.0, hres_deg=1.0, seed=0))
    wall = s360.points[s360.labels == 0]
    assert wall.shape[0] > 100
    assert np.all(wall[:, 1] < 0)  # behind, in the robot frame
    assert LidarConfig(hfov_deg=360.0, hres_deg=1.0).n_beams == 16 * 360


# --------------------------------------------------------------------------- scenes


def _sample_footprint(o, n=25):
    """Points (M, 2) covering an object's floor footprint (a wall's: its centre line)."""
    if isinstance(o, Leg):
        r, a = np.meshgrid(np.linspace(0, o.radius, 5), np.linspace(0, 2 * np.pi, n))
        return np.c_[o.x + (r * np.cos(a)).ravel(), o.y + (r * np.sin(a)).ravel()]
    d = np.array([math.cos(o.yaw), math.sin(o.yaw)])
    nrm = np.array([-d[1], d[0]])
    if isinstance(o, Wall):
        s = np.linspace(-o.length / 2, o.length / 2, 200)
        return np.array([o.x, o.y]) + s[:, None] * d
    a, b = np.meshgrid(np.linspace(-o.width / 2, o.width / 2, n),
                       np.linspace(-o.depth / 2, o.depth / 2, n))
    return np.array([o.x, o.y]) + a.ravel()[:, None] * d + b.ravel()[:, None] * nrm


def _inside(o, pts, pad=0.0):
    """Which of ``pts`` (M, 2) fall in an object's footprint grown by ``pad``."""
    q = pts - np.array([o.x, o.y])
    if isinstance(o, Leg):
        return np.hypot(q[:, 0], q[:, 1]) <= o.radius + pad
    d = np.array([math.cos(o.yaw), math.sin(o.yaw)])
    nrm = np.array([-d[1], d[0]])
    hw, hd = (o.length / 2, 0.0) if isinstance(o, Wall) else (o.width / 2, o.depth / 2)
    return (np.abs(q @ d) <= hw + pad) & (np.abs(q @ nrm) <= hd + pad)


def test_random_scenes_are_plausible_and_disjoint():
    """Random scenes: counts, ranges, field of view, no overlaps."""
    n_box = n_leg = 0
    for seed in range(40):
        sc = random_scene(seed)
        kinds = [o.kind for o in sc.objects]
        assert 1 <= kinds.count("wall") <= 3
        assert kinds.count("box") <= 2 and kinds.count("leg") <= 4
        n_box += kinds.count("box")
        n_leg += kinds.count("leg")
        assert all(0.0 <= r <= 1.0 for r in sc.reflectance)
        for o in sc.objects:
            rng_xy = math.hypot(o.x, o.y)
            assert 1.0 <= rng_xy <= 6.0
            assert o.y > 0  # in the (forward) field of view
        for i, a in enumerate(sc.objects):
            assert not _inside(a, np.zeros((1, 2)), pad=0.5).any()  # clear of the robot
            for b in sc.objects[i + 1:]:
                # 2 cm of padding: a wall has no thickness, so probe a strip around it
                assert not _inside(b, _sample_footprint(a), pad=0.02).any(), (seed, a, b)
                assert not _inside(a, _sample_footprint(b), pad=0.02).any(), (seed, a, b)
        # every wall is seen, and the scan stays in the expected size range
        s = scan(sc, config=LidarConfig(seed=seed))
        assert all(t["n_points"] > 12 for t in s.truth if t["kind"] == "wall"), seed
        assert s.n_points < 6000
    assert n_box > 10 and n_leg > 20


def test_named_scene_layouts():
    """Named scenes hold the objects their figures show."""
    for name in SCENE_NAMES:
        sc = make_scene(name)
        assert sc.name == name and sc.floor_z == -0.5
        assert len(sc.reflectance) == len(sc.objects)
    kinds = [o.kind for o in make_scene("corner-box").objects]
    assert kinds.count("wall") == 2 and kinds.count("box") == 1
    assert [o.kind for o in make_scene("legs").objects].count("leg") == 4
    bw = make_scene("box-wall")
    box = next(o for o in bw.objects if isinstance(o, Box))
    assert 0.4 <= box.width <= 0.6 and 0.4 <= box.height <= 0.6
    assert make_scene("wall", sensor_height=0.7).floor_z == -0.7
    with pytest.raises(ValueError):
        make_scene("no-such-scene")


# --------------------------------------------------------------------------- I/O


def test_save_load_round_trip(tmp_path, monkeypatch):
    """Save/load round trip; a failed save leaves the old file intact."""
    s = simulate("clutter", seed=3)
    path = tmp_path / "sub" / "scan.npz"
    assert s.save(path) == path
    assert sorted(os.listdir(path.parent)) == ["scan.npz"]
    t = SimScan.load(path)
    np.testing.assert_array_equal(t.points, s.points)
    np.testing.assert_array_equal(t.labels, s.labels)
    np.testing.assert_array_equal(t.faces, s.faces)
    assert t.truth == s.truth
    assert t.pose == s.pose and t.config == s.config
    assert t.scene_name == "clutter" and t.scene_seed is None
    assert t.floor_z == s.floor_z
    assert Scene.from_dict(t.scene).to_dict() == make_scene("clutter").to_dict()
    assert LidarConfig.from_dict(t.config) == LidarConfig()
    with np.load(path, allow_pickle=False) as z:
        assert {"points", "labels", "faces", "truth", "scene_name", "scene_seed"} <= set(z.files)
    r = simulate("random", seed=9)
    r.save(tmp_path / "r.npz")
    assert SimScan.load(tmp_path / "r.npz").scene_seed == 9

    # a crash while writing leaves the old file intact and no temporary behind
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError):
        simulate("wall", seed=0).save(path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(path.parent)) == ["scan.npz"]


def test_room_scenes_enclose_the_robot():
    """Rooms: four tall walls closing a rectangle around the robot, objects inside and clear of each other."""
    n_box = n_leg = 0
    for seed in range(12):
        sc = room_scene(seed)
        assert room_scene(seed).to_dict() == sc.to_dict()
        walls = [o for o in sc.objects if o.kind == "wall"]
        inner = [o for o in sc.objects if o.kind != "wall"]
        assert len(walls) == 4 and all(2.4 <= w.height <= 3.0 for w in walls)
        # two pairs of parallel walls, the pairs at right angles, the robot between each pair
        yaws = sorted(w.yaw % math.pi for w in walls)
        assert abs(yaws[1] - yaws[0]) < 1e-9 and abs(yaws[3] - yaws[2]) < 1e-9
        assert abs(abs(yaws[2] - yaws[0]) - math.pi / 2) < 1e-9
        for yaw in (yaws[0], yaws[2]):
            n = np.array([-math.sin(yaw), math.cos(yaw)])
            off = sorted(float(n @ [w.x, w.y]) for w in walls if abs(w.yaw % math.pi - yaw) < 1e-9)
            assert off[0] <= -0.8 and off[1] >= 0.8  # the robot is inside, 0.8 m from each wall
        for i, a in enumerate(inner):
            assert not _inside(a, np.zeros((1, 2)), pad=0.5).any()
            for w in walls:
                assert not _inside(a, _sample_footprint(w), pad=0.02).any(), (seed, a, w)
            for b in inner[i + 1:]:
                assert not _inside(b, _sample_footprint(a), pad=0.02).any(), (seed, a, b)
        n_box += sum(o.kind == "box" for o in inner)
        n_leg += sum(o.kind == "leg" for o in inner)
        # seen all around: the default sensor of a room is 360 degrees
        s = simulate("room", seed)
        assert (s.points[:, 1] < 0).mean() > 0.2 and (s.points[:, 1] > 0).mean() > 0.2
        assert all(t["n_points"] > 100 for t in s.truth if t["kind"] == "wall"), seed
    assert n_box > 5 and n_leg > 5


def test_decoy_scenes_hold_a_target_and_a_decoy_of_other_dimensions():
    from sim.layouts import DECOY_MARGIN_TOLERANCES, decoy_size
    from sim.lidar import decoy_world, shifted_world

    tol = 0.1
    seen = 0
    for seed in range(6200, 6210):
        sc, cfg, ti, di = decoy_world(seed, tol)
        base, _ = shifted_world(seed)
        t = sc.objects[ti]
        assert isinstance(t, Box)
        # the target is the shifted scene's largest box where it has one
        boxes = [o for o in base.objects if isinstance(o, Box)]
        if boxes:
            assert t.width * t.depth * t.height == pytest.approx(max(o.width * o.depth * o.height for o in boxes))
        if di is None:
            continue
        d = sc.objects[di]
        assert isinstance(d, Box) and di != ti and len(sc.objects) == len(base.objects) + 1 + (not boxes)
        m = DECOY_MARGIN_TOLERANCES * tol
        assert min(abs(a - b) for a in (d.width, d.depth) for b in (t.width, t.depth)) > m
        assert abs(d.height - t.height) > m
        s = simulate("decoy", seed)
        assert s.truth[di]["kind"] == "box" and s.truth[ti]["kind"] == "box"
        seen += s.truth[di]["n_points"] > 0
    assert seen >= 7  # placed in sight, not behind something
    # determinism, and a decoy size that cannot be drawn is an error, not a loop
    a, b = simulate("decoy", 6201), simulate("decoy", 6201)
    assert np.array_equal(a.points, b.points)
    with pytest.raises(ValueError, match="no decoy size"):
        decoy_size((0.5, 0.5, 0.5), np.random.default_rng(0), tolerance=0.2, sides=(0.3, 0.7))
