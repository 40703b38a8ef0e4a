"""Scoring a fitted scan against the simulator's truth (the benchmark suite's metrics).

Every method's output is brought to one representation, a :class:`PlaneFit`:
a list of *planes* (centre, yaw of the in-plane horizontal direction in
``[0, pi)`` or ``None`` for a plane that is not near-vertical) and, per scan
point, the index of the plane it is assigned to (``-1``: junk / unassigned).

Plane level (the rule of ``tests/unit/test_em_accuracy.py``)
    A true wall or box face with >= 12 returns and a horizontal normal is
    *found* if >= 80 % of its returns are assigned to planes whose yaw is
    within 5 degrees of the face's and whose centre lies within 0.15 m of the
    face's plane.  A fitted plane with >= 12 assigned points *matches* a face
    if it passes the same yaw / distance test and most of its points are
    returns from that face.  Planes most of whose points are returns from a
    table leg are left out of the precision (a leg is no plane: fitting it is
    neither right nor wrong at this level).  Recall = faces found / faces,
    precision = planes matched / planes, F1 their harmonic mean.

Object level (when a method interprets objects; the rule of ``benchmarks/accuracy.py``)
    Detections are the objects with ``probability >= 0.5``.  True objects
    that must be found: walls with >= 30 returns, boxes >= 20, legs >= 8;
    true objects with fewer returns are *don't care* (a detection matching one
    is neither a hit nor a false object, and missing one is no miss).  A
    detection matches a true object of the same kind when its centre lies
    within 0.3 m (horizontally) of the object's returns (walls: or of the
    wall itself, so that a wall joined across the shadow of something in front
    of it, its centre in that shadow, still matches; legs: within 0.15 m
    of the leg's axis) and, for walls and boxes, its yaw is within 10 degrees
    (boxes: of either face orientation).  Matching is one-to-one, closest
    pairs first, so a wall split into two collinear objects is one hit and
    one false object; a detection of the wrong kind is a false object of its
    kind and a miss of the true one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "PlaneFit",
    "MIN_FACE_POINTS",
    "true_faces",
    "true_objects",
    "face_metrics",
    "object_metrics",
    "match_objects",
    "object_yaw_error",
    "OBJ_MIN_POINTS",
    "fit_from_truth",
    "yaw_from_normal",
    "pooled_summary",
    "f1",
]

MIN_FACE_POINTS = 12
YAW_TOL = math.radians(5.0)
DIST_TOL = 0.15
COVER_FRAC = 0.8
#: returns a true object needs to be one that must be found (fewer: don't care)
OBJ_MIN_POINTS = {"wall": 30, "box": 20, "leg": 8}
#: largest horizontal distance (m) of a detection's centre from the object's returns (legs: its axis)
OBJ_MATCH_DIST = {"wall": 0.3, "box": 0.3, "leg": 0.15}
OBJ_MATCH_YAW_DEG = 10.0
OBJ_MIN_PROB = 0.5
#: a plane is "near-vertical" when its normal is within this angle of horizontal
VERTICAL_TOL = math.radians(10.0)
KINDS = ("wall", "box", "leg")


def _axis_diff(t1: float, t2: float, period: float = math.pi) -> float:
    d = (float(t1) - float(t2)) % period
    return min(d, period - d)


@dataclass
class PlaneFit:
    """One method's fit of one scan in the common representation.

    Attributes
    ----------
    planes : list of dict
        ``{"center": [x, y, z], "yaw": float in [0, pi) or None}``; ``yaw`` is
        ``None`` for a plane that is not near-vertical.
    labels : ndarray of shape (N,) of int
        Plane index per scan point, ``-1`` for junk / unassigned.
    k : int
        The number of components the method reports (its model order).
    extra : dict
        Anything method-specific worth keeping (JSON-able).
    """

    planes: list
    labels: np.ndarray
    k: int
    extra: dict = field(default_factory=dict)


def yaw_from_normal(normal, tol: float = VERTICAL_TOL) -> float | None:
    """Yaw in ``[0, pi)`` of a plane with this normal, or ``None`` if the plane is not near-vertical.

    The in-plane horizontal direction of a vertical plane with horizontal normal
    ``n = (-sin t, cos t)`` is ``d = (cos t, sin t)``.
    """
    n = np.asarray(normal, dtype=float)
    nn = float(np.linalg.norm(n))
    if not np.isfinite(nn) or nn == 0:
        return None
    n = n / nn
    if abs(n[2]) > math.sin(tol):
        return None
    return float(math.atan2(-n[0], n[1]) % math.pi)


def true_faces(sc, min_points: int = MIN_FACE_POINTS) -> list[dict]:
    """The vertical wall and box faces of a SimScan with at least ``min_points`` returns."""
    out = []
    for oi, o in enumerate(sc.truth):
        if o["kind"] == "leg":
            continue
        for fi, f in enumerate(o["faces"]):
            if f.get("yaw") is None or f.get("normal") is None:
                continue
            nrm = np.asarray(f["normal"], dtype=float)
            if abs(nrm[2]) > 0.5:  # a horizontal face (a box's top): not a vertical plane
                continue
            m = (sc.labels == oi) & (sc.faces == fi)
            if int(m.sum()) < min_points:
                continue
            nxy = nrm[:2] / np.linalg.norm(nrm[:2])
            out.append({"object": oi, "face": fi, "kind": o["kind"], "yaw": float(f["yaw"]),
                        "normal": nxy, "center": np.asarray(f["center"][:2], dtype=float),
                        "mask": m, "n": int(m.sum()), "dock": o.get("dock_face") == fi})
    return out


def _plane_ok(plane: dict, face: dict) -> bool:
    y = plane.get("yaw")
    if y is None or not np.isfinite(y):
        return False
    c = np.asarray(plane["center"][:2], dtype=float)
    return (_axis_diff(y, face["yaw"]) < YAW_TOL
            and abs(float((c - face["center"]) @ face["normal"])) < DIST_TOL)


def f1(p: float | None, r: float | None) -> float | None:
    """Harmonic mean (``None`` when either is undefined; 0 when both are 0)."""
    if p is None or r is None:
        return None
    return 0.0 if p + r == 0 else 2 * p * r / (p + r)


def face_metrics(sc, fit: PlaneFit) -> dict:
    """Plane-level recall, precision, F1 and yaw errors of ``fit`` on SimScan ``sc``.

    Returns counts as well as ratios, so that scenes can be pooled
    (:func:`pooled_summary`).
    """
    faces = true_faces(sc)
    lab = np.asarray(fit.labels, dtype=np.int64)
    P = len(fit.planes)
    good = np.array([[_plane_ok(p, f) for p in fit.planes] for f in faces], dtype=bool).reshape(len(faces), P)
    rows = []
    yaw_err = {"wall": [], "box": []}
    for fi, f in enumerate(faces):
        lj = lab[f["mask"]]
        ok = (lj >= 0) & (lj < P)
        hit = np.zeros(lj.shape, dtype=bool)
        hit[ok] = good[fi, lj[ok]]
        frac = float(hit.mean())
        found = frac >= COVER_FRAC
        err = None
        if found:
            counts = np.bincount(lj[hit], minlength=P)
            j = int(np.argmax(counts))
            err = math.degrees(_axis_diff(fit.planes[j]["yaw"], f["yaw"]))
            yaw_err[f["kind"]].append(err)
        rows.append({"object": f["object"], "face": f["face"], "kind": f["kind"], "n": f["n"],
                     "covered": frac, "found": bool(found), "yaw_error_deg": err, "dock": bool(f["dock"])})
    # precision over planes with enough points, leg planes left out
    leg_objs = [i for i, o in enumerate(sc.truth) if o["kind"] == "leg"]
    is_leg = np.isin(sc.labels, leg_objs)
    n_planes = n_matched = n_leg = 0
    for j in range(P):
        m = lab == j
        cnt = int(m.sum())
        if cnt < MIN_FACE_POINTS:
            continue
        if is_leg[m].mean() > 0.5:
            n_leg += 1
            continue
        n_planes += 1
        if any(good[fi, j] and (f["mask"] & m).sum() > 0.5 * cnt for fi, f in enumerate(faces)):
            n_matched += 1
    n_found = sum(r["found"] for r in rows)
    rec = n_found / len(faces) if faces else None
    prec = n_matched / n_planes if n_planes else None
    return {"faces": len(faces), "found": int(n_found), "planes": n_planes, "matched": n_matched,
            "leg_planes": n_leg, "recall": rec, "precision": prec, "f1": f1(prec, rec),
            "yaw_error_deg": yaw_err, "rows": rows}


def true_objects(sc) -> list[dict]:
    """The objects of SimScan ``sc`` that must be found (:data:`OBJ_MIN_POINTS` returns or more),
    centred on their returns."""
    out = []
    for oi, o in enumerate(sc.truth):
        m = sc.labels == oi
        if o["kind"] not in KINDS or int(m.sum()) < OBJ_MIN_POINTS[o["kind"]]:
            continue
        out.append({"object": oi, "kind": o["kind"], "center": sc.points[m].mean(axis=0),
                    "yaw": o.get("yaw"), "n": int(m.sum())})
    return out


def object_yaw_error(a, b, kind) -> float:
    """Yaw difference (rad) of a detection and a true object: walls modulo pi, boxes modulo pi/2."""
    from bayesdock.plane import yaw_difference

    d = float(yaw_difference(a, b))
    if kind == "box":
        d = min(d, abs(math.pi / 2 - d))
    return d


def _segment_distance(c, t) -> float:
    """Horizontal distance (m) from ``c`` to a true wall's segment (its centre, yaw and length)."""
    ctr = np.asarray(t["center"][:2], float)
    d = np.array([math.cos(t["yaw"]), math.sin(t["yaw"])])
    s = float(np.clip((np.asarray(c, float) - ctr) @ d, -0.5 * t["extent"][0], 0.5 * t["extent"][0]))
    return float(np.linalg.norm(np.asarray(c, float) - (ctr + s * d)))


def match_objects(sc, objects: list[dict], min_probability: float = OBJ_MIN_PROB):
    """Match a result's ``objects`` to SimScan ``sc``'s truth by the rule in the module docstring.

    Returns ``(counts, pairs, det_to_truth)``: per kind ``{"tp", "fp", "fn"}``; the
    (detection index, truth index) hits; and every detection matched to a truth
    object (don't-care ones included).
    """
    dets = [(i, o) for i, o in enumerate(objects)
            if o.get("kind") in KINDS and o.get("probability", 0.0) >= min_probability]
    counts = {k: {"tp": 0, "fp": 0, "fn": 0} for k in KINDS}
    pairs = []
    used_truth = set()
    cand = []
    for i, o in dets:
        for t_i, t in enumerate(sc.truth):
            if t["kind"] != o["kind"]:
                continue
            c = np.asarray(o["center"][:2])
            if t["kind"] == "leg":
                dist = float(np.linalg.norm(c - np.asarray(t["center"][:2])))
            else:
                P = sc.points[sc.labels == t_i, :2]
                dist = float(np.min(np.linalg.norm(P - c, axis=1))) if len(P) else math.inf
                if t["kind"] == "wall" and len(P):
                    dist = min(dist, _segment_distance(c, t))
            if dist > OBJ_MATCH_DIST[t["kind"]]:
                continue
            if t["kind"] != "leg" and o.get("yaw") is not None:
                if math.degrees(object_yaw_error(o["yaw"], t["yaw"], t["kind"])) > OBJ_MATCH_YAW_DEG:
                    continue
            cand.append((dist, i, t_i))
    cand.sort()
    det_done = {}
    for dist, i, t_i in cand:
        if i in det_done or t_i in used_truth:
            continue
        det_done[i] = t_i
        used_truth.add(t_i)
    # detections that only match an already-used truth or a don't-care object
    for i, o in dets:
        k = o["kind"]
        if i in det_done:
            t = sc.truth[det_done[i]]
            if t["n_points"] >= OBJ_MIN_POINTS[k]:
                counts[k]["tp"] += 1
                pairs.append((i, det_done[i]))
            # a match to a don't-care object: ignored
        else:
            counts[k]["fp"] += 1
    for t_i, t in enumerate(sc.truth):
        if t["kind"] in KINDS and t["n_points"] >= OBJ_MIN_POINTS[t["kind"]] and t_i not in used_truth:
            counts[t["kind"]]["fn"] += 1
    return counts, pairs, det_done


def object_metrics(sc, objects: list[dict], min_probability: float = OBJ_MIN_PROB) -> dict:
    """Object-level true/false positives per kind of a result's ``objects`` on SimScan ``sc``
    (:func:`match_objects`' counts)."""
    return match_objects(sc, objects, min_probability)[0]


def fit_from_truth(sc, drop_objects=()) -> PlaneFit:
    """A perfect fit built from the truth (one plane per vertical face), minus ``drop_objects``."""
    planes, lab = [], np.full(sc.points.shape[0], -1, dtype=np.int64)
    for oi, o in enumerate(sc.truth):
        if o["kind"] == "leg" or oi in drop_objects:
            continue
        for fi, f in enumerate(o["faces"]):
            if f.get("yaw") is None or f.get("normal") is None or abs(f["normal"][2]) > 0.5:
                continue
            m = (sc.labels == oi) & (sc.faces == fi)
            if not m.any():
                continue
            lab[m] = len(planes)
            planes.append({"center": [float(v) for v in f["center"]], "yaw": float(f["yaw"])})
    return PlaneFit(planes=planes, labels=lab, k=len(planes))


def _median(v):
    v = [x for x in v if x is not None]
    return float(np.median(v)) if v else None


def pooled_summary(cases: list[dict]) -> dict:
    """Pool one method's per-scene case records (those with status ``ok``)."""
    ok = [c for c in cases if c.get("status") == "ok"]
    out = {"n_ok": len(ok), "n_failed": sum(1 for c in cases if c.get("status") == "failed"),
           "n_cases": len(cases)}
    if not ok:
        return out
    F = sum(c["face"]["faces"] for c in ok)
    found = sum(c["face"]["found"] for c in ok)
    P = sum(c["face"]["planes"] for c in ok)
    M = sum(c["face"]["matched"] for c in ok)
    rec = found / F if F else None
    prec = M / P if P else None
    yw = [e for c in ok for e in c["face"]["yaw_error_deg"]["wall"]]
    yb = [e for c in ok for e in c["face"]["yaw_error_deg"]["box"]]
    secs = [c["seconds"] for c in ok]
    ks = [c["k"] for c in ok]
    out.update({
        "faces": F, "faces_found": found, "planes": P, "planes_matched": M,
        "face_recall": rec, "face_precision": prec, "face_f1": f1(prec, rec),
        "face_f1_per_scene_mean": float(np.mean([c["face"]["f1"] for c in ok if c["face"]["f1"] is not None]))
        if any(c["face"]["f1"] is not None for c in ok) else None,
        "yaw_error_wall_median_deg": _median(yw), "yaw_error_box_median_deg": _median(yb),
        "n_yaw_wall": len(yw), "n_yaw_box": len(yb),
        "k_values": ks, "k_median": _median(ks),
        "seconds_values": secs, "seconds_median": _median(secs), "seconds_mean": float(np.mean(secs)),
        "seconds_total": float(np.sum(secs)),
    })
    objs = [c["objects"] for c in ok if c.get("objects")]
    if objs:
        per = {}
        tot = {"tp": 0, "fp": 0, "fn": 0}
        for kind in KINDS:
            s = {key: sum(o[kind][key] for o in objs) for key in ("tp", "fp", "fn")}
            for key in tot:
                tot[key] += s[key]
            p = s["tp"] / (s["tp"] + s["fp"]) if s["tp"] + s["fp"] else None
            r = s["tp"] / (s["tp"] + s["fn"]) if s["tp"] + s["fn"] else None
            per[kind] = {**s, "precision": p, "recall": r, "f1": f1(p, r)}
        p = tot["tp"] / (tot["tp"] + tot["fp"]) if tot["tp"] + tot["fp"] else None
        r = tot["tp"] / (tot["tp"] + tot["fn"]) if tot["tp"] + tot["fn"] else None
        per["all"] = {**tot, "precision": p, "recall": r, "f1": f1(p, r)}
        out["object"] = per
        out["object_scenes"] = len(objs)
    else:
        out["object"] = None
    return out


def fmt(v, spec: str = "{:.3f}") -> str:
    """A number for a text table (``n/a`` for None or NaN)."""
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else spec.format(v)


class ColumnTable:
    """A plain-text table with one column per run (summaries keyed by run name), built row by row."""

    def __init__(self, summaries: dict, label_width: int = 28, col_width: int = 14):
        self.summ, self.lw, self.cw = summaries, label_width, col_width
        self.lines = [f"{'':<{label_width}}" + "".join(f"{n:>{col_width}}" for n in summaries)]

    def row(self, label: str, f) -> None:
        """One row: ``f(summary)`` per column."""
        self.lines.append(f"{label:<{self.lw}}" + "".join(f"{f(s):>{self.cw}}" for s in self.summ.values()))

    def kind_rows(self) -> None:
        """Scenes, then F1 and tp/fp/fn per kind (summaries with ``n_scenes`` and ``per_kind``)."""
        self.row("scenes", lambda s: str(s["n_scenes"]))
        for k in KINDS:
            self.row(f"F1 {k}", lambda s, k=k: fmt(s["per_kind"][k]["f1"]))
            self.row(f"  tp/fp/fn {k}", lambda s, k=k: "{tp}/{fp}/{fn}".format(**s["per_kind"][k]))

    def text(self) -> str:
        return "\n".join(self.lines)
