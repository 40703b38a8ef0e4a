"""The patch family on the two real LIDAR frames: the measure used, k's posterior, the time, the walls.

    python benchmarks/patch_real_scans.py [--max-points 20000] [--chains 4] [--sweeps 2000]
                                          [--methods rjmcmc,em] [--scans vlp16_room,pcl_room_scan1]

Each scan is loaded and preprocessed as ``bayesdock fit SCAN`` does for the patch family
(``preprocess(scan, lattice_aware=True)``: floor and ceiling removed, column decimation where the
scan has a channel lattice, the point budget ``--max-points``), then fitted with
:func:`bayesdock.pipeline.fit_scan` (``family="patch"``) by each method.

Reported per scan and method: the measure (``lattice`` or ``continuous``: ``diagnostics.measure``),
the points fitted, k's posterior (EM: its K), R-hat and ESS of k and of the log likelihood, the
time (``diagnostics.seconds``) and, for each of the room's main walls found independently of any
fit (:func:`benchmarks.real_scans.independent_walls`), the patch components that lie on it (yaw
within 3 deg, centre within 0.15 m of its line) and hold at least 5 % of its points, and the share
of its points those hold.  A main wall comes out *as one component* when one patch holds at least
70 % of its points, *as its visible runs* when several do between them and no two of them overlap
along the wall by more than 0.3 m (a wall cut by a doorway or by an occluder in front is seen in
runs).  Also what the planner made of each frame (``dock``: the box docked at, its size, range and
probability, or the refusal's reason).  Writes ``reports/patch_real_scans.json``.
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
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: a patch on a wall holds at least this share of the wall's points to count as one of its pieces
PIECE_MIN = 0.05
#: one patch holding this share of a wall's points: the wall is one component
ONE_MIN = 0.70
#: pieces of one wall overlapping along it by more than this are duplicates, not visible runs (m)
RUN_OVERLAP = 0.3


def wall_pieces(res, points, walls):
    """For each wall: the patches on it, their shares of its points, and the verdict."""
    from bayesdock.pipeline import component_labels
    from benchmarks.real_scans import OFFSET_TOL, SEG_HALF_WIDTH, YAW_TOL_DEG

    labels = component_labels(points, res)
    comps = res["components"]
    rows = []
    for w in walls:
        m = np.abs(points[:, :2] @ w["normal"] - w["signed_offset"]) <= SEG_HALF_WIDTH
        n = int(m.sum())
        on = []
        for j, c in enumerate(comps):
            dyaw = abs((float(c["yaw"]) - w["yaw"] + math.pi / 2) % math.pi - math.pi / 2)
            dist = float(np.asarray(c["mean"][:2]) @ w["normal"] - w["signed_offset"])
            share = float(np.count_nonzero(labels[m] == j)) / max(n, 1)
            if math.degrees(dyaw) <= YAW_TOL_DEG and abs(dist) <= OFFSET_TOL and share >= PIECE_MIN:
                d = np.array([math.cos(w["yaw"]), math.sin(w["yaw"])])
                mid = float(np.asarray(c["mean"][:2]) @ d)
                lo, hi = c["extent"]["along"]
                on.append({"component": j, "share": round(share, 3), "length_m": round(hi - lo, 2),
                           "along_m": [round(mid + lo, 2), round(mid + hi, 2)]})
        on.sort(key=lambda r: r["along_m"][0])
        overlap = max((a["along_m"][1] - b["along_m"][0] for a, b in zip(on, on[1:])), default=0.0)
        held = float(sum(r["share"] for r in on))
        if any(r["share"] >= ONE_MIN for r in on) and len(on) == 1:
            verdict = "one component"
        elif len(on) > 1 and held >= ONE_MIN and overlap <= RUN_OVERLAP:
            verdict = "visible runs"
        else:
            verdict = "not one surface"
        rows.append({"yaw_deg": round(math.degrees(w["yaw"]), 2), "offset_m": round(w["offset"], 3),
                     "n_points": n, "pieces": on, "share_held": round(held, 3),
                     "max_overlap_m": round(overlap, 2), "verdict": verdict})
    return rows


def run(name, path, method, max_points, chains, sweeps, seed=0):
    from bayesdock.pipeline import fit_scan
    from bayesdock.scan import load_scan, preprocess
    from benchmarks.real_scans import RAW, independent_walls

    t0 = time.perf_counter()
    scan = load_scan(path)
    pre = preprocess(scan, lattice_aware=True, max_points=max_points)
    t_pre = time.perf_counter() - t0
    kw = dict(method=method, seed=seed, family="patch", progress=False, preprocess_info=pre.diagnostics)
    if method == "rjmcmc":
        kw.update(chains=chains, sweeps=sweeps)
    res = fit_scan(pre.points, **kw)
    d = res["diagnostics"]
    walls = independent_walls(preprocess(scan, **RAW).points)
    rows = wall_pieces(res, pre.points, walls)
    return {"scan": name, "method": method, "measure": d.get("measure"), "raw_points": int(scan.points.shape[0]),
            "points": int(pre.points.shape[0]), "column_decimation": pre.diagnostics.get("column_decimation"),
            "k_map": res["k"]["map"], "k_posterior": res["k"]["posterior"],
            "rhat_k": d.get("rhat_k"), "ess_k": d.get("ess_k"), "rhat_log_lik": d.get("rhat_log_lik"),
            "ess_log_lik": d.get("ess_log_lik"), "k_chain_modes": d.get("k_chain_modes"),
            "seconds": float(d["seconds"]), "preprocess_seconds": round(t_pre, 2),
            "timings": d.get("timings"), "walls": rows,
            # EM's re-runs after clustering errors (bayesdock.feedback): tried, and kept at a lower BIC
            "feedback": {"tried": len(d.get("feedback") or []),
                         "kept": sum(bool(t.get("kept")) for t in d.get("feedback") or [])},
            "objects": [{"kind": o["kind"], "probability": round(o["probability"], 3),
                         "extent": [round(v, 2) for v in o.get("extent") or []],
                         "range": round(math.hypot(*o["center"][:2]), 2)} for o in res["objects"]],
            "dock": _dock_summary(res)}


def _dock_summary(res) -> dict:
    """What the planner made of the frame: the target docked at (kind, size, range, probability) or why not."""
    d = res["dock"]
    out = {"found": bool(d["found"]), "reason": d.get("reason"), "rule": d.get("rule")}
    if d["found"]:
        o = res["objects"][d["object"]]
        g = d["goal"]
        out.update(probability=round(float(d["probability"]), 3), kind=o["kind"],
                   extent=[round(v, 2) for v in o.get("extent") or []],
                   face_width=round(float((d.get("face") or {}).get("width") or 0.0), 2),
                   face_range=round(math.hypot(*(d.get("face") or {}).get("center", g and [g["x"], g["y"]])[:2]), 2))
    return out


def main(argv=None) -> int:
    from benchmarks.real_scans import SCANS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", default=",".join(SCANS))
    ap.add_argument("--methods", default="rjmcmc,em")
    ap.add_argument("--max-points", type=int, default=20000, help="the point budget (bayesdock fit's: 20000)")
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--sweeps", type=int, default=2000)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = []
    t0 = time.perf_counter()
    for name in [s.strip() for s in a.scans.split(",") if s.strip()]:
        if name not in SCANS:
            ap.error(f"unknown scan {name!r}; known: {', '.join(SCANS)}")
        for method in [m.strip() for m in a.methods.split(",") if m.strip()]:
            r = run(name, SCANS[name], method, a.max_points, a.chains, a.sweeps)
            out.append(r)
            verdicts = ", ".join(w["verdict"] for w in r["walls"])
            print(f"{name} {method}: {r['measure']}, {r['points']} points, k {r['k_map']} "
                  f"{r['k_posterior']}, {r['seconds']:.0f} s; walls: {verdicts}", file=sys.stderr, flush=True)
    doc = {"max_points": a.max_points, "chains": a.chains, "sweeps": a.sweeps, "runs": out,
           "seconds": time.perf_counter() - t0,
           "rule": {"piece_min_share": PIECE_MIN, "one_component_share": ONE_MIN, "run_overlap_m": RUN_OVERLAP}}
    from bayesdock.result import write_json

    path = Path(a.json or ROOT / "reports" / "patch_real_scans.json")
    write_json(path, doc)
    print(json.dumps([{k: r[k] for k in ("scan", "method", "measure", "points", "k_map", "seconds")} for r in out],
                     indent=1))
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
