r"""Recognition from geometry a sensor cannot fake: class probabilities from physical extents.

The learned classifier (:mod:`bayesdock.classify`) draws its class boundaries where its
training scenes ended: sizes, ranges, point counts and fill fractions of one simulated
sensor.  This module labels a component from what does not depend on the sensor or on the
training set, each read off the component's edges (a patch's, or a Gaussian's uniform
equivalent :math:`\pm\sqrt{3a}`, :math:`\pm\sqrt{3b}`) and the sensor's lattice:

=================  ==========================================================================
``width``           seen extent along the plane (m): the component's edges, cut back to its
                    returns' span plus half a lattice cell at each end (a stray return or two
                    past a gap of more than four cells does not count)
``height``          seen extent up (m), likewise
``top_seen``        the top edge lies inside the field of view: below the highest channel's
                    reach at the component's range by more than one ring (walls rise out of
                    view, boxes and legs end inside it)
``bottom_gap``      bottom edge above the floor (m); ``bottom_cut`` when the lowest channel
                    does not reach the floor at that range (the gap then says nothing)
``thickness``       sd of the returns across the plane (m): a plane is as thin as the range
                    noise, a clustering error is not
``gap``             share of the azimuth span that is an unexplained gap (no return across
                    any ring, and no nearer return to cast it as a shadow)
``ends_seen``       both ends along the plane were seen (:func:`end_status`): the beams just
                    past each end met nothing nearer, no coplanar neighbour continues the
                    surface, and the end is inside the field of view; the seen width is then the
                    object's (None where not measured)
``through``         returns inside the component's footprint (on each ring, the beams between its
                    returns' azimuths) that lie well behind its plane: those beams went
                    through where the surface would be (:func:`through_returns`); a surface
                    lets through at most a small share (its edges misjudged by a cell), a
                    clustering error that spans two things or junk lets most through
``side``            past each seen end, where a box's side would face the beams
                    (:func:`side_returns`): the returns on that side's plane, those that went
                    through where it would be, and the beams it would meet; a box's face ends at
                    its side (a share of the beams ~ U[0.1, 1] returns there), a wall panel's end
                    has none (a share ~ U[0, 0.2]: something at a right angle by chance)
``fill``            returns per beam of the footprint (``beams``: width and height in lattice
                    cells): a surface returns most beams that meet it (n of B beams ~
                    Binomial(B, q), q uniform on [``SURFACE_MIN_FILL``, 1]); a component
                    stretched over scattered returns does not (q uniform on [0, 1])
=================  ==========================================================================

Class-conditional likelihoods are set from the physical definitions of the classes, not
fitted (:data:`CLASSES`; their edges as soft as a seen extent's error, :func:`edge_scale`):

* **box face**: a face of a cuboid standing on the floor with sides in
  :data:`bayesdock.target.BOX_SIDES`; seen whole (the seen width uniform on the side range) or
  in part (uniform below the true width: density :math:`\int_{\max(w, lo)}^{hi} dW / (W (hi - lo))`),
  whole with probability :data:`WHOLE_IF_ENDS_SEEN` where both ends were seen,
  :data:`WHOLE_IF_ENDS_HIDDEN` where not (:data:`BOX_WHOLE`, and a part uniform on [0, hi],
  where unknown);
  the top is seen when the box is lower
  than the channel's reach (the share of box heights that are);
* **wall**: at least :data:`WALL_MIN_WIDTH` wide and up to 30 m (log-uniform) where seen whole,
  and in part any width below that (the same weights of whole and part as a box face; where
  the ends are unknown, log-uniform from 0.1 m: a wall is often seen in part), at least 0.5 m tall,
  its top seen only where it is lower than the reach;
* **leg**: a vertical line, seen width at most 0.1 m plus one azimuth cell, 0.2-1.5 m tall;
* **error** (a clustering error): any width and height, floating or not, thick or not, its
  returns as sparse as they come.

Every surface class asks for a plane (returns within :data:`PLANE_MAX_SD` of it) that returns at
least :data:`SURFACE_MIN_FILL` of its footprint's beams and lets at most
:data:`THROUGH_MAX_SHARE` of the footprint's returns through: with :math:`n` returns of its
own and :math:`m` behind it, :math:`m \sim \mathrm{Binomial}(n + m, q)` with
:math:`q \sim U[0, q_{max}]` for a surface and :math:`U[0, 1]` for an error, whose marginals'
ratio is :math:`I_{q_{max}}(m + 1, n + 1) / q_{max}` (the regularised incomplete beta
function).  Free space seen through a component is what a sensor cannot fake: a leg and two
stray returns joined into one component (the closed loop's first scan of shifted 6031) let 26
returns through 5.

The posterior is :math:`p(O \mid g) \propto p(O) \prod_f p(g_f \mid O)` with the features
independent given the class, and priors :data:`CLASS_PRIOR`.  A short wall and a box face
seen alone are geometrically alike; the probabilities then say so (the object stage adds the
evidence of a perpendicular neighbour: :mod:`bayesdock.interpret`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bayesdock.plane import wrap_angle, yaw_difference
from bayesdock.result import LABELS
from bayesdock.sensor import DEFAULT_SENSOR, Sensor, sensor_coordinates
from bayesdock.target import BOX_SIDES, WHOLE_IF_ENDS_HIDDEN, WHOLE_IF_ENDS_SEEN

__all__ = ["component_geometry", "extents", "geometric_probs", "CLASS_PRIOR", "floor_estimate", "sensor_view",
           "GEOMETRIC_FEATURES", "previous_class_prior", "with_class_prior", "Polar", "polar", "geometries",
           "end_status", "segment_end_status", "through_returns", "azimuth_order", "best_cut", "split_in_two",
           "SIDE_MIN_POINTS"]

GEOMETRIC_FEATURES = ("width", "height", "top_seen", "bottom_gap", "bottom_cut", "thickness", "gap", "fill",
                      "range", "ends_seen", "through")
#: class priors (wall, box, leg, error)
CLASS_PRIOR = {"wall": 0.3, "box": 0.3, "leg": 0.3, "error": 0.1}
#: walls: seen widths log-uniform on this range (m), heights on this one
WALL_WIDTHS = (0.2, 30.0)
WALL_HEIGHTS = (0.5, 3.0)
#: legs: diameter at most this (m), height range (m)
LEG_MAX_WIDTH = 0.1
LEG_HEIGHTS = (0.2, 1.5)
#: a box face seen whole (else its seen width is anywhere below its true one)
BOX_WHOLE = 0.75
#: with a target size, the prior share of boxes that are the target (the rest: any box of the
#: generic range); half and half says nothing about how many other boxes a scene holds
TARGET_SHARE = 0.5
#: each side of a two-line cut of returns (:func:`best_cut`) holds at least this many returns
SIDE_MIN_POINTS = 4
#: a wall seen whole is at least this wide (m; the issue's walls "from 0.5 m")
WALL_MIN_WIDTH = 0.5
#: a surface returns at least this share of the beams of its footprint (dark or grazing ones few)
SURFACE_MIN_FILL = 0.1
#: a surface's returns leave no unexplained gap wider than this share of its span
MAX_GAP_SHARE = 0.15
#: a plane's returns scatter across it by the range noise, at most this (m)
PLANE_MAX_SD = 0.04
#: a return in a surface's footprint this much behind its plane (m, plus three times the
#: returns' scatter across it) went through where the surface would be
THROUGH_M = 0.15
#: of the footprint's returns (the component's own and those behind it), a surface lets at most
#: this share through (a share q ~ U[0, THROUGH_MAX_SHARE]; a clustering error's q ~ U[0, 1])
THROUGH_MAX_SHARE = 0.2


class Polar(NamedTuple):
    """A scan's points seen from the sensor: azimuth, elevation (rad) and horizontal range (m)."""

    phi: np.ndarray
    eps: np.ndarray
    rho: np.ndarray


def _side_scatter(S1, S2, n):
    """Smallest eigenvalue of the 2x2 scatter from sums S1 (x, y) and S2 (xx, xy, yy) of n points."""
    mx, my = S1[..., 0] / n, S1[..., 1] / n
    cxx = S2[..., 0] / n - mx * mx
    cxy = S2[..., 1] / n - mx * my
    cyy = S2[..., 2] / n - my * my
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    return 0.5 * tr - np.sqrt(np.maximum(0.25 * tr * tr - det, 0.0))


def azimuth_order(P: np.ndarray) -> np.ndarray:
    """Returns ``P`` (n, 3) sorted by azimuth about their mean bearing (no wrap at +-pi: the bearings'
    circular mean, not the median of their angles, which sits opposite returns split across -pi/pi)."""
    az = np.arctan2(P[:, 1], P[:, 0])
    ref = float(np.angle(np.mean(np.exp(1j * az))))
    return P[np.argsort(np.angle(np.exp(1j * (az - ref))))]


def split_in_two(P: np.ndarray) -> int | None:
    """The cut of returns ``P`` (n, 3), in azimuth order, into two runs that two lines fit best:
    the number of returns before the cut in that order (None where no cut leaves
    :data:`SIDE_MIN_POINTS` on each side)."""
    cut = best_cut(P)
    return None if cut is None else cut[0]


def best_cut(P: np.ndarray) -> tuple[int, float] | None:
    r""":func:`split_in_two`'s cut and the two lines' residual variance there (the summed
    :math:`n_i \lambda_{\min}(S_i)` over n), or None."""
    n = P.shape[0]
    if n < 2 * SIDE_MIN_POINTS:
        return None
    xy = P[:, :2] - P[:, :2].mean(axis=0)
    q = np.column_stack([xy, xy[:, 0] ** 2, xy[:, 0] * xy[:, 1], xy[:, 1] ** 2])
    c = np.cumsum(q, axis=0)
    tot = c[-1]
    b = np.arange(SIDE_MIN_POINTS, n - SIDE_MIN_POINTS + 1)
    left, right = c[b - 1], tot - c[b - 1]
    cost = b * _side_scatter(left[:, :2], left[:, 2:], b) + (n - b) * _side_scatter(right[:, :2], right[:, 2:], n - b)
    i = int(np.argmin(cost))
    return int(b[i]), float(cost[i]) / n


def polar(X) -> Polar:
    """:class:`Polar` of points ``X`` (N, 3) (:func:`bayesdock.sensor.sensor_coordinates`); a Polar passes through."""
    if isinstance(X, Polar):
        return X
    phi, eps, r = sensor_coordinates(np.asarray(X, float).reshape(-1, 3))
    return Polar(phi, eps, r * np.cos(eps))


def sensor_view(diagnostics: dict | None) -> dict:
    """The sensor's lattice from a result's diagnostics (:class:`bayesdock.sensor.Sensor`).

    Keys ``azimuth_step``, ``elevation_step``, ``elevation_min``, ``elevation_max``,
    ``azimuth_min``, ``azimuth_max`` (rad) and ``full_turn``; where the result names no sensor,
    the classifier's default (:data:`bayesdock.sensor.DEFAULT_SENSOR`) with a whole turn.
    """
    d = diagnostics or {}
    s = d.get("sensor") or (d.get("preprocess") or {}).get("sensor")
    if isinstance(s, dict) and s:
        sen = Sensor.from_dict(s)
        lo, hi = (min(sen.channels), max(sen.channels)) if len(sen.channels) > 1 else (
            sen.elevation_min, sen.elevation_max)
        view = {"azimuth_step": sen.azimuth_step, "elevation_step": sen.elevation_step, "elevation_min": lo,
                "elevation_max": hi, "azimuth_min": sen.azimuth_min, "azimuth_max": sen.azimuth_max,
                "full_turn": sen.full_turn}
    else:
        D = DEFAULT_SENSOR
        lo, hi = math.radians(D["elev_min_deg"]), math.radians(D["elev_max_deg"])
        view = {"azimuth_step": math.radians(D["hres_deg"]), "elevation_step": (hi - lo) / max(D["channels"] - 1, 1),
                "elevation_min": lo, "elevation_max": hi, "azimuth_min": -math.pi, "azimuth_max": math.pi,
                "full_turn": True}
    view["elevation_step"] = max(float(view["elevation_step"]), 1e-4)
    view["azimuth_step"] = max(float(view["azimuth_step"]), 1e-5)
    return view


def floor_estimate(points: np.ndarray, diagnostics: dict | None) -> float | None:
    """The floor's height: preprocessing's ``floor_z``, else the lowest returns (objects stand on it)."""
    d = diagnostics or {}
    fz = (d.get("preprocess") or {}).get("floor_z")
    if isinstance(fz, (int, float)) and math.isfinite(fz):
        return float(fz)
    P = np.asarray(points, float).reshape(-1, 3)
    if P.shape[0] < 10:
        return None
    return float(np.percentile(P[:, 2], 0.5))


def floor_interval(gs: list[dict]) -> list[float]:
    """``[lo, hi]``: where an unseen floor can lie, from the components' bottom edges.

    Every return lies above the floor, so it is no higher than the lowest of the components'
    bottom returns (of those with three or more).  A surface standing on the floor has its
    bottom there, so the floor is no lower than the highest of their ``bottom_interval`` lower
    bounds (the next ring below missed the surface, :func:`edge_intervals`) -- counting only
    the surfaces that can reach the floor (lower bound at or below that highest floor): one
    that ends above the lowest return elsewhere stands on something else.  ``lo`` is -inf
    where no ring below bounds any surface; both are +-inf without components.
    """
    bis = [g["bottom_interval"] for g in gs if g.get("n_points", 0) >= 3 and "bottom_interval" in g]
    if not bis:
        return [-math.inf, math.inf]
    hi = min(float(b[1]) for b in bis)
    lows = [float(b[0]) for b in bis if float(b[0]) <= hi]
    return [max(lows, default=-math.inf), hi]


def extents(comp: dict):
    """A component's extent in its own frame, ((along lo, hi), (up lo, hi)): the patch's, or the Gaussian's
    uniform-equivalent +-sqrt(3a), +-sqrt(3b) about its mean."""
    e = comp.get("extent")
    if e:
        return (float(e["along"][0]), float(e["along"][1])), (float(e["up"][0]), float(e["up"][1]))
    ha, hb = math.sqrt(3.0 * max(float(comp["a"]), 0.0)), math.sqrt(3.0 * max(float(comp["b"]), 0.0))
    return (-ha, ha), (-hb, hb)


def _rel_az(phi, ref: float):
    """Azimuths ``phi`` relative to ``ref``, wrapped into [-pi, pi)."""
    return (phi - ref + math.pi) % (2 * math.pi) - math.pi


def _ring_rows(eps: np.ndarray, el_step: float) -> list[np.ndarray]:
    """Indices of returns grouped into rows of one ring: sorted by elevation, cut where consecutive
    elevations differ by more than half a ring spacing."""
    order = np.argsort(eps)
    return np.split(order, np.nonzero(np.diff(eps[order]) > 0.5 * el_step)[0] + 1)


def _plane_range(phi, mu, yaw: float, min_cos: float):
    """``(ok, s)``: the horizontal range ``s`` at which beams of azimuth ``phi`` meet the vertical
    plane through ``mu`` at ``yaw``; ``ok`` where the beam meets it at an incidence whose cosine
    exceeds ``min_cos`` (``s`` is inf elsewhere; a plane behind the sensor gives s <= 0)."""
    nrm = np.array([-math.sin(yaw), math.cos(yaw)])
    c = float(nrm @ np.asarray(mu, float)[:2])
    cos_n = nrm[0] * np.cos(phi) + nrm[1] * np.sin(phi)  # the beam's direction against the normal
    ok = np.abs(cos_n) > min_cos
    return ok, np.where(ok, c / np.where(ok, cos_n, 1.0), np.inf)


#: a gap in a component's returns wider than this many azimuth cells is looked at
GAP_CELLS = 4.0


def unexplained_gap(P: np.ndarray, X: np.ndarray | None, az_step: float, plane=None,
                    el_step: float | None = None) -> float:
    """Share of a component's azimuth span that is a gap no nearer return explains.

    The returns of all rings are projected on azimuth; a gap wider than :data:`GAP_CELLS`
    cells, with at least three returns and a tenth of them on either side, and with no return
    nearer than the component inside it (a shadow) is unexplained: the component then spans
    two things, not one surface (a dropout leaves no gap across every ring).  ``X``: all the scan's
    points, or their :class:`Polar` (None: every gap is unexplained).

    ``plane`` ``(mu, yaw)`` (and ``el_step``): a gap is explained too where every ring of the
    component's returns would leave the surface there -- at the plane's range in the gap's
    middle the ring passes above the highest of the returns or below the lowest.  A ring that
    grazes a face's top edge meets the face only where it is far enough to dip under the edge (a
    0.3 m box face 1 m away, one ring: closed loop, shifted 6000, read as two things).
    """
    P = np.asarray(P, float).reshape(-1, 3)
    if P.shape[0] < 3:
        return 0.0
    az = np.arctan2(P[:, 1], P[:, 0])
    ref = float(np.angle(np.mean(np.exp(1j * az))))
    a = np.sort(_rel_az(az, ref))
    span = float(a[-1] - a[0])
    if span <= 0:
        return 0.0
    gaps = np.diff(a)
    wide = np.nonzero(gaps > GAP_CELLS * az_step)[0]
    if wide.size == 0:
        return 0.0
    r_comp = float(np.median(np.hypot(P[:, 0], P[:, 1])))
    off_face = None
    if plane is not None and el_step is not None:
        pp = polar(P)
        rows = [float(np.median(pp.eps[r])) for r in _ring_rows(pp.eps, el_step)]
        z_lo, z_hi = float(P[:, 2].min()), float(P[:, 2].max())

        def off_face(phi):
            ok, rng = _plane_range(np.array([phi]), plane[0], plane[1], 1e-3)
            if not ok[0] or rng[0] <= 0:
                return False
            return all(not (z_lo <= rng[0] * math.tan(e) <= z_hi) for e in rows)
    if X is not None:
        pol = polar(X)
        xa = _rel_az(pol.phi, ref)
        xr = pol.rho
    lost = 0.0
    n = a.size
    for i in wide:
        if min(i + 1, n - i - 1) < max(3, 0.1 * n):
            continue  # a stray return or two off the end is no second thing
        lo, hi = a[i], a[i + 1]
        if X is not None:
            inside = (xa > lo + 0.5 * az_step) & (xa < hi - 0.5 * az_step)
            if np.sum(xr[inside] < r_comp - 0.1) >= 0.5 * (hi - lo) / az_step:
                continue  # a nearer surface shadows it
        if off_face is not None and off_face(ref + 0.5 * (lo + hi)):
            continue  # the rings leave the surface there, over its top or under its bottom
        lost += float(hi - lo)
    return lost / span


def through_returns(P: np.ndarray, mu, yaw: float, pol: "Polar", view: dict, thickness: float = 0.0) -> int:
    """How many of the scan's returns went through a vertical component's footprint.

    The footprint is read ring by ring: the component's returns ``P`` are grouped into rows of
    one elevation (within half a ring spacing), and in every row that holds at least two of
    them the footprint is the azimuth interval they span (without up to two stray ones at
    either end, :func:`_trimmed_range`), inset by half an azimuth cell at each end.  A return of
    the scan (``pol``, its :class:`Polar`) on that row (within a quarter ring) and inside that
    interval whose horizontal range exceeds the plane's range along its beam (the vertical
    plane through ``mu`` at ``yaw``) by more than :data:`THROUGH_M` plus three times
    ``thickness`` met nothing where the surface would be.  Beams that meet the plane at more
    than 80 degrees of incidence are not counted (there the plane's range is ill-defined),
    nor are the component's own returns (``P`` is part of the scan).  Returns nearer than the
    plane (an occluder) and missing returns (dropouts) are no evidence either way; neither are
    rows with a single return (a stray return on another ring spans no footprint).
    """
    P = np.asarray(P, float).reshape(-1, 3)
    if P.shape[0] < 2:
        return 0
    az_step, el_step = float(view["azimuth_step"]), float(view["elevation_step"])
    pp = polar(P)
    ref = float(np.angle(np.mean(np.exp(1j * pp.phi))))
    own_a = _rel_az(pp.phi, ref)
    # the scan's returns within the component's whole azimuth and elevation span, once (each row's
    # footprint lies inside it)
    near = (np.abs(pol.eps - 0.5 * (pp.eps.min() + pp.eps.max())) <= 0.5 * (pp.eps.max() - pp.eps.min()) + el_step)
    all_a = _rel_az(pol.phi[near], ref)
    inside = (all_a >= own_a.min()) & (all_a <= own_a.max())
    idx = np.nonzero(near)[0][inside]
    all_a = all_a[inside]
    pol = Polar(pol.phi[idx], pol.eps[idx], pol.rho[idx])
    margin = THROUGH_M + 3.0 * float(thickness)

    def behind(phi, rho):
        ok, s = _plane_range(phi, mu, yaw, math.cos(math.radians(80.0)))
        return int(np.sum(ok & (s > 0) & (rho > s + margin)))

    m = 0
    for rows in _ring_rows(pp.eps, el_step):
        if rows.size < 2:
            continue
        a_lo, a_hi = _trimmed_range(own_a[rows], az_step)
        a_lo, a_hi = a_lo + 0.5 * az_step, a_hi - 0.5 * az_step
        if a_hi <= a_lo:
            continue
        e_lo, e_hi = float(pp.eps[rows].min()) - 0.25 * el_step, float(pp.eps[rows].max()) + 0.25 * el_step
        sel = (all_a > a_lo) & (all_a < a_hi) & (pol.eps > e_lo) & (pol.eps < e_hi)
        mine = (own_a > a_lo) & (own_a < a_hi) & (pp.eps > e_lo) & (pp.eps < e_hi)
        m += max(behind(pol.phi[sel], pol.rho[sel]) - behind(pp.phi[mine], pp.rho[mine]), 0)
    return m


#: share of the beams on the ring past an edge that must return nearer than the plane for that
#: edge to count as hidden by an occluder (the surface may go on behind it)
EDGE_OCCLUDED_SHARE = 0.3


def edge_intervals(P: np.ndarray, mu, yaw: float, pol: "Polar", view: dict, thickness: float = 0.0):
    """Where a vertical component's top and bottom edges can lie, from the ring lattice.

    A ring that hits the surface puts its edge above (below) that ring's returns; the next ring
    out, if the field of view has one and it met nothing nearer or on the plane, missed the
    surface, so the edge lies before it.  Returns ``((top_lo, top_hi), (bottom_lo, bottom_hi))`` (m, sensor frame):
    the top edge lies in ``[top_lo, top_hi]``, the bottom in ``[bottom_lo, bottom_hi]``.  ``lo``
    of the top and ``hi`` of the bottom are the highest and lowest of ``P``'s returns (a row of
    at most two returns past an empty ring is a stray the component took in, not its edge:
    shifted 6028); the far bound is the median height, over
    the edge row's returns, of the next ring out at that return's azimuth and range, or
    infinite where the field of view ends first or where at least :data:`EDGE_OCCLUDED_SHARE`
    of that ring's beams across the row's azimuth span came back nearer than the plane or on it
    (within :data:`THROUGH_M` plus three times ``thickness`` behind it): an occluder hides where
    the edge is, or the surface goes on in returns another component took.

    The top of a box 1.07 m tall seen by a 4.3-degree ring lattice at 3.5 m can sit 0.27 m
    above its highest return (shifted 6016): read as a single height, the seen top undercounts
    the box by up to a ring spacing.
    """
    P = np.asarray(P, float).reshape(-1, 3)
    inf = math.inf
    if P.shape[0] < 1:
        return (-inf, inf), (-inf, inf)
    el_step = float(view["elevation_step"])
    az_step = float(view["azimuth_step"])
    pp = polar(P)
    # rows of one ring; a sparse row past an empty ring at either end is a stray
    rows = _ring_rows(pp.eps, el_step)
    while len(rows) > 1 and rows[-1].size <= 2 and pp.eps[rows[-1]].min() - pp.eps[rows[-2]].max() > 1.5 * el_step:
        rows.pop()
    while len(rows) > 1 and rows[0].size <= 2 and pp.eps[rows[1]].min() - pp.eps[rows[0]].max() > 1.5 * el_step:
        rows.pop(0)
    keep = np.zeros(P.shape[0], bool)
    keep[np.concatenate(rows)] = True
    zl, zh = float(P[keep, 2].min()), float(P[keep, 2].max())
    eps_k = pp.eps[keep]
    margin = THROUGH_M + 3.0 * float(thickness)
    ref = float(np.angle(np.mean(np.exp(1j * pp.phi))))

    def far_bound(sign):
        e_edge = float(eps_k.max() if sign > 0 else eps_k.min())
        row = keep & (np.abs(pp.eps - e_edge) <= 0.5 * el_step)
        e_next = e_edge + sign * el_step
        if (e_next > float(view["elevation_max"]) + 0.25 * el_step
                or e_next < float(view["elevation_min"]) - 0.25 * el_step or abs(e_next) >= 0.5 * math.pi - 1e-3):
            return sign * inf
        # an occluder on the next ring, across the row's azimuth span, hides where the edge is
        a = _rel_az(pp.phi[row], ref)
        a_lo, a_hi = float(a.min()) - 0.5 * az_step, float(a.max()) + 0.5 * az_step
        on = np.abs(pol.eps - e_next) <= 0.5 * el_step
        if np.any(on):
            aa = _rel_az(pol.phi[on], ref)
            sel = (aa >= a_lo) & (aa <= a_hi)
            ok, s = _plane_range(pol.phi[on][sel], mu, yaw, 1e-3)
            rho = pol.rho[on][sel]
            # nearer than the plane (an occluder) or on it (the surface goes on, in returns another
            # component took): either way the next ring did not miss the surface
            nearer = int(np.sum(ok & (s > 0) & (rho < s + margin)))
            beams = (a_hi - a_lo) / az_step
            if nearer >= max(1.0, EDGE_OCCLUDED_SHARE * beams):
                return sign * inf
        return float(np.median(pp.rho[row] * np.tan(e_next)))

    top_hi, bot_lo = far_bound(1.0), far_bound(-1.0)
    return (zh, max(top_hi, zh)), (min(bot_lo, zl), zl)


def _trimmed_range(v: np.ndarray, cell: float):
    """(lo, hi) of values ``v`` without up to two stray ones at either end: one or two cut off from the
    rest by a gap > 4 cells (two strays may lie together: a leg's returns and two of a box behind it,
    shifted 6022), leaving at least four values."""
    v = np.sort(np.asarray(v, float))
    n = v.size
    lo, hi = 0, n - 1
    gap = max(GAP_CELLS * cell, 0.05)
    for k in (2, 1):  # the pair first: the gap that cuts off two strays lies behind the second
        if hi - lo - k >= 3 and v[lo + k] - v[lo + k - 1] > gap:
            lo += k
            break
    for k in (2, 1):
        if hi - lo - k >= 3 and v[hi - k + 1] - v[hi - k] > gap:
            hi -= k
            break
    return float(v[lo]), float(v[hi])


def component_geometry(comp: dict, P: np.ndarray, view: dict, floor_z: float | None, X=None) -> dict:
    """The geometric features of one component (:data:`GEOMETRIC_FEATURES`) and the cell sizes at its range.

    ``X``: all the scan's points or their :class:`Polar` (to tell a shadow in a component's returns
    from a gap).
    """
    mu = np.asarray(comp["mean"], float)
    (lo, hi), (dlo, dhi) = extents(comp)
    r = max(float(math.hypot(mu[0], mu[1])), 0.05)
    cell_az = r * view["azimuth_step"]
    cell_el = r * view["elevation_step"]
    z_bot, z_top = float(mu[2] + dlo), float(mu[2] + dhi)
    reach_top = r * math.tan(view["elevation_max"])
    reach_bot = r * math.tan(view["elevation_min"])
    P = np.asarray(P, float).reshape(-1, 3)
    th = float(comp["yaw"])
    nrm = np.array([-math.sin(th), math.cos(th)])
    if P.shape[0] >= 3:
        # the edges no wider than the returns (plus a cell): a stray return or two the component took
        # in must not stretch a leg into a box face
        d = np.array([math.cos(th), math.sin(th)])
        t_lo, t_hi = _trimmed_range((P[:, :2] - mu[:2]) @ d, cell_az)
        lo, hi = max(lo, t_lo - 0.5 * cell_az), min(hi, t_hi + 0.5 * cell_az)
        zl, zh = _trimmed_range(P[:, 2], cell_el)
        z_bot, z_top = max(z_bot, zl - 0.5 * cell_el), min(z_top, zh + 0.5 * cell_el)
        if hi <= lo:
            lo, hi = t_lo - 0.5 * cell_az, t_hi + 0.5 * cell_az
        if z_top <= z_bot:
            z_bot, z_top = zl - 0.5 * cell_el, zh + 0.5 * cell_el
        dlo, dhi = z_bot - float(mu[2]), z_top - float(mu[2])
    top_seen = bool(z_top < reach_top - 1.0 * cell_el)
    if P.shape[0] > 2:
        thick = float(np.std((P[:, :2] - mu[:2]) @ nrm))
    elif "t" in comp:
        thick = math.sqrt(max(float(comp["t"]), 0.0))
    else:
        thick = 0.0
    bottom_cut = floor_z is None or reach_bot > floor_z + 1.0 * cell_el
    # returns per beam of the footprint: a surface returns most beams that meet it
    beams = (max(hi - lo, 0.0) / cell_az + 1.0) * (max(dhi - dlo, 0.0) / cell_el + 1.0)
    fill = P.shape[0] / max(beams, 1.0)
    through = 0 if X is None or P.shape[0] < 3 else through_returns(P, mu, th, polar(X), view, thick)
    if X is not None and P.shape[0] >= 1:
        top_iv, bot_iv = edge_intervals(P, mu, th, polar(X), view, thick)
    else:
        top_iv = (z_top, z_top if top_seen else math.inf)
        bot_iv = (-math.inf if bottom_cut else z_bot, z_bot)
    return {"width": float(hi - lo), "height": float(dhi - dlo), "z_bottom": z_bot, "z_top": z_top, "fill": float(fill),
            "beams": float(beams), "gap": unexplained_gap(P, X, view["azimuth_step"], (mu, th), view["elevation_step"]),
            "top_seen": top_seen, "reach_top": float(reach_top), "floor_z": floor_z,
            "bottom_gap": None if floor_z is None else float(z_bot - floor_z), "bottom_cut": bool(bottom_cut),
            "thickness": thick, "range": r, "cell_az": float(cell_az), "cell_el": float(cell_el),
            "cos_incidence": float(abs(nrm @ mu[:2]) / r) if r > 0.05 else 1.0,
            "ends": [[float(mu[0] + lo * math.cos(th)), float(mu[1] + lo * math.sin(th))],
                     [float(mu[0] + hi * math.cos(th)), float(mu[1] + hi * math.sin(th))]],
            "n_points": int(P.shape[0]), "through": int(through),
            "top_interval": [float(v) for v in top_iv], "bottom_interval": [float(v) for v in bot_iv]}


#: the returns' scatter along a surface from the range noise (m): the sensors' 0.5-3 cm, at the
#: incidences a surface is seen at
EDGE_NOISE_M = 0.02


def extent_sd(cell: float) -> float:
    """The sd (m) of a seen extent's error on a lattice of ``cell`` (m): two ends, each uniform over
    half a cell either side, and the range noise (:data:`EDGE_NOISE_M`): sqrt(c^2 / 6 + sigma^2).
    The extent's centre errs by half of it (:mod:`bayesdock.interpret`'s ``sd_along``)."""
    return math.sqrt(float(cell) ** 2 / 6.0 + EDGE_NOISE_M**2)


def edge_scale(cell: float) -> float:
    r"""The logistic scale (m) of a class's edge on a seen extent measured on a lattice of ``cell`` (m).

    A seen extent runs from its first return to its last plus half a cell at each end
    (:func:`component_geometry`), so each true edge lies within half a cell of the seen one,
    uniformly: the extent's error is the sum of two uniforms on :math:`\pm c/2`, variance
    :math:`c^2/6`, and the range noise adds :data:`EDGE_NOISE_M` (along a face it moves the returns
    by about that much).  A logistic edge of scale :math:`s` has the sd :math:`\pi s/\sqrt 3`; the
    scale with the error's sd is

    .. math::

        s = \frac{\sqrt 3}{\pi}\sqrt{\frac{c^2}{6} + \sigma^2}.

    (The edges were one cell plus 2 cm wide before, about four times the error's sd: a 0.26 m box
    face, five columns at 3 m, read as likelier a 0.1 m leg than a box, decoy 6259.)
    """
    return math.sqrt(3.0) / math.pi * extent_sd(max(float(cell), 0.01))


def _sig(x):
    return 0.5 * (1.0 + math.tanh(0.5 * x))


def _soft_box(x, lo, hi, s):
    """A density ~ uniform on [lo, hi] with logistic edges of scale s (normalised to 1 over the box)."""
    return _sig((x - lo) / s) * _sig((hi - x) / s) / max(hi - lo, 1e-9)


def _soft_box_normed(x, lo, hi, s):
    """A uniform on [lo, hi] with logistic edges of scale s, integrating to one however narrow
    the box against s (the difference of two logistic CDFs over hi - lo; :func:`_soft_box`'s
    product of sigmoids integrates to more than one when hi - lo is a few s or less)."""
    return max(_sig((x - lo) / s) - _sig((x - hi) / s), 0.0) / max(hi - lo, 1e-9)


def _log_uniform(x, lo, hi, s):
    x = max(x, 1e-3)
    return _sig((x - lo) / s) * _sig((hi - x) / s) / (x * math.log(hi / lo))


def _part_of_uniform(x, lo, hi):
    """Density of a seen width x ~ U[0, W] where the true width W ~ U[lo, hi] (a part seen):
    the integral of 1/W over [max(x, lo), hi], over hi - lo."""
    return max(math.log(hi / max(x, lo, 1e-9)), 0.0) / max(hi - lo, 1e-9)


def _part_of_log_uniform(x, lo, hi):
    """Density of a seen width x ~ U[0, W] where W is log-uniform on [lo, hi] (a part seen):
    the integral of 1 / (W^2 ln(hi/lo)) over [max(x, lo), hi]."""
    return max(1.0 / max(x, lo, 1e-9) - 1.0 / hi, 0.0) / math.log(hi / lo)


def _share_below(lim, lo, hi):
    """P(U[lo, hi] < lim)."""
    return float(min(max((lim - lo) / (hi - lo), 0.0), 1.0))


def _through_ratio(m: int, n: int, q_max: float = THROUGH_MAX_SHARE) -> float:
    """p(m | surface) / p(m | error) for m of n + m footprint returns behind the component:
    q ~ U[0, q_max] against q ~ U[0, 1] under m ~ Binomial(n + m, q), i.e. I_qmax(m + 1, n + 1) / q_max."""
    from scipy.special import betainc

    return float(betainc(float(m) + 1.0, float(n) + 1.0, q_max)) / q_max


def _share_ratio(k: float, n: float, lo: float, hi: float) -> float:
    """p(k | q ~ U[lo, hi]) / p(k | q ~ U[0, 1]) for k of n ~ Binomial(n, q):
    (I_hi(k + 1, n - k + 1) - I_lo(k + 1, n - k + 1)) / (hi - lo)."""
    from scipy.special import betainc

    a, b = float(k) + 1.0, max(float(n) - float(k), 0.0) + 1.0
    return max(float(betainc(a, b, hi)) - float(betainc(a, b, lo)), 0.0) / (hi - lo)


def side_ratios(side) -> tuple[float, float]:
    """The likelihood factors (box, wall or leg) of one seen end's :func:`side_returns` ``(s, m, B)``,
    against a clustering error's (which expects any share of anything there):

    * box: its side returns s of the B beams, a share ~ U[:data:`SIDE_MIN_FILL`, 1], and of the s + m
      returns there at most :data:`THROUGH_MAX_SHARE` go through (its edges misjudged);
    * wall, leg: s of B a share ~ U[0, :data:`NO_SIDE_MAX_SHARE`] (nothing is there but by chance).

    B is the lattice's count, at least s (a ring's returns may fall on either side of a cell edge).
    """
    s, m, B = side
    B = max(float(B), float(s))
    box = _share_ratio(s, B, SIDE_MIN_FILL, 1.0) * _through_ratio(int(m), int(s))
    other = _share_ratio(s, B, 0.0, NO_SIDE_MAX_SHARE)
    return max(box, 1e-300), max(other, 1e-300)  # as the fill's and the through's: no class ruled out


def _target_width_height(g: dict, w: float, h: float, s_w: float, s_h: float, p_whole: float,
                         target) -> float:
    """The width and height factors of the box class's likelihood for the target box itself:
    a face of width W or D (either, alike) within the tolerance where seen whole, a uniform part of
    it where not; its top in view where H is below the field of view's reach (within the
    tolerance), its seen height H (less up to a ring, :func:`edge_intervals`) where the top is
    seen, at most H where not (see :func:`geometric_probs`)."""
    W, D, H, tol = (float(v) for v in target)
    tol = max(tol, 0.01)  # a zero tolerance still leaves the edges' softness
    f_w = 0.0
    for side in (W, D):
        part = (1.0 / (side + tol)) * _sig((side + tol - w) / s_w)
        f_w += 0.5 * (p_whole * _soft_box_normed(w, side - tol, side + tol, s_w) + (1.0 - p_whole) * part)
    floor = g["floor_z"]
    if floor is not None:  # in view by more than a ring, as ``top_seen`` reads it
        p_top = _share_below(g["reach_top"] - g["cell_el"] - floor, H - tol, H + tol)
    else:
        p_top = 0.5
    p_top = min(max(p_top, 0.02), 0.98)
    if g["top_seen"]:
        lo = 0.0 if g["bottom_cut"] else H - tol - g["cell_el"]
        f_h = p_top * _soft_box_normed(h, lo, H + tol, s_h)
    else:
        f_h = (1.0 - p_top) * _sig((H + tol - h) / s_h)
    return f_w * f_h


def geometric_probs(g: dict, box_sides=BOX_SIDES, target=None) -> np.ndarray:
    """Class probabilities (order :data:`bayesdock.result.LABELS`) of one component's geometry ``g``.

    ``box_sides``: the box class's range of sides and heights (m; default
    :data:`bayesdock.target.BOX_SIDES`).  ``target``: ``(W, D, H, tolerance)`` of a target box the
    user named (:attr:`bayesdock.target.Target.box_target`), or None.  With it the box class is a
    mixture: a box is the target with probability :data:`TARGET_SHARE` (its faces W or D wide, H
    tall) and any box otherwise, so that a face of the target's size, which a box of the generic
    range would rarely give (a box taller than the sensor's reach, its top out of view, reads as
    a short wall: shifted 6056), is read as the box it is.
    """
    w, h = g["width"], g["height"]
    s_w = edge_scale(g["cell_az"] / max(g.get("cos_incidence", 1.0), 0.5))  # columns along the face
    s_h = edge_scale(g["cell_el"])
    blo, bhi = box_sides
    hlo, hhi = box_sides
    lik = {}
    # width
    ends = g.get("ends_seen")
    if ends is None:  # not measured: the older, flat reading of a part
        lik["box"] = BOX_WHOLE * _soft_box(w, blo, bhi, s_w) + (1 - BOX_WHOLE) * _soft_box(w, 0.0, bhi, s_w)
        lik["wall"] = _log_uniform(w, WALL_WIDTHS[0] * 0.5, WALL_WIDTHS[1], s_w)
    else:
        # seen whole (likelier where both ends were seen), the width is the object's: a box's side,
        # a wall at least WALL_MIN_WIDTH wide; seen in part, it is uniform below the object's
        whole = WHOLE_IF_ENDS_SEEN if ends else WHOLE_IF_ENDS_HIDDEN
        lik["box"] = whole * _soft_box(w, blo, bhi, s_w) + (1 - whole) * _part_of_uniform(w, blo, bhi)
        lik["wall"] = (whole * _log_uniform(w, WALL_MIN_WIDTH, WALL_WIDTHS[1], s_w)
                       + (1 - whole) * _part_of_log_uniform(w, WALL_MIN_WIDTH, WALL_WIDTHS[1]))
    lik["leg"] = _soft_box(w, 0.0, LEG_MAX_WIDTH + g["cell_az"], s_w)
    lik["error"] = _log_uniform(w, 0.02, WALL_WIDTHS[1], s_w)
    # height and top: where the top is seen its height is the object's; where not, a lower bound
    floor = g["floor_z"]
    if floor is not None:
        above = g["reach_top"] - floor  # how tall an object on the floor may be and still show its top
        p_top = {"box": _share_below(above, hlo, hhi), "wall": _share_below(above, *WALL_HEIGHTS),
                 "leg": _share_below(above, *LEG_HEIGHTS), "error": 0.5}
    else:
        p_top = dict.fromkeys(LABELS, 0.5)
    for c in p_top:
        p_top[c] = min(max(p_top[c], 0.02), 0.98)
    cut = g["bottom_cut"]
    for c, (lo, hi) in (("box", (hlo, hhi)), ("wall", WALL_HEIGHTS), ("leg", LEG_HEIGHTS), ("error", (0.02, 3.0))):
        if g["top_seen"]:
            # the top in view: the seen height is the object's (a lower bound where the bottom is cut)
            lik[c] *= p_top[c] * _soft_box(h, 0.0 if cut else lo, hi, s_h)
        else:
            # the top out of view: the field of view sets the seen height; it only may not exceed the class's
            lik[c] *= (1.0 - p_top[c]) * _sig((hi - h) / s_h)
    if target is not None:
        p_whole = BOX_WHOLE if ends is None else (WHOLE_IF_ENDS_SEEN if ends else WHOLE_IF_ENDS_HIDDEN)
        lik["box"] = ((1.0 - TARGET_SHARE) * lik["box"]
                      + TARGET_SHARE * _target_width_height(g, w, h, s_w, s_h, p_whole, target))
    # a box's side past a seen end, where it would face the beams (:func:`side_returns`): a wall
    # panel's end has none, a box's face ends at its side
    for side in g.get("side") or ():
        if side is not None:
            rb, ro = side_ratios(side)
            lik["box"] *= rb
            lik["wall"] *= ro
            lik["leg"] *= ro
    # bottom on the floor (where the floor is in view at that range)
    if not cut and g["bottom_gap"] is not None:
        gap = g["bottom_gap"]
        s_b = g["cell_el"] + 0.05
        on_floor = math.exp(-0.5 * (max(gap, 0.0) / s_b) ** 2) / (s_b * math.sqrt(math.pi / 2))
        for c in ("box", "wall", "leg"):
            lik[c] *= 0.95 * on_floor + 0.05 * _soft_box(gap, 0.0, 2.0, s_b)
        lik["error"] *= 0.5 * on_floor + 0.5 * _soft_box(gap, 0.0, 2.0, s_b)
    # thickness: a plane's returns lie within the range noise of it
    t = g["thickness"]
    measured = g.get("n_points", 3) >= 3  # scatter and gaps of fewer than 3 returns say nothing
    excess = max(t - PLANE_MAX_SD, 0.0) / 0.01  # past the range noise a plane's scatter falls off fast
    for c in ("box", "wall", "leg"):
        lik[c] *= math.exp(-0.5 * excess * excess) / PLANE_MAX_SD if measured else 1.0
    lik["error"] *= _soft_box(t, 0.0, 0.3, 0.01) if measured else 1.0
    # fill: a surface returns most of the beams its footprint takes (dropouts, dark paint and
    # grazing incidence take some); a component stretched over scattered returns does not
    # a gap across every ring that no nearer return explains: two things, not one surface
    u = g.get("gap") or 0.0
    for c in ("box", "wall", "leg"):
        lik[c] *= _soft_box(u, 0.0, MAX_GAP_SHARE, 0.03) if measured else 1.0
    lik["error"] *= _soft_box(u, 0.0, 1.0, 0.03) if measured else 1.0
    # n of B beams returned ~ Binomial(B, q): q uniform on [SURFACE_MIN_FILL, 1] for a surface, on
    # [0, 1] for an error; the ratio of the two marginals is (1 - I_qmin(n + 1, B - n + 1)) / (1 - qmin)
    if g.get("beams") is not None:  # no returns at all is the strongest case
        from scipy.special import betainc

        n, B = float(g["n_points"]), max(float(g["beams"]), float(g["n_points"]))
        ratio = (1.0 - float(betainc(n + 1.0, B - n + 1.0, SURFACE_MIN_FILL))) / (1.0 - SURFACE_MIN_FILL)
        for c in ("box", "wall", "leg"):
            lik[c] *= max(ratio, 1e-300)
    # returns behind the plane inside its footprint: m of the n + m footprint returns went through;
    # the share q ~ U[0, THROUGH_MAX_SHARE] for a surface, U[0, 1] for an error: the marginals'
    # ratio is I_qmax(m + 1, n + 1) / qmax
    m = g.get("through")
    if m is not None and measured:
        ratio = _through_ratio(int(m), int(g["n_points"]))
        for c in ("box", "wall", "leg"):
            lik[c] *= max(ratio, 1e-300)
    post = np.array([CLASS_PRIOR[c] * lik[c] for c in LABELS], float)
    z = post.sum()
    if not np.isfinite(z) or z <= 0:
        return np.array([0.0 if c != "error" else 1.0 for c in LABELS])
    return post / z


#: beams past a face's end looked at (azimuth cells) when deciding whether the end was seen
END_CELLS = 3
#: an end the beams meet at more than this horizontal incidence (deg) may be where detection stops:
#: LIDAR returns thin out from about 60 deg (the patch family's cut-off is 72 deg, soft) and
#: many sensors lose them before that
END_GRAZING_DEG = 60.0
#: a return this much nearer (m) than a surface's end, just past it, hides the end
END_NEARER_M = 0.1
#: how far across the beams (m) a nearer object's side may reach while returning nothing: a box
#: side of at most 1.2 m (:data:`bayesdock.target.BOX_SIDES`) seen past 60 deg incidence spans
#: at most 1.2 cos 60 deg = 0.6 m across the beams, and blocks them without a return
END_SHADOW_M = 0.6
#: a neighbour continues a surface past its end when its plane is this close: yaw (deg), offset (m)
CONTINUE_DEG, CONTINUE_M = 15.0, 0.1


def end_status(end, inner, z_lo: float, z_hi: float, pol: Polar, view: dict, owners=None) -> str:
    """How one end of a vertical surface was seen: ``"seen"``, ``"hidden"`` or ``"continued"``.

    ``end``, ``inner``: the end's (x, y) and a point a little inside it, on the surface (they give
    the azimuth direction past the end); ``z_lo``, ``z_hi``: the surface's heights; ``pol``: the
    scan's :class:`Polar`; ``view``: :func:`sensor_view`.  The beams within :data:`END_CELLS`
    azimuth cells past the end, at the surface's elevations, are looked at:

    * ``hidden``: the end is within two cells of the field of view's edge, or the surface
      there lies within 1.5 rings of the lowest or the highest channel's reach; or the beams meet
      the surface there at more than :data:`END_GRAZING_DEG` horizontal incidence (the
      returns may stop where detection does, not where the surface ends: the visibility
      constraint); or those beams' returns lie more than :data:`END_NEARER_M` nearer than the
      end (at least two, and at least 30 % of them): something in front may hide more of the
      surface; or those beams met nothing and the first beams past them that met something met
      it nearer, within :data:`END_SHADOW_M` across (the unseen side of a nearer object);
    * ``continued``: ``owners`` (a boolean mask over the scan's points: the returns of coplanar
      neighbours) holds at least two, and at least 30 %, of those returns: the surface goes on
      in another component;
    * ``seen``: otherwise -- the beams past the end met nothing, or something farther.
    """
    az_step = float(view["azimuth_step"])
    edges = None if view.get("full_turn", True) else (float(view["azimuth_min"]), float(view["azimuth_max"]))
    e = np.asarray(end, float)[:2]
    inner = np.asarray(inner, float)[:2]
    re = float(np.hypot(*e))
    ae = math.atan2(e[1], e[0])
    out = 1.0 if wrap_angle(ae - math.atan2(inner[1], inner[0])) >= 0 else -1.0  # the azimuth direction past the end
    if edges is not None and wrap_angle((edges[1] - ae) if out > 0 else (ae - edges[0])) < 2 * az_step:
        return "hidden"
    # the surface there seen only in the edge rings of the vertical field of view: it may go on out
    # of view (a low box face nearer the sensor passes under the lowest channel)
    cell_el = re * float(view["elevation_step"])
    if (z_hi < re * math.tan(float(view["elevation_min"])) + 1.5 * cell_el
            or z_lo > re * math.tan(float(view["elevation_max"])) - 1.5 * cell_el):
        return "hidden"
    along = e - inner
    if re > 1e-6 and float(np.hypot(*along)) > 1e-9:
        # cos of the horizontal incidence: the beam's bearing against the surface's normal
        cos_i = abs(float(e[0] * along[1] - e[1] * along[0])) / (re * float(np.hypot(*along)))
        if cos_i < math.cos(math.radians(END_GRAZING_DEG)):
            return "hidden"
    da = ((pol.phi - ae + math.pi) % (2 * math.pi) - math.pi) * out
    re3 = max(re, 1e-6)
    el_lo, el_hi = math.atan2(z_lo, re3), math.atan2(z_hi, re3)
    band = (da > 0.25 * az_step) & (da <= END_CELLS * az_step) & (pol.eps >= el_lo - 0.02) & (pol.eps <= el_hi + 0.02)
    n_band = int(band.sum())
    need = max(2, 0.3 * n_band)
    if int(np.sum(pol.rho[band] < re - END_NEARER_M)) >= need:  # one stray return near the sensor hides nothing
        return "hidden"
    if n_band < 2 and _hidden_past_empty_beams(da, pol, el_lo, el_hi, re, az_step):
        return "hidden"
    if owners is not None and int(np.sum(owners[band])) >= need:
        return "continued"
    return "seen"


def _hidden_past_empty_beams(da, pol: Polar, el_lo: float, el_hi: float, re: float, az_step: float) -> bool:
    """The beams just past an end met nothing; the first ones past them that did met something nearer.

    ``da``: every return's azimuth past the end (rad, positive beyond it).  A nearer object whose
    side faces the beams at grazing incidence blocks them without a return, so an empty stretch
    of beams that ends at nearer returns may hide the surface's continuation.  The stretch may
    be at most :data:`END_SHADOW_M` across at the nearer returns' range.  The first azimuth cell
    past the end holding at least two returns at the surface's elevations decides: hidden when
    at least 30 % of them lie :data:`END_NEARER_M` nearer than the end.
    """
    sel = (da > 0.25 * az_step) & (da <= math.pi / 4) & (pol.eps >= el_lo - 0.02) & (pol.eps <= el_hi + 0.02)
    if not np.any(sel):
        return False
    d, rho = da[sel], pol.rho[sel]
    cell = np.floor(d / az_step).astype(np.int64)
    cells, counts = np.unique(cell, return_counts=True)
    full = cells[counts >= 2]
    if full.size == 0:
        return False
    m = cell == full[0]
    nearer = rho[m] < re - END_NEARER_M
    if int(nearer.sum()) < max(2, 0.3 * int(m.sum())):
        return False
    r_near = float(np.median(rho[m][nearer]))
    return float(full[0]) * az_step <= END_SHADOW_M / max(r_near, 1e-3)


#: a box's side returns a share q ~ U[SIDE_MIN_FILL, 1] of the beams that meet it (as a surface
#: does its footprint's, :data:`SURFACE_MIN_FILL`); past a wall's or a leg's seen end the beams meet
#: something there only by chance (another surface at a right angle), a share q ~ U[0, NO_SIDE_MAX_SHARE]
SIDE_MIN_FILL = SURFACE_MIN_FILL
NO_SIDE_MAX_SHARE = 0.2
#: a box's side, where its front face ends at a seen end, reaches back at least this far (m): the
#: box class's smallest side (:data:`bayesdock.target.BOX_SIDES`; a target size may lower it,
#: :func:`side_depth`)
SIDE_DEPTH_M = BOX_SIDES[0]
#: the least depth a side is looked for over (m): a few azimuth cells at docking range
SIDE_MIN_DEPTH_M = 0.05


def side_depth(box_sides=None) -> float:
    """How far back (m) a box's side is sure to reach: the box class's smallest side (``box_sides``,
    default :data:`bayesdock.target.BOX_SIDES`; a target 0.12 m deep lowers it), at least
    :data:`SIDE_MIN_DEPTH_M`.  Looked for any deeper, a shallow target's side would read as beams
    gone through it."""
    lo = BOX_SIDES[0] if box_sides is None else float(box_sides[0])
    return max(min(lo, SIDE_DEPTH_M), SIDE_MIN_DEPTH_M)
#: a side is looked for only where the beams meet it within this horizontal incidence (deg), as
#: an end is judged seen (:data:`END_GRAZING_DEG`)
SIDE_GRAZING_DEG = END_GRAZING_DEG


def side_returns(end, inner, z_lo: float, z_hi: float, pol: Polar, view: dict, thickness: float = 0.0,
                 depth: float = SIDE_DEPTH_M):
    """Where a box's side would show past a face's seen end: ``(on_side, through, beams)``, or None.

    A box's face ends at a convex corner, and its side runs back from there, away from the sensor,
    perpendicular to the face.  Where the sensor lies beyond that end (along the face), within
    :data:`SIDE_GRAZING_DEG` of the side's normal, the side faces the beams: the beams just past the
    end, over the face's heights, meet it within ``depth`` of the corner.  Each return among those
    beams is read against the side's plane (the vertical plane through ``end`` normal to the face):

    * ``on_side``: within ``max(5 cm, 1.5 azimuth cells) + 3 thickness`` of it (a box's side, or a
      perpendicular surface there);
    * ``through``: more than :data:`THROUGH_M` behind that -- the beam went on where a box's
      side would have stopped it (a wall panel's end, nothing behind it);
    * returns nearer than the side say nothing (something in front), and their beams never reached
      it: ``beams``, the lattice's count of beams that would meet the side (its azimuth columns,
      within the field of view, times the rings over the face's heights), leaves them out.

    None where the side faces away from the sensor, or meets the beams past that incidence (a face
    seen from in front, or a side too oblique to be sure of a return), or lies outside the field
    of view.
    """
    e = np.asarray(end, float)[:2]
    u = e - np.asarray(inner, float)[:2]
    nu = float(np.hypot(*u))
    re = float(np.hypot(*e))
    if nu <= 1e-9 or re <= 1e-6:
        return None
    u /= nu  # the side's outward normal: along the face, out past the end
    eu = float(e @ u)
    if -eu < re * math.cos(math.radians(SIDE_GRAZING_DEG)):
        return None  # the side faces away from the sensor, or meets the beams too obliquely
    nrm = np.array([-u[1], u[0]])
    if float(e @ nrm) < 0:
        nrm = -nrm  # the face's normal pointing away from the sensor: the side runs back along it
    back = e + depth * nrm
    ae, ab = math.atan2(e[1], e[0]), math.atan2(back[1], back[0])
    sweep = wrap_angle(ab - ae)
    az_step = float(view["azimuth_step"])
    if abs(sweep) <= 0.5 * az_step:
        return None  # the side spans no beam
    sgn = math.copysign(1.0, sweep)
    reach = abs(sweep)
    if not view.get("full_turn", True):
        # the wedge within the field of view: beams past its edge do not exist
        lo, hi = float(view["azimuth_min"]), float(view["azimuth_max"])
        room = wrap_angle(hi - ae) if sgn > 0 else wrap_angle(ae - lo)
        reach = min(reach, max(room, 0.0))
        if reach <= 0.5 * az_step:
            return None
    da = ((pol.phi - ae + math.pi) % (2 * math.pi) - math.pi) * sgn
    wedge = (da > 0.25 * az_step) & (da <= reach)
    # the beams a side would meet: the wedge's azimuth columns times the rings over the face's
    # heights (``z_lo``, ``z_hi`` are its returns' span plus half a ring at each end)
    el_lo = max(math.atan2(z_lo, re), float(view["elevation_min"]) - 0.5 * float(view["elevation_step"]))
    el_hi = min(math.atan2(z_hi, re), float(view["elevation_max"]) + 0.5 * float(view["elevation_step"]))
    beams = (reach / az_step) * max((el_hi - el_lo) / float(view["elevation_step"]), 0.0)
    if not np.any(wedge):
        return 0, 0, float(beams)
    phi, eps, rho = pol.phi[wedge], pol.eps[wedge], pol.rho[wedge]
    cosu = np.cos(phi) * u[0] + np.sin(phi) * u[1]
    ok = cosu < -1e-6
    rho_side = np.where(ok, eu / np.where(ok, cosu, -1.0), np.inf)  # the beam's range to the side's plane
    z_at = rho_side * np.tan(eps)  # where the beam crosses that plane
    meets = ok & (z_at >= z_lo) & (z_at <= z_hi)
    tol = max(0.05, 1.5 * re * az_step) + 3.0 * float(thickness)
    on = meets & (np.abs(rho - rho_side) <= tol)
    thru = meets & (rho > rho_side + tol + THROUGH_M)
    nearer = meets & (rho < rho_side - tol)  # stopped short of the side: those beams never reached it
    return int(on.sum()), int(thru.sum()), float(max(beams - float(nearer.sum()), 0.0))


def segment_end_status(e0, e1, z_lo: float, z_hi: float, pol: Polar, view: dict, owners=None) -> list[str]:
    """:func:`end_status` of both ends ``e0``, ``e1`` (x, y) of a vertical surface: ``[at e0, at e1]``.

    The point inside each end that gives the direction past it lies 5 cm in (a quarter of the
    span where that is shorter).
    """
    e0, e1 = np.asarray(e0, float)[:2], np.asarray(e1, float)[:2]
    span = float(np.linalg.norm(e1 - e0))
    u = (e1 - e0) / max(span, 1e-12)
    inset = min(0.05, 0.25 * span)
    return [end_status(e0, e0 + inset * u, z_lo, z_hi, pol, view, owners),
            end_status(e1, e1 - inset * u, z_lo, z_hi, pol, view, owners)]


def _coplanar(a: dict, b: dict) -> bool:
    """Two components on one vertical plane (yaw within :data:`CONTINUE_DEG`, offset within :data:`CONTINUE_M`)."""
    if float(yaw_difference(a["yaw"], b["yaw"])) > math.radians(CONTINUE_DEG):
        return False
    th = float(a["yaw"])
    nrm = np.array([-math.sin(th), math.cos(th)])
    off = float((np.asarray(b["mean"][:2], float) - np.asarray(a["mean"][:2], float)) @ nrm)
    return abs(off) <= CONTINUE_M


class UnionFind:
    """Disjoint sets over 0..n-1 (path halving): ``union(i, j)``, ``find(i)``, ``groups(items)``."""

    def __init__(self, n):
        self.p = list(range(n))

    def find(self, i):
        while self.p[i] != i:
            self.p[i] = self.p[self.p[i]]
            i = self.p[i]
        return i

    def union(self, i, j):
        self.p[self.find(i)] = self.find(j)

    def groups(self, items):
        """The sets that ``items`` fall in, each in the order of ``items``."""
        g = {}
        for i in items:
            g.setdefault(self.find(i), []).append(i)
        return list(g.values())


#: two coplanar components one above the other are one surface where the upper one's bottom lies
#: this close to the lower one's top (m, or two channel cells at their range where that is more)
STACK_GAP_M = 0.1
#: ... and where they overlap along the plane by this share of the narrower one's width
STACK_OVERLAP = 0.5


def stack_vertically(components: list[dict], gs: list[dict]) -> None:
    """Read coplanar components stacked one above the other as one surface, in place.

    A patch ends where the sensor stops seeing the surface or where another patch of the same
    surface takes over; a wall cut by EM into an upper strip and the piece below it (decoy 6236)
    has a "top" at the cut that is no top of anything.  Members of a vertical stack (coplanar,
    overlapping along the plane by :data:`STACK_OVERLAP` of the narrower, the upper's bottom at
    most :data:`STACK_GAP_M` below the lower's top -- they may overlap that much -- and at most
    :data:`STACK_GAP_M` or two channel cells above it) all take the stack's heights: its bottom,
    bottom gap, bottom cut and the interval its bottom edge may lie in from the lowest member,
    its top, whether that top was seen, its interval and the top channel's reach from the
    highest, the height between them.  Called after each component's ends were judged over its
    own heights.
    """
    K = len(components)
    uf = UnionFind(K)
    for a in range(K):
        ga = gs[a]
        if ga["n_points"] < 3 or "ends" not in ga:
            continue
        for b in range(K):
            gb = gs[b]
            if b == a or gb["n_points"] < 3 or "ends" not in gb or not _coplanar(components[a], components[b]):
                continue
            gap = gb["z_bottom"] - ga["z_top"]  # b above a
            if not -STACK_GAP_M <= gap <= max(STACK_GAP_M, 2.0 * max(ga["cell_el"], gb["cell_el"])):
                continue
            if gb["z_top"] <= ga["z_top"]:
                continue
            th = float(components[a]["yaw"])
            d = np.array([math.cos(th), math.sin(th)])
            ia = sorted(float(np.asarray(e) @ d) for e in ga["ends"])
            ib = sorted(float(np.asarray(e) @ d) for e in gb["ends"])
            over = min(ia[1], ib[1]) - max(ia[0], ib[0])
            if over >= STACK_OVERLAP * min(ia[1] - ia[0], ib[1] - ib[0]):
                uf.union(a, b)
    for members in uf.groups(range(K)):
        if len(members) < 2:
            continue
        lo = min(members, key=lambda j: gs[j]["z_bottom"])
        hi = max(members, key=lambda j: gs[j]["z_top"])
        zb, zt = gs[lo]["z_bottom"], gs[hi]["z_top"]
        for j in members:
            g = gs[j]
            g["stack"] = sorted(members)
            g.update(z_bottom=zb, z_top=zt, height=float(zt - zb), top_seen=gs[hi]["top_seen"],
                     reach_top=gs[hi]["reach_top"], top_interval=list(gs[hi]["top_interval"]),
                     bottom_gap=gs[lo]["bottom_gap"], bottom_cut=gs[lo]["bottom_cut"],
                     bottom_interval=list(gs[lo]["bottom_interval"]))


def geometries(points, components: list[dict], labels, diagnostics=None, pol: Polar | None = None,
               box_sides=None) -> list[dict]:
    """:func:`component_geometry` of every component (``labels``: each point's component, -1 junk).

    Each component's geometry also says whether both its ends were seen (``ends_seen``,
    :func:`end_status`; None where it holds fewer than 3 returns), with the coplanar
    neighbours' returns as the ones that continue it, and past each seen end what a box's side
    would show there (``side``, :func:`side_returns` over :func:`side_depth` of ``box_sides``); then
    coplanar components one above the other take their stack's heights (:func:`stack_vertically`).
    """
    depth = side_depth(box_sides)
    X = np.asarray(points, float)
    view = sensor_view(diagnostics)
    floor = floor_estimate(X, diagnostics)
    pol = polar(X) if pol is None else pol
    labels = np.asarray(labels)
    gs = [component_geometry(c, X[labels == j], view, floor, pol) for j, c in enumerate(components)]
    fz = ((diagnostics or {}).get("preprocess") or {}).get("floor_z")
    floor_seen = isinstance(fz, (int, float)) and math.isfinite(fz)
    fiv = [float(fz), float(fz)] if floor_seen else floor_interval(gs)
    for g in gs:  # the floor found in the scan, else where the surfaces' bottoms put it
        g["floor_seen"] = bool(floor_seen)
        g["floor_interval"] = fiv
    for j, (c, g) in enumerate(zip(components, gs, strict=True)):
        if g["n_points"] < 3 or "ends" not in g:
            g["ends_seen"] = None
            continue
        nb = [k for k, ck in enumerate(components) if k != j and _coplanar(c, ck)]
        owners = np.isin(labels, nb) if nb else None
        e0, e1 = (np.asarray(e, float) for e in g["ends"])
        if float(np.linalg.norm(e1 - e0)) <= 1e-6:
            g["ends_seen"] = None
            continue
        st = segment_end_status(e0, e1, g["z_bottom"], g["z_top"], pol, view, owners)
        g["end_status"] = st
        g["ends_seen"] = all(s == "seen" for s in st)
        # where a box's side would show past each seen end (None: not looked for)
        u = (e1 - e0) / float(np.linalg.norm(e1 - e0))
        inset = min(0.05, 0.25 * float(np.linalg.norm(e1 - e0)))
        g["side"] = [side_returns(e, e + sgn * inset * u, g["z_bottom"], g["z_top"], pol, view, g["thickness"],
                                  depth) if stt == "seen" else None
                     for e, sgn, stt in ((e0, 1.0, st[0]), (e1, -1.0, st[1]))]
    stack_vertically(components, gs)  # after the ends: each was judged over its component's own heights
    return gs


def classify_geometric(points, components: list[dict], labels, diagnostics=None, box_sides=None,
                       geoms: list[dict] | None = None, box_target=None) -> np.ndarray:
    """Class probabilities (K, 4) of components from their geometry (``geoms``: :func:`geometries`, if made;
    ``box_target``: :func:`geometric_probs`'s ``target``)."""
    if geoms is None:
        geoms = geometries(points, components, labels, diagnostics, box_sides=box_sides)
    out = np.zeros((len(components), len(LABELS)))
    for j, g in enumerate(geoms):
        out[j] = geometric_probs(g, box_sides or BOX_SIDES, box_target)
    return out


#: a previous scan's class probabilities enter as the prior with this weight (the rest: CLASS_PRIOR),
#: so that one scan's labels can still be overturned by the next one's geometry
PREVIOUS_WEIGHT = 0.8
#: a component is the previous scan's when its centre lies this close horizontally (m) and its yaw this
#: close (deg) to a previous component carried into this frame by odometry
PREVIOUS_MATCH_M, PREVIOUS_MATCH_DEG = 0.35, 15.0


def previous_class_prior(components: list[dict], previous: list[dict] | None) -> np.ndarray | None:
    """Class priors (K, 4) for components from the previous scan's (priors from previous scans, paper §3).

    ``previous``: the last scan's components carried into this frame (with their ``label_probs``).
    A component that matches one (centre within :data:`PREVIOUS_MATCH_M`, yaw within
    :data:`PREVIOUS_MATCH_DEG`) gets ``PREVIOUS_WEIGHT * p_prev + (1 - PREVIOUS_WEIGHT) * CLASS_PRIOR``,
    the others :data:`CLASS_PRIOR`.  None when nothing matches.
    """
    prev = [c for c in (previous or []) if c.get("label_probs")]
    if not prev or not components:
        return None
    base = np.array([CLASS_PRIOR[c] for c in LABELS])
    out = np.tile(base, (len(components), 1))
    hit = False
    for j, c in enumerate(components):
        mu = np.asarray(c["mean"][:2], float)
        best, best_d = None, math.inf
        for q in prev:
            d = float(np.linalg.norm(mu - np.asarray(q["mean"][:2], float)))
            dy = abs(((float(c["yaw"]) - float(q["yaw"])) + math.pi / 2) % math.pi - math.pi / 2)
            if d <= PREVIOUS_MATCH_M and math.degrees(dy) <= PREVIOUS_MATCH_DEG and d < best_d:
                best, best_d = q, d
        if best is not None:
            pp = np.array([float(best["label_probs"].get(k, 0.0)) for k in LABELS])
            if pp.sum() > 0:
                out[j] = PREVIOUS_WEIGHT * pp / pp.sum() + (1.0 - PREVIOUS_WEIGHT) * base
                hit = True
    return out if hit else None


def with_class_prior(P: np.ndarray, prior: np.ndarray | None) -> np.ndarray:
    """Class probabilities (K, 4) computed under :data:`CLASS_PRIOR`, re-weighted to per-component priors."""
    if prior is None:
        return P
    base = np.array([CLASS_PRIOR[c] for c in LABELS])
    Q = np.asarray(P, float) * (np.asarray(prior, float) / base)
    z = Q.sum(axis=1, keepdims=True)
    return np.where(z > 0, Q / np.where(z > 0, z, 1.0), P)
