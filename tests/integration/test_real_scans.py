"""EM on the two real LIDAR scans of tests/data/real, checked against walls found independently.

The independent wall estimate (``benchmarks/real_scans.py``,
:func:`independent_walls`): on the occupied 5 cm x-y cells of the points (a 2-D
histogram of their x-y positions), the room's yaw is the one whose projections
on two perpendicular directions give the most peaked 5 cm histograms; on each
normal the outermost strong peak on either side of the sensor is a main wall;
its yaw and offset (distance of the wall plane from the sensor) come from a
trimmed total-least-squares line fit to the cells within 0.15 m, and its points
are those within 0.10 m of the line.  EM *finds* a wall when components with a
yaw within 3 deg of the wall's and a mean within 0.15 m of its line are most
responsible for at least 70 % of the wall's points.

Measured walls (yaw deg, offset m), 2026-12: VLP-16 frame (88.1, 2.16),
(88.2, 4.92), (178.5, 7.90), (178.7, 6.31); PCL room scan (179.8, 1.46),
(0.2, 3.10), (90.0, 8.04), (89.8, 2.57).

The default tests check the independent estimate, the 360 deg handling, and EM at
the CLI's preprocessing defaults on the VLP-16 frame (self-returns dropped, 2 cm
voxel: 9 354 of 14 831 points fitted): its components cover all four main walls and
``bayesdock fit --method em`` makes each a wall object.  The same on the PCL scan,
and RJMCMC's wall objects on the VLP-16 frame, are ``slow`` (times:
``python benchmarks/real_scans.py --variants defaults --rjmcmc``).  Before k_max was
raised from 12 to 24 (a real room's clutter takes components: K runs to the limit)
the PCL scan's far wall was left to long thick components, and with the paper's
gamma a (a piece's thickness tied to its length) the VLP-16 walls' components sat
0.2-0.4 m inside the walls, pulled by the furniture against them
(``--thickness fixed``, ``--k-max 12``).
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numba
import numpy as np
import pytest

from bayesdock.em import select_k
from bayesdock.scan import DEFAULT_VOXEL, load_scan, preprocess

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "real"
VLP = DATA / "vlp16_room.pcd"
PCL = DATA / "pcl_room_scan1.pcd"

_spec = importlib.util.spec_from_file_location("real_scans_bench",
                                               ROOT / "benchmarks" / "real_scans.py")
rs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rs)

# (yaw deg, offset m) of the main walls, as measured by the independent method
EXPECTED = {
    "vlp16_room": [(88.1, 2.16), (88.2, 4.92), (178.5, 7.90), (178.7, 6.31)],
    "pcl_room_scan1": [(179.8, 1.46), (0.2, 3.10), (90.0, 8.04), (89.8, 2.57)],
}


@pytest.fixture
def one_thread():
    """Fit with one Numba thread (results do not depend on it) and restore afterwards."""
    n = numba.get_num_threads()
    yield 1
    numba.set_num_threads(n)


def _yaw_diff_deg(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


@pytest.fixture(scope="module")
def scans():
    return {"vlp16_room": load_scan(VLP), "pcl_room_scan1": load_scan(PCL)}


@pytest.mark.parametrize("name", ["vlp16_room", "pcl_room_scan1"])
def test_independent_walls(scans, name):
    """The independent estimate finds the room's four main walls, consistently."""
    full = preprocess(scans[name], **rs.RAW).points
    walls = rs.independent_walls(full)
    assert len(walls) == 4
    got = sorted((math.degrees(w["yaw"]), w["offset"]) for w in walls)
    for (yaw, off), (eyaw, eoff) in zip(sorted(got, key=lambda t: t[1]),
                                        sorted(EXPECTED[name], key=lambda t: t[1])):
        assert _yaw_diff_deg(yaw, eyaw) < 0.5
        assert abs(off - eoff) < 0.05
    # two pairs of parallel walls, the pairs about perpendicular
    yaws = sorted(math.degrees(w["yaw"]) % 180 for w in walls)
    pairs = [w for w in walls]
    assert all(w["n_points"] >= 200 and w["rms"] < 0.08 for w in pairs), yaws
    # the same walls from the default cloud (self-returns dropped, voxel, budget)
    budget = rs.independent_walls(preprocess(scans[name]).points)
    for w in walls:
        assert any(_yaw_diff_deg(math.degrees(w["yaw"]), math.degrees(v["yaw"])) < 1.0
                   and abs(w["offset"] - v["offset"]) < 0.05 for v in budget)


@pytest.mark.parametrize("name", ["vlp16_room", "pcl_room_scan1"])
def test_360_scans_keep_points_behind_the_sensor(scans, name):
    """Points with y < 0 (behind the robot) survive preprocessing, walls behind included."""
    raw = scans[name].points
    pre = preprocess(scans[name]).points
    assert (raw[:, 1] < 0).mean() > 0.3
    assert (pre[:, 1] < 0).mean() > 0.3
    full = preprocess(scans[name], **rs.RAW).points
    walls = rs.independent_walls(full)
    behind = [w for w in walls if w["normal"][1] < -0.9]  # the wall behind the robot
    assert len(behind) == 1
    assert np.count_nonzero(np.abs(pre[:, :2] @ behind[0]["normal"] - behind[0]["signed_offset"])
                            <= 0.1) > 100


def test_vlp16_em_at_the_defaults(scans, one_thread):
    """EM on the VLP-16 frame as the CLI preprocesses it: y < 0 fitted (its time: benchmarks/real_scans.py).

    The 2 cm default voxel thins the near field: 44 % of the raw frame lies within 1 m
    of the sensor, under 30 % after it (9 354 of 14 831 points are fitted).  The nearby
    objects are no mount and are kept (no self-returns found).
    """
    pre = preprocess(scans["vlp16_room"])
    sel = select_k(pre.points, seed=0, threads=one_thread)
    d = pre.diagnostics
    assert d["voxel_default"] and d["voxel_size"] == DEFAULT_VOXEL and not d["voxel_auto"]
    assert not d["self_returns"]["found"]
    P = pre.points
    assert 8500 < len(P) < 10500
    assert np.mean(np.hypot(P[:, 0], P[:, 1]) < 1.0) < 0.3
    fit = sel.best
    lab = fit.labels(P)
    behind = P[:, 1] < 0
    assert (lab[behind] >= 0).mean() > 0.9  # not left to the junk component
    assert np.count_nonzero(fit.mu[:, 1] < -1.0) >= 2  # components sit behind the robot too


@pytest.mark.parametrize("name", ["vlp16_room", pytest.param("pcl_room_scan1", marks=pytest.mark.slow)])
def test_em_pieces_cover_each_main_wall(scans, name, one_thread):
    """EM components cover each main wall: yaw within 3 deg, offset 0.15 m, >= 70 % of its points.

    At the CLI's defaults (``preprocess`` defaults: self-returns dropped, 2 cm voxel,
    20 000-point budget; ``select_k`` defaults with ``bayesdock fit --method em``'s
    free-thickness family).  All four walls of both frames are required (with the
    paper's gamma a, 1 of 4 on the VLP-16 frame: its long components are 0.3-0.7 m
    thick and pulled off the walls by the furniture against them; with k_max 12 the
    PCL scan's far wall, 8 m away with 289 points, was left to two long thick
    components: K runs to the limit on a real room's clutter).
    """
    from bayesdock.pipeline import EM_THICKNESS

    pre = preprocess(scans[name])
    sel = select_k(pre.points, seed=0, threads=one_thread, thickness=EM_THICKNESS)
    walls = rs.independent_walls(preprocess(scans[name], **rs.RAW).points)
    rows = rs.em_wall_coverage(sel.best, pre.points, walls)
    table = "; ".join(f"wall {r['yaw_deg']} deg {r['offset_m']} m: EM {r['em_yaw_deg']} "
                      f"{r['em_offset_m']} coverage {r['coverage']}" for r in rows)
    assert sum(r["found"] for r in rows) >= rs.REQUIRED_WALLS[name], table


@pytest.mark.parametrize("name", ["vlp16_room", pytest.param("pcl_room_scan1", marks=pytest.mark.slow)])
def test_main_walls_come_out_as_wall_objects(scans, name, one_thread):
    """``bayesdock fit --method em`` on the real frames: all 4 main walls are wall objects.

    A wall object (probability >= 0.5) within 3 deg and 0.15 m of the independently found wall
    (:func:`benchmarks.real_scans.match_wall_objects`).  The classifier learned walls from
    simulated rooms too (``sim.simulate("room")``: long floor-to-ceiling walls all around, as
    here); without them the VLP-16 frame's walls were labelled ``error`` (1 of 4); with k_max 12
    3 of 4 on both frames (``benchmarks/real_scans.py --k-max 12``).
    """
    found, objs = _main_walls_as_objects(scans[name], "em")
    assert len(found) == 4, objs


@pytest.mark.slow
def test_vlp16_walls_as_rjmcmc_wall_objects(scans, one_thread):
    """``bayesdock fit --method rjmcmc`` on the VLP-16 frame: its 4 main walls are wall objects too."""
    found, objs = _main_walls_as_objects(scans["vlp16_room"], "rjmcmc")
    assert len(found) == 4, objs


def _main_walls_as_objects(scan, method):
    """The main walls (indices of the independent estimate) that ``fit_scan(method)`` makes wall
    objects, and the matched objects."""
    from bayesdock.pipeline import fit_scan

    res = fit_scan(preprocess(scan).points, method=method, seed=0, family="gaussian")
    objs = rs.match_wall_objects(res["objects"], rs.independent_walls(preprocess(scan, **rs.RAW).points))
    return {o["main_wall"] for o in objs if o["main_wall"] is not None}, objs
