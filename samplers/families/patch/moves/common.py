"""What every move of the patch sampler shares: scoring a proposal's likelihood, committing it, accepting.

The chain's likelihood is the mixture's, with the allocations summed out (``docs/patch_model.md``
§6): every move is scored on :math:`\\sum_n \\log \\sum_l w_l p_l(x_n)`, kept per point in
``State.tot`` with the per-component terms in ``State.dens``.

* :func:`row_change` scores replacing one component's row (the fixed-k moves): only it and
  the components it may occlude change, and only where its footprint changes are their columns
  recomputed (elsewhere they scale with their normalisers), into the scratch;
* :func:`full_change` scores a whole new state in the scratch (the moves that change k);
* :func:`commit_row` / :func:`commit_full` copy an accepted proposal into the state, so a
  rejected one leaves the state exactly as it was.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch import density as D
from samplers.families.patch.layout import NCOL, Col, Geo, Glob

_NEG_INF = -np.inf

#: ``row_change``'s zone when none is given: the changed component's old and new windows.  A
#: relative bearing of -10 rad is no bearing (they lie in (-pi, pi]), so it cannot be a real zone.
NO_ZONE_EDGE = -10.0
ANY_ZONE = (NO_ZONE_EDGE, NO_ZONE_EDGE)


@njit
def accept(rng, log_ratio):
    """Metropolis-Hastings: accept with probability min(1, exp(log_ratio)) (one uniform drawn always)."""
    u = rng.random()
    return log_ratio >= 0.0 or (log_ratio > _NEG_INF and math.log(u) < log_ratio)


@njit
def _window(geo, l, grid):
    t = D.TAIL * grid.w_phi
    return geo[l, Geo.BETA] + geo[l, Geo.LO] - t, geo[l, Geo.BETA] + geo[l, Geo.HI] + t


@njit
def ranges(phi, a, b):
    """Index ranges (i0, i1, i2, i3) of the sorted azimuths within the wrapped interval [a, b] (a <= b)."""
    n = phi.shape[0]
    if b - a >= 2.0 * math.pi:
        return 0, n, 0, 0
    a2 = D.wrap(a)
    b2 = a2 + (b - a)
    if b2 <= math.pi:
        return np.searchsorted(phi, a2), np.searchsorted(phi, b2, side="right"), 0, 0
    return np.searchsorted(phi, a2), n, 0, np.searchsorted(phi, b2 - 2.0 * math.pi, side="right")


@njit
def _span(geo, l, grid, mid):
    """Component l's window (:func:`_window`) relative to the bearing ``mid``: (start, end), start wrapped."""
    wa, wb = _window(geo, l, grid)
    ra = D.wrap(wa - mid)
    return ra, ra + (wb - wa)


@njit
def _load_proposal(st, sc, j, newrow):
    """The scratch's rows and normalisers set to the state's, with component j's row ``newrow``."""
    k = st.k[0]
    for a in range(k):
        for c in range(NCOL):
            sc.comp[a, c] = st.comp[a, c]
        sc.norm[a] = st.norm[a]
    for c in range(NCOL):
        sc.comp[j, c] = newrow[c]


@njit
def _mark_affected(grid, st, sc, j):
    """``sc.aff``: j and the components it may occlude, before or after (their normaliser parts copied
    into the scratch)."""
    k = st.k[0]
    for l in range(k):  # noqa: E741
        if l == j:
            sc.aff[l] = True
        else:
            sc.aff[l] = ((D.overlaps(st.geo, j, l, grid) and D.may_occlude(st.geo, j, l, grid))
                         or (D.overlaps(sc.geo, j, l, grid) and D.may_occlude(sc.geo, j, l, grid)))
        if sc.aff[l]:
            sc.F[l] = st.F[l]
            for b in range(k):
                sc.P[l, b] = st.P[l, b]
                for c in range(k):
                    sc.T[l, b, c] = st.T[l, b, c]


@njit
def _affected_span(grid, st, sc, j, mid, own):
    """``(ok, lo, hi)``: the bearings (relative to ``mid``) the affected components' old and new windows
    cover, from j's (``own = (lo, hi)``); ``ok`` False when one of them is hidden (its normaliser 0)."""
    lo, hi = own
    for l in range(st.k[0]):  # noqa: E741
        if not sc.aff[l]:
            continue
        if sc.norm[l] <= 0.0:
            return False, lo, hi
        if l != j:
            for g in range(2):
                geo = st.geo if g == 0 else sc.geo
                ra, rb = _span(geo, l, grid, mid)
                lo = min(lo, ra)
                hi = max(hi, rb)
    return True, lo, hi


@njit
def _zone_columns(pts, grid, st, sc, zone_idx):
    """The affected components' columns recomputed on the zone's points (``zone_idx = (z0, z1, z2, z3)``)."""
    k = st.k[0]
    z0, z1, z2, z3 = zone_idx
    for l in range(k):  # noqa: E741
        sc.cols[l] = sc.aff[l]
    sc.cols[k] = False
    for rr in range(2):
        a = z0 if rr == 0 else z2
        b = z1 if rr == 0 else z3
        if b > a:
            D.density_columns(pts, grid, (a, b), (sc.geo, k, sc.norm, st.glob[Glob.KAPPA], st.glob[Glob.W0]),
                              sc.cols, sc.dens, (sc.idx, sc.rho, sc.hp, sc.v, sc.lbuf))


@njit
def _rescored(st, sc, touched, zone_idx):
    """The log-likelihood change on the ``touched`` points (ranges ``(i0, i1, i2, i3)``): off the zone the
    affected columns scale with their normalisers; the proposal's row sums into ``sc.tot``.  -inf when a
    point is explained with 0."""
    k = st.k[0]
    i0, i1, i2, i3 = touched
    z0, z1, z2, z3 = zone_idx
    dll = 0.0
    for rr in range(2):
        a = i0 if rr == 0 else i2
        b = i1 if rr == 0 else i3
        for i in range(a, b):
            if not (z0 <= i < z1 or z2 <= i < z3):
                for l in range(k):  # noqa: E741
                    if sc.aff[l]:
                        sc.dens[i, 1 + l] = st.dens[i, 1 + l] * (st.norm[l] / sc.norm[l])
            s = st.dens[i, 0]
            for l in range(k):  # noqa: E741
                s += sc.dens[i, 1 + l] if sc.aff[l] else st.dens[i, 1 + l]
            sc.tot[i] = s
            if s <= 0.0:
                return _NEG_INF
            dll += math.log(s) - math.log(st.tot[i])
    return dll


@njit
def row_change(pts, grid, st, sc, j, newrow, likelihood, zone):
    """Log-likelihood change of replacing component j's row by ``newrow``; the proposal goes to ``sc``.

    The components whose columns change (``sc.aff``): j and those it may occlude before or
    after (:func:`may_occlude`).  On the *zone* -- bearings ``zone = (za_rel, zb_rel)`` relative to
    j's current bearing, or j's old and new windows when the zone is :data:`ANY_ZONE` --
    their columns are recomputed; on the
    rest of their windows their footprints do not change, so their columns scale by the change of
    their normalisers.  Returns ``(dll, i0, i1, i2, i3)`` (the ranges of the points touched);
    ``dll = -inf`` when the proposal explains some point with 0.
    """
    za_rel, zb_rel = zone
    k = st.k[0]
    _load_proposal(st, sc, j, newrow)
    D.geometry(sc.comp, k, grid, sc.geo)
    if likelihood == 0:
        return 0.0, 0, 0, 0, 0
    if sc.geo[j, Geo.VALID] == 0.0:
        return _NEG_INF, 0, 0, 0, 0
    mid = st.geo[j, Geo.BETA]
    # j's windows (old and new) relative to its bearing: the default zone
    ja, jb = _span(st.geo, j, grid, mid)
    na, nb = _span(sc.geo, j, grid, mid)
    ja = min(ja, na)
    jb = max(jb, nb)
    if za_rel == NO_ZONE_EDGE:
        za_rel = ja
        zb_rel = jb
    _mark_affected(grid, st, sc, j)
    D.update_parts(sc.geo, k, j, st.glob[Glob.KAPPA], grid, (sc.F, sc.P, sc.T), sc.norm, sc.aff)
    ok, lo, hi = _affected_span(grid, st, sc, j, mid, (ja, jb))
    if not ok:
        return _NEG_INF, 0, 0, 0, 0
    for l in range(k, sc.aff.shape[0]):  # noqa: E741
        sc.aff[l] = False
    i0, i1, i2, i3 = ranges(pts.phi, mid + lo, mid + hi)
    zone_idx = ranges(pts.phi, mid + za_rel, mid + zb_rel)
    _zone_columns(pts, grid, st, sc, zone_idx)
    dll = _rescored(st, sc, (i0, i1, i2, i3), zone_idx)
    return dll, i0, i1, i2, i3


@njit
def commit_row(st, sc, j, i0, i1, i2, i3, likelihood):
    """Copy an accepted :func:`row_change` proposal into the state."""
    k = st.k[0]
    for c in range(NCOL):
        st.comp[j, c] = sc.comp[j, c]
    for a in range(k):
        for c in range(st.geo.shape[1]):
            st.geo[a, c] = sc.geo[a, c]
    if likelihood == 0:
        return
    for l in range(k):  # noqa: E741
        if sc.aff[l]:
            st.norm[l] = sc.norm[l]
            st.F[l] = sc.F[l]
            for b in range(k):
                st.P[l, b] = sc.P[l, b]
                for c in range(k):
                    st.T[l, b, c] = sc.T[l, b, c]
    for rr in range(2):
        a = i0 if rr == 0 else i2
        b = i1 if rr == 0 else i3
        for i in range(a, b):
            for l in range(k):  # noqa: E741
                if sc.aff[l]:
                    st.dens[i, 1 + l] = sc.dens[i, 1 + l]
            st.tot[i] = sc.tot[i]


@njit
def full_change(pts, grid, sc, k2, likelihood):
    """Log likelihood of the whole state in the scratch (``sc.comp[:k2]``, ``sc.glob``); fills its caches."""
    if likelihood == 0:
        D.geometry(sc.comp, k2, grid, sc.geo)
        return 0.0
    ll = D.refresh_parts(pts, grid, (sc.comp, k2, sc.glob), (sc.geo, sc.norm, sc.dens, sc.tot), (sc.F, sc.P, sc.T),
                         (sc.idx, sc.rho, sc.hp, sc.v, sc.lbuf, sc.cols))
    return _NEG_INF if any_hidden(sc.norm, k2) else ll


@njit
def any_hidden(norm, k):
    """Whether a component is hidden (N_j = 0, ``density.VISIBLE_MIN``): such a state is outside the sampler's
    support, as :func:`row_change` already refuses one (``docs/patch_model.md`` §3)."""
    for a in range(k):
        if norm[a] <= 0.0:
            return True
    return False


@njit
def commit_full(st, sc, k2, likelihood):
    """Copy the scratch's whole state (k2 components) into the state."""
    st.k[0] = k2
    for a in range(k2):
        for c in range(NCOL):
            st.comp[a, c] = sc.comp[a, c]
        for c in range(st.geo.shape[1]):
            st.geo[a, c] = sc.geo[a, c]
        st.norm[a] = sc.norm[a]
    for a in range(k2, st.comp.shape[0]):
        for c in range(NCOL):
            st.comp[a, c] = np.nan
        st.norm[a] = 0.0
    for c in range(st.glob.shape[0]):
        st.glob[c] = sc.glob[c]
    if likelihood == 0:
        return
    for a in range(k2):
        st.F[a] = sc.F[a]
        for b in range(k2):
            st.P[a, b] = sc.P[a, b]
            for c in range(k2):
                st.T[a, b, c] = sc.T[a, b, c]
    n = st.dens.shape[0]
    for i in range(n):
        for c in range(k2 + 1):
            st.dens[i, c] = sc.dens[i, c]
        for c in range(k2 + 1, st.dens.shape[1]):
            st.dens[i, c] = 0.0
        st.tot[i] = sc.tot[i]


@njit
def load_scratch(st, sc):
    """The scratch's state set to the current state's (before a move edits it)."""
    k = st.k[0]
    for a in range(k):
        for c in range(NCOL):
            sc.comp[a, c] = st.comp[a, c]
    for c in range(st.glob.shape[0]):
        sc.glob[c] = st.glob[c]


@njit
def current_log_lik(st):
    """The mixture log likelihood from the cached row sums."""
    s = 0.0
    for i in range(st.tot.shape[0]):
        s += math.log(st.tot[i])
    return s


@njit
def row_frame(row):
    """(cos, sin, along, across) of a row: its direction and its centre's coordinates in its frame."""
    ct = math.cos(row[Col.TH])
    st = math.sin(row[Col.TH])
    return ct, st, ct * row[Col.CX] + st * row[Col.CY], -st * row[Col.CX] + ct * row[Col.CY]


# small densities and draws the moves share

_LOG_2PI = 1.8378770664093453


@njit
def lnorm(x, sd):
    """log of the N(0, sd^2) density at x."""
    return -0.5 * (x / sd) ** 2 - math.log(sd) - 0.5 * _LOG_2PI


@njit
def lbeta_pdf(x, a, b):
    """log of the Beta(a, b) density at x (-inf outside (0, 1))."""
    if not (0.0 < x < 1.0):
        return -np.inf
    return (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + (a - 1.0) * math.log(x)
            + (b - 1.0) * math.log(1.0 - x))


@njit
def axial_diff(a, b):
    """a - b for axes, in (-pi/2, pi/2]."""
    d = (a - b) % math.pi
    return d - math.pi if d > 0.5 * math.pi else d


@njit
def move_probs(k, k_max):
    """(log b_k, log d_k): split / birth with probability 1/2 except at k = 1 (always) and k_max (never)."""
    if k <= 1:
        return 0.0, -np.inf
    if k >= k_max:
        return -np.inf, 0.0
    return math.log(0.5), math.log(0.5)


@njit
def von_mises(rng, mu, kappa):
    """A draw of the von Mises distribution (Best & Fisher 1979)."""
    if kappa < 1e-8:
        return mu + math.pi * (2.0 * rng.random() - 1.0)
    tau = 1.0 + math.sqrt(1.0 + 4.0 * kappa * kappa)
    rho = (tau - math.sqrt(2.0 * tau)) / (2.0 * kappa)
    r = (1.0 + rho * rho) / (2.0 * rho)
    while True:
        u1 = rng.random()
        z = math.cos(math.pi * u1)
        f = (1.0 + r * z) / (r + z)
        c = kappa * (r - f)
        u2 = rng.random()
        if c * (2.0 - c) - u2 > 0.0 or math.log(c / u2) + 1.0 - c >= 0.0:
            u3 = rng.random()
            th = math.acos(max(-1.0, min(1.0, f)))
            return mu + (th if u3 > 0.5 else -th)
