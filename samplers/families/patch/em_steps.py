"""The patch EM's conditional M-steps of one component (:func:`update_component`): its thickness in
closed form, its plane (the weighted least-squares line, then the yaw refined) and its four edges
(a bracketed search each, :func:`_golden_edge`)."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch import density as dens_mod
from samplers.families.patch.density import geometry, wrap
from samplers.families.patch.em_search import (
    R_MIN,
    Zone,
    affected_set,
    begin_search,
    restore_row,
    save_row,
    trial_gain,
    window_of,
    zone_score,
)
from samplers.families.patch.layout import NCOL, Col, Geo, Glob
from samplers.families.patch.prior import log_prior_component

GOLDEN_RATIO = 0.6180339887498949


@njit
def point_xyz(pts, i):
    """Point i's Cartesian coordinates (m)."""
    c = pts.ceps[i] * pts.r[i]
    return c * math.cos(pts.phi[i]), c * math.sin(pts.phi[i]), math.sin(pts.eps[i]) * pts.r[i]


@njit
def _edge_row(row, which, value):
    """Row with one edge moved: which 0/1 the along edges (lo, hi), 2/3 the up edges; value in the plane frame."""
    out = row.copy()
    th = row[Col.TH]
    ct = math.cos(th)
    st = math.sin(th)
    sc = ct * row[Col.CX] + st * row[Col.CY]
    cn = -st * row[Col.CX] + ct * row[Col.CY]
    if which < 2:
        lo = sc - 0.5 * row[Col.LEN]
        hi = sc + 0.5 * row[Col.LEN]
        if which == 0:
            lo = value
        else:
            hi = value
        s2 = 0.5 * (lo + hi)
        out[Col.LEN] = hi - lo
        out[Col.CX] = ct * s2 - st * cn
        out[Col.CY] = st * s2 + ct * cn
    else:
        lo = row[Col.CZ] - 0.5 * row[Col.HGT]
        hi = row[Col.CZ] + 0.5 * row[Col.HGT]
        if which == 2:
            lo = value
        else:
            hi = value
        out[Col.CZ] = 0.5 * (lo + hi)
        out[Col.HGT] = hi - lo
    return out


@njit
def _edge_factor(pts, i, which, geo, j, rho_i, grid):
    """The footprint factor an edge move changes at point i: the azimuth box (along) or the elevation box (up)."""
    if which < 2:
        d = wrap(pts.phi[i] - geo[j, Geo.BETA])
        return dens_mod.soft_box(d, geo[j, Geo.LO], geo[j, Geo.HI], grid.w_phi)
    return dens_mod.soft_box(pts.eps[i], math.atan2(geo[j, Geo.ZLO], rho_i), math.atan2(geo[j, Geo.ZHI], rho_i),
                             grid.w_eps)


@njit
def _edge_fast(j, which, x, row0, fit, held, caches, old):
    """Q(trial) - Q(current) for one edge of a component that occludes nothing: only its footprint factor
    at its own points and its normaliser change (its plane, detection and occlusion stay).

    ``held = (sel, rsel, rho_sel, base)``: j's points, their responsibilities, plane distances and
    current log footprint factors; ``old = (n_old, lp_old)``: j's normaliser and log prior now.
    """
    pts, comp, k, glob, grid, pr = fit.pts, fit.comp, fit.k, fit.glob, fit.grid, fit.pr
    mass_j = fit.mass[j]
    sel, rsel, rho_sel, base = held
    geo, norm = caches.geo, caches.norm
    n_old, lp_old = old
    trial = _edge_row(row0, which, x)
    if trial[Col.LEN] <= 0.0 or trial[Col.HGT] <= 0.0:
        return -np.inf
    for c in range(NCOL):
        comp[j, c] = trial[c]
    geometry(comp, k, grid, geo)
    for l in range(k):  # noqa: E741
        if l != j and dens_mod.overlaps(geo, j, l, grid) and dens_mod.may_occlude(geo, j, l, grid):
            return -np.inf
    norm.n[j] = dens_mod.parts(geo, k, j, glob[Glob.KAPPA], grid, norm.F, norm.P, norm.T)
    if norm.n[j] <= 0.0:
        return -np.inf
    dq = -mass_j * (math.log(norm.n[j]) - math.log(n_old))
    for a in range(sel.shape[0]):
        f = _edge_factor(pts, sel[a], which, geo, j, rho_sel[a], grid)
        if f <= 0.0:
            return -np.inf
        dq += rsel[a] * (math.log(f) - base[a])
    return dq + log_prior_component(comp[j], glob[Glob.BETA_T], pr) - lp_old


@njit
def _golden_edge(j, which, bracket, fit, caches, cb, edge):
    """One edge's step: the best of four trial positions in [a, b] if it beats the current one
    (``bracket = (a, b, xc, xd, h)``, ``edge = (row0, za, zb, fast, sel, rsel, rho_sel)``).

    The trials: one cell h either side of the current position xc, the vertex of the parabola
    through those and xc (at most 4 h away), and xd, just beyond the outermost point the
    component holds (so an edge far from its points jumps there at once).

    ``fast``: j occludes nothing, so a trial is scored by :func:`_edge_fast` on j's points ``sel``
    (responsibilities ``rsel``, plane distances ``rho_sel``); otherwise by :func:`trial_gain`.
    """
    a, b, xc, xd, h = bracket
    row0, za, zb, fast, sel, rsel, rho_sel = edge
    pts, comp, k, glob, grid, pr = fit.pts, fit.comp, fit.k, fit.glob, fit.grid, fit.pr
    ws_geo, ws_geo_old, ws_norm, ws_norm_old = caches
    base = np.empty(sel.shape[0])
    lp_old = log_prior_component(row0, glob[Glob.BETA_T], pr)
    n_old = ws_norm_old.n[j]
    if fast:
        for s in range(sel.shape[0]):
            f = _edge_factor(pts, sel[s], which, ws_geo_old, j, rho_sel[s], grid)
            base[s] = math.log(f) if f > 0.0 else -np.inf
        A = np.zeros(k, np.bool_)
        zone = Zone(i0=0, i1=0, i2=0, i3=0, band=0, j=j, z_a=0.0, z_b=0.0, window=0)
        q_old = 0.0
    else:
        A = np.zeros(k, np.bool_)
        if which < 2:  # an end moves: the footprint changes only about it
            zone, q_old = begin_search(j, fit, ws_geo, A, cb, (za, zb, np.int64(0), 0.0, 0.0, np.int64(0)))
        else:  # the bottom or top moves: only about its height
            zone, q_old = begin_search(j, fit, ws_geo, A, cb, (za, zb, np.int64(1), a, b, np.int64(0)))
    # candidates: a step of one cell either way, the parabola through them and the current
    # position (Q change 0), and the outermost point's position; a, b bound them all
    x0 = xc
    xs = np.empty(4)
    fs = np.empty(4)
    n = 0
    for s in range(4):
        if s == 0:
            x = x0 - h
        elif s == 1:
            x = x0 + h
        elif s == 2:
            fm = fs[0]
            fp = fs[1]
            curv = fp + fm
            if np.isfinite(fm) and np.isfinite(fp) and curv < 0.0:
                x = x0 - 0.5 * h * (fp - fm) / curv
            else:
                x = x0 + (4.0 * h if fp > fm else -4.0 * h)
            x = min(max(x, x0 - 4.0 * h), x0 + 4.0 * h)
        else:
            x = xd
        x = min(max(x, a), b)
        if fast:
            f = _edge_fast(j, which, x, row0, fit, (sel, rsel, rho_sel, base), caches, (n_old, lp_old))
        else:
            trial = _edge_row(row0, which, x)
            f = -np.inf
            if trial[Col.LEN] > 0.0 and trial[Col.HGT] > 0.0:
                f = trial_gain(j, trial, fit, caches, (za, zb, A, zone, q_old), cb)
        restore_row(comp, j, ws_geo, ws_geo_old, ws_norm, ws_norm_old, row0)
        xs[n] = x
        fs[n] = f
        n += 1
    best = 0
    for s in range(1, n):
        if fs[s] > fs[best]:
            best = s
    if fs[best] > 1e-10:
        trial = _edge_row(row0, which, xs[best])
        for c in range(NCOL):
            comp[j, c] = trial[c]
        geometry(comp, k, grid, ws_geo)
        kappa = glob[Glob.KAPPA]
        for l in range(k):  # noqa: E741
            ws_norm.n[l] = dens_mod.parts(ws_geo, k, l, kappa, grid, ws_norm.F, ws_norm.P, ws_norm.T)
        return True, fs[best]
    return False, 0.0


@njit
def _component_points(j, pts, R, comp):
    """Weighted along / up coordinates of j's points: (sum R, min s, max s, min z, max z) over R > 0.5."""
    th = comp[j, Col.TH]
    ct = math.cos(th)
    st = math.sin(th)
    smin = np.inf
    smax = -np.inf
    zmin = np.inf
    zmax = -np.inf
    for i in range(pts.phi.shape[0]):
        if R[i, 1 + j] > 0.5:
            x, y, z = point_xyz(pts, i)
            s = ct * x + st * y
            smin = min(smin, s)
            smax = max(smax, s)
            zmin = min(zmin, z)
            zmax = max(zmax, z)
    return smin, smax, zmin, zmax


@njit
def _update_thickness(j, fit, geo):
    """Closed-form t given the plane: the maximiser of Q in tau = log t under IG(t_shape, beta_t)."""
    pts, R, comp, glob, pr = fit.pts, fit.R, fit.comp, fit.glob, fit.pr
    S = 0.0
    nj = 0.0
    for i in range(pts.phi.shape[0]):
        r = R[i, 1 + j]
        if r <= 0.0:
            continue
        sn = math.sin(pts.phi[i]) * geo[j, Geo.CT] - math.cos(pts.phi[i]) * geo[j, Geo.ST]
        if sn == 0.0:
            continue
        rho = geo[j, Geo.C] / sn
        dr = pts.r[i] - rho / pts.ceps[i]
        S += r * dr * dr
        nj += r
    # the MAP of tau = log t (the prior's Jacobian t takes one off the IG's shape + 1)
    t = (S + 2.0 * glob[Glob.BETA_T]) / (nj + 2.0 * pr.t_shape)
    t = max(t, pr.t_min)
    comp[j, Col.LT] = math.log(t)
    geo[j, Geo.T] = t


@njit
def _plane_row(j, th, pts, R, comp):
    """Row j rotated to yaw th with the offset refitted by weighted least squares; centre kept along the plane."""
    ct = math.cos(th)
    st = math.sin(th)
    sw = 0.0
    sc = 0.0
    for i in range(pts.phi.shape[0]):
        r = R[i, 1 + j]
        if r <= 0.0:
            continue
        x, y, z = point_xyz(pts, i)
        sw += r
        sc += r * (-st * x + ct * y)
    out = comp[j].copy()
    if sw <= 0.0:
        return out
    c = sc / sw
    s0 = ct * comp[j, Col.CX] + st * comp[j, Col.CY]
    out[Col.TH] = th
    out[Col.CX] = ct * s0 - st * c
    out[Col.CY] = st * s0 + ct * c
    return out


@njit
def _wls_yaw(j, pts, R):
    """Yaw of the weighted least-squares line through j's points (the leading axis of their scatter)."""
    sw = 0.0
    mx = 0.0
    my = 0.0
    for i in range(pts.phi.shape[0]):
        r = R[i, 1 + j]
        if r <= 0.0:
            continue
        x, y, z = point_xyz(pts, i)
        sw += r
        mx += r * x
        my += r * y
    if sw <= 0.0:
        return -1.0
    mx /= sw
    my /= sw
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    for i in range(pts.phi.shape[0]):
        r = R[i, 1 + j]
        if r <= 0.0:
            continue
        x, y, z = point_xyz(pts, i)
        sxx += r * (x - mx) ** 2
        sxy += r * (x - mx) * (y - my)
        syy += r * (y - my) ** 2
    th = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    if th < 0.0:
        th += math.pi
    return th


@njit
def update_component(j, fit, caches, cb, steps):
    """The conditional M-steps of component j: thickness, plane, yaw refinement, the four edges."""
    row0 = np.empty(NCOL)
    _update_thickness(j, fit, caches.geo)
    if fit.mass[j] < 1e-6:
        return
    # the zone of a plane change: j's window now (and the trial's, contained in the union below)
    window = window_of(caches.geo, j, fit.grid)
    _update_plane(j, fit, caches, cb, row0, window)
    _update_edges(j, fit, caches, cb, row0, window)


@njit
def _update_plane(j, fit, caches, cb, row0, window):
    """Component j's plane: the weighted least-squares line as a candidate, then the yaw refined (the
    offset refitted at each yaw); the search's zone is j's ``window`` (a little wider)."""
    pts, R, comp, k, glob, grid = fit.pts, fit.R, fit.comp, fit.k, fit.glob, fit.grid
    geo, geo_old, norm, norm_old = caches
    wa, wb = window
    # one search context on j's window (a little wider, for the trials' windows)
    za = wa - 0.05
    zb = wb + 0.05
    A = np.zeros(k, np.bool_)
    save_row(comp, j, geo, geo_old, norm, norm_old, row0)
    zone, q0 = begin_search(j, fit, geo, A, cb, (za, zb, np.int64(0), 0.0, 0.0, np.int64(1)))
    # the weighted least-squares line as a candidate
    th = _wls_yaw(j, pts, R)
    if th >= 0.0:
        trial = _plane_row(j, th, pts, R, comp)
        d = trial_gain(j, trial, fit, caches, (za, zb, A, zone, q0), cb)
        if d > 1e-10:
            save_row(comp, j, geo, geo_old, norm, norm_old, row0)
            affected_set(j, geo, k, grid, A)
            q0 = zone_score(pts, R, zone, grid, (geo, k, A, glob[Glob.KAPPA]), cb)
        else:
            restore_row(comp, j, geo, geo_old, norm, norm_old, row0)
    # yaw: a step either way and the parabola's vertex (at most 1 deg away), the offset refitted at each yaw
    th0 = comp[j, Col.TH]
    hth = 0.004
    best_th = th0
    best_d = 0.0
    fm = -np.inf
    fp = -np.inf
    for s in range(3):
        if s == 0:
            x = th0 - hth
        elif s == 1:
            x = th0 + hth
        else:
            curv = fp + fm
            if np.isfinite(fm) and np.isfinite(fp) and curv < 0.0:
                x = th0 - 0.5 * hth * (fp - fm) / curv
            else:
                x = th0 + (4.0 * hth if fp > fm else -4.0 * hth)
            x = min(max(x, th0 - 4.0 * hth), th0 + 4.0 * hth)
        tt = x % math.pi
        trial = _plane_row(j, tt, pts, R, comp)
        d = trial_gain(j, trial, fit, caches, (za, zb, A, zone, q0), cb)
        restore_row(comp, j, geo, geo_old, norm, norm_old, row0)
        if s == 0:
            fm = d
        elif s == 1:
            fp = d
        if d > best_d:
            best_d = d
            best_th = tt
    if best_d > 1e-10:
        trial = _plane_row(j, best_th, pts, R, comp)
        trial_gain(j, trial, fit, caches, (za, zb, A, zone, q0), cb)


@njit
def _update_edges(j, fit, caches, cb, row0, window):
    """Component j's four edges, each bracketed about the outermost point the component holds and
    stepped by :func:`_golden_edge`; an up edge's zone is j's ``window`` before the plane step."""
    pts, R, comp, k, grid = fit.pts, fit.R, fit.comp, fit.k, fit.grid
    geo, geo_old, norm, norm_old = caches
    wa, wb = window
    smin, smax, zmin, zmax = _component_points(j, pts, R, comp)
    nsel = 0
    for i in range(pts.phi.shape[0]):
        if R[i, 1 + j] > R_MIN:
            nsel += 1
    sel = np.empty(nsel, np.int64)
    rsel = np.empty(nsel)
    rho_sel = np.empty(nsel)
    nsel = 0
    for i in range(pts.phi.shape[0]):
        if R[i, 1 + j] > R_MIN:
            sel[nsel] = i
            rsel[nsel] = R[i, 1 + j]
            nsel += 1
    A = np.zeros(k, np.bool_)
    for which in range(4):
        affected_set(j, geo, k, grid, A)
        fast = np.bool_(True)  # a typed bool, not a literal: _golden_edge gets one typing, not two
        for l in range(k):  # noqa: E741
            if l != j and A[l]:
                fast = np.bool_(False)
        if fast:
            for s in range(nsel):
                phi = pts.phi[sel[s]]
                sn = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
                rho_sel[s] = geo[j, Geo.C] / sn if sn != 0.0 else 0.0
        save_row(comp, j, geo, geo_old, norm, norm_old, row0)
        th = comp[j, Col.TH]
        ct = math.cos(th)
        st = math.sin(th)
        sc = ct * comp[j, Col.CX] + st * comp[j, Col.CY]
        cn = -st * comp[j, Col.CX] + ct * comp[j, Col.CY]
        L = comp[j, Col.LEN]
        H = comp[j, Col.HGT]
        if which < 2:
            cur = sc - 0.5 * L if which == 0 else sc + 0.5 * L
            data = smin if which == 0 else smax
            rng = math.hypot(cur, cn)
            cell = rng * grid.w_phi * 2.0 / max(abs(cn) / max(rng, 1e-9), 0.2)
        else:
            cur = comp[j, Col.CZ] - 0.5 * H if which == 2 else comp[j, Col.CZ] + 0.5 * H
            data = zmin if which == 2 else zmax
            cell = math.hypot(sc, cn) * grid.w_eps * 2.0
        if not math.isfinite(data):
            data = cur
        a = min(cur, data) - 3.0 * cell
        b = max(cur, data) + 3.0 * cell
        # keep the opposite edge fixed: the bracket may not cross it
        if which == 0:
            b = min(b, sc + 0.5 * L - 1e-3)
        elif which == 1:
            a = max(a, sc - 0.5 * L + 1e-3)
        elif which == 2:
            b = min(b, comp[j, Col.CZ] + 0.5 * H - 1e-3)
        else:
            a = max(a, comp[j, Col.CZ] - 0.5 * H + 1e-3)
        if b <= a:
            continue
        if which < 2:
            # the zone: points whose bearing lies near the bracket
            pa = math.atan2(st * a + ct * cn, ct * a - st * cn)
            pb = math.atan2(st * b + ct * cn, ct * b - st * cn)
            mid = math.atan2(comp[j, Col.CY], comp[j, Col.CX])
            da = wrap(pa - mid)
            db = wrap(pb - mid)
            t = 2.0 * dens_mod.TAIL * grid.w_phi
            za = mid + min(da, db) - t
            zb = mid + max(da, db) + t
        else:
            za = wa - 0.02
            zb = wb + 0.02
        xd = data - 0.5 * cell if which in (0, 2) else data + 0.5 * cell
        _golden_edge(j, which, (a, b, cur, xd, 0.5 * cell), fit, caches, cb, (row0, za, zb, fast, sel, rsel, rho_sel))
