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

Its parts are :mod:`~samplers.families.patch.footprint` (the footprint, the detection and the
field of view) and :mod:`~samplers.families.patch.normaliser`; only this module imports them.  The
rest of the family, and the tests, reach their names through this one (``__all__``), so each
name has one path.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.errors import InputError
from bayesdock.jit import njit_exact as njit
from bayesdock.sensor import sensor_coordinates
from samplers.families.patch.footprint import (
    LOG_2PI,
    TAIL,
    column_setup,
    column_visible,
    detection,
    field_eps,
    field_phi,
    geometry,
    soft_box,
    wrap,
)
from samplers.families.patch.layout import Geo, Glob, Grid, Points
from samplers.families.patch.normaliser import (
    VISIBLE_MIN,
    from_parts,
    may_occlude,
    normaliser,
    overlaps,
    parts,
    update_parts,
)

__all__ = [
    "TAIL",
    "VISIBLE_MIN",
    "column_setup",
    "column_visible",
    "density_columns",
    "detection",
    "field_eps",
    "field_phi",
    "from_parts",
    "geometry",
    "log_likelihood",
    "make_grid",
    "make_points",
    "may_occlude",
    "normaliser",
    "overlaps",
    "parts",
    "point_log_density",
    "refresh",
    "refresh_parts",
    "soft_box",
    "update_parts",
    "wrap",
]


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
                  - 0.5 * (LOG_2PI + math.log(t)) - 0.5 * dr * dr / t)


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
    density_columns(pts, grid, (np.int64(0), pts.phi.shape[0]), (geo, k, norm, kappa, glob[Glob.W0]), cols, dens,
                    (idx, rho, hp, v, lbuf))
    for i in range(dens.shape[0]):
        for j in range(k + 1, dens.shape[1]):
            dens[i, j] = 0.0
    return log_likelihood(dens, k, tot)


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
    if not (w_phi > 0.0 and w_eps > 0.0 and math.isfinite(w_phi) and math.isfinite(w_eps)):
        # the footprint kernels divide by these without a check (jit.njit_exact_unchecked)
        raise InputError(f"the sensor's azimuth and elevation steps must be positive and finite, got "
                         f"{sensor.azimuth_step!r} and {sensor.elevation_step!r} rad")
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
