"""A wall's or a box's vertical faces as :class:`~bayesdock.values.Face` values (a step of
:mod:`bayesdock.interpret`).

:func:`face_of` makes a face of a piece's or a run's line fit (:func:`bayesdock.interpret.fit_piece`'s
dictionary): its centre, yaw, normal toward the robot, width, height and points, and the line
fit's scatter that the planner's ``goal_sd`` reads (``sd_offset``, ``sd_yaw``, ``sd_along``).
Given the components' geometry (:func:`bayesdock.recognition.geometries`, patch family) the face
then takes its height and top from the patches' edges (:func:`with_edges`; the points' spread
undercounts sparse rings), its centre's error along it from the lattice columns at its ends, and,
for a box seen on one face, its ends from the patches' edges where those bridge a shadow.
:func:`with_ends_seen` says whether a face's two ends were seen (the width is then complete).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bayesdock.geometry import extent_sd, polar
from bayesdock.recognition import segment_end_status
from bayesdock.values import Face

__all__ = ["face_of", "with_edges", "with_ends_seen", "face_ends_seen", "line_sd", "CLEAN_PATCH_SD"]

#: a patch whose returns scatter less than this across it (m) holds one surface: its edges may widen a face
CLEAN_PATCH_SD = 0.03


def line_sd(p: dict) -> tuple[float, float, float]:
    """Delta-method sds of a fitted line (a :func:`bayesdock.interpret.fit_piece` dictionary): offset,
    yaw, centre along the line."""
    n = max(p["n_points"], 2)
    sd_r = max(p["sd_r"], 0.005)
    sd_off = sd_r / math.sqrt(n)
    sd_yaw = sd_r / math.sqrt(max(p["sum_t2"], 1e-6))
    sd_along = max(p["spacing"], 0.005) / math.sqrt(6.0)  # two ends, each uniform over one spacing
    return sd_off, sd_yaw, sd_along


def face_of(p: dict, comps, geoms=None, ends: bool = False) -> Face:
    """The face of the line fit ``p`` (:func:`bayesdock.interpret.fit_piece`) of the components ``comps``.

    ``geoms``: the components' geometry, by component index (None for the Gaussian family: the
    face then keeps its line fit's outermost inliers, ``kept_ends``); with it the face takes its
    edges (:func:`with_edges`; ``ends``: its ends along it too, for a box seen on one face).
    """
    sd_off, sd_yaw, sd_along = line_sd(p)
    face = Face(center=p["center"], yaw=p["yaw"], normal=(float(p["n"][0]), float(p["n"][1]), 0.0),
                width=float(p["width"]), height=float(p["z_hi"] - p["z_lo"]), n_points=p["n_points"],
                components=sorted(comps), sd_offset=sd_off, sd_yaw=sd_yaw, sd_along=sd_along)
    if geoms is None:
        return dataclasses.replace(face, extra={"kept_ends": [[float(v) for v in e] for e in p["kept"]]})
    return with_edges(face, [geoms[j] for j in face.components], p["kept"] if ends else None)


def _patch_ends(face: Face, gs: list[dict], kept) -> tuple[tuple, float] | None:
    """The face's centre and width with its ends at its patches' edges, or None where they do not widen it.

    The patches' edges, cut back to the face's outermost inliers ``kept`` (plus half a cell), bridge
    a gap that something in front shadows, where the run of returns stops; only patches of one
    surface (returns within :data:`CLEAN_PATCH_SD` of the plane) do.
    """
    if not (all("ends" in g and g["thickness"] <= CLEAN_PATCH_SD for g in gs) and kept is not None and len(kept)):
        return None
    c = np.asarray(face.center[:2], float)
    d = np.array([math.cos(face.yaw), math.sin(face.yaw)])
    t = [float((np.asarray(e, float) - c) @ d) for g in gs for e in g["ends"]]
    k = sorted(float((np.asarray(e, float) - c) @ d) for e in kept)
    cell = max(g["cell_az"] for g in gs)
    # no further than the face's own outermost inliers (plus half a cell): a patch that took in
    # returns of something behind it does not widen the face
    t_lo, t_hi = max(min(t), k[0] - 0.5 * cell), min(max(t), k[1] + 0.5 * cell)
    if t_hi - t_lo <= face.width:
        return None
    mid = c + 0.5 * (t_lo + t_hi) * d
    return (float(mid[0]), float(mid[1]), float(face.center[2])), float(t_hi - t_lo)


def _edge_intervals(gs: list[dict], top: dict) -> dict:
    """Where the face's top and bottom can lie between the rings that hit it and the next ones out
    (None: unbounded, past the field of view or behind an occluder;
    :func:`bayesdock.geometry.edge_intervals`); a floor found in the scan is where the bottom stands."""
    ti = [g["top_interval"] for g in gs if "top_interval" in g]
    bi = [g["bottom_interval"] for g in gs if "bottom_interval" in g]
    if not (ti and bi):
        return {}
    t = max(ti, key=lambda v: v[0])
    b = min(bi, key=lambda v: v[1])
    f = top.get("floor_interval")
    if f is not None and max(b[0], f[0]) <= min(b[1], f[1]):  # a box stands on the floor
        b = [max(b[0], f[0]), min(b[1], f[1])]
    return {"top_interval": [float(t[0]), float(t[1]) if math.isfinite(t[1]) else None],
            "bottom_interval": [float(b[0]) if math.isfinite(b[0]) else None, float(b[1])]}


def with_edges(face: Face, gs: list[dict], kept=None) -> Face:
    """A face with its height and top from its components' edges ``gs`` (the points' spread undercounts
    sparse rings); the face as it is where none has a geometry.

    ``kept``: the line fit's outermost inliers, for a box seen on one face: its ends along the
    face are then its patches' edges where those widen it (:func:`_patch_ends`).
    """
    gs = [g for g in gs if g]
    if not gs:
        return face
    new = {}
    ends = _patch_ends(face, gs, kept) if kept is not None else None
    if ends is not None:
        new["center"], new["width"] = ends
    lo = min(g["z_bottom"] for g in gs)
    hi = max(g["z_top"] for g in gs)
    top = max(gs, key=lambda g: g["z_top"])
    new.update(height=float(max(face.height if face.height is not None else 0.0, hi - lo)), z_bottom=float(lo),
               z_top=float(hi), top_seen=bool(top["top_seen"]),
               # an edge is known to about one lattice cell; a box stands on the floor, so a seen top gives its height
               cell_along=float(top["cell_az"]), cell_up=float(top["cell_el"]))
    extra = {"bottom_seen": not any(g["bottom_cut"] for g in gs)}
    # each end lies somewhere in the azimuth column past its last return, uniformly, and the range
    # noise moves its last return along the face too: the seen extent's error of
    # :func:`bayesdock.geometry.extent_sd`, sqrt(col^2 / 6 + EDGE_NOISE_M^2) for the two ends,
    # so each end's variance is col^2 / 12 + EDGE_NOISE_M^2 / 2 and the centre's, half their mean,
    # col^2 / 24 + EDGE_NOISE_M^2 / 4 (col: one azimuth cell along the face, stretched by the
    # incidence).  The line fit's spacing, read across interleaved rings, says nothing of the ends
    # (dev 6000-6029: errors along the face 2-5 times that sd).  Without the range noise term,
    # faces near the sensor, many columns wide, had their centre known to 3 mm and erred by 1 cm
    # (decoy 6230-6259: 4 of 22 docks beyond 2 sd; benchmarks/domain_shift.py's "goal within 2 sd")
    c = np.asarray(new.get("center", face.center)[:2], float)
    r = float(np.linalg.norm(c))
    if r > 1e-6:
        cos_inc = abs(float(np.asarray(face.normal[:2], float) @ (-c / r)))
        col = new["cell_along"] / max(cos_inc, 0.2)
        extra["column_spacing"] = float(col)
        new["sd_along"] = float(max(face.sd_along if face.sd_along is not None else 0.0, 0.5 * extent_sd(col)))
    if top["floor_z"] is not None:
        new["height_above_floor"] = float(hi - top["floor_z"])
    new.update(_edge_intervals(gs, top))
    return dataclasses.replace(face, **new, extra={**{k: v for k, v in face.extra.items() if k != "kept_ends"},
                                                   **extra})


def _end_status(face: Face, X, view: dict) -> list[str]:
    c = np.asarray(face.center[:2], float)
    d = np.array([math.cos(face.yaw), math.sin(face.yaw)])
    half = 0.5 * face.width
    h = face.height if face.height is not None else 0.0
    z_lo = face.z_bottom if face.z_bottom is not None else face.center[2] - 0.5 * h
    z_hi = face.z_top if face.z_top is not None else face.center[2] + 0.5 * h
    return segment_end_status(c - half * d, c + half * d, z_lo, z_hi, polar(X), view)


def with_ends_seen(face: Face, X, view: dict) -> Face:
    """The face with whether its ends were seen: ``end_status`` (``"seen"`` or ``"hidden"`` for the
    ends at ``center -/+ width/2`` along its yaw, :func:`bayesdock.recognition.end_status`) and
    ``width_complete`` (both seen).

    An end is hidden where something nearer may hide more of the face (returns nearer than the
    face just past the end, or an empty stretch of beams ending at nearer returns), where it is
    at the field of view's edge or in its edge rings, or where the beams graze the face there;
    :func:`bayesdock.recognition.end_status` has the thresholds.  ``view``:
    :func:`bayesdock.geometry.sensor_view`; ``X``: the scan's points or their
    :class:`bayesdock.geometry.Polar`.
    """
    st = _end_status(face, X, view)
    return dataclasses.replace(face, end_status=st, width_complete=all(s != "hidden" for s in st))


def face_ends_seen(face: dict, X, view: dict) -> bool:
    """Whether both ends of a face (a RESULT.json face dictionary) were seen (:func:`with_ends_seen`);
    sets ``face["end_status"]`` and ``face["width_complete"]`` in place (for scripts)."""
    st = _end_status(Face.from_mapping(face), X, view)
    ok = all(s != "hidden" for s in st)
    face["end_status"] = st
    face["width_complete"] = bool(ok)
    return ok
