r"""Birth of a component (from a library of EM patches or from the prior) and death of one.

A birth proposes a row ``x`` from :math:`q_b = p_{lib} \frac1{|lib|}\sum_\ell K(x \mid \ell) + (1 - p_{lib})\, p(x)`
(K a product of normals about a library patch, in log length and log height; p the component
prior) and a weight :math:`w^* \sim \mathrm{Beta}(1, m)`, m = k + 1 the weights it takes from
(junk included), all of them scaled by :math:`1 - w^*` (Jacobian :math:`(1 - w^*)^{m - 1}`); a death
removes one of the k + 1 components uniformly and scales the others back.  With the set of
components as the state (``docs/patch_model.md`` §7),

.. math::

    \log A_{birth} = \Delta\ell + \log\frac{p(k+1)}{p(k)} + \log(k+1)
        + \log\frac{\mathrm{Dir}_{m+1}}{\mathrm{Dir}_m} + \log p(x) - \log q_b(x)
        + \log\frac{d_{k+1}}{(k+1)\, b_k} - \log \mathrm{Beta}(w^*; 1, m) + (m - 1)\log(1 - w^*),

which for :math:`\alpha = 1` is :math:`\Delta\ell + \log p(k+1)/p(k) + \log p(x)/q_b(x) + \log d_{k+1}/b_k`.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock._jit import njit_exact as njit
from samplers.families.patch.layout import NCOL, Col, Glob, Move
from samplers.families.patch.moves.common import accept, commit_full, full_change
from samplers.families.patch.moves.splitmerge import _lnorm, _move_probs, axial_diff
from samplers.families.patch.prior import centre_heights, log_prior_component, log_prior_k

_SQRT1_2 = 0.7071067811865476
_ID_BIRTH = int(Move.BIRTH)
_ID_DEATH = int(Move.DEATH)


@njit
def _kernel_log(x, lib_row, lib):
    """log K(x | a library row): normals in centre, axial yaw, log length, log height, centre height, tau."""
    lq = _lnorm(x[Col.CX] - lib_row[Col.CX], lib.s_pos) + _lnorm(x[Col.CY] - lib_row[Col.CY], lib.s_pos)
    lq += _lnorm(x[Col.CZ] - lib_row[Col.CZ], lib.s_cz)
    lq += _lnorm(axial_diff(x[Col.TH], lib_row[Col.TH]), lib.s_th)
    if x[Col.LEN] <= 0.0 or x[Col.HGT] <= 0.0:
        return -np.inf
    lq += _lnorm(math.log(x[Col.LEN] / lib_row[Col.LEN]), lib.s_log) - math.log(x[Col.LEN])
    lq += _lnorm(math.log(x[Col.HGT] / lib_row[Col.HGT]), lib.s_log) - math.log(x[Col.HGT])
    lq += _lnorm(x[Col.LT] - lib_row[Col.LT], lib.s_lt)
    return lq


@njit
def birth_log_q(x, bt, pr, tune, lib):
    """log q_b(x), the birth proposal's density (the weight's Beta excluded)."""
    nl = lib.rows.shape[0]
    p_lib = tune.p_lib if nl > 0 else 0.0
    lp = log_prior_component(x, bt, pr)
    f = (1.0 - p_lib) * math.exp(lp) if lp > -np.inf else 0.0
    if p_lib > 0.0:
        s = 0.0
        for a in range(nl):
            s += math.exp(_kernel_log(x, lib.rows[a], lib))
        f += p_lib * s / nl
    return math.log(f) if f > 0.0 else -np.inf


@njit
def _ncdf(x):
    return 0.5 * math.erfc(-x * _SQRT1_2)


@njit
def _truncated_lognormal(rng, mu, sd, lo, hi):
    for _ in range(10000):
        x = math.exp(mu + sd * rng.standard_normal())
        if lo < x < hi:
            return x
    return math.sqrt(lo * hi)


@njit
def _von_mises(rng, mu, kappa):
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


@njit
def prior_draw(rng, bt, pr, x):
    """A component row from the component prior (geometry and tau; weight untouched)."""
    b = pr.box
    x[Col.CX] = b[0, 0] + (b[1, 0] - b[0, 0]) * rng.random()
    x[Col.CY] = b[0, 1] + (b[1, 1] - b[0, 1]) * rng.random()
    z_lo, z_hi = centre_heights(math.hypot(x[Col.CX], x[Col.CY]), pr)
    x[Col.CZ] = z_lo + (z_hi - z_lo) * rng.random()
    bearing = math.atan2(x[Col.CY], x[Col.CX])
    # p(theta) ~ exp(kappa cos 2(theta - bearing - pi/2)): 2 theta is von Mises about 2 bearing + pi
    phi2 = _von_mises(rng, 2.0 * bearing + math.pi, pr.kappa_vis)
    x[Col.TH] = (0.5 * phi2) % math.pi
    R = math.hypot(x[Col.CX], x[Col.CY])
    x[Col.LEN] = _truncated_lognormal(rng, pr.len_mu, pr.len_sd, R * pr.len_cell, pr.len_max)
    hmax = min(pr.hgt_max, 2.0 * (x[Col.CZ] - pr.z_floor), 2.0 * (pr.z_ceil - x[Col.CZ]))
    x[Col.HGT] = _truncated_lognormal(rng, pr.hgt_mu, pr.hgt_sd, R * pr.hgt_cell, hmax)
    x[Col.LT] = math.log(bt / rng.gamma(pr.t_shape, 1.0))


@njit
def _birth_draw(rng, bt, pr, tune, lib, x):
    nl = lib.rows.shape[0]
    if nl > 0 and rng.random() < tune.p_lib:
        r = lib.rows[rng.integers(0, nl)]
        x[Col.CX] = r[Col.CX] + lib.s_pos * rng.standard_normal()
        x[Col.CY] = r[Col.CY] + lib.s_pos * rng.standard_normal()
        x[Col.CZ] = r[Col.CZ] + lib.s_cz * rng.standard_normal()
        x[Col.TH] = (r[Col.TH] + lib.s_th * rng.standard_normal()) % math.pi
        x[Col.LEN] = r[Col.LEN] * math.exp(lib.s_log * rng.standard_normal())
        x[Col.HGT] = r[Col.HGT] * math.exp(lib.s_log * rng.standard_normal())
        x[Col.LT] = r[Col.LT] + lib.s_lt * rng.standard_normal()
    else:
        prior_draw(rng, bt, pr, x)


@njit
def birth_log_ratio(dll, x, wstar, k, bt, pr, tune, lib):
    """log A of the birth of x with weight w* into a k-component state."""
    m = k + 1
    a = pr.alpha
    lb, _ = _move_probs(k, pr.k_max)
    _, ld = _move_probs(k + 1, pr.k_max)
    lr = dll + log_prior_k(k + 1, pr) - log_prior_k(k, pr) + math.log(k + 1.0)
    lr += (math.lgamma((m + 1) * a) - math.lgamma(m * a) - math.lgamma(a) + (a - 1.0) * math.log(wstar)
           + m * (a - 1.0) * math.log(1.0 - wstar))
    lr += log_prior_component(x, bt, pr) - birth_log_q(x, bt, pr, tune, lib)
    lr += ld - math.log(k + 1.0) - lb
    lr -= math.log(m) + (m - 1.0) * math.log(1.0 - wstar)
    lr += (m - 1.0) * math.log(1.0 - wstar)
    return lr


@njit
def birth_move(rng, pts, grid, pr, tune, lib, st, sc, counts, info):
    """Add one component; ``info`` gets (Move.BIRTH, accepted, log A)."""
    k = st.k[0]
    counts[Move.BIRTH, 0] += 1
    info[0] = float(_ID_BIRTH)
    info[1] = 0
    info[2] = -np.inf
    bt = st.glob[Glob.BETA_T]
    x = sc.row
    _birth_draw(rng, bt, pr, tune, lib, x)
    wstar = rng.beta(1.0, k + 1.0)
    if log_prior_component(x, bt, pr) == -np.inf or not (0.0 < wstar < 1.0):
        rng.random()
        return False
    x[Col.W] = wstar
    for r in range(k):
        for c in range(NCOL):
            sc.comp[r, c] = st.comp[r, c]
        sc.comp[r, Col.W] = st.comp[r, Col.W] * (1.0 - wstar)
    for c in range(NCOL):
        sc.comp[k, c] = x[c]
    for c in range(st.glob.shape[0]):
        sc.glob[c] = st.glob[c]
    sc.glob[Glob.W0] = st.glob[Glob.W0] * (1.0 - wstar)
    ll = full_change(pts, grid, sc, k + 1, pr.likelihood)
    dll = ll - st.glob[Glob.LOGLIK] if pr.likelihood == 1 else 0.0
    lr = birth_log_ratio(dll, x, wstar, k, bt, pr, tune, lib)
    info[2] = lr
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k + 1, pr.likelihood)
        counts[Move.BIRTH, 1] += 1
        info[1] = 1
        return True
    return False


@njit
def death_log_ratio(pts, grid, pr, tune, lib, st, sc, j):
    """log A of removing component j; the (k-1)-component state goes to ``sc``. Returns (log A, its log likelihood)."""
    k = st.k[0]
    bt = st.glob[Glob.BETA_T]
    wstar = st.comp[j, Col.W]
    for r in range(k - 1):
        src = r if r != j else k - 1
        for c in range(NCOL):
            sc.comp[r, c] = st.comp[src, c]
        sc.comp[r, Col.W] = st.comp[src, Col.W] / (1.0 - wstar)
    for c in range(st.glob.shape[0]):
        sc.glob[c] = st.glob[c]
    sc.glob[Glob.W0] = st.glob[Glob.W0] / (1.0 - wstar)
    ll = full_change(pts, grid, sc, k - 1, pr.likelihood)
    dll = ll - st.glob[Glob.LOGLIK] if pr.likelihood == 1 else 0.0
    return -birth_log_ratio(-dll, st.comp[j], wstar, k - 1, bt, pr, tune, lib), ll


@njit
def death_move(rng, pts, grid, pr, tune, lib, st, sc, counts, info):
    """Remove one component chosen uniformly; ``info`` gets (Move.DEATH, accepted, log A)."""
    k = st.k[0]
    counts[Move.DEATH, 0] += 1
    info[0] = float(_ID_DEATH)
    info[1] = 0
    info[2] = -np.inf
    j = rng.integers(0, k)
    lr, ll = death_log_ratio(pts, grid, pr, tune, lib, st, sc, j)
    info[2] = lr
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k - 1, pr.likelihood)
        counts[Move.DEATH, 1] += 1
        info[1] = 1
        return True
    return False


@njit
def birth_death_move(rng, pts, grid, pr, tune, lib, st, sc, counts, info):
    """Birth with probability b_k, else death."""
    k = st.k[0]
    lb, _ = _move_probs(k, pr.k_max)
    if rng.random() < math.exp(lb):
        return birth_move(rng, pts, grid, pr, tune, lib, st, sc, counts, info)
    return death_move(rng, pts, grid, pr, tune, lib, st, sc, counts, info)
