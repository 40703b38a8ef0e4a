"""EM on the two real LIDAR scans, checked against walls found independently.

Run: ``python benchmarks/real_scans.py [--max-points N] [--threads T] [--variants ...]``;
writes ``reports/real_scans.json`` (the walls table, timings, EM components).

For each scan: load, :func:`bayesdock.scan.preprocess`, :func:`bayesdock.em.select_k`,
under each *variant* of the preprocessing (``--variants``, default all three):

``defaults``
    ``preprocess`` as the CLI calls it (self-returns dropped, 2 cm voxel,
    20 000-point budget).
``previous_defaults``
    the defaults before the 2 cm voxel and the self-return filter
    (``remove_self=False, voxel=None``): the "before" of the change (with the
    budget's voxel search as fixed since: the smallest voxel that fits, 2.7 cm
    for the PCL scan where the old search stopped at its first guess, 4.1 cm).
``no_near_field``
    the defaults, then every return within 1 m horizontally of the sensor
    dropped: an ablation, not a pipeline setting (it would hide a docking
    target).  It tests whether the near field is what keeps EM from the walls.

For the ``defaults`` variant the scan is also fitted as ``bayesdock fit SCAN --method em``
does (:func:`bayesdock.pipeline.fit_scan`: EM, then the classifier and the objects),
and the result's *wall objects* (``probability >= 0.5``) are listed with their yaw and
offset (distance from the sensor of the line through the object's centre along its
yaw); a main wall is *found as a wall object* when one lies within 3 deg and 0.15 m
of it (:func:`match_wall_objects`).

Each wall row also lists the components holding most of its points with their
yaw error, the distance of their mean from the wall's line, their length
(``sqrt(12 a)``) and thickness (``sqrt(t)``, or ``sqrt(gamma a)`` in the paper's
family): why a wall was not found.  ``--k-max`` sets the largest K tried (both fits; default the priors' k_max).

**How the main walls are found independently of EM** (:func:`independent_walls`),
on the same preprocessed points, using only their x-y positions, reduced to a
2-D histogram: the occupied 5 cm x-y cells (so the density near the sensor does not
dominate):

1. *Room orientation* (Manhattan assumption): for every yaw on a 0.25 deg grid
   in [0, 90) (then 0.02 deg around the best), the points are projected on the
   two perpendicular directions and histogrammed in 5 cm bins; the yaw whose
   histograms are most peaked (largest sum of squared bin counts) wins.  Long
   straight walls make tall narrow peaks; clutter does not.
2. *Extreme-percentile structure*: along each of the two normals, the main
   walls are the outermost strong peaks of that histogram on either side of
   the sensor (a peak is strong when it holds at least 30 % of the tallest
   peak on its side, 1 % of the cells and 20 cells).  Stray returns through windows or
   doors beyond the walls make only weak peaks and are passed over.
3. *Robust line fit*: the cells within 0.15 m of each peak are fitted with a
   total-least-squares line (PCA of x-y), trimmed three times at 3 sigma
   (at least 3 cm): the wall's yaw (direction in [0, pi)) and its *offset*
   (distance of the line from the sensor at the origin).
4. *Segmentation*: a wall's points are the fitted points within 0.10 m of its
   line.

The walls are found on the full-resolution cloud (``preprocess`` with no voxel,
no budget and no self-return filter: floor and ceiling removed only), so they do
not depend on the preprocessing the EM fit uses.

**The EM check** (:func:`em_wall_coverage`): an EM component covers a wall when
its yaw is within 3 deg of the wall's and its mean lies within 0.15 m of the
wall's line (so the component's plane offset is within 0.15 m of the wall's);
the wall is *found* when at least 70 % of its points are most responsible to
covering components (EM splits long walls into collinear pieces,
``docs/derivations.md`` §3, hence several components may cover one wall).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANS = {
    "vlp16_room": ROOT / "tests" / "data" / "real" / "vlp16_room.pcd",
    "pcl_room_scan1": ROOT / "tests" / "data" / "real" / "pcl_room_scan1.pcd",
}
#: walls each scan must show (the VLP-16 frame's four walls are required)
REQUIRED_WALLS = {"vlp16_room": 4, "pcl_room_scan1": 4}

#: preprocessing variants (see the module docstring): preprocess keywords, near-field cut (m)
VARIANTS = {
    "defaults": ({}, None),
    "previous_defaults": ({"remove_self": False, "voxel": None}, None),
    "no_near_field": ({}, 1.0),
}
#: preprocess keywords of the independent wall estimate: floor and ceiling removal only
RAW = {"remove_self": False, "voxel": None, "max_points": None}

YAW_TOL_DEG = 3.0
OFFSET_TOL = 0.15
COVER_MIN = 0.70
BIN = 0.05
SEG_HALF_WIDTH = 0.10

METHOD = (
    "independent walls: on the occupied 5 cm x-y cells of the points (a 2-D histogram), "
    "room yaw by maximising the peakedness (sum of squared counts) of "
    "5 cm histograms of the cells projected on two perpendicular directions (0.25 deg "
    "grid, refined to 0.02 deg); on each normal the outermost strong histogram peak on each "
    "side of the sensor (>= 30% of the side's tallest peak, >= 1% of the cells) is a "
    "main wall; its yaw and offset from a trimmed total-least-squares line fit to the cells "
    "within 0.15 m; its points = those within 0.10 m of the line. EM covers a wall when "
    "components with yaw within 3 deg and mean within 0.15 m of the line are most "
    "responsible for >= 70% of the wall's points."
)


def _peakedness(xy, ang):
    import numpy as np

    out = 0.0
    for a in (ang, ang + math.pi / 2):
        d = xy @ np.array([-math.sin(a), math.cos(a)])
        h = np.bincount(np.floor((d - d.min()) / BIN).astype(np.int64))
        out += float(h.astype(np.float64) @ h)
    return out


def _fit_line(xy, d0, normal):
    """Trimmed TLS line through the points within 0.15 m of ``normal . p = d0``."""
    import numpy as np

    sel = np.abs(xy @ normal - d0) <= 0.15
    P = xy[sel]
    for _ in range(3):
        c = P.mean(axis=0)
        w, V = np.linalg.eigh(np.cov((P - c).T))
        n = V[:, 0]
        r = (P - c) @ n
        s = max(3.0 * float(np.std(r)), 0.03)
        keep = np.abs(r) <= s
        if keep.sum() < 10:
            break
        P = P[keep]
    c = P.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((P - c).T))
    n = V[:, 0]
    if n @ normal < 0:
        n = -n
    t = np.array([n[1], -n[0]])
    yaw = math.atan2(t[1], t[0]) % math.pi
    d = float(c @ n)
    return yaw, n, d, float(np.std((P - c) @ n))


def independent_walls(points):
    """The room's main walls from the x-y positions alone (see the module docstring).

    Returns
    -------
    list of dict
        ``yaw`` (rad, [0, pi)), ``offset`` (m, distance of the wall line from the
        sensor), ``normal`` (unit x-y, pointing away from the sensor),
        ``signed_offset`` (``normal . p`` on the line), ``n_points``, ``rms``,
        ``side`` and ``mask`` (bool per point: the wall's points).
    """
    import numpy as np

    pts_xy = np.ascontiguousarray(points[:, :2])
    # occupied 5 cm x-y cells: density no longer grows near the sensor
    xy = (np.unique(np.floor(pts_xy / BIN).astype(np.int64), axis=0) + 0.5) * BIN
    grid = np.radians(np.arange(0.0, 90.0, 0.25))
    scores = [_peakedness(xy, a) for a in grid]
    a0 = float(grid[int(np.argmax(scores))])
    fine = a0 + np.radians(np.arange(-0.3, 0.301, 0.02))
    a0 = float(fine[int(np.argmax([_peakedness(xy, a) for a in fine]))])
    walls = []
    for ang in (a0, a0 + math.pi / 2):
        normal = np.array([-math.sin(ang), math.cos(ang)])
        d = xy @ normal
        lo = math.floor(d.min() / BIN) * BIN
        h = np.bincount(np.floor((d - lo) / BIN).astype(np.int64))
        centres = lo + (np.arange(h.size) + 0.5) * BIN
        # local maxima of a 3-bin running sum (a wall may straddle two bins)
        h3 = np.convolve(h, np.ones(3), mode="same")
        for side in (-1, 1):
            on_side = side * centres > 0.3
            if not on_side.any():
                continue
            peak = (h3 >= np.roll(h3, 1)) & (h3 >= np.roll(h3, -1)) & on_side
            top = float(h3[on_side].max())
            strong = peak & (h3 >= 0.3 * top) & (h3 >= 0.01 * len(d)) & (h3 >= 20)
            if not strong.any():
                continue
            idx = np.nonzero(strong)[0]
            k = int(idx[np.argmax(side * centres[idx])])
            yaw, n, off, rms = _fit_line(xy, float(centres[k]), normal * 1.0)
            if side < 0:
                n, off = -n, -off
            mask = np.abs(pts_xy @ n - off) <= SEG_HALF_WIDTH
            walls.append({"yaw": yaw, "offset": abs(off), "signed_offset": off,
                          "normal": n, "n_points": int(mask.sum()), "rms": rms,
                          "mask": mask})
    return walls


def em_wall_coverage(fit, points, walls):
    """For each wall: the EM components covering it and the share of its points they hold."""
    import numpy as np

    labels = fit.labels(points)
    rows = []
    for w in walls:
        comps = []
        for j in range(fit.k):
            dyaw = abs((float(fit.theta[j]) - w["yaw"] + math.pi / 2) % math.pi - math.pi / 2)
            dist = float(fit.mu[j, :2] @ w["normal"] - w["signed_offset"])
            if math.degrees(dyaw) <= YAW_TOL_DEG and abs(dist) <= OFFSET_TOL:
                comps.append(j)
        m = np.abs(points[:, :2] @ w["normal"] - w["signed_offset"]) <= SEG_HALF_WIDTH
        cov = float(np.isin(labels[m], comps).mean()) if m.any() else 0.0
        # the component offsets: distance of each covering plane from the sensor
        offs = []
        for j in comps:
            c, s = math.cos(fit.theta[j]), math.sin(fit.theta[j])
            offs.append(abs(float(fit.mu[j, 1] * c - fit.mu[j, 0] * s)))
        best = max(comps, key=lambda j: np.count_nonzero(labels[m] == j)) if comps else None
        # the components holding most of the wall's points, covering or not
        js, cn = np.unique(labels[m], return_counts=True)
        near = []
        for j, c in sorted(zip(js.tolist(), cn.tolist()), key=lambda t: -t[1])[:3]:
            if j < 0:
                near.append({"component": "junk", "n_points": int(c)})
                continue
            dyaw = abs((float(fit.theta[j]) - w["yaw"] + math.pi / 2) % math.pi - math.pi / 2)
            near.append({"component": int(j), "n_points": int(c),
                         "yaw_error_deg": round(math.degrees(dyaw), 2),
                         "mean_to_line_m": round(float(fit.mu[j, :2] @ w["normal"]
                                                       - w["signed_offset"]), 3),
                         "length_m": round(math.sqrt(12.0 * float(fit.a[j])), 2),
                         "thickness_sd_m": round(math.sqrt(float(fit.thickness_var[j])), 3)})
        rows.append({
            "yaw_deg": round(math.degrees(w["yaw"]), 2),
            "offset_m": round(w["offset"], 3),
            "n_points": int(m.sum()),
            "line_rms_m": round(w["rms"], 4),
            "em_components": comps,
            "em_yaw_deg": [round(math.degrees(float(fit.theta[j])), 2) for j in comps],
            "em_offset_m": [round(o, 3) for o in offs],
            "em_main_component": best,
            "coverage": round(cov, 3),
            "found": bool(comps) and cov >= COVER_MIN,
            "most_points_in": near,
        })
    return rows


def match_wall_objects(objects, walls):
    """List the result's wall objects (p >= 0.5) and the main wall each matches (3 deg, 0.15 m)."""
    rows = []
    for i, o in enumerate(objects):
        if o.get("kind") != "wall" or o.get("probability", 0.0) < 0.5:
            continue
        yaw = float(o["yaw"]) % math.pi
        cx, cy = float(o["center"][0]), float(o["center"][1])
        off = abs(cy * math.cos(yaw) - cx * math.sin(yaw))
        match = None
        for wi, w in enumerate(walls):
            dyaw = abs((yaw - w["yaw"] + math.pi / 2) % math.pi - math.pi / 2)
            dist = cx * w["normal"][0] + cy * w["normal"][1] - w["signed_offset"]
            if math.degrees(dyaw) <= YAW_TOL_DEG and abs(dist) <= OFFSET_TOL:
                match = wi
        rows.append({"object": i, "yaw_deg": round(math.degrees(yaw), 2),
                     "offset_m": round(off, 3), "center": [round(cx, 3), round(cy, 3)],
                     "probability": round(o["probability"], 3), "n_points": o.get("n_points"),
                     "main_wall": match})
    return rows


def run_scan(name, path, *, max_points=20000, threads=None, seed=0, variant="defaults",
             walls=None, objects=None, thickness=None, k_max=None, rjmcmc=False):
    """Load, preprocess (``variant``), fit with EM and check the walls; a JSON-able dict.

    ``objects`` (default: for the ``defaults`` variant): also fit as ``bayesdock fit
    --method em`` does and match the result's wall objects to the walls.
    ``thickness``: EM's component family (default: ``bayesdock fit``'s); ``k_max``:
    the largest K tried (default: ``PlanePriors``').  ``rjmcmc``: also fit as
    ``bayesdock fit --method rjmcmc`` does (timed from the preprocessed points:
    EM starts plus the chains) and match its wall objects the same way.
    """
    import numpy as np

    from bayesdock.em import select_k
    from bayesdock.pipeline import EM_THICKNESS
    from bayesdock.priors import PlanePriors
    from bayesdock.scan import Scan, load_scan, preprocess

    thickness = thickness or EM_THICKNESS
    priors = PlanePriors() if k_max is None else PlanePriors(k_max=int(k_max))

    kw, near_cut = VARIANTS[variant]
    t0 = time.perf_counter()
    scan = load_scan(path)
    t1 = time.perf_counter()
    pre = preprocess(scan, max_points=max_points, **kw)
    P = pre.points
    n_near_cut = 0
    if near_cut is not None:
        far = np.hypot(P[:, 0], P[:, 1]) >= near_cut
        n_near_cut = int(np.count_nonzero(~far))
        P = np.ascontiguousarray(P[far])
    t2 = time.perf_counter()
    sel = select_k(P, priors=priors, seed=seed, threads=threads, thickness=thickness)
    t3 = time.perf_counter()
    fit = sel.best
    if walls is None:  # from the full-resolution cloud (floor and ceiling removed only)
        walls = independent_walls(preprocess(Scan(scan.points), **RAW).points)
    rows = em_wall_coverage(fit, P, walls)
    obj = None
    if objects if objects is not None else variant == "defaults":
        from bayesdock.pipeline import fit_scan

        t4 = time.perf_counter()
        res = fit_scan(P, method="em", seed=seed, em_thickness=thickness, priors=priors)
        objs = match_wall_objects(res["objects"], walls)
        found = sorted({o["main_wall"] for o in objs if o["main_wall"] is not None})
        for wi, r in enumerate(rows):
            r["found_as_wall_object"] = wi in found
        obj = _pipeline_row(res, objs, found, time.perf_counter() - t4)
    obj_rj = None
    if rjmcmc:
        from bayesdock.pipeline import fit_scan

        t4 = time.perf_counter()
        res = fit_scan(P, method="rjmcmc", seed=seed, priors=priors, progress=False)
        objs = match_wall_objects(res["objects"], walls)
        found = sorted({o["main_wall"] for o in objs if o["main_wall"] is not None})
        obj_rj = _pipeline_row(res, objs, found, time.perf_counter() - t4)
        dg = res["diagnostics"]
        obj_rj.update(k_posterior=res["k"]["posterior"], rhat_log_lik=dg.get("rhat_log_lik"),
                      k_chain_modes=dg.get("k_chain_modes"), chain_weights=dg.get("chain_weights"),
                      timings=dg.get("timings"))
    lab = fit.labels(P)
    behind = P[:, 1] < 0
    rh = np.hypot(P[:, 0], P[:, 1])
    d = pre.diagnostics
    sr = {k: v for k, v in d["self_returns"].items()}
    return {
        "scan": name,
        "variant": variant,
        "thickness": thickness,
        "k_max": priors.k_max,
        "preprocess_keywords": {**kw, "max_points": max_points},
        "near_field_cut_m": near_cut,
        "n_near_field_cut": n_near_cut,
        "file": str(path.relative_to(ROOT)),
        "n_points": scan.n_points,
        "n_fitted": int(P.shape[0]),
        "fraction_fitted_within_1m": round(float((rh < 1.0).mean()), 3),
        "fraction_behind_sensor_y_lt_0": round(float(behind.mean()), 3),
        "fraction_behind_fitted_to_components": round(float((lab[behind] >= 0).mean()), 3),
        "preprocess": {"floor_z": d.get("floor_z"), "ceiling_z": d.get("ceiling_z"),
                       "floor": d["floor"].get("reason", "found"),
                       "ceiling": d["ceiling"].get("reason", "found"),
                       "self_returns": sr, "voxel_size": d.get("voxel_size"),
                       "voxel_auto": d.get("voxel_auto"), "voxel_default": d.get("voxel_default"),
                       "removed": d.get("removed")},
        "seconds": {"load": round(t1 - t0, 3), "preprocess": round(t2 - t1, 3),
                    "em_select_k": round(t3 - t2, 3), "total": round(t3 - t0, 3)},
        "em": {"k": fit.k, "scores": {str(k): round(v, 1) for k, v in sel.scores.items()},
               "k_hit_limit": fit.k == max(sel.fits),
               "junk_weight": round(fit.junk_weight, 4),
               "components": [{"mean": [round(float(v), 3) for v in fit.mu[j]],
                               "yaw_deg": round(math.degrees(float(fit.theta[j])), 2),
                               "a": round(float(fit.a[j]), 4), "b": round(float(fit.b[j]), 4),
                               "weight": round(float(fit.weights[j]), 4),
                               "n_points": int(np.count_nonzero(lab == j))}
                              for j in range(fit.k)]},
        "walls": rows,
        "walls_found": sum(r["found"] for r in rows),
        "walls_required": REQUIRED_WALLS.get(name),
        "pipeline": obj,
        "pipeline_rjmcmc": obj_rj,
    }


def _pipeline_row(res, objs, found, seconds):
    return {"seconds": round(seconds, 3), "k": res["k"]["map"],
            "kinds": [o["kind"] for o in res["objects"]], "wall_objects": objs,
            "walls_found_as_objects": len(found),
            "dock": {"found": bool(res["dock"]["found"]), "reason": res["dock"].get("reason"),
                     "object": res["dock"].get("object")}}


def main(argv=None):
    """Run both scans and write the report."""
    from bayesdock.runtime import configure

    configure()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-points", type=int, default=20000,
                    help="preprocess voxel budget (default 20000, as the CLI)")
    ap.add_argument("--threads", type=int, default=None, help="Numba threads")
    ap.add_argument("--out", default=str(ROOT / "reports" / "real_scans.json"))
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help="comma-separated preprocessing variants (default: "
                         + ", ".join(VARIANTS) + ")")
    ap.add_argument("--scans", default=",".join(SCANS), help="comma-separated scan names")
    ap.add_argument("--thickness", choices=("fixed", "free"), default=None,
                    help="EM's component family (default: bayesdock fit --method em's)")
    ap.add_argument("--k-max", type=int, default=None, help="largest K tried (default PlanePriors().k_max)")
    ap.add_argument("--rjmcmc", action="store_true",
                    help="also run bayesdock fit --method rjmcmc (the defaults variant) and time it")
    a = ap.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    names = [n for n in a.scans.split(",") if n]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"unknown variant {v!r} (known: {', '.join(VARIANTS)})")
    for n in names:
        if n not in SCANS:
            ap.error(f"unknown scan {n!r} (known: {', '.join(SCANS)})")
    import numba

    res = {"schema": "bayesdock.bench.real_scans/1", "method": METHOD,
           "tolerances": {"yaw_deg": YAW_TOL_DEG, "offset_m": OFFSET_TOL,
                          "coverage": COVER_MIN},
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                       "numba_threads": a.threads or numba.config.NUMBA_NUM_THREADS,
                       "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY")},
           "max_points": a.max_points, "variants": {v: {"preprocess": VARIANTS[v][0],
                                                         "near_field_cut_m": VARIANTS[v][1]}
                                                     for v in variants},
           "scans": []}
    print(METHOD, file=sys.stderr)
    from bayesdock.scan import Scan, load_scan, preprocess

    for name in names:
        path = SCANS[name]
        walls = independent_walls(preprocess(Scan(load_scan(path).points), **RAW).points)
        for variant in variants:
            r = run_scan(name, path, max_points=a.max_points, threads=a.threads,
                         variant=variant, walls=walls, thickness=a.thickness, k_max=a.k_max,
                         rjmcmc=a.rjmcmc and variant == "defaults")
            res["scans"].append(r)
            _print_scan(r)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from bayesdock.files import atomic_write_text

    atomic_write_text(out, json.dumps(res, indent=1))
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _print_scan(r):
    """Print one row of the table (stderr)."""
    name = f"{r['scan']} [{r['variant']}, {r['thickness']} thickness]"
    s = r["seconds"]
    p = r["preprocess"]
    print(f"\n{name}: {r['n_points']} points, {r['n_fitted']} fitted "
          f"({r['fraction_fitted_within_1m']:.0%} within 1 m; voxel {p['voxel_size']}, "
          f"self-returns removed {p['removed']['self_returns']}), EM k = {r['em']['k']}; "
          f"load {s['load']:.2f} s, preprocess {s['preprocess']:.2f} s, "
          f"EM {s['em_select_k']:.2f} s, total {s['total']:.2f} s", file=sys.stderr)
    print(f"  {'wall yaw':>9} {'offset':>7} {'points':>6}  {'EM yaw(s)':<22} "
          f"{'EM offset(s)':<22} coverage found", file=sys.stderr)
    for w in r["walls"]:
        print(f"  {w['yaw_deg']:9.2f} {w['offset_m']:7.3f} {w['n_points']:6d}  "
              f"{str(w['em_yaw_deg']):<22} {str(w['em_offset_m']):<22} "
              f"{w['coverage']:8.2f} {w['found']}", file=sys.stderr)
        if not w["found"]:
            why = "; ".join(
                f"c{c['component']}: {c['n_points']} pts" if c["component"] == "junk" else
                f"c{c['component']}: {c['n_points']} pts, yaw err {c['yaw_error_deg']} deg, "
                f"mean {c['mean_to_line_m']:+.2f} m from line, length {c['length_m']} m, "
                f"thickness sd {c['thickness_sd_m']} m" for c in w["most_points_in"])
            print(f"      most of its points in: {why}", file=sys.stderr)
    print(f"  walls found: {r['walls_found']} of {len(r['walls'])} "
          f"(required {r['walls_required']})", file=sys.stderr)
    o = r.get("pipeline")
    if o:
        objs = ", ".join(f"({w['yaw_deg']}, {w['offset_m']} -> {w['main_wall']})"
                         for w in o["wall_objects"])
        print(f"  bayesdock fit --method em: k = {o['k']}, objects {o['kinds']}; wall objects "
              f"(yaw deg, offset m -> main wall): {objs}; main walls found as wall objects: "
              f"{o['walls_found_as_objects']} of {len(r['walls'])}", file=sys.stderr)
    o = r.get("pipeline_rjmcmc")
    if o:
        objs = ", ".join(f"({w['yaw_deg']}, {w['offset_m']} -> {w['main_wall']})"
                         for w in o["wall_objects"])
        t = o.get("timings") or {}
        print(f"  bayesdock fit --method rjmcmc: {o['seconds']:.1f} s (EM starts {t.get('em_seconds', 0):.1f} s, "
              f"chains {t.get('rjmcmc_seconds', 0):.1f} s), k = {o['k']}, chain modes {o['k_chain_modes']}, "
              f"weights {[round(w, 3) for w in o['chain_weights'] or []]}, objects {o['kinds']}; wall objects: "
              f"{objs}; main walls found as wall objects: {o['walls_found_as_objects']} of {len(r['walls'])}",
              file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
