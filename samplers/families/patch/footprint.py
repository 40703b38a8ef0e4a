"""One component's footprint in sensor space: its geometry (:func:`geometry`), the soft boxes in
azimuth and elevation, the detection falloff and cut-off, the field of view, and, per beam, the
components it meets and which of them are visible (:func:`column_setup`, :func:`column_visible`).
The formulas are in ``docs/patch_model.md`` §1-§3; :mod:`~samplers.families.patch.density` is the
module the rest of the family reads them through."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from bayesdock.jit import njit_exact_unchecked, njit_inline
from samplers.families.patch.layout import Col, Geo

#: soft edges are cut to exactly zero this many softness widths outside the hard edge
TAIL = 8.0


_SQRT1_2 = 0.7071067811865476


_INV_SQRT_2PI = 0.3989422804014327


LOG_2PI = 1.8378770664093453


_PI = math.pi


_TWO_PI = 2.0 * math.pi


@njit_inline
def wrap(x):
    """``x`` wrapped to ``(-pi, pi]``."""
    if -_PI < x <= _PI:
        return x
    y = x - _TWO_PI * math.floor((x + _PI) / _TWO_PI)
    return y if y > -_PI else y + _TWO_PI


@njit_inline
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


@njit_inline
def _iphi(x, s):
    """Integral of Phi(u / s) du from -inf to x."""
    return x * 0.5 * math.erfc(-x / s * _SQRT1_2) + s * _INV_SQRT_2PI * math.exp(-0.5 * (x / s) ** 2)


@njit_inline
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


@njit_inline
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


@njit_inline
def _foot_eps(geo, j, rho, eps, grid):
    """H_eps of component j at elevation eps, on a column where its plane is rho away."""
    return soft_box(eps, math.atan2(geo[j, Geo.ZLO], rho), math.atan2(geo[j, Geo.ZHI], rho), grid.w_eps)


@njit_inline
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


@njit_exact_unchecked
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


@njit_exact_unchecked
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
