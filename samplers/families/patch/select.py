"""The patch family's EM over K: starts, restarts after poor optima, and the choice of K by BIC.

Starts for each K (paper §2.1's practicalities, adapted):

* the Gaussian plane family's MAP-EM fit at K (:func:`bayesdock.em.select_k`, free thickness),
  each component turned into a patch with the uniform-equivalent extents ``sqrt(12 a)``,
  ``sqrt(12 b)`` about its mean (``docs/patch_model.md`` §5) -- the Gaussian EM finds planes
  fast and well, only it cuts them;
* *merge starts*: the best patch fit at K + 1 with its most mergeable pair of patches (about
  coplanar, abutting) replaced by one covering both -- this is how a cut surface becomes one;
* random starts: small patches at random data points, facing the sensor.

K is chosen by BIC on the patch likelihood, with no special criterion: with the surfaces
described as the sensor sees them, a cut surface buys nothing (``docs/patch_model.md`` §2) and
the penalty decides.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from bayesdock.em import ConvergenceWarning
from bayesdock.em import select_k as gselect
from bayesdock.errors import InputError
from bayesdock.priors import PatchPriors, PlanePriors
from bayesdock.sensor import Sensor, estimate_sensor, sensor_coordinates
from samplers.families.patch import density as D
from samplers.families.patch.em import EMWorkspace, PatchFit, fill_responsibilities, fit_em, from_gaussian
from samplers.families.patch.layout import NCOL, NGLOB, Col, Glob, Problem
from samplers.families.patch.prior import kernel_prior, region_box

__all__ = ["PatchSelection", "PatchProblem", "make_problem", "select_k", "merge_rows", "component_dicts"]

#: K stops growing once BIC has not improved for this many K
PATIENCE = 3


@dataclass
class PatchProblem:
    """One scan prepared for the patch family: points in sensor coordinates, the grid and the prior."""

    points: np.ndarray  # (N, 3) in the caller's order
    pts: object  # layout.Points, sorted by azimuth
    order: np.ndarray  # pts row i is points[order[i]]
    grid: object  # layout.Grid
    prior: object  # layout.Prior
    sensor: object  # bayesdock.sensor.Sensor
    priors: object  # bayesdock.priors.PatchPriors
    box: np.ndarray

    def kernel(self) -> Problem:
        """The kernels' view: returns, grid, prior."""
        return Problem(self.pts, self.grid, self.prior)


def make_problem(points, sensor=None, priors=None, *, box=None, likelihood: bool = True, floor_z=None,
                 ceiling_z=None) -> PatchProblem:
    """Prepare a scan for the patch family.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    sensor : bayesdock.sensor.Sensor, optional
        Default: estimated from ``points`` (:func:`bayesdock.sensor.estimate_sensor`).
    priors : bayesdock.priors.PatchPriors, optional
    box : ndarray of shape (2, 3), optional
        The centres' uniform region (default :func:`region_box`).
    floor_z, ceiling_z : float, optional
        The floor and ceiling preprocessing found: no patch reaches past them.
    """
    X = np.ascontiguousarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {X.shape}")
    if X.shape[0] < 2:
        raise InputError(f"need at least 2 points, got {X.shape[0]}")
    if not np.all(np.isfinite(X)):
        raise InputError("points contain NaN or inf")
    priors = priors or PatchPriors()
    if sensor is None:
        sensor = estimate_sensor(X)
    r = sensor_coordinates(X)[2]
    if np.any(r <= 1e-6):
        raise InputError("a point lies at the sensor's origin (range 0)")
    sensor = sensor.with_ranges(min(sensor.range_min, float(r.min())), max(sensor.range_max, float(r.max())))
    box = region_box(X) if box is None else np.ascontiguousarray(box, dtype=np.float64)
    pts, order = D.make_points(X)
    grid = D.make_grid(sensor)
    return PatchProblem(points=X, pts=pts, order=order, grid=grid,
                        prior=kernel_prior(priors, box, sensor, likelihood=likelihood, floor_z=floor_z,
                                           ceiling_z=ceiling_z), sensor=sensor,
                        priors=priors, box=box)


@dataclass
class PatchSelection:
    """MAP-EM fits of the patch family for several K and the one BIC chooses."""

    fits: dict
    best_k: int
    scores: dict
    problem: PatchProblem
    criterion: str = "bic"
    seconds: float = 0.0
    log: list = field(default_factory=list)

    @property
    def best(self) -> PatchFit:
        """The chosen fit."""
        return self.fits[self.best_k]


def merge_rows(r1, r2) -> np.ndarray:
    """One patch row covering two (a merge start): weighted yaw and offset, the union of their extents."""
    w1, w2 = float(r1[Col.W]), float(r2[Col.W])
    w = w1 + w2
    z = w1 * np.exp(2j * r1[Col.TH]) + w2 * np.exp(2j * r2[Col.TH])
    th = float(np.mod(0.5 * np.angle(z), math.pi))
    d = np.array([math.cos(th), math.sin(th)])
    n = np.array([-d[1], d[0]])
    out = np.zeros(NCOL)
    out[Col.W] = w
    out[Col.TH] = th
    ends = []
    for r in (r1, r2):
        dr = np.array([math.cos(r[Col.TH]), math.sin(r[Col.TH])])
        c = np.array([r[Col.CX], r[Col.CY]])
        ends += [c - 0.5 * r[Col.LEN] * dr, c + 0.5 * r[Col.LEN] * dr]
    s = [float(e @ d) for e in ends]
    cn = (w1 * float(np.array([r1[Col.CX], r1[Col.CY]]) @ n) + w2 * float(np.array([r2[Col.CX], r2[Col.CY]]) @ n)) / w
    s_lo, s_hi = min(s), max(s)
    ctr = 0.5 * (s_lo + s_hi) * d + cn * n
    out[Col.CX], out[Col.CY] = ctr
    out[Col.LEN] = s_hi - s_lo
    z_lo = min(r1[Col.CZ] - 0.5 * r1[Col.HGT], r2[Col.CZ] - 0.5 * r2[Col.HGT])
    z_hi = max(r1[Col.CZ] + 0.5 * r1[Col.HGT], r2[Col.CZ] + 0.5 * r2[Col.HGT])
    out[Col.CZ] = 0.5 * (z_lo + z_hi)
    out[Col.HGT] = z_hi - z_lo
    out[Col.LT] = max(r1[Col.LT], r2[Col.LT])
    return out


def _merge_score(r1, r2) -> float:
    """How mergeable two patches are (lower is better; inf: not at all): yaw, offset and gap."""
    dth = abs(((r1[Col.TH] - r2[Col.TH]) + math.pi / 2) % math.pi - math.pi / 2)
    if dth > math.radians(25):
        return math.inf
    m = merge_rows(r1, r2)
    n = np.array([-math.sin(m[Col.TH]), math.cos(m[Col.TH])])
    off = abs(float((np.array([r1[Col.CX], r1[Col.CY]]) - np.array([r2[Col.CX], r2[Col.CY]])) @ n))
    gap = max(0.0, m[Col.LEN] - r1[Col.LEN] - r2[Col.LEN])
    gz = max(0.0, m[Col.HGT] - r1[Col.HGT] - r2[Col.HGT])
    if off > 0.3 or gap > 1.0 or gz > 0.6:
        return math.inf
    return dth / math.radians(5) + off / 0.05 + gap / 0.2 + gz / 0.2


def _merge_starts(fit: PatchFit, n_best: int = 2):
    """Starts with K - 1 components: the ``n_best`` most mergeable pairs of ``fit``, each merged."""
    k = fit.k
    cand = []
    for a in range(k):
        for b in range(a + 1, k):
            s = _merge_score(fit.comp[a], fit.comp[b])
            if math.isfinite(s):
                cand.append((s, a, b))
    cand.sort()
    out = []
    for _, a, b in cand[:n_best]:
        rows = [fit.comp[j] for j in range(k) if j not in (a, b)] + [merge_rows(fit.comp[a], fit.comp[b])]
        out.append((np.array(rows), fit.glob.copy(), f"merge of {a} and {b} at K = {k}"))
    return out


def gaussian_start(g, X, sensor, priors):
    """Patch rows from a Gaussian plane fit and the points it holds.

    The plane (yaw, offset) and t are the Gaussian's; the extents are those of the points the
    Gaussian is most responsible for, half an angular step beyond the outermost (the Gaussian's
    a and b are its prior's where it holds few points, as on a table leg); a component holding
    fewer than three points keeps the uniform-equivalent extents sqrt(12 a), sqrt(12 b).
    """
    comp, glob = from_gaussian(g.mu, g.theta, g.a, g.b, g.weights, g.junk_weight, g.t,
                               beta_t=priors.t_expected * priors.t_shape)
    lab = g.labels(X)
    for j in range(comp.shape[0]):
        P = X[lab == j]
        if P.shape[0] < 3:
            continue
        th = comp[j, Col.TH]
        bearing = float(np.arctan2(np.median(P[:, 1]), np.median(P[:, 0])))
        az = np.arctan2(P[:, 1], P[:, 0])
        width = float(np.ptp(np.angle(np.exp(1j * (az - bearing)))))
        incidence = abs(math.sin(th - bearing))  # cos of the angle between the normal and the bearing
        if width < 4.0 * sensor.azimuth_step or incidence < math.cos(math.radians(75.0)):
            # a narrow object (a leg) has no yaw of its own, and an edge-on patch sees nothing: face the sensor
            th = (bearing + 0.5 * math.pi) % math.pi
            comp[j, Col.TH] = th
        d = np.array([math.cos(th), math.sin(th)])
        n = np.array([-d[1], d[0]])
        s = P[:, :2] @ d
        cn = float(np.median(P[:, :2] @ n))
        rng = float(np.median(np.hypot(P[:, 0], P[:, 1])))
        pad_s = 0.5 * sensor.azimuth_step * rng
        pad_z = 0.5 * sensor.elevation_step * rng
        lo, hi = float(s.min()) - pad_s, float(s.max()) + pad_s
        zlo, zhi = float(P[:, 2].min()) - pad_z, float(P[:, 2].max()) + pad_z
        mid = 0.5 * (lo + hi)
        comp[j, Col.CX], comp[j, Col.CY] = mid * d + cn * n
        comp[j, Col.LEN] = hi - lo
        comp[j, Col.CZ] = 0.5 * (zlo + zhi)
        comp[j, Col.HGT] = zhi - zlo
        comp[j, Col.W] = max(P.shape[0] / X.shape[0], 1e-4)
    tot = comp[:, Col.W].sum() + glob[Glob.W0]
    comp[:, Col.W] /= tot
    glob[Glob.W0] /= tot
    return comp, glob


def responsibilities(prob: PatchProblem, comp, glob) -> np.ndarray:
    """Responsibilities (N, k + 1) of a fit at the points in ``prob.points`` order (column 0 the junk)."""
    comp = np.ascontiguousarray(comp, dtype=np.float64)
    k = comp.shape[0]
    ws = EMWorkspace(k=k, n=prob.points.shape[0])
    D.refresh(prob.pts, prob.grid, (comp, k, np.ascontiguousarray(glob, dtype=np.float64)),
              (ws.geo, ws.norm.n, ws.dens, ws.tot), (ws.idx, ws.rho, ws.hp, ws.v, ws.lbuf, ws.cols))
    R = np.zeros((prob.points.shape[0], k + 1))
    fill_responsibilities(ws.dens, ws.tot, k, R)
    out = np.empty_like(R)
    out[prob.order] = R
    return out


def _grow_starts(fit: PatchFit, prob: PatchProblem, n_best: int = 2, radius: float = 0.25):
    """Starts with K + 1 components: ``fit`` and a patch on the densest cluster of the points its junk holds.

    A table leg or a small box face that the K-component fit left to the junk is where a new
    surface is most likely; the new patch faces the sensor and spans its cluster's points.
    """
    from scipy.spatial import cKDTree

    X = prob.points
    R = responsibilities(prob, fit.comp, fit.glob)
    J = np.flatnonzero(R[:, 0] > 0.5)
    if J.size < 5:
        return []
    P = X[J]
    tree = cKDTree(P[:, :2])
    counts = np.array([len(v) for v in tree.query_ball_point(P[:, :2], radius)])
    out = []
    used = np.zeros(J.size, bool)
    for _ in range(n_best):
        cand = np.where(used, -1, counts)
        i = int(np.argmax(cand))
        if cand[i] < 5:
            break
        nb = np.array(tree.query_ball_point(P[i, :2], radius))
        used[nb] = True
        Q = P[nb]
        bearing = float(np.arctan2(np.median(Q[:, 1]), np.median(Q[:, 0])))
        th = (bearing + 0.5 * math.pi) % math.pi
        d = np.array([math.cos(th), math.sin(th)])
        n = np.array([-d[1], d[0]])
        s = Q[:, :2] @ d
        rng = float(np.median(np.hypot(Q[:, 0], Q[:, 1])))
        pad_s, pad_z = 0.5 * prob.sensor.azimuth_step * rng, 0.5 * prob.sensor.elevation_step * rng
        row = np.zeros(NCOL)
        row[Col.TH] = th
        lo, hi = float(s.min()) - pad_s, float(s.max()) + pad_s
        row[Col.CX], row[Col.CY] = 0.5 * (lo + hi) * d + float(np.median(Q[:, :2] @ n)) * n
        row[Col.LEN] = hi - lo
        zlo, zhi = float(Q[:, 2].min()) - pad_z, float(Q[:, 2].max()) + pad_z
        row[Col.CZ], row[Col.HGT] = 0.5 * (zlo + zhi), zhi - zlo
        row[Col.LT] = math.log(prob.priors.t_expected)
        row[Col.W] = len(nb) / X.shape[0]
        comp = np.vstack([fit.comp, row])
        glob = fit.glob.copy()
        glob[Glob.W0] = max(glob[Glob.W0] - row[Col.W], 1e-3)
        tot = comp[:, Col.W].sum() + glob[Glob.W0]
        comp[:, Col.W] /= tot
        glob[Glob.W0] /= tot
        out.append((comp, glob, f"fit at K = {fit.k} and a patch on {len(nb)} junk points"))
    return out


def _within_prior(comp, pr):
    """Start rows moved inside the prior's support: between the floor and the ceiling, no longer than allowed."""
    comp = np.array(comp, dtype=np.float64)
    for r in comp:
        lo = max(r[Col.CZ] - 0.5 * r[Col.HGT], pr.z_floor + 1e-3)
        hi = min(r[Col.CZ] + 0.5 * r[Col.HGT], pr.z_ceil - 1e-3)
        if hi - lo < 0.02:
            mid = min(max(r[Col.CZ], pr.z_floor + 0.02), pr.z_ceil - 0.02)
            lo, hi = mid - 0.01, mid + 0.01
        r[Col.CZ], r[Col.HGT] = 0.5 * (lo + hi), hi - lo
        r[Col.LEN] = min(r[Col.LEN], 0.99 * pr.len_max)
    return comp


def _random_start(rng, prob: PatchProblem, k: int, priors):
    X = prob.points
    idx = rng.choice(X.shape[0], size=k, replace=False)
    comp = np.zeros((k, NCOL))
    comp[:, Col.CX:Col.CZ + 1] = X[idx]
    bearing = np.arctan2(X[idx, 1], X[idx, 0])
    comp[:, Col.TH] = np.mod(bearing + math.pi / 2 + rng.normal(0, 0.2, k), math.pi)
    comp[:, Col.LEN] = 0.6
    comp[:, Col.HGT] = 0.4
    comp[:, Col.LT] = math.log(priors.t_expected)
    w0 = priors.junk_weight_init
    comp[:, Col.W] = (1 - w0) / k
    glob = np.zeros(NGLOB)
    glob[Glob.W0] = w0
    glob[Glob.KAPPA] = 0.5
    glob[Glob.BETA_T] = priors.t_expected * priors.t_shape
    return comp, glob


def _gaussian_fits(X, k_range, seed, n_init):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sel = gselect(X, k_range, PlanePriors(k_max=max(k_range)), n_init=n_init, seed=seed, thickness="free",
                      patience=PATIENCE + 1, threads=1)
    return sel.fits


def _k_values(prob: PatchProblem, k_range, extra_start) -> list:
    """The K :func:`select_k` tries, ascending: ``k_range`` (default ``1..k_max``, at most N / 10) within
    ``1..k_max`` and N / 2, and ``extra_start``'s K."""
    n = prob.points.shape[0]
    if k_range is None:
        k_range = range(1, max(1, min(int(prob.priors.k_max), n // 10)) + 1)
    ks = sorted(int(k) for k in k_range if 1 <= int(k) <= prob.priors.k_max and 2 * int(k) <= n)
    if extra_start is not None and extra_start[0].shape[0] not in ks and extra_start[0].shape[0] <= prob.priors.k_max:
        ks = sorted(set(ks) | {int(extra_start[0].shape[0])})
    if not ks:
        raise InputError(f"no K to try: {n} points, k_max {prob.priors.k_max}")
    return ks


def _starts_at(k, prob: PatchProblem, gfits, fits, rng, n_random, extra_start) -> list:
    """The starts at K, each ``(comp, glob, label, init_edges)``: the Gaussian EM's fit at K, ``n_random``
    random ones, the fit at K - 1 with a patch on its junk, ``extra_start`` at its K."""
    starts = []
    if k in gfits:
        comp, glob = gaussian_start(gfits[k], prob.points, prob.sensor, prob.priors)
        starts.append((comp, glob, f"gaussian EM at K = {k}", False))
    for _ in range(n_random):
        starts.append((*_random_start(rng, prob, k, prob.priors), "random points", True))
    if k - 1 in fits:
        starts += [(c, g, lab, False) for c, g, lab in _grow_starts(fits[k - 1], prob)]
    if extra_start is not None and extra_start[0].shape[0] == k:
        starts.append((extra_start[0], extra_start[1], "the previous scan's patches", False))
    return starts


def _consider(k, starts, prob: PatchProblem, fits: dict, log: list, iters) -> None:
    """Screen the starts for ``screen_iter`` iterations; iterate the best to convergence (``max_iter``,
    ``iters = (screen_iter, max_iter)``); keep it in ``fits`` if best at k.  Each try is logged."""
    if not starts:
        return
    screen_iter, max_iter = iters
    screened = []
    for comp, glob, label, init_edges in starts:
        comp = _within_prior(comp, prob.prior)
        f = fit_em(prob.pts, prob.grid, prob.prior, comp, glob, max_iter=screen_iter, init_edges=init_edges,
                   start=label)
        screened.append(f)
        log.append({"k": k, "start": label, "screen_log_post": f.log_post, "screen_iterations": f.n_iter})
    f0 = max(screened, key=lambda f: f.log_post)
    if k in fits and f0.log_post <= fits[k].log_post:
        return
    f = fit_em(prob.pts, prob.grid, prob.prior, f0.comp, f0.glob, max_iter=max_iter, init_edges=False,
               start=f0.start)
    f.n_iter += f0.n_iter
    f.history = np.concatenate([f0.history[:-1], f.history])
    log.append({"k": k, "start": f.start, "log_post": f.log_post, "bic": f.bic(), "iterations": f.n_iter,
                "screen_of_best": f0.n_iter})
    if k not in fits or f.log_post > fits[k].log_post:
        fits[k] = f


def select_k(prob: PatchProblem, k_range=None, *, n_init: int = 4, seed=0, n_random: int = 0,
             max_iter: int = 40, screen_iter: int = 6, progress=None, extra_start=None) -> PatchSelection:
    """Patch MAP-EM over K; K by BIC.

    Parameters
    ----------
    prob : PatchProblem
    k_range : iterable of int, optional
        Default ``1..k_max`` (at most N / 10); the search stops once BIC has not improved for
        :data:`PATIENCE` K.
    n_init : int
        Restarts of the Gaussian EM whose fits start the patch EM.
    n_random : int
        Random starts per K besides the Gaussian, grow and merge starts.
    screen_iter : int
        Iterations every start gets; only the best start at each K is iterated further.
    extra_start : (comp, glob), optional
        One more start at its own K (the previous scan's patches, moved into this frame).

    Returns
    -------
    PatchSelection
    """
    t0 = time.perf_counter()
    ks = _k_values(prob, k_range, extra_start)
    rng = np.random.default_rng(seed)
    gfits = _gaussian_fits(prob.points, ks, rng, n_init)
    fits: dict[int, PatchFit] = {}
    scores: dict[int, float] = {}
    log = [{"k": k, "gaussian_starts": int(g.n_init), "gaussian_iterations": int(g.n_iter)}
           for k, g in sorted(gfits.items())]
    iters = (screen_iter, max_iter)
    best_s, since = math.inf, 0
    for k in ks:
        _consider(k, _starts_at(k, prob, gfits, fits, rng, n_random, extra_start), prob, fits, log, iters)
        if k not in fits:
            # no start reaches this K (the Gaussian search stopped below it and nothing at K - 1
            # grows): a closed loop's scan hit it at K = 7 (KeyError); a later K may still have the
            # previous scan's start
            log.append({"k": k, "start": None, "skipped": "no start"})
            continue
        s = fits[k].bic()
        scores[k] = s
        if s < best_s - 1e-9:
            best_s, since = s, 0
        else:
            since += 1
        if progress:
            progress(k, s)
        if since >= PATIENCE:
            break
    # merge starts, from the largest K down: a cut surface made one (into the K asked for only)
    for k in sorted(fits, reverse=True):
        if k - 1 not in ks:
            continue
        _consider(k - 1, [(c, g, lab, False) for c, g, lab in _merge_starts(fits[k])], prob, fits, log, iters)
        if k - 1 in fits:
            scores[k - 1] = fits[k - 1].bic()
    best_k = min(scores, key=scores.get)
    return PatchSelection(fits=fits, best_k=int(best_k), scores=scores, problem=prob,
                          seconds=time.perf_counter() - t0, log=log)


def start_from_components(components, priors) -> tuple[np.ndarray, np.ndarray]:
    """An EM start ``(comp, glob)`` from RESULT.json patch components (the last scan's, moved into this
    frame: :func:`select_near`'s start): their rows and weights, the prior's initial junk weight, kappa 0.5."""
    comp = rows_from_components(components)
    comp[:, Col.W] = np.maximum(comp[:, Col.W], 1e-3)
    glob = np.zeros(NGLOB)
    glob[Glob.W0] = priors.junk_weight_init
    glob[Glob.KAPPA] = 0.5
    glob[Glob.BETA_T] = priors.t_expected * priors.t_shape
    tot = comp[:, Col.W].sum() + glob[Glob.W0]
    comp[:, Col.W] /= tot
    glob[Glob.W0] /= tot
    return comp, glob


def _drop_starts(fit: PatchFit):
    """A start with K - 1 components: ``fit`` without its lightest patch (a surface gone out of view)."""
    if fit.k < 2:
        return []
    j = int(np.argmin(fit.comp[:, Col.W]))
    comp = np.delete(np.array(fit.comp), j, axis=0)
    glob = np.array(fit.glob)
    glob[Glob.W0] += float(fit.comp[j, Col.W])
    return [(comp, glob, f"fit at K = {fit.k} without patch {j}")]


#: :func:`select_near` drops at once the patches that hold less than this many returns after EM
#: from the last scan's patches (surfaces gone out of view as the robot moved)
PRUNE_POINTS = 1.0


def _pruned_start(fit: PatchFit, n: int):
    """``fit`` without its patches that hold fewer than :data:`PRUNE_POINTS` returns (their weight
    to the junk), or None when there are none or none would be left."""
    dead = fit.comp[:, Col.W] * n < PRUNE_POINTS
    if not dead.any() or dead.all():
        return None
    glob = np.array(fit.glob)
    glob[Glob.W0] += float(fit.comp[dead, Col.W].sum())
    return np.array(fit.comp[~dead]), glob, f"fit at K = {fit.k} without its {int(dead.sum())} empty patches"


def _walk(k0, step, prob: PatchProblem, state, iters, ks) -> None:
    """From K0 one K at a time by ``step`` (+1: grow starts; -1: merge and drop starts of the fit one K
    back) while BIC improves on the best so far (``state = (fits, scores, log)``, updated in place)."""
    fits, scores, log = state
    k = k0 + step
    while k in ks and k - step in fits:
        back = fits[k - step]
        starts = (_grow_starts(back, prob) if step > 0
                  else _merge_starts(back) + _drop_starts(back))
        _consider(k, [(c, g, lab, False) for c, g, lab in starts], prob, fits, log, iters)
        if k not in fits:
            return
        scores[k] = fits[k].bic()
        if scores[k] >= min(v for kk, v in scores.items() if kk != k) - 1e-9:
            return
        k += step


def select_near(prob: PatchProblem, start, k_range=None, *, max_iter: int = 40, screen_iter: int = 6,
                progress=None) -> PatchSelection:
    """Patch MAP-EM over K near a start's K: the warm start of a docking loop's next scan.

    ``start`` ``(comp, glob)``: the last scan's patches carried into this frame (priors from
    previous scans, paper §3).  EM runs from it at its K (K0, within ``k_range``'s default of
    :func:`select_k`), and again without the patches that hold less than :data:`PRUNE_POINTS`
    returns then (surfaces gone out of view); from the better by BIC, K grows by one while BIC
    improves (each time from the fit one K below with a patch on the densest cluster of its junk,
    as :func:`select_k`'s grow starts), and shrinks by one while BIC improves (from the fit one K
    above with its most mergeable pair merged, or without its lightest patch).  No Gaussian EM, no
    random start and no search from K = 1: on the docking loops of ``benchmarks/latency.py``, two to
    four K and two to four starts.  Deterministic (no generator).  The log records every start
    and its iterations, as :func:`select_k`'s (:func:`em_work` counts them).
    """
    t0 = time.perf_counter()
    ks = _k_values(prob, k_range, start)
    k0 = int(start[0].shape[0])
    if k0 not in ks:
        raise InputError(f"the start's K = {k0} is not among the K to try ({ks[0]}..{ks[-1]})")
    fits: dict[int, PatchFit] = {}
    scores: dict[int, float] = {}
    log: list = []
    iters = (screen_iter, max_iter)
    _consider(k0, [(start[0], start[1], "the previous scan's patches", False)], prob, fits, log, iters)
    scores[k0] = fits[k0].bic()
    pruned = _pruned_start(fits[k0], prob.points.shape[0])
    if pruned is not None and pruned[0].shape[0] in ks:
        kp = int(pruned[0].shape[0])
        _consider(kp, [(*pruned, False)], prob, fits, log, iters)
        scores[kp] = fits[kp].bic()
    kb = min(scores, key=scores.get)
    for step in (1, -1):
        _walk(kb, step, prob, (fits, scores, log), iters, ks)
    if progress:
        for k in sorted(scores):
            progress(k, scores[k])
    best_k = min(scores, key=scores.get)
    return PatchSelection(fits=fits, best_k=int(best_k), scores=scores, problem=prob,
                          seconds=time.perf_counter() - t0, log=log)


def em_work(selection: PatchSelection) -> dict:
    """What a selection's EM cost, counted from its log: the K tried, the starts screened and the patch-EM
    iterations (screens and the runs to convergence)."""
    log = selection.log
    return {"k_tried": sorted(selection.scores), "starts": sum(1 for e in log if "screen_log_post" in e),
            "gaussian_starts": int(sum(e.get("gaussian_starts", 0) for e in log)),
            "iterations": int(sum(e.get("screen_iterations", 0) for e in log)
                              + sum(e["iterations"] - e.get("screen_of_best", 0) for e in log if "iterations" in e))}


def component_dicts(comp, k=None, sd=None) -> list[dict]:
    """RESULT.json components of patch rows: centre, yaw, extents and the uniform-equivalent a, b."""
    comp = np.asarray(comp)
    k = comp.shape[0] if k is None else k
    out = []
    for j in range(k):
        r = comp[j]
        L, H = float(r[Col.LEN]), float(r[Col.HGT])
        d = {"family": "patch", "mean": [float(r[Col.CX]), float(r[Col.CY]), float(r[Col.CZ])],
             "yaw": float(r[Col.TH]) % math.pi, "a": L * L / 12.0, "b": H * H / 12.0,
             "t": float(math.exp(r[Col.LT])), "weight": float(r[Col.W]),
             "extent": {"along": [-L / 2.0, L / 2.0], "up": [-H / 2.0, H / 2.0]}}
        if sd is not None:
            d["sd"] = sd[j]
        out.append(d)
    return out


def rows_from_components(components) -> np.ndarray:
    """Patch rows (k, NCOL) from RESULT.json component dicts (``mean``, ``yaw``, ``extent`` or ``a``/``b``, ``t``)."""
    comp = np.zeros((len(components), NCOL))
    for j, c in enumerate(components):
        ext = c.get("extent")
        if ext:
            lo, hi = ext["along"]
            zlo, zhi = ext["up"]
        else:
            hl, hh = 0.5 * math.sqrt(12.0 * float(c["a"])), 0.5 * math.sqrt(12.0 * float(c["b"]))
            lo, hi, zlo, zhi = -hl, hl, -hh, hh
        th = float(c["yaw"])
        d = np.array([math.cos(th), math.sin(th)])
        mu = np.asarray(c["mean"], dtype=float)
        ctr = mu[:2] + 0.5 * (lo + hi) * d
        comp[j] = [float(c.get("weight", 1.0 / max(len(components), 1))), th % math.pi, ctr[0], ctr[1],
                   mu[2] + 0.5 * (zlo + zhi), hi - lo, zhi - zlo, math.log(max(float(c.get("t", 4e-4)), 1e-8))]
    return comp


def component_labels(points, components, junk_weight: float, *, kappa: float = 0.5, sensor=None) -> np.ndarray:
    """Most responsible patch per point (-1: the junk), for RESULT.json components."""
    X = np.ascontiguousarray(points, dtype=np.float64)
    if not components:
        return np.full(X.shape[0], -1)
    sen = Sensor.from_dict(sensor) if isinstance(sensor, dict) else sensor
    prob = make_problem(X, sen)
    comp = rows_from_components(components)
    glob = np.zeros(NGLOB)
    glob[Glob.W0] = max(float(junk_weight), 1e-6)
    glob[Glob.KAPPA] = float(kappa)
    glob[Glob.BETA_T] = 4e-4
    tot = glob[Glob.W0] + comp[:, Col.W].sum()
    comp[:, Col.W] /= tot
    glob[Glob.W0] /= tot
    R = responsibilities(prob, comp, glob)
    return np.argmax(R, axis=1) - 1


__all__ += ["rows_from_components", "component_labels", "responsibilities", "gaussian_start", "select_near",
            "em_work", "start_from_components"]
