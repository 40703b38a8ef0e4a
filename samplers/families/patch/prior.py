r"""The patch family's prior (``docs/patch_model.md`` §4), for EM's MAP objective and the RJ sampler.

Per component (its row, :class:`~samplers.families.patch.layout.Col`), with :math:`R` the
horizontal range of its centre:

* centre: horizontally uniform over the box (``Prior.box``), its height uniform over the heights at
  which a patch of the least height fits between the floor and the ceiling (:func:`centre_heights`:
  so the component's prior integrates to one; with the height's support left empty near the floor
  the prior of k was tilted by the lost mass, 0.95 per component, which prior recovery found);
* yaw: the visibility prior :math:`\propto \exp\{\kappa_{vis} \cos 2(\theta - \beta - \pi/2)\}`,
  :math:`\beta` the centre's bearing (the normal points at the sensor at its mode), normaliser
  :math:`\pi I_0(\kappa_{vis})`;
* length and height log-normal, truncated to [one lattice cell at R, the region's size], the
  height also so that the patch stays between the floor and the ceiling (where found);
* :math:`\tau = \log t`: the inverse-gamma density of t times t (the Jacobian of the log).

Scan-wide: :math:`k - 1 \sim` Poisson(:math:`\lambda`) truncated to :math:`k \le k_{max}`,
(junk, component) weights Dirichlet(:math:`\alpha`), :math:`\beta_t \sim` Gamma(g, h),
:math:`\kappa \sim` Exponential.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import i0e

from bayesdock.jit import njit_exact as njit
from samplers.families.patch.layout import Col, Glob, Prior

__all__ = ["kernel_prior", "centre_heights", "log_prior_component", "log_prior_state", "log_prior_k", "region_box"]

_LOG_2PI = 1.8378770664093453
_SQRT1_2 = 0.7071067811865476


def region_box(points, pad_rel: float = 0.1, pad: float = 0.1) -> np.ndarray:
    """The centres' uniform region: the points' bounding box, 10 % of its size and 0.1 m wider per side."""
    X = np.asarray(points, dtype=float)
    lo, hi = X.min(axis=0), X.max(axis=0)
    m = pad_rel * (hi - lo) + pad
    return np.ascontiguousarray(np.stack([lo - m, hi + m]))


#: how far a patch may reach past the floor or ceiling found by preprocessing (m)
FLOOR_TOLERANCE = 0.05


def kernel_prior(priors, box, sensor, *, likelihood: bool = True, floor_z=None, ceiling_z=None) -> Prior:
    """The kernels' :class:`Prior` from a :class:`bayesdock.priors.PatchPriors`, a region box and a sensor.

    ``floor_z`` / ``ceiling_z``: the floor and ceiling heights preprocessing found; a patch reaches
    at most :data:`FLOOR_TOLERANCE` past them.  Where none was found (a LIDAR at 0.5 m sees the
    floor only at grazing incidence, which returns nothing) the region's bottom and top bound
    the patches instead: no surface reaches far past the returns.
    """
    box = np.ascontiguousarray(box, dtype=np.float64)
    ext = box[1] - box[0]
    kv = float(priors.kappa_vis)
    # log(pi I0(kappa)) with the scaled Bessel function (no overflow)
    vis = math.log(math.pi) + math.log(i0e(kv)) + kv
    return Prior(lam=float(priors.k_poisson), k_max=int(priors.k_max), alpha=float(priors.alpha), box=box,
                 log_vol=float(np.sum(np.log(ext))),
                 len_mu=math.log(priors.length_median), len_sd=float(priors.length_log_sd),
                 len_cell=float(sensor.azimuth_step), len_max=float(math.hypot(ext[0], ext[1])),
                 hgt_mu=math.log(priors.height_median), hgt_sd=float(priors.height_log_sd),
                 hgt_cell=float(sensor.elevation_step), hgt_max=float(ext[2]),
                z_floor=float(box[0, 2]) if floor_z is None else float(floor_z) - FLOOR_TOLERANCE,
                z_ceil=float(box[1, 2]) if ceiling_z is None else float(ceiling_z) + FLOOR_TOLERANCE,
                 t_shape=float(priors.t_shape), t_g=float(priors.scale_g),
                 t_h=float(priors.scale_h_rel / (priors.t_shape * priors.t_expected)), t_min=float(priors.t_crit),
                 kappa_vis=kv, vis_lognorm=vis, kappa_rate=float(priors.kappa_rate),
                 likelihood=1 if likelihood else 0)


@njit
def _ncdf(x):
    return 0.5 * math.erfc(-x * _SQRT1_2)


@njit
def log_truncated_lognormal(x, mu, sd, lo, hi):
    """Log density of a log-normal (log median mu, log sd sd) truncated to [lo, hi]; -inf outside."""
    if not (lo < x < hi) or hi <= lo:
        return -np.inf
    z = _ncdf((math.log(hi) - mu) / sd) - _ncdf((math.log(lo) - mu) / sd)
    if z <= 0.0:
        return -np.inf
    u = (math.log(x) - mu) / sd
    return -math.log(x) - math.log(sd) - 0.5 * _LOG_2PI - 0.5 * u * u - math.log(z)


@njit
def centre_heights(R, pr):
    """The interval of centre heights a patch at horizontal range R may have: the region's, and at least half
    the least height (one channel step at R) clear of the floor and the ceiling."""
    h0 = 0.5 * R * pr.hgt_cell
    return max(pr.box[0, 2], pr.z_floor + h0), min(pr.box[1, 2], pr.z_ceil - h0)


@njit
def log_prior_component(row, beta_t, pr):
    """Log prior density of one component's geometry and thickness (weights excluded), in its row's coordinates."""
    cx = row[Col.CX]
    cy = row[Col.CY]
    cz = row[Col.CZ]
    b = pr.box
    if not (b[0, 0] <= cx <= b[1, 0] and b[0, 1] <= cy <= b[1, 1]):
        return -np.inf
    th = row[Col.TH]  # an axis: the density has period pi, whatever representative is stored
    R = math.hypot(cx, cy)
    bearing = math.atan2(cy, cx)
    # the centre height is uniform over where a patch of the least height fits between floor and ceiling
    z_lo, z_hi = centre_heights(R, pr)
    if not (z_lo <= cz <= z_hi) or z_hi <= z_lo:
        return -np.inf
    lp = -math.log((b[1, 0] - b[0, 0]) * (b[1, 1] - b[0, 1])) - math.log(z_hi - z_lo)
    lp += pr.kappa_vis * math.cos(2.0 * (th - bearing - 0.5 * math.pi)) - pr.vis_lognorm
    lp += log_truncated_lognormal(row[Col.LEN], pr.len_mu, pr.len_sd, R * pr.len_cell, pr.len_max)
    # the height is bounded by the region and, about this centre, by the floor and the ceiling
    hmax = min(pr.hgt_max, 2.0 * (cz - pr.z_floor), 2.0 * (pr.z_ceil - cz))
    lp += log_truncated_lognormal(row[Col.HGT], pr.hgt_mu, pr.hgt_sd, R * pr.hgt_cell, hmax)
    # tau = log t: IG(t; shape, beta) * t
    lt = row[Col.LT]
    t = math.exp(lt)
    a = pr.t_shape
    lp += a * math.log(beta_t) - math.lgamma(a) - (a + 1.0) * lt - beta_t / t + lt
    return lp


@njit
def log_prior_k(k, pr):
    """Log prior of k up to a constant: (k - 1) ~ Poisson(lam) on 1..k_max."""
    if k < 1 or k > pr.k_max:
        return -np.inf
    return (k - 1) * math.log(pr.lam) - math.lgamma(k)


@njit
def log_dirichlet(comp, k, w0, alpha):
    """Log Dirichlet(alpha) density of (w0, w_1..w_k)."""
    m = k + 1
    lp = math.lgamma(m * alpha) - m * math.lgamma(alpha)
    if alpha != 1.0:
        lp += (alpha - 1.0) * math.log(w0)
        for j in range(k):
            lp += (alpha - 1.0) * math.log(comp[j, Col.W])
    return lp


@njit
def log_prior_state(comp, k, glob, pr):
    """Log prior of a whole state: k, weights, every component, beta_t and kappa (up to the k-prior's constant)."""
    lp = log_prior_k(k, pr)
    lp += log_dirichlet(comp, k, glob[Glob.W0], pr.alpha)
    bt = glob[Glob.BETA_T]
    for j in range(k):
        lp += log_prior_component(comp[j], bt, pr)
    g = pr.t_g
    lp += g * math.log(pr.t_h) - math.lgamma(g) + (g - 1.0) * math.log(bt) - pr.t_h * bt
    kap = glob[Glob.KAPPA]
    if kap < 0.0:
        return -np.inf
    lp += math.log(pr.kappa_rate) - pr.kappa_rate * kap
    return lp
