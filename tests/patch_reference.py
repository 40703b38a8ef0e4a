"""A slow, plain NumPy/SciPy version of the patch family's density, for checking the kernels.

Written from ``docs/patch_model.md`` §1-§3 without the kernels' shortcuts: footprints as
soft boxes on a fine azimuth-elevation grid, one level of occlusion with its clamp, the
normaliser as a brute-force double sum.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr

from samplers.families.patch.layout import Col


def wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def soft_box(x, lo, hi, w):
    return np.where(np.asarray(hi) > np.asarray(lo), ndtr((x - lo) / w) - ndtr((x - hi) / w), 0.0)


def geometry(row):
    th, cx, cy, cz, L, H = (row[c] for c in (Col.TH, Col.CX, Col.CY, Col.CZ, Col.LEN, Col.HGT))
    d = np.array([math.cos(th), math.sin(th)])
    e1 = np.array([cx, cy]) - 0.5 * L * d
    e2 = np.array([cx, cy]) + 0.5 * L * d
    beta = math.atan2(cy, cx)
    b1 = float(wrap(math.atan2(e1[1], e1[0]) - beta))
    b2 = float(wrap(math.atan2(e2[1], e2[0]) - beta))
    return {"th": th, "c": -math.sin(th) * cx + math.cos(th) * cy, "beta": beta, "lo": min(b1, b2),
            "hi": max(b1, b2), "zlo": cz - H / 2, "zhi": cz + H / 2, "t": math.exp(row[Col.LT]), "w": row[Col.W]}


def rho(g, phi):
    s = np.sin(phi - g["th"])
    with np.errstate(divide="ignore"):
        r = g["c"] / s
    return np.where(r > 0, r, np.nan)


def footprint(g, phi, eps, grid):
    """g_j(phi, eps) and rho_j(phi) (NaN where the plane is behind)."""
    r = rho(g, phi)
    hp = soft_box(wrap(phi - g["beta"]), g["lo"], g["hi"], grid.w_phi)
    rr = np.where(np.isfinite(r), r, 1.0)
    he = soft_box(eps, np.arctan2(g["zlo"], rr), np.arctan2(g["zhi"], rr), grid.w_eps)
    return np.where(np.isfinite(r), hp * he, 0.0), r


def detection(g, phi, kappa, grid):
    s = np.abs(np.sin(phi - g["th"]))
    inc = np.arccos(np.minimum(1.0, s))
    return s ** kappa / (1.0 + np.exp(-(grid.i_max - inc) / grid.w_inc))


def fov(phi, eps, grid):
    if grid.full:
        f = np.ones_like(phi)
    else:
        mid = 0.5 * (grid.az_lo + grid.az_hi)
        f = soft_box(mid + wrap(phi - mid), grid.az_lo, grid.az_hi, grid.w_phi)
    if not grid.lattice:
        f = f * soft_box(eps, grid.el_lo, grid.el_hi, grid.w_eps)
    return f


def visible(geos, j, phi, eps, grid):
    """v_j: j's footprint times the chance that the beam passes every nearer component."""
    gj, rj = footprint(geos[j], phi, eps, grid)
    pas = np.ones(np.broadcast(phi, eps).shape)
    for l, gl in enumerate(geos):  # noqa: E741
        if l == j:
            continue
        f, r = footprint(gl, phi, eps, grid)
        near = np.isfinite(r) & np.isfinite(rj) & (np.nan_to_num(r, nan=np.inf) < np.nan_to_num(rj, nan=-np.inf)
                                                   - grid.margin)
        pas = pas * np.where(near, 1.0 - f, 1.0)
    return gj * pas


def normaliser(comp, j, kappa, grid, step=0.25):
    """Brute-force N_j on a grid of ``step`` softness widths (azimuth; elevation or channels)."""
    geos = [geometry(r) for r in comp]
    g = geos[j]
    w = grid.w_phi
    d = np.arange(g["lo"] - 10 * w, g["hi"] + 10 * w, step * w)
    phi = wrap(g["beta"] + d)
    if grid.lattice:
        eps = np.asarray(grid.chan)
        weps = grid.chan_w
    else:
        r = rho(g, phi)
        r = r[np.isfinite(r)]
        lo = math.atan2(g["zlo"], r.min() if g["zlo"] < 0 else r.max()) - 10 * grid.w_eps
        hi = math.atan2(g["zhi"], r.min() if g["zhi"] > 0 else r.max()) + 10 * grid.w_eps
        eps = np.arange(lo, hi, step * grid.w_eps)
        weps = step * grid.w_eps
    P, E = np.meshgrid(phi, eps, indexing="ij")
    f = visible(geos, j, P, E, grid) * detection(g, P, kappa, grid)[:, :] * fov(P, E, grid)
    return float(f.sum() * step * w * weps)


def log_density(comp, norm, kappa, w0, grid, phi, eps, r):
    """log(w_j p_j) per point and component, shape (N, k), and the junk's log(w0 p0)."""
    geos = [geometry(row) for row in comp]
    out = np.full((phi.size, len(geos)), -np.inf)
    for j, g in enumerate(geos):
        v = visible(geos, j, phi, eps, grid)
        q = detection(g, phi, kappa, grid)
        f = fov(phi, eps, grid)
        rh = rho(g, phi)
        dr = r - rh / np.cos(eps)
        with np.errstate(divide="ignore", invalid="ignore"):
            lp = (math.log(g["w"]) + np.log(v * q * f) - math.log(norm[j]) - 0.5 * np.log(2 * np.pi * g["t"])
                  - 0.5 * dr ** 2 / g["t"])
        out[:, j] = np.where(np.isfinite(rh) & (v * q * f > 0), lp, -np.inf)
    return out, math.log(w0) + grid.log_junk
