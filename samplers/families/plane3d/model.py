"""The model and state objects (:class:`PlaneModel`, :class:`PlaneState`) and the ways to build them:
from the data and the priors, from an EM fit, from the prior; the junk birth's library; the
per-draw pointwise log likelihood."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bayesdock.em import junk_params
from bayesdock.jit import njit_exact as njit
from bayesdock.priors import PlanePriors
from samplers.families.plane3d.density import add_stats, pointwise_kernel
from samplers.families.plane3d.layout import (
    DEFAULT_TUNE,
    JLW,
    MX,
    MY,
    MZ,
    NPAR,
    NSTAT,
    NTUNE,
    P_ACRIT,
    P_ALPHA,
    P_BCRIT,
    P_FREE,
    P_G,
    P_GAMMA,
    P_HA,
    P_HB,
    P_HT,
    P_SA,
    P_SB,
    P_ST,
    P_TCRIT,
    TH,
    THICKNESS,
    A,
    B,
    Chain,
    Data,
    Prior,
    Proposal,
    T,
    W,
)
from samplers.families.plane3d.moves.birthdeath import draw_prior_component
from samplers.families.plane3d.moves.fixed import scatter
from samplers.families.plane3d.prior import log_k_prior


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
        pointwise_kernel(model.kernel_inputs()[0], par, out)
    return out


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

    def kernel_inputs(self) -> tuple[Data, Prior, Proposal]:
        """The model's arrays as the kernels take them: ``(data, prior, proposal)``."""
        return (Data(self.xs, self.ys, self.zs, self.xc, self.yc, self.zc, self.lj, self.c0),
                Prior(self.pri, self.logpk, self.k_max, self.box),
                Proposal(self.tune, self.lib, self.libsd, self.jlib, self.jmodes))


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

    def chain(self) -> Chain:
        """The state as the kernels take it (its arrays, not copies; k in a new one-element array:
        read it back with ``state.k = int(chain.kk[0])`` after a kernel changed it)."""
        return Chain(np.array([self.k], dtype=np.int64), self.par, self.z, self.stats, self.hyp)


@njit
def stats_from_z(xc, yc, zc, z, k, stats):
    """The sufficient statistics ``stats`` (k_max + 1, NSTAT) of the allocations ``z`` (rows 0..k)."""
    stats[:, :] = 0.0
    for i in range(xc.shape[0]):
        j = z[i]
        px, py, pz = xc[i], yc[i], zc[i]
        add_stats(stats[j], px, py, pz, 1.0)


def make_state(model: PlaneModel, mu, theta, a, b, w_all, *, z=None, hyp=None, t=None) -> PlaneState:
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
    stats_from_z(model.xc, model.yc, model.zc, z, k, stats)
    pr = model.pri
    if pr[P_FREE] == 0.0:
        par[1:k + 1, T] = pr[P_GAMMA] * par[1:k + 1, A]
    elif t is not None:
        par[1:k + 1, T] = np.maximum(np.asarray(t, dtype=float), pr[P_TCRIT])
    else:
        pri_obj = model.priors
        for j in range(1, k + 1):
            sxx, sxy, syy, _ = scatter(stats[j], par[j, MX], par[j, MY], par[j, MZ], model.c0)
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
        draw_prior_component(rng, hyp, pr, model.box, row)
        par[j] = row
    w = rng.dirichlet(np.full(k + 1, pr[P_ALPHA]))
    z = rng.choice(k + 1, size=model.n, p=w).astype(np.int64) if model.n else None
    return make_state(model, par[1:k + 1, 0:3], par[1:k + 1, TH], par[1:k + 1, A], par[1:k + 1, B], w, z=z,
                      hyp=hyp, t=par[1:k + 1, T])
