r"""MAP-EM for the sensor-space patch family (``docs/patch_model.md`` §5), compiled with Numba.

One iteration:

1. **E-step** (:func:`samplers.families.patch.density.refresh`): every normaliser, every
   component's density at every point, the log likelihood; responsibilities
   :math:`R_{nj} = w_j p_j(x_n) / \sum_l w_l p_l(x_n)`.
2. **Conditional M-steps**, a GEM sequence on
   :math:`Q(\Theta) = \sum_n \sum_l R_{nl} \log w_l p_l(x_n \mid \Theta) + \log p(\Theta)`:
   each step changes one group of one component's parameters only if Q increases, so the log
   posterior never decreases (:math:`\log p(\Theta \mid x) - \log p(\Theta_{old} \mid x) \ge
   Q(\Theta) - Q(\Theta_{old})`):

   * weights: :math:`w_l \propto \sum_n R_{nl} + \alpha - 1` (closed form);
   * t: closed form, :math:`t = (S + 2\beta_t) / (n_j + 2 s_t + 2)`, S the weighted squared
     range residuals (t enters nothing else);
   * the plane: the weighted least-squares line of the component's points as a candidate, then
     a golden-section refinement of the yaw on Q (the offset refitted at each yaw);
   * each of the four edges by a golden-section maximisation of Q, bracketed about the
     outermost point the component holds;
   * the detection falloff :math:`\kappa` by golden section (every normaliser changes).

   A change of component j changes Q only through the points whose footprint it touches (its
   *zone*) and the normalisers of j and of the components it overlaps, so each trial is
   scored on the zone alone, plus the normalisers' change times the rest of each component's
   responsibility mass.

Everything runs on one thread, so a fit depends on its starts alone, not on the thread count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from bayesdock.errors import InputError
from bayesdock.jit import njit_exact as njit
from samplers.families.patch import density as dens_mod
from samplers.families.patch.density import geometry, refresh
from samplers.families.patch.em_search import Caches, Fit, Norms
from samplers.families.patch.em_steps import point_xyz, update_component
from samplers.families.patch.layout import NCOL, NGEO, NGLOB, Col, Glob
from samplers.families.patch.prior import log_prior_state

__all__ = ["PatchFit", "fit_em", "em_iterate", "GOLDEN_STEPS", "from_gaussian", "em_args", "EMWorkspace",
           "fill_responsibilities"]

#: golden-section steps per one-dimensional maximisation (the bracket shrinks by 0.618 each)
GOLDEN_STEPS = 9

#: EM stops when an iteration gains less than this (nats of log posterior)
TOL = 0.02


@dataclass
class EMWorkspace:
    """Scratch arrays of one fit (allocated once)."""

    k: int
    n: int

    def __post_init__(self):
        k = max(self.k, 1)
        self.geo = np.zeros((k, NGEO))
        self.geo_old = np.zeros((k, NGEO))
        self.norm = Norms(n=np.zeros(k), F=np.zeros(k), P=np.zeros((k, k)), T=np.zeros((k, k, k)))
        self.norm_old = Norms(n=np.zeros(k), F=np.zeros(k), P=np.zeros((k, k)), T=np.zeros((k, k, k)))
        self.dens = np.zeros((self.n, k + 1))
        self.tot = np.zeros(self.n)
        self.idx = np.zeros(k, np.int64)
        self.rho = np.zeros(k)
        self.hp = np.zeros(k)
        self.v = np.zeros(k)
        self.lbuf = np.zeros(k)
        self.cols = np.zeros(k + 1, np.bool_)


@njit
def _log_post(prob, state, caches, work):
    """The log likelihood and log posterior of ``state = (comp, k, glob)``, refreshing every cache
    (``caches = (geo, norm, dens, tot)``, ``norm`` a :class:`Norms`; ``work`` the column scratch)."""
    pts, grid, pr = prob
    comp, k, glob = state
    geo, norm, dens, tot = caches
    ll = dens_mod.refresh_parts(pts, grid, state, (geo, norm.n, dens, tot), (norm.F, norm.P, norm.T), work)
    return ll, ll + log_prior_state(comp, k, glob, pr)


@njit
def _weights(R, comp, k, glob, alpha):
    n = R.shape[0]
    m = np.zeros(k + 1)
    for i in range(n):
        for j in range(k + 1):
            m[j] += R[i, j]
    tot = 0.0
    for j in range(k + 1):
        m[j] = max(m[j] + alpha - 1.0, 1e-10)
        tot += m[j]
    glob[Glob.W0] = m[0] / tot
    for j in range(k):
        comp[j, Col.W] = m[j + 1] / tot
    return m


@njit
def fill_responsibilities(dens, tot, k, R):
    """``R[i, j] = dens[i, j] / tot[i]`` for the junk and the k patches (each point's responsibilities)."""
    for i in range(dens.shape[0]):
        s = tot[i]
        for j in range(k + 1):
            R[i, j] = dens[i, j] / s if s > 0.0 else (1.0 if j == 0 else 0.0)


@njit
def em_iterate(prob, state, control, arrays):
    """Iterate GEM from ``state = (comp, k, glob)`` in place; ``history[i]`` the log posterior before
    iteration i (``control = (max_iter, tol, steps, history)``; ``prob = (pts, grid, pr)``; ``arrays``
    the workspace as :func:`em_args` gives it).

    Stops when an iteration gains less than ``tol`` nats.  Returns (iterations done, converged, log likelihood).
    """
    pts, grid, pr = prob
    comp, k, glob = state
    max_iter, tol, steps, history = control
    geo, geo_old, norm, norm_old, dens, tot, R, sc_idx, sc_rho, sc_hp, sc_v, lbuf, cols, out = arrays
    caches = Caches(geo, geo_old, norm, norm_old)
    post = (geo, norm, dens, tot)
    work = (sc_idx, sc_rho, sc_hp, sc_v, lbuf, cols)
    cb = (sc_idx, sc_rho, sc_hp, sc_v, out)
    ll, lp = _log_post(prob, state, post, work)
    history[0] = lp
    it = 0
    conv = False
    for it in range(1, max_iter + 1):
        fill_responsibilities(dens, tot, k, R)
        _weights(R, comp, k, glob, pr.alpha)
        geometry(comp, k, grid, geo)
        mass = np.zeros(k)
        for i in range(R.shape[0]):
            for j in range(k):
                mass[j] += R[i, 1 + j]
        fit = Fit(pts, R, mass, comp, k, glob, grid, pr)
        for j in range(k):
            update_component(j, fit, caches, cb, steps)
        ll, lp = _log_post(prob, state, post, work)
        history[it] = lp
        if abs(lp - history[it - 1]) <= tol:
            conv = True
            break
    return it, conv, ll


@njit
def _init_edges(pts, R, comp, k, grid):
    """Edges at the weighted 0.5 / 99.5 % quantiles of each component's points (a start)."""
    n = pts.phi.shape[0]
    s = np.empty(n)
    z = np.empty(n)
    w = np.empty(n)
    for j in range(k):
        th = comp[j, Col.TH]
        ct = math.cos(th)
        st = math.sin(th)
        cn = -st * comp[j, Col.CX] + ct * comp[j, Col.CY]
        m = 0
        for i in range(n):
            r = R[i, 1 + j]
            if r > 0.05:
                x, y, zz = point_xyz(pts, i)
                s[m] = ct * x + st * y
                z[m] = zz
                w[m] = r
                m += 1
        if m < 3:
            continue
        for which in range(2):
            v = s[:m] if which == 0 else z[:m]
            o = np.argsort(v)
            cw = np.cumsum(w[:m][o])
            tw = cw[-1]
            lo = v[o[np.searchsorted(cw, 0.005 * tw)]]
            hi = v[o[min(m - 1, np.searchsorted(cw, 0.995 * tw))]]
            if hi - lo < 0.02:
                c0 = 0.5 * (lo + hi)
                lo = c0 - 0.01
                hi = c0 + 0.01
            if which == 0:
                s2 = 0.5 * (lo + hi)
                comp[j, Col.LEN] = hi - lo
                comp[j, Col.CX] = ct * s2 - st * cn
                comp[j, Col.CY] = st * s2 + ct * cn
            else:
                comp[j, Col.CZ] = 0.5 * (lo + hi)
                comp[j, Col.HGT] = hi - lo


@dataclass
class PatchFit:
    """One MAP-EM fit of the patch family with k components (plus the junk).

    Attributes
    ----------
    comp : ndarray of shape (k, NCOL)
        Component rows (:class:`~samplers.families.patch.layout.Col`).
    glob : ndarray of shape (NGLOB,)
        Junk weight, detection falloff, beta_t (:class:`~samplers.families.patch.layout.Glob`).
    log_lik, log_post : float
    history : ndarray
        Log posterior before each iteration and after the last (non-decreasing).
    """

    comp: np.ndarray
    glob: np.ndarray
    log_lik: float
    log_post: float
    n_iter: int
    converged: bool
    history: np.ndarray
    n_points: int
    seconds: float = 0.0
    start: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        """Number of object components."""
        return int(self.comp.shape[0])

    @property
    def junk_weight(self) -> float:
        """The junk's weight."""
        return float(self.glob[Glob.W0])

    @property
    def n_params(self) -> int:
        """Free parameters: 8 per component (weight, yaw, centre, length, height, t) and the falloff."""
        return 8 * self.k + 1

    def bic(self) -> float:
        """Bayesian information criterion (lower is better)."""
        return -2.0 * self.log_lik + self.n_params * math.log(self.n_points)


def _workspace(n, k):
    return EMWorkspace(k=k, n=n)


def em_args(ws, R, out):
    """The workspace arrays, responsibilities ``R`` and output ``out`` in the order the EM kernels take them."""
    return (ws.geo, ws.geo_old, ws.norm, ws.norm_old, ws.dens, ws.tot, R, ws.idx, ws.rho, ws.hp, ws.v, ws.lbuf,
            ws.cols, out)


def fit_em(pts, grid, pr, comp0, glob0, *, max_iter: int = 40, tol: float = TOL, steps: int = GOLDEN_STEPS,
           init_edges: bool = True, start: str = "") -> PatchFit:
    """Run patch MAP-EM from one start.

    Parameters
    ----------
    pts : Points
    grid : Grid
    pr : Prior
    comp0 : ndarray of shape (k, NCOL)
        The start's rows (weights included).
    glob0 : ndarray of shape (NGLOB,)
    init_edges : bool
        Reset the start's edges to its points' weighted quantiles after a first E-step.
    """
    t0 = time.perf_counter()
    comp = np.ascontiguousarray(comp0, dtype=np.float64).copy()
    glob = np.ascontiguousarray(glob0, dtype=np.float64).copy()
    k = comp.shape[0]
    if k < 1:
        raise InputError("a patch fit needs at least one component")
    n = pts.phi.shape[0]
    ws = _workspace(n, k)
    R = np.zeros((n, k + 1))
    out = np.zeros(k)
    if init_edges:
        refresh(pts, grid, (comp, k, glob), (ws.geo, ws.norm.n, ws.dens, ws.tot), (ws.idx, ws.rho, ws.hp, ws.v, ws.lbuf,
                ws.cols))
        fill_responsibilities(ws.dens, ws.tot, k, R)
        _init_edges(pts, R, comp, k, grid)
    history = np.zeros(max_iter + 1)
    it, conv, ll = em_iterate((pts, grid, pr), (comp, k, glob), (max_iter, tol, steps, history), em_args(ws, R, out))
    hist = history[:it + 1].copy()
    return PatchFit(comp=comp, glob=glob, log_lik=float(ll), log_post=float(hist[-1]), n_iter=int(it),
                    converged=bool(conv), history=hist, n_points=n, seconds=time.perf_counter() - t0, start=start)


def from_gaussian(mu, theta, a, b, weights, junk_weight, t=None, *, kappa: float = 0.5, beta_t: float = 4e-4):
    """Patch rows from a Gaussian plane fit: uniform-equivalent extents sqrt(12 a), sqrt(12 b) about the mean."""
    k = len(weights)
    comp = np.zeros((k, NCOL))
    comp[:, Col.W] = np.asarray(weights, float) * (1.0 - junk_weight) / max(np.sum(weights), 1e-12)
    comp[:, Col.TH] = np.mod(np.asarray(theta, float), math.pi)
    comp[:, Col.CX:Col.CZ + 1] = np.asarray(mu, float)
    comp[:, Col.LEN] = np.sqrt(12.0 * np.asarray(a, float))
    comp[:, Col.HGT] = np.sqrt(12.0 * np.asarray(b, float))
    comp[:, Col.LT] = np.log(np.full(k, 2.5e-4) if t is None else np.maximum(np.asarray(t, float), 1e-6))
    glob = np.zeros(NGLOB)
    glob[Glob.W0] = max(float(junk_weight), 1e-3)
    glob[Glob.KAPPA] = kappa
    glob[Glob.BETA_T] = beta_t
    s = glob[Glob.W0] + comp[:, Col.W].sum()
    comp[:, Col.W] /= s
    glob[Glob.W0] /= s
    return comp, glob




