"""The M-step of the Gaussian plane family's MAP-EM (closed-form updates under the priors) and the log
prior it maximises."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit, njit_inline
from bayesdock.plane import log_norm_const, log_norm_free, quad_form, thickness_factor
from bayesdock.priors import PlanePriors


@njit
def prep(params, free, gamma, jvar, out):
    """The E-step kernels' arguments in place (``out = (cs, sn, inv_a, inv_b, g1, logc, jinv, ref)``,
    arrays of a :class:`~bayesdock.em.workspace.Workspace`), ``ref`` the moments' reference points,
    from ``params = (mu, theta, a, b, t, w_all)`` and the junk's variances ``jvar``.

    ``free``: the thickness ``t`` is each component's own; otherwise t = gamma a.
    """
    mu, theta, a, b, t, w_all = params
    cs, sn, inv_a, inv_b, g1, logc, jinv, ref = out
    k = a.shape[0]
    l2pi = 1.8378770664093453
    logc[0] = math.log(w_all[0]) - 0.5 * (3.0 * l2pi + (math.log(jvar[0]) + math.log(jvar[1]) + math.log(jvar[2])))
    for d in range(3):
        jinv[d] = 1.0 / jvar[d]
    for j in range(k):
        cs[j] = math.cos(theta[j])
        sn[j] = math.sin(theta[j])
        inv_a[j] = 1.0 / a[j]
        inv_b[j] = 1.0 / b[j]
        if free:
            g1[j] = thickness_factor(a[j], t[j])
            logc[j + 1] = math.log(w_all[j + 1]) + log_norm_free(a[j], t[j], b[j])
        else:
            g1[j] = 1.0 / gamma - 1.0
            logc[j + 1] = math.log(w_all[j + 1]) + log_norm_const(a[j], b[j], gamma)
        for d in range(3):
            ref[j + 1, d] = mu[j, d]


@njit
def log_prior_terms(params, free, hyper):
    """The parameter-dependent terms of :func:`log_prior` (its constants are :func:`log_prior_const`) at
    ``params = (mu, theta, a, b, t, w_all)``; ``hyper = (alpha, sa, ba, sb, bb, st, bt, kappa)``: the
    Dirichlet parameter, the inverse-gamma shapes and scales of a, b and t, the visibility prior's
    concentration."""
    mu, theta, a, b, t, w_all = params
    alpha, sa, ba, sb, bb, st, bt, kappa = hyper
    lp = 0.0
    if alpha != 1.0:
        for j in range(w_all.shape[0]):
            lp += (alpha - 1.0) * math.log(w_all[j])
    for j in range(a.shape[0]):
        lp -= (sa + 1.0) * math.log(a[j]) + ba / a[j]
        lp -= (sb + 1.0) * math.log(b[j]) + bb / b[j]
        if free:
            lp -= (st + 1.0) * math.log(t[j]) + bt / t[j]
        if kappa > 0.0:
            lp += kappa * math.cos(2.0 * (theta[j] - _vis_yaw(mu[j, 0], mu[j, 1])))
    return lp


@njit
def _vis_yaw(mx, my):
    # yaw of the plane perpendicular to the bearing of (mx, my)
    return math.atan2(my, mx) + 0.5 * math.pi


@njit
def _log_ig(x, shape, scale):
    return shape * math.log(scale) - math.lgamma(shape) - (shape + 1.0) * math.log(x) - scale / x


@njit
def _weights(stats_tot, w, alpha):
    """The weights' update in place of ``w`` (index 0 the junk): the mode under Dirichlet(alpha), alpha >= 1."""
    k1 = stats_tot.shape[0]
    ntot = 0.0
    for j in range(k1):
        ntot += stats_tot[j, 0]
    den = ntot + k1 * (alpha - 1.0)
    for j in range(k1):
        w[j] = (stats_tot[j, 0] + alpha - 1.0) / den


@njit
def _scatter(st, m, r):
    """The centred (total) scatter ``(Sxx, Sxy, Syy, Szz)`` about the mean ``m`` from the statistics
    ``st`` (moments about ``r``): S = sum h (u - d)(u - d)', d = m - r."""
    nj = st[0]
    ddx = m[0] - r[0]
    ddy = m[1] - r[1]
    ddz = m[2] - r[2]
    sxx = st[4] - 2.0 * ddx * st[1] + nj * ddx * ddx
    sxy = st[5] - ddx * st[2] - ddy * st[1] + nj * ddx * ddy
    syy = st[6] - 2.0 * ddy * st[2] + nj * ddy * ddy
    szz = st[7] - 2.0 * ddz * st[3] + nj * ddz * ddz
    return max(sxx, 0.0), sxy, max(syy, 0.0), max(szz, 0.0)


@njit_inline
def yaw_update(scatter, mean_xy, a, g1, kappa, theta):
    """The yaw's conditional M-step: the maximiser in [0, pi) of
    c [(Sxx - Syy)/2 cos 2t + Sxy sin 2t] + kappa cos 2(t - phi(mean)), c = g1 / (2a), for the centred
    scatter ``(Sxx, Sxy, Syy)``; ``theta`` (the current yaw) where that phasor is zero."""
    sxx, sxy, syy = scatter
    cc = g1 / (2.0 * a)
    px = cc * 0.5 * (sxx - syy)
    py = cc * sxy
    if kappa > 0.0:
        phi = _vis_yaw(mean_xy[0], mean_xy[1])
        px += kappa * math.cos(2.0 * phi)
        py += kappa * math.sin(2.0 * phi)
    if px != 0.0 or py != 0.0:
        th = 0.5 * math.atan2(py, px)
        if th < 0.0:
            th += math.pi
        return th
    return theta


@njit_inline
def fixed_a_update(scatter, theta, nj, g1, a_prior):
    """a's conditional M-step in the fixed family (t = gamma a, ``g1 = 1/gamma - 1``) at yaw ``theta``:
    ``(Sxx + Syy + g1 n'Sn) / 2`` against the IG(sa, sa a_bar) prior truncated at a_crit,
    ``a_prior = (sa, a_bar, a_crit)``."""
    sxx, sxy, syy = scatter
    sa, a_bar, a_crit = a_prior
    c0 = math.cos(theta)
    s0 = math.sin(theta)
    nsn = sxx * s0 * s0 - 2.0 * sxy * s0 * c0 + syy * c0 * c0
    srho = sxx + syy + g1 * nsn
    return max(a_crit, (0.5 * srho + sa * a_bar) / (nj + sa + 1.0))


@njit_inline
def b_update(szz, nj, b_prior):
    """b's conditional M-step: ``Szz / 2`` against the IG(sb, sb b_bar) prior truncated at b_crit,
    ``b_prior = (sb, b_bar, b_crit)``."""
    sb, b_bar, b_crit = b_prior
    return max(b_crit, (0.5 * szz + sb * b_bar) / (0.5 * nj + sb + 1.0))


@njit
def summarise_fixed(scatter, nj, mean_xy, start, hyper):
    """``(yaw, a, b)`` of the fixed family for points of centred scatter ``(Sxx, Sxy, Syy, Szz)`` about a
    fixed mean: the yaw and a conditional M-steps repeated from ``start = (yaw, a)`` to a fixed point
    (relative change of a below 1e-9, at most 20 rounds), then b.  ``hyper`` as :func:`mstep`'s.

    What EM would make of those points with the mean held (``bayesdock.classify.em_equivalent``).
    """
    sxx, sxy, syy, szz = scatter
    gamma, alpha, sa, a_bar, a_crit, sb, b_bar, b_crit, st_, t_bar, t_crit, kappa = hyper
    g1 = 1.0 / gamma - 1.0
    th, a = start
    a = max(a_crit, a)
    for _ in range(20):
        th = yaw_update((sxx, sxy, syy), mean_xy, a, g1, kappa, th)
        a_new = fixed_a_update((sxx, sxy, syy), th, nj, g1, (sa, a_bar, a_crit))
        done = abs(a_new - a) <= 1e-9 * a
        a = a_new
        if done:
            break
    return th, a, b_update(szz, nj, (sb, b_bar, b_crit))


@njit
def mstep(stats_tot, ref, params, free, hyper):
    """Conditional M-steps in place of ``params = (mu, theta, a, b, t, w)`` (weights, means, yaw, a,
    [t,] b); see the package docstring.  ``hyper = (gamma, alpha, sa, a_bar, a_crit, sb, b_bar,
    b_crit, st_, t_bar, t_crit, kappa)``: the priors' constants (:func:`mstep_hyper`).

    ``free``: t is a parameter with the IG(st_, st_ t_bar) prior truncated at
    ``t_crit`` (``docs/derivations.md`` §1b); otherwise t = gamma a.

    The mean's and the sizes' updates stay in this kernel: in kernels of their own, the code
    loaded from Numba's cache rounds differently from the code compiled in the process (fast-math).
    """
    mu, theta, a, b, t, w = params
    gamma, alpha, sa, a_bar, a_crit, sb, b_bar, b_crit, st_, t_bar, t_crit, kappa = hyper
    k = mu.shape[0]
    g1f = 1.0 / gamma - 1.0
    _weights(stats_tot, w, alpha)
    for j in range(k):
        st = stats_tot[j + 1]
        nj = st[0]
        if nj < 1e-10:
            continue  # no data: keep the component where it is
        rx, ry, rz = ref[j + 1, 0], ref[j + 1, 1], ref[j + 1, 2]
        # (u.d^2 + g1 u.n^2) / a = u.d^2 / a + u.n^2 / t: the same forms serve both families
        g1 = thickness_factor(a[j], t[j]) if free else g1f
        # --- mean: weighted mean, backtracked if the visibility prior loses
        cx = rx + st[1] / nj
        cy = ry + st[2] / nj
        cz = rz + st[3] / nj
        ox, oy, oz = mu[j, 0], mu[j, 1], mu[j, 2]
        if kappa > 0.0:
            c0 = math.cos(theta[j])
            s0 = math.sin(theta[j])
            ia = 1.0 / a[j]
            ib = 1.0 / b[j]
            # Q(mu) = -N/2 (mu - c)' Sigma^-1 (mu - c) + kappa cos 2(theta - phi(mu))
            q_old = -0.5 * nj * quad_form(ox - cx, oy - cy, oz - cz, c0, s0, ia, ib, g1) + kappa * math.cos(
                2.0 * (theta[j] - _vis_yaw(ox, oy))
            )
            step = 1.0
            nx, ny, nz = cx, cy, cz
            for _ in range(30):
                nx = ox + step * (cx - ox)
                ny = oy + step * (cy - oy)
                nz = oz + step * (cz - oz)
                q_new = -0.5 * nj * quad_form(nx - cx, ny - cy, nz - cz, c0, s0, ia, ib, g1) + kappa * math.cos(
                    2.0 * (theta[j] - _vis_yaw(nx, ny))
                )
                if q_new >= q_old:
                    break
                step *= 0.5
            else:
                nx, ny, nz = ox, oy, oz
            mu[j, 0], mu[j, 1], mu[j, 2] = nx, ny, nz
        else:
            mu[j, 0], mu[j, 1], mu[j, 2] = cx, cy, cz
        sxx, sxy, syy, szz = _scatter(st, mu[j], ref[j + 1])
        # --- yaw: maximise c * [(Sxx - Syy)/2 cos 2t + Sxy sin 2t] + kappa cos 2(t - phi)
        theta[j] = yaw_update((sxx, sxy, syy), (mu[j, 0], mu[j, 1]), a[j], g1, kappa, theta[j])
        # --- sizes (inverse-gamma priors, truncated below)
        if free:
            c0 = math.cos(theta[j])
            s0 = math.sin(theta[j])
            nsn = sxx * s0 * s0 - 2.0 * sxy * s0 * c0 + syy * c0 * c0
            sdd = sxx * c0 * c0 + 2.0 * sxy * s0 * c0 + syy * s0 * s0
            a[j] = max(a_crit, (0.5 * max(sdd, 0.0) + sa * a_bar) / (0.5 * nj + sa + 1.0))
            t[j] = max(t_crit, (0.5 * max(nsn, 0.0) + st_ * t_bar) / (0.5 * nj + st_ + 1.0))
        else:
            a[j] = fixed_a_update((sxx, sxy, syy), theta[j], nj, g1, (sa, a_bar, a_crit))
        b[j] = b_update(szz, nj, (sb, b_bar, b_crit))


def log_prior(mu, theta, a, b, w_all, priors: PlanePriors, t=None) -> float:
    """Log prior density of the MAP-EM model (up to the truncation constants).

    Dirichlet(alpha) on all K + 1 weights, truncated IG on a and b (and on
    the thickness t when it is free: ``t`` not None), the visibility prior
    on each yaw; the means' flat prior is a constant.
    """
    p = priors
    w_all = np.asarray(w_all)
    a = np.asarray(a)
    b = np.asarray(b)
    kk = len(w_all)
    lp = math.lgamma(kk * p.alpha) - kk * math.lgamma(p.alpha)
    if p.alpha != 1.0:
        lp += (p.alpha - 1.0) * float(np.sum(np.log(w_all)))
    sa, sb = p.a_shape, p.b_shape
    ba, bb = sa * p.a_expected, sb * p.b_expected
    lp += float(np.sum(sa * math.log(ba) - math.lgamma(sa) - (sa + 1.0) * np.log(a) - ba / a))
    lp += float(np.sum(sb * math.log(bb) - math.lgamma(sb) - (sb + 1.0) * np.log(b) - bb / b))
    if t is not None:
        t = np.asarray(t)
        st, bt = p.t_shape, p.t_shape * p.t_expected
        lp += float(np.sum(st * math.log(bt) - math.lgamma(st) - (st + 1.0) * np.log(t) - bt / t))
    if p.kappa_vis > 0:
        phi = np.arctan2(mu[:, 1], mu[:, 0]) + 0.5 * math.pi
        lp += float(np.sum(p.kappa_vis * np.cos(2.0 * (theta - phi)))) - len(a) * _log_vm_norm(p.kappa_vis)
    return lp


def log_prior_const(k: int, priors: PlanePriors, free: bool = False) -> float:
    """The terms of :func:`log_prior` that depend on K only."""
    p = priors
    kk = k + 1
    sa, sb = p.a_shape, p.b_shape
    ba, bb = sa * p.a_expected, sb * p.b_expected
    c = math.lgamma(kk * p.alpha) - kk * math.lgamma(p.alpha)
    c += k * (sa * math.log(ba) - math.lgamma(sa)) + k * (sb * math.log(bb) - math.lgamma(sb))
    if free:
        st = p.t_shape
        c += k * (st * math.log(st * p.t_expected) - math.lgamma(st))
    if p.kappa_vis > 0:
        c -= k * _log_vm_norm(p.kappa_vis)
    return c


def _log_vm_norm(kappa: float) -> float:
    """log(pi I0(kappa)): normaliser of the visibility prior on [0, pi)."""
    from scipy.special import i0e

    return math.log(math.pi) + math.log(float(i0e(kappa))) + kappa


def mstep_hyper(p: PlanePriors) -> tuple:
    """The priors' constants in the order :func:`mstep` takes them."""
    return (p.gamma, p.alpha, p.a_shape, p.a_expected, p.a_crit, p.b_shape, p.b_expected, p.b_crit, p.t_shape,
            p.t_expected, p.t_crit, p.kappa_vis)
