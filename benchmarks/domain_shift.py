"""Recognition and docking under domain shift: the training simulator's scenes beside scenes from other ranges.

    python benchmarks/domain_shift.py [--sets train,shifted,decoy] [--seeds-train 5000-5029]
                                      [--seeds-shifted 6030-6059] [--seeds-decoy 6200-6229]
                                      [--method em|rjmcmc] [--cache DIR]
                                      [--target-size auto] [--classifier geometric|learned] [--quick]
                                      [--loops N] [--errors] [--json FILE]

Three sets, all from the project's scene generator, never used to train the classifier:

* ``train`` -- ``sim.simulate("random", seed)``, seeds 5000+: the training scenes' ranges (one
  16-channel +-15 deg 0.5 deg sensor 0.5 m above the floor, 1.5 cm noise; boxes 0.35-0.7 m wide,
  0.35-0.6 m tall; legs 2-3 cm; walls 2-6 m by 1-1.5 m);
* ``shifted`` -- ``sim.simulate("shifted", seed)``: the second parameterisation
  (:data:`sim.lidar.SHIFTED_SENSORS`, :data:`sim.layouts.SHIFTED_RANGES`: 8-32 channels, +-10 to +-25
  deg, 0.2-1 deg steps, 0.3-1 m high, 0.5-3 cm noise, up to 12 % dropouts; boxes 0.2-1.2 m a side,
  legs 1-5 cm, walls 0.8-8 m by 0.6-2.5 m).  Default seeds 6030-6059, which nobody looked at
  while the geometric recognition (:mod:`bayesdock.geometry`) was written; seeds 6000-6029 were
  its development scenes (``--seeds-shifted 6000-6029`` to see them); seeds 6060-6089 are
  run only to check finished work, never to develop it (``--seeds-shifted 6060-6089``);
* ``decoy`` -- ``sim.simulate("decoy", seed)`` (:func:`sim.lidar.decoy_world`): a shifted
  scene whose largest box (by volume) is the target, with a decoy box added in sight whose every side
  differs from every side of the target by more than 0.2 m.  The planner is always told the
  target's size (run name ``em+target decoy``); success is a dock at the target's W-wide face,
  and the set counts the planted decoys seen and the docks at them.  Seeds 6200-6229 were the
  development scenes of the target-size reading (:func:`bayesdock.target.size_consistency`).

Every scene is fitted as ``bayesdock fit SCAN --method METHOD --seed 0`` fits it (preprocessing
included, the patch family); ``--cache`` keeps EM fits (keyed by a digest of the family's and the
preprocessing's sources), the classifier, objects and planner always run afresh.  With
``--target-size auto`` the planner is told the true dimensions of each scene's box with the most returns
(``fit --target-size W,D,H``); the other boxes are then decoys it must not dock at (unless their
dimensions agree within the tolerance), a scene is dockable only where the target's W-wide
face shows >= 20 returns, and success is measured against the goal in front of that face.

Reported per set (``reports/domain_shift.json``):

* object F1 per kind (``benchmarks/metrics.py``'s matching rule), and recall per bin: box size
  (largest side), range (horizontal, of the object's returns), sensor channels;
* docking: scenes with a dockable box (a face with >= 20 returns), dock success (goal within
  5 cm and 3 deg of the true goal in front of *a seen face* of the box docked at -- any seen
  face is a valid dock without a target size), wrong refusals (no dock though a dockable box
  is there), docks at no true box, docks in scenes without a box, docks in scenes where no
  dockable face shows (with a size: the target's W face; a dock there is at a side, at another
  box or at nothing, and is outside the success rate); on ``decoy``, planted decoys
  seen (>= 20 returns) and docks at them; how sure the planner said it was: the share of docks
  at a true box whose goal lies within 2 reported sds (``dock.goal_sd``, sqrt(sd_x^2 + sd_y^2))
  of the true goal (95-98 % for a calibrated normal error) and the median sd;
* with ``--loops N``, the closed loop (``sim.closed_loop.run_closed_loop``, EM, at most 6 scans,
  odometry noise 2 % of each move plus 0.5 deg and 1 cm) on the first N scenes with a dockable
  box: docked within 5 cm and 3 deg of the true goal;
* with ``--errors``, every false detection and every miss of each scene (:func:`error_anatomy`),
  printed under the scene's line and kept in its row: the components behind it, the truth of
  their returns, their class probabilities and the geometry recognition read from them (width,
  height, top seen, bottom gap, range, thickness, how each end was seen, a box side's returns
  past it);
* calibration of the components' box probability: every component with >= 12 points, the
  outcome "most of its points are returns from a box"; Brier score, expected calibration
  error (10 equal-width bins, weighted by count) and the reliability table the benchmark page
  draws.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import metrics  # noqa: E402

from bayesdock.dock import GOAL_TOLERANCE  # noqa: E402
from bayesdock.target import TOLERANCE  # noqa: E402

SETS = {"train": ("random", "5000-5029"), "shifted": ("shifted", "6030-6059"), "decoy": ("decoy", "6200-6229")}
#: the target-size tolerance the benchmark tells the planner (``fit --target-tolerance``'s default)
TARGET_TOL = TOLERANCE
#: dock success: the opennav_docking-like tolerance of the closed loop
DOCK_TOL_M, DOCK_TOL_DEG = GOAL_TOLERANCE[0], math.degrees(GOAL_TOLERANCE[1])  # the planner's aim
#: a box that can be docked at: a face with this many returns
DOCKABLE_POINTS = metrics.OBJ_MIN_POINTS["box"]
#: components scored for calibration
CAL_MIN_POINTS = 12
CAL_BINS = 10
SIZE_BINS = (0.0, 0.4, 0.7, 1.0, math.inf)
RANGE_BINS = (0.0, 1.5, 3.0, 5.0, math.inf)
CHANNEL_BINS = (0, 12, 20, 64)


def parse_seeds(s: str) -> list[int]:
    out = []
    for part in s.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _code_digest() -> str:
    """The fit cache's key: the patch family's sources and the preprocessing's
    (:func:`train_classifier.patch_code_digest`)."""
    from train_classifier import patch_code_digest

    return patch_code_digest()


def _bin(v: float, edges) -> str:
    for lo, hi in zip(edges[:-1], edges[1:]):
        if lo <= v < hi:
            return f"{lo:g}-{hi:g}" if math.isfinite(hi) else f">={lo:g}"
    return "n/a"


def fit_scene(sc, key: str, method: str, cache: Path | None, target_size=None, standoff: float = 0.5,
              classifier: str = "geometric"):
    """(result, preprocessed points) as ``bayesdock fit`` makes them; EM fits come from the cache.

    ``classifier="learned"``: label with the shipped learned patch classifier
    (``bayesdock/data/classifier_patch.json``) instead of the geometric recognition (EM only).
    """
    import bayesdock.pipeline as P
    from bayesdock.result import read_json, to_jsonable, write_json
    from bayesdock.scan import Scan, preprocess

    pre = preprocess(Scan(sc.points), lattice_aware=True)
    X = pre.points
    tkw = {} if target_size is None else {"target_size": target_size}
    if classifier == "learned":
        if method != "em":
            raise SystemExit("--classifier learned is for --method em")
        from bayesdock.classify import load_classifier

        tkw["classifier"] = load_classifier(family="patch")
    if method == "em":
        path = None if cache is None else cache / f"{key}_em_patch_{_code_digest()}.json"
        if path is not None and path.exists():
            res = read_json(path)
        else:
            res = P.fit_scan(X, method="em", seed=0, family="patch", preprocess_info=pre.diagnostics, interpret=False)
            res = json.loads(json.dumps(to_jsonable(res)))
            if path is not None:
                write_json(path, res)
        P.interpret_result(res, X, standoff=standoff, **tkw)
        if classifier != "learned":  # the feedback reads the geometric labels, as bayesdock fit does
            from bayesdock.feedback import refit_after_errors

            res = refit_after_errors(res, X, reinterpret=lambda r: P.interpret_result(r, X, standoff=standoff, **tkw))
    else:
        res = P.fit_scan(X, method="rjmcmc", seed=0, family="patch", preprocess_info=pre.diagnostics,
                         standoff=standoff, **tkw)
    return res, X


def _truth_of_points(sc, X) -> np.ndarray:
    """The simulator's label of each preprocessed point (its raw return)."""
    from scipy.spatial import cKDTree

    d, nn = cKDTree(sc.points).query(X)
    lab = sc.labels[nn].copy()
    lab[d > 1e-6] = -1
    return lab


def _same_size(a, b, tol: float = TARGET_TOL) -> bool:
    """Two true boxes whose dimensions agree within ``tol`` (then either is a right target)."""
    (wa, da, ha), (wb, db, hb) = a["extent"], b["extent"]
    return abs(ha - hb) <= tol and ((abs(wa - wb) <= tol and abs(da - db) <= tol)
                                    or (abs(wa - db) <= tol and abs(da - wb) <= tol))


def _largest_box(sc):
    boxes = [t for t in sc.truth if t["kind"] == "box"]
    return max(boxes, key=lambda t: t["n_points"]) if boxes else None


def _dock_faces(t, front_only: bool = False, min_points: int = DOCKABLE_POINTS):
    """The seen vertical faces of true box ``t`` a dock may aim at (``front_only``: those that fit
    its width W within the target tolerance; :func:`sim.closed_loop.dock_faces`)."""
    from sim.closed_loop import dock_faces

    return dock_faces(t, float(t["extent"][0]) if front_only else None, TARGET_TOL, min_points)


def _face_goals(t, standoff, front_only: bool = False):
    """The true goals in front of every face of ``t`` that returned anything (a dock may aim at any)."""
    from sim.scene import goal_pose

    return [goal_pose(f, standoff) for f in _dock_faces(t, front_only, min_points=1)]


def _nearest_truth(sc, xy) -> dict | None:
    """The true object whose returns lie nearest (horizontally) to ``xy``: kind, extent, distance (m)."""
    best = None
    for t in sc.truth:
        P = sc.points[sc.labels == t["index"], :2]
        if len(P):
            dist = float(np.min(np.linalg.norm(P - np.asarray(xy[:2], float), axis=1)))
            if best is None or dist < best["distance"]:
                best = {"kind": t["kind"], "index": int(t["index"]), "extent": [float(v) for v in t["extent"]],
                        "distance": dist}
    return best


def _target_and_decoy(set_name: str, sc, seed: int, target_auto: bool):
    """(target truth, planted decoy truth): the decoy set names both (:func:`sim.lidar.decoy_world`);
    elsewhere ``--target-size auto`` takes the box with the most returns and there is no planted decoy."""
    if SETS[set_name][0] == "decoy":
        from sim.lidar import decoy_world

        _, _, ti, di = decoy_world(seed)
        return sc.truth[ti], (sc.truth[di] if di is not None else None)
    return (_largest_box(sc) if target_auto else None), None


def scene_row(set_name: str, seed: int, method: str, cache, target_auto: bool, standoff: float = 0.5,
              classifier: str = "geometric", errors: bool = False) -> dict:
    from bayesdock.dock import wrap_angle
    from bayesdock.pipeline import component_labels
    from sim import simulate

    scen = SETS[set_name][0]
    sc = simulate(scen, seed)
    target, decoy = _target_and_decoy(set_name, sc, seed, target_auto)
    tsize = None
    if target is not None:
        w, dpt, h = target["extent"]
        tsize = (float(w), float(dpt), float(h))
    t0 = time.perf_counter()
    res, X = fit_scene(sc, f"{set_name}_{seed}", method, cache, tsize, standoff, classifier)
    sec = time.perf_counter() - t0
    counts, pairs, det_to_truth = metrics.match_objects(sc, res["objects"])
    channels = int(sc.config["channels"]) if isinstance(sc.config, dict) else int(sc.config.channels)
    hit = {t_i for _, t_i in pairs}
    truths = []
    for t_i, t in enumerate(sc.truth):
        if t["kind"] not in metrics.KINDS or t["n_points"] < metrics.OBJ_MIN_POINTS[t["kind"]]:
            continue
        P = sc.points[sc.labels == t_i]
        rng_h = float(np.median(np.hypot(P[:, 0], P[:, 1]))) if len(P) else math.nan
        size = max(t["extent"][:2]) if t["kind"] == "box" else (t["extent"][0] if t["kind"] == "wall" else math.nan)
        truths.append({"index": t_i, "kind": t["kind"], "found": t_i in hit, "size": float(size),
                       "height": float(t["extent"][-1]) if t.get("extent") else math.nan, "range": rng_h,
                       "n_points": int(t["n_points"])})
    # dock
    boxes = [t for t in sc.truth if t["kind"] == "box"]
    dockable = [t for t in boxes if _dock_faces(t)]
    if target is not None:  # with a size only the target's front (a W-wide face) may be docked
        dockable = [t for t in dockable if t is target and _dock_faces(t, front_only=True)]
    d = res["dock"]
    row = {"seed": seed, "seconds": sec, "k": res["k"]["map"], "n_points": int(X.shape[0]), "channels": channels,
           "counts": counts, "truths": truths, "n_boxes": len(boxes), "dockable": len(dockable),
           "dock_found": bool(d["found"]), "dock_reason": d.get("reason"), "dock_rule": d.get("rule"),
           "target_size": tsize}
    if decoy is not None:
        row["decoy_seen"] = bool(decoy["n_points"] >= DOCKABLE_POINTS)
        row["decoy_size"] = [float(v) for v in decoy["extent"]]
    if d["found"]:
        t_i = det_to_truth.get(d["object"])
        row["dock_truth"] = int(t_i) if t_i is not None and sc.truth[t_i]["kind"] == "box" else None
        row["dock_probability"] = float(d["probability"])
        if row["dock_truth"] is not None:
            g = d["goal"]
            errs = [(math.hypot(g["x"] - tg["x"], g["y"] - tg["y"]),
                     abs(math.degrees(wrap_angle(g["yaw"] - tg["yaw"]))))
                    for tg in _face_goals(sc.truth[t_i], standoff, front_only=target is not None)]
            if errs:
                pe, he = min(errs, key=lambda e: e[0] / DOCK_TOL_M + e[1] / DOCK_TOL_DEG)
                row.update(goal_pos_err_m=float(pe), goal_yaw_err_deg=float(he))
                if d.get("p_goal_within") is not None:
                    row["p_goal_within"] = float(d["p_goal_within"])
                sd = d.get("goal_sd") or {}
                if sd.get("x") is not None and sd.get("y") is not None:
                    row["goal_sd_m"] = float(math.hypot(sd["x"], sd["y"]))
            row["docked_target"] = target is None or sc.truth[t_i] is target or _same_size(sc.truth[t_i], target)
            if target is not None and sc.truth[t_i] is not target:
                # another box: how far its sides are from the target's (W, D either way round; H)
                (wa, da_, ha), (wb, db, hb) = sc.truth[t_i]["extent"], target["extent"]
                row["dock_side_differences"] = [float(v) for v in min(
                    ((abs(wa - wb), abs(da_ - db)), (abs(wa - db), abs(da_ - wb))), key=max)] + [float(abs(ha - hb))]
            if decoy is not None:
                row["docked_planted_decoy"] = sc.truth[t_i] is decoy
        else:
            # docked at no true box: what the returns nearest the docked face belong to
            row["dock_at"] = _nearest_truth(sc, (d.get("face") or {}).get("center")
                                            or res["objects"][d["object"]]["center"])
    # calibration of the components' box probability
    lab = _truth_of_points(sc, X)
    z = component_labels(X, res)
    kinds = np.array([t["kind"] for t in sc.truth] + ["none"])
    cal = []
    for j, c in enumerate(res["components"]):
        m = z == j
        if m.sum() < CAL_MIN_POINTS:
            continue
        lj = lab[m]
        kj = np.where(lj >= 0, kinds[np.clip(lj, 0, len(kinds) - 1)], "none")
        cal.append((float(c["label_probs"]["box"]), int(np.mean(kj == "box") > 0.5)))
    row["calibration"] = cal
    if errors:
        row["errors"] = error_anatomy(sc, res, X, det_to_truth, tsize, z=z, truth=lab)
    return row


#: the geometry the error listing gives for each component (``bayesdock.recognition.geometries``)
ERROR_GEOMETRY = ("width", "height", "z_bottom", "z_top", "top_seen", "bottom_gap", "thickness", "range",
                  "cos_incidence", "fill", "through", "ends_seen", "end_status", "side")


def _component_evidence(sc, res, j: int, z, lab, geoms) -> dict:
    """One component behind an error: its returns' truth, class probabilities and geometry."""
    c = res["components"][j]
    ts, tc = np.unique(lab[z == j], return_counts=True)
    truth = {(f"{sc.truth[t]['kind']}{t}" if t >= 0 else "none"): int(n) for t, n in zip(ts, tc, strict=True)}
    out = {"component": j, "n_points": int(np.sum(z == j)), "truth": truth, "label": c.get("label"),
           "label_probs": {k: round(float(v), 3) for k, v in (c.get("label_probs") or {}).items()}}
    g = (geoms or [None] * (j + 1))[j]
    if g:
        for k in ERROR_GEOMETRY:
            v = g.get(k)
            if isinstance(v, float):
                v = round(v, 3)
            elif isinstance(v, (list, tuple)):
                v = [None if s is None else [round(float(x), 2) for x in s] if isinstance(s, (list, tuple)) else s
                     for s in v]
            out[k] = v
    return out


def error_anatomy(sc, res, X, det_to_truth, target_size=None, *, z=None, truth=None) -> list[dict]:
    """Every false detection and every miss of a scene (:func:`metrics.match_objects`' rule), each
    with the components behind it and what recognition read from them (``--errors``).

    A false detection lists the object's components; a miss lists the components (and junk) its
    returns went to.  Each component gives the truth of its returns (``"box3": 40``: 40 returns of
    truth object 3), its class probabilities and its geometry (:data:`ERROR_GEOMETRY`; ``side``:
    past each seen end, a box side's returns on it, through it, and the beams it would meet).
    ``z``, ``truth``: each point's component (:func:`bayesdock.pipeline.component_labels`) and
    true object (:func:`_truth_of_points`), where the caller has them.
    """
    from bayesdock.interpret import component_geometries
    from bayesdock.pipeline import component_labels

    comps = res.get("components") or []
    diag = res.get("diagnostics") or {}
    box_sides = None
    if target_size is not None:  # the box class the run's recognition used
        from bayesdock.target import Target

        box_sides = Target.of("box").with_(size=tuple(target_size)).box_sides
    z = component_labels(X, res) if z is None else z
    lab = _truth_of_points(sc, X) if truth is None else truth
    # z: each point's component, as classify.assign_points gives it
    geoms = component_geometries(X, comps, z, diag, box_sides=box_sides) if comps else None
    used = set(det_to_truth.values())
    errors = []
    for i, o in enumerate(res.get("objects") or []):
        if o.get("kind") not in metrics.KINDS or o.get("probability", 0.0) < metrics.OBJ_MIN_PROB or i in det_to_truth:
            continue
        near = _nearest_truth(sc, o["center"])
        if near is not None and near["kind"] in ("box", "wall") and o.get("yaw") is not None:
            t = sc.truth[near["index"]]
            near["yaw_error_deg"] = round(math.degrees(metrics.object_yaw_error(o["yaw"], t["yaw"], t["kind"])), 1)
        errors.append({"error": "false", "kind": o["kind"], "object": i,
                       "probability": round(float(o["probability"]), 3),
                       "center": [round(float(v), 2) for v in o["center"][:2]], "nearest_truth": near,
                       "components": [_component_evidence(sc, res, j, z, lab, geoms)
                                      for j in o.get("components") or []]})
    for t_i, t in enumerate(sc.truth):
        if t["kind"] not in metrics.KINDS or t["n_points"] < metrics.OBJ_MIN_POINTS[t["kind"]] or t_i in used:
            continue
        js, cnt = np.unique(z[lab == t_i], return_counts=True)
        errors.append({"error": "missed", "kind": t["kind"], "truth": t_i,
                       "extent": [round(float(v), 2) for v in t["extent"]],
                       "n_points": int(t["n_points"]),
                       "junk": int(sum(n for j, n in zip(js, cnt, strict=True) if j < 0)),
                       "components": [_component_evidence(sc, res, int(j), z, lab, geoms)
                                      for j, n in sorted(zip(js, cnt, strict=True), key=lambda v: -v[1]) if j >= 0]})
    return errors


def format_errors(set_name: str, seed: int, errors: list[dict]) -> str:
    """The error listing's lines for one scene."""
    lines = []
    for e in errors:
        if e["error"] == "false":
            nt = e.get("nearest_truth")
            head = (f"    false {e['kind']} (object {e['object']}, p {e['probability']:.2f}); nearest truth "
                    + (f"{nt['kind']} " + " x ".join(f"{v:.2f}" for v in nt["extent"]) + f" at {nt['distance']:.2f} m"
                       + (f", yaw {nt['yaw_error_deg']:.0f} deg off" if "yaw_error_deg" in nt else "")
                       if nt else "none"))
        else:
            head = (f"    missed {e['kind']} {e['truth']} " + " x ".join(f"{v:.2f}" for v in e["extent"])
                    + f" ({e['n_points']} returns, {e['junk']} to junk)")
        lines.append(head)
        for c in e["components"]:
            lp = c["label_probs"]
            geo = " ".join(f"{k}={c[k]}" for k in ("width", "height", "top_seen", "bottom_gap", "range",
                                                     "thickness", "end_status", "side") if k in c)
            lines.append(f"      c{c['component']} {c['n_points']} pts {c['truth']} {c['label']} "
                         + "/".join(f"{k} {v:.2f}" for k, v in lp.items()) + f" | {geo}")
    return f"  {set_name} {seed}:\n" + "\n".join(lines) if lines else ""


#: the closed loop's odometry noise (the issue's: 2 % of each move plus 0.5 deg and 1 cm)
LOOP_NOISE = dict(turn_rel=0.02, turn_abs=math.radians(0.5), dist_rel=0.02, dist_abs=0.01)
LOOP_MAX_SCANS = 6


def loop_row(set_name: str, seed: int, target_auto: bool) -> dict:
    """The closed loop (``sim.closed_loop``, EM) on one scene of a set: docked within 5 cm and 3 deg?"""
    from sim import simulate
    from sim.closed_loop import OdometryNoise, run_closed_loop

    scen = SETS[set_name][0]
    kw = {}
    if target_auto or scen == "decoy":
        sc = simulate(scen, seed)
        t, _ = _target_and_decoy(set_name, sc, seed, True)
        if t is not None:
            kw["fit_kwargs"] = {"target_size": tuple(float(v) for v in t["extent"])}
            kw["target_index"] = int(t["index"])
    t0 = time.perf_counter()
    out = run_closed_loop(scen, seed=seed, method="em", max_scans=LOOP_MAX_SCANS, noise=OdometryNoise(**LOOP_NOISE),
                          **kw)
    return {"seed": seed, "docked": bool(out["docked"]), "has_target": out.get("goal") is not None,
            "scans": out["scans"], "stop_reason": out.get("stop_reason"), "summary": out["summary"],
            "final_distance_error": out.get("final_distance_error"),
            "final_heading_error": out.get("final_heading_error"), "seconds": time.perf_counter() - t0}


def _dock_note(r: dict) -> str:
    """What a dock that is not at the target was at, for the scene's line."""
    if r.get("dock_side_differences"):
        return " (another box: sides differ by " + "/".join(f"{v:.2f}" for v in r["dock_side_differences"]) + " m)"
    at = r.get("dock_at")
    if at:
        return (f" (at no true box: nearest returns {at['distance']:.2f} m away, of a {at['kind']} "
                + " x ".join(f"{v:.2f}" for v in at["extent"]) + " m)")
    return ""


def _f1(tp, fp, fn):
    return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else math.nan


def summarise(rows) -> dict:
    out = {"n_scenes": len(rows), "per_kind": {}}
    for k in metrics.KINDS:
        tp, fp, fn = (sum(r["counts"][k][x] for r in rows) for x in ("tp", "fp", "fn"))
        out["per_kind"][k] = {"tp": tp, "fp": fp, "fn": fn, "f1": _f1(tp, fp, fn)}
    bins = {}
    for r in rows:
        for t in r["truths"]:
            keys = [("range", t["kind"], _bin(t["range"], RANGE_BINS)),
                    ("channels", t["kind"], _bin(r["channels"], CHANNEL_BINS))]
            if t["kind"] == "box":
                keys.append(("size", "box", _bin(t["size"], SIZE_BINS)))
                keys.append(("height", "box", _bin(t["height"], SIZE_BINS)))
            for key in keys:
                b = bins.setdefault("/".join(key), [0, 0])
                b[0] += int(t["found"])
                b[1] += 1
    out["recall_by_bin"] = {k: {"found": v[0], "of": v[1], "recall": v[0] / v[1]} for k, v in sorted(bins.items())}
    g = {}  # F1 per sensor bin (a scene's detections, false ones included, belong to its sensor)
    for r in rows:
        acc = g.setdefault(_bin(r["channels"], CHANNEL_BINS), {k: [0, 0, 0] for k in metrics.KINDS})
        for k in metrics.KINDS:
            for i, x in enumerate(("tp", "fp", "fn")):
                acc[k][i] += r["counts"][k][x]
    out["f1_by_channels"] = {b: {k: _f1(*v[k]) for k in metrics.KINDS} for b, v in sorted(g.items())}
    dock_rows = [r for r in rows if r["dockable"]]
    ok = [r for r in dock_rows if r.get("dock_truth") is not None and r.get("docked_target", True)
          and r.get("goal_pos_err_m", math.inf) <= DOCK_TOL_M and r.get("goal_yaw_err_deg", math.inf) <= DOCK_TOL_DEG]
    ge = [r["goal_pos_err_m"] for r in rows if "goal_pos_err_m" in r]
    sd_rows = [r for r in rows if "goal_pos_err_m" in r and "goal_sd_m" in r]
    he = [r["goal_yaw_err_deg"] for r in rows if "goal_yaw_err_deg" in r]
    pq_rows = [r for r in rows if "goal_pos_err_m" in r and "p_goal_within" in r]
    out["dock"] = {
        "scenes_with_dockable_box": len(dock_rows),
        "success": len(ok), "success_rate": len(ok) / len(dock_rows) if dock_rows else math.nan,
        "wrong_refusals": sum(1 for r in dock_rows if not r["dock_found"]),
        "docked_at_no_true_box": sum(1 for r in rows if r["dock_found"] and r.get("dock_truth") is None),
        "docked_at_decoy": sum(1 for r in rows if r["dock_found"] and r.get("docked_target") is False),
        "docked_without_box_in_scene": sum(1 for r in rows if r["dock_found"] and r["n_boxes"] == 0),
        # docks in scenes where no face that may be docked at shows (with a size: the target's W
        # face): at a side, another box or nothing; these scenes are not in the success rate
        "docked_where_not_dockable": sum(1 for r in rows if r["dock_found"] and not r["dockable"]),
        "planted_decoys_seen": sum(1 for r in rows if r.get("decoy_seen")),
        "docked_at_planted_decoy": sum(1 for r in rows if r.get("docked_planted_decoy")),
        "goal_pos_err_m_median": float(np.median(ge)) if ge else None,
        # how sure the planner says it is: the share of docks at a true box whose goal lies within
        # 2 sqrt(sd_x^2 + sd_y^2) of the nearest true goal; a normal error with those sds lies
        # there 95 % (all along one axis) to 98 % (alike in both) of the time
        "goal_within_2sd": (float(np.mean([r["goal_pos_err_m"] <= 2.0 * r["goal_sd_m"] for r in sd_rows]))
                            if sd_rows else None),
        # the planner's own chance of a goal within the tolerance, against how often it was (docks
        # at a true box): the sd's calibration where it decides
        "p_goal_within_mean": (float(np.mean([r["p_goal_within"] for r in pq_rows])) if pq_rows else None),
        "goal_within_tolerance": (float(np.mean([r["goal_pos_err_m"] <= DOCK_TOL_M and r["goal_yaw_err_deg"]
                                                 <= DOCK_TOL_DEG for r in pq_rows])) if pq_rows else None),
        "goal_sd_m_median": float(np.median([r["goal_sd_m"] for r in sd_rows])) if sd_rows else None,
        "goal_yaw_err_deg_median": float(np.median(he)) if he else None,
        "refusal_reasons": sorted({r["dock_reason"] for r in dock_rows if not r["dock_found"] and r["dock_reason"]}),
    }
    cal = np.array([c for r in rows for c in r["calibration"]], float).reshape(-1, 2)
    out["calibration"] = calibration(cal[:, 0], cal[:, 1])
    out["seconds_mean"] = float(np.mean([r["seconds"] for r in rows])) if rows else None
    return out


def calibration(p: np.ndarray, y: np.ndarray, n_bins: int = CAL_BINS) -> dict:
    """Brier score, expected calibration error and the reliability table of probabilities ``p`` of outcomes ``y``."""
    if p.size == 0:
        return {"n": 0, "brier": None, "ece": None, "table": []}
    idx = np.minimum((p * n_bins).astype(int), n_bins - 1)
    table, ece = [], 0.0
    for b in range(n_bins):
        m = idx == b
        if not m.any():
            continue
        conf, acc = float(p[m].mean()), float(y[m].mean())
        ece += m.sum() / p.size * abs(conf - acc)
        table.append({"lo": b / n_bins, "hi": (b + 1) / n_bins, "n": int(m.sum()), "mean_p": conf, "frequency": acc})
    return {"n": int(p.size), "brier": float(np.mean((p - y) ** 2)), "ece": float(ece), "table": table}


def table(summ: dict) -> str:
    t = metrics.ColumnTable(summ, 30, 20)
    row, fmt, names = t.row, metrics.fmt, list(summ)
    t.kind_rows()
    row("dock: scenes with a box", lambda s: str(s["dock"]["scenes_with_dockable_box"]))
    row("dock: success (5 cm, 3 deg)", lambda s: f"{s['dock']['success']} ({fmt(s['dock']['success_rate'], '{:.2f}')})")
    row("dock: wrong refusals", lambda s: str(s["dock"]["wrong_refusals"]))
    row("dock: at no true box", lambda s: str(s["dock"]["docked_at_no_true_box"]))
    row("dock: at a decoy", lambda s: str(s["dock"]["docked_at_decoy"]))
    row("dock: no box in scene", lambda s: str(s["dock"]["docked_without_box_in_scene"]))
    row("dock: no dockable face shows", lambda s: str(s["dock"]["docked_where_not_dockable"]))
    row("dock: goal within 2 sd (95-98 % if calibrated)",
        lambda s: "-" if s["dock"].get("goal_within_2sd") is None else "{:.2f} (sd {:.1f} cm)".format(
            s["dock"]["goal_within_2sd"], 100 * s["dock"]["goal_sd_m_median"]))
    row("dock: said / seen within 5 cm, 3 deg",
        lambda s: "-" if s["dock"].get("p_goal_within_mean") is None else "{:.2f} / {:.2f}".format(
            s["dock"]["p_goal_within_mean"], s["dock"]["goal_within_tolerance"]))
    row("planted decoys seen / docked at", lambda s: "{planted_decoys_seen} / {docked_at_planted_decoy}".format(
        **s["dock"]) if s["dock"].get("planted_decoys_seen") else "-")
    row("box probability Brier", lambda s: fmt(s["calibration"]["brier"]))
    row("box probability ECE", lambda s: fmt(s["calibration"]["ece"]))
    row("seconds per scene", lambda s: fmt(s["seconds_mean"], "{:.1f}"))
    row("closed loop: docked", lambda s: "{docked} / {n}".format(**s["closed_loop"]) if s.get("closed_loop") else "-")
    keys = sorted({k for s in summ.values() for k in s["recall_by_bin"]})
    def found(b):
        return f"{b['found']}/{b['of']}" if b else "-"

    t.lines.append(f"{'recall by bin':<30}" + "".join(f"{n:>20}" for n in names))
    for k in keys:
        row(f"  {k}", lambda s, k=k: found(s["recall_by_bin"].get(k)))
    return t.text()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", default="train,shifted")
    ap.add_argument("--seeds-train", default=SETS["train"][1])
    ap.add_argument("--seeds-shifted", default=SETS["shifted"][1])
    ap.add_argument("--seeds-decoy", default=SETS["decoy"][1])
    ap.add_argument("--quick", action="store_true", help="8 scenes per set")
    ap.add_argument("--method", default="em", choices=("em", "rjmcmc"))
    ap.add_argument("--cache", default=None, help="folder for cached EM fits")
    ap.add_argument("--target-size", default=None, choices=("auto",),
                    help="auto: tell the planner the true dimensions of each scene's box with the most returns")
    ap.add_argument("--classifier", default="geometric", choices=("geometric", "learned"),
                    help="geometric (the default recognition) or learned (the shipped learned patch classifier; EM)")
    ap.add_argument("--tag", default="", help="appended to the runs' names in the JSON (e.g. the seeds)")
    ap.add_argument("--loops", type=int, default=0,
                    help="also run the closed loop (EM, <= 6 scans) on the first N scenes of each set with a box")
    ap.add_argument("--errors", action="store_true",
                    help="list every false detection and miss with its components' evidence (also in the JSON)")
    ap.add_argument("--json", default=str(ROOT / "reports" / "domain_shift.json"))
    a = ap.parse_args(argv)
    cache = Path(a.cache) if a.cache else None
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
    out_path = Path(a.json)
    report = json.loads(out_path.read_text()) if out_path.exists() else {}
    report.setdefault("schema", "bayesdock.domain_shift/1")
    report.setdefault("runs", {})
    summ = {}
    for set_name in a.sets.split(","):
        seeds = parse_seeds(getattr(a, f"seeds_{set_name}"))
        if a.quick:
            seeds = seeds[:8]
        rows = []
        for s in seeds:
            r = scene_row(set_name, s, a.method, cache, a.target_size == "auto" or SETS[set_name][0] == "decoy",
                          classifier=a.classifier, errors=a.errors)
            rows.append(r)
            c = r["counts"]
            print(f"  {set_name} {s}: k={r['k']} {r['seconds']:.1f}s " + " ".join(
                f"{k}:{c[k]['tp']}/{c[k]['fp']}/{c[k]['fn']}" for k in metrics.KINDS) +
                (f" dock {r.get('goal_pos_err_m', math.nan) * 100:.1f} cm {r.get('goal_yaw_err_deg', math.nan):.1f} deg"
                 if r["dock_found"] else f" no dock ({r['dock_reason']})") + _dock_note(r), flush=True)
            if r.get("errors"):
                print(format_errors(set_name, s, r["errors"]), flush=True)
        told = a.target_size or SETS[set_name][0] == "decoy"
        name = (f"{a.method}{'+target' if told else ''}{'+learned' if a.classifier == 'learned' else ''} "
                f"{set_name}{(' ' + a.tag) if a.tag else ''}")
        summ[name] = summarise(rows)
        if a.loops:
            loops = []
            for r in rows:
                if len(loops) >= a.loops:
                    break
                if not r["dockable"]:
                    continue
                lr = loop_row(set_name, r["seed"], a.target_size == "auto")
                loops.append(lr)
                print(f"  loop {set_name} {r['seed']}: {lr['summary']}", flush=True)
            docked = sum(lr["docked"] for lr in loops)
            summ[name]["closed_loop"] = {"n": len(loops), "docked": docked,
                                         "rate": docked / len(loops) if loops else None,
                                         "scans_median": (float(np.median([lr["scans"] for lr in loops]))
                                                          if loops else None),
                                         "max_scans": LOOP_MAX_SCANS, "noise": LOOP_NOISE}
            rows_loops = loops
        else:
            rows_loops = None
        report["runs"][name] = {"summary": summ[name], "rows": rows, "loops": rows_loops,
                                "settings": {"method": a.method, "set": set_name, "seeds": seeds,
                                             "target_size": a.target_size, "classifier": a.classifier}}
    from bayesdock.result import write_json

    write_json(out_path, report)
    print(table(summ))
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
