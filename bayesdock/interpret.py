r"""Scene objects from labelled components (the higher level, paper §4).

A physical object can be fitted by several components: EM with a fixed aspect
ratio cuts a long wall into collinear pieces (``docs/derivations.md`` §3), a
box shows up to two faces at 90 degrees, and a box face can itself be cut in
two.  :func:`scene_objects` joins them:

1. every wall- or box-labelled component becomes a *piece*: a line through the
   points it is most responsible for (outliers across the plane trimmed) --
   a patch's own plane (its MAP yaw: the returns' line drifts where a patch
   took a few of its neighbour's returns at a corner, shifted 6020), a Gaussian
   component's refitted by total least squares --, its normal turned toward the robot, its extent
   along the line (the contiguous run of points around the median, ends
   extended by half the point spacing);
2. pieces that are **collinear** (yaws within ``COLLINEAR_DEG``, each centre
   within ``COLLINEAR_OFFSET`` of the other's line) **and adjacent** (gap
   along the line below ``GAP_ANY``, or below ``GAP_WALL`` when both are
   labelled wall: a wall can be shadowed by something in front of it; any gap
   between walls that such a shadow fills, :func:`_gap_shadowed`) are
   joined; a joined run is a wall if its points are mostly wall-labelled by
   probability mass or if it is longer than ``MAX_BOX_FACE`` (no box face is);
3. box runs whose yaws differ by 90 degrees (within ``CORNER_DEG``) and whose
   lines meet within ``CORNER_GAP`` of one run's end and ``CORNER_GAP_FAR`` of
   the other's (the part of a face next to the corner may be seen too
   obliquely to return) are two faces of one box; a short run labelled wall
   whose points all lie below ``BOX_TOP_MAX`` (no wall ends below the sensor)
   is taken as a box face when it meets a box run so; the two face
   lines are then refitted jointly as perpendicular (closed form: the normal
   of face A is the eigenvector of :math:`S_A - S_B` with the smallest
   eigenvalue, :math:`S` the faces' horizontal scatters) and each face's end
   at the corner is put where the two lines meet (points next to a corner are
   often given to the other face's component); a box run of one component
   whose returns are two perpendicular lines meeting at a convex corner
   (:func:`corner_arms`: one patch stretched over the corner) is read as those
   two faces (refitted perpendicular where each holds 10 returns or more);
4. leg components closer than ``LEG_JOIN`` horizontally are one leg;
5. ``error`` components make no object; they are listed in
   ``diagnostics["interpret"]["errors"]`` (the paper re-runs EM there).

An object's ``probability`` (EM) is the noisy-or of its components'
probabilities of being of its kind, :math:`1 - \prod_j (1 - p_j(\text{kind}))`.
Under RJMCMC each model of the posterior model set is interpreted the same
way and an object's probability is the model-weighted average of its best
match's probability (same kind, centre within ``MATCH_DIST``, yaw within
``MATCH_DEG``; 0 where a model has no match); the matched faces are kept in
``model_faces`` (``[{"weight", "faces"}]``) for the planner's ``goal_sd``.

Objects (:class:`bayesdock.values.SceneObject`, RESULT.json ``objects``): ``kind``, ``center``
(mean of its points; a leg's, of its points within ``LEG_JOIN`` of their median),
``yaw`` (in [0, pi); null for legs; a box's is its largest face's),
``probability``, ``components``; extras ``n_points``, ``extent`` (wall
``[length, height]``; box ``[face widths..., height]``; leg
``[diameter, height]``) and, for walls and boxes, ``faces`` (:class:`bayesdock.values.Face`,
made by :mod:`bayesdock.faces`): per face ``center`` (the middle of its visible extent), ``yaw``, ``normal`` (toward the
robot), ``width``, ``height``, ``n_points``, ``components`` and the line-fit
scatter used by the docking planner's ``goal_sd`` (``sd_offset``,
``sd_yaw``, ``sd_along``; for patch faces ``sd_along`` is at least the
centre's error from its two ends, each uniform over an azimuth column along the face,
``column_spacing``, and moved by the range noise: sqrt(col^2 / 24 + EDGE_NOISE_M^2 / 4)).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bayesdock.classify import assign_points, classify_components, model_set
from bayesdock.faces import face_ends_seen, face_of, with_ends_seen
from bayesdock.geometry import UnionFind, azimuth_order, best_cut, polar, sensor_view
from bayesdock.plane import wrap_angle, wrap_yaw, yaw_difference
from bayesdock.recognition import geometries
from bayesdock.result import LABELS, fill_objects, fit_from_result, labelling_from_result
from bayesdock.target import BOX_SIDES
from bayesdock.values import Fit, Interpretation, Labelling, ModelFaces, SceneObject, family_of_component, is_patch

__all__ = ["find_objects", "scene_objects", "objects_into_result", "fit_piece", "match_objects", "component_geometries",
           "face_ends_seen"]

COLLINEAR_DEG = 6.0
COLLINEAR_OFFSET = 0.08
GAP_ANY = 0.2
GAP_WALL = 1.5
#: a run may be a box face up to the box class's largest side plus this (m): a lattice cell of slack
FACE_SLACK = 0.1
#: the widest box face (m) with the default box sides
MAX_BOX_FACE = BOX_SIDES[1] + FACE_SLACK
CORNER_DEG = 15.0
CORNER_GAP = 0.15
CORNER_GAP_FAR = 0.4
BOX_TOP_MAX = 0.15
LEG_JOIN = 0.12
MATCH_DIST = 0.3
MATCH_DEG = 10.0


# ----------------------------------------------------------------------------
# pieces
# ----------------------------------------------------------------------------


def _toward_robot(c, n):
    return n if float(n @ -np.asarray(c[:2])) >= 0 else -n


def _trim_across(r: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The points whose offsets ``r`` across a line lie within 3 MADs (at least 5 cm) of the median
    offset of those in ``keep``."""
    med = float(np.median(r[keep]))
    mad = 1.4826 * float(np.median(np.abs(r[keep] - med)))
    return np.abs(r - med) <= max(0.05, 3.0 * mad)


def fit_piece(P: np.ndarray, yaw0: float | None = None) -> dict | None:
    """Line fit of a planar piece's points (horizontal), see the module doc.

    ``yaw0``: the line's direction where the component's plane gives it (a patch's yaw); the
    points are then trimmed about that line (3 MADs across it, at least 5 cm), not refitted.
    Returns None for fewer than 3 points.  Keys: ``m`` (2,) centroid, ``d``,
    ``n`` (unit, ``n`` toward the robot), ``t_lo``, ``t_hi`` (extent along
    ``d`` about ``m``), ``off`` (median offset along ``n``), ``center`` (3,),
    ``yaw``, ``width``, ``z_lo``, ``z_hi``, ``n_points``, ``S`` (2x2 centred
    scatter of the kept points), ``sd_r`` (residual sd), ``spacing``, ``keep``
    (mask of the kept points).
    """
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    if P.shape[0] < 3:
        return None
    xy = P[:, :2]
    keep = np.ones(P.shape[0], dtype=bool)
    if yaw0 is not None:  # the component's own plane: only the trim and the extents come from the returns
        d = np.array([math.cos(yaw0), math.sin(yaw0)])
        new = _trim_across((xy - xy.mean(axis=0)) @ np.array([-d[1], d[0]]), keep)
        return _piece_geometry(P, new if new.sum() >= 3 else keep, d)
    for _ in range(2):
        m = xy[keep].mean(axis=0)
        S = np.cov((xy[keep] - m).T, bias=True)
        w, V = np.linalg.eigh(S)
        d = V[:, 1]
        new = _trim_across((xy - m) @ np.array([-d[1], d[0]]), keep)
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    return _piece_geometry(P, keep, d, S)


#: points that must follow a wide gap (> 4 point spacings) for a face's end to cross it
END_MIN_RUN = 3


def _piece_geometry(P, keep, d, S=None):
    xy = P[:, :2]
    m = xy[keep].mean(axis=0)
    if S is None:
        S = np.cov((xy[keep] - m).T, bias=True)
    n = np.array([-d[1], d[0]])
    n = _toward_robot(m, n)
    d = np.array([n[1], -n[0]])
    t = np.sort((xy[keep] - m) @ d)
    r = (xy[keep] - m) @ n
    gaps = np.diff(t)
    spacing = float(np.median(gaps)) if gaps.size else 0.0
    tol = max(0.15, 4.0 * spacing)
    # the face's ends: walk out from the median point while the gaps stay within tol;
    # a gap wider than 4 spacings is crossed only when at least END_MIN_RUN points
    # follow it within tol (one stray return 12 cm past the end must not widen a face)
    step = 4.0 * spacing
    imed = t.size // 2
    lo = imed
    while lo > 0 and t[lo] - t[lo - 1] <= tol:
        if t[lo] - t[lo - 1] > step and lo - int(np.searchsorted(t, t[lo - 1] - tol, "left")) < END_MIN_RUN:
            break
        lo -= 1
    hi = imed
    while hi < t.size - 1 and t[hi + 1] - t[hi] <= tol:
        if t[hi + 1] - t[hi] > step and int(np.searchsorted(t, t[hi + 1] + tol, "right")) - (hi + 1) < END_MIN_RUN:
            break
        hi += 1
    t_lo = float(t[lo]) - 0.5 * spacing
    t_hi = float(t[hi]) + 0.5 * spacing
    off = float(np.median(r))
    z = P[keep, 2]
    z_lo, z_hi = (float(np.percentile(z, 1)), float(np.percentile(z, 99))) if z.size >= 10 else (
        float(z.min()), float(z.max()))
    cxy = m + 0.5 * (t_lo + t_hi) * d + off * n
    sd_r = float(np.std(r))
    kept = (m + float(t[0]) * d, m + float(t[-1]) * d)  # the outermost inliers, gaps or not
    return {"m": m, "d": d, "n": n, "t_lo": t_lo, "t_hi": t_hi, "off": off,
            "center": np.array([cxy[0], cxy[1], 0.5 * (z_lo + z_hi)]),
            "yaw": float(wrap_yaw(math.atan2(d[1], d[0]))), "width": t_hi - t_lo, "z_lo": z_lo, "z_hi": z_hi,
            "n_points": int(keep.sum()), "S": S, "sd_r": sd_r, "spacing": spacing, "keep": keep, "kept": kept,
            "sum_t2": float(np.sum(((xy[keep] - m) @ d) ** 2))}


def _update_center(p):
    cxy = p["m"] + 0.5 * (p["t_lo"] + p["t_hi"]) * p["d"] + p["off"] * p["n"]
    p["center"] = np.array([cxy[0], cxy[1], p["center"][2]])
    p["width"] = p["t_hi"] - p["t_lo"]


def _ends(p):
    c = p["m"] + p["off"] * p["n"]
    return c + p["t_lo"] * p["d"], c + p["t_hi"] * p["d"]


def _collinear_gap(p, q):
    """Gap along the line between two collinear pieces, or None when not collinear."""
    if yaw_difference(p["yaw"], q["yaw"]) > math.radians(COLLINEAR_DEG):
        return None
    dc = q["center"][:2] - p["center"][:2]
    if abs(float(dc @ p["n"])) > COLLINEAR_OFFSET or abs(float(dc @ q["n"])) > COLLINEAR_OFFSET:
        return None
    _, g0, g1 = _line_gap(p, q)
    return max(0.0, g1 - g0)


def _line_gap(p, q):
    """``(base, g0, g1)``: the stretch of ``p``'s line between the two pieces' facing ends, from
    ``base + g0 d`` to ``base + g1 d`` (``base`` on the line, ``d`` its direction; g1 <= g0 where the
    pieces overlap along it)."""
    d = p["d"]
    base = p["m"] + p["off"] * p["n"]
    ep = sorted(float((e - base) @ d) for e in _ends(p))
    eq = sorted(float((e - base) @ d) for e in _ends(q))
    return base, min(ep[1], eq[1]), max(ep[0], eq[0])


#: a gap between two collinear wall runs wider than GAP_WALL is bridged when this share of its
#: azimuth sector's bins holds a return nearer than the wall's line or on it (the wall goes on
#: behind what stands in front) and at most SHADOW_THROUGH_SHARE of the returns there at the
#: wall's heights went through its line (an opening, or two walls: shifted decoy 6248's wall was
#: two objects either side of a box's 1.6 m shadow)
SHADOW_BINS, SHADOW_MIN_SHARE, SHADOW_THROUGH_SHARE = 10, 0.9, 0.2
#: a return this much nearer than the line (m) stands in front of it; this much farther went through
SHADOW_NEARER_M, SHADOW_THROUGH_M = 0.1, 0.15


def _gap_shadowed(p, q, pol) -> bool:
    """Whether the gap along the line between collinear pieces ``p`` and ``q`` is a shadow: nine
    tenths of its azimuth sector hold a return in front of the line or on it, and few of the returns
    there at the pieces' heights lie behind the line (:data:`SHADOW_BINS`, :data:`SHADOW_MIN_SHARE`,
    :data:`SHADOW_THROUGH_SHARE`).  ``pol``: the scan's :class:`bayesdock.geometry.Polar`."""
    d = p["d"]
    base, g0, g1 = _line_gap(p, q)
    if g1 <= g0:
        return True
    a0, a1 = base + g0 * d, base + g1 * d
    ph0 = math.atan2(a0[1], a0[0])
    sweep = float(wrap_angle(math.atan2(a1[1], a1[0]) - ph0))
    if abs(sweep) < 1e-6:
        return False
    u = ((pol.phi - ph0 + math.pi) % (2.0 * math.pi) - math.pi) / sweep
    inside = (u > 0.0) & (u < 1.0) & (pol.rho > 1e-6)
    if not np.any(inside):
        return False
    phi, rs, us = pol.phi[inside], pol.rho[inside], u[inside]
    # the line's range along each return's azimuth: base + s d = t (cos phi, sin phi)
    den = np.cos(phi) * d[1] - np.sin(phi) * d[0]
    ok = np.abs(den) > 1e-9
    t = np.where(ok, (base[0] * d[1] - base[1] * d[0]) / np.where(ok, den, 1.0), np.inf)
    z_lo, z_hi = min(p["z_lo"], q["z_lo"]), max(p["z_hi"], q["z_hi"])
    z_cross = t * np.tan(pol.eps[inside])  # where each beam crosses the line's vertical plane
    at_wall = ok & (t > 0) & (z_cross >= z_lo) & (z_cross <= z_hi)
    front = at_wall & (rs <= t + SHADOW_NEARER_M)  # in front of the line, or on it
    behind = at_wall & (rs > t + SHADOW_THROUGH_M)
    if behind.sum() > SHADOW_THROUGH_SHARE * max(int(front.sum() + behind.sum()), 1):
        return False
    bins = np.unique(np.minimum((us[front] * SHADOW_BINS).astype(int), SHADOW_BINS - 1))
    return bins.size >= SHADOW_MIN_SHARE * SHADOW_BINS


def _corner_gap(p, q):
    """How far the corner of two pieces at 90 degrees is from their ends: (near, far), or None.

    The corner is where the two lines meet; ``near`` is its distance to the
    nearer end of the piece it is closer to, ``far`` to the other piece's
    nearer end (the part of a face next to the corner can be invisible: seen
    too obliquely for the sensor's incidence limit).
    """
    if abs(yaw_difference(p["yaw"], q["yaw"]) - math.pi / 2) > math.radians(CORNER_DEG):
        return None
    pa0 = p["m"] + p["off"] * p["n"]
    pb0 = q["m"] + q["off"] * q["n"]
    A = np.column_stack([p["d"], -q["d"]])
    if abs(np.linalg.det(A)) < 0.5:
        return None
    s_, _ = np.linalg.solve(A, pb0 - pa0)
    X = pa0 + s_ * p["d"]
    dp = min(float(np.linalg.norm(X - e)) for e in _ends(p))
    dq = min(float(np.linalg.norm(X - e)) for e in _ends(q))
    return min(dp, dq), max(dp, dq)


def _noisy_or(ps):
    q = 1.0
    for p in ps:
        q *= 1.0 - min(max(float(p), 0.0), 1.0)
    return 1.0 - q


# ----------------------------------------------------------------------------
# objects
# ----------------------------------------------------------------------------


def scene_objects(X, components: list[dict], probs: np.ndarray, labels: np.ndarray, geoms=None,
                  max_box_face: float = MAX_BOX_FACE) -> tuple[list, dict]:
    """Objects of one model.

    Parameters
    ----------
    X : ndarray of shape (N, 3)
    components : list of dict
    probs : ndarray of shape (K, 4)
        Class probabilities (order :data:`bayesdock.result.LABELS`).
    labels : ndarray of shape (N,)
        Most responsible component per point (-1 junk).
    geoms : list of dict, optional
        Per component :func:`bayesdock.geometry.component_geometry`: faces then take their
        height from the components' edges and say whether their top was seen (``top_seen``;
        :func:`bayesdock.faces.with_edges`).
    max_box_face : float
        The widest run that may be a box face (m).

    Returns
    -------
    (objects, info)
        The objects (:class:`~bayesdock.values.SceneObject`, walls then boxes then legs, each kind
        most probable first) and what was left out (``errors``, ``dropped``).
    """
    X = np.asarray(X, dtype=float)
    K = len(components)
    probs = np.asarray(probs, dtype=float).reshape(K, len(LABELS))
    lab_of = [LABELS[int(np.argmax(probs[j]))] if K else None for j in range(K)]
    pts = [X[labels == j] for j in range(K)]
    pieces = _pieces(components, pts, lab_of)
    info = {"errors": [j for j in range(K) if lab_of[j] == "error"], "dropped": []}
    info["dropped"] = [j for j in range(K) if lab_of[j] in ("wall", "box") and j not in pieces]
    # 1. collinear runs; 2. boxes: runs meeting at a corner
    runs = _collinear_runs(X, pieces, lab_of)
    run_kind, run_piece = _run_kinds(runs, pieces, pts, probs, max_box_face)
    objects = _wall_objects(runs, run_kind, run_piece, (pts, probs), geoms)
    objects += _box_objects(runs, run_kind, run_piece, (pts, probs), geoms)
    # 3. legs
    objects += _leg_objects(pts, probs, lab_of)
    objects.sort(key=lambda o: (("wall", "box", "leg").index(o.kind), -o.probability))
    return objects, info


def _pieces(components, pts, lab_of) -> dict:
    """The line fit (:func:`fit_piece`) of each component labelled wall or box (those it fits)."""
    pieces = {}
    for j in range(len(components)):
        if lab_of[j] in ("wall", "box"):
            # a patch's yaw is its MAP plane (footprint, lattice and edges weighed); the returns' own
            # line drifts where a patch took a few of its neighbour's returns at a corner
            yaw0 = float(components[j]["yaw"]) if family_of_component(components[j]) == "patch" else None
            p = fit_piece(pts[j], yaw0)
            if p is not None:
                pieces[j] = p
    return pieces


def _collinear_runs(X, pieces, lab_of) -> list:
    """Step 1: the pieces joined into collinear runs (a small gap, or a wall's gap that a nearer
    return shadows)."""
    pj = sorted(pieces)
    uf = UnionFind(len(lab_of))
    pol = None  # the scan's polar coordinates, made once where a wide gap between walls is looked at
    for a_i, a in enumerate(pj):
        for b in pj[a_i + 1:]:
            gap = _collinear_gap(pieces[a], pieces[b])
            if gap is None:
                continue
            both_wall = lab_of[a] == "wall" and lab_of[b] == "wall"
            if both_wall and GAP_WALL < gap and pol is None:
                pol = polar(X)
            if gap <= GAP_ANY or (both_wall and (gap <= GAP_WALL or _gap_shadowed(pieces[a], pieces[b], pol))):
                uf.union(a, b)
    return uf.groups(pj)


def _corner_ok(run_piece, r, s) -> bool:
    """Whether runs r and s meet at a corner (:func:`_corner_gap` within CORNER_GAP, CORNER_GAP_FAR)."""
    g = _corner_gap(run_piece[r], run_piece[s])
    return g is not None and g[0] <= CORNER_GAP and g[1] <= CORNER_GAP_FAR


def _run_kinds(runs, pieces, pts, probs, max_box_face):
    """Each run's kind (wall or box, by its points' class probabilities and its width) and line fit.
    A short, low run labelled wall that meets a box run at a corner is a box face (no wall ends
    below the sensor)."""
    iw, ib = LABELS.index("wall"), LABELS.index("box")
    run_kind, run_piece = {}, {}
    for r_i, run in enumerate(runs):
        P = np.vstack([pts[j] for j in run])
        piece = fit_piece(P) if len(run) > 1 else pieces[run[0]]
        if piece is None:
            continue
        mw = sum(len(pts[j]) * probs[j, iw] for j in run)
        mb = sum(len(pts[j]) * probs[j, ib] for j in run)
        kind = "wall" if (mw >= mb or piece["width"] > max_box_face) else "box"
        run_kind[r_i], run_piece[r_i] = kind, piece
    for r in [r for r in run_kind if run_kind[r] == "wall"]:
        p = run_piece[r]
        if p["width"] <= max_box_face and p["z_hi"] <= BOX_TOP_MAX and any(
                _corner_ok(run_piece, r, s) for s in run_kind if run_kind[s] == "box"):
            run_kind[r] = "box"
    return run_kind, run_piece


def _wall_objects(runs, run_kind, run_piece, data, geoms) -> list[SceneObject]:
    """One wall object per wall run (``data``: each component's points and the class probabilities;
    ``geoms``: the components' geometry or None, :func:`bayesdock.faces.face_of`)."""
    pts, probs = data
    iw = LABELS.index("wall")
    objects = []
    for r in run_kind:
        if run_kind[r] != "wall":
            continue
        run = runs[r]
        p = run_piece[r]
        P = np.vstack([pts[j] for j in run])
        objects.append(SceneObject(kind="wall", center=P.mean(axis=0), yaw=p["yaw"],
                                   probability=_noisy_or(probs[j, iw] for j in run), components=sorted(run),
                                   n_points=int(P.shape[0]), extent=(p["width"], p["z_hi"] - p["z_lo"]),
                                   faces=(face_of(p, run, geoms),)))
    return objects


def _box_objects(runs, run_kind, run_piece, data, geoms) -> list[SceneObject]:
    """Box runs meeting at corners joined into boxes; a box seen as one patch over a corner gets its
    two faces; two faces are refitted at a right angle.  ``data``, ``geoms``: :func:`_wall_objects`'."""
    pts, probs = data
    ib = LABELS.index("box")
    box_runs = [r for r in run_kind if run_kind[r] == "box"]
    ufb = UnionFind(len(runs))
    for i, r in enumerate(box_runs):
        for s in box_runs[i + 1:]:
            if _corner_ok(run_piece, r, s):
                ufb.union(r, s)
    objects = []
    for grp in ufb.groups(box_runs):
        comps_all = sorted(j for r in grp for j in runs[r])
        P = np.vstack([pts[j] for j in comps_all])
        faces = [(run_piece[r], runs[r]) for r in grp]
        face_pts = None
        if len(faces) == 1 and len(runs[grp[0]]) == 1 and (arms := corner_arms(P)) is not None:
            # one patch over a corner: its two faces
            faces = [(fit_piece(A), runs[grp[0]]) for A in arms]
            face_pts = list(arms)
        if len(faces) == 2 and min(f[0]["n_points"] for f in faces) >= 10:
            faces = _perpendicular_refit(faces, face_pts or [np.vstack([pts[j] for j in runs[r]]) for r in grp])
        faces.sort(key=lambda f: -f[0]["n_points"])
        fd = [face_of(f, c, geoms, ends=len(faces) == 1) for f, c in faces]
        objects.append(SceneObject(kind="box", center=P.mean(axis=0), yaw=fd[0].yaw,
                                   probability=_noisy_or(probs[j, ib] for j in comps_all), components=comps_all,
                                   n_points=int(P.shape[0]),
                                   extent=[f.width for f in fd] + [max(f.height for f in fd)], faces=fd))
    return objects


def _leg_objects(pts, probs, lab_of) -> list[SceneObject]:
    """Step 3: leg components within LEG_JOIN of each other joined; each leg centred where most of
    its returns are."""
    il = LABELS.index("leg")
    K = len(lab_of)
    legs = [j for j in range(K) if lab_of[j] == "leg" and len(pts[j]) > 0]
    ufl = UnionFind(K)
    for i, a in enumerate(legs):
        for b in legs[i + 1:]:
            if np.linalg.norm(pts[a][:, :2].mean(axis=0) - pts[b][:, :2].mean(axis=0)) < LEG_JOIN:
                ufl.union(a, b)
    objects = []
    for grp in ufl.groups(legs):
        P = np.vstack([pts[j] for j in grp])
        # the leg where most of its returns are: a stray return or two that its component took in
        # (shifted 6022: 2 of a box 1.2 m off) move neither its centre nor its diameter
        xy = P[:, :2]
        c_xy = np.median(xy, axis=0)
        d = np.linalg.norm(xy - c_xy, axis=1)
        own = d <= LEG_JOIN
        if not np.any(own):
            own = np.ones(len(P), bool)
        c_xy = xy[own].mean(axis=0)
        dia = float(2.0 * np.max(np.linalg.norm(xy[own] - c_xy, axis=1))) if own.sum() > 1 else 0.0
        centre = (float(c_xy[0]), float(c_xy[1]), float(P[own, 2].mean()))
        objects.append(SceneObject(kind="leg", center=centre, yaw=None,
                                   probability=_noisy_or(probs[j, il] for j in grp), components=sorted(grp),
                                   n_points=int(P.shape[0]), extent=(dia, float(np.ptp(P[own, 2])))))
    return objects


#: a patch's returns are two faces meeting at a corner where two lines fit them with a residual sd
#: at most this share of one line's: a flat face's scatter is the range noise, which no cut of its
#: returns halves (one line's sd was 1.0-1.8 times two lines' over the development seeds' single
#: faces, measured by hand on their cached fits, not by a benchmark; shifted 6007's corner: 4.1)
CORNER_SD_RATIO = 0.5


def corner_arms(P: np.ndarray):
    """The returns ``P`` (n, 3) of one component cut into the two faces of a box corner, or None.

    A patch that EM stretched over a box's corner (shifted 6007: 21 returns, 14 on one face and 7
    on the other) gives a line between the two faces.  The returns in azimuth order are cut where
    two lines fit them best (:func:`bayesdock.geometry.split_in_two`); they are a corner where the
    two lines' residual sd is at most :data:`CORNER_SD_RATIO` of one line's, the lines are
    perpendicular within :data:`CORNER_DEG`, and the corner is convex: seen from the sensor (the
    origin), both arms run away from their crossing C (each arm's centroid m has (m - C) . C > 0;
    at a box's corner with both faces in view each face runs along the other's inward normal,
    which points away from a sensor outside both).
    """
    P = np.asarray(P, float).reshape(-1, 3)
    if P.shape[0] < 8 or not np.all(np.isfinite(P)):
        return None
    P = azimuth_order(P)
    cut = best_cut(P)
    if cut is None:
        return None
    b, v2 = cut  # the cut and the two lines' residual variance

    def line(Q):
        m = Q[:, :2].mean(axis=0)
        w, V = np.linalg.eigh(np.cov((Q[:, :2] - m).T, bias=True))
        return m, V[:, 1], max(float(w[0]), 0.0)

    _, _, v1 = line(P)
    if v1 <= 0.0 or math.sqrt(max(v2, 0.0) / v1) > CORNER_SD_RATIO:
        return None
    (ma, da, _), (mb, db, _) = line(P[:b]), line(P[b:])
    if abs(float(da @ db)) > math.sin(math.radians(CORNER_DEG)):  # |cos| of the angle between them
        return None
    # the lines' crossing: ma + s da = mb + u db (perpendicular within CORNER_DEG: never parallel)
    s_, _ = np.linalg.solve(np.column_stack([da, -db]), mb - ma)
    corner = ma + s_ * da
    if float((ma - corner) @ corner) <= 0.0 or float((mb - corner) @ corner) <= 0.0:
        return None
    return P[:b], P[b:]


def _perpendicular_refit(faces, Ps):
    """Refit two faces of a box as perpendicular lines (see the module doc)."""
    (pa, ca), (pb, cb) = faces
    Pa, Pb = Ps
    ka, kb = fit_piece(Pa)["keep"], fit_piece(Pb)["keep"]
    xa, xb = Pa[ka, :2], Pb[kb, :2]
    Sa = np.cov((xa - xa.mean(axis=0)).T, bias=True) * len(xa)
    Sb = np.cov((xb - xb.mean(axis=0)).T, bias=True) * len(xb)
    w, V = np.linalg.eigh(Sa - Sb)
    na = V[:, 0]  # normal of face A = direction of face B
    da = np.array([na[1], -na[0]])
    ga = _piece_geometry(Pa, ka, da)
    gb = _piece_geometry(Pb, kb, na)
    # the corner: where the two lines meet; each face's corner end goes there
    # (points near a corner are often given to the other face's component)
    pa0 = ga["m"] + ga["off"] * ga["n"]
    pb0 = gb["m"] + gb["off"] * gb["n"]
    A = np.column_stack([ga["d"], -gb["d"]])
    if abs(np.linalg.det(A)) > 0.5:
        s_, _ = np.linalg.solve(A, pb0 - pa0)
        corner = pa0 + s_ * ga["d"]
        for g in (ga, gb):
            tc = float((corner - g["m"]) @ g["d"])
            if min(abs(tc - g["t_lo"]), abs(tc - g["t_hi"])) <= CORNER_GAP:
                if abs(tc - g["t_lo"]) < abs(tc - g["t_hi"]):
                    g["t_lo"] = tc
                else:
                    g["t_hi"] = tc
                _update_center(g)
    # the joint fit's yaw uses both faces' residuals
    tot_t2 = ga["sum_t2"] + gb["sum_t2"]
    ga["sum_t2"] = gb["sum_t2"] = tot_t2
    return [(ga, ca), (gb, cb)]


def match_objects(objs_ref, objs) -> list[int | None]:
    """For each reference object, the index of its best match in ``objs`` (same kind, near, similar
    yaw); objects as :class:`~bayesdock.values.SceneObject` values or RESULT.json dictionaries."""
    objs_ref = [SceneObject.from_mapping(o) for o in objs_ref]
    objs = [SceneObject.from_mapping(q) for q in objs]
    out = []
    for o in objs_ref:
        best, best_d = None, math.inf
        for i, q in enumerate(objs):
            if q.kind != o.kind:
                continue
            dxy = float(np.hypot(o.center[0] - q.center[0], o.center[1] - q.center[1]))
            if dxy > MATCH_DIST:
                continue
            if o.yaw is not None and q.yaw is not None:
                tol = math.radians(MATCH_DEG)
                dy = yaw_difference(o.yaw, q.yaw)
                if o.kind == "box":
                    dy = min(dy, abs(math.pi / 2 - dy))
                if dy > tol:
                    continue
            if dxy < best_d:
                best, best_d = i, dxy
        out.append(best)
    return out


def component_geometries(X, comps, lab, diag, pol=None, box_sides=None):
    """Per component geometry, :func:`bayesdock.recognition.geometries` of the returns ``lab`` gives each
    (patches only; None for the Gaussian family; ``box_sides``: the box class's,
    :func:`bayesdock.recognition.side_depth`)."""
    if not comps or not is_patch(comps):
        return None

    return geometries(X, comps, lab, diag, pol, box_sides)


def find_objects(fit: Fit, labelling: Labelling, X, posterior=None, *, box_sides=None, previous=None,
                 labels=None, geoms=None, box_target=None) -> Interpretation:
    """The scene's objects of a labelled fit: a new :class:`~bayesdock.values.Interpretation`.

    ``box_sides``: the box class's sides (m; default :data:`bayesdock.target.BOX_SIDES`; a target size
    may widen it): a run up to the largest plus :data:`FACE_SLACK` may be a box face.  ``box_target``:
    the target's ``(W, D, H, tolerance)`` (:attr:`bayesdock.target.Target.box_target`) for the
    model set's class probabilities.
    ``previous``: the last scan's components in this frame (class priors of the model set's models).
    ``labels``, ``geoms``: each point's component and the components' geometry, where the caller has them.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    comps = list(fit.components)
    diag = fit.diagnostics
    box_sides = tuple(box_sides or BOX_SIDES)
    max_box_face = box_sides[1] + FACE_SLACK
    lab = assign_points(X, comps, fit.junk_weight, diag) if labels is None else labels
    pol = polar(X)
    gv = geoms if geoms is not None else component_geometries(X, comps, lab, diag, pol, box_sides)
    objs, info = scene_objects(X, comps, np.array(labelling.probs), lab, gv, max_box_face)
    if gv:
        view = sensor_view(diag)
        objs = [dataclasses.replace(o, faces=tuple(with_ends_seen(f, pol, view) for f in o.faces))
                if o.kind == "box" else o for o in objs]
    models = model_set(posterior)
    if models and objs:
        objs = _model_set_probabilities(objs, X, models, pol,
                                        {"diagnostics": diag, "box_sides": box_sides, "previous": previous,
                                         "box_target": box_target})
        info["probability_from"] = f"posterior model set ({len(models)} models)"
    else:
        info["probability_from"] = "EM fit: noisy-or of the components' class probabilities"
    return Interpretation(tuple(objs), info)


def _model_set_probabilities(objs, X, models, pol, opts) -> list[SceneObject]:
    """The objects with their probability over the model set (the weight of the models that have a
    matching object, times its probability there; the MAP model's kept as ``probability_map_model``)
    and the matching objects' faces per model (``model_faces``)."""
    diag, box_sides = opts["diagnostics"], opts["box_sides"]
    max_box_face = box_sides[1] + FACE_SLACK
    acc = np.zeros(len(objs))
    model_faces = [[] for _ in objs]
    for w, mcomps, mjunk in models:
        labm = assign_points(X, mcomps, mjunk, diag)
        gm = component_geometries(X, mcomps, labm, diag, pol, box_sides)
        Pm, _ = classify_components(X, mcomps, labm, junk_weight=mjunk, geoms=gm, **opts)
        om, _ = scene_objects(X, mcomps, Pm, labm, gm, max_box_face)
        for i, k in enumerate(match_objects(objs, om)):
            if k is not None:
                acc[i] += w * om[k].probability
                if om[k].faces:
                    model_faces[i].append(ModelFaces(weight=float(w), faces=om[k].faces))
    return [dataclasses.replace(o, probability=float(p), probability_map_model=o.probability,
                                model_faces=tuple(mf) or None) for o, p, mf in zip(objs, acc, model_faces, strict=True)]


def objects_into_result(res: dict, X, posterior=None, **options) -> dict:
    """:func:`find_objects` for a RESULT.json dictionary: fills ``res["objects"]`` and
    ``diagnostics.interpret`` in place from the components and their ``label_probs`` (for scripts
    that hold a result file; the pipeline passes values).  ``options``: :func:`find_objects`'."""
    found = find_objects(fit_from_result(res), labelling_from_result(res), X, posterior, **options)
    return fill_objects(res, found)
