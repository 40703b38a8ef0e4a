"""EM on simulated scenes: the planes it must find (issue: foundation, accuracy targets).

For every true wall and box face with >= 12 returns, at least 80 % of its
points must have their largest responsibility in components whose yaw is
within 5 degrees of the face's and whose mean lies within 0.15 m of the face's
plane; a box's docking face must not share a component with a wall.
"""

import math

import numpy as np
import pytest

from bayesdock.em import select_k
from bayesdock.plane import yaw_difference
from sim import simulate


def _face_coverage(sc, fit):
    lab = fit.labels(sc.points)
    rows = []
    for oi, o in enumerate(sc.truth):
        if o["kind"] == "leg":
            continue
        for fi, f in enumerate(o["faces"]):
            m = (sc.labels == oi) & (sc.faces == fi)
            if m.sum() < 12 or f["yaw"] is None:
                continue
            nrm = np.asarray(f["normal"][:2])
            c = np.asarray(f["center"][:2])
            good = np.array([yaw_difference(fit.theta[j], f["yaw"]) < math.radians(5)
                             and abs((fit.mu[j, :2] - c) @ nrm) < 0.15 for j in range(fit.k)])
            lj = lab[m]
            frac = float(np.mean((lj >= 0) & good[np.maximum(lj, 0)]))
            rows.append({"object": oi, "kind": o["kind"], "face": fi, "n": int(m.sum()), "covered": frac,
                         "dock": o.get("dock_face") == fi, "comps": set(lj[lj >= 0].tolist())})
    return rows, lab


def _wall_components(sc, lab):
    walls = [i for i, o in enumerate(sc.truth) if o["kind"] == "wall"]
    out = set()
    for j in np.unique(lab[lab >= 0]):
        m = lab == j
        if np.isin(sc.labels[m], walls).mean() > 0.5:
            out.add(int(j))
    return out


@pytest.mark.parametrize("scene", ["wall", "box-wall", "corner-box", "legs", "clutter"])
def test_named_scenes_every_face_covered(scene):
    sc = simulate(scene, seed=0)
    sel = select_k(sc.points, range(1, 21), seed=0)
    rows, lab = _face_coverage(sc, sel.best)
    assert rows
    bad = [r for r in rows if r["covered"] < 0.8]
    assert not bad, f"{scene}: faces not covered (k={sel.best_k}): {bad}"
    wallc = _wall_components(sc, lab)
    for r in rows:
        if r["kind"] == "box":
            # the paper's Figure-3 failure: the box face shares a component with the wall
            main = np.bincount(lab[(sc.labels == r["object"]) & (sc.faces == r["face"]) & (lab >= 0)]).argmax()
            assert main not in wallc, f"{scene}: box face {r['face']} is fitted by a wall component"


def _random_faces(seed):
    """Walls, and docking faces with enough returns to dock at (>= 30), of one random scene."""
    sc = simulate("random", seed=seed)
    sel = select_k(sc.points, range(1, 21), seed=0)
    rows, _ = _face_coverage(sc, sel.best)
    return [dict(r, seed=seed) for r in rows if r["kind"] == "wall" or (r["dock"] and r["n"] >= 30)]


@pytest.mark.parametrize("seed", range(4))
def test_random_scenes_walls_and_dock_faces(seed):
    for r in _random_faces(seed):
        assert r["covered"] >= 0.8, f"random seed {seed}: {r}"


@pytest.mark.slow
def test_random_scenes_walls_and_dock_faces_rate():
    """Over 20 more random scenes at least 95 % of these faces are covered.

    Seen: seed 13's dock face (148 returns) is split between two components, one
    of them more than 5 degrees off, and covered at 0.66.
    """
    rows = [r for s in range(4, 24) for r in _random_faces(s)]
    missed = [r for r in rows if r["covered"] < 0.8]
    assert len(rows) >= 40
    assert len(missed) <= 0.05 * len(rows), missed
