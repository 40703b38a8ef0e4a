r"""The allocation block: draw every return's component, then the weights, each t and beta_t given them.

With the allocations z drawn from their full conditional (each point's component in proportion
to ``State.dens``), three conjugate Gibbs draws follow, and z is then dropped:

* weights :math:`(w_0, \dots, w_k) \mid z \sim \mathrm{Dirichlet}(\alpha + n_0, \dots, \alpha + n_k)`;
* :math:`t_j \mid z \sim \mathrm{IG}(s_t + n_j / 2,\ \beta_t + S_j / 2)`, :math:`S_j` the squared
  range residuals of j's points (t enters nothing but the range factor);
* :math:`\beta_t \mid t \sim \mathrm{Gamma}(g + k s_t,\ h + \sum_j 1/t_j)`.

The sequence z -> (w, t) -> beta_t, then z forgotten, leaves the posterior of
(w, t, beta_t, the rest) invariant (data augmentation).  Neither w nor t enters a normaliser, so
the cached densities are rescaled in place, not recomputed.  The allocation counts are kept in
``State.nalloc`` (the occupied components of a draw, and the fixed-k moves' step sizes).
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch.layout import Col, Geo, Glob, Move


@njit
def _draw_allocations(rng, pts, st, sc, cnt, S):
    """Every return's component z drawn in proportion to ``st.dens`` (into ``sc.alloc``); the counts per
    component into ``cnt`` (index 0 the junk), each component's squared range residuals into ``S``."""
    k = st.k[0]
    for i in range(pts.phi.shape[0]):
        u = rng.random() * st.tot[i]
        acc = 0.0
        z = 0
        last = 0
        for c in range(k + 1):
            d = st.dens[i, c]
            if d > 0.0:
                last = c
            acc += d
            if u < acc:
                z = c
                break
        else:
            z = last
        cnt[z] += 1.0
        sc.alloc[i] = z
        if z > 0:
            j = z - 1
            sn = math.sin(pts.phi[i]) * st.geo[j, Geo.CT] - math.cos(pts.phi[i]) * st.geo[j, Geo.ST]
            dr = pts.r[i] - st.geo[j, Geo.C] / sn / pts.ceps[i]
            S[j] += dr * dr


@njit
def _draw_weights(rng, alpha, st, cnt, fac_w):
    """The weights drawn given the counts ``cnt`` (Dirichlet(alpha + cnt)) into ``st``; each one's factor
    new / old into ``fac_w`` (index 0 the junk)."""
    k = st.k[0]
    g = np.empty(k + 1)
    tot = 0.0
    for c in range(k + 1):
        g[c] = rng.gamma(alpha + cnt[c], 1.0)
        tot += g[c]
    w_old0 = st.glob[Glob.W0]
    st.glob[Glob.W0] = max(g[0] / tot, 1e-300)
    fac_w[0] = st.glob[Glob.W0] / w_old0
    for j in range(k):
        w_new = max(g[j + 1] / tot, 1e-300)
        fac_w[j + 1] = w_new / st.comp[j, Col.W]
        st.comp[j, Col.W] = w_new
        st.geo[j, Geo.LOGW] = math.log(w_new)


@njit
def _draw_thickness(rng, pr, st, cnt, S, t_old):
    """Every t drawn given the counts ``cnt`` and squared residuals ``S`` (the old ones into ``t_old``),
    then beta_t given them."""
    k = st.k[0]
    bt = st.glob[Glob.BETA_T]
    inv_sum = 0.0
    for j in range(k):
        t_old[j] = math.exp(st.comp[j, Col.LT])
        shape = pr.t_shape + 0.5 * cnt[j + 1]
        rate = bt + 0.5 * S[j]
        t = rate / rng.gamma(shape, 1.0)
        st.comp[j, Col.LT] = math.log(t)
        st.geo[j, Geo.T] = t
        inv_sum += 1.0 / t
    st.glob[Glob.BETA_T] = rng.gamma(pr.t_g + k * pr.t_shape, 1.0) / (pr.t_h + inv_sum)


@njit
def _record(st, cnt, counts):
    """The allocation counts into ``st.nalloc``; the three Gibbs draws counted as tried and accepted."""
    k = st.k[0]
    for c in range(k + 1):
        st.nalloc[c] = cnt[c]
    for c in range(k + 1, st.nalloc.shape[0]):
        st.nalloc[c] = 0.0
    counts[Move.WEIGHTS, 0] += 1
    counts[Move.WEIGHTS, 1] += 1
    counts[Move.THICK, 0] += 1
    counts[Move.THICK, 1] += 1
    counts[Move.HYPER, 0] += 1
    counts[Move.HYPER, 1] += 1


@njit
def _rescale_densities(pts, st, fac_w, t_old):
    """The cached densities rescaled in place after the draws: each weight's factor ``fac_w`` and the
    range factor's change from ``t_old`` to the new t; the row sums and the log likelihood with them."""
    k = st.k[0]
    ll = 0.0
    for i in range(pts.phi.shape[0]):
        s = st.dens[i, 0] * fac_w[0]
        st.dens[i, 0] = s
        for j in range(k):
            d = st.dens[i, 1 + j]
            if d > 0.0:
                t1 = st.geo[j, Geo.T]
                t0 = t_old[j]
                sn = math.sin(pts.phi[i]) * st.geo[j, Geo.CT] - math.cos(pts.phi[i]) * st.geo[j, Geo.ST]
                dr = pts.r[i] - st.geo[j, Geo.C] / sn / pts.ceps[i]
                d *= fac_w[1 + j] * math.sqrt(t0 / t1) * math.exp(-0.5 * dr * dr * (1.0 / t1 - 1.0 / t0))
                st.dens[i, 1 + j] = d
                s += d
        st.tot[i] = s
        ll += math.log(s) if s > 0.0 else -np.inf
    st.glob[Glob.LOGLIK] = ll


@njit
def allocation_move(rng, prob, st, sc, counts):
    """One allocation block (always accepted); updates weights, every t, beta_t and the caches."""
    pts, pr = prob.pts, prob.pr
    k = st.k[0]
    cnt = np.zeros(k + 1)
    S = np.zeros(k)
    if pr.likelihood == 1:
        _draw_allocations(rng, pts, st, sc, cnt, S)
    fac_w = np.empty(k + 1)
    _draw_weights(rng, pr.alpha, st, cnt, fac_w)
    t_old = np.empty(k)
    _draw_thickness(rng, pr, st, cnt, S, t_old)
    _record(st, cnt, counts)
    if pr.likelihood == 0:
        return
    _rescale_densities(pts, st, fac_w, t_old)
