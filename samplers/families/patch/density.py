r"""The patch family's density and normaliser, written once (``docs/patch_model.md`` §1-§3).

A return is a point :math:`(\phi, \varepsilon, r)` in sensor coordinates.  Component j, a
vertical rectangle, has the density

.. math::

    p_j(\phi, \varepsilon, r) = \frac{v_j(\phi, \varepsilon)\, q_j(\phi)\, F(\phi, \varepsilon)}{N_j}
        \; \mathcal N\bigl(r;\, \rho_j(\phi)/\cos\varepsilon,\, t_j\bigr),

* :math:`v_j = g_j O_j` its *visible footprint*: :math:`g_j = h_\phi(\phi)\, H_\varepsilon(\varepsilon)`
  a soft box in azimuth (between the bearings of its two ends) times a soft box in
  elevation (between the elevations of its bottom and top edge at the horizontal distance
  :math:`\rho_j(\phi) = c_j / \sin(\phi - \theta_j)` of its plane), each the hard box convolved with
  a Gaussian of the fixed softness (``Grid.w_phi``, ``Grid.w_eps``), so that abutting boxes add up to
  their union exactly; and :math:`O_j = \max(0, 1 - \sum_{l \text{ nearer}} v_l)` what nearer
  components leave of the beam (nearer by ``Grid.margin`` on that beam);
* :math:`q_j(\phi) = |\cos i|^\kappa \sigma((i_{max} - i)/w_i)` the detection probability at the
  horizontal incidence :math:`i` (:math:`\cos i = |\sin(\phi - \theta_j)|`);
* :math:`F` the field of view (soft in azimuth; in elevation the channels themselves, or a soft
  box in the continuous measure);
* :math:`N_j = \int\!\!\int v_j q_j F \, d\phi\, d\mu(\varepsilon)`, :math:`\mu` the channel
  lattice's counting measure times the channel step, or Lebesgue measure;
* the range along the beam Gaussian about the plane's hit with variance :math:`t_j`.

The junk is uniform over the field of view and the range interval.  Every density is with
respect to :math:`d\phi\, d\mu(\varepsilon)\, dr`; the Jacobian to Cartesian space is the same for
all components and left out.

The normaliser is a midpoint sum over azimuth with a step of ``w_phi / 1.5`` (the integrand is
smooth on the scale ``w_phi``, so the sum's error is about :math:`e^{-2\pi^2 \cdot 1.5^2}`,
nothing), with the elevation integral in closed form where no nearer component covers the
column, and a sum over channels (lattice) or over an elevation grid otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock._jit import njit_exact as njit
from bayesdock.sensor import sensor_coordinates
from samplers.families.patch.layout import Col, Geo, Glob, Grid, Points

__all__ = ["VISIBLE_MIN", "geometry", "normaliser", "parts", "from_parts", "update_parts", "refresh", "refresh_parts",
           "may_occlude", "overlaps", "point_log_density", "density_columns", "log_likelihood",
           "soft_box", "TAIL"]

#: soft edges are cut to exactly zero this many softness widths outside the hard edge
TAIL = 8.0
_SQRT1_2 = 0.7071067811865476
_INV_SQRT_2PI = 0.3989422804014327
_LOG_2PI = 1.8378770664093453
_PI = math.pi
_TWO_PI = 2.0 * math.pi


@njit
def wrap(x):
    """``x`` wrapped to ``(-pi, pi]``."""
    if -_PI < x <= _PI:
        return x
    y = x - _TWO_PI * math.floor((x + _PI) / _TWO_PI)
    return y if y > -_PI else y + _TWO_PI


@njit
def soft_box(x, lo, hi, w):
    """``Phi((x - lo)/w) - Phi((x - hi)/w)``, the box [lo, hi] convolved with N(0, w^2); 0 past the tails."""
    a = (x - lo) / w
    b = (x - hi) / w
    if a < -TAIL or b > TAIL or hi <= lo:
        return 0.0
    if a > TAIL and b < -TAIL:
        return 1.0
    if b > 0.0:
        return 0.5 * (math.erfc(b * _SQRT1_2) - math.erfc(a * _SQRT1_2))
    if a < 0.0:
        return 0.5 * (math.erfc(-a * _SQRT1_2) - math.erfc(-b * _SQRT1_2))
    return 1.0 - 0.5 * math.erfc(a * _SQRT1_2) - 0.5 * math.erfc(-b * _SQRT1_2)


@njit
def _iphi(x, s):
    """Integral of Phi(u / s) du from -inf to x."""
    return x * 0.5 * math.erfc(-x / s * _SQRT1_2) + s * _INV_SQRT_2PI * math.exp(-0.5 * (x / s) ** 2)


@njit
def soft_box_overlap(lo1, hi1, lo2, hi2, w):
    """Integral over the line of the product of two soft boxes of softness w (closed form)."""
    if hi1 <= lo1 or hi2 <= lo2:
        return 0.0
    s = math.sqrt(2.0) * w
    v = _iphi(hi1 - lo2, s) - _iphi(lo1 - lo2, s) - _iphi(hi1 - hi2, s) + _iphi(lo1 - hi2, s)
    return v if v > 0.0 else 0.0


@njit
def geometry(comp, k, grid, geo):
    """Fill ``geo[:k]`` (columns :class:`Geo`) from the component rows ``comp[:k]``."""
    for j in range(k):
        th = comp[j, Col.TH]
        ct = math.cos(th)
        st = math.sin(th)
        cx = comp[j, Col.CX]
        cy = comp[j, Col.CY]
        c = -st * cx + ct * cy
        beta = math.atan2(cy, cx)
        half = 0.5 * comp[j, Col.LEN]
        d1 = wrap(math.atan2(cy - half * st, cx - half * ct) - beta)
        d2 = wrap(math.atan2(cy + half * st, cx + half * ct) - beta)
        geo[j, Geo.CT] = ct
        geo[j, Geo.ST] = st
        geo[j, Geo.C] = c
        geo[j, Geo.BETA] = beta
        geo[j, Geo.LO] = min(d1, d2)
        geo[j, Geo.HI] = max(d1, d2)
        hh = 0.5 * comp[j, Col.HGT]
        geo[j, Geo.ZLO] = comp[j, Col.CZ] - hh
        geo[j, Geo.ZHI] = comp[j, Col.CZ] + hh
        geo[j, Geo.T] = math.exp(comp[j, Col.LT])
        w = comp[j, Col.W]
        geo[j, Geo.LOGW] = math.log(w) if w > 0.0 else -np.inf
        geo[j, Geo.VALID] = 1.0 if abs(c) >= grid.c_min else 0.0


@njit
def _foot_phi(geo, j, phi, grid):
    """(h_phi, rho) of component j on the azimuth phi; h_phi = 0 outside its window or behind the sensor."""
    d = wrap(phi - geo[j, Geo.BETA])
    lo = geo[j, Geo.LO]
    hi = geo[j, Geo.HI]
    w = grid.w_phi
    if d < lo - TAIL * w or d > hi + TAIL * w or geo[j, Geo.VALID] == 0.0:
        return 0.0, 0.0
    # sin(phi - theta) with phi - theta = d + (beta - theta)
    s = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
    if s == 0.0:
        return 0.0, 0.0
    rho = geo[j, Geo.C] / s
    if rho <= 0.0:
        return 0.0, 0.0
    return soft_box(d, lo, hi, w), rho


@njit
def _foot_eps(geo, j, rho, eps, grid):
    """H_eps of component j at elevation eps, on a column where its plane is rho away."""
    return soft_box(eps, math.atan2(geo[j, Geo.ZLO], rho), math.atan2(geo[j, Geo.ZHI], rho), grid.w_eps)


@njit
def detection(geo, j, phi, kappa, grid):
    """q_j(phi): |cos i|^kappa times the soft cut-off at ``grid.i_max``."""
    s = abs(math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST])
    if s <= 0.0:
        return 0.0
    inc = math.acos(min(1.0, s))
    z = (grid.i_max - inc) / grid.w_inc
    cut = 1.0 / (1.0 + math.exp(-z)) if z > -40.0 else 0.0
    return (s ** kappa) * cut


@njit
def field_phi(phi, grid):
    """The azimuth field of view's soft box (1 for a whole turn)."""
    if grid.full == 1:
        return 1.0
    mid = 0.5 * (grid.az_lo + grid.az_hi)
    d = mid + wrap(phi - mid)
    return soft_box(d, grid.az_lo, grid.az_hi, grid.w_phi)


@njit
def field_eps(eps, grid):
    """The elevation field of view (continuous measure; the lattice's channels are their own field)."""
    return soft_box(eps, grid.el_lo, grid.el_hi, grid.w_eps)


@njit
def column_setup(geo, k, phi, grid, idx, rho, hp):
    """Components whose footprint reaches azimuth phi, sorted by distance: returns their number m.

    ``idx[:m]`` are their indices, nearest first; ``rho[j]``, ``hp[j]`` their distance and azimuth
    box (``hp[j] = 0`` for the others).
    """
    m = 0
    for j in range(k):
        h, r = _foot_phi(geo, j, phi, grid)
        hp[j] = h
        rho[j] = r
        if h > 0.0:
            # insertion by distance
            p = m
            while p > 0 and rho[idx[p - 1]] > r:
                idx[p] = idx[p - 1]
                p -= 1
            idx[p] = j
            m += 1
    return m


@njit
def column_visible(geo, idx, m, rho, hp, eps, grid, v):
    """Visible footprints ``v[j]`` of the components ``idx[:m]`` at elevation eps on the column of :func:`column_setup`.

    ``v_j = g_j prod_l (1 - g_l)`` over the components l nearer than j by ``grid.margin`` (g the
    footprints, soft boxes in azimuth times elevation): the beam passes each nearer surface with
    the probability that it misses it.
    """
    for a in range(m):
        j = idx[a]
        v[j] = hp[j] * _foot_eps(geo, j, rho[j], eps, grid)
    pas = 1.0
    p = 0
    for a in range(m):
        j = idx[a]
        while p < a and rho[idx[p]] < rho[j] - grid.margin:
            l = idx[p]  # noqa: E741
            pas *= 1.0 - hp[l] * _foot_eps(geo, l, rho[l], eps, grid)
            p += 1
        v[j] *= pas


# --------------------------------------------------------------------------- the normaliser

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
#: Gauss-Legendre panels of the smooth part of the azimuth integral are at most this wide (rad)
PANEL = 0.25
#: step of the central differences of the edge corrections (rad)
_FD_STEP = 0.003


@njit
def _band(geo, j, rho):
    return math.atan2(geo[j, Geo.ZLO], rho), math.atan2(geo[j, Geo.ZHI], rho)


@njit
def _lattice_sum(lo, hi, grid):
    """Sum over the channels of the soft box [lo, hi] (channels deep inside count 1 without an erfc)."""
    w = grid.w_eps
    tot = 0.0
    chan = grid.chan
    for c in range(chan.shape[0]):
        e = chan[c]
        if e < lo - TAIL * w:
            continue
        if e > hi + TAIL * w:
            break
        if lo + TAIL * w < e < hi - TAIL * w:
            tot += 1.0
        else:
            tot += soft_box(e, lo, hi, w)
    return tot


@njit
def _lattice_pair(lo1, hi1, lo2, hi2, grid):
    """Sum over the channels of the product of two soft boxes."""
    w = grid.w_eps
    a = max(lo1, lo2) - TAIL * w
    b = min(hi1, hi2) + TAIL * w
    tot = 0.0
    chan = grid.chan
    for c in range(chan.shape[0]):
        e = chan[c]
        if e < a:
            continue
        if e > b:
            break
        tot += soft_box(e, lo1, hi1, w) * soft_box(e, lo2, hi2, w)
    return tot


@njit
def _lattice_triple(lo1, hi1, lo2, hi2, lo3, hi3, grid):
    """Sum over the channels of the product of three soft boxes."""
    w = grid.w_eps
    a = max(lo1, lo2, lo3) - TAIL * w
    b = min(hi1, hi2, hi3) + TAIL * w
    tot = 0.0
    chan = grid.chan
    for c in range(chan.shape[0]):
        e = chan[c]
        if e < a:
            continue
        if e > b:
            break
        tot += soft_box(e, lo1, hi1, w) * soft_box(e, lo2, hi2, w) * soft_box(e, lo3, hi3, w)
    return tot


@njit
def _continuous_triple(lo1, hi1, lo2, hi2, lo3, hi3, grid):
    """Integral over elevation of three soft boxes and the field (midpoint rule: the integrand vanishes at its ends)."""
    w = grid.w_eps
    a = max(lo1, lo2, lo3, grid.el_lo) - TAIL * w
    b = min(hi1, hi2, hi3, grid.el_hi) + TAIL * w
    if b <= a:
        return 0.0
    n = int(math.ceil((b - a) / grid.deps))
    if n < 8:
        n = 8
    h = (b - a) / n
    tot = 0.0
    for i in range(n):
        e = a + (i + 0.5) * h
        tot += (soft_box(e, lo1, hi1, w) * soft_box(e, lo2, hi2, w) * soft_box(e, lo3, hi3, w)
                * soft_box(e, grid.el_lo, grid.el_hi, w))
    return tot * h


@njit
def _nearer(geo, l, phi, rho, grid):
    """The distance of l's plane on azimuth phi when l is nearer than rho by the margin, else 0."""
    sl = math.sin(phi) * geo[l, Geo.CT] - math.cos(phi) * geo[l, Geo.ST]
    if sl == 0.0:
        return 0.0
    rl = geo[l, Geo.C] / sl
    if rl <= 0.0 or not rl < rho - grid.margin:
        return 0.0
    return rl


@njit
def _s(mode, geo, j, l, l2, d, kappa, grid):
    """The smooth factor of the azimuth integrand at d = phi - beta_j.

    mode 0: ``q_j E_j`` (E the elevation measure of j's band within the field);
    mode 1: ``q_j [l nearer] E_jl`` (E_jl the measure of the product of j's and l's bands);
    mode 2: ``q_j [l, l2 nearer] E_jll2`` (the product of three bands).
    """
    phi = wrap(geo[j, Geo.BETA] + d)
    sn = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
    if sn == 0.0:
        return 0.0
    rho = geo[j, Geo.C] / sn
    if rho <= 0.0:
        return 0.0
    q = detection(geo, j, phi, kappa, grid)
    if q == 0.0:
        return 0.0
    lo, hi = _band(geo, j, rho)
    if mode == 0:
        if grid.lattice == 1:
            return q * grid.chan_w * _lattice_sum(lo, hi, grid)
        return q * soft_box_overlap(lo, hi, grid.el_lo, grid.el_hi, grid.w_eps)
    rl = _nearer(geo, l, phi, rho, grid)
    if rl == 0.0:
        return 0.0
    lo2, hi2 = _band(geo, l, rl)
    if mode == 1:
        if grid.lattice == 1:
            return q * grid.chan_w * _lattice_pair(lo, hi, lo2, hi2, grid)
        t = 2.0 * TAIL * grid.w_eps
        if max(lo, lo2) > grid.el_lo + t and min(hi, hi2) < grid.el_hi - t:  # the field is 1 on the overlap
            return q * soft_box_overlap(lo, hi, lo2, hi2, grid.w_eps)
        return q * _continuous_triple(lo, hi, lo2, hi2, -4.0, 4.0, grid)
    r2 = _nearer(geo, l2, phi, rho, grid)
    if r2 == 0.0:
        return 0.0
    lo3, hi3 = _band(geo, l2, r2)
    if grid.lattice == 1:
        return q * grid.chan_w * _lattice_triple(lo, hi, lo2, hi2, lo3, hi3, grid)
    return q * _continuous_triple(lo, hi, lo2, hi2, lo3, hi3, grid)


@njit
def _boxes(nb, blo, bhi, d, w):
    p = 1.0
    for b in range(nb):
        p *= soft_box(d, blo[b], bhi[b], w)
        if p == 0.0:
            return 0.0
    return p


@njit
def _derivs(mode, geo, j, l, l2, x, kappa, grid):
    """The first and third derivatives of s at x, by central differences of step ``_FD_STEP``."""
    h = _FD_STEP
    sp1 = _s(mode, geo, j, l, l2, x + h, kappa, grid)
    sm1 = _s(mode, geo, j, l, l2, x - h, kappa, grid)
    sp2 = _s(mode, geo, j, l, l2, x + 2.0 * h, kappa, grid)
    sm2 = _s(mode, geo, j, l, l2, x - 2.0 * h, kappa, grid)
    return (sp1 - sm1) / (2.0 * h), (sp2 - 2.0 * sp1 + 2.0 * sm1 - sm2) / (2.0 * h * h * h)


@njit
def _edge_term(who, geo, x, kappa, grid, sign):
    """A lone soft edge's correction at x: ``sign (w^2/2 s1 + w^4/8 s3)``, s1 and s3 the derivatives
    of the integrand ``who = (mode, j, l, l2)`` (:func:`_s`).

    The soft box is the hard box convolved with N(0, w^2), so its integral against s is the hard
    box's integral of s smoothed by the same Gaussian, whose expansion in w gives these terms.
    """
    mode, j, l, l2 = who
    w = grid.w_phi
    d1, d3 = _derivs(mode, geo, j, l, l2, x, kappa, grid)
    return sign * (0.5 * w * w * d1 + 0.125 * w * w * w * w * d3)


@njit
def _fine(who, geo, span, boxes, kappa, grid, open_end):
    """Midpoint sum of boxes times s over ``span = (a, b)`` with a step of at most ``grid.dphi``
    (``who = (mode, j, l, l2)`` names the integrand, ``boxes = (nb, blo, bhi)`` the boxes).

    The integrand vanishes at both ends except at the one ``open_end`` names (-1: a, +1: b,
    0: none), where it meets the smooth middle; there the midpoint rule's Euler-Maclaurin terms
    (h^2/24 and 7 h^4/5760 times the first and third derivatives) are added; the soft edges are
    resolved by the step, so nothing else is left.
    """
    mode, j, l, l2 = who
    a, b = span
    nb, blo, bhi = boxes
    n = int(math.ceil((b - a) / grid.dphi))
    if n < 4:
        n = 4
    h = (b - a) / n
    tot = 0.0
    for i in range(n):
        d = a + (i + 0.5) * h
        bx = _boxes(nb, blo, bhi, d, grid.w_phi)
        if bx > 0.0:
            tot += bx * _s(mode, geo, j, l, l2, d, kappa, grid)
    tot *= h
    if open_end != 0:
        x = b if open_end > 0 else a
        d1, d3 = _derivs(mode, geo, j, l, l2, x, kappa, grid)
        sgn = 1.0 if open_end > 0 else -1.0
        tot += sgn * (h * h / 24.0 * d1 - 7.0 * h ** 4 / 5760.0 * d3)
    return tot


@njit
def _gauss(who, geo, a, b, kappa, grid):
    """Gauss-Legendre panels of s over [a, b] (where every box is 1); ``who = (mode, j, l, l2)``."""
    mode, j, l, l2 = who
    if b <= a:
        return 0.0
    n = int(math.ceil((b - a) / PANEL))
    h = (b - a) / n
    tot = 0.0
    for p in range(n):
        c = a + (p + 0.5) * h
        for i in range(_GL_X.shape[0]):
            tot += _GL_W[i] * _s(mode, geo, j, l, l2, c + 0.5 * h * _GL_X[i], kappa, grid)
    return tot * 0.5 * h


@njit
def _integrate(who, geo, boxes, kappa, grid):
    """Integral over d of ``prod_b softbox_b(d) s(d)`` (``boxes = (nb, blo, bhi)`` in d = phi - beta_j
    coordinates; ``who = (mode, j, l, l2)`` names s, :func:`_s`).

    A soft box is the hard box convolved with N(0, w^2), so where one edge is alone (no other
    edge within 2 TAIL w) its box is the hard one plus the correction of :func:`_edge_term`;
    clustered edges are summed on fine nodes; the smooth middle is Gauss-Legendre.
    """
    nb, blo, bhi = boxes
    w = grid.w_phi
    A = blo[0]
    B = bhi[0]
    for b in range(1, nb):
        A = max(A, blo[b])
        B = min(B, bhi[b])
    if B - A < -2.0 * TAIL * w:
        return 0.0
    span = 2.0 * TAIL * w
    nleft = 0
    lmin = A
    nright = 0
    rmax = B
    for b in range(nb):
        if blo[b] > A - span:
            nleft += 1
            lmin = min(lmin, blo[b])
        if bhi[b] < B + span:
            nright += 1
            rmax = max(rmax, bhi[b])
    if B - A < 2.0 * span:  # narrow: fine nodes over the whole support
        return _fine(who, geo, (lmin - TAIL * w, rmax + TAIL * w), boxes, kappa, grid, 0)
    tot = 0.0
    if nleft == 1:
        g0 = A
        tot += _edge_term(who, geo, A, kappa, grid, -1.0)
    else:
        g0 = A + TAIL * w
        tot += _fine(who, geo, (lmin - TAIL * w, g0), boxes, kappa, grid, 1)
    if nright == 1:
        g1 = B
        tot += _edge_term(who, geo, B, kappa, grid, 1.0)
    else:
        g1 = B - TAIL * w
        tot += _fine(who, geo, (g1, rmax + TAIL * w), boxes, kappa, grid, -1)
    return tot + _gauss(who, geo, g0, g1, kappa, grid)


@njit
def _own_boxes(geo, j, grid, blo, bhi):
    """j's azimuth box and the field of view's, in d = phi - beta_j; returns their number."""
    blo[0] = geo[j, Geo.LO]
    bhi[0] = geo[j, Geo.HI]
    if grid.full == 1:
        return 1
    half = 0.5 * (grid.az_hi - grid.az_lo)
    mid = wrap(0.5 * (grid.az_lo + grid.az_hi) - geo[j, Geo.BETA])
    blo[1] = mid - half
    bhi[1] = mid + half
    return 2


@njit
def overlaps(geo, j, l, grid):
    """Whether the azimuth windows of j and l (soft tails included) overlap."""
    return overlaps_within(geo, j, l, TAIL * grid.w_phi)


@njit
def overlaps_within(geo, j, l, w):
    """Whether the azimuth windows of j and l, each widened by w (rad), overlap."""
    off = wrap(geo[l, Geo.BETA] - geo[j, Geo.BETA])
    return geo[l, Geo.LO] + off - w < geo[j, Geo.HI] + w and geo[l, Geo.HI] + off + w > geo[j, Geo.LO] - w


#: bearings at which :func:`may_occlude` compares two planes' distances, and its slack (m)
_OCC_SAMPLES = 33
_OCC_SLACK = 0.01


@njit
def may_occlude(geo, j, l, grid):
    """Whether j can be nearer than l by the margin on some beam of their common window.

    The gap between two planes along a beam varies smoothly with its bearing; it is compared on
    ``_OCC_SAMPLES`` bearings across the common window with a slack of ``_OCC_SLACK`` below the
    margin, so a window of any width on which j is nearer by the margin is not missed.
    """
    t = TAIL * grid.w_phi
    mid = geo[j, Geo.BETA]
    off = wrap(geo[l, Geo.BETA] - mid)
    a = max(geo[j, Geo.LO], geo[l, Geo.LO] + off) - t
    b = min(geo[j, Geo.HI], geo[l, Geo.HI] + off) + t
    if b < a:
        return False
    for s in range(_OCC_SAMPLES):
        phi = mid + a + (b - a) * s / (_OCC_SAMPLES - 1)
        sj = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
        sl = math.sin(phi) * geo[l, Geo.CT] - math.cos(phi) * geo[l, Geo.ST]
        if sj == 0.0:
            continue
        rj = geo[j, Geo.C] / sj
        if rj <= 0.0:
            continue
        if sl == 0.0:
            continue
        rl = geo[l, Geo.C] / sl
        if rl > 0.0 and rj < rl - grid.margin + _OCC_SLACK:
            return True
    return False


@njit
def _free(geo, j, kappa, grid):
    """The free term of N_j: its footprint's measure with nothing in front."""
    blo = np.empty(4)
    bhi = np.empty(4)
    nb = _own_boxes(geo, j, grid, blo, bhi)
    return _integrate((0, j, j, j), geo, (nb, blo, bhi), kappa, grid)


@njit
def _pair(geo, j, l, kappa, grid):
    """P_jl: the part of j's footprint that l covers where l is nearer (0 when they do not overlap)."""
    if l == j or geo[j, Geo.VALID] == 0.0 or geo[l, Geo.VALID] == 0.0 or not overlaps(geo, j, l, grid):
        return 0.0
    blo = np.empty(4)
    bhi = np.empty(4)
    nb = _own_boxes(geo, j, grid, blo, bhi)
    off = wrap(geo[l, Geo.BETA] - geo[j, Geo.BETA])
    blo[nb] = geo[l, Geo.LO] + off
    bhi[nb] = geo[l, Geo.HI] + off
    return _integrate((1, j, l, l), geo, (nb + 1, blo, bhi), kappa, grid)


@njit
def _triple(geo, j, l, l2, kappa, grid):
    """T_jll2: the part of j's footprint that l and l2 cover together where both are nearer."""
    if (l == j or l2 == j or l == l2 or geo[j, Geo.VALID] == 0.0 or geo[l, Geo.VALID] == 0.0
            or geo[l2, Geo.VALID] == 0.0 or not overlaps(geo, j, l, grid) or not overlaps(geo, j, l2, grid)
            or not overlaps(geo, l, l2, grid)):
        return 0.0
    blo = np.empty(4)
    bhi = np.empty(4)
    nb = _own_boxes(geo, j, grid, blo, bhi)
    off = wrap(geo[l, Geo.BETA] - geo[j, Geo.BETA])
    blo[nb] = geo[l, Geo.LO] + off
    bhi[nb] = geo[l, Geo.HI] + off
    off2 = wrap(geo[l2, Geo.BETA] - geo[j, Geo.BETA])
    blo[nb + 1] = geo[l2, Geo.LO] + off2
    bhi[nb + 1] = geo[l2, Geo.HI] + off2
    return _integrate((2, j, l, l2), geo, (nb + 2, blo, bhi), kappa, grid)


#: a component whose visible footprint is below this share of its free one is hidden: N_j = 0.
#: N_j is then a difference of integrals that nearly cancel, its rounding is all that is left,
#: and a density of w_j / N_j at the few returns the soft edges leave would be arbitrarily large:
#: EM found a hidden strip with N_j = 5e-93 that "gained" 7,800 nats (shifted scene 6008)
VISIBLE_MIN = 0.01


@njit
def _visible(tot, free):
    """The normaliser ``tot``, or 0 where it is under :data:`VISIBLE_MIN` of the free footprint ``free``."""
    return tot if tot > VISIBLE_MIN * free else 0.0


@njit
def from_parts(k, j, F, P, T):
    """N_j from its cached parts: ``F_j - sum_l P_jl + sum_{l < l2} T_jll2`` (0 when hidden: :data:`VISIBLE_MIN`)."""
    tot = F[j]
    for l in range(k):  # noqa: E741
        tot -= P[j, l]
    for l in range(k):  # noqa: E741
        for l2 in range(l + 1, k):
            tot += T[j, l, l2]
    return _visible(tot, F[j])


@njit
def parts(geo, k, j, kappa, grid, F, P, T):
    """Every part of N_j into F[j], P[j, :k], T[j, :k, :k] (T for l < l2); returns N_j."""
    for l in range(k):  # noqa: E741
        P[j, l] = 0.0
        for l2 in range(k):
            T[j, l, l2] = 0.0
    if geo[j, Geo.VALID] == 0.0:
        F[j] = 0.0
        return 0.0
    F[j] = _free(geo, j, kappa, grid)
    for l in range(k):  # noqa: E741
        P[j, l] = _pair(geo, j, l, kappa, grid)
        if P[j, l] == 0.0:
            continue
        for l2 in range(l + 1, k):
            T[j, l, l2] = _triple(geo, j, l, l2, kappa, grid)
    return from_parts(k, j, F, P, T)


@njit
def update_parts(geo, k, c, kappa, grid, FPT, norm, aff):
    """After component c changed: its own parts (``FPT = (F, P, T)``, :func:`parts`), and the terms that
    involve c of every other l with ``aff[l]``.

    ``aff`` must hold every l whose parts involve c before or after (those c may occlude); their
    normalisers are then re-summed into ``norm``.
    """
    F, P, T = FPT
    norm[c] = parts(geo, k, c, kappa, grid, F, P, T)
    for l in range(k):  # noqa: E741
        if l == c or not aff[l]:
            continue
        P[l, c] = _pair(geo, l, c, kappa, grid)
        for l2 in range(k):
            if l2 == l or l2 == c:
                continue
            a = min(c, l2)
            b = max(c, l2)
            T[l, a, b] = _triple(geo, l, a, b, kappa, grid) if P[l, c] != 0.0 and P[l, l2] != 0.0 else 0.0
        norm[l] = from_parts(k, l, F, P, T)


@njit
def normaliser(geo, k, j, kappa, grid):
    """N_j: the measure of component j's visible footprint, weighted by detection and the field.

    With the occlusion factor a product over the nearer components, inclusion-exclusion gives
    ``N_j = F_j - sum_l P_jl + sum_{l < l2} T_jll2 - ...``: F the free footprint's measure, P the
    part that a nearer l covers, T the part that two nearer ones cover together, each an azimuth
    integral (:func:`_integrate`) whose elevation part is in closed form, a channel sum or a short
    midpoint sum.  The series stops after T: exact where at most two nearer components overlap
    on a beam, an overestimate (Bonferroni) where more do.  :func:`parts` keeps the terms, so
    that a change of one component recomputes only those that involve it (:func:`update_parts`).
    """
    if geo[j, Geo.VALID] == 0.0:
        return 0.0
    free = _free(geo, j, kappa, grid)
    tot = free
    for l in range(k):  # noqa: E741
        pjl = _pair(geo, j, l, kappa, grid)
        if pjl == 0.0:
            continue
        tot -= pjl
        for l2 in range(l + 1, k):
            if _pair(geo, j, l2, kappa, grid) != 0.0:
                tot += _triple(geo, j, l, l2, kappa, grid)
    return _visible(tot, free)


@njit
def point_log_density(pts, grid, i, comps, cbuf, out):
    """``out[j] = log(w_j p_j(x_i))`` for j < k (``-inf`` where 0) at point i, for the components
    ``comps = (geo, k, norm, kappa)``; ``cbuf = (idx, rho, hp, v)`` is the column scratch.

    ``out`` has length >= k; the junk's term is ``log w0 + grid.log_junk`` (not computed here).
    """
    geo, k, norm, kappa = comps
    idx, rho, hp, v = cbuf
    phi = pts.phi[i]
    eps = pts.eps[i]
    for j in range(k):
        out[j] = -np.inf
    m = column_setup(geo, k, phi, grid, idx, rho, hp)
    if m == 0:
        return
    column_visible(geo, idx, m, rho, hp, eps, grid, v)
    fp = field_phi(phi, grid)
    if grid.lattice == 0:
        fp *= field_eps(eps, grid)
    if fp <= 0.0:
        return
    lfp = math.log(fp)
    for a in range(m):
        j = idx[a]
        if v[j] <= 0.0 or norm[j] <= 0.0:
            continue
        q = detection(geo, j, phi, kappa, grid)
        if q <= 0.0:
            continue
        t = geo[j, Geo.T]
        dr = pts.r[i] - rho[j] / pts.ceps[i]
        out[j] = (geo[j, Geo.LOGW] + math.log(v[j]) + math.log(q) + lfp - math.log(norm[j])
                  - 0.5 * (_LOG_2PI + math.log(t)) - 0.5 * dr * dr / t)


@njit
def density_columns(pts, grid, rows, comps, cols, dens, buf):
    """``dens[i, 1 + j] = w_j p_j(x_i)`` for points ``lo <= i < hi`` (``rows = (lo, hi)``) and the
    components j with ``cols[j]`` of ``comps = (geo, k, norm, kappa, w0)``.

    ``dens[i, 0] = w0 p0`` too when ``cols[k]`` (the junk).  ``buf = (idx, rho, hp, v, lbuf)`` is
    scratch: the column buffers and ``lbuf`` of length >= k (it gets each component's constant
    ``w_j / (N_j sqrt(2 pi t_j))``).  The same density as :func:`point_log_density`, computed
    without logarithms.
    """
    lo, hi = rows
    geo, k, norm, kappa, w0 = comps
    idx, rho, hp, v, lbuf = buf
    junk = w0 * math.exp(grid.log_junk)
    for j in range(k):
        t = geo[j, Geo.T]
        lbuf[j] = (math.exp(geo[j, Geo.LOGW]) / (norm[j] * math.sqrt(2.0 * math.pi * t))
                   if norm[j] > 0.0 else 0.0)
    for i in range(lo, hi):
        if cols[k]:
            dens[i, 0] = junk
        for j in range(k):
            if cols[j]:
                dens[i, 1 + j] = 0.0
        phi = pts.phi[i]
        m = column_setup(geo, k, phi, grid, idx, rho, hp)
        if m == 0:
            continue
        fp = field_phi(phi, grid)
        if grid.lattice == 0:
            fp *= field_eps(pts.eps[i], grid)
        if fp <= 0.0:
            continue
        column_visible(geo, idx, m, rho, hp, pts.eps[i], grid, v)
        for a in range(m):
            j = idx[a]
            if not cols[j] or v[j] <= 0.0 or lbuf[j] == 0.0:
                continue
            q = detection(geo, j, phi, kappa, grid)
            if q <= 0.0:
                continue
            t = geo[j, Geo.T]
            dr = pts.r[i] - rho[j] / pts.ceps[i]
            dens[i, 1 + j] = lbuf[j] * v[j] * q * fp * math.exp(-0.5 * dr * dr / t)


@njit
def log_likelihood(dens, k, tot):
    """Row sums of ``dens[:, :k + 1]`` into ``tot`` and the mixture log likelihood (-inf if a row is 0)."""
    ll = 0.0
    for i in range(dens.shape[0]):
        s = 0.0
        for j in range(k + 1):
            s += dens[i, j]
        tot[i] = s
        if s <= 0.0:
            ll = -np.inf
        else:
            ll += math.log(s)
    return ll


@njit
def refresh(pts, grid, state, caches, work):
    """Recompute geometry, every normaliser, every density column and the log likelihood of a state.

    ``state = (comp, k, glob)``; ``caches = (geo, norm, dens, tot)`` are recomputed; ``work = (idx,
    rho, hp, v, lbuf, cols)`` is scratch.
    """
    comp, k, glob = state
    geo, norm = caches[0], caches[1]
    geometry(comp, k, grid, geo)
    kappa = glob[Glob.KAPPA]
    for j in range(k):
        norm[j] = normaliser(geo, k, j, kappa, grid)
    return _columns_and_likelihood(pts, grid, (k, glob), caches, work)


@njit
def refresh_parts(pts, grid, state, caches, FPT, work):
    """:func:`refresh`, keeping every normaliser's parts in ``FPT = (F, P, T)`` (:func:`parts`)."""
    comp, k, glob = state
    geo, norm = caches[0], caches[1]
    F, P, T = FPT
    geometry(comp, k, grid, geo)
    kappa = glob[Glob.KAPPA]
    for j in range(k):
        norm[j] = parts(geo, k, j, kappa, grid, F, P, T)
    return _columns_and_likelihood(pts, grid, (k, glob), caches, work)


@njit
def _columns_and_likelihood(pts, grid, kg, caches, work):
    """Every density column of ``kg = (k, glob)`` into ``caches``'s dens (the normalisers in place),
    and the log likelihood."""
    k, glob = kg
    geo, norm, dens, tot = caches
    idx, rho, hp, v, lbuf, cols = work
    kappa = glob[Glob.KAPPA]
    for j in range(k + 1):
        cols[j] = True
    density_columns(pts, grid, (0, pts.phi.shape[0]), (geo, k, norm, kappa, glob[Glob.W0]), cols, dens,
                    (idx, rho, hp, v, lbuf))
    for i in range(dens.shape[0]):
        for j in range(k + 1, dens.shape[1]):
            dens[i, j] = 0.0
    return log_likelihood(dens, k, tot)


# ----------------------------------------------------------------------------------- inputs


#: softness of the edges in sensor steps (azimuth step, channel step): half a step
SOFTNESS = 0.5
#: the detection cut-off: no return from a surface seen at more than this horizontal incidence
I_MAX_DEG = 72.0
#: softness of the cut-off (deg)
W_INC_DEG = 2.0
#: a component occludes another on a beam when it is nearer by this much (m)
OCCLUSION_MARGIN = 0.05
#: a patch whose plane passes nearer the sensor than this is invalid (edge-on to the beams; m)
C_MIN = 0.05


def make_grid(sensor, *, softness: float = SOFTNESS):
    """The :class:`~samplers.families.patch.layout.Grid` of a :class:`bayesdock.sensor.Sensor`.

    The softness is ``softness`` azimuth steps in azimuth and ``softness`` channel steps in
    elevation (continuous measure: at least 0.4 of the vertical resolution, see
    ``docs/patch_model.md`` §2).
    """
    w_phi = softness * float(sensor.azimuth_step)
    w_eps = softness * float(sensor.elevation_step)
    if sensor.lattice:
        chan = np.ascontiguousarray(np.sort(np.asarray(sensor.channels, dtype=np.float64)))
        area_eps = chan.size * float(sensor.elevation_step)
    else:
        chan = np.zeros(0)
        area_eps = float(sensor.elevation_max - sensor.elevation_min)
    full = 1 if sensor.full_turn else 0
    area_phi = 2.0 * math.pi if full else float(sensor.azimuth_max - sensor.azimuth_min)
    r_span = max(float(sensor.range_max - sensor.range_min), 1e-3)
    return Grid(lattice=1 if sensor.lattice else 0, chan=chan, chan_w=float(sensor.elevation_step),
                w_phi=w_phi, w_eps=w_eps, dphi=w_phi / 1.5, deps=w_eps / 1.5,
                az_lo=float(sensor.azimuth_min), az_hi=float(sensor.azimuth_max), full=full,
                el_lo=float(sensor.elevation_min), el_hi=float(sensor.elevation_max),
                log_junk=-math.log(area_phi * area_eps * r_span), i_max=math.radians(I_MAX_DEG),
                w_inc=math.radians(W_INC_DEG), margin=OCCLUSION_MARGIN, c_min=C_MIN)


def make_points(points):
    """The :class:`~samplers.families.patch.layout.Points` of an (N, 3) array, and the order used.

    Returns
    -------
    pts : Points
        Sorted by azimuth.
    order : ndarray of shape (N,)
        ``pts`` row i is ``points[order[i]]``.
    """
    phi, eps, r = sensor_coordinates(points)
    order = np.argsort(phi, kind="stable")
    c = lambda a: np.ascontiguousarray(a[order], dtype=np.float64)  # noqa: E731
    return Points(phi=c(phi), eps=c(eps), r=c(r), ceps=c(np.cos(eps))), order
