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

import numpy as np

from bayesdock.geometry import (
    MAX_GAP_SHARE,
    PLANE_MAX_SD,
    SURFACE_MIN_FILL,
    THROUGH_M,
    THROUGH_MAX_SHARE,
    WALL_MIN_WIDTH,
    Polar,
    component_geometry,
    coplanar,
    edge_scale,
    floor_estimate,
    floor_interval,
    polar,
    sensor_view,
    stack_vertically,
)
from bayesdock.plane import wrap_angle
from bayesdock.result import LABELS
from bayesdock.target import BOX_SIDES, WHOLE_IF_ENDS_HIDDEN, WHOLE_IF_ENDS_SEEN

__all__ = [
    "geometric_probs",
    "CLASS_PRIOR",
    "GEOMETRIC_FEATURES",
    "previous_class_prior",
    "with_class_prior",
    "geometries",
    "end_status",
    "segment_end_status",
]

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
    lik = _width_likelihoods(g, w, s_w, (blo, bhi))
    _times_height(lik, g, h, s_h, (hlo, hhi))
    if target is not None:
        ends = g.get("ends_seen")
        p_whole = BOX_WHOLE if ends is None else (WHOLE_IF_ENDS_SEEN if ends else WHOLE_IF_ENDS_HIDDEN)
        lik["box"] = ((1.0 - TARGET_SHARE) * lik["box"]
                      + TARGET_SHARE * _target_width_height(g, w, h, s_w, s_h, p_whole, target))
    _times_sides(lik, g)
    _times_bottom(lik, g)
    _times_surface(lik, g)
    post = np.array([CLASS_PRIOR[c] * lik[c] for c in LABELS], float)
    z = post.sum()
    if not np.isfinite(z) or z <= 0:
        return np.array([0.0 if c != "error" else 1.0 for c in LABELS])
    return post / z


def _width_likelihoods(g: dict, w: float, s_w: float, box_sides) -> dict[str, float]:
    """Each class's likelihood of the seen width ``w`` (of :func:`geometric_probs`), by class."""
    blo, bhi = box_sides
    lik = {}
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
    return lik


def _times_height(lik: dict, g: dict, h: float, s_h: float, box_heights) -> None:
    """``lik`` times the height and top factors: where the top is seen its height is the object's;
    where not, a lower bound."""
    hlo, hhi = box_heights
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


def _times_sides(lik: dict, g: dict) -> None:
    """``lik`` times the factors of a box's side past a seen end, where it would face the beams
    (:func:`side_returns`): a wall panel's end has none, a box's face ends at its side."""
    for side in g.get("side") or ():
        if side is not None:
            rb, ro = side_ratios(side)
            lik["box"] *= rb
            lik["wall"] *= ro
            lik["leg"] *= ro


def _times_bottom(lik: dict, g: dict) -> None:
    """``lik`` times the bottom's factors: on the floor (where the floor is in view at that range)."""
    if not g["bottom_cut"] and g["bottom_gap"] is not None:
        gap = g["bottom_gap"]
        s_b = g["cell_el"] + 0.05
        on_floor = math.exp(-0.5 * (max(gap, 0.0) / s_b) ** 2) / (s_b * math.sqrt(math.pi / 2))
        for c in ("box", "wall", "leg"):
            lik[c] *= 0.95 * on_floor + 0.05 * _soft_box(gap, 0.0, 2.0, s_b)
        lik["error"] *= 0.5 * on_floor + 0.5 * _soft_box(gap, 0.0, 2.0, s_b)


def _times_surface(lik: dict, g: dict) -> None:
    """``lik`` times the factors of a surface against a clustering error: its thickness, its gaps,
    the beams it returned and the returns that went through it."""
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
        nb = [k for k, ck in enumerate(components) if k != j and coplanar(c, ck)]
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
