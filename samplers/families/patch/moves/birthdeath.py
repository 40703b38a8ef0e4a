r"""Birth of a component (at a return the junk holds, from a library of EM patches, or from the prior) and death of one.

A birth proposes a row ``x`` and a weight :math:`w^*` jointly from

.. math::

    q(x, w^*) = p_j\, q_j(x)\, \mathrm{Beta}(w^*; 2, b_j) + (1 - p_j)\, q_b(x)\, \mathrm{Beta}(w^*; 1, m),

* the *junk birth* :math:`q_j(x) = \sum_i \pi_i K_j(x \mid x_i)`: a return i drawn in proportion to
  the junk's share of it in the current state, :math:`\pi_i \propto w_0 p_0(x_i) / \sum_l w_l p_l(x_i)`
  (uniform where the likelihood is off), and a small patch about it: the centre normal about
  the return, the yaw normal about facing the sensor, length and height log-normal about two
  lattice cells at its range, log t normal about :math:`\log(\beta_t / \text{t\_shape})`; its weight
  has the mean :math:`b_n / N` (``Tune.bj_n`` returns, :math:`b_j = \max(2, 2N / b_n - 2)`).  A few
  returns the junk holds -- a leg's, a stray reflection's -- are the states between which k
  moves most often, and a birth from the prior or the library rarely lands on them
  (``docs/patch_model.md`` §9);
* :math:`q_b = p_{lib} \frac1{|lib|}\sum_\ell K(x \mid \ell) + (1 - p_{lib})\, p(x)` (K a product of
  normals about a library patch, in log length and log height; p the component prior);

m = k + 1 the weights it takes from (junk included), all of them scaled by :math:`1 - w^*`
(Jacobian :math:`(1 - w^*)^{m - 1}`); a death removes one of the k + 1 components uniformly and
scales the others back, and its reverse birth's :math:`\pi` is the junk's share in the state
without the component.  With the set of components as the state (``docs/patch_model.md`` §7),

.. math::

    \log A_{birth} = \Delta\ell + \log\frac{p(k+1)}{p(k)} + \log(k+1)
        + \log\frac{\mathrm{Dir}_{m+1}}{\mathrm{Dir}_m} + \log p(x) - \log q_b(x)
        + \log\frac{d_{k+1}}{(k+1)\, b_k} - \log q(x, w^*) + \log q_b(x) + (m - 1)\log(1 - w^*),

written with :math:`q_b(x)\,\mathrm{Beta}(w^*; 1, m)` in place of the joint q (the form without the
junk birth); for :math:`\alpha = 1` and :math:`p_j = 0` it is
:math:`\Delta\ell + \log p(k+1)/p(k) + \log p(x)/q_b(x) + \log d_{k+1}/b_k`.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch.layout import NCOL, Col, Glob, Move
from samplers.families.patch.moves.common import (
    accept,
    axial_diff,
    commit_full,
    full_change,
    lbeta_pdf,
    lnorm,
    move_probs,
    von_mises,
)
from samplers.families.patch.prior import centre_heights, log_prior_component, log_prior_k

_SQRT1_2 = 0.7071067811865476
_ID_BIRTH = int(Move.BIRTH)
_ID_DEATH = int(Move.DEATH)


@njit
def _kernel_log(x, lib_row, lib):
    """log K(x | a library row): normals in centre, axial yaw, log length, log height, centre height, tau."""
    lq = lnorm(x[Col.CX] - lib_row[Col.CX], lib.s_pos) + lnorm(x[Col.CY] - lib_row[Col.CY], lib.s_pos)
    lq += lnorm(x[Col.CZ] - lib_row[Col.CZ], lib.s_cz)
    lq += lnorm(axial_diff(x[Col.TH], lib_row[Col.TH]), lib.s_th)
    if x[Col.LEN] <= 0.0 or x[Col.HGT] <= 0.0:
        return -np.inf
    lq += lnorm(math.log(x[Col.LEN] / lib_row[Col.LEN]), lib.s_log) - math.log(x[Col.LEN])
    lq += lnorm(math.log(x[Col.HGT] / lib_row[Col.HGT]), lib.s_log) - math.log(x[Col.HGT])
    lq += lnorm(x[Col.LT] - lib_row[Col.LT], lib.s_lt)
    return lq


@njit
def _junk_share(i, pr, dens, tot):
    """The junk's unnormalised share of return i (1 where the likelihood is off)."""
    return dens[i, 0] / tot[i] if pr.likelihood == 1 else 1.0


@njit
def _return_xyz(pts, i):
    h = pts.r[i] * pts.ceps[i]
    return h * math.cos(pts.phi[i]), h * math.sin(pts.phi[i]), pts.r[i] * math.sin(pts.eps[i]), h


@njit
def _junk_kernel_log(x, pts, i, bt, pr, tune):
    """log K_j(x | return i): the junk birth's small patch about a return."""
    px, py, pz, h = _return_xyz(pts, i)
    lq = lnorm(x[Col.CX] - px, tune.bj_pos) + lnorm(x[Col.CY] - py, tune.bj_pos)
    lq += lnorm(x[Col.CZ] - pz, tune.bj_pos)
    lq += lnorm(axial_diff(x[Col.TH], pts.phi[i] + 0.5 * math.pi), tune.bj_th)
    lq += lnorm(math.log(x[Col.LEN] / (2.0 * h * pr.len_cell)), tune.bj_log) - math.log(x[Col.LEN])
    lq += lnorm(math.log(x[Col.HGT] / (2.0 * h * pr.hgt_cell)), tune.bj_log) - math.log(x[Col.HGT])
    lq += lnorm(x[Col.LT] - math.log(bt / pr.t_shape), tune.bj_lt)
    return lq


@njit
def junk_birth_log_q(x, bt, pr, tune, pts, dens, tot):
    """log q_j(x), the junk birth's density of a row, in the state whose caches are ``dens``, ``tot``."""
    n = pts.phi.shape[0]
    if n == 0 or x[Col.LEN] <= 0.0 or x[Col.HGT] <= 0.0:
        return -np.inf
    # one pass: a running log-sum-exp of share_i K_j(x | i) (each kernel evaluated once)
    tot_share = 0.0
    mx = -np.inf
    s = 0.0
    for i in range(n):
        a = _junk_share(i, pr, dens, tot)
        tot_share += a
        v = _junk_kernel_log(x, pts, i, bt, pr, tune)
        if v == -np.inf or a <= 0.0:
            continue
        if v > mx:
            s = s * math.exp(mx - v) + a
            mx = v
        else:
            s += a * math.exp(v - mx)
    if mx == -np.inf or not tot_share > 0.0:
        return -np.inf
    return mx + math.log(s / tot_share)


@njit
def _junk_beta(n, tune):
    return 2.0, max(2.0, 2.0 * n / tune.bj_n - 2.0)


@njit
def birth_log_q_joint(x, wstar, k, bt, pr, tune, lib, caches):
    """log q(x, w*), the birth's joint density of a row and its weight (docstring of this module);
    ``caches = (pts, dens, tot)``: the returns and the state's density caches."""
    pts, dens, tot = caches
    m = k + 1
    lw = math.log(m) + (m - 1.0) * math.log(1.0 - wstar)  # Beta(w*; 1, m)
    lq = birth_log_q(x, bt, pr, tune, lib) + lw
    pj = tune.p_junk
    if pj <= 0.0:
        return lq
    a, b = _junk_beta(pts.phi.shape[0], tune)
    lj = junk_birth_log_q(x, bt, pr, tune, pts, dens, tot) + lbeta_pdf(wstar, a, b)
    u = math.log(1.0 - pj) + lq
    v = math.log(pj) + lj
    hi = max(u, v)
    if hi == -np.inf:
        return -np.inf
    return hi + math.log(math.exp(u - hi) + math.exp(v - hi))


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
def prior_draw(rng, bt, pr, x):
    """A component row from the component prior (geometry and tau; weight untouched)."""
    b = pr.box
    x[Col.CX] = b[0, 0] + (b[1, 0] - b[0, 0]) * rng.random()
    x[Col.CY] = b[0, 1] + (b[1, 1] - b[0, 1]) * rng.random()
    z_lo, z_hi = centre_heights(math.hypot(x[Col.CX], x[Col.CY]), pr)
    x[Col.CZ] = z_lo + (z_hi - z_lo) * rng.random()
    bearing = math.atan2(x[Col.CY], x[Col.CX])
    # p(theta) ~ exp(kappa cos 2(theta - bearing - pi/2)): 2 theta is von Mises about 2 bearing + pi
    phi2 = von_mises(rng, 2.0 * bearing + math.pi, pr.kappa_vis)
    x[Col.TH] = (0.5 * phi2) % math.pi
    R = math.hypot(x[Col.CX], x[Col.CY])
    x[Col.LEN] = _truncated_lognormal(rng, pr.len_mu, pr.len_sd, R * pr.len_cell, pr.len_max)
    hmax = min(pr.hgt_max, 2.0 * (x[Col.CZ] - pr.z_floor), 2.0 * (pr.z_ceil - x[Col.CZ]))
    x[Col.HGT] = _truncated_lognormal(rng, pr.hgt_mu, pr.hgt_sd, R * pr.hgt_cell, hmax)
    x[Col.LT] = math.log(bt / rng.gamma(pr.t_shape, 1.0))


@njit
def _junk_draw(rng, bt, pr, tune, pts, dens, tot, x):
    """A row from the junk birth's q_j: a return drawn by the junk's share of it, a small patch about it."""
    n = pts.phi.shape[0]
    tot_share = 0.0
    for i in range(n):
        tot_share += _junk_share(i, pr, dens, tot)
    u = rng.random() * tot_share
    i = 0
    c = _junk_share(np.int64(0), pr, dens, tot)  # int64, not a literal: one compiled version
    while c < u and i < n - 1:
        i += 1
        c += _junk_share(i, pr, dens, tot)
    px, py, pz, h = _return_xyz(pts, i)
    x[Col.CX] = px + tune.bj_pos * rng.standard_normal()
    x[Col.CY] = py + tune.bj_pos * rng.standard_normal()
    x[Col.CZ] = pz + tune.bj_pos * rng.standard_normal()
    x[Col.TH] = (pts.phi[i] + 0.5 * math.pi + tune.bj_th * rng.standard_normal()) % math.pi
    x[Col.LEN] = 2.0 * h * pr.len_cell * math.exp(tune.bj_log * rng.standard_normal())
    x[Col.HGT] = 2.0 * h * pr.hgt_cell * math.exp(tune.bj_log * rng.standard_normal())
    x[Col.LT] = math.log(bt / pr.t_shape) + tune.bj_lt * rng.standard_normal()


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
def birth_log_ratio(dll, born, k, bt, pr, tune, lib, caches):
    """log A of the birth of x with weight w* (``born = (x, wstar)``) into a k-component state (whose
    caches are ``caches = (pts, dens, tot)``)."""
    x, wstar = born
    m = k + 1
    a = pr.alpha
    lb, _ = move_probs(k, pr.k_max)
    _, ld = move_probs(k + 1, pr.k_max)
    lr = dll + log_prior_k(k + 1, pr) - log_prior_k(k, pr) + math.log(k + 1.0)
    lr += (math.lgamma((m + 1) * a) - math.lgamma(m * a) - math.lgamma(a) + (a - 1.0) * math.log(wstar)
           + m * (a - 1.0) * math.log(1.0 - wstar))
    lr += log_prior_component(x, bt, pr) - birth_log_q_joint(x, wstar, k, bt, pr, tune, lib, caches)
    lr += ld - math.log(k + 1.0) - lb
    lr += (m - 1.0) * math.log(1.0 - wstar)
    return lr


@njit
def birth_move(rng, prob, tune, lib, st, sc, counts, info):
    """Add one component; ``info`` gets (Move.BIRTH, accepted, log A)."""
    pts, grid, pr = prob
    k = st.k[0]
    counts[Move.BIRTH, 0] += 1
    info[0] = float(_ID_BIRTH)
    info[1] = 0
    info[2] = -np.inf
    bt = st.glob[Glob.BETA_T]
    x = sc.row
    if tune.p_junk > 0.0 and rng.random() < tune.p_junk:
        _junk_draw(rng, bt, pr, tune, pts, st.dens, st.tot, x)
        a, b = _junk_beta(pts.phi.shape[0], tune)
        wstar = rng.beta(a, b)
    else:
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
    lr = birth_log_ratio(dll, (x, wstar), k, bt, pr, tune, lib, (pts, st.dens, st.tot))
    info[2] = lr
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k + 1, pr.likelihood)
        counts[Move.BIRTH, 1] += 1
        info[1] = 1
        return True
    return False


@njit
def death_log_ratio(prob, tune, lib, st, sc, j):
    """log A of removing component j; the (k-1)-component state goes to ``sc``. Returns (log A, its log likelihood)."""
    pts, grid, pr = prob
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
    if ll == -np.inf:
        return -np.inf, ll
    return -birth_log_ratio(-dll, (st.comp[j], wstar), k - 1, bt, pr, tune, lib, (pts, sc.dens, sc.tot)), ll


@njit
def death_move(rng, prob, tune, lib, st, sc, counts, info):
    """Remove one component chosen uniformly; ``info`` gets (Move.DEATH, accepted, log A)."""
    pr = prob.pr
    k = st.k[0]
    counts[Move.DEATH, 0] += 1
    info[0] = float(_ID_DEATH)
    info[1] = 0
    info[2] = -np.inf
    j = rng.integers(0, k)
    lr, ll = death_log_ratio(prob, tune, lib, st, sc, j)
    info[2] = lr
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k - 1, pr.likelihood)
        counts[Move.DEATH, 1] += 1
        info[1] = 1
        return True
    return False


@njit
def birth_death_move(rng, prob, tune, lib, st, sc, counts, info):
    """Birth with probability b_k, else death."""
    pr = prob.pr
    k = st.k[0]
    lb, _ = move_probs(k, pr.k_max)
    if rng.random() < math.exp(lb):
        return birth_move(rng, prob, tune, lib, st, sc, counts, info)
    return death_move(rng, prob, tune, lib, st, sc, counts, info)
