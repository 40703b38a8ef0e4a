"""Each component's normaliser N_j: the measure of its visible footprint weighted by detection and
the field (``docs/patch_model.md`` §3), by inclusion-exclusion over the nearer components that cover
it (free, pair and triple terms, :func:`parts`), each an azimuth integral with the elevation part in
closed form, a channel sum or a short midpoint sum; and the overlap and occlusion tests that say
which pairs can interact (:func:`overlaps`, :func:`may_occlude`)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from bayesdock.jit import njit_exact_unchecked, njit_inline
from samplers.families.patch.footprint import TAIL, detection, soft_box, soft_box_overlap, wrap
from samplers.families.patch.layout import Geo

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


#: Gauss-Legendre panels of the smooth part of the azimuth integral are at most this wide (rad)
PANEL = 0.25


#: step of the central differences of the edge corrections (rad)
_FD_STEP = 0.003


@njit_inline
def _band(geo, j, rho):
    return math.atan2(geo[j, Geo.ZLO], rho), math.atan2(geo[j, Geo.ZHI], rho)


@njit_inline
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


@njit_inline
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


@njit_inline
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


@njit_inline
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


@njit_inline
def _nearer(geo, l, phi, rho, grid):
    """The distance of l's plane on azimuth phi when l is nearer than rho by the margin, else 0."""
    sl = math.sin(phi) * geo[l, Geo.CT] - math.cos(phi) * geo[l, Geo.ST]
    if sl == 0.0:
        return 0.0
    rl = geo[l, Geo.C] / sl
    if rl <= 0.0 or not rl < rho - grid.margin:
        return 0.0
    return rl


#: which integrand :func:`_s` is (the ``mode`` of ``who = (mode, j, l, l2)``).  Each is a plain
#: int64 at run time, never an integer literal: Numba compiles a function once per literal value,
#: so literal modes compiled the whole quadrature chain three times (nine for ``_fine``).
_MODE_FREE, _MODE_PAIR, _MODE_TRIPLE = 0, 1, 2


@njit_exact_unchecked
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
        return _fine(who, geo, (lmin - TAIL * w, rmax + TAIL * w), boxes, kappa, grid, np.int64(0))
    tot = 0.0
    if nleft == 1:
        g0 = A
        tot += _edge_term(who, geo, A, kappa, grid, -1.0)
    else:
        g0 = A + TAIL * w
        tot += _fine(who, geo, (lmin - TAIL * w, g0), boxes, kappa, grid, np.int64(1))
    if nright == 1:
        g1 = B
        tot += _edge_term(who, geo, B, kappa, grid, 1.0)
    else:
        g1 = B - TAIL * w
        tot += _fine(who, geo, (g1, rmax + TAIL * w), boxes, kappa, grid, np.int64(-1))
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
    return _integrate((np.int64(_MODE_FREE), j, j, j), geo, (nb, blo, bhi), kappa, grid)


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
    return _integrate((np.int64(_MODE_PAIR), j, l, l), geo, (nb + 1, blo, bhi), kappa, grid)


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
    return _integrate((np.int64(_MODE_TRIPLE), j, l, l2), geo, (nb + 2, blo, bhi), kappa, grid)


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
