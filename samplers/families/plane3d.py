r"""The plane family for the reversible-jump sampler: compiled moves and sweep.

The model (derivations and the split/merge Jacobian in
``docs/rjmcmc_plane.md``):

* :math:`k \sim p(k)` on ``1..k_max`` (uniform, or truncated Poisson);
* weights :math:`(\pi_0, \pi_1, \dots, \pi_k) \sim \mathrm{Dir}(\alpha)`,
  :math:`\pi_0` the junk's;
* :math:`\mu_j` uniform on a box (the data's bounding box, enlarged);
* :math:`\theta_j \mid \mu_j` the visibility prior (von Mises in :math:`2\theta`);
* :math:`a_j \sim \mathrm{IG}(s_a, \beta_a)` truncated to :math:`a_j \ge a_{crit}`,
  :math:`b_j \sim \mathrm{IG}(s_b, \beta_b)` truncated to :math:`b_j \ge b_{crit}`;
* the thickness (variance along the normal) :math:`t_j`: in the *free*
  family (default) :math:`t_j \sim \mathrm{IG}(s_t, \beta_t)` truncated to
  :math:`t_j \ge t_{crit}`; in the *fixed* family (the paper's)
  :math:`t_j = \gamma a_j`;
* :math:`\beta_a \sim \Gamma(g, h_a)`, :math:`\beta_b \sim \Gamma(g, h_b)`,
  :math:`\beta_t \sim \Gamma(g, h_t)` (free family);
* allocations :math:`z_n \in \{0, 1..k\}`, 0 the junk (a fixed broad Gaussian).

State layout (fixed size, so nothing is allocated per move):

* ``par`` : float64 (k_max + 1, 8), columns ``MX, MY, MZ, TH, A, B, W, T``;
  row 0 is the junk (only ``W`` used), rows ``1..k`` the object components
  (in the fixed family ``T`` is kept equal to ``gamma A``);
* ``z`` : int64 (N,), allocations in ``0..k``;
* ``stats`` : float64 (k_max + 1, 8), per component ``n, sx, sy, sz, sxx, sxy,
  syy, szz`` of the allocated points, moments about the data centre ``c0``
  (always consistent with ``z``);
* ``hyp`` : float64 (3,), ``beta_a, beta_b, beta_t`` (``beta_t`` unused in the fixed family);
* ``k`` : int.

Each move is a compiled function of ``(rng, model arrays, state arrays)``
that proposes into scratch buffers and copies into the state only on
acceptance, so a rejected move leaves the state exactly as it was.  The
Python wrappers (:func:`split_move`, :func:`sweep` ...) copy the state first
and so are pure: ``(rng, state) -> (new state, info)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from bayesdock._jit import njit_exact as njit
from bayesdock._jit import pjit_exact as pjit
from bayesdock._jit import prange
from bayesdock.em import exp_neg_block, junk_params
from bayesdock.priors import PlanePriors
from samplers.families.labelling import log_mean_exp, log_permanent, match

__all__ = [
    "MX", "MY", "MZ", "TH", "A", "B", "W", "T", "NPAR", "N_ALLOC", "NU", "THICKNESS",
    "MOVES", "PlaneModel", "PlaneState", "make_model", "state_from_em", "state_from_prior",
    "split_transform", "merge_transform", "split_move", "merge_move", "birth_move",
    "death_move", "merge_split_move", "junk_move", "junk_birth_log_ratio", "junk_death_log_ratio",
    "library_from_fits", "pointwise_log_lik", "weights_move", "components_move", "hyper_move", "allocation_move",
    "sweep", "run_chain",
    "log_posterior", "log_gammainc_p", "rtrunc_ig", "rvonmises", "split_log_ratio", "merge_log_ratio",
    "make_state", "default_box", "log_k_prior", "DEFAULT_TUNE", "collapsed_split_log_ratio",
    "collapsed_merge_log_ratio", "collapsed_repartition_log_ratio", "collapsed_move", "collapsed_tune",
    "jump_library", "mode_marginals", "with_jump", "jump_log_q", "jump_draw", "mode_jump_log_ratio", "mode_jump_move",
    "JLW",
]

MX, MY, MZ, TH, A, B, W, T = 0, 1, 2, 3, 4, 5, 6, 7
NPAR = 8
#: column of the kept draws (``run_chain(...)["par"]``) holding each row's allocated point count
N_ALLOC = 8
NSTAT = 8
CHUNK = 2048
SUB = 128

#: move ids (rows of the proposed/accepted counts)
MOVES = ("weights", "mean", "yaw", "a", "b", "allocation", "beta_a", "beta_b",
         "split", "merge", "birth", "death", "merge_split", "t", "beta_t", "junk_birth", "junk_death",
         "csplit", "cmerge", "crepartition", "jump")
(M_WEIGHTS, M_MEAN, M_YAW, M_A, M_B, M_ALLOC, M_BETA_A, M_BETA_B, M_SPLIT, M_MERGE, M_BIRTH, M_DEATH,
 M_MERGESPLIT, M_T, M_BETA_T, M_JBIRTH, M_JDEATH, M_CSPLIT, M_CMERGE, M_CREPART, M_JUMP) = range(21)
#: length of a sweep's move record: (move, accepted, log ratio) for split/merge,
#: birth/death, merge-split and junk birth/death; then the collapsed moves (i) and
#: (j): (the last attempt's move, the fraction of attempts accepted, its log ratio); then the
#: mode jump (k): (its move id or -1 when it did not run, the fraction of attempts accepted, the last log ratio)
NINFO = 18
NMOVES = len(MOVES)

# prior constants vector ``pri``
(P_GAMMA, P_ALPHA, P_SA, P_ACRIT, P_SB, P_BCRIT, P_KAPPA, P_G, P_HA, P_HB, P_LOGV, P_LVNORM,
 P_FREE, P_ST, P_TCRIT, P_HT) = range(16)
NPRI = 16
#: the thickness families: "free" (t sampled, its own truncated IG prior with
#: a hierarchical scale beta_t) and "fixed" (the paper's t = gamma a)
THICKNESS = ("fixed", "free")

#: split/merge proposal constants: yaw sd, log-b sd, normal and vertical offset
#: scales (relative to the parent's sd in that direction), weight of the broad
#: (uniform) part of the yaw perturbation, merge-pair proposal floor, a test
#: hook: the factor on the log Jacobian in the split/merge ratio (1 is
#: correct; the tests set 0 as a negative control that must fail), the
#: probability per sweep of the fixed-k merge-split move (g) (off by default:
#: valid, but on the test scenes never accepted, max log ratio -9 in 2e4
#: tries), the log-t sd of the split (free thickness only), and the probability
#: that a split draws u from the data-driven proposal (:func:`_dd_target`); then
#: the numbers of collapsed split/merge attempts (i) and of collapsed re-partitions
#: (j) per sweep (0: off, the default; :func:`collapsed_tune` switches them on)
#: and the probability that (i) and (j) use the vertical map
#: (:func:`_split_map_any`) instead of the horizontal one; last, the number of mode-jump
#: attempts (k) per sweep (0: off, the default; they need a mode library, :func:`jump_library`)
DEFAULT_TUNE = np.array([0.12, 0.25, 0.5, 0.5, 0.2, 0.05, 1.0, 0.0, 0.25, 0.5, 0.0, 0.0, 0.5, 0.0])
(T_SDTH, T_SDB, T_TAUN, T_TAUZ, T_EPSTH, T_QFLOOR, T_JACW, T_MSPROB, T_SDT, T_DD, T_CSM, T_CRP, T_VERT,
 T_JUMP) = range(14)
NTUNE = 14
#: attempts per sweep of (i) and (j) when switched on (docs/rjmcmc_plane.md §14)
COLLAPSED_ATTEMPTS = (4, 2)


def collapsed_tune(tune=None) -> np.ndarray:
    """A copy of ``tune`` (default :data:`DEFAULT_TUNE`) with the collapsed moves (i) and (j) on.

    They are off by default: under the default priors they take the chains to pieces of
    single scan rings (p(k) towards k_max on ring-scanned scenes; docs/rjmcmc_plane.md §14),
    and each attempt costs an O(NK) pass over the points.
    """
    t = np.array(DEFAULT_TUNE if tune is None else tune, dtype=float)
    t[T_CSM], t[T_CRP] = COLLAPSED_ATTEMPTS
    return t
#: length of the split's u vector (u[7] is used by the free family only)
NU = 8

_PI = math.pi
_HALF_LOG_2PI = 0.9189385332046727
_NEG_INF = -np.inf


# ----------------------------------------------------------------------------
# special functions and samplers (compiled)
# ----------------------------------------------------------------------------


@njit
def log_gammainc_p(s, x):
    """Log of the regularised lower incomplete gamma ``P(s, x)`` (s > 0, x >= 0)."""
    if x <= 0.0:
        return -np.inf
    if x < s + 1.0:
        ap = s
        term = 1.0 / s
        tot = term
        for _ in range(2000):
            ap += 1.0
            term *= x / ap
            tot += term
            if abs(term) < abs(tot) * 1e-16:
                break
        return math.log(tot) - x + s * math.log(x) - math.lgamma(s)
    # continued fraction for Q (modified Lentz)
    tiny = 1e-300
    bb = x + 1.0 - s
    c = 1.0 / tiny
    d = 1.0 / bb
    h = d
    for i in range(1, 2000):
        an = -i * (i - s)
        bb += 2.0
        d = an * d + bb
        if abs(d) < tiny:
            d = tiny
        c = bb + an / c
        if abs(c) < tiny:
            c = tiny
        d = 1.0 / d
        de = d * c
        h *= de
        if abs(de - 1.0) < 1e-16:
            break
    log_q = math.log(h) - x + s * math.log(x) - math.lgamma(s)
    return math.log1p(-math.exp(log_q))


@njit
def _log_tig(x, shape, scale, crit):
    """Log density of IG(shape, scale) truncated to ``x >= crit``."""
    if not (x >= crit):
        return -np.inf
    return (shape * math.log(scale) - math.lgamma(shape) - (shape + 1.0) * math.log(x) - scale / x
            - log_gammainc_p(shape, scale / crit))


@njit
def rtrunc_ig(rng, shape, scale, crit):
    """Exact draw from IG(shape, scale) truncated to ``>= crit``.

    Samples ``y = 1/x ~ Gamma(shape, rate=scale)`` on ``(0, 1/crit]``:
    power-law proposal when ``scale/crit <= 1``; otherwise plain rejection
    from the gamma, falling back to an exponential envelope tangent at the
    bound (exact for a log-concave density, ``shape >= 1``) when the bound cuts
    off most of the mass.  Each branch is an exact sampler of the same target,
    so switching between them after failures keeps the draw exact.
    """
    c = 1.0 / crit
    m = shape
    r = scale
    if r * c <= 1.0:
        for _ in range(1000000):
            v = rng.random()
            if v <= 0.0:
                continue
            y = c * v ** (1.0 / m)
            if rng.random() <= math.exp(-r * y):
                return 1.0 / y
        return crit
    for _ in range(16):
        y = rng.gamma(m, 1.0 / r)
        if 0.0 < y <= c:
            return 1.0 / y
    lam = (m - 1.0) / c - r
    if m >= 1.0 and lam > 0.0:
        e = -math.expm1(-lam * c)
        for _ in range(1000000):
            t = -math.log1p(-rng.random() * e) / lam
            y = c - t
            if y <= 0.0:
                continue
            la = (m - 1.0) * (math.log1p(-t / c) + t / c)
            if math.log(rng.random()) <= la:
                return 1.0 / y
        return crit
    for _ in range(1000000):
        y = rng.gamma(m, 1.0 / r)
        if 0.0 < y <= c:
            return 1.0 / y
    return crit


@njit
def rvonmises(rng, mu, kappa):
    """Von Mises draw on the circle (NumPy's algorithm), returned in ``[0, 2 pi)``."""
    if kappa < 1e-8:
        return 2.0 * _PI * rng.random()
    if kappa > 1e6:
        res = mu + rng.standard_normal() / math.sqrt(kappa)
    else:
        if kappa < 1e-5:
            s = 1.0 / kappa + kappa
        else:
            rr = 1.0 + math.sqrt(1.0 + 4.0 * kappa * kappa)
            rho = (rr - math.sqrt(2.0 * rr)) / (2.0 * kappa)
            s = (1.0 + rho * rho) / (2.0 * rho)
        wv = 0.0
        for _ in range(1000000):
            uu = rng.random()
            zz = math.cos(_PI * uu)
            wv = (1.0 + s * zz) / (s + zz)
            y = kappa * (s - wv)
            v = rng.random()
            if (y * (2.0 - y) - v >= 0.0) or (math.log(y / v) + 1.0 - y >= 0.0):
                break
        wv = min(1.0, max(-1.0, wv))
        res = math.acos(wv)
        if rng.random() < 0.5:
            res = -res
        res += mu
    res = res - 2.0 * _PI * math.floor(res / (2.0 * _PI))
    if res >= 2.0 * _PI or res < 0.0:
        res = 0.0
    return res


@njit
def _wrap_pi(t):
    t = t - _PI * math.floor(t / _PI)
    if t >= _PI or t < 0.0:
        t = 0.0
    return t


@njit
def _wrap_half(t):
    """Map to ``[-pi/2, pi/2)``."""
    return _wrap_pi(t + 0.5 * _PI) - 0.5 * _PI


@njit
def _log_vis(th, mx, my, kappa, lnorm):
    if kappa == 0.0:
        return -lnorm
    phi = math.atan2(my, mx) + 0.5 * _PI
    return kappa * math.cos(2.0 * (th - phi)) - lnorm


@njit
def _log_comp_prior(p, hyp, pri):
    """Log prior of one component's (mu, theta, a, b[, t]) given the hyperparameters."""
    if p[A] < pri[P_ACRIT] or p[B] < pri[P_BCRIT]:
        return -np.inf
    lp = (-pri[P_LOGV] + _log_vis(p[TH], p[MX], p[MY], pri[P_KAPPA], pri[P_LVNORM])
          + _log_tig(p[A], pri[P_SA], hyp[0], pri[P_ACRIT])
          + _log_tig(p[B], pri[P_SB], hyp[1], pri[P_BCRIT]))
    if pri[P_FREE] != 0.0:
        if not p[T] >= pri[P_TCRIT]:
            return -np.inf
        lp += _log_tig(p[T], pri[P_ST], hyp[2], pri[P_TCRIT])
    return lp


@njit
def _tie_thickness(p, pri):
    """Fixed family: the thickness follows a (``t = gamma a``); free: nothing."""
    if pri[P_FREE] == 0.0:
        p[T] = pri[P_GAMMA] * p[A]


@njit
def _log_norm(a, t, b):
    """Log normalising constant of N(0, diag(a, t, b))."""
    return -0.5 * (3.0 * 1.8378770664093453 + math.log(a) + math.log(t) + math.log(b))


@njit
def _pointwise_kernel(xs, ys, zs, lj, par, out):
    """``out[s, i]`` = log of the mixture density of point i under draw ``par[s]`` (rows beyond the
    draw's k are NaN)."""
    noarg = np.empty(0, dtype=np.int64)
    for s in range(par.shape[0]):
        k = 0
        while k + 1 < par.shape[1] and not math.isnan(par[s, k + 1, MX]):
            k += 1
        _mix_points(xs, ys, zs, lj, k, par[s], noarg, out[s])


def pointwise_log_lik(model: "PlaneModel", draws) -> np.ndarray:
    """Log density of every point under each kept draw: the terms of the sampler's log likelihood.

    Parameters
    ----------
    model : PlaneModel
    draws : ndarray of shape (S, k_max + 1, >= NPAR)
        Kept draws as :class:`samplers.posterior.PlanePosterior` holds them
        (row 0 the junk, rows beyond k NaN).

    Returns
    -------
    ndarray of shape (S, N)
        ``log(pi_0 p_junk(x_i) + sum_j w_j N(x_i | mu_j, Sigma_j))``; each row
        sums to the log likelihood the sampler recorded for that sweep.
    """
    par = np.ascontiguousarray(np.asarray(draws, dtype=np.float64)[:, :, :NPAR])
    out = np.empty((par.shape[0], model.n))
    if model.n:
        _pointwise_kernel(model.xs, model.ys, model.zs, model.lj, par, out)
    return out


@njit
def _in_box(mx, my, mz, box):
    return (box[0, 0] <= mx <= box[1, 0]) and (box[0, 1] <= my <= box[1, 1]) and (box[0, 2] <= mz <= box[1, 2])


@njit
def _children_ok(c1, c2, pri, box):
    """Both children of a split inside the prior's support (size floors, the means' box)."""
    if c1[A] < pri[P_ACRIT] or c2[A] < pri[P_ACRIT] or c1[B] < pri[P_BCRIT] or c2[B] < pri[P_BCRIT]:
        return False
    if pri[P_FREE] != 0.0 and (c1[T] < pri[P_TCRIT] or c2[T] < pri[P_TCRIT]):
        return False
    return _in_box(c1[MX], c1[MY], c1[MZ], box) and _in_box(c2[MX], c2[MY], c2[MZ], box)


@njit
def _logf(x, y, zz, p):
    """Log density of a point under component row ``p`` (variances a along d, t along n, b along z)."""
    c = math.cos(p[TH])
    s = math.sin(p[TH])
    ux = x - p[MX]
    uy = y - p[MY]
    uz = zz - p[MZ]
    ud = c * ux + s * uy
    un = c * uy - s * ux
    return _log_norm(p[A], p[T], p[B]) - 0.5 * (ud * ud / p[A] + un * un / p[T] + uz * uz / p[B])


@njit
def _bk(k, kmax):
    if kmax <= 1 or k >= kmax:
        return 0.0
    if k <= 1:
        return 1.0
    return 0.5


@njit
def _dk(k, kmax):
    if kmax <= 1 or k <= 1:
        return 0.0
    if k >= kmax:
        return 1.0
    return 0.5


# ----------------------------------------------------------------------------
# allocation pass (the O(NK) step; parallel over fixed chunks)
# ----------------------------------------------------------------------------


@njit
def _add_stats(row, px, py, pz, sg):
    """Add (sg = 1) or remove (sg = -1) one point's sufficient statistics to a ``stats`` row."""
    row[0] += sg
    row[1] += sg * px
    row[2] += sg * py
    row[3] += sg * pz
    row[4] += sg * px * px
    row[5] += sg * px * py
    row[6] += sg * py * py
    row[7] += sg * pz * pz


@njit
def _comp_consts(k, par):
    """Per-component constants of the density passes: means (k+1, 3), cos/sin of the yaw,
    inverse variances and log(w) + log normaliser (row 0: the junk's log weight)."""
    k1 = k + 1
    mu = np.empty((k1, 3))
    cs = np.empty(k1)
    sn = np.empty(k1)
    ia = np.empty(k1)
    it = np.empty(k1)
    ib = np.empty(k1)
    logc = np.empty(k1)
    logc[0] = math.log(par[0, W])
    for j in range(1, k1):
        mu[j, 0] = par[j, MX]
        mu[j, 1] = par[j, MY]
        mu[j, 2] = par[j, MZ]
        cs[j] = math.cos(par[j, TH])
        sn[j] = math.sin(par[j, TH])
        ia[j] = 1.0 / par[j, A]
        it[j] = 1.0 / par[j, T]
        ib[j] = 1.0 / par[j, B]
        logc[j] = math.log(par[j, W]) + _log_norm(par[j, A], par[j, T], par[j, B])
    return mu, cs, sn, ia, it, ib, logc


@njit
def _block_logdens(xs, ys, zs, lj, s0, m, mu, cs, sn, ia, it, ib, logc, flat, mx, amax):
    """``flat[j m + i] = log w_j f_j(x_{s0+i})`` minus the row maximum ``mx[i]``, for the ``m``
    points from ``s0`` (junk j = 0); the most probable component into ``amax[s0 + i]`` when
    ``amax`` is not empty."""
    k1 = logc.shape[0]
    track = amax.shape[0] > 0
    for i in range(m):
        v = logc[0] + lj[s0 + i]
        flat[i] = v
        mx[i] = v
        if track:
            amax[s0 + i] = 0
    for j in range(1, k1):
        mxj = mu[j, 0]
        myj = mu[j, 1]
        mzj = mu[j, 2]
        c0 = cs[j]
        s1 = sn[j]
        iaj = ia[j]
        itj = it[j]
        ibj = ib[j]
        lcj = logc[j]
        for i in range(m):
            ux = xs[s0 + i] - mxj
            uy = ys[s0 + i] - myj
            uz = zs[s0 + i] - mzj
            ud = c0 * ux + s1 * uy
            un = c0 * uy - s1 * ux
            v = lcj - 0.5 * (ud * ud * iaj + un * un * itj + uz * uz * ibj)
            flat[j * m + i] = v
            if v > mx[i]:
                mx[i] = v
                if track:
                    amax[s0 + i] = j
    for j in range(k1):
        for i in range(m):
            flat[j * m + i] -= mx[i]


@njit
def _alloc_chunk(ch, xs, ys, zs, xc, yc, zc, lj, U, mu, cs, sn, ia, it, ib, logc, z, cstats, cll):
    """Allocations of one fixed block of points (its partial sums to ``cstats[ch]``)."""
    n = xs.shape[0]
    k1 = logc.shape[0]
    lo = ch * 2048
    hi = min(n, lo + 2048)
    acc = np.zeros((k1, 8))
    flat = np.empty(k1 * SUB)
    ibuf = np.empty(k1 * SUB, dtype=np.int64)
    mx = np.empty(SUB)
    noarg = np.empty(0, dtype=np.int64)
    llc = 0.0
    for s0 in range(lo, hi, SUB):
        m = min(SUB, hi - s0)
        _block_logdens(xs, ys, zs, lj, s0, m, mu, cs, sn, ia, it, ib, logc, flat, mx, noarg)
        exp_neg_block(flat, ibuf, k1 * m)
        for i in range(m):
            tot = 0.0
            for j in range(k1):
                tot += flat[j * m + i]
            llc += mx[i] + math.log(tot)
            u = U[s0 + i] * tot
            sel = k1 - 1
            cum = 0.0
            for j in range(k1):
                cum += flat[j * m + i]
                if u < cum:
                    sel = j
                    break
            z[s0 + i] = sel
            px = xc[s0 + i]
            py = yc[s0 + i]
            pz = zc[s0 + i]
            _add_stats(acc[sel], px, py, pz, 1.0)
    for j in range(k1):
        for q in range(8):
            cstats[ch, j, q] = acc[j, q]
    cll[ch] = llc


@pjit
def _alloc_kernel(xs, ys, zs, xc, yc, zc, lj, U, mu, cs, sn, ia, it, ib, logc, z, cstats, cll):
    """All chunks in parallel (results independent of the thread count)."""
    for ch in prange(cll.shape[0]):
        _alloc_chunk(ch, xs, ys, zs, xc, yc, zc, lj, U, mu, cs, sn, ia, it, ib, logc, z, cstats, cll)


@njit
def _alloc_pass(rng, xs, ys, zs, xc, yc, zc, lj, z, k, par, stats, pri, U, cstats, cll, comp):
    """Gibbs update of all allocations; refreshes ``stats``; returns the log likelihood.

    ``U`` (N,), ``cstats`` (n_chunks, k_max + 1, 8), ``cll`` (n_chunks,) and
    ``comp`` (k_max + 1, 8) are scratch.  The uniforms are drawn serially
    first, so the result does not depend on the number of threads.
    """
    n = xs.shape[0]
    for i in range(n):
        U[i] = rng.random()
    k1 = k + 1
    mu, cs, sn, ia, it, ib, logc = _comp_consts(k, par)
    nch = cll.shape[0]
    if n == 0:
        stats[:, :] = 0.0
        return 0.0
    if nch == 1:  # no thread launch for small data
        _alloc_chunk(0, xs, ys, zs, xc, yc, zc, lj, U, mu, cs, sn, ia, it, ib, logc, z, cstats, cll)
    else:
        _alloc_kernel(xs, ys, zs, xc, yc, zc, lj, U, mu, cs, sn, ia, it, ib, logc, z, cstats, cll)
    stats[:, :] = 0.0
    ll = 0.0
    for ch in range(nch):
        ll += cll[ch]
        for j in range(k1):
            for q in range(8):
                stats[j, q] += cstats[ch, j, q]
    return ll


# ----------------------------------------------------------------------------
# fixed-dimension moves
# ----------------------------------------------------------------------------


@njit
def _gibbs_weights(rng, k, par, stats, pri):
    """(a) weights | allocations ~ Dirichlet(alpha + n_j), j = 0..k."""
    alpha = pri[P_ALPHA]
    tot = 0.0
    for j in range(k + 1):
        g = rng.gamma(alpha + stats[j, 0], 1.0)
        par[j, W] = g
        tot += g
    for j in range(k + 1):
        # a floor keeps log w finite when a tiny-alpha gamma underflows
        par[j, W] = max(par[j, W] / tot, 1e-300)


@njit
def _scatter(st, mx, my, mz, c0):
    """Scatter of the allocated points about ``mu``: (sxx, sxy, syy, szz)."""
    n = st[0]
    dx = mx - c0[0]
    dy = my - c0[1]
    dz = mz - c0[2]
    sxx = max(st[4] - 2.0 * dx * st[1] + n * dx * dx, 0.0)
    sxy = st[5] - dx * st[2] - dy * st[1] + n * dx * dy
    syy = max(st[6] - 2.0 * dy * st[2] + n * dy * dy, 0.0)
    szz = max(st[7] - 2.0 * dz * st[3] + n * dz * dz, 0.0)
    return sxx, sxy, syy, szz


@njit
def _update_components(rng, k, par, stats, hyp, pri, box, c0, counts):
    """(b) per component: mean (independence MH), yaw, a, b and (free family) t (exact Gibbs)."""
    gamma = pri[P_GAMMA]
    g1 = 1.0 / gamma - 1.0
    kappa = pri[P_KAPPA]
    free = pri[P_FREE] != 0.0
    for j in range(1, k + 1):
        st = stats[j]
        n = st[0]
        th = par[j, TH]
        a = par[j, A]
        b = par[j, B]
        t = par[j, T]
        # --- mean: propose from N(xbar, Sigma/n) (or the box if empty); accept
        # for the box and the visibility prior (the likelihood cancels)
        if n > 0.0:
            c = math.cos(th)
            s = math.sin(th)
            e1 = rng.standard_normal() * math.sqrt(a / n)
            e2 = rng.standard_normal() * math.sqrt(t / n)
            e3 = rng.standard_normal() * math.sqrt(b / n)
            nx = c0[0] + st[1] / n + c * e1 - s * e2
            ny = c0[1] + st[2] / n + s * e1 + c * e2
            nz = c0[2] + st[3] / n + e3
        else:
            nx = box[0, 0] + (box[1, 0] - box[0, 0]) * rng.random()
            ny = box[0, 1] + (box[1, 1] - box[0, 1]) * rng.random()
            nz = box[0, 2] + (box[1, 2] - box[0, 2]) * rng.random()
        counts[M_MEAN, 0] += 1
        if _in_box(nx, ny, nz, box):
            lr = 0.0
            if kappa > 0.0:
                lr = (_log_vis(th, nx, ny, kappa, 0.0) - _log_vis(th, par[j, MX], par[j, MY], kappa, 0.0))
            if lr >= 0.0 or math.log(rng.random()) < lr:
                par[j, MX] = nx
                par[j, MY] = ny
                par[j, MZ] = nz
                counts[M_MEAN, 1] += 1
        sxx, sxy, syy, szz = _scatter(st, par[j, MX], par[j, MY], par[j, MZ], c0)
        # --- yaw: 2 theta | rest ~ von Mises (data phasor + visibility phasor);
        # the coefficient (1/t - 1/a)/2 is g1/(2a) in the fixed family
        cc = 0.5 * (1.0 / t - 1.0 / a)
        px = cc * 0.5 * (sxx - syy)
        py = cc * sxy
        if kappa > 0.0:
            phi = math.atan2(par[j, MY], par[j, MX]) + 0.5 * _PI
            px += kappa * math.cos(2.0 * phi)
            py += kappa * math.sin(2.0 * phi)
        psi = rvonmises(rng, math.atan2(py, px), math.sqrt(px * px + py * py))
        th = _wrap_pi(0.5 * psi)
        par[j, TH] = th
        counts[M_YAW, 0] += 1
        counts[M_YAW, 1] += 1
        # --- sizes: truncated inverse gammas
        c = math.cos(th)
        s = math.sin(th)
        nsn = max(sxx * s * s - 2.0 * sxy * s * c + syy * c * c, 0.0)
        if free:
            # a | . ~ IG(s_a + n/2, beta_a + S_dd/2), t | . ~ IG(s_t + n/2, beta_t + S_nn/2)
            sdd = max(sxx + syy - nsn, 0.0)
            par[j, A] = rtrunc_ig(rng, pri[P_SA] + 0.5 * n, hyp[0] + 0.5 * sdd, pri[P_ACRIT])
            par[j, T] = rtrunc_ig(rng, pri[P_ST] + 0.5 * n, hyp[2] + 0.5 * nsn, pri[P_TCRIT])
            counts[M_T, 0] += 1
            counts[M_T, 1] += 1
        else:
            # |Sigma| = gamma a^2 b: a | . ~ IG(s_a + n, beta_a + (S_dd + S_nn/gamma)/2)
            srho = sxx + syy + g1 * nsn
            par[j, A] = rtrunc_ig(rng, pri[P_SA] + n, hyp[0] + 0.5 * srho, pri[P_ACRIT])
            par[j, T] = gamma * par[j, A]
        par[j, B] = rtrunc_ig(rng, pri[P_SB] + 0.5 * n, hyp[1] + 0.5 * szz, pri[P_BCRIT])
        counts[M_A, 0] += 1
        counts[M_A, 1] += 1
        counts[M_B, 0] += 1
        counts[M_B, 1] += 1


@njit
def _log_gamma_pdf(x, shape, rate):
    return shape * math.log(rate) - math.lgamma(shape) + (shape - 1.0) * math.log(x) - rate * x


@njit
def _update_hyper(rng, k, par, hyp, pri, counts):
    """(d) beta_a, beta_b (and beta_t in the free family): independence MH.

    Target: ``beta^(g + k s - 1) exp(-(h + sum 1/a_j) beta) / P(s, beta/crit)^k``
    (the Gamma hyperprior times k truncated IG priors).  Proposal: an equal
    mixture of the untruncated Gamma conditional (exact when the truncation
    is negligible) and the hyperprior Gamma(g, h) (which reaches the small-beta
    tail, where the truncation makes the a's nearly independent of beta and
    the conditional proposal alone mixes very slowly).
    """
    g = pri[P_G]
    nq = 3 if pri[P_FREE] != 0.0 else 2
    for q in range(nq):
        if q == 0:
            col, sh, crit, h, mid = A, pri[P_SA], pri[P_ACRIT], pri[P_HA], M_BETA_A
        elif q == 1:
            col, sh, crit, h, mid = B, pri[P_SB], pri[P_BCRIT], pri[P_HB], M_BETA_B
        else:
            col, sh, crit, h, mid = T, pri[P_ST], pri[P_TCRIT], pri[P_HT], M_BETA_T
        si = 0.0
        for j in range(1, k + 1):
            si += 1.0 / par[j, col]
        shc = g + k * sh
        rc = h + si
        if rng.random() < 0.5:
            prop = rng.gamma(shc, 1.0 / rc)
        else:
            prop = rng.gamma(g, 1.0 / h)
        counts[mid, 0] += 1
        if not (prop > 0.0):
            continue
        old = hyp[q]
        lt_new = (shc - 1.0) * math.log(prop) - rc * prop - k * log_gammainc_p(sh, prop / crit)
        lt_old = (shc - 1.0) * math.log(old) - rc * old - k * log_gammainc_p(sh, old / crit)
        q1n = _log_gamma_pdf(prop, shc, rc)
        q2n = _log_gamma_pdf(prop, g, h)
        q1o = _log_gamma_pdf(old, shc, rc)
        q2o = _log_gamma_pdf(old, g, h)
        lq_new = max(q1n, q2n) + math.log1p(math.exp(-abs(q1n - q2n)))
        lq_old = max(q1o, q2o) + math.log1p(math.exp(-abs(q1o - q2o)))
        lr = lt_new - lt_old + lq_old - lq_new
        if lr >= 0.0 or math.log(rng.random()) < lr:
            hyp[q] = prop
            counts[mid, 1] += 1


# ----------------------------------------------------------------------------
# split / merge
# ----------------------------------------------------------------------------


@njit
def _split_logjac_any(p, u, pri, tune, vert):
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
def _split_map_any(p, u, pri, tune, c1, c2, vert):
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
    if abs(2.0 * sdth * u6) >= 0.5 * _PI:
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
    c1[TH] = _wrap_pi(th - sdth * u6)
    c2[TH] = _wrap_pi(th + sdth * u6)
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
def _merge_map_any(c1, c2, pri, tune, p, u, vert):
    """Inverse of :func:`_split_map_any` for an *ordered* pair.

    Returns False if the pair is in the wrong order (the moment-matched offset,
    along the merged yaw's d or along z, is not positive): the caller swaps it.
    """
    qm = B if vert else A
    qg = A if vert else B
    w1 = c1[W]
    w2 = c2[W]
    w = w1 + w2
    dl = _wrap_half(c2[TH] - c1[TH])
    th = _wrap_pi(c1[TH] + 0.5 * dl)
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
def _split_logjac(p, u, pri, tune):
    """log |J| of the horizontal split map (docs/rjmcmc_plane.md §3, §10)."""
    return _split_logjac_any(p, u, pri, tune, 0)


@njit
def _split_map(p, u, pri, tune, c1, c2):
    """The horizontal split map (§3); see :func:`_split_map_any`."""
    return _split_map_any(p, u, pri, tune, c1, c2, 0)


@njit
def _merge_map(c1, c2, pri, tune, p, u):
    """Inverse of :func:`_split_map` for an ordered pair; see :func:`_merge_map_any`."""
    return _merge_map_any(c1, c2, pri, tune, p, u, 0)


@njit
def _log_q_u(u, pri, tune):
    """Log proposal density of the split's u (u[7] enters in the free family only)."""
    u1, u2, u3 = u[0], u[1], u[2]
    lq = math.log(6.0 * u1 * (1.0 - u1)) + math.log(6.0 * u2 * (1.0 - u2))  # Be(2,2), Be(2,2); Be(1,1)=1
    lq += -0.5 * u[3] * u[3] - _HALF_LOG_2PI - 0.5 * u[4] * u[4] - _HALF_LOG_2PI
    lq += -0.5 * u[6] * u[6] - _HALF_LOG_2PI
    if pri[P_FREE] != 0.0:
        lq += -0.5 * u[7] * u[7] - _HALF_LOG_2PI
    eps = tune[T_EPSTH]
    sd = tune[T_SDTH]
    dens = (1.0 - eps) * math.exp(-0.5 * u[5] * u[5] - _HALF_LOG_2PI)
    if abs(u[5]) < _PI / (4.0 * sd):
        dens += eps * 2.0 * sd / _PI
    if u3 <= 0.0 or u3 >= 1.0:
        return -np.inf
    return lq + math.log(dens)


@njit
def _draw_u(rng, tune, u):
    u[0] = rng.beta(2.0, 2.0)
    u[1] = rng.beta(2.0, 2.0)
    u[2] = rng.random()
    u[3] = rng.standard_normal()
    u[4] = rng.standard_normal()
    if rng.random() < tune[T_EPSTH]:
        lim = _PI / (4.0 * tune[T_SDTH])
        u[5] = lim * (2.0 * rng.random() - 1.0)
    else:
        u[5] = rng.standard_normal()
    u[6] = rng.standard_normal()
    u[7] = rng.standard_normal()  # ignored by the fixed family


#: fewest points of a parent (each half at least 3) for the data-driven split proposal
DD_MIN_POINTS = 8
#: EM iterations of the data-driven proposal's two children, from the median cut (collapsed moves)
DD_EM_ITERS = 3


@njit
def _beta_logpdf(x, a, b):
    if not (0.0 < x < 1.0):
        return -np.inf
    return ((a - 1.0) * math.log(x) + (b - 1.0) * math.log1p(-x)
            + math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b))


@njit
def _dd_target(xs, ys, zs, idx, m, p, pri, tune, ustar, usd, vert=0, em_iters=0):
    """The data-driven split proposal's centre ``ustar`` and scales ``usd`` (NU,).

    From the parent's ``m`` points ``idx[:m]`` (ascending order) alone: they
    are cut at the median of their projections on the parent's direction d,
    ``em_iters`` EM iterations of two plane components refine the halves
    (soft counts; the collapsed moves use ``DD_EM_ITERS``, (e) and (g) none);
    each half's count, mean, scatter and principal yaw give the u that maps
    the parent to children placed on the halves (inverting the split map's
    definitions, docs/rjmcmc_plane.md §11), and the scales are those of the
    halves' posterior (1.5 x the Laplace sds; Beta concentrations for u1..u3).
    A deterministic function of (parent, point set), so the reverse merge
    evaluates the same density.  Returns False when not available
    (fewer than ``DD_MIN_POINTS`` points or a half with fewer than 3).
    ``vert = 1``: the target of the vertical map (:func:`_split_map_any`): the
    cut is at the median height and u* inverts that map's definitions.
    """
    if m < DD_MIN_POINTS:
        return False
    c = math.cos(p[TH])
    s = math.sin(p[TH])
    proj = np.empty(m)
    for q in range(m):
        i = idx[q]
        proj[q] = (zs[i] - p[MZ]) if vert else (c * (xs[i] - p[MX]) + s * (ys[i] - p[MY]))
    med = np.median(proj)
    acc = np.zeros((2, 10))  # n, sx, sy, sz, sxx, sxy, syy, szz (about the parent mean)
    for q in range(m):
        i = idx[q]
        h = 0 if proj[q] < med else 1
        dx = xs[i] - p[MX]
        dy = ys[i] - p[MY]
        dz = zs[i] - p[MZ]
        _add_stats(acc[h], dx, dy, dz, 1.0)
    if acc[0, 0] < 3.0 or acc[1, 0] < 3.0:
        return False
    free = pri[P_FREE] != 0.0
    # a few EM iterations of two plane components from the cut, so that u* sits near the
    # children the posterior prefers (the cut between two rings, not through one)
    row = np.empty((2, NPAR))
    for _ in range(em_iters):
        for h in range(2):
            n = acc[h, 0]
            mx = acc[h, 1] / n
            my = acc[h, 2] / n
            mz = acc[h, 3] / n
            sxx = max(acc[h, 4] / n - mx * mx, 0.0)
            sxy = acc[h, 5] / n - mx * my
            syy = max(acc[h, 6] / n - my * my, 0.0)
            th = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
            ch = math.cos(th)
            sh = math.sin(th)
            snn = max(sxx * sh * sh - 2.0 * sxy * sh * ch + syy * ch * ch, 0.0)
            row[h, MX] = mx
            row[h, MY] = my
            row[h, MZ] = mz
            row[h, TH] = th
            row[h, A] = max(sxx + syy - snn, pri[P_ACRIT])
            row[h, T] = max(snn, pri[P_TCRIT] if free else 1e-8)
            row[h, B] = max(acc[h, 7] / n - mz * mz, pri[P_BCRIT])
            row[h, W] = n / m
        acc[:, :] = 0.0
        for q in range(m):
            i = idx[q]
            dx = xs[i] - p[MX]
            dy = ys[i] - p[MY]
            dz = zs[i] - p[MZ]
            l0 = math.log(row[0, W]) + _logf(dx, dy, dz, row[0])
            l1 = math.log(row[1, W]) + _logf(dx, dy, dz, row[1])
            r1 = 1.0 / (1.0 + math.exp(min(l0 - l1, 700.0)))
            _add_stats(acc[0], dx, dy, dz, 1.0 - r1)
            _add_stats(acc[1], dx, dy, dz, r1)
        if acc[0, 0] < 3.0 or acc[1, 0] < 3.0:
            return False
    n0 = acc[0, 0]
    n1 = acc[1, 0]
    mean = np.empty((2, 3))
    ah = np.empty(2)
    th_ = np.empty(2)
    bh = np.empty(2)
    tt = np.empty(2)
    for h in range(2):
        n = acc[h, 0]
        mx = acc[h, 1] / n
        my = acc[h, 2] / n
        mz = acc[h, 3] / n
        mean[h, 0] = mx
        mean[h, 1] = my
        mean[h, 2] = mz
        sxx = max(acc[h, 4] / n - mx * mx, 0.0)
        sxy = acc[h, 5] / n - mx * my
        syy = max(acc[h, 6] / n - my * my, 0.0)
        szz = max(acc[h, 7] / n - mz * mz, 0.0)
        th_[h] = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
        snn = max(sxx * s * s - 2.0 * sxy * s * c + syy * c * c, 0.0)
        ah[h] = max(sxx + syy - snn, pri[P_ACRIT])
        tt[h] = max(snn, pri[P_TCRIT] if free else 1e-12)
        bh[h] = max(szz, pri[P_BCRIT])
    r1 = math.sqrt(n1 / n0)
    r2 = math.sqrt(n0 / n1)
    dx = (mean[1, 0] - mean[0, 0]) / (r1 + r2)
    dy = (mean[1, 1] - mean[0, 1]) / (r1 + r2)
    dz = (mean[1, 2] - mean[0, 2]) / (r1 + r2)
    td = c * dx + s * dy
    tn = -s * dx + c * dy
    nmin = min(n0, n1)
    ntot = n0 + n1
    ustar[0] = min(max(n0 / ntot, 0.02), 0.98)
    ustar[3] = tn / (tune[T_TAUN] * math.sqrt(p[T]))
    if vert:  # moment-matched along z, the along-d offset and a's ratio free
        ustar[1] = min(max(dz / math.sqrt(p[B]), 0.02), 0.98)
        ustar[2] = min(max(n0 * bh[0] / (n0 * bh[0] + n1 * bh[1]), 0.02), 0.98)
        ustar[4] = td / (tune[T_TAUZ] * math.sqrt(p[A]))
        ustar[6] = math.log(ah[0] / ah[1]) / (2.0 * tune[T_SDB])
    else:
        ustar[1] = min(max(td / math.sqrt(p[A]), 0.02), 0.98)
        ustar[2] = min(max(n0 * ah[0] / (n0 * ah[0] + n1 * ah[1]), 0.02), 0.98)
        ustar[4] = dz / (tune[T_TAUZ] * math.sqrt(p[B]))
        ustar[6] = math.log(bh[0] / bh[1]) / (2.0 * tune[T_SDB])
    dl = _wrap_half(th_[1] - th_[0])
    ustar[5] = dl / (2.0 * tune[T_SDTH])
    ustar[7] = math.log(tt[0] / tt[1]) / (2.0 * tune[T_SDT]) if free else 0.0
    kap = min(max(0.25 * ntot, 10.0), 400.0)
    usd[0] = kap
    usd[1] = kap
    usd[2] = kap
    usd[3] = 1.5 / (tune[T_TAUN] * math.sqrt(nmin))
    usd[4] = 1.5 / (tune[T_TAUZ] * math.sqrt(nmin))
    sdth = math.sqrt(tt[0] / (ah[0] * n0) + tt[1] / (ah[1] * n1))
    usd[5] = max(1.5 * sdth / (2.0 * tune[T_SDTH]), 0.01)
    usd[6] = 1.5 * math.sqrt(2.0 / n0 + 2.0 / n1) / (2.0 * tune[T_SDB])
    usd[7] = 1.5 * math.sqrt(2.0 / n0 + 2.0 / n1) / (2.0 * tune[T_SDT])
    return True


@njit
def _log_q_dd(u, pri, ustar, usd):
    """Log density of the data-driven proposal of u (Betas for u1..u3, normals for the rest)."""
    lq = 0.0
    for q in range(3):
        kap = usd[q]
        lq += _beta_logpdf(u[q], kap * ustar[q], kap * (1.0 - ustar[q]))
    nq = 8 if pri[P_FREE] != 0.0 else 7
    for q in range(3, nq):
        e = (u[q] - ustar[q]) / usd[q]
        lq += -0.5 * e * e - _HALF_LOG_2PI - math.log(usd[q])
    return lq


@njit
def _draw_u_dd(rng, ustar, usd, u):
    for q in range(3):
        kap = usd[q]
        u[q] = rng.beta(kap * ustar[q], kap * (1.0 - ustar[q]))
    for q in range(3, 8):
        u[q] = ustar[q] + usd[q] * rng.standard_normal()


@njit
def _log_q_mix(u, pri, tune, dd_ok, ustar, usd):
    """Log density of the split's u under the mixture: blind with 1 - rho, data-driven with rho."""
    lb = _log_q_u(u, pri, tune)
    rho = tune[T_DD]
    if not dd_ok or rho <= 0.0:
        return lb
    ld = _log_q_dd(u, pri, ustar, usd)
    if rho >= 1.0:
        return ld
    x = math.log1p(-rho) + lb
    y = math.log(rho) + ld
    mx = max(x, y)
    if mx == -np.inf:
        return -np.inf
    return mx + math.log(math.exp(x - mx) + math.exp(y - mx))


@njit
def _points_of(z, j, idx):
    """Indices of the points allocated to ``j`` into ``idx`` (ascending); returns their count."""
    m = 0
    for i in range(z.shape[0]):
        if z[i] == j:
            idx[m] = i
            m += 1
    return m


@njit
def _dd_fill(xs, ys, zs, idx, m, p, pri, tune, dd, vert=0, em_iters=0):
    """The data-driven target into ``dd`` (2 NU + 1,): availability flag, u*, scales."""
    ok = _dd_target(xs, ys, zs, idx, m, p, pri, tune, dd[1:1 + NU], dd[1 + NU:], vert, em_iters)
    dd[0] = 1.0 if ok else 0.0


@njit
def _cdd_fill(xs, ys, zs, idx, m, p, pri, tune, dd, vert):
    """The collapsed moves' data-driven target: map ``vert``, ``DD_EM_ITERS`` EM refinements."""
    _dd_fill(xs, ys, zs, idx, m, p, pri, tune, dd, vert, DD_EM_ITERS)


@njit
def _draw_dd_or_blind(rng, tune, dd, u):
    """u from the data-driven target ``dd`` with probability rho (when available), else blind."""
    if dd[0] > 0.0 and rng.random() < tune[T_DD]:
        _draw_u_dd(rng, dd[1:1 + NU], dd[1 + NU:], u)
    else:
        _draw_u(rng, tune, u)


@njit
def _draw_split_u(rng, xs, ys, zs, z, j, p, pri, tune, idx, u, dd):
    """Draw the split's u for component ``j`` (row ``p``) from the blind / data-driven mixture.

    The data-driven target is left in ``dd`` for :func:`_split_core` (computed once).
    """
    m = _points_of(z, j, idx)
    _dd_fill(xs, ys, zs, idx, m, p, pri, tune, dd)
    _draw_dd_or_blind(rng, tune, dd, u)


@njit
def _pair_logq(k, par, i, l, tune):
    """Log probability that the merge proposes the unordered pair {i, l}."""
    tot = 0.0
    wil = 0.0
    for p in range(1, k + 1):
        for q in range(p + 1, k + 1):
            om = _pair_weight(par, p, q, tune)
            tot += om
            if (p == i and q == l) or (p == l and q == i):
                wil = om
    return math.log(wil) - math.log(tot)


@njit
def _pair_weight(par, p, q, tune):
    dx = par[p, MX] - par[q, MX]
    dy = par[p, MY] - par[q, MY]
    dz = par[p, MZ] - par[q, MZ]
    dth = abs(_wrap_half(par[p, TH] - par[q, TH]))
    dd = (dx * dx + dy * dy) / (par[p, A] + par[q, A]) + dz * dz / (par[p, B] + par[q, B]) + (dth / 0.5) ** 2
    return math.exp(-0.5 * min(dd, 700.0)) + tune[T_QFLOOR]


@njit
def _sm_log_ratio(k, p, c1, c2, lq_u, logjac, llr, logpalloc, n1, n2, logq_pair, hyp, pri, logpk, kmax, tune):
    """Log acceptance ratio of the split (k -> k+1) in the split direction.

    ``llr`` is the log likelihood ratio of the reallocated points (children
    over parent), ``logpalloc`` the log probability of their allocation
    proposal, ``logq_pair`` the log probability of the reverse merge choosing
    this pair in the (k+1)-state, ``lq_u`` the log proposal density of u.
    """
    alpha = pri[P_ALPHA]
    w = p[W]
    w1 = c1[W]
    w2 = c2[W]
    lr = logpk[k + 1] - logpk[k] + math.log(k + 1.0)
    lr += math.lgamma((k + 2) * alpha) - math.lgamma(alpha) - math.lgamma((k + 1) * alpha)
    lr += (alpha - 1.0) * (math.log(w1) + math.log(w2) - math.log(w))
    lr += n1 * math.log(w1 / w) + n2 * math.log(w2 / w)  # p(z | w)
    lr += llr
    lr += _log_comp_prior(c1, hyp, pri) + _log_comp_prior(c2, hyp, pri) - _log_comp_prior(p, hyp, pri)
    lr += math.log(_dk(k + 1, kmax)) + logq_pair - math.log(_bk(k, kmax)) + math.log(k)
    lr += -lq_u - logpalloc + tune[T_JACW] * logjac
    return lr


@njit
def _split_core(xs, ys, zs, xc, yc, zc, z, k, par, stats, hyp, pri, logpk, kmax, tune, box,
                j, u, ualloc, newpar, newstats, idx, side, dd):
    """Deterministic split of component ``j`` given ``u`` (NU,) and allocation uniforms.

    ``dd`` holds the data-driven proposal's target for j (from
    :func:`_draw_split_u`), or ``dd[0] < 0`` to compute it here.

    Writes the proposed state to ``newpar``/``newstats`` (child 1 at row j,
    child 2 at row k+1) and, for the ``m`` points of j (``idx[:m]``), their
    child in ``side[:m]`` (0 or 1).  ``ualloc[i]`` is the uniform of the i-th
    point of j.  Returns ``(log ratio, m)``; the ratio is -inf if the
    proposal is outside the support.
    """
    newpar[:, :] = par
    newstats[:, :] = stats
    p = par[j]
    c1 = newpar[j]
    c2 = newpar[k + 1]
    m = _points_of(z, j, idx)
    if not _split_map(p, u, pri, tune, c1, c2):
        return -np.inf, m
    if not _children_ok(c1, c2, pri, box):
        return -np.inf, m
    lw1 = math.log(c1[W])
    lw2 = math.log(c2[W])
    llr = 0.0
    lpa = 0.0
    for q in range(NSTAT):
        newstats[j, q] = 0.0
        newstats[k + 1, q] = 0.0
    for t in range(m):
        i = idx[t]
        x, y, zz = xs[i], ys[i], zs[i]
        l1 = _logf(x, y, zz, c1)
        l2 = _logf(x, y, zz, c2)
        lp = _logf(x, y, zz, p)
        v1 = lw1 + l1
        v2 = lw2 + l2
        mx = max(v1, v2)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v2 - mx))
        if ualloc[t] < math.exp(v1 - lse):
            side[t] = 0
            lpa += v1 - lse
            llr += l1 - lp
            row = j
        else:
            side[t] = 1
            lpa += v2 - lse
            llr += l2 - lp
            row = k + 1
        px, py, pz = xc[i], yc[i], zc[i]
        _add_stats(newstats[row], px, py, pz, 1.0)
    logjac = _split_logjac(p, u, pri, tune)
    lq = _pair_logq(k + 1, newpar, j, k + 1, tune)
    if dd[0] < 0.0:
        _dd_fill(xs, ys, zs, idx, m, p, pri, tune, dd)
    lqu = _log_q_mix(u, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    lr = _sm_log_ratio(k, p, c1, c2, lqu, logjac, llr, lpa, newstats[j, 0], newstats[k + 1, 0], lq, hyp, pri,
                       logpk, kmax, tune)
    return lr, m


@njit
def _remove_row(z, kcur, par, stats, r):
    """Delete object row ``r`` of a kcur-state: move the last row into it (arrays in place)."""
    last = kcur
    if r != last:
        par[r, :] = par[last, :]
        stats[r, :] = stats[last, :]
        for i in range(z.shape[0]):
            if z[i] == last:
                z[i] = r
    par[last, :] = np.nan
    stats[last, :] = 0.0


@njit
def _merge_core(xs, ys, zs, z, k, par, stats, hyp, pri, logpk, kmax, tune, i, l, newpar, pu):
    """Deterministic merge of the pair {i, l} of a k-state.

    Writes the merged parent into ``newpar`` row ``min(i, l)`` (other rows
    unchanged; the caller removes ``max(i, l)``), the split variables in
    ``pu`` (NU,).  Returns ``(log ratio, order)`` with ``order`` 0 when ``i`` is
    the first child, 1 when ``l`` is.
    """
    newpar[:, :] = par
    lo = min(i, l)
    p = newpar[lo]
    ci = par[i]
    cl = par[l]
    order = 0
    if not _merge_map(ci, cl, pri, tune, p, pu):
        order = 1
        if not _merge_map(cl, ci, pri, tune, p, pu):
            return -np.inf, order
    first = i if order == 0 else l
    second = l if order == 0 else i
    c1 = par[first]
    c2 = par[second]
    lw1 = math.log(c1[W])
    lw2 = math.log(c2[W])
    llr = 0.0
    lpa = 0.0
    n = xs.shape[0]
    pts = np.empty(int(stats[first, 0] + stats[second, 0]), dtype=np.int64)
    m = 0
    for t in range(n):
        zt = z[t]
        if zt != first and zt != second:
            continue
        pts[m] = t
        m += 1
        x, y, zz = xs[t], ys[t], zs[t]
        l1 = _logf(x, y, zz, c1)
        l2 = _logf(x, y, zz, c2)
        lp = _logf(x, y, zz, p)
        v1 = lw1 + l1
        v2 = lw2 + l2
        mx = max(v1, v2)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v2 - mx))
        if zt == first:
            lpa += v1 - lse
            llr += l1 - lp
        else:
            lpa += v2 - lse
            llr += l2 - lp
    logjac = _split_logjac(p, pu, pri, tune)
    lq = _pair_logq(k, par, i, l, tune)
    ustar = np.empty(NU)
    usd = np.empty(NU)
    ok = _dd_target(xs, ys, zs, pts, m, p, pri, tune, ustar, usd)
    lqu = _log_q_mix(pu, pri, tune, ok, ustar, usd)
    lr = _sm_log_ratio(k - 1, p, c1, c2, lqu, logjac, llr, lpa, stats[first, 0], stats[second, 0], lq, hyp, pri,
                       logpk, kmax, tune)
    return -lr, order


@njit
def _choose_pair(rng, k, par, tune):
    tot = 0.0
    for p in range(1, k + 1):
        for q in range(p + 1, k + 1):
            tot += _pair_weight(par, p, q, tune)
    r = rng.random() * tot
    cum = 0.0
    for p in range(1, k + 1):
        for q in range(p + 1, k + 1):
            cum += _pair_weight(par, p, q, tune)
            if r < cum:
                return p, q
    return k - 1, k


@njit
def _split_merge(rng, xs, ys, zs, xc, yc, zc, z, kk, par, stats, hyp, pri, logpk, kmax, tune, box,
                 newpar, newstats, idx, side, ualloc, u, counts, info):
    """(e) split or merge, in place on acceptance; ``info`` = (move, accepted, log ratio)."""
    k = kk[0]
    bk = _bk(k, kmax)
    if bk == 0.0 and _dk(k, kmax) == 0.0:
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    if rng.random() < bk:
        j = 1 + rng.integers(0, k)
        dd = np.empty(2 * NU + 1)
        _draw_split_u(rng, xs, ys, zs, z, j, par[j], pri, tune, idx, u, dd)
        for t in range(int(stats[j, 0])):
            ualloc[t] = rng.random()
        lr, m = _split_core(xs, ys, zs, xc, yc, zc, z, k, par, stats, hyp, pri, logpk, kmax, tune, box,
                            j, u, ualloc, newpar, newstats, idx, side, dd)
        counts[M_SPLIT, 0] += 1
        info[0] = M_SPLIT
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            par[:, :] = newpar
            stats[:, :] = newstats
            for t in range(m):
                if side[t] == 1:
                    z[idx[t]] = k + 1
            kk[0] = k + 1
            counts[M_SPLIT, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
    else:
        i, l = _choose_pair(rng, k, par, tune)
        lr, order = _merge_core(xs, ys, zs, z, k, par, stats, hyp, pri, logpk, kmax, tune, i, l, newpar, u)
        counts[M_MERGE, 0] += 1
        info[0] = M_MERGE
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            lo = min(i, l)
            hi = max(i, l)
            par[:, :] = newpar
            for q in range(NSTAT):
                stats[lo, q] += stats[hi, q]
            for t in range(z.shape[0]):
                if z[t] == hi:
                    z[t] = lo
            stats[hi, :] = 0.0
            _remove_row(z, k, par, stats, hi)
            kk[0] = k - 1
            counts[M_MERGE, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0


@njit
def _merge_split(rng, xs, ys, zs, xc, yc, zc, z, kk, par, stats, hyp, pri, logpk, kmax, tune, box,
                 mpar, mstats, mz, newpar, newstats, idx, side, ualloc, u, pu, counts, info):
    """(g) fixed-k merge-then-split: merge a pair, split a component of the result.

    Its ratio is the sum of the two log ratios (the k-prior and the b/d move
    probabilities cancel; docs/rjmcmc_plane.md §3).  It moves a piece from
    one place to another (or re-partitions a pair) at fixed k, which the
    one-step moves cannot do when every merge alone is very unlikely.
    """
    k = kk[0]
    if k < 2 or tune[T_MSPROB] <= 0.0 or (tune[T_MSPROB] < 1.0 and rng.random() >= tune[T_MSPROB]):
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    i, l = _choose_pair(rng, k, par, tune)
    lr_m, order = _merge_core(xs, ys, zs, z, k, par, stats, hyp, pri, logpk, kmax, tune, i, l, mpar, pu)
    lo = min(i, l)
    hi = max(i, l)
    mstats[:, :] = stats
    mz[:] = z
    for q in range(NSTAT):
        mstats[lo, q] += mstats[hi, q]
    for t in range(mz.shape[0]):
        if mz[t] == hi:
            mz[t] = lo
    mstats[hi, :] = 0.0
    _remove_row(mz, k, mpar, mstats, hi)
    j = 1 + rng.integers(0, k - 1)
    dd = np.empty(2 * NU + 1)
    _draw_split_u(rng, xs, ys, zs, mz, j, mpar[j], pri, tune, idx, u, dd)
    for t in range(int(mstats[j, 0])):
        ualloc[t] = rng.random()
    lr_s, m = _split_core(xs, ys, zs, xc, yc, zc, mz, k - 1, mpar, mstats, hyp, pri, logpk, kmax, tune, box,
                          j, u, ualloc, newpar, newstats, idx, side, dd)
    lr = lr_m + lr_s
    counts[M_MERGESPLIT, 0] += 1
    info[0] = M_MERGESPLIT
    info[2] = lr
    if lr >= 0.0 or math.log(rng.random()) < lr:
        par[:, :] = newpar
        stats[:, :] = newstats
        z[:] = mz
        for t in range(m):
            if side[t] == 1:
                z[idx[t]] = k
        counts[M_MERGESPLIT, 1] += 1
        info[1] = 1.0
    else:
        info[1] = 0.0


# ----------------------------------------------------------------------------
# split / merge with the allocations summed out (move (i))
# ----------------------------------------------------------------------------


@njit
def _mix_points(xs, ys, zs, lj, k, par, amax, out):
    """Mixture log likelihood ``sum_i log sum_c w_c f_c(x_i)`` (junk c = 0, allocations summed out).

    Each point's most probable component (0..k) goes to ``amax`` and its log density to ``out``
    (both (N,), or empty to skip).  Blocks of ``SUB`` points with the allocation pass's density
    block and vectorisable exponential.
    """
    n = xs.shape[0]
    k1 = k + 1
    keep = out.shape[0] > 0
    mu, cs, sn, ia, it, ib, logc = _comp_consts(k, par)
    flat = np.empty(k1 * SUB)
    ibuf = np.empty(k1 * SUB, dtype=np.int64)
    mx = np.empty(SUB)
    tot = 0.0
    for s0 in range(0, n, SUB):
        m = min(SUB, n - s0)
        _block_logdens(xs, ys, zs, lj, s0, m, mu, cs, sn, ia, it, ib, logc, flat, mx, amax)
        exp_neg_block(flat, ibuf, k1 * m)
        for i in range(m):
            sm = 0.0
            for j in range(k1):
                sm += flat[j * m + i]
            v = mx[i] + math.log(sm)
            tot += v
            if keep:
                out[s0 + i] = v
    return tot


@njit
def _mix_pass(xs, ys, zs, lj, k, par, amax):
    """:func:`_mix_points` without the per-point densities."""
    return _mix_points(xs, ys, zs, lj, k, par, amax, np.empty(0))


@njit
def _csplit_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, box, j, u, ll0, dd, newpar, amax2, vert):
    """Collapsed split of component ``j`` of a k-state given ``u``: log ratio and the proposal.

    ``ll0`` is the current state's mixture log likelihood, ``dd`` the
    data-driven target of j's points (those whose most probable component is
    j; :func:`_dd_fill`).  The proposed (k+1)-state goes to ``newpar`` (child 1
    at row j, child 2 at row k+1), its mixture log likelihood is returned
    second and its most probable components are left in ``amax2``.  ``vert``: the map
    (0 horizontal, 1 vertical; :func:`_split_map_any`), ``dd`` must be its target.
    """
    newpar[:, :] = par
    p = par[j]
    c1 = newpar[j]
    c2 = newpar[k + 1]
    if not _split_map_any(p, u, pri, tune, c1, c2, vert):
        return -np.inf, ll0
    if not _children_ok(c1, c2, pri, box):
        return -np.inf, ll0
    ll1 = _mix_pass(xs, ys, zs, lj, k + 1, newpar, amax2)
    logjac = _split_logjac_any(p, u, pri, tune, vert)
    lq = _pair_logq(k + 1, newpar, j, k + 1, tune)
    lqu = _log_q_mix(u, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    lr = _sm_log_ratio(k, p, c1, c2, lqu, logjac, ll1 - ll0, 0.0, 0.0, 0.0, lq, hyp, pri, logpk, kmax, tune)
    return lr, ll1


@njit
def _cmerge_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, i, l, ll0, mpar, pu, amax2, idx, vert):
    """Collapsed merge of the pair {i, l} of a k-state: log ratio and the proposal.

    The merged (k-1)-state goes to ``mpar`` (the parent at row min(i, l),
    row max(i, l) replaced by the last), the split variables to ``pu``; the
    reverse split's data-driven target is computed from the merged state's
    points of the parent, as the split computes it.  Returns
    ``(log ratio, merged mixture log likelihood)``.
    """
    lo = min(i, l)
    hi = max(i, l)
    p = np.empty(NPAR)
    first, second = i, l
    if not _merge_map_any(par[i], par[l], pri, tune, p, pu, vert):
        first, second = l, i
        if not _merge_map_any(par[l], par[i], pri, tune, p, pu, vert):
            return -np.inf, ll0
    mpar[:, :] = par
    mpar[lo, :] = p
    if hi != k:
        mpar[hi, :] = mpar[k, :]
    mpar[k, :] = np.nan
    llm = _mix_pass(xs, ys, zs, lj, k - 1, mpar, amax2)
    m = _points_of(amax2, lo, idx)
    dd = np.empty(2 * NU + 1)
    _cdd_fill(xs, ys, zs, idx, m, p, pri, tune, dd, vert)
    logjac = _split_logjac_any(p, pu, pri, tune, vert)
    lq = _pair_logq(k, par, i, l, tune)
    lqu = _log_q_mix(pu, pri, tune, dd[0] > 0.0, dd[1:1 + NU], dd[1 + NU:])
    lr = _sm_log_ratio(k - 1, p, par[first], par[second], lqu, logjac, ll0 - llm, 0.0, 0.0, 0.0, lq, hyp, pri,
                       logpk, kmax, tune)
    return -lr, llm


@njit
def _collapsed_split_merge(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, tune, box, llc, amax, amax2,
                           idx, u, newpar, counts):
    """One split-or-merge of (i) on the target with the allocations summed out.

    ``llc[0]`` holds the current mixture log likelihood and ``amax`` the
    current most probable components; both follow an accepted move.  The
    allocations (``z``, ``stats``) are *not* updated: the caller redraws them
    (Gibbs) after an accepted move.  Returns ``(move id, accepted, log ratio)``.
    """
    k = kk[0]
    bk = _bk(k, kmax)
    if bk == 0.0 and _dk(k, kmax) == 0.0:
        return -1, False, np.nan
    vert = 1 if rng.random() < tune[T_VERT] else 0
    if rng.random() < bk:
        j = 1 + rng.integers(0, k)
        m = _points_of(amax, j, idx)
        dd = np.empty(2 * NU + 1)
        _cdd_fill(xs, ys, zs, idx, m, par[j], pri, tune, dd, vert)
        _draw_dd_or_blind(rng, tune, dd, u)
        lr, ll1 = _csplit_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, box, j, u, llc[0], dd,
                               newpar, amax2, vert)
        counts[M_CSPLIT, 0] += 1
        acc = lr >= 0.0 or math.log(rng.random()) < lr
        if acc:
            par[:, :] = newpar
            kk[0] = k + 1
            llc[0] = ll1
            amax[:] = amax2
            counts[M_CSPLIT, 1] += 1
        return M_CSPLIT, acc, lr
    i, l = _choose_pair(rng, k, par, tune)
    lr, llm = _cmerge_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, i, l, llc[0], newpar, u, amax2,
                           idx, vert)
    counts[M_CMERGE, 0] += 1
    acc = lr >= 0.0 or math.log(rng.random()) < lr
    if acc:
        par[:, :] = newpar
        kk[0] = k - 1
        llc[0] = llm
        amax[:] = amax2
        counts[M_CMERGE, 1] += 1
    return M_CMERGE, acc, lr


@njit
def _crepart_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, box, i, l, u, ll0, mpar, pu, newpar,
                  amax2, amax3, idx, rng, vmerge, vsplit):
    """Collapsed re-partition (j) of the pair {i, l}: merge it, then split the merged parent again
    (``u`` drawn here from the merged state's proposal when ``rng`` is given, else used as is).

    The intermediate merged state is the same in both directions (split then merge is the
    identity), so the log ratio is the merge's plus the split's: the k prior, the Dirichlet
    constants and the move-choice probabilities cancel, leaving the two pair-choice
    probabilities, both u densities, both Jacobians and the posterior ratio.  The merge
    uses map ``vmerge`` and the split map ``vsplit`` (0 horizontal, 1 vertical); the reverse
    exchanges them, and both are drawn with the same probabilities, so a horizontal pair
    can become a vertical one (a band cut along the wall becomes two stacked bands).  Returns
    ``(log ratio, new mixture log likelihood)``; the proposal is in ``newpar`` (children at rows
    min(i, l) and k), its most probable components in ``amax3``.
    """
    lr_m, llm = _cmerge_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, i, l, ll0, mpar, pu, amax2,
                             idx, vmerge)
    if not lr_m > -np.inf:
        return -np.inf, ll0
    lo = min(i, l)
    m = _points_of(amax2, lo, idx)
    dd = np.empty(2 * NU + 1)
    _cdd_fill(xs, ys, zs, idx, m, mpar[lo], pri, tune, dd, vsplit)
    if rng is not None:
        _draw_dd_or_blind(rng, tune, dd, u)
    lr_s, ll1 = _csplit_core(xs, ys, zs, lj, k - 1, mpar, hyp, pri, logpk, kmax, tune, box, lo, u, llm, dd,
                             newpar, amax3, vsplit)
    return lr_m + lr_s, ll1


@njit
def _collapsed_repartition(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, tune, box, llc, amax, amax2,
                           amax3, idx, u, pu, newpar, mpar, counts):
    """One collapsed re-partition (j) of a pair chosen as the merge chooses it. Returns
    ``(move id, accepted, log ratio)``; like (i), it leaves z and stats to the caller."""
    k = kk[0]
    if k < 2:
        return -1, False, np.nan
    i, l = _choose_pair(rng, k, par, tune)
    vm = 1 if rng.random() < tune[T_VERT] else 0
    vs = 1 if rng.random() < tune[T_VERT] else 0
    lr, ll1 = _crepart_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, kmax, tune, box, i, l, u, llc[0], mpar, pu,
                            newpar, amax2, amax3, idx, rng, vm, vs)
    counts[M_CREPART, 0] += 1
    acc = lr >= 0.0 or math.log(rng.random()) < lr
    if acc:
        par[:, :] = newpar
        llc[0] = ll1
        amax[:] = amax3
        counts[M_CREPART, 1] += 1
    return M_CREPART, acc, lr


# ----------------------------------------------------------------------------
# mode jump (k): an independence proposal from pilot-run modes, allocations summed out
# ----------------------------------------------------------------------------

#: columns of a mode-jump library row (one component of one mode): centre (mx, my, mz, yaw, log a,
#: log b, log t), scales (sd along the centre's d, n and z, the yaw's sd, sds of log a, log b, log t),
#: the row's constant log normaliser, its Dirichlet parameter, the yaw's von Mises concentration (in 2 theta)
JC, JS, JK0, JALPHA, JKAPPA = 0, 7, 14, 15, 16
JLW = 17
#: columns of a mode row: first library row, k, the junk's Dirichlet parameter, the mode's constant
JM_OFF, JM_K, JM_ALPHA0, JM_CONST = 0, 1, 2, 3
#: largest k a mode may have (the proposal density sums over k! labellings by a 2^k subset recursion)
JUMP_KMAX = 12


@njit
def _jump_comp_logq(p, jr, pri):
    """Log density of one component row ``p`` under library row ``jr`` (NaN-free rows only)."""
    th = jr[JC + 3]
    c = math.cos(th)
    s = math.sin(th)
    dx = p[MX] - jr[JC + 0]
    dy = p[MY] - jr[JC + 1]
    dz = p[MZ] - jr[JC + 2]
    ed = (c * dx + s * dy) / jr[JS + 0]
    en = (-s * dx + c * dy) / jr[JS + 1]
    ez = dz / jr[JS + 2]
    lq = jr[JK0] - 0.5 * (ed * ed + en * en + ez * ez) + jr[JKAPPA] * math.cos(2.0 * (p[TH] - th))
    if not (p[A] >= pri[P_ACRIT] and p[B] >= pri[P_BCRIT]):
        return -np.inf
    la = math.log(p[A])
    lb = math.log(p[B])
    ea = (la - jr[JC + 4]) / jr[JS + 4]
    eb = (lb - jr[JC + 5]) / jr[JS + 5]
    lq += -0.5 * (ea * ea + eb * eb) - la - lb
    if pri[P_FREE] != 0.0:
        if not p[T] >= pri[P_TCRIT]:
            return -np.inf
        lt = math.log(p[T])
        et = (lt - jr[JC + 6]) / jr[JS + 6]
        lq += -0.5 * et * et - lt
    return lq


#: the sum over labellings (shared with the patch family)
_log_perm = log_permanent


@njit
def _jump_logq(par, k, jlib, jmodes, pri):
    """Log density of the state ``(k, par)`` (rows 0..k, junk first) under the mode-jump proposal:
    an equal mixture over the modes with ``k`` components of Dirichlet weights times independent
    components, each symmetrised over the k! labellings (docs/rjmcmc_plane.md §15)."""
    nm = jmodes.shape[0]
    if k > JUMP_KMAX or nm == 0:
        return -np.inf
    G = np.empty((k, k))
    f = np.empty(1 << k)
    lw0 = math.log(par[0, W])
    vals = np.full(nm, -np.inf)
    for m in range(nm):
        if int(jmodes[m, JM_K]) != k:
            continue
        off = int(jmodes[m, JM_OFF])
        for j in range(k):
            lwj = math.log(par[j + 1, W])
            for l in range(k):
                jr = jlib[off + l]
                G[j, l] = _jump_comp_logq(par[j + 1], jr, pri) + (jr[JALPHA] - 1.0) * lwj - math.lgamma(jr[JALPHA])
        v = jmodes[m, JM_CONST] + (jmodes[m, JM_ALPHA0] - 1.0) * lw0 + _log_perm(G, k, f)
        vals[m] = v
    return log_mean_exp(vals)


@njit
def _rtrunc_lognormal(rng, m, s, lo):
    """exp(x), x ~ N(m, s^2) truncated to x >= log(lo), by rejection (the library keeps m >= log lo)."""
    llo = math.log(lo)
    for _ in range(100000):
        x = m + s * rng.standard_normal()
        if x >= llo:
            return max(math.exp(x), lo)  # exp(log lo) may round below lo
    return lo  # not reached when m >= log lo (acceptance >= 1/2)


@njit
def _jump_draw(rng, jlib, jmodes, mi, pri, out):
    """Draw a state of mode ``mi`` into ``out`` (rows 0..k; the rest NaN), components in a uniformly
    random order. Returns k."""
    k = int(jmodes[mi, JM_K])
    off = int(jmodes[mi, JM_OFF])
    out[:, :] = np.nan
    perm = np.arange(k)
    for i in range(k - 1, 0, -1):
        r = rng.integers(0, i + 1)
        tmp = perm[i]
        perm[i] = perm[r]
        perm[r] = tmp
    g0 = rng.gamma(jmodes[mi, JM_ALPHA0], 1.0)
    tot = g0
    for j in range(k):
        jr = jlib[off + perm[j]]
        row = out[j + 1]
        th = jr[JC + 3]
        c = math.cos(th)
        s = math.sin(th)
        ed = jr[JS + 0] * rng.standard_normal()
        en = jr[JS + 1] * rng.standard_normal()
        row[MX] = jr[JC + 0] + c * ed - s * en
        row[MY] = jr[JC + 1] + s * ed + c * en
        row[MZ] = jr[JC + 2] + jr[JS + 2] * rng.standard_normal()
        row[TH] = _wrap_pi(0.5 * rvonmises(rng, 2.0 * th, jr[JKAPPA]))
        row[A] = _rtrunc_lognormal(rng, jr[JC + 4], jr[JS + 4], pri[P_ACRIT])
        row[B] = _rtrunc_lognormal(rng, jr[JC + 5], jr[JS + 5], pri[P_BCRIT])
        if pri[P_FREE] != 0.0:
            row[T] = _rtrunc_lognormal(rng, jr[JC + 6], jr[JS + 6], pri[P_TCRIT])
        else:
            row[T] = pri[P_GAMMA] * row[A]
        g = rng.gamma(jr[JALPHA], 1.0)
        row[W] = g
        tot += g
    out[0, W] = g0 / tot
    for j in range(k):
        out[j + 1, W] /= tot
    return k


@njit
def _modejump_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, box, jlib, jmodes, ll0, k2, newpar, amax2):
    """Log ratio of the mode jump from ``(k, par)`` to the drawn ``(k2, newpar)``; and the latter's
    mixture log likelihood. The ratio is p(theta') q(theta) / (p(theta) q(theta')): the proposal does not
    depend on the current state, so no Jacobian enters (the pair (theta, theta') maps to (theta', theta))."""
    for j in range(1, k2 + 1):
        r = newpar[j]
        if not _in_box(r[MX], r[MY], r[MZ], box) or not (r[W] > 0.0):
            return -np.inf, ll0
    if not (newpar[0, W] > 0.0):
        return -np.inf, ll0
    lq2 = _jump_logq(newpar, k2, jlib, jmodes, pri)
    lq1 = _jump_logq(par, k, jlib, jmodes, pri)
    if not (lq2 > -np.inf) or not (lq1 > -np.inf):
        return -np.inf, ll0
    lp2pr = _log_prior(k2, newpar, hyp, pri, logpk)
    if not (lp2pr > -np.inf):
        return -np.inf, ll0
    ll2 = _mix_pass(xs, ys, zs, lj, k2, newpar, amax2)
    lp1 = ll0 + _log_prior(k, par, hyp, pri, logpk)
    return (ll2 + lp2pr - lq2) - (lp1 - lq1), ll2


@njit
def _modejump(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, box, jlib, jmodes, llc, amax, amax2,
              newpar, counts):
    """One mode jump (k). Like (i), it leaves z and stats to the caller. Returns ``(accepted, log ratio)``."""
    nm = jmodes.shape[0]
    if nm == 0:
        return False, np.nan
    mi = rng.integers(0, nm)
    k2 = _jump_draw(rng, jlib, jmodes, mi, pri, newpar)
    k = kk[0]
    lr, ll2 = _modejump_core(xs, ys, zs, lj, k, par, hyp, pri, logpk, box, jlib, jmodes, llc[0], k2, newpar,
                             amax2)
    counts[M_JUMP, 0] += 1
    acc = lr >= 0.0 or math.log(rng.random()) < lr
    if acc:
        par[:, :] = newpar
        kk[0] = k2
        llc[0] = ll2
        amax[:] = amax2
        counts[M_JUMP, 1] += 1
    return acc, lr


# ----------------------------------------------------------------------------
# birth / death of empty components
# ----------------------------------------------------------------------------


@njit
def _add_component(par, stats, k, row, wstar):
    """Append ``row`` as component k+1 with weight ``wstar``, the others' weights times 1 - wstar
    (its statistics start empty)."""
    for j in range(k + 1):
        par[j, W] *= 1.0 - wstar
    par[k + 1, :] = row
    par[k + 1, W] = wstar
    stats[k + 1, :] = 0.0


@njit
def _drop_component(z, par, stats, k, r, wstar):
    """Remove component ``r`` (weight ``wstar``, no points left) of a k-state; the others' weights / (1 - wstar)."""
    _remove_row(z, k, par, stats, r)
    for j in range(k):
        par[j, W] /= 1.0 - wstar


@njit
def _bd_log_ratio(k, wstar, n_points, k0, pri, logpk, kmax):
    """Log ratio of a birth k -> k+1 (new empty component of weight wstar, drawn
    with its parameters from the prior; k0 empty object components before)."""
    alpha = pri[P_ALPHA]
    m = k + 1  # weights before the birth, junk included
    lr = logpk[k + 1] - logpk[k] + math.log(k + 1.0)
    lr += math.lgamma((m + 1) * alpha) - math.lgamma(alpha) - math.lgamma(m * alpha)
    lr += (alpha - 1.0) * math.log(wstar) + (n_points + m * (alpha - 1.0)) * math.log1p(-wstar)
    lr += math.log(_dk(k + 1, kmax)) - math.log(k0 + 1.0) - math.log(_bk(k, kmax))
    lr += -math.log(m)  # 1/g(w*) * Jacobian (1-w*)^(m-1): g = Be(1, m)
    return lr


@njit
def _draw_prior_component(rng, hyp, pri, box, row):
    row[MX] = box[0, 0] + (box[1, 0] - box[0, 0]) * rng.random()
    row[MY] = box[0, 1] + (box[1, 1] - box[0, 1]) * rng.random()
    row[MZ] = box[0, 2] + (box[1, 2] - box[0, 2]) * rng.random()
    kappa = pri[P_KAPPA]
    phi = math.atan2(row[MY], row[MX]) + 0.5 * _PI
    row[TH] = _wrap_pi(0.5 * rvonmises(rng, 2.0 * phi, kappa))
    row[A] = rtrunc_ig(rng, pri[P_SA], hyp[0], pri[P_ACRIT])
    row[B] = rtrunc_ig(rng, pri[P_SB], hyp[1], pri[P_BCRIT])
    if pri[P_FREE] != 0.0:
        row[T] = rtrunc_ig(rng, pri[P_ST], hyp[2], pri[P_TCRIT])
    else:
        row[T] = pri[P_GAMMA] * row[A]


@njit
def _birth_death(rng, z, kk, par, stats, hyp, pri, logpk, kmax, box, n_points, counts, info):
    """(f) birth or death of an empty component, in place on acceptance."""
    k = kk[0]
    bk = _bk(k, kmax)
    if bk == 0.0 and _dk(k, kmax) == 0.0:
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    k0 = 0
    for j in range(1, k + 1):
        if stats[j, 0] == 0.0:
            k0 += 1
    if rng.random() < bk:
        wstar = rng.beta(1.0, k + 1.0)
        counts[M_BIRTH, 0] += 1
        info[0] = M_BIRTH
        if not (0.0 < wstar < 1.0):
            info[1] = 0.0
            info[2] = -np.inf
            return
        lr = _bd_log_ratio(k, wstar, n_points, k0, pri, logpk, kmax)
        info[2] = lr
        # the new component's parameters are drawn whatever the outcome, so the
        # stream does not depend on the ratio
        row = np.empty(NPAR)
        _draw_prior_component(rng, hyp, pri, box, row)
        if lr >= 0.0 or math.log(rng.random()) < lr:
            _add_component(par, stats, k, row, wstar)
            kk[0] = k + 1
            counts[M_BIRTH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
    else:
        counts[M_DEATH, 0] += 1
        info[0] = M_DEATH
        if k0 == 0:
            info[1] = 0.0
            info[2] = -np.inf
            return
        pick = rng.integers(0, k0)
        r = -1
        c = 0
        for j in range(1, k + 1):
            if stats[j, 0] == 0.0:
                if c == pick:
                    r = j
                    break
                c += 1
        wstar = par[r, W]
        lr = -_bd_log_ratio(k - 1, wstar, n_points, k0 - 1, pri, logpk, kmax)
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            _drop_component(z, par, stats, k, r, wstar)
            kk[0] = k - 1
            counts[M_DEATH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0


# ----------------------------------------------------------------------------
# birth from the junk / death into the junk (data-driven, library proposals)
# ----------------------------------------------------------------------------


@njit
def _lib_logq(p, lib, libsd, pri):
    """Log density of component row ``p`` under the library proposal (equal mixture of the candidates).

    Candidate c: mean ~ N(lib mean, diag(sd_xy, sd_xy, sd_z)^2), yaw ~ wrapped
    normal (axial, period pi; three images) about its yaw, log a, log b (and
    log t, free family) ~ normal about its values.  Weights are not part of it.
    """
    L = lib.shape[0]
    if L == 0:
        return -np.inf
    free = pri[P_FREE] != 0.0
    tot = -np.inf
    for c in range(L):
        q = lib[c]
        sd = libsd[c]
        dx = p[MX] - q[MX]
        dy = p[MY] - q[MY]
        dz = p[MZ] - q[MZ]
        v = (-0.5 * (dx * dx + dy * dy) / (sd[0] * sd[0]) - 2.0 * math.log(sd[0])
             - 0.5 * dz * dz / (sd[1] * sd[1]) - math.log(sd[1]) - 3.0 * _HALF_LOG_2PI)
        dth = _wrap_half(p[TH] - q[TH])
        wn = 0.0
        for img in (-1.0, 0.0, 1.0):
            e = (dth + img * _PI) / sd[2]
            wn += math.exp(-0.5 * e * e)
        v += math.log(wn) - math.log(sd[2]) - _HALF_LOG_2PI
        la = math.log(p[A] / q[A]) / sd[3]
        lb = math.log(p[B] / q[B]) / sd[4]
        v += (-0.5 * la * la - math.log(sd[3]) - math.log(p[A]) - 0.5 * lb * lb - math.log(sd[4]) - math.log(p[B])
              - 2.0 * _HALF_LOG_2PI)
        if free:
            lt = math.log(p[T] / q[T]) / sd[5]
            v += -0.5 * lt * lt - math.log(sd[5]) - math.log(p[T]) - _HALF_LOG_2PI
        if v > tot:
            tot = v + math.log1p(math.exp(tot - v)) if tot > -np.inf else v
        else:
            tot = tot + math.log1p(math.exp(v - tot))
    return tot - math.log(L)


@njit
def _lib_draw(rng, lib, libsd, pri, row):
    """Draw a component's (mu, theta, a, b[, t]) from the library proposal into ``row``."""
    c = rng.integers(0, lib.shape[0])
    q = lib[c]
    sd = libsd[c]
    row[MX] = q[MX] + sd[0] * rng.standard_normal()
    row[MY] = q[MY] + sd[0] * rng.standard_normal()
    row[MZ] = q[MZ] + sd[1] * rng.standard_normal()
    row[TH] = _wrap_pi(q[TH] + sd[2] * rng.standard_normal())
    row[A] = q[A] * math.exp(sd[3] * rng.standard_normal())
    row[B] = q[B] * math.exp(sd[4] * rng.standard_normal())
    if pri[P_FREE] != 0.0:
        row[T] = q[T] * math.exp(sd[5] * rng.standard_normal())
    else:
        row[T] = pri[P_GAMMA] * row[A]


@njit
def _jb_log_ratio(k, row, wstar, w0, n_points, n_new, llr, lpa, hyp, pri, logpk, kmax, lib, libsd):
    """Log ratio of a birth from the junk (k -> k+1): component ``row`` of weight ``wstar``
    takes ``n_new`` of the junk's points (log likelihood gain ``llr``, allocation
    proposal log probability ``lpa``); ``w0`` the junk's weight before (docs/rjmcmc_plane.md §12)."""
    alpha = pri[P_ALPHA]
    m = k + 1
    lr = logpk[k + 1] - logpk[k] + math.log(k + 1.0)
    lr += math.lgamma((m + 1) * alpha) - math.lgamma(alpha) - math.lgamma(m * alpha)
    lr += (alpha - 1.0) * math.log(wstar) + (alpha - 1.0) * m * math.log1p(-wstar)
    lr += (n_points - n_new) * math.log1p(-wstar) + n_new * (math.log(wstar) - math.log(w0))
    lr += llr + _log_comp_prior(row, hyp, pri)
    lr += math.log(_dk(k + 1, kmax)) - math.log(_bk(k, kmax)) - math.log(k + 1.0)
    lr += -_lib_logq(row, lib, libsd, pri) - math.log(m) - lpa
    return lr


@njit
def _jbirth_core(xs, ys, zs, lj, z, k, par, hyp, pri, logpk, kmax, box, lib, libsd, row, wstar, ualloc, idx,
                 side):
    """Deterministic junk birth of ``row`` with weight ``wstar`` given the junk points' uniforms.

    ``idx[:m]`` gets the junk's points, ``side[:m]`` 1 for those that move to
    the new component.  Returns ``(log ratio, m)``.
    """
    m = _points_of(z, 0, idx)
    if (not (0.0 < wstar < 1.0) or not (row[A] >= pri[P_ACRIT] and row[B] >= pri[P_BCRIT])
            or not _in_box(row[MX], row[MY], row[MZ], box)):
        return -np.inf, m
    w0 = par[0, W]
    lw1 = math.log(wstar)
    lw0 = math.log(w0) + math.log1p(-wstar)
    llr = 0.0
    lpa = 0.0
    n_new = 0
    for t in range(m):
        i = idx[t]
        lf = _logf(xs[i], ys[i], zs[i], row)
        v1 = lw1 + lf
        v0 = lw0 + lj[i]
        mx = max(v1, v0)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v0 - mx))
        if ualloc[t] < math.exp(v1 - lse):
            side[t] = 1
            lpa += v1 - lse
            llr += lf - lj[i]
            n_new += 1
        else:
            side[t] = 0
            lpa += v0 - lse
    lr = _jb_log_ratio(k, row, wstar, w0, float(xs.shape[0]), float(n_new), llr, lpa, hyp, pri, logpk, kmax,
                       lib, libsd)
    return lr, m


@njit
def _jdeath_core(xs, ys, zs, lj, z, k, par, hyp, pri, logpk, kmax, lib, libsd, r):
    """Log ratio of giving component ``r``'s points back to the junk (k -> k-1): minus the
    ratio of the junk birth that would recreate it."""
    row = par[r]
    wstar = row[W]
    w0 = par[0, W] / (1.0 - wstar)  # the junk's weight after the death
    lw1 = math.log(wstar)
    lw0 = math.log(par[0, W])
    llr = 0.0
    lpa = 0.0
    n_new = 0
    for i in range(xs.shape[0]):
        zi = z[i]
        if zi != 0 and zi != r:
            continue
        lf = _logf(xs[i], ys[i], zs[i], row)
        v1 = lw1 + lf
        v0 = lw0 + lj[i]
        mx = max(v1, v0)
        lse = mx + math.log(math.exp(v1 - mx) + math.exp(v0 - mx))
        if zi == r:
            lpa += v1 - lse
            llr += lf - lj[i]
            n_new += 1
        else:
            lpa += v0 - lse
    return -_jb_log_ratio(k - 1, row, wstar, w0, float(xs.shape[0]), float(n_new), llr, lpa, hyp, pri, logpk,
                          kmax, lib, libsd)


@njit
def _junk_move(rng, xs, ys, zs, xc, yc, zc, lj, z, kk, par, stats, hyp, pri, logpk, kmax, box, lib, libsd,
               idx, side, ualloc, counts, info):
    """(h) birth of a component from the junk's points, or death of one into the junk.

    Birth: a component drawn from the library proposal (candidates from the
    EM fits), weight w* ~ Be(1, k + 1) with the others scaled by 1 - w*; each
    junk point moves to it with its conditional probability.  Death: a
    component chosen uniformly gives all its points back to the junk.  Unlike
    (f), this creates and removes *occupied* components, so a chain can gain
    a surface whose points sit in the junk (a leg, a box face) or lose one.
    """
    k = kk[0]
    bk = _bk(k, kmax)
    dk = _dk(k, kmax)
    if lib.shape[0] == 0 or (bk == 0.0 and dk == 0.0):
        info[0] = -1.0
        info[1] = 0.0
        info[2] = np.nan
        return
    if rng.random() < bk:
        counts[M_JBIRTH, 0] += 1
        info[0] = M_JBIRTH
        row = np.empty(NPAR)
        _lib_draw(rng, lib, libsd, pri, row)
        wstar = rng.beta(1.0, k + 1.0)
        m = int(stats[0, 0])
        for t in range(m):
            ualloc[t] = rng.random()
        lr, m = _jbirth_core(xs, ys, zs, lj, z, k, par, hyp, pri, logpk, kmax, box, lib, libsd, row, wstar,
                             ualloc, idx, side)
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            _add_component(par, stats, k, row, wstar)
            for t in range(m):
                if side[t] == 1:
                    i = idx[t]
                    z[i] = k + 1
                    _add_stats(stats[0], xc[i], yc[i], zc[i], -1.0)
                    _add_stats(stats[k + 1], xc[i], yc[i], zc[i], 1.0)
            kk[0] = k + 1
            counts[M_JBIRTH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0
    else:
        counts[M_JDEATH, 0] += 1
        info[0] = M_JDEATH
        r = 1 + rng.integers(0, k)
        wstar = par[r, W]
        lr = _jdeath_core(xs, ys, zs, lj, z, k, par, hyp, pri, logpk, kmax, lib, libsd, r)
        info[2] = lr
        if lr >= 0.0 or math.log(rng.random()) < lr:
            for i in range(z.shape[0]):
                if z[i] == r:
                    z[i] = 0
            for q in range(NSTAT):
                stats[0, q] += stats[r, q]
            stats[r, :] = 0.0
            _drop_component(z, par, stats, k, r, wstar)
            kk[0] = k - 1
            counts[M_JDEATH, 1] += 1
            info[1] = 1.0
        else:
            info[1] = 0.0


# ----------------------------------------------------------------------------
# log posterior, the sweep and the chain driver
# ----------------------------------------------------------------------------


@njit
def _log_prior(k, par, hyp, pri, logpk):
    alpha = pri[P_ALPHA]
    lp = logpk[k]
    lp += math.lgamma((k + 1) * alpha) - (k + 1) * math.lgamma(alpha)
    for j in range(k + 1):
        lp += (alpha - 1.0) * math.log(par[j, W])
    for j in range(1, k + 1):
        lp += _log_comp_prior(par[j], hyp, pri)
    nq = 3 if pri[P_FREE] != 0.0 else 2
    g = pri[P_G]
    for q in range(nq):
        h = pri[P_HA] if q == 0 else (pri[P_HB] if q == 1 else pri[P_HT])
        lp += g * math.log(h) - math.lgamma(g) + (g - 1.0) * math.log(hyp[q]) - h * hyp[q]
    return lp


@njit
def _sweep(rng, xs, ys, zs, xc, yc, zc, lj, c0, box, pri, logpk, kmax, tune, lib, libsd, jlib, jmodes,
           kk, par, z, stats, hyp,
           newpar, newstats, idx, side, ualloc, u, U, cstats, cll, comp, counts, info, mpar, mstats, mz, pu,
           amax, amax2, amax3, llc):
    """One sweep: (e) split/merge, (f) birth/death, (h) junk birth/death, (g) merge-split,
    (k) mode jumps (``tune[T_JUMP]`` attempts, when the model has a mode library), (i) collapsed
    split/merge and (j) collapsed re-partitions (``tune[T_CSM]`` and ``tune[T_CRP]`` attempts);
    then the allocations redrawn if one of (i), (j), (k) was accepted; (a) weights, (b) component
    parameters, (d) hyperparameters, (c) allocations.
    Returns the log likelihood (allocations integrated out) at the final parameters.

    ``info`` (NINFO,): split/merge (move, accepted, log ratio), birth/death (same),
    merge-split (same), junk birth/death (same), collapsed split/merge (the last attempt's move,
    the fraction accepted, its log ratio), mode jump (its move id or -1, the fraction accepted,
    the last log ratio).  ``mpar``, ``mstats``, ``mz``, ``pu``, ``amax``, ``amax2``,
    ``amax3`` (N,) int and ``llc`` (1,) are scratch.
    """
    n = xs.shape[0]
    _split_merge(rng, xs, ys, zs, xc, yc, zc, z, kk, par, stats, hyp, pri, logpk, kmax, tune, box,
                 newpar, newstats, idx, side, ualloc, u, counts, info[0:3])
    _birth_death(rng, z, kk, par, stats, hyp, pri, logpk, kmax, box, float(n), counts, info[3:6])
    _junk_move(rng, xs, ys, zs, xc, yc, zc, lj, z, kk, par, stats, hyp, pri, logpk, kmax, box, lib, libsd,
               idx, side, ualloc, counts, info[9:12])
    _merge_split(rng, xs, ys, zs, xc, yc, zc, z, kk, par, stats, hyp, pri, logpk, kmax, tune, box,
                 mpar, mstats, mz, newpar, newstats, idx, side, ualloc, u, pu, counts, info[6:9])
    ncs = int(tune[T_CSM])
    ncr = int(tune[T_CRP])
    njp = int(tune[T_JUMP]) if jmodes.shape[0] > 0 else 0
    info[12] = -1.0
    info[13] = 0.0
    info[14] = np.nan
    info[15] = -1.0
    info[16] = 0.0
    info[17] = np.nan
    nacc = 0
    if njp > 0 or (ncs + ncr > 0 and kmax > 1):
        llc[0] = _mix_pass(xs, ys, zs, lj, kk[0], par, amax)
    if njp > 0:
        nj = 0
        for r in range(njp):
            acc, lr = _modejump(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, box, jlib, jmodes, llc,
                                amax, amax2, newpar, counts)
            info[17] = lr
            if acc:
                nj += 1
        info[15] = M_JUMP
        info[16] = nj / njp
        nacc += nj
    if ncs + ncr > 0 and kmax > 1:
        ncol = 0
        for r in range(ncs + ncr):
            if r < ncs:
                mid, acc, lr = _collapsed_split_merge(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, tune,
                                                      box, llc, amax, amax2, idx, u, newpar, counts)
            else:
                mid, acc, lr = _collapsed_repartition(rng, xs, ys, zs, lj, kk, par, hyp, pri, logpk, kmax, tune,
                                                      box, llc, amax, amax2, amax3, idx, u, pu, newpar, mpar,
                                                      counts)
            info[12] = mid
            info[14] = lr
            if acc:
                ncol += 1
        info[13] = ncol / (ncs + ncr)
        nacc += ncol
    if nacc > 0:  # the moves left z and stats behind: redraw them given the new parameters
        _alloc_pass(rng, xs, ys, zs, xc, yc, zc, lj, z, kk[0], par, stats, pri, U, cstats, cll, comp)
    k = kk[0]
    _gibbs_weights(rng, k, par, stats, pri)
    counts[M_WEIGHTS, 0] += 1
    counts[M_WEIGHTS, 1] += 1
    _update_components(rng, k, par, stats, hyp, pri, box, c0, counts)
    _update_hyper(rng, k, par, hyp, pri, counts)
    ll = _alloc_pass(rng, xs, ys, zs, xc, yc, zc, lj, z, k, par, stats, pri, U, cstats, cll, comp)
    counts[M_ALLOC, 0] += 1
    counts[M_ALLOC, 1] += 1
    return ll


@njit
def _run(rng, xs, ys, zs, xc, yc, zc, lj, c0, box, pri, logpk, kmax, tune, lib, libsd, jlib, jmodes,
         kk, par, z, stats, hyp, it0, n_sweeps, burn, thin,
         out_k, out_ll, out_lp, out_hyp, out_par, out_info, counts):
    """Run sweeps ``it0 .. it0 + n_sweeps - 1`` of a chain.

    Records every sweep's k, log likelihood, log posterior, hyperparameters
    and trans-dimensional move records (``out_*[it]``), and the parameters of
    the kept draws (sweep ``it >= burn`` with ``(it - burn) % thin == 0`` goes
    to ``out_par[(it - burn) // thin]``, NaN-padded beyond k; its last
    column, ``N_ALLOC``, holds the number of points allocated to the row, so
    empty components can be told apart).
    """
    n = xs.shape[0]
    nch = max(1, -(-n // CHUNK))
    newpar = np.empty_like(par)
    newstats = np.empty_like(stats)
    idx = np.empty(n, dtype=np.int64)
    side = np.empty(n, dtype=np.int64)
    ualloc = np.empty(n)
    u = np.empty(NU)
    U = np.empty(n)
    cstats = np.zeros((nch, kmax + 1, NSTAT))
    cll = np.zeros(nch)
    comp = np.zeros((kmax + 1, 8))
    info = np.empty(NINFO)
    mpar = np.empty_like(par)
    mstats = np.empty_like(stats)
    mz = np.empty_like(z)
    pu = np.empty(NU)
    amax = np.empty(n, dtype=np.int64)
    amax2 = np.empty(n, dtype=np.int64)
    amax3 = np.empty(n, dtype=np.int64)
    llc = np.empty(1)
    for it in range(it0, it0 + n_sweeps):
        ll = _sweep(rng, xs, ys, zs, xc, yc, zc, lj, c0, box, pri, logpk, kmax, tune, lib, libsd, jlib, jmodes,
                    kk, par, z, stats, hyp, newpar, newstats, idx, side, ualloc, u, U, cstats, cll, comp,
                    counts, info, mpar, mstats, mz, pu, amax, amax2, amax3, llc)
        k = kk[0]
        out_k[it] = k
        out_ll[it] = ll
        out_lp[it] = ll + _log_prior(k, par, hyp, pri, logpk)
        for q in range(hyp.shape[0]):
            out_hyp[it, q] = hyp[q]
        for q in range(NINFO):
            out_info[it, q] = info[q]
        if it >= burn and (it - burn) % thin == 0:
            d = (it - burn) // thin
            if d < out_par.shape[0]:
                out_par[d, :, :] = np.nan
                out_par[d, : k + 1, :NPAR] = par[: k + 1, :]
                for j in range(k + 1):
                    out_par[d, j, NPAR] = stats[j, 0]


# ----------------------------------------------------------------------------
# Python layer: the model and state objects, pure wrappers of the moves
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class PlaneModel:
    """Data and constants one chain needs (everything the kernels read).

    Attributes
    ----------
    xs, ys, zs : ndarray of shape (N,)
        Point coordinates (N = 0 when the likelihood is off).
    xc, yc, zc : ndarray of shape (N,)
        Coordinates relative to ``c0`` (for the sufficient statistics).
    lj : ndarray of shape (N,)
        Log density of each point under the junk component (weight excluded).
    c0 : ndarray of shape (3,)
    box : ndarray of shape (2, 3)
        Lower and upper corners of the means' uniform prior.
    pri : ndarray of shape (NPRI,)
        Prior constants (see ``P_*``; ``pri[P_FREE]`` 1 for the free-thickness family).
    logpk : ndarray of shape (k_max + 1,)
        Log prior of k (``-inf`` at 0).
    tune : ndarray of shape (NTUNE,)
        Split/merge proposal constants (see :data:`DEFAULT_TUNE`).
    junk_mean, junk_var : ndarray of shape (3,)
    priors : PlanePriors
    lib : ndarray of shape (L, NPAR)
        Candidate components of the junk birth's proposal (L = 0: move off).
    libsd : ndarray of shape (L, 6)
        Their proposal scales: sd of the horizontal and vertical mean, of the
        yaw, of log a, log b, log t.
    jlib : ndarray of shape (R, JLW)
        The mode jump's (k) library: one row per component of each mode (see ``JC`` ...;
        R = 0: the move is off).
    jmodes : ndarray of shape (M, 4)
        Its modes: first row in ``jlib``, k, the junk's Dirichlet parameter, constant.
    """

    xs: np.ndarray
    ys: np.ndarray
    zs: np.ndarray
    xc: np.ndarray
    yc: np.ndarray
    zc: np.ndarray
    lj: np.ndarray
    c0: np.ndarray
    box: np.ndarray
    pri: np.ndarray
    logpk: np.ndarray
    tune: np.ndarray
    junk_mean: np.ndarray
    junk_var: np.ndarray
    priors: PlanePriors
    lib: np.ndarray
    libsd: np.ndarray
    jlib: np.ndarray = field(default_factory=lambda: np.zeros((0, JLW)))
    jmodes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def k_max(self) -> int:
        """Largest k."""
        return int(self.priors.k_max)

    @property
    def thickness(self) -> str:
        """``"free"`` or ``"fixed"`` (t = gamma a)."""
        return THICKNESS[int(self.pri[P_FREE] != 0.0)]

    @property
    def n(self) -> int:
        """Number of points the likelihood sees."""
        return int(self.xs.shape[0])

    def points(self) -> np.ndarray:
        """The points, ndarray of shape (N, 3)."""
        return np.column_stack([self.xs, self.ys, self.zs])

    def kernel_args(self):
        """The model arrays in the order the kernels take them."""
        return (self.xs, self.ys, self.zs, self.xc, self.yc, self.zc, self.lj, self.c0, self.box, self.pri,
                self.logpk, self.k_max, self.tune, self.lib, self.libsd, self.jlib, self.jmodes)


def default_box(points, margin_rel: float = 0.1, margin_abs: float = 0.1) -> np.ndarray:
    """The data's bounding box enlarged by ``margin_rel * range + margin_abs`` per side.

    Returns
    -------
    ndarray of shape (2, 3)
    """
    X = np.asarray(points, dtype=float)
    lo = X.min(axis=0)
    hi = X.max(axis=0)
    m = margin_rel * (hi - lo) + margin_abs
    return np.array([lo - m, hi + m])


def log_k_prior(priors: PlanePriors) -> np.ndarray:
    """Log prior of k on 0..k_max: uniform, or Poisson(``k_poisson``) truncated to 1..k_max."""
    km = int(priors.k_max)
    lp = np.full(km + 1, -np.inf)
    ks = np.arange(1, km + 1)
    lam = float(getattr(priors, "k_poisson", 0.0))
    if lam > 0:
        v = ks * math.log(lam) - np.array([math.lgamma(k + 1.0) for k in ks])
    else:
        v = np.zeros(km)
    v = v - (np.max(v) + np.log(np.sum(np.exp(v - np.max(v)))))
    lp[1:] = v
    return lp


def make_model(points, priors: PlanePriors | None = None, *, box=None, junk=None, prior_only: bool = False,
               tune=None, thickness: str = "free", library=None) -> PlaneModel:
    """Build the :class:`PlaneModel` of a point set.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    priors : PlanePriors, optional
    box : ndarray of shape (2, 3), optional
        The means' prior box (default :func:`default_box`).
    junk : (mean (3,), var (3,)), optional
        The junk Gaussian (default: EM's, from the data).
    prior_only : bool
        Switch the likelihood off (the sampler then targets the prior).
    tune : ndarray of shape (NTUNE,), optional
        Split/merge proposal constants (default :data:`DEFAULT_TUNE`).
    thickness : {"free", "fixed"}
        ``"free"`` (default): each component's thickness t (variance along its
        normal) is a parameter with a truncated inverse-gamma prior
        (``priors.t_expected``, ``t_shape``, ``t_crit``) and a hierarchical
        scale; ``"fixed"``: the paper's t = gamma a.  With t tied to a, cutting a
        plane into collinear pieces makes each thinner and p(k) runs to k_max
        (docs/rjmcmc_plane.md §8); the free family is the one whose k means
        something.
    library : (ndarray (L, NPAR), ndarray (L, 6)), optional
        Candidates and scales of the junk birth/death move's proposal (see
        :func:`library_from_fits`); default none (the move is off).
    """
    from scipy.special import i0e

    if thickness not in THICKNESS:
        raise ValueError(f"thickness must be one of {THICKNESS}, got {thickness!r}")
    p = priors or PlanePriors()
    X = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
    if box is None:
        box = default_box(X)
    box = np.ascontiguousarray(np.asarray(box, dtype=np.float64))
    if junk is None:
        jm, jvar = junk_params(X, p)
    else:
        jm, jvar = (np.asarray(v, dtype=np.float64) for v in junk)
    c0 = X.mean(axis=0) if X.shape[0] else np.zeros(3)
    if prior_only:
        X = np.zeros((0, 3))
    lj = (-0.5 * (3 * math.log(2 * math.pi) + np.sum(np.log(jvar)))
          - 0.5 * np.sum((X - jm) ** 2 / jvar, axis=1)) if X.shape[0] else np.zeros(0)
    kappa = float(p.kappa_vis)
    lvnorm = math.log(math.pi) + math.log(i0e(kappa)) + kappa
    h_a = p.scale_h_rel / (p.a_shape * p.a_expected)
    h_b = p.scale_h_rel / (p.b_shape * p.b_expected)
    h_t = p.scale_h_rel / (p.t_shape * p.t_expected)
    pri = np.array([p.gamma, p.alpha, p.a_shape, p.a_crit, p.b_shape, p.b_crit, kappa, p.scale_g, h_a, h_b,
                    float(np.sum(np.log(box[1] - box[0]))), lvnorm,
                    1.0 if thickness == "free" else 0.0, p.t_shape, p.t_crit, h_t])
    if library is None:
        lib, libsd = np.zeros((0, NPAR)), np.ones((0, 6))
    else:
        lib, libsd = (np.ascontiguousarray(np.asarray(v, dtype=np.float64)) for v in library)
        if lib.ndim != 2 or lib.shape[1] != NPAR or libsd.shape != (lib.shape[0], 6):
            raise ValueError(f"library must be (L, {NPAR}) candidates and (L, 6) scales")
        if thickness == "fixed" and lib.shape[0]:
            lib = lib.copy()
            lib[:, T] = p.gamma * lib[:, A]
    tune = np.array(DEFAULT_TUNE if tune is None else tune, dtype=float)
    if tune.shape != (NTUNE,):
        raise ValueError(f"tune must have {NTUNE} entries, got {tune.shape}")
    Xc = X - c0

    def col(A_, i):
        return np.ascontiguousarray(A_[:, i])

    return PlaneModel(xs=col(X, 0), ys=col(X, 1), zs=col(X, 2), xc=col(Xc, 0), yc=col(Xc, 1), zc=col(Xc, 2),
                      lj=np.ascontiguousarray(lj), c0=np.ascontiguousarray(c0), box=box, pri=pri,
                      logpk=log_k_prior(p), tune=tune,
                      junk_mean=jm, junk_var=jvar, priors=p, lib=lib, libsd=libsd)


@dataclass
class PlaneState:
    """One state of the chain (see the module doc for the layout).

    Attributes
    ----------
    k : int
    par : ndarray of shape (k_max + 1, NPAR)
    z : ndarray of shape (N,), int64
    stats : ndarray of shape (k_max + 1, 8)
    hyp : ndarray of shape (3,)
        ``beta_a, beta_b, beta_t``.
    """

    k: int
    par: np.ndarray
    z: np.ndarray
    stats: np.ndarray
    hyp: np.ndarray

    def copy(self) -> "PlaneState":
        """A deep copy."""
        return PlaneState(int(self.k), self.par.copy(), self.z.copy(), self.stats.copy(), self.hyp.copy())

    def components(self) -> np.ndarray:
        """Object component rows, ndarray of shape (k, NPAR)."""
        return self.par[1:self.k + 1].copy()


@njit
def _stats_from_z(xc, yc, zc, z, k, stats):
    stats[:, :] = 0.0
    for i in range(xc.shape[0]):
        j = z[i]
        px, py, pz = xc[i], yc[i], zc[i]
        _add_stats(stats[j], px, py, pz, 1.0)


def make_state(model: PlaneModel, mu, theta, a, b, w_all, z=None, hyp=None, t=None) -> PlaneState:
    """Assemble a state from component arrays.

    Parameters
    ----------
    mu : ndarray of shape (k, 3)
    theta, a, b : ndarray of shape (k,)
    w_all : ndarray of shape (k + 1,)
        Weights, junk first (renormalised here).
    z : ndarray of shape (N,), optional
        Allocations (default: all junk).
    hyp : ndarray of shape (3,), optional
        ``beta_a, beta_b, beta_t`` (default: their conditional mean given a, b, t).
    t : ndarray of shape (k,), optional
        Thicknesses (free family; the fixed family uses gamma a).  Default: the
        point estimate ``(s_t t_expected + S_nn/2) / (s_t + n/2)`` from the
        scatter along each normal of the points allocated to it.
    """
    km = model.k_max
    k = int(np.shape(mu)[0])
    if not 1 <= k <= km:
        raise ValueError(f"k = {k} outside 1..{km}")
    par = np.full((km + 1, NPAR), np.nan)
    par[1:k + 1, 0:3] = mu
    par[1:k + 1, TH] = np.mod(theta, np.pi)
    par[1:k + 1, A] = np.maximum(a, model.pri[P_ACRIT])
    par[1:k + 1, B] = np.maximum(b, model.pri[P_BCRIT])
    w = np.maximum(np.asarray(w_all, dtype=float), 1e-12)
    par[:k + 1, W] = w / w.sum()
    par[1:k + 1, 0:3] = np.clip(par[1:k + 1, 0:3], model.box[0], model.box[1])
    z = np.zeros(model.n, dtype=np.int64) if z is None else np.ascontiguousarray(z, dtype=np.int64)
    stats = np.zeros((km + 1, NSTAT))
    _stats_from_z(model.xc, model.yc, model.zc, z, k, stats)
    pr = model.pri
    if pr[P_FREE] == 0.0:
        par[1:k + 1, T] = pr[P_GAMMA] * par[1:k + 1, A]
    elif t is not None:
        par[1:k + 1, T] = np.maximum(np.asarray(t, dtype=float), pr[P_TCRIT])
    else:
        pri_obj = model.priors
        for j in range(1, k + 1):
            sxx, sxy, syy, _ = _scatter(stats[j], par[j, MX], par[j, MY], par[j, MZ], model.c0)
            c, s_ = math.cos(par[j, TH]), math.sin(par[j, TH])
            snn = max(sxx * s_ * s_ - 2.0 * sxy * s_ * c + syy * c * c, 0.0)
            par[j, T] = max(pr[P_TCRIT], (pri_obj.t_shape * pri_obj.t_expected + 0.5 * snn)
                            / (pri_obj.t_shape + 0.5 * stats[j, 0]))
    if hyp is None:
        hyp = np.array([(pr[P_G] + k * pr[P_SA]) / (pr[P_HA] + np.sum(1 / par[1:k + 1, A])),
                        (pr[P_G] + k * pr[P_SB]) / (pr[P_HB] + np.sum(1 / par[1:k + 1, B])),
                        (pr[P_G] + k * pr[P_ST]) / (pr[P_HT] + np.sum(1 / par[1:k + 1, T]))])
    hyp = np.asarray(hyp, dtype=float).copy()
    if hyp.shape != (3,):
        raise ValueError(f"hyp must have 3 entries (beta_a, beta_b, beta_t), got {hyp.shape}")
    return PlaneState(k, par, z, stats, hyp)


def state_from_em(rng, model: PlaneModel, fit) -> PlaneState:
    """A start from a MAP-EM fit; allocations drawn from its responsibilities.

    Parameters
    ----------
    rng : numpy.random.Generator
    model : PlaneModel
    fit : bayesdock.em.EMResult
    """
    k = min(fit.k, model.k_max)
    order = np.argsort(-fit.weights)[:k]
    w_all = np.concatenate([[fit.junk_weight], fit.weights[order]])
    if model.n:
        lr = fit.log_responsibilities(model.points())
        keep = np.concatenate([[0], order + 1])
        lr = lr[:, keep]
        p = np.exp(lr - lr.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        u = rng.random(model.n)
        z = np.minimum((p.cumsum(axis=1) < u[:, None]).sum(axis=1), k).astype(np.int64)
    else:
        z = None
    # a free-thickness fit's own t (the fixed family's is gamma a; make_state re-estimates it from the scatter)
    t = np.asarray(fit.t)[order] if getattr(fit, "free", False) else None
    return make_state(model, fit.mu[order], fit.theta[order], fit.a[order], fit.b[order], w_all, z=z, t=t)


def library_from_fits(points, fits, priors: PlanePriors | None = None, *, sd_pos_rel: float = 0.1,
                      sd_pos_min: float = 0.03, sd_yaw: float = 0.05, sd_log: float = 0.3):
    """Candidates for the junk birth's proposal: every component of the given EM fits.

    Each candidate's thickness t is the scatter along its normal of the points
    it is most responsible for (floored at ``t_crit``); its position scales are
    ``max(sd_pos_min, sd_pos_rel * sqrt(a or b))``, yaw ``sd_yaw``, log sizes
    ``sd_log``.  Near-duplicates (same place, yaw and size within the scales)
    are kept once.

    Returns
    -------
    (ndarray of shape (L, NPAR), ndarray of shape (L, 6))
    """
    pr = priors or PlanePriors()
    X = np.asarray(points, dtype=float)
    rows, sds = [], []
    for f in fits:
        lab = f.labels(X) if X.shape[0] else np.full(0, -1)
        for j in range(f.k):
            r = np.full(NPAR, np.nan)
            r[MX:MZ + 1] = f.mu[j]
            r[TH] = float(np.mod(f.theta[j], np.pi))
            r[A] = max(float(f.a[j]), pr.a_crit)
            r[B] = max(float(f.b[j]), pr.b_crit)
            r[W] = float(f.weights[j])
            P = X[lab == j]
            if P.shape[0] >= 3:
                u = P[:, :2] - f.mu[j, :2]
                un = math.cos(r[TH]) * u[:, 1] - math.sin(r[TH]) * u[:, 0]
                r[T] = max(float(np.mean(un ** 2)), pr.t_crit)
                ud = math.cos(r[TH]) * u[:, 0] + math.sin(r[TH]) * u[:, 1]
                r[A] = max(float(np.mean(ud ** 2)), pr.a_crit)
            else:
                r[T] = max(pr.t_expected, pr.t_crit)
            sd = np.array([max(sd_pos_min, sd_pos_rel * math.sqrt(r[A])), max(sd_pos_min, sd_pos_rel * math.sqrt(r[B])),
                           sd_yaw, sd_log, sd_log, sd_log])
            dup = False
            for q, qs in zip(rows, sds):
                if (np.hypot(q[MX] - r[MX], q[MY] - r[MY]) < qs[0] and abs(q[MZ] - r[MZ]) < qs[1]
                        and abs((q[TH] - r[TH] + np.pi / 2) % np.pi - np.pi / 2) < sd_yaw
                        and abs(math.log(q[A] / r[A])) < sd_log and abs(math.log(q[B] / r[B])) < sd_log):
                    dup = True
                    break
            if not dup:
                rows.append(r)
                sds.append(sd)
    if not rows:
        return np.zeros((0, NPAR)), np.ones((0, 6))
    return np.array(rows), np.array(sds)


def state_from_prior(rng, model: PlaneModel) -> PlaneState:
    """A draw from the prior (allocations: all junk, or drawn from the weights if N > 0)."""
    pr = model.pri
    km = model.k_max
    pk = np.exp(model.logpk[1:])
    k = int(rng.choice(np.arange(1, km + 1), p=pk / pk.sum()))
    hyp = np.array([rng.gamma(pr[P_G], 1 / pr[P_HA]), rng.gamma(pr[P_G], 1 / pr[P_HB]),
                    rng.gamma(pr[P_G], 1 / pr[P_HT])])
    hyp = np.maximum(hyp, 1e-300)
    par = np.full((km + 1, NPAR), np.nan)
    row = np.empty(NPAR)
    for j in range(1, k + 1):
        _draw_prior_component(rng, hyp, pr, model.box, row)
        par[j] = row
    w = rng.dirichlet(np.full(k + 1, pr[P_ALPHA]))
    z = rng.choice(k + 1, size=model.n, p=w).astype(np.int64) if model.n else None
    return make_state(model, par[1:k + 1, 0:3], par[1:k + 1, TH], par[1:k + 1, A], par[1:k + 1, B], w, z=z,
                      hyp=hyp, t=par[1:k + 1, T])


def _info(move_id, accepted, log_ratio):
    mid = int(move_id)
    return {"move": MOVES[mid] if mid >= 0 else "none", "accepted": bool(accepted), "log_ratio": float(log_ratio)}


def _pri_of(family) -> np.ndarray:
    """The prior-constant vector of a :class:`PlaneModel`, or a gamma (fixed family) for the tests."""
    if isinstance(family, PlaneModel):
        return family.pri
    if np.ndim(family) == 0:  # a bare gamma: the fixed family
        pri = np.zeros(NPRI)
        pri[P_GAMMA] = float(family)
        return pri
    return np.asarray(family, dtype=float)


def split_transform(parent, u, family, tune=None, vertical=False):
    """The split map: children of ``parent`` given ``u``.

    Parameters
    ----------
    parent : ndarray of shape (NPAR,)
        ``(mx, my, mz, theta, a, b, w, t)``.
    u : ndarray of shape (NU,)
    family : PlaneModel or float
        The model (its thickness family and gamma), or a bare gamma for the
        fixed family.
    vertical : bool
        The vertical map (moment-matched along z; docs/rjmcmc_plane.md §14)
        instead of the horizontal one (§3).

    Returns
    -------
    c1, c2 : ndarray of shape (NPAR,), or None outside the map's domain
    log_jacobian : float
    """
    pri = _pri_of(family)
    tune = np.asarray(DEFAULT_TUNE if tune is None else tune, dtype=float)
    p = np.asarray(parent, dtype=float)
    u = np.asarray(u, dtype=float)
    c1 = np.empty(NPAR)
    c2 = np.empty(NPAR)
    v = int(bool(vertical))
    if not _split_map_any(p, u, pri, tune, c1, c2, v):
        return None, None, -np.inf
    return c1, c2, float(_split_logjac_any(p, u, pri, tune, v))


def merge_transform(c1, c2, family, tune=None, vertical=False):
    """The merge map (inverse of :func:`split_transform`), for either order of the pair.

    Returns
    -------
    parent : ndarray of shape (NPAR,)
    u : ndarray of shape (NU,)
    swapped : bool
        True if ``c2`` plays the first child.
    """
    pri = _pri_of(family)
    tune = np.asarray(DEFAULT_TUNE if tune is None else tune, dtype=float)
    c1 = np.asarray(c1, dtype=float)
    c2 = np.asarray(c2, dtype=float)
    p = np.empty(NPAR)
    u = np.empty(NU)
    v = int(bool(vertical))
    if _merge_map_any(c1, c2, pri, tune, p, u, v):
        return p, u, False
    if _merge_map_any(c2, c1, pri, tune, p, u, v):
        return p, u, True
    raise ValueError("pair cannot be merged (coincident means)")


def split_log_ratio(model: PlaneModel, state: PlaneState, j: int, u, ualloc):
    """Log acceptance ratio of splitting component ``j`` with ``u`` and allocation uniforms.

    Returns
    -------
    log_ratio : float
    proposed : PlaneState
        The proposed (k+1)-state (child 1 at row j, child 2 at row k+1).
    """
    s = state.copy()
    newpar = np.empty_like(s.par)
    newstats = np.empty_like(s.stats)
    idx = np.empty(model.n, dtype=np.int64)
    side = np.empty(model.n, dtype=np.int64)
    ualloc = np.ascontiguousarray(np.broadcast_to(np.asarray(ualloc, dtype=float), (model.n,)))
    lr, m = _split_core(model.xs, model.ys, model.zs, model.xc, model.yc, model.zc, s.z, s.k, s.par, s.stats,
                        s.hyp, model.pri, model.logpk, model.k_max, model.tune, model.box, int(j),
                        np.asarray(u, dtype=float), ualloc, newpar, newstats, idx, side, np.full(2 * NU + 1, -1.0))
    z = s.z.copy()
    z[idx[:m][side[:m] == 1]] = s.k + 1
    return float(lr), PlaneState(s.k + 1, newpar, z, newstats, s.hyp.copy())


def merge_log_ratio(model: PlaneModel, state: PlaneState, i: int, l: int):
    """Log acceptance ratio of merging the pair {i, l}, and the proposed (k-1)-state."""
    s = state.copy()
    newpar = np.empty_like(s.par)
    pu = np.empty(NU)
    lr, order = _merge_core(model.xs, model.ys, model.zs, s.z, s.k, s.par, s.stats, s.hyp, model.pri,
                            model.logpk, model.k_max, model.tune, int(i), int(l), newpar, pu)
    lo, hi = min(i, l), max(i, l)
    z = s.z.copy()
    stats = s.stats.copy()
    stats[lo] += stats[hi]
    z[z == hi] = lo
    stats[hi] = 0.0
    _remove_row(z, s.k, newpar, stats, hi)
    return float(lr), PlaneState(s.k - 1, newpar, z, stats, s.hyp.copy())


def _mix_ll(model: PlaneModel, k: int, par):
    amax = np.empty(model.n, dtype=np.int64)
    return float(_mix_pass(model.xs, model.ys, model.zs, model.lj, int(k), par, amax)), amax


def collapsed_split_log_ratio(model: PlaneModel, state: PlaneState, j: int, u, vertical: bool = False):
    """Log ratio of the collapsed split (i) of component ``j`` with ``u``, and the proposed parameters.

    Returns
    -------
    log_ratio : float
    k : int
        The proposed k (``state.k + 1``).
    par : ndarray
        Its parameters (child 1 at row j, child 2 at row k+1); the
        allocations are not part of the move (they are redrawn after it).
    """
    v = int(bool(vertical))
    ll0, amax = _mix_ll(model, state.k, state.par)
    idx = np.empty(model.n, dtype=np.int64)
    m = _points_of(amax, int(j), idx)
    dd = np.empty(2 * NU + 1)
    _cdd_fill(model.xs, model.ys, model.zs, idx, m, state.par[int(j)], model.pri, model.tune, dd, v)
    newpar = np.empty_like(state.par)
    lr, _ = _csplit_core(model.xs, model.ys, model.zs, model.lj, state.k, state.par, state.hyp, model.pri,
                         model.logpk, model.k_max, model.tune, model.box, int(j), np.asarray(u, dtype=float), ll0,
                         dd, newpar, np.empty(model.n, dtype=np.int64), v)
    return float(lr), state.k + 1, newpar


def collapsed_merge_log_ratio(model: PlaneModel, state: PlaneState, i: int, l: int, vertical: bool = False):
    """Log ratio of the collapsed merge (i) of the pair {i, l}, the proposed k and parameters, and the
    split variables ``u`` of the reverse split."""
    ll0, _ = _mix_ll(model, state.k, state.par)
    mpar = np.empty_like(state.par)
    pu = np.empty(NU)
    lr, _ = _cmerge_core(model.xs, model.ys, model.zs, model.lj, state.k, state.par, state.hyp, model.pri,
                         model.logpk, model.k_max, model.tune, int(i), int(l), ll0, mpar, pu,
                         np.empty(model.n, dtype=np.int64), np.empty(model.n, dtype=np.int64), int(bool(vertical)))
    return float(lr), state.k - 1, mpar, pu


def collapsed_repartition_log_ratio(model: PlaneModel, state: PlaneState, i: int, l: int, u,
                                    vmerge: bool = False, vsplit: bool = False):
    """Log ratio of the collapsed re-partition (j) of the pair {i, l} with the re-split's ``u``
    (the merge by the vertical map if ``vmerge``, the split if ``vsplit``).

    Returns ``(log ratio, par, pu)``: the proposed parameters (same k; children at rows
    min(i, l) and k) and the u that splits the merged parent back into the pair.
    """
    n = model.n
    ll0, _ = _mix_ll(model, state.k, state.par)
    mpar = np.empty_like(state.par)
    newpar = np.empty_like(state.par)
    pu = np.empty(NU)
    lr, _ = _crepart_core(model.xs, model.ys, model.zs, model.lj, state.k, state.par, state.hyp, model.pri,
                          model.logpk, model.k_max, model.tune, model.box, int(i), int(l),
                          np.array(u, dtype=float), ll0, mpar, pu, newpar, np.empty(n, dtype=np.int64),
                          np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), None, int(bool(vmerge)),
                          int(bool(vsplit)))
    return float(lr), newpar, pu


def _collapsed_setup(model: PlaneModel, state: PlaneState):
    """A copy of ``state`` and the scratch of a move on the collapsed target: ``(s, kk, counts, llc, amax)``
    with the copy's mixture log likelihood in ``llc[0]`` and its most probable components in ``amax``."""
    s = state.copy()
    kk = np.array([s.k], dtype=np.int64)
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    llc = np.empty(1)
    amax = np.empty(model.n, dtype=np.int64)
    llc[0] = _mix_pass(model.xs, model.ys, model.zs, model.lj, s.k, s.par, amax)
    return s, kk, counts, llc, amax


def collapsed_move(rng, model: PlaneModel, state: PlaneState):
    """One collapsed split-or-merge (i), then (if accepted) the allocations redrawn given the new
    parameters (the Gibbs step that makes the pair a valid kernel on the joint). Returns
    ``(new state, info)``; the input is not changed."""
    s, kk, counts, llc, amax = _collapsed_setup(model, state)
    n = model.n
    mid, acc, lr = _collapsed_split_merge(rng, model.xs, model.ys, model.zs, model.lj, kk, s.par, s.hyp, model.pri,
                                          model.logpk, model.k_max, model.tune, model.box, llc, amax,
                                          np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(NU),
                                          np.empty_like(s.par), counts)
    s.k = int(kk[0])
    if acc:
        s, _ = allocation_move(rng, model, s)
    return s, _info(mid, acc, lr)


# ----------------------------------------------------------------------------
# the mode jump (k): its library from pilot runs, and pure wrappers
# ----------------------------------------------------------------------------

#: the mode jump's proposal scales: the pilot draws' sds times this
JUMP_INFLATE = 1.2
#: the Dirichlet concentration of the weights: the pilot's (method of moments) times this
JUMP_CONC = 0.7
#: fewest pilot draws with the pilot's most frequent k for a mode to be kept
JUMP_MIN_DRAWS = 20


def _place_distance(rows, ref):
    """Squared distances between the centres of ``rows`` (k, NPAR) and ``ref`` (k2, NPAR): (k, k2)."""
    return ((rows[:, None, MX:MZ + 1] - ref[None, :, MX:MZ + 1]) ** 2).sum(axis=2)


def mode_marginals(par):
    """One mode's per-component marginals from a run's kept draws ``par`` (S, k_max + 1, >= NPAR).

    The draws with the run's most frequent k, relabelled to the last of them by place
    (:func:`samplers.families.labelling.match` on :func:`_place_distance`: a leg's yaw is noise), give per
    component its centre (mean place, axial mean yaw, mean
    log a, log b, log t) and marginal sds (along the centre's d, n and z, of the yaw, of the
    three log sizes), and the weights their means and Dirichlet concentration (method of
    moments, the median over the weights).  Used by :func:`jump_library` and
    ``benchmarks/rj_jump_probe.py``.

    Returns
    -------
    dict or None
        ``k``, ``draws`` (how many had that k), ``centre`` (k, 7), ``sd`` (k, 7),
        ``weight_mean`` (k + 1,), ``concentration``; None without draws.
    """
    par = np.asarray(par)
    ks = np.sum(np.isfinite(par[:, 1:, W]), axis=1)
    if ks.size == 0:
        return None
    vals, cnt = np.unique(ks, return_counts=True)
    k = int(vals[np.argmax(cnt)])
    if k < 1:
        return None
    sel = par[ks == k, :k + 1, :NPAR]
    ref = sel[-1, 1:]
    D = np.empty_like(sel)
    for s_ in range(sel.shape[0]):
        D[s_, 0] = sel[s_, 0]
        D[s_, 1:] = sel[s_, 1:][match(sel[s_, 1:], ref, _place_distance)[0]]
    w = D[:, :, W]
    wm = w.mean(axis=0)
    wv = np.maximum(w.var(axis=0), 1e-300)
    centre = np.empty((k, 7))
    sd = np.empty((k, 7))
    for l in range(k):
        C = D[:, l + 1]
        th = float(np.mod(np.angle(np.mean(np.exp(2j * C[:, TH]))) / 2, np.pi))
        centre[l, 0:3] = C[:, MX:MZ + 1].mean(axis=0)
        centre[l, 3] = th
        ct, st = math.cos(th), math.sin(th)
        dx, dy = C[:, MX] - centre[l, 0], C[:, MY] - centre[l, 1]
        dth = (C[:, TH] - th + np.pi / 2) % np.pi - np.pi / 2
        sd[l, 0:4] = [np.std(ct * dx + st * dy), np.std(-st * dx + ct * dy), np.std(C[:, MZ]),
                      np.sqrt(np.mean(dth ** 2))]
        for q, col in enumerate((A, B, T)):
            lv = np.log(C[:, col])
            centre[l, 4 + q] = float(lv.mean())
            sd[l, 4 + q] = float(np.std(lv))
    return {"k": k, "draws": int(sel.shape[0]), "centre": centre, "sd": sd, "weight_mean": wm,
            "concentration": float(np.median(wm * (1 - wm) / wv - 1.0))}


def jump_library(model: PlaneModel, runs, *, inflate: float = JUMP_INFLATE, conc: float = JUMP_CONC,
                 min_draws: int = JUMP_MIN_DRAWS):
    """The mode jump's library from pilot runs (docs/rjmcmc_plane.md §15).

    Each run (a :func:`run_chain` output whose kept draws sit in one mode) gives one mode
    from its :func:`mode_marginals`: per component the centre (the log sizes' kept at or
    above their floors) and scales (the marginal sds times ``inflate``, floored); the
    weights get a Dirichlet whose concentration is the draws' times ``conc``.  A run with
    fewer than ``min_draws`` draws at its most frequent k, or k above ``JUMP_KMAX``, is
    left out.

    Returns
    -------
    (ndarray of shape (R, JLW), ndarray of shape (M, 4))
        Library rows and mode rows (:class:`PlaneModel` ``jlib``, ``jmodes``).
    """
    from scipy.special import i0e, log_ndtr

    pri = model.pri
    free = pri[P_FREE] != 0.0
    crit = (pri[P_ACRIT], pri[P_BCRIT], pri[P_TCRIT])
    rows, modes = [], []
    for run in runs:
        mm = mode_marginals(run["par"])
        if mm is None or mm["draws"] < min_draws or mm["k"] > JUMP_KMAX:
            continue
        k = mm["k"]
        alpha = np.maximum(conc * max(mm["concentration"], 1.0) * mm["weight_mean"], 0.5)
        off = len(rows)
        for l in range(k):
            r = np.zeros(JLW)
            r[JC:JC + 7] = mm["centre"][l]
            sd = mm["sd"][l].copy()
            if not free:  # t = gamma a: no t in the proposal
                r[JC + 6] = 0.0
                sd[6] = 0.0
            for q in range(3 if free else 2):
                r[JC + 4 + q] = max(r[JC + 4 + q], math.log(crit[q]))
            sd = np.maximum(inflate * sd, [1e-4, 1e-4, 1e-4, 1e-3, 0.01, 0.01, 0.01])
            r[JS:JS + 7] = sd
            kap = min(1.0 / (4.0 * sd[3] ** 2), 1e5)
            r[JKAPPA] = kap
            k0 = (-3 * _HALF_LOG_2PI - math.log(sd[0] * sd[1] * sd[2])
                  - (math.log(math.pi) + math.log(i0e(kap)) + kap))
            for q in range(3 if free else 2):
                z = (math.log(crit[q]) - r[JC + 4 + q]) / sd[4 + q]
                k0 += -_HALF_LOG_2PI - math.log(sd[4 + q]) - float(log_ndtr(-z))
            r[JK0] = k0
            r[JALPHA] = alpha[l + 1]
            rows.append(r)
        modes.append([off, k, alpha[0], math.lgamma(alpha.sum()) - math.lgamma(alpha[0]) - math.lgamma(k + 1.0)])
    if not modes:
        return np.zeros((0, JLW)), np.zeros((0, 4))
    return np.array(rows), np.array(modes, dtype=float)


def with_jump(model: PlaneModel, library, attempts: int = 1) -> PlaneModel:
    """``model`` with the mode jump (k) on: ``library`` from :func:`jump_library`, ``attempts`` per sweep."""
    jlib, jmodes = (np.ascontiguousarray(np.asarray(v, dtype=np.float64)) for v in library)
    if jlib.ndim != 2 or jlib.shape[1] != JLW or jmodes.ndim != 2 or jmodes.shape[1] != 4:
        raise ValueError(f"jump library must be (R, {JLW}) rows and (M, 4) modes")
    # the kernels do not check bounds: a mode must fit the state arrays and its rows the library,
    # and the sizes' centres must sit at or above their floors (the draws' rejection step needs it)
    pri = model.pri
    floors = np.log([pri[P_ACRIT], pri[P_BCRIT], pri[P_TCRIT] if pri[P_FREE] != 0.0 else 1e-300])
    for m, (off, k, a0, _) in enumerate(jmodes):
        k, off = int(k), int(off)
        if not (1 <= k <= min(model.k_max, JUMP_KMAX)) or off < 0 or off + k > jlib.shape[0] or not a0 > 0:
            raise ValueError(f"jump library mode {m}: k = {k} (must be 1..{min(model.k_max, JUMP_KMAX)}), "
                             f"rows {off}..{off + k - 1} of {jlib.shape[0]}, junk alpha {a0}")
        rows = jlib[off:off + k]
        if np.any(rows[:, JC + 4:JC + 7] < floors) or np.any(rows[:, JS:JS + 7] <= 0) or np.any(rows[:, JALPHA] <= 0):
            raise ValueError(f"jump library mode {m}: a size centre below its floor, or a scale or alpha <= 0")
    tune = model.tune.copy()
    tune[T_JUMP] = float(attempts) if jmodes.shape[0] else 0.0
    return replace(model, jlib=jlib, jmodes=jmodes, tune=tune)


def jump_log_q(model: PlaneModel, k: int, par) -> float:
    """Log density of the state ``(k, par)`` under the mode jump's proposal (-inf off its support)."""
    return float(_jump_logq(np.asarray(par, dtype=float), int(k), model.jlib, model.jmodes, model.pri))


def jump_draw(rng, model: PlaneModel, mode: int):
    """A draw ``(k, par)`` from mode ``mode`` of the mode jump's proposal."""
    out = np.full((model.k_max + 1, NPAR), np.nan)
    k = _jump_draw(rng, model.jlib, model.jmodes, int(mode), model.pri, out)
    return int(k), out


def mode_jump_log_ratio(model: PlaneModel, state: PlaneState, k2: int, par2) -> float:
    """Log ratio of the mode jump (k) from ``state`` to the parameters ``(k2, par2)`` (allocations summed out)."""
    ll0, _ = _mix_ll(model, state.k, state.par)
    lr, _ = _modejump_core(model.xs, model.ys, model.zs, model.lj, state.k, state.par, state.hyp, model.pri,
                           model.logpk, model.box, model.jlib, model.jmodes, ll0, int(k2),
                           np.ascontiguousarray(par2, dtype=float), np.empty(model.n, dtype=np.int64))
    return float(lr)


def mode_jump_move(rng, model: PlaneModel, state: PlaneState):
    """One mode jump (k), then (if accepted) the allocations redrawn. Returns ``(new state, info)``."""
    s, kk, counts, llc, amax = _collapsed_setup(model, state)
    n = model.n
    acc, lr = _modejump(rng, model.xs, model.ys, model.zs, model.lj, kk, s.par, s.hyp, model.pri, model.logpk,
                        model.k_max, model.box, model.jlib, model.jmodes, llc, amax,
                        np.empty(n, dtype=np.int64), np.empty_like(s.par), counts)
    s.k = int(kk[0])
    if acc:
        s, _ = allocation_move(rng, model, s)
    return s, _info(M_JUMP, acc, lr)


def _scratch(model, state):
    n = model.n
    return (np.empty_like(state.par), np.empty_like(state.stats), np.empty(n, dtype=np.int64),
            np.empty(n, dtype=np.int64), np.empty(n), np.empty(NU))


def _jump_move(state: PlaneState, call):
    """Run one compiled jump kernel on a copy of ``state``: ``call(s, kk, counts, info)``
    writes the new k into ``kk`` and (move id, accepted, log ratio) into ``info``."""
    s = state.copy()
    kk = np.array([s.k], dtype=np.int64)
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    info = np.empty(3)
    call(s, kk, counts, info)
    s.k = int(kk[0])
    return s, _info(info[0], info[1], info[2])


def split_move(rng, model: PlaneModel, state: PlaneState):
    """Split-or-merge move (e). Returns ``(new state, info)``; the input is not changed."""
    return _jump_move(state, lambda s, kk, counts, info: _split_merge(
        rng, model.xs, model.ys, model.zs, model.xc, model.yc, model.zc, s.z, kk, s.par, s.stats, s.hyp,
        model.pri, model.logpk, model.k_max, model.tune, model.box, *_scratch(model, s), counts, info))


#: split and merge are one move (split with probability b_k, else merge)
merge_move = split_move


def birth_move(rng, model: PlaneModel, state: PlaneState):
    """Birth-or-death move (f). Returns ``(new state, info)``; the input is not changed."""
    return _jump_move(state, lambda s, kk, counts, info: _birth_death(
        rng, s.z, kk, s.par, s.stats, s.hyp, model.pri, model.logpk, model.k_max, model.box, float(model.n),
        counts, info))


#: birth and death are one move (birth with probability b_k, else death)
death_move = birth_move


def sweep(rng, model: PlaneModel, state: PlaneState):
    """One full sweep. Returns ``(new state, info)`` with the log likelihood and move records."""
    s = state.copy()
    kk = np.array([s.k], dtype=np.int64)
    n = model.n
    nch = max(1, -(-n // CHUNK))
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    info = np.empty(NINFO)
    km = model.k_max
    ll = _sweep(rng, *model.kernel_args(), kk, s.par, s.z, s.stats, s.hyp, *_scratch(model, s), np.empty(n),
                np.zeros((nch, km + 1, NSTAT)), np.zeros(nch), np.zeros((km + 1, 8)), counts, info,
                np.empty_like(s.par), np.empty_like(s.stats), np.empty_like(s.z), np.empty(NU),
                np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64),
                np.empty(1))
    s.k = int(kk[0])
    return s, {"log_lik": float(ll), "split_merge": _info(*info[0:3]), "birth_death": _info(*info[3:6]),
               "merge_split": _info(*info[6:9]), "junk": _info(*info[9:12]),
               "collapsed": {**_info(info[12], info[13] > 0, info[14]), "accepted_fraction": float(info[13])},
               "mode_jump": {**_info(info[15], info[16] > 0, info[17]), "accepted_fraction": float(info[16])},
               "counts": counts}


def log_posterior(model: PlaneModel, state: PlaneState) -> float:
    """Log prior of the state's parameters plus the mixture log likelihood (z integrated out)."""
    from scipy.special import logsumexp

    k = state.k
    lp = float(_log_prior(k, state.par, state.hyp, model.pri, model.logpk))
    if model.n:
        X = model.points()
        comp = state.par[1:k + 1]
        u = X[:, None, :] - comp[None, :, 0:3]
        c, s = np.cos(comp[:, TH]), np.sin(comp[:, TH])
        ud = c * u[..., 0] + s * u[..., 1]
        un = c * u[..., 1] - s * u[..., 0]
        lf = (-0.5 * (3 * math.log(2 * math.pi) + np.log(comp[:, A]) + np.log(comp[:, T]) + np.log(comp[:, B]))
              - 0.5 * (ud ** 2 / comp[:, A] + un ** 2 / comp[:, T] + u[..., 2] ** 2 / comp[:, B]))
        lf = lf + np.log(comp[:, W])
        lf = np.column_stack([model.lj + math.log(state.par[0, W]), lf])
        lp += float(np.sum(logsumexp(lf, axis=1)))
    return lp


def run_chain(rng, model: PlaneModel, state: PlaneState, sweeps: int, *, burn: int = 0, thin: int = 1,
              report=None, block: int = 200) -> dict:
    """Run one chain from ``state``; the compiled loop runs in blocks of ``block`` sweeps.

    Parameters
    ----------
    rng : numpy.random.Generator
    model : PlaneModel
    state : PlaneState
        The start (not changed).
    sweeps : int
    burn, thin : int
        Parameter draws are kept from sweep ``burn`` on, every ``thin``-th.
    report : callable, optional
        ``report(n)`` after each block of ``n`` sweeps (progress).

    Returns
    -------
    dict
        ``k`` (S,), ``log_lik`` (S,), ``log_post`` (S,), ``hyp`` (S, 3),
        ``info`` (S, 9) (split/merge, birth/death, merge-split: move id,
        accepted, log ratio), ``par`` (D, k_max + 1, NPAR + 1) kept draws (the last column
        ``N_ALLOC`` the points allocated to each row), ``counts`` (NMOVES, 2)
        proposed/accepted per move, ``state`` the final PlaneState.
    """
    s = state.copy()
    kk = np.array([s.k], dtype=np.int64)
    km = model.k_max
    nd = max(0, -(-(sweeps - burn) // thin)) if sweeps > burn else 0
    out = {
        "k": np.zeros(sweeps, dtype=np.int64), "log_lik": np.zeros(sweeps), "log_post": np.zeros(sweeps),
        "hyp": np.zeros((sweeps, s.hyp.shape[0])), "info": np.zeros((sweeps, NINFO)),
        "par": np.full((nd, km + 1, NPAR + 1), np.nan), "counts": np.zeros((NMOVES, 2), dtype=np.int64),
    }
    it = 0
    while it < sweeps:
        nb = min(block, sweeps - it)
        _run(rng, *model.kernel_args(), kk, s.par, s.z, s.stats, s.hyp, it, nb, burn, thin, out["k"],
             out["log_lik"], out["log_post"], out["hyp"], out["par"], out["info"], out["counts"])
        it += nb
        if report is not None:
            report(nb)
    s.k = int(kk[0])
    out["state"] = s
    return out


def weights_move(rng, model: PlaneModel, state: PlaneState):
    """(a) Gibbs update of the weights. Returns ``(new state, info)``; the input is not changed."""
    s = state.copy()
    _gibbs_weights(rng, s.k, s.par, s.stats, model.pri)
    return s, _info(M_WEIGHTS, True, 0.0)


def components_move(rng, model: PlaneModel, state: PlaneState):
    """(b) means (MH), yaws, a, b (Gibbs) of every component. Returns ``(new state, info)``;
    ``info["counts"]`` holds the proposed/accepted counts (the means' acceptance)."""
    s = state.copy()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    _update_components(rng, s.k, s.par, s.stats, s.hyp, model.pri, model.box, model.c0, counts)
    # the yaw and size updates are Gibbs (always accepted); the means' MH
    # acceptances are in counts[M_MEAN]
    info = _info(M_MEAN, True, np.nan)
    info["counts"] = counts
    return s, info


def hyper_move(rng, model: PlaneModel, state: PlaneState):
    """(d) MH updates of beta_a, beta_b (and beta_t). Returns ``(new state, info)``."""
    s = state.copy()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    _update_hyper(rng, s.k, s.par, s.hyp, model.pri, counts)
    info = _info(M_BETA_A, counts[M_BETA_A, 1] > 0, np.nan)
    info["counts"] = counts
    return s, info


def allocation_move(rng, model: PlaneModel, state: PlaneState):
    """(c) Gibbs update of all allocations. Returns ``(new state, info)`` with the log likelihood."""
    s = state.copy()
    n = model.n
    nch = max(1, -(-n // CHUNK))
    km = model.k_max
    ll = _alloc_pass(rng, model.xs, model.ys, model.zs, model.xc, model.yc, model.zc, model.lj, s.z, s.k, s.par,
                     s.stats, model.pri, np.empty(n), np.zeros((nch, km + 1, NSTAT)), np.zeros(nch),
                     np.zeros((km + 1, 8)))
    info = _info(M_ALLOC, True, 0.0)
    info["log_lik"] = float(ll)
    return s, info


def junk_birth_log_ratio(model: PlaneModel, state: PlaneState, row, wstar: float, ualloc):
    """Log ratio of a junk birth of component ``row`` (NPAR,) with weight ``wstar`` and the proposed state.

    ``ualloc`` are the uniforms of the junk's points (ascending point order).
    """
    s = state.copy()
    n = model.n
    idx = np.empty(n, dtype=np.int64)
    side = np.empty(n, dtype=np.int64)
    ua = np.ascontiguousarray(np.broadcast_to(np.asarray(ualloc, dtype=float), (n,)))
    row = np.asarray(row, dtype=float).copy()
    _tie_thickness(row, model.pri)
    lr, m = _jbirth_core(model.xs, model.ys, model.zs, model.lj, s.z, s.k, s.par, s.hyp, model.pri, model.logpk,
                         model.k_max, model.box, model.lib, model.libsd, row, float(wstar), ua, idx, side)
    par = s.par.copy()
    par[:s.k + 1, W] *= 1.0 - wstar
    par[s.k + 1] = row
    par[s.k + 1, W] = wstar
    z = s.z.copy()
    z[idx[:m][side[:m] == 1]] = s.k + 1
    stats = np.zeros_like(s.stats)
    _stats_from_z(model.xc, model.yc, model.zc, z, s.k + 1, stats)
    return float(lr), PlaneState(s.k + 1, par, z, stats, s.hyp.copy())


def junk_death_log_ratio(model: PlaneModel, state: PlaneState, r: int) -> float:
    """Log ratio of giving component ``r``'s points back to the junk."""
    return float(_jdeath_core(model.xs, model.ys, model.zs, model.lj, state.z, state.k, state.par, state.hyp,
                              model.pri, model.logpk, model.k_max, model.lib, model.libsd, int(r)))


def junk_move(rng, model: PlaneModel, state: PlaneState):
    """Junk birth-or-death move (h). Returns ``(new state, info)``; the input is not changed."""
    n = model.n
    return _jump_move(state, lambda s, kk, counts, info: _junk_move(
        rng, model.xs, model.ys, model.zs, model.xc, model.yc, model.zc, model.lj, s.z, kk, s.par, s.stats, s.hyp,
        model.pri, model.logpk, model.k_max, model.box, model.lib, model.libsd, np.empty(n, dtype=np.int64),
        np.empty(n, dtype=np.int64), np.empty(n), counts, info))


def merge_split_move(rng, model: PlaneModel, state: PlaneState):
    """(g) fixed-k merge-then-split. Returns ``(new state, info)``; the input is not changed."""

    def call(s, kk, counts, info):
        newpar, newstats, idx, side, ualloc, u = _scratch(model, s)
        _merge_split(rng, model.xs, model.ys, model.zs, model.xc, model.yc, model.zc, s.z, kk, s.par, s.stats,
                     s.hyp, model.pri, model.logpk, model.k_max, model.tune, model.box, np.empty_like(s.par),
                     np.empty_like(s.stats), np.empty_like(s.z), newpar, newstats, idx, side, ualloc, u,
                     np.empty(NU), counts, info)

    return _jump_move(state, call)
