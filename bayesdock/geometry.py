"""What the sensor saw of a component, measured: its returns in sensor coordinates (:func:`polar`,
:func:`sensor_view`), the floor, its extents and edges as the lattice resolves them
(:func:`edge_intervals`, :func:`component_geometry`), unexplained gaps and returns seen through it
(:func:`unexplained_gap`, :func:`through_returns`), the seen extents' errors (:func:`edge_scale`),
and the stacking of coplanar components (:func:`stack_vertically`).

:mod:`bayesdock.recognition` turns these measurements into class probabilities (its docstring
lists the features and the class definitions).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bayesdock.plane import yaw_difference
from bayesdock.sensor import DEFAULT_SENSOR, Sensor, sensor_coordinates
from bayesdock.values import has_free_thickness

__all__ = [
    "component_geometry",
    "extents",
    "floor_estimate",
    "floor_interval",
    "sensor_view",
    "Polar",
    "polar",
    "through_returns",
    "unexplained_gap",
    "edge_intervals",
    "edge_scale",
    "extent_sd",
    "azimuth_order",
    "best_cut",
    "split_in_two",
    "coplanar",
    "stack_vertically",
    "SIDE_MIN_POINTS",
]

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
    elif has_free_thickness(comp):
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


#: a neighbour continues a surface past its end when its plane is this close: yaw (deg), offset (m)
CONTINUE_DEG, CONTINUE_M = 15.0, 0.1


def coplanar(a: dict, b: dict) -> bool:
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
            if b == a or gb["n_points"] < 3 or "ends" not in gb or not coplanar(components[a], components[b]):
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
