"""The split/merge bijection of the plane family (horizontal and vertical) and its log Jacobian
(derived in docs/rjmcmc_plane.md), and the blind proposal of the split's auxiliary u."""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.layout import (
    MX,
    MY,
    MZ,
    P_FREE,
    P_GAMMA,
    T_EPSTH,
    T_SDB,
    T_SDT,
    T_SDTH,
    T_TAUN,
    T_TAUZ,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.special import HALF_LOG_2PI, PI, wrap_half, wrap_pi


@njit
def split_logjac_any(p, u, pri, tune, vert):
    """log |d(children) / d(parent, u)| of the split map (docs/rjmcmc_plane.md §3, §10, §14).

    ``vert = 0``: the horizontal map (a moment-matched, b shared geometrically);
    ``vert = 1``: the vertical map, the same determinant with a and b exchanged.
    ``tau_n sqrt(t)`` is ``tau_n sqrt(gamma a)`` in the fixed family; the free
    family adds ``2 sigma_t t`` for ``(t, u8) -> (t1, t2)``.
    """
    w = p[W]
    w1 = w * u[0]
    w2 = w * (1.0 - u[0])
    vm = p[B] if vert else p[A]  # the moment-matched variance
    vg = p[A] if vert else p[B]  # the geometrically shared one
    lj = (math.log(w) + math.log(2.0 * tune[T_SDTH]) + math.log(2.0 * tune[T_SDB] * vg)
          + 3.0 * (math.log(w) - 0.5 * math.log(w1 * w2))
          + 2.0 * math.log(w) - math.log(w1 * w2) + math.log(1.0 - u[1] * u[1]) + 1.5 * math.log(vm)
          + math.log(tune[T_TAUN] * math.sqrt(p[T])) + math.log(tune[T_TAUZ] * math.sqrt(vg)))
    if pri[P_FREE] != 0.0:
        lj += math.log(2.0 * tune[T_SDT] * p[T])
    return lj


@njit
def split_map_any(p, u, pri, tune, c1, c2, vert):
    """Children ``c1, c2`` (NPAR,) from parent ``p`` (NPAR,) and ``u`` (NU,).

    ``vert = 0``, the horizontal map (§3): the second moment along d is matched
    (offset t_d = u2 sqrt(a)), b is shared geometrically (b1 b2 = b^2) and the
    vertical offset is t_z = tau_z u5 sqrt(b): collinear pieces of one wall.
    ``vert = 1``, the vertical map (§14): the same with d and z exchanged, so the
    vertical second moment is matched (t_z = u2 sqrt(b)), a is shared
    geometrically and t_d = tau_z u5 sqrt(a): a wall band cut into a lower and an
    upper band (scan rings).  The first child is the one at -d (horizontal) or
    the lower one (vertical).  Returns False where ``u`` is outside the map's
    domain (then the children are undefined).
    """
    u1, u2, u3, u4, u5, u6, u7 = u[0], u[1], u[2], u[3], u[4], u[5], u[6]
    if not (0.0 < u1 < 1.0 and 0.0 < u2 < 1.0 and 0.0 < u3 < 1.0):
        return False
    sdth = tune[T_SDTH]
    if abs(2.0 * sdth * u6) >= 0.5 * PI:
        return False
    qm = B if vert else A  # column of the moment-matched variance
    qg = A if vert else B  # column of the geometrically shared one
    w = p[W]
    w1 = w * u1
    w2 = w * (1.0 - u1)
    th = p[TH]
    vm = p[qm]
    vg = p[qg]
    t = p[T]
    c1[W] = w1
    c2[W] = w2
    c1[TH] = wrap_pi(th - sdth * u6)
    c2[TH] = wrap_pi(th + sdth * u6)
    c1[qg] = vg * math.exp(tune[T_SDB] * u7)
    c2[qg] = vg * math.exp(-tune[T_SDB] * u7)
    mm = (1.0 - u2 * u2) * vm
    c1[qm] = u3 * mm * w / w1
    c2[qm] = (1.0 - u3) * mm * w / w2
    if pri[P_FREE] != 0.0:
        c1[T] = t * math.exp(tune[T_SDT] * u[7])
        c2[T] = t * math.exp(-tune[T_SDT] * u[7])
    else:
        c1[T] = pri[P_GAMMA] * c1[A]
        c2[T] = pri[P_GAMMA] * c2[A]
    tmm = u2 * math.sqrt(vm)  # the moment-matched offset
    tfr = tune[T_TAUZ] * u5 * math.sqrt(vg)  # the free one along the other in-plane axis
    td = tfr if vert else tmm
    tz = tmm if vert else tfr
    tn = tune[T_TAUN] * u4 * math.sqrt(t)
    c = math.cos(th)
    s = math.sin(th)
    ox = td * c - tn * s
    oy = td * s + tn * c
    oz = tz
    r1 = math.sqrt(w2 / w1)
    r2 = math.sqrt(w1 / w2)
    c1[MX] = p[MX] - r1 * ox
    c1[MY] = p[MY] - r1 * oy
    c1[MZ] = p[MZ] - r1 * oz
    c2[MX] = p[MX] + r2 * ox
    c2[MY] = p[MY] + r2 * oy
    c2[MZ] = p[MZ] + r2 * oz
    return True


@njit
def merge_map_any(c1, c2, pri, tune, p, u, vert):
    """Inverse of :func:`split_map_any` for an *ordered* pair.

    Returns False if the pair is in the wrong order (the moment-matched offset,
    along the merged yaw's d or along z, is not positive): the caller swaps it.
    """
    qm = B if vert else A
    qg = A if vert else B
    w1 = c1[W]
    w2 = c2[W]
    w = w1 + w2
    dl = wrap_half(c2[TH] - c1[TH])
    th = wrap_pi(c1[TH] + 0.5 * dl)
    c = math.cos(th)
    s = math.sin(th)
    dx = c2[MX] - c1[MX]
    dy = c2[MY] - c1[MY]
    dz = c2[MZ] - c1[MZ]
    r1 = math.sqrt(w2 / w1)
    r2 = math.sqrt(w1 / w2)
    ox = dx / (r1 + r2)
    oy = dy / (r1 + r2)
    oz = dz / (r1 + r2)
    td = c * ox + s * oy
    tmm = oz if vert else td
    tfr = td if vert else oz
    if not (tmm > 0.0):
        return False
    tn = -s * ox + c * oy
    p[W] = w
    p[TH] = th
    p[MX] = (w1 * c1[MX] + w2 * c2[MX]) / w
    p[MY] = (w1 * c1[MY] + w2 * c2[MY]) / w
    p[MZ] = (w1 * c1[MZ] + w2 * c2[MZ]) / w
    vg = math.sqrt(c1[qg] * c2[qg])
    p[qg] = vg
    sm = w1 * c1[qm] + w2 * c2[qm]
    vm = sm / w + tmm * tmm
    p[qm] = vm
    if pri[P_FREE] != 0.0:
        t = math.sqrt(c1[T] * c2[T])
        u[7] = math.log(c1[T] / c2[T]) / (2.0 * tune[T_SDT])
    else:
        t = pri[P_GAMMA] * p[A]
        u[7] = 0.0
    p[T] = t
    u[0] = w1 / w
    u[1] = tmm / math.sqrt(vm)
    u[2] = w1 * c1[qm] / sm
    u[3] = tn / (tune[T_TAUN] * math.sqrt(t))
    u[4] = tfr / (tune[T_TAUZ] * math.sqrt(vg))
    u[5] = dl / (2.0 * tune[T_SDTH])
    u[6] = math.log(c1[qg] / c2[qg]) / (2.0 * tune[T_SDB])
    return True


@njit
def split_logjac(p, u, pri, tune):
    """log |J| of the horizontal split map (docs/rjmcmc_plane.md §3, §10)."""
    return split_logjac_any(p, u, pri, tune, np.int64(0))


@njit
def split_map(p, u, pri, tune, c1, c2):
    """The horizontal split map (§3); see :func:`split_map_any`."""
    return split_map_any(p, u, pri, tune, c1, c2, np.int64(0))


@njit
def merge_map(c1, c2, pri, tune, p, u):
    """Inverse of :func:`split_map` for an ordered pair; see :func:`merge_map_any`."""
    return merge_map_any(c1, c2, pri, tune, p, u, np.int64(0))


@njit
def log_q_u(u, pri, tune):
    """Log proposal density of the split's u (u[7] enters in the free family only)."""
    u1, u2, u3 = u[0], u[1], u[2]
    lq = math.log(6.0 * u1 * (1.0 - u1)) + math.log(6.0 * u2 * (1.0 - u2))  # Be(2,2), Be(2,2); Be(1,1)=1
    lq += -0.5 * u[3] * u[3] - HALF_LOG_2PI - 0.5 * u[4] * u[4] - HALF_LOG_2PI
    lq += -0.5 * u[6] * u[6] - HALF_LOG_2PI
    if pri[P_FREE] != 0.0:
        lq += -0.5 * u[7] * u[7] - HALF_LOG_2PI
    eps = tune[T_EPSTH]
    sd = tune[T_SDTH]
    dens = (1.0 - eps) * math.exp(-0.5 * u[5] * u[5] - HALF_LOG_2PI)
    if abs(u[5]) < PI / (4.0 * sd):
        dens += eps * 2.0 * sd / PI
    if u3 <= 0.0 or u3 >= 1.0:
        return -np.inf
    return lq + math.log(dens)


@njit
def draw_u(rng, tune, u):
    """Draw the split's auxiliary u (NU,) from the blind proposal (the density :func:`log_q_u`)."""
    u[0] = rng.beta(2.0, 2.0)
    u[1] = rng.beta(2.0, 2.0)
    u[2] = rng.random()
    u[3] = rng.standard_normal()
    u[4] = rng.standard_normal()
    if rng.random() < tune[T_EPSTH]:
        lim = PI / (4.0 * tune[T_SDTH])
        u[5] = lim * (2.0 * rng.random() - 1.0)
    else:
        u[5] = rng.standard_normal()
    u[6] = rng.standard_normal()
    u[7] = rng.standard_normal()  # ignored by the fixed family
