r"""MAP-EM for the sensor-space patch family (``docs/patch_model.md`` §5), compiled with Numba.

One iteration:

1. **E-step** (:func:`samplers.families.patch.density.refresh`): every normaliser, every
   component's density at every point, the log likelihood; responsibilities
   :math:`R_{nj} = w_j p_j(x_n) / \sum_l w_l p_l(x_n)`.
2. **Conditional M-steps**, a GEM sequence on
   :math:`Q(\Theta) = \sum_n \sum_l R_{nl} \log w_l p_l(x_n \mid \Theta) + \log p(\Theta)`:
   each step changes one group of one component's parameters only if Q increases, so the log
   posterior never decreases (:math:`\log p(\Theta \mid x) - \log p(\Theta_{old} \mid x) \ge
   Q(\Theta) - Q(\Theta_{old})`):

   * weights: :math:`w_l \propto \sum_n R_{nl} + \alpha - 1` (closed form);
   * t: closed form, :math:`t = (S + 2\beta_t) / (n_j + 2 s_t + 2)`, S the weighted squared
     range residuals (t enters nothing else);
   * the plane: the weighted least-squares line of the component's points as a candidate, then
     a golden-section refinement of the yaw on Q (the offset refitted at each yaw);
   * each of the four edges by a golden-section maximisation of Q, bracketed about the
     outermost point the component holds;
   * the detection falloff :math:`\kappa` by golden section (every normaliser changes).

   A change of component j changes Q only through the points whose footprint it touches (its
   *zone*) and the normalisers of j and of the components it overlaps, so each trial is
   scored on the zone alone, plus the normalisers' change times the rest of each component's
   responsibility mass.

Everything runs on one thread, so a fit depends on its starts alone, not on the thread count.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from bayesdock._jit import njit_exact as njit
from bayesdock.errors import InputError
from samplers.families.patch import density as dens_mod
from samplers.families.patch.density import geometry, refresh, wrap
from samplers.families.patch.layout import NCOL, NGEO, NGLOB, Col, Geo, Glob
from samplers.families.patch.prior import log_prior_component, log_prior_state

__all__ = ["PatchFit", "fit_em", "em_iterate", "GOLDEN_STEPS"]

#: golden-section steps per one-dimensional maximisation (the bracket shrinks by 0.618 each)
GOLDEN_STEPS = 9
#: responsibilities below this are left out of the M-steps' scores: a point a component holds with
#: probability r changes the log posterior by at most about r when that component moves away from it
R_MIN = 1e-10
#: EM stops when an iteration gains less than this (nats of log posterior)
TOL = 0.02
_GR = 0.6180339887498949


# ---------------------------------------------------------------------------------- kernels


@njit
def _ranges(phi, a, b):
    """Index ranges (i0, i1, i2, i3) of the sorted azimuths inside the wrapped interval [a, b]."""
    n = phi.shape[0]
    if b - a >= 2.0 * math.pi:
        return 0, n, 0, 0
    a = wrap(a)
    b = a + (b - a if b > a else 0.0)
    # b may exceed pi: two ranges
    if b <= math.pi:
        return np.searchsorted(phi, a), np.searchsorted(phi, b, side="right"), 0, 0
    return np.searchsorted(phi, a), n, 0, np.searchsorted(phi, b - 2.0 * math.pi, side="right")


@njit
def _window(geo, j, grid):
    """The absolute azimuth interval of j's footprint, soft tails included."""
    t = dens_mod.TAIL * grid.w_phi
    return geo[j, Geo.BETA] + geo[j, Geo.LO] - t, geo[j, Geo.BETA] + geo[j, Geo.HI] + t


@njit
def _log_ps(pts, i, grid, comps, cb):
    """``out[l]`` = log of component l's density at point i without weight and normaliser, for l in A
    (``comps = (geo, k, A, kappa)``; ``cb = (idx, rho, hp, v, out)`` the column scratch and output)."""
    geo, k, A, kappa = comps
    sc_idx, sc_rho, sc_hp, sc_v, out = cb
    phi = pts.phi[i]
    for l in range(k):  # noqa: E741
        if A[l]:
            out[l] = -np.inf
    m = dens_mod.column_setup(geo, k, phi, grid, sc_idx, sc_rho, sc_hp)
    if m == 0:
        return
    dens_mod.column_visible(geo, sc_idx, m, sc_rho, sc_hp, pts.eps[i], grid, sc_v)
    fp = dens_mod.field_phi(phi, grid)
    if grid.lattice == 0:
        fp *= dens_mod.field_eps(pts.eps[i], grid)
    if fp <= 0.0:
        return
    for a in range(m):
        l = sc_idx[a]  # noqa: E741
        if not A[l] or sc_v[l] <= 0.0:
            continue
        q = dens_mod.detection(geo, l, phi, kappa, grid)
        if q <= 0.0:
            continue
        t = geo[l, Geo.T]
        dr = pts.r[i] - sc_rho[l] / pts.ceps[i]
        out[l] = math.log(sc_v[l] * q * fp) - 0.5 * math.log(t) - 0.5 * dr * dr / t


@njit
def _in_band(pts, i, geo, zone, grid):
    """Whether point i lies in the zone's elevation band (always, without one)."""
    if zone.band == 0:
        return True
    j = zone.j
    phi = pts.phi[i]
    sn = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
    if sn == 0.0:
        return False
    rho = geo[j, Geo.C] / sn
    if rho <= 0.0:
        return False
    t = dens_mod.TAIL * grid.w_eps
    e = pts.eps[i]
    return math.atan2(zone.z_a, rho) - t <= e <= math.atan2(zone.z_b, rho) + t


@njit
def _score(pts, R, zone, grid, comps, cb):
    """Sum over the zone's points and the components l in A of R_nl times l's log density (as :func:`_log_ps`;
    ``comps = (geo, k, A, kappa)``)."""
    geo, k, A = comps[0], comps[1], comps[2]
    out = cb[4]
    q = 0.0
    for rr in range(2):
        lo = zone.i0 if rr == 0 else zone.i2
        hi = zone.i1 if rr == 0 else zone.i3
        for i in range(lo, hi):
            held = False
            for l in range(k):  # noqa: E741
                if A[l] and R[i, 1 + l] > R_MIN:
                    held = True
                    break
            if not held or not _in_band(pts, i, geo, zone, grid):
                continue
            _log_ps(pts, i, grid, comps, cb)
            for l in range(k):  # noqa: E741
                r = R[i, 1 + l]
                if A[l] and r > R_MIN:
                    if out[l] == -np.inf:
                        return -np.inf
                    q += r * out[l]
    return q


@njit
def _affected(j, geo, k, grid, A):
    """A[l]: j itself, and the components j may occlude (whose densities a change of j can change)."""
    for l in range(k):  # noqa: E741
        A[l] = l == j or (dens_mod.overlaps(geo, j, l, grid) and dens_mod.may_occlude(geo, j, l, grid))


@njit
def _begin(j, fit, geo, A, cb, spec):
    """A search's fixed part: the affected set, its zone and the current score on it.

    ``spec = (za, zb, band, z_a, z_b, window)``: the azimuth zone, the elevation band (``band`` 1:
    heights ``z_a..z_b``), whether trials must keep j's window inside the zone (:class:`Zone`).
    """
    pts, R, k, glob, grid = fit.pts, fit.R, fit.k, fit.glob, fit.grid
    za, zb, band, z_a, z_b, window = spec
    _affected(j, geo, k, grid, A)
    i0, i1, i2, i3 = _ranges(pts.phi, za, zb)
    zone = Zone(i0=i0, i1=i1, i2=i2, i3=i3, band=band, j=j, z_a=z_a, z_b=z_b, window=window)
    q = _score(pts, R, zone, grid, (geo, k, A, glob[Glob.KAPPA]), cb)
    return zone, q


@njit
def _trial(j, trial, fit, caches, search, cb):
    """Q(trial) - Q(current) for row j replaced by ``trial`` (``search = (za, zb, A, zone, q_old)``: the
    search's zone, affected set and current score, :func:`_begin`).

    Only j and the components it may occlude (A) change: their densities where j's footprint
    changes -- the zone [za, zb], which must hold j's window before and after -- and their
    normalisers everywhere, so
    ``dQ = score_new - score_old - sum_{l in A} mass_l (log N_l' - log N_l) + log p(trial) - log p(row)``.
    A trial that would reach a component outside A, or leave the zone, is refused (-inf).  On entry
    ``geo``/``norm`` equal ``geo_old``/``norm_old``; on return they hold the trial
    (:func:`_restore` undoes it).
    """
    pts, R, mass, comp, k, glob, grid, pr = fit
    geo, geo_old, norm, norm_old = caches
    za, zb, A, zone, q_old = search
    kappa = glob[Glob.KAPPA]
    bt = glob[Glob.BETA_T]
    lp_old = log_prior_component(comp[j], bt, pr)
    for c in range(NCOL):
        comp[j, c] = trial[c]
    geometry(comp, k, grid, geo)
    if geo[j, Geo.VALID] == 0.0:
        return -np.inf
    if zone.window == 1:
        mid = geo_old[j, Geo.BETA]
        ta, tb = _window(geo, j, grid)
        ra = wrap(ta - mid)
        if ra < za - mid or ra + (tb - ta) > zb - mid:
            return -np.inf
    for l in range(k):  # noqa: E741
        if not A[l] and dens_mod.overlaps(geo, j, l, grid) and dens_mod.may_occlude(geo, j, l, grid):
            return -np.inf
    dens_mod.update_parts(geo, k, j, kappa, grid, (norm.F, norm.P, norm.T), norm.n, A)
    dq = 0.0
    for l in range(k):  # noqa: E741
        if A[l]:
            if mass[l] > R_MIN:
                if norm.n[l] <= 0.0:
                    return -np.inf
                dq -= mass[l] * (math.log(norm.n[l]) - math.log(norm_old.n[l]))
    q_new = _score(pts, R, zone, grid, (geo, k, A, kappa), cb)
    return q_new - q_old + dq + log_prior_component(comp[j], bt, pr) - lp_old


class Zone(NamedTuple):
    """Where a search's trials can change densities: sorted-azimuth index ranges, optionally an elevation band.

    ``band`` 1: only points whose elevation is within the soft tails of heights ``z_a..z_b`` on
    component ``j``'s plane (an up edge's move); ``window`` 1: trials must keep j's window inside
    the azimuth zone (a move of the whole footprint).
    """

    i0: int
    i1: int
    i2: int
    i3: int
    band: int
    j: int
    z_a: float
    z_b: float
    window: int


class Fit(NamedTuple):
    """What one component's M-steps work on: the returns and their responsibilities, the masses
    (sum of responsibilities per component), the rows (changed in place), the grid, the prior."""

    pts: object  # layout.Points
    R: np.ndarray  # (N, k + 1)
    mass: np.ndarray  # (k,)
    comp: np.ndarray  # (k, NCOL)
    k: int
    glob: np.ndarray  # (NGLOB,)
    grid: object  # layout.Grid
    pr: object  # layout.Prior


class Caches(NamedTuple):
    """The geometry and normalisers of the rows, and the copies a trial is undone from."""

    geo: np.ndarray  # (k, NGEO)
    geo_old: np.ndarray
    norm: object  # Norms
    norm_old: object  # Norms


class Norms(NamedTuple):
    """EM's normalisers and their parts (``density.parts``), saved and restored together."""

    n: np.ndarray  # (k,)
    F: np.ndarray  # (k,)
    P: np.ndarray  # (k, k)
    T: np.ndarray  # (k, k, k)


@dataclass
class EMWorkspace:
    """Scratch arrays of one fit (allocated once)."""

    k: int
    n: int

    def __post_init__(self):
        k = max(self.k, 1)
        self.geo = np.zeros((k, NGEO))
        self.geo_old = np.zeros((k, NGEO))
        self.norm = Norms(n=np.zeros(k), F=np.zeros(k), P=np.zeros((k, k)), T=np.zeros((k, k, k)))
        self.norm_old = Norms(n=np.zeros(k), F=np.zeros(k), P=np.zeros((k, k)), T=np.zeros((k, k, k)))
        self.dens = np.zeros((self.n, k + 1))
        self.tot = np.zeros(self.n)
        self.idx = np.zeros(k, np.int64)
        self.rho = np.zeros(k)
        self.hp = np.zeros(k)
        self.v = np.zeros(k)
        self.lbuf = np.zeros(k)
        self.cols = np.zeros(k + 1, np.bool_)


@njit
def _copy_norms(src, dst):
    for a in range(src.n.shape[0]):
        dst.n[a] = src.n[a]
        dst.F[a] = src.F[a]
        for b in range(src.P.shape[1]):
            dst.P[a, b] = src.P[a, b]
            for c in range(src.T.shape[2]):
                dst.T[a, b, c] = src.T[a, b, c]


@njit
def _save(comp, j, geo, geo_old, norm, norm_old, row):
    for c in range(NCOL):
        row[c] = comp[j, c]
    _copy_norms(norm, norm_old)
    for a in range(geo.shape[0]):
        for b in range(geo.shape[1]):
            geo_old[a, b] = geo[a, b]


@njit
def _restore(comp, j, geo, geo_old, norm, norm_old, row):
    for c in range(NCOL):
        comp[j, c] = row[c]
    _copy_norms(norm_old, norm)
    for a in range(geo.shape[0]):
        for b in range(geo.shape[1]):
            geo[a, b] = geo_old[a, b]


@njit
def _xyz(pts, i):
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
    (responsibilities ``rsel``, plane distances ``rho_sel``); otherwise by :func:`_trial`.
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
            zone, q_old = _begin(j, fit, ws_geo, A, cb, (za, zb, 0, 0.0, 0.0, 0))
        else:  # the bottom or top moves: only about its height
            zone, q_old = _begin(j, fit, ws_geo, A, cb, (za, zb, 1, a, b, 0))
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
                f = _trial(j, trial, fit, caches, (za, zb, A, zone, q_old), cb)
        _restore(comp, j, ws_geo, ws_geo_old, ws_norm, ws_norm_old, row0)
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
            x, y, z = _xyz(pts, i)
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
        x, y, z = _xyz(pts, i)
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
        x, y, z = _xyz(pts, i)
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
        x, y, z = _xyz(pts, i)
        sxx += r * (x - mx) ** 2
        sxy += r * (x - mx) * (y - my)
        syy += r * (y - my) ** 2
    th = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    if th < 0.0:
        th += math.pi
    return th


@njit
def _update_component(j, fit, caches, cb, steps):
    """The conditional M-steps of component j: thickness, plane, yaw refinement, the four edges."""
    row0 = np.empty(NCOL)
    _update_thickness(j, fit, caches.geo)
    if fit.mass[j] < 1e-6:
        return
    # the zone of a plane change: j's window now (and the trial's, contained in the union below)
    window = _window(caches.geo, j, fit.grid)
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
    _save(comp, j, geo, geo_old, norm, norm_old, row0)
    zone, q0 = _begin(j, fit, geo, A, cb, (za, zb, 0, 0.0, 0.0, 1))
    # the weighted least-squares line as a candidate
    th = _wls_yaw(j, pts, R)
    if th >= 0.0:
        trial = _plane_row(j, th, pts, R, comp)
        d = _trial(j, trial, fit, caches, (za, zb, A, zone, q0), cb)
        if d > 1e-10:
            _save(comp, j, geo, geo_old, norm, norm_old, row0)
            _affected(j, geo, k, grid, A)
            q0 = _score(pts, R, zone, grid, (geo, k, A, glob[Glob.KAPPA]), cb)
        else:
            _restore(comp, j, geo, geo_old, norm, norm_old, row0)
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
        d = _trial(j, trial, fit, caches, (za, zb, A, zone, q0), cb)
        _restore(comp, j, geo, geo_old, norm, norm_old, row0)
        if s == 0:
            fm = d
        elif s == 1:
            fp = d
        if d > best_d:
            best_d = d
            best_th = tt
    if best_d > 1e-10:
        trial = _plane_row(j, best_th, pts, R, comp)
        _trial(j, trial, fit, caches, (za, zb, A, zone, q0), cb)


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
        _affected(j, geo, k, grid, A)
        fast = True
        for l in range(k):  # noqa: E741
            if l != j and A[l]:
                fast = False
        if fast:
            for s in range(nsel):
                phi = pts.phi[sel[s]]
                sn = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
                rho_sel[s] = geo[j, Geo.C] / sn if sn != 0.0 else 0.0
        _save(comp, j, geo, geo_old, norm, norm_old, row0)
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


@njit
def _log_post(prob, state, caches, work):
    """The log likelihood and log posterior of ``state = (comp, k, glob)``, refreshing every cache
    (``caches = (geo, norm, dens, tot)``, ``norm`` a :class:`Norms`; ``work`` the column scratch)."""
    pts, grid, pr = prob
    comp, k, glob = state
    geo, norm, dens, tot = caches
    ll = dens_mod.refresh_parts(pts, grid, state, (geo, norm.n, dens, tot), (norm.F, norm.P, norm.T), work)
    return ll, ll + log_prior_state(comp, k, glob, pr)


@njit
def _weights(R, comp, k, glob, alpha):
    n = R.shape[0]
    m = np.zeros(k + 1)
    for i in range(n):
        for j in range(k + 1):
            m[j] += R[i, j]
    tot = 0.0
    for j in range(k + 1):
        m[j] = max(m[j] + alpha - 1.0, 1e-10)
        tot += m[j]
    glob[Glob.W0] = m[0] / tot
    for j in range(k):
        comp[j, Col.W] = m[j + 1] / tot
    return m


@njit
def fill_responsibilities(dens, tot, k, R):
    """``R[i, j] = dens[i, j] / tot[i]`` for the junk and the k patches (each point's responsibilities)."""
    for i in range(dens.shape[0]):
        s = tot[i]
        for j in range(k + 1):
            R[i, j] = dens[i, j] / s if s > 0.0 else (1.0 if j == 0 else 0.0)


@njit
def em_iterate(prob, state, control, arrays):
    """Iterate GEM from ``state = (comp, k, glob)`` in place; ``history[i]`` the log posterior before
    iteration i (``control = (max_iter, tol, steps, history)``; ``prob = (pts, grid, pr)``; ``arrays``
    the workspace as :func:`em_args` gives it).

    Stops when an iteration gains less than ``tol`` nats.  Returns (iterations done, converged, log likelihood).
    """
    pts, grid, pr = prob
    comp, k, glob = state
    max_iter, tol, steps, history = control
    geo, geo_old, norm, norm_old, dens, tot, R, sc_idx, sc_rho, sc_hp, sc_v, lbuf, cols, out = arrays
    caches = Caches(geo, geo_old, norm, norm_old)
    post = (geo, norm, dens, tot)
    work = (sc_idx, sc_rho, sc_hp, sc_v, lbuf, cols)
    cb = (sc_idx, sc_rho, sc_hp, sc_v, out)
    ll, lp = _log_post(prob, state, post, work)
    history[0] = lp
    it = 0
    conv = False
    for it in range(1, max_iter + 1):
        fill_responsibilities(dens, tot, k, R)
        _weights(R, comp, k, glob, pr.alpha)
        geometry(comp, k, grid, geo)
        mass = np.zeros(k)
        for i in range(R.shape[0]):
            for j in range(k):
                mass[j] += R[i, 1 + j]
        fit = Fit(pts, R, mass, comp, k, glob, grid, pr)
        for j in range(k):
            _update_component(j, fit, caches, cb, steps)
        ll, lp = _log_post(prob, state, post, work)
        history[it] = lp
        if abs(lp - history[it - 1]) <= tol:
            conv = True
            break
    return it, conv, ll


@njit
def _init_edges(pts, R, comp, k, grid):
    """Edges at the weighted 0.5 / 99.5 % quantiles of each component's points (a start)."""
    n = pts.phi.shape[0]
    s = np.empty(n)
    z = np.empty(n)
    w = np.empty(n)
    for j in range(k):
        th = comp[j, Col.TH]
        ct = math.cos(th)
        st = math.sin(th)
        cn = -st * comp[j, Col.CX] + ct * comp[j, Col.CY]
        m = 0
        for i in range(n):
            r = R[i, 1 + j]
            if r > 0.05:
                x, y, zz = _xyz(pts, i)
                s[m] = ct * x + st * y
                z[m] = zz
                w[m] = r
                m += 1
        if m < 3:
            continue
        for which in range(2):
            v = s[:m] if which == 0 else z[:m]
            o = np.argsort(v)
            cw = np.cumsum(w[:m][o])
            tw = cw[-1]
            lo = v[o[np.searchsorted(cw, 0.005 * tw)]]
            hi = v[o[min(m - 1, np.searchsorted(cw, 0.995 * tw))]]
            if hi - lo < 0.02:
                c0 = 0.5 * (lo + hi)
                lo = c0 - 0.01
                hi = c0 + 0.01
            if which == 0:
                s2 = 0.5 * (lo + hi)
                comp[j, Col.LEN] = hi - lo
                comp[j, Col.CX] = ct * s2 - st * cn
                comp[j, Col.CY] = st * s2 + ct * cn
            else:
                comp[j, Col.CZ] = 0.5 * (lo + hi)
                comp[j, Col.HGT] = hi - lo


# ---------------------------------------------------------------------------------- driver


@dataclass
class PatchFit:
    """One MAP-EM fit of the patch family with k components (plus the junk).

    Attributes
    ----------
    comp : ndarray of shape (k, NCOL)
        Component rows (:class:`~samplers.families.patch.layout.Col`).
    glob : ndarray of shape (NGLOB,)
        Junk weight, detection falloff, beta_t (:class:`~samplers.families.patch.layout.Glob`).
    log_lik, log_post : float
    history : ndarray
        Log posterior before each iteration and after the last (non-decreasing).
    """

    comp: np.ndarray
    glob: np.ndarray
    log_lik: float
    log_post: float
    n_iter: int
    converged: bool
    history: np.ndarray
    n_points: int
    seconds: float = 0.0
    start: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        """Number of object components."""
        return int(self.comp.shape[0])

    @property
    def junk_weight(self) -> float:
        """The junk's weight."""
        return float(self.glob[Glob.W0])

    @property
    def n_params(self) -> int:
        """Free parameters: 8 per component (weight, yaw, centre, length, height, t) and the falloff."""
        return 8 * self.k + 1

    def bic(self) -> float:
        """Bayesian information criterion (lower is better)."""
        return -2.0 * self.log_lik + self.n_params * math.log(self.n_points)


def _workspace(n, k):
    return EMWorkspace(k=k, n=n)


def em_args(ws, R, out):
    """The workspace arrays, responsibilities ``R`` and output ``out`` in the order the EM kernels take them."""
    return (ws.geo, ws.geo_old, ws.norm, ws.norm_old, ws.dens, ws.tot, R, ws.idx, ws.rho, ws.hp, ws.v, ws.lbuf,
            ws.cols, out)


def fit_em(pts, grid, pr, comp0, glob0, *, max_iter: int = 40, tol: float = TOL, steps: int = GOLDEN_STEPS,
           init_edges: bool = True, start: str = "") -> PatchFit:
    """Run patch MAP-EM from one start.

    Parameters
    ----------
    pts : Points
    grid : Grid
    pr : Prior
    comp0 : ndarray of shape (k, NCOL)
        The start's rows (weights included).
    glob0 : ndarray of shape (NGLOB,)
    init_edges : bool
        Reset the start's edges to its points' weighted quantiles after a first E-step.
    """
    t0 = time.perf_counter()
    comp = np.ascontiguousarray(comp0, dtype=np.float64).copy()
    glob = np.ascontiguousarray(glob0, dtype=np.float64).copy()
    k = comp.shape[0]
    if k < 1:
        raise InputError("a patch fit needs at least one component")
    n = pts.phi.shape[0]
    ws = _workspace(n, k)
    R = np.zeros((n, k + 1))
    out = np.zeros(k)
    if init_edges:
        refresh(pts, grid, (comp, k, glob), (ws.geo, ws.norm.n, ws.dens, ws.tot), (ws.idx, ws.rho, ws.hp, ws.v, ws.lbuf,
                ws.cols))
        fill_responsibilities(ws.dens, ws.tot, k, R)
        _init_edges(pts, R, comp, k, grid)
    history = np.zeros(max_iter + 1)
    it, conv, ll = em_iterate((pts, grid, pr), (comp, k, glob), (max_iter, tol, steps, history), em_args(ws, R, out))
    hist = history[:it + 1].copy()
    return PatchFit(comp=comp, glob=glob, log_lik=float(ll), log_post=float(hist[-1]), n_iter=int(it),
                    converged=bool(conv), history=hist, n_points=n, seconds=time.perf_counter() - t0, start=start)


def from_gaussian(mu, theta, a, b, weights, junk_weight, t=None, *, kappa: float = 0.5, beta_t: float = 4e-4):
    """Patch rows from a Gaussian plane fit: uniform-equivalent extents sqrt(12 a), sqrt(12 b) about the mean."""
    k = len(weights)
    comp = np.zeros((k, NCOL))
    comp[:, Col.W] = np.asarray(weights, float) * (1.0 - junk_weight) / max(np.sum(weights), 1e-12)
    comp[:, Col.TH] = np.mod(np.asarray(theta, float), math.pi)
    comp[:, Col.CX:Col.CZ + 1] = np.asarray(mu, float)
    comp[:, Col.LEN] = np.sqrt(12.0 * np.asarray(a, float))
    comp[:, Col.HGT] = np.sqrt(12.0 * np.asarray(b, float))
    comp[:, Col.LT] = np.log(np.full(k, 2.5e-4) if t is None else np.maximum(np.asarray(t, float), 1e-6))
    glob = np.zeros(NGLOB)
    glob[Glob.W0] = max(float(junk_weight), 1e-3)
    glob[Glob.KAPPA] = kappa
    glob[Glob.BETA_T] = beta_t
    s = glob[Glob.W0] + comp[:, Col.W].sum()
    comp[:, Col.W] /= s
    glob[Glob.W0] /= s
    return comp, glob


__all__ += ["from_gaussian", "em_args", "EMWorkspace", "fill_responsibilities"]
_ = warnings
