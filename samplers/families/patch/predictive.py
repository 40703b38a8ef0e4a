"""Returns drawn from the patch mixture itself (the posterior predictive; the Geweke test's data).

A return is drawn as the density (:mod:`samplers.families.patch.density`) describes it: a
component by weight (the junk with w0), then a beam direction from the component's visible,
detected footprint inside the field (by rejection from its azimuth window times the elevations of
its band, the acceptance the footprint's value there), then a range about the plane's hit.  The
junk draws a direction uniformly over the field and a range uniformly over the range interval.
"""

from __future__ import annotations

import math

import numpy as np

from samplers.families.patch import density as D
from samplers.families.patch.layout import NGEO, Col, Geo, Glob

__all__ = ["sample_returns"]


def _direction(rng, geo, k, j, kappa, grid, cbuf, max_tries=200000):
    """A beam (azimuth, elevation, and the range to j's plane on it) drawn from component j's visible,
    detected footprint by rejection (``cbuf = (idx, rho, hp, v)`` the column scratch); None where
    its window holds no channel or no detection."""
    idx, rho, hp, v = cbuf
    t = D.TAIL
    w = grid.w_phi
    lo, hi = geo[j, Geo.LO] - t * w, geo[j, Geo.HI] + t * w
    # the band's elevations over the window bound the proposal in elevation
    ds = np.linspace(lo, hi, 64)
    eps_lo, eps_hi = np.inf, -np.inf
    for d in ds:
        phi = D.wrap(geo[j, Geo.BETA] + d)
        s = math.sin(phi) * geo[j, Geo.CT] - math.cos(phi) * geo[j, Geo.ST]
        if s == 0.0 or geo[j, Geo.C] / s <= 0.0:
            continue
        r = geo[j, Geo.C] / s
        eps_lo = min(eps_lo, math.atan2(geo[j, Geo.ZLO], r))
        eps_hi = max(eps_hi, math.atan2(geo[j, Geo.ZHI], r))
    eps_lo -= t * grid.w_eps
    eps_hi += t * grid.w_eps
    chans = np.asarray(grid.chan)
    if grid.lattice:
        chans = chans[(chans >= eps_lo) & (chans <= eps_hi)]
        if chans.size == 0:
            return None
    # the acceptance v q F / qmax (v, F <= 1): qmax bounds the detection over the window
    qmax = 0.0
    for d in np.linspace(lo, hi, 257):
        qmax = max(qmax, D.detection(geo, j, D.wrap(geo[j, Geo.BETA] + d), kappa, grid))
    qmax = min(1.0, 1.05 * qmax)
    if qmax <= 0.0:
        return None
    for _ in range(max_tries):
        phi = D.wrap(geo[j, Geo.BETA] + rng.uniform(lo, hi))
        eps = chans[rng.integers(chans.size)] if grid.lattice else rng.uniform(eps_lo, eps_hi)
        m = D.column_setup(geo, k, phi, grid, idx, rho, hp)
        if hp[j] <= 0.0:
            continue
        v[:] = 0.0
        D.column_visible(geo, idx, m, rho, hp, eps, grid, v)
        f = D.field_phi(phi, grid) * (1.0 if grid.lattice else D.field_eps(eps, grid))
        acc = v[j] * D.detection(geo, j, phi, kappa, grid) * f / qmax
        if rng.random() < acc:
            return phi, eps, rho[j]
    return None


def sample_returns(rng, comp, glob, grid, n: int, *, sensor=None) -> np.ndarray:
    """``n`` returns drawn from the mixture of patch rows ``comp`` (k, NCOL) and ``glob``.

    Parameters
    ----------
    rng : numpy.random.Generator
    comp : ndarray of shape (k, NCOL)
    glob : ndarray of shape (NGLOB,)
    grid : layout.Grid
    n : int
    sensor : bayesdock.sensor.Sensor, optional
        For the junk's range interval (default: 0.1 to 12 m).

    Returns
    -------
    ndarray of shape (n, 3)
        Points in the sensor frame (a component whose footprint the field does not reach
        gives its returns to the junk).
    """
    comp = np.ascontiguousarray(comp, dtype=np.float64)
    k = comp.shape[0]
    geo = np.zeros((max(k, 1), NGEO))
    D.geometry(comp, k, grid, geo)
    idx, rho, hp, v = np.zeros(max(k, 1), np.int64), np.zeros(max(k, 1)), np.zeros(max(k, 1)), np.zeros(max(k, 1))
    w = np.concatenate([[glob[Glob.W0]], comp[:, Col.W]])
    w = w / w.sum()
    r_lo, r_hi = (0.1, 12.0) if sensor is None else (sensor.range_min, sensor.range_max)
    kappa = float(glob[Glob.KAPPA])
    out = np.empty((n, 3))
    for i in range(n):
        z = rng.choice(k + 1, p=w)
        got = None
        if z > 0 and geo[z - 1, Geo.VALID] == 1.0:
            got = _direction(rng, geo, k, z - 1, kappa, grid, (idx, rho, hp, v))
        if got is None:
            phi = D.wrap(grid.az_lo + (grid.az_hi - grid.az_lo) * rng.random()) if not grid.full else \
                rng.uniform(-math.pi, math.pi)
            eps = (np.asarray(grid.chan)[rng.integers(len(grid.chan))] if grid.lattice
                   else rng.uniform(grid.el_lo, grid.el_hi))
            r = rng.uniform(r_lo, r_hi)
        else:
            phi, eps, rh = got
            t = math.exp(comp[z - 1, Col.LT])
            r = rh / math.cos(eps) + math.sqrt(t) * rng.standard_normal()
        out[i] = (r * math.cos(eps) * math.cos(phi), r * math.cos(eps) * math.sin(phi), r * math.sin(eps))
    return out
