"""The docking loop's warm start (``fit_scan(previous=...)``): a second scan costs less EM work than a
cold fit of the same scan (counted, not timed) and plans the same dock."""

import math

import numpy as np
import pytest

from bayesdock.motion import approach
from bayesdock.pipeline import WARM_BURN_SHARE, fit_scan
from bayesdock.scan import Scan, preprocess
from bayesdock.sensor import Sensor
from samplers.families.patch import select as patch_select
from sim.closed_loop import execute, move_components, move_goal
from sim.layouts import make_scene
from sim.lidar import LidarConfig
from sim.lidar import scan as lidar_scan

START = (0.0, 0.0, math.pi / 2)
SENSOR = LidarConfig(hres_deg=0.7)  # about 1,000 returns of box-wall


def _prepared(pose, family):
    sc = lidar_scan(make_scene("box-wall", 3), pose=pose, config=SENSOR, rng=np.random.default_rng(3))
    return preprocess(Scan(sc.points), lattice_aware=family == "patch")


def _loop(family):
    """The first scan fitted cold; the second, from the pose its command reached, with and without previous."""
    pre1 = _prepared(START, family)
    first = fit_scan(pre1.points, method="em", family=family, seed=0, preprocess_info=pre1.diagnostics)
    assert first["dock"]["found"]
    cmd = approach(first["dock"]["goal"])["command"]
    pre2 = _prepared(execute(START, cmd, np.random.default_rng(0)), family)
    kw = dict(method="em", family=family, seed=1, preprocess_info=pre2.diagnostics)
    warm = fit_scan(pre2.points, previous=move_components(first["components"], cmd),
                    prefer_goal=move_goal(first["dock"]["goal"], cmd), **kw)
    cold = fit_scan(pre2.points, **kw)
    return pre2, first, warm, cold


def _same_dock(warm, cold):
    assert warm["dock"]["found"] and cold["dock"]["found"]
    gw, gc = warm["dock"]["goal"], cold["dock"]["goal"]
    assert math.hypot(gw["x"] - gc["x"], gw["y"] - gc["y"]) < 0.01
    assert abs(gw["yaw"] - gc["yaw"]) < math.radians(0.5)


@pytest.fixture(scope="module")
def patch_loop():
    return _loop("patch")


def test_a_patch_loop_scan_with_previous_tries_fewer_k_and_docks_the_same(patch_loop):
    _, first, warm, cold = patch_loop
    ws = warm["diagnostics"]["em"]["warm_start"]
    assert ws["from_k"] == first["k"]["map"] and ws["gaussian_starts"] == 0
    assert ws["k_tried"] == sorted(int(k) for k in warm["diagnostics"]["em"]["scores"])
    assert len(ws["k_tried"]) < len(cold["diagnostics"]["em"]["scores"])
    assert "warm_start" not in cold["diagnostics"]["em"]
    assert warm["k"]["map"] == cold["k"]["map"]
    _same_dock(warm, cold)


def test_the_warm_search_counts_fewer_starts_and_iterations_than_the_cold_one(patch_loop):
    pre2, first, _, _ = patch_loop
    prob = patch_select.make_problem(pre2.points, Sensor.from_dict(pre2.diagnostics["sensor"]))
    cold = patch_select.select_k(prob, seed=1)
    cmd = approach(first["dock"]["goal"])["command"]
    start = patch_select.start_from_components(move_components(first["components"], cmd), prob.priors)
    near = patch_select.select_near(prob, start)
    wc, ww = patch_select.em_work(cold), patch_select.em_work(near)
    assert wc["gaussian_starts"] > 0 and ww["gaussian_starts"] == 0
    assert ww["starts"] < wc["starts"] and 2 * ww["iterations"] < wc["iterations"]
    assert near.best_k == cold.best_k
    assert near.best.log_post == pytest.approx(cold.best.log_post, abs=5.0)


def test_a_gaussian_loop_scan_with_previous_tries_fewer_k_and_starts_and_docks_the_same():
    _, first, warm, cold = _loop("gaussian")
    ws = warm["diagnostics"]["em"]["warm_start"]
    assert ws["from_k"] == len(first["components"]) and ws["n_init"] < cold["diagnostics"]["em"]["n_init"]
    assert len(ws["k_tried"]) < len(cold["diagnostics"]["em"]["scores"])
    _same_dock(warm, cold)  # k may differ: this family's k counts pieces of surfaces


def test_rjmcmc_with_previous_burns_in_less_and_keeps_as_many_draws(patch_loop):
    pre2, first, _, _ = patch_loop
    cmd = approach(first["dock"]["goal"])["command"]
    res = fit_scan(pre2.points, method="rjmcmc", chains=2, sweeps=80, seed=2, preprocess_info=pre2.diagnostics,
                   previous=move_components(first["components"], cmd))
    d = res["diagnostics"]
    burn = int(20 * WARM_BURN_SHARE)
    assert d["burn"] == burn and d["sweeps"] == 80 - (20 - burn)
    assert "warm_start" in d["em"]


def test_the_warm_search_drops_the_last_scans_patches_that_went_out_of_view(patch_loop):
    """Patches carried from the last scan to where this scan has no returns (behind the sensor) hold
    nothing after EM: the warm search drops them at once and finds the cold search's K."""
    pre2, first, _, _ = patch_loop
    prob = patch_select.make_problem(pre2.points, Sensor.from_dict(pre2.diagnostics["sensor"]))
    cmd = approach(first["dock"]["goal"])["command"]
    moved = move_components(first["components"], cmd)
    behind = [dict(moved[0], mean=[x, -3.0, 0.0], yaw=0.0) for x in (-2.0, 0.0, 2.0)]
    near = patch_select.select_near(prob, patch_select.start_from_components(moved + behind, prob.priors))
    k = len(moved)
    assert near.best_k == k and k + 3 in near.scores and sorted(near.scores)[-1] == k + 3
    assert any("empty patches" in str(e.get("start")) for e in near.log)
    assert patch_select.em_work(near)["starts"] <= 5
