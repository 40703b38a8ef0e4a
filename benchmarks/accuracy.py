"""Accuracy of the whole pipeline (classifier, objects, docking) on simulated scenes.

    python benchmarks/accuracy.py [--quick] [--seeds 5000-5059] [--method em] [--cache DIR] [--scene room]

Scenes: ``sim.simulate("random", seed)`` for seeds 5000-5059 (60 scenes;
``--quick``: 5000-5007); ``--scene room``: the 360-degree rooms of
``sim.simulate("room", seed)`` seen by the training's room sensors
(``train_classifier.training_scan``).  The classifier is trained on seeds
1000-1199, jittered named scenes and rooms 1000-1059
(``benchmarks/train_classifier.py``), never on these.
Each scene is fitted as ``bayesdock fit --method METHOD --seed 0`` does
(:func:`bayesdock.pipeline.fit_scan`; for EM the fit can be cached with
``--cache``, the interpretation is always recomputed).

Matching rule: :func:`metrics.match_objects` (``benchmarks/metrics.py``, whose module
docstring states it; the benchmark suite scores objects with the same function): detections
are objects with probability >= 0.5; walls with < 30 returns, boxes < 20 and legs < 8 are
don't-care; matching is one-to-one, so a wall found as two collinear objects is one hit and
one false object.

Per kind: precision, recall, F1.  Yaw errors: matched walls (object yaw vs
true yaw) and the faces of matched boxes (face yaw vs the nearer of the box's
two face orientations), medians in degrees.  Docking (target box, standoff
0.5 m): in scenes with a true box whose docking face has >= 20 returns, the
goal's position and heading error against the simulator's goal of the box
docked at (the matched true box); plus counts of scenes docked, docks at no
true box, and docks in scenes without a box.

Writes ``reports/accuracy.json`` (summary per method and per-scene rows) and
prints a table.  ``--method rjmcmc`` runs the same rows for the RJ sampler
(wired by the pipeline's ``fit_scan``); methods write side by side.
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

import metrics  # noqa: E402  (the matching rule, shared with the benchmark suite)
from train_classifier import em_fit, parse_seeds  # noqa: E402

#: EM methods: name -> EM's thickness family (None: the pipeline's default)
EM_METHODS = {"em": None, "em-free": "free", "em-fixed": "fixed"}
#: RJMCMC methods: name -> the thickness family of the EM fits that start the chains (None: the pipeline's)
RJ_METHODS = {"rjmcmc": None, "rjmcmc-free-starts": "free", "rjmcmc-fixed-starts": "fixed",
              "rjmcmc-collapsed": None, "rjmcmc-jump": None}
#: RJ methods that switch on the collapsed split/merge, re-partition and vertical split
#: (``sample_planes(collapsed=True)``, docs/rjmcmc_plane.md §14)
COLLAPSED_METHODS = {"rjmcmc-collapsed"}
#: RJ methods that switch on the mode jump (``sample_planes(mode_jump=True)``, docs/rjmcmc_plane.md §15)
JUMP_METHODS = {"rjmcmc-jump"}
KINDS = metrics.KINDS


def _prior_k_max() -> int:
    from bayesdock.priors import PlanePriors

    return int(PlanePriors().k_max)


#: counts, hits and detection -> truth of one scene (the rule shared with the suite)
match_scene = metrics.match_objects


def run_method(method: str, seeds, cache, standoff=0.5, chains=4, sweeps=None, scene: str = "random",
               k_max: int | None = None):
    from train_classifier import training_scan

    import bayesdock.pipeline as P
    from bayesdock.priors import PlanePriors

    rows = []
    for s in seeds:
        sc, _ = training_scan(scene, s)
        t0 = time.perf_counter()
        if method in EM_METHODS:  # the fit may come from the cache; the interpretation is redone
            res = em_fit(sc, f"{scene}_{s}", cache, thickness=EM_METHODS[method], k_max=k_max)
            P.interpret_result(res, sc.points, standoff=standoff)
        else:
            if method not in RJ_METHODS:
                raise SystemExit(f"unknown method {method!r} (known: {', '.join([*EM_METHODS, *RJ_METHODS])})")
            res = P.fit_scan(sc.points, method="rjmcmc", seed=0, standoff=standoff, chains=chains, sweeps=sweeps,
                             em_thickness=RJ_METHODS[method], collapsed=method in COLLAPSED_METHODS,
                             mode_jump=method in JUMP_METHODS,
                             priors=None if k_max is None else PlanePriors(k_max=int(k_max)))
        sec = time.perf_counter() - t0
        counts, pairs, det_to_truth = match_scene(sc, res["objects"])
        wall_err, face_err = [], []
        for i, t_i in pairs:
            o, t = res["objects"][i], sc.truth[t_i]
            if o["kind"] == "wall":
                wall_err.append(math.degrees(metrics.object_yaw_error(o["yaw"], t["yaw"], "wall")))
            elif o["kind"] == "box":
                for f in o.get("faces") or []:
                    face_err.append(math.degrees(metrics.object_yaw_error(f["yaw"], t["yaw"], "box")))
        boxes = [t for t in sc.truth if t["kind"] == "box"]
        dockable = [t for t in boxes if t["faces"][t["dock_face"]]["n_points"] >= metrics.OBJ_MIN_POINTS["box"]]
        d = res["dock"]
        row = {"seed": s, "seconds": sec, "k": res["k"]["map"], "n_points": int(sc.n_points),
               "counts": counts, "wall_yaw_err_deg": wall_err, "box_face_yaw_err_deg": face_err,
               "n_boxes": len(boxes), "dockable": len(dockable), "dock_found": bool(d["found"]),
               "dock_reason": d.get("reason")}
        if d["found"]:
            t_i = det_to_truth.get(d["object"])
            if t_i is not None and sc.truth[t_i]["kind"] == "box":
                g, tg = d["goal"], sc.truth[t_i]["goal"]
                from bayesdock.dock import wrap_angle

                row["goal_pos_err_m"] = float(math.hypot(g["x"] - tg["x"], g["y"] - tg["y"]))
                row["goal_yaw_err_deg"] = float(abs(math.degrees(wrap_angle(g["yaw"] - tg["yaw"]))))
                row["dock_truth"] = int(t_i)
                row["dock_face_points"] = int(sc.truth[t_i]["faces"][sc.truth[t_i]["dock_face"]]["n_points"])
            else:
                row["dock_truth"] = None
        rows.append(row)
        print(f"  {method} seed {s}: k={row['k']} {sec:.1f}s " + " ".join(
            f"{k}:{c['tp']}/{c['fp']}/{c['fn']}" for k, c in counts.items()) +
            (f" goal {row.get('goal_pos_err_m', float('nan')) * 100:.1f} cm" if d["found"] else ""), flush=True)
    return rows


def summarise(rows):
    out = {"n_scenes": len(rows), "seeds": [r["seed"] for r in rows], "per_kind": {}}
    for k in KINDS:
        tp = sum(r["counts"][k]["tp"] for r in rows)
        fp = sum(r["counts"][k]["fp"] for r in rows)
        fn = sum(r["counts"][k]["fn"] for r in rows)
        prec = tp / (tp + fp) if tp + fp else float("nan")
        rec = tp / (tp + fn) if tp + fn else float("nan")
        f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else float("nan")
        out["per_kind"][k] = {"tp": tp, "fp": fp, "fn": fn, "precision": prec, "recall": rec, "f1": f1}
    we = [e for r in rows for e in r["wall_yaw_err_deg"]]
    fe = [e for r in rows for e in r["box_face_yaw_err_deg"]]
    out["wall_yaw_err_deg"] = {"median": float(np.median(we)) if we else None,
                               "p90": float(np.percentile(we, 90)) if we else None, "n": len(we)}
    out["box_face_yaw_err_deg"] = {"median": float(np.median(fe)) if fe else None,
                                   "p90": float(np.percentile(fe, 90)) if fe else None, "n": len(fe)}
    ge = [r["goal_pos_err_m"] for r in rows if "goal_pos_err_m" in r and r["dockable"]]
    he = [r["goal_yaw_err_deg"] for r in rows if "goal_yaw_err_deg" in r and r["dockable"]]
    out["dock"] = {
        "scenes_with_dockable_box": sum(1 for r in rows if r["dockable"]),
        "docked_at_true_box": len(ge),
        "docked_at_no_true_box": sum(1 for r in rows if r["dock_found"] and r.get("dock_truth") is None),
        "docked_without_box_in_scene": sum(1 for r in rows if r["dock_found"] and r["n_boxes"] == 0),
        "goal_pos_err_m": {"median": float(np.median(ge)) if ge else None,
                           "p90": float(np.percentile(ge, 90)) if ge else None, "n": len(ge)},
        "goal_yaw_err_deg": {"median": float(np.median(he)) if he else None,
                             "p90": float(np.percentile(he, 90)) if he else None, "n": len(he)},
    }
    out["seconds_mean"] = float(np.mean([r["seconds"] for r in rows])) if rows else None
    return out


def table(summ: dict) -> str:
    t = metrics.ColumnTable(summ)
    row, fmt = t.row, metrics.fmt
    t.kind_rows()
    row("wall yaw err median (deg)", lambda s: fmt(s["wall_yaw_err_deg"]["median"]))
    row("box face yaw err med (deg)", lambda s: fmt(s["box_face_yaw_err_deg"]["median"]))
    row("dock: scenes w/ box", lambda s: str(s["dock"]["scenes_with_dockable_box"]))
    row("dock: at a true box", lambda s: str(s["dock"]["docked_at_true_box"]))
    row("dock: at no true box", lambda s: str(s["dock"]["docked_at_no_true_box"]))
    row("dock: no box in scene", lambda s: str(s["dock"]["docked_without_box_in_scene"]))
    row("goal pos err median (cm)", lambda s: fmt(None if s["dock"]["goal_pos_err_m"]["median"] is None
                                                 else 100 * s["dock"]["goal_pos_err_m"]["median"], "{:.2f}"))
    row("goal pos err p90 (cm)", lambda s: fmt(None if s["dock"]["goal_pos_err_m"]["p90"] is None
                                              else 100 * s["dock"]["goal_pos_err_m"]["p90"], "{:.2f}"))
    row("goal heading err med (deg)", lambda s: fmt(s["dock"]["goal_yaw_err_deg"]["median"], "{:.2f}"))
    row("seconds per scene", lambda s: fmt(s["seconds_mean"], "{:.1f}"))
    return t.text()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="5000-5059")
    ap.add_argument("--quick", action="store_true", help="8 scenes (seeds 5000-5007)")
    ap.add_argument("--method", default="em",
                    help="em, em-free, em-fixed (EM with that thickness family), rjmcmc, rjmcmc-free-starts, "
                         "rjmcmc-fixed-starts (the chains started from EM fits of that family), rjmcmc-collapsed "
                         "(with the collapsed moves of docs/rjmcmc_plane.md §14), "
                         "rjmcmc-jump (with the mode jump of §15), "
                         "comma-separated")
    ap.add_argument("--cache", default=None, help="folder for cached EM fits")
    ap.add_argument("--scene", choices=("random", "room"), default="random",
                    help="random: sim.simulate('random', seed); room: 360-degree rooms (the training's sensors)")
    ap.add_argument("--chains", type=int, default=4, help="rjmcmc chains")
    ap.add_argument("--sweeps", type=int, default=None, help="rjmcmc sweeps (default: the sampler's)")
    ap.add_argument("--k-max", type=int, default=None, help="largest K (default PlanePriors().k_max)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "accuracy.json"))
    a = ap.parse_args(argv)
    seeds = parse_seeds("5000-5007" if a.quick else a.seeds)
    if any(1000 <= s < 5000 for s in seeds):
        print("warning: seeds 1000-4999 are the classifier's training range", file=sys.stderr)
    cache = Path(a.cache) if a.cache else None
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
    out_path = Path(a.out)
    report = json.loads(out_path.read_text()) if out_path.exists() else {}
    report.setdefault("schema", "bayesdock.accuracy/1")
    report["matching_rule"] = {"min_probability": metrics.OBJ_MIN_PROB, "min_points": metrics.OBJ_MIN_POINTS,
                               "match_dist_m": metrics.OBJ_MATCH_DIST, "match_yaw_deg": metrics.OBJ_MATCH_YAW_DEG,
                               "doc": "benchmarks/metrics.py module docstring (match_objects)"}
    report.setdefault("methods", {})
    for m in a.method.split(","):
        rows = run_method(m.strip(), seeds, cache, chains=a.chains, sweeps=a.sweeps, scene=a.scene, k_max=a.k_max)
        report["methods"][m if a.scene == "random" else f"{m} ({a.scene})"] = {"summary": summarise(rows), "rows": rows,
                                "settings": {"fit_seed": 0, "chains": 1 if m in EM_METHODS else a.chains,
                                             "sweeps": a.sweeps, "k_max": a.k_max or _prior_k_max(),
                                             "cached_fits": bool(cache) and m in EM_METHODS}}
    from bayesdock.result import write_json

    write_json(out_path, report)
    print(table({m: v["summary"] for m, v in report["methods"].items()}))
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
