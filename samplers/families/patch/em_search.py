"""The patch EM's conditional M-step searches: a trial row scored against the current one on the
zone where it can change densities (:func:`trial_gain`), the affected set and the zone
(:func:`begin_search`), and the rows, geometry and normalisers saved and restored around a trial."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch import density as dens_mod
from samplers.families.patch.density import geometry, wrap
from samplers.families.patch.layout import NCOL, Geo, Glob
from samplers.families.patch.prior import log_prior_component

#: responsibilities below this are left out of the M-steps' scores: a point a component holds with
#: probability r changes the log posterior by at most about r when that component moves away from it
R_MIN = 1e-10


@njit
def azimuth_ranges(phi, a, b):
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
def window_of(geo, j, grid):
    """The absolute azimuth interval of j's footprint, soft tails included."""
    t = dens_mod.TAIL * grid.w_phi
    return geo[j, Geo.BETA] + geo[j, Geo.LO] - t, geo[j, Geo.BETA] + geo[j, Geo.HI] + t


@njit
def _in_band(phi, eps, geo, zone, w_eps):
    """Whether a point at azimuth phi and elevation eps lies in the zone's elevation band (always,
    without one).  Scalars and the geometry only: a call per point passes no tuple of arrays (each
    array in an argument costs an atomic reference count in and out)."""
    if zone.band == 0:
        return True
    j = zone.j
    sn = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
    if sn == 0.0:
        return False
    rho = geo[j, Geo.C] / sn
    if rho <= 0.0:
        return False
    t = dens_mod.TAIL * w_eps
    return math.atan2(zone.z_a, rho) - t <= eps <= math.atan2(zone.z_b, rho) + t


@njit
def zone_score(pts, R, zone, grid, comps, cb):
    """Sum over the zone's points and the components l in A of R_nl times l's log density without
    weight and normaliser (``comps = (geo, k, A, kappa)``; ``cb = (idx, rho, hp, v, out)`` the
    column scratch, ``out[l]`` each point's log density of l).

    The arrays are unpacked once here, not per point: a per-point call taking these tuples cost
    a dozen atomic reference counts a point, a quarter of a patch EM fit's time.
    """
    geo, k, A, kappa = comps
    sc_idx, sc_rho, sc_hp, sc_v, out = cb
    phis, epss, rs, cepss = pts.phi, pts.eps, pts.r, pts.ceps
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
            phi = phis[i]
            eps = epss[i]
            if not held or not _in_band(phi, eps, geo, zone, grid.w_eps):
                continue
            # out[l] = l's log density at point i, for l in A
            for l in range(k):  # noqa: E741
                if A[l]:
                    out[l] = -np.inf
            m = dens_mod.column_setup(geo, k, phi, grid, sc_idx, sc_rho, sc_hp)
            fp = 0.0
            if m > 0:
                dens_mod.column_visible(geo, sc_idx, m, sc_rho, sc_hp, eps, grid, sc_v)
                fp = dens_mod.field_phi(phi, grid)
                if grid.lattice == 0:
                    fp *= dens_mod.field_eps(eps, grid)
            if fp > 0.0:
                for a in range(m):
                    l = sc_idx[a]  # noqa: E741
                    if not A[l] or sc_v[l] <= 0.0:
                        continue
                    dq = dens_mod.detection(geo, l, phi, kappa, grid)
                    if dq <= 0.0:
                        continue
                    t = geo[l, Geo.T]
                    dr = rs[i] - sc_rho[l] / cepss[i]
                    out[l] = math.log(sc_v[l] * dq * fp) - 0.5 * math.log(t) - 0.5 * dr * dr / t
            for l in range(k):  # noqa: E741
                r = R[i, 1 + l]
                if A[l] and r > R_MIN:
                    if out[l] == -np.inf:
                        return -np.inf
                    q += r * out[l]
    return q


@njit
def affected_set(j, geo, k, grid, A):
    """A[l]: j itself, and the components j may occlude (whose densities a change of j can change)."""
    for l in range(k):  # noqa: E741
        A[l] = l == j or (dens_mod.overlaps(geo, j, l, grid) and dens_mod.may_occlude(geo, j, l, grid))


@njit
def begin_search(j, fit, geo, A, cb, spec):
    """A search's fixed part: the affected set, its zone and the current score on it.

    ``spec = (za, zb, band, z_a, z_b, window)``: the azimuth zone, the elevation band (``band`` 1:
    heights ``z_a..z_b``), whether trials must keep j's window inside the zone (:class:`Zone`).
    """
    pts, R, k, glob, grid = fit.pts, fit.R, fit.k, fit.glob, fit.grid
    za, zb, band, z_a, z_b, window = spec
    affected_set(j, geo, k, grid, A)
    i0, i1, i2, i3 = azimuth_ranges(pts.phi, za, zb)
    zone = Zone(i0=i0, i1=i1, i2=i2, i3=i3, band=band, j=j, z_a=z_a, z_b=z_b, window=window)
    q = zone_score(pts, R, zone, grid, (geo, k, A, glob[Glob.KAPPA]), cb)
    return zone, q


@njit
def trial_gain(j, trial, fit, caches, search, cb):
    """Q(trial) - Q(current) for row j replaced by ``trial`` (``search = (za, zb, A, zone, q_old)``: the
    search's zone, affected set and current score, :func:`begin_search`).

    Only j and the components it may occlude (A) change: their densities where j's footprint
    changes -- the zone [za, zb], which must hold j's window before and after -- and their
    normalisers everywhere, so
    ``dQ = score_new - score_old - sum_{l in A} mass_l (log N_l' - log N_l) + log p(trial) - log p(row)``.
    A trial that would reach a component outside A, or leave the zone, is refused (-inf).  On entry
    ``geo``/``norm`` equal ``geo_old``/``norm_old``; on return they hold the trial
    (:func:`restore_row` undoes it).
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
        ta, tb = window_of(geo, j, grid)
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
    q_new = zone_score(pts, R, zone, grid, (geo, k, A, kappa), cb)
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


@njit
def copy_norms(src, dst):
    """Copy the normalisers and their parts ``src`` into ``dst`` (both :class:`Norms`)."""
    for a in range(src.n.shape[0]):
        dst.n[a] = src.n[a]
        dst.F[a] = src.F[a]
        for b in range(src.P.shape[1]):
            dst.P[a, b] = src.P[a, b]
            for c in range(src.T.shape[2]):
                dst.T[a, b, c] = src.T[a, b, c]


@njit
def save_row(comp, j, geo, geo_old, norm, norm_old, row):
    """Save row j into ``row``, the normalisers into ``norm_old`` and the geometry into ``geo_old`` (before a trial)."""
    for c in range(NCOL):
        row[c] = comp[j, c]
    copy_norms(norm, norm_old)
    for a in range(geo.shape[0]):
        for b in range(geo.shape[1]):
            geo_old[a, b] = geo[a, b]


@njit
def restore_row(comp, j, geo, geo_old, norm, norm_old, row):
    """Undo a trial: row j, the normalisers and the geometry back from what :func:`save_row` kept."""
    for c in range(NCOL):
        comp[j, c] = row[c]
    copy_norms(norm_old, norm)
    for a in range(geo.shape[0]):
        for b in range(geo.shape[1]):
            geo[a, b] = geo_old[a, b]
