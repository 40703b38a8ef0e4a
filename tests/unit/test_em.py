"""MAP-EM: the fused kernel against a NumPy reference, monotonicity, optimality of the M-step."""

import math

import numba
import numpy as np
import pytest
from scipy.special import logsumexp

from bayesdock import em, plane
from bayesdock.em import fit as em_fit
from bayesdock.em import m_step as em_mstep
from bayesdock.em import workspace as em_workspace
from bayesdock.errors import InputError
from bayesdock.priors import PlanePriors


def _two_walls(rng, n1=400, n2=150, junk=30):
    t = rng.uniform(-1, 1, n1)
    X1 = np.c_[t, 3 + 0.01 * rng.normal(size=n1), rng.uniform(-0.5, 0.5, n1)]
    t = rng.uniform(-0.3, 0.3, n2)
    X2 = np.c_[0.8 + 0.01 * rng.normal(size=n2), 2 + t, rng.uniform(-0.5, 0, n2)]
    return np.vstack([X1, X2, rng.uniform(-2, 2, (junk, 3)) + [0, 2, 0]])


def _naive(X, mu, theta, a, b, w_all, gamma, jm, jvar):
    lp = np.empty((X.shape[0], len(a) + 1))
    lp[:, 0] = np.log(w_all[0]) + np.sum(-0.5 * (X - jm) ** 2 / jvar - 0.5 * np.log(2 * np.pi * jvar), axis=1)
    lp[:, 1:] = np.log(w_all[1:]) + plane.logpdf(X, mu, theta, a, b, gamma)
    ll = logsumexp(lp, axis=1)
    h = np.exp(lp - ll[:, None])
    return ll.sum(), h


def _mstep(st, ref, mu, theta, a, b, t, w_all, pri):
    """``em_mstep.mstep`` with the priors' hyperparameters; ``t`` None: the fixed family."""
    free = t is not None
    em_mstep.mstep(st, ref, (mu, theta, a, b, t if free else a.copy(), w_all), free, em_mstep.mstep_hyper(pri))


def _free_logpdf(X, mu, theta, a, t, b):
    """log N(x | mu, R(theta) diag(a, t, b) R(theta)') per component, (N, K), written out."""
    out = np.empty((X.shape[0], len(a)))
    for j in range(len(a)):
        c, s = math.cos(theta[j]), math.sin(theta[j])
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        S = R @ np.diag([a[j], t[j], b[j]]) @ R.T
        u = X - mu[j]
        out[:, j] = (-0.5 * np.einsum("ni,ij,nj->n", u, np.linalg.inv(S), u)
                     - 0.5 * (3 * math.log(2 * math.pi) + math.log(np.linalg.det(S))))
    return out


def _naive_free(X, mu, theta, a, t, b, w_all, jm, jvar):
    lp = np.empty((X.shape[0], len(a) + 1))
    lp[:, 0] = np.log(w_all[0]) + np.sum(-0.5 * (X - jm) ** 2 / jvar - 0.5 * np.log(2 * np.pi * jvar), axis=1)
    lp[:, 1:] = np.log(w_all[1:]) + _free_logpdf(X, mu, theta, a, t, b)
    ll = logsumexp(lp, axis=1)
    return ll.sum(), np.exp(lp - ll[:, None])


def test_exp_kernel_accuracy():
    x = np.concatenate([-np.logspace(-12, math.log10(600), 5000), [0.0, -600.0]])
    buf = x.copy()
    em.exp_neg_block(buf, np.empty(len(x), dtype=np.int64), len(x))
    near = x > -10
    np.testing.assert_allclose(buf[near], np.exp(x[near]), rtol=2e-15)
    np.testing.assert_allclose(buf, np.exp(x), rtol=5e-14)


@pytest.mark.parametrize("n", [1, 127, 128, 129, 2048, 5000])
def test_fused_estep_matches_numpy(n):
    rng = np.random.default_rng(n)
    X = rng.normal(size=(n, 3)) * [2, 2, 0.5] + [0, 3, 0]
    K = 3
    pri = PlanePriors()
    mu, theta, a, b, w = em_fit.random_init(rng, X if n >= K else np.vstack([X] * K), K, pri)
    a = rng.uniform(0.05, 0.5, K)
    jm, jv = em.junk_params(X, pri)
    ws = em_workspace.Workspace(X, K)
    ll, st = ws.estep((mu, theta, a, b, w), pri.gamma, (jm, jv))
    ll_ref, h = _naive(X, mu, theta, a, b, w, pri.gamma, jm, jv)
    assert ll == pytest.approx(ll_ref, rel=1e-12)
    for j in range(1, K + 1):
        u = X - mu[j - 1]
        hj = h[:, j]
        ref = [hj.sum(), *(hj @ u), hj @ (u[:, 0] ** 2), hj @ (u[:, 0] * u[:, 1]), hj @ (u[:, 1] ** 2),
               hj @ (u[:, 2] ** 2)]
        np.testing.assert_allclose(st[j], ref, rtol=1e-9, atol=1e-9)
    assert st[0, 0] == pytest.approx(h[:, 0].sum(), rel=1e-10)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kappa", [0.0, 3.0])
def test_log_posterior_never_decreases(seed, kappa):
    rng = np.random.default_rng(seed)
    X = _two_walls(rng)
    pri = PlanePriors(kappa_vis=kappa, alpha=1.5, a_shape=2.0)
    fit = em.fit_em(X, 3, pri, n_init=3, seed=seed, max_iter=200, tol=0.0, warn=False)
    d = np.diff(fit.history)
    assert len(fit.history) > 20
    assert d.min() >= -1e-9 * abs(fit.history[-1]), d.min()


def _objective(X, mu, theta, a, b, w_all, pri, jm, jvar):
    ll, _ = _naive(X, mu, theta, a, b, w_all, pri.gamma, jm, jvar)
    return ll + em.log_prior(mu, theta, a, b, w_all, pri)


def _q(X, h, mu, theta, a, b, w_all, pri, jm, jvar):
    """Expected complete-data log posterior for fixed responsibilities h."""
    lp = np.empty_like(h)
    lp[:, 0] = np.log(w_all[0]) + np.sum(-0.5 * (X - jm) ** 2 / jvar - 0.5 * np.log(2 * np.pi * jvar), axis=1)
    lp[:, 1:] = np.log(w_all[1:]) + plane.logpdf(X, mu, theta, a, b, pri.gamma)
    return np.sum(h * lp) + em.log_prior(mu, theta, a, b, w_all, pri)


@pytest.mark.parametrize("kappa", [0.0, 2.0])
def test_mstep_maximises_each_block(kappa):
    """Each conditional M-step is a maximum: perturbing yaw, a, b or the weights lowers Q."""
    rng = np.random.default_rng(3)
    X = _two_walls(rng)
    pri = PlanePriors(kappa_vis=kappa, alpha=2.0, a_shape=2.0, b_shape=1.5)
    K = 2
    mu, theta, a, b, w = em_fit.random_init(rng, X, K, pri)
    jm, jv = em.junk_params(X, pri)
    ws = em_workspace.Workspace(X, K)
    _, st = ws.estep((mu, theta, a, b, w), pri.gamma, (jm, jv))
    _, h = _naive(X, mu, theta, a, b, w, pri.gamma, jm, jv)
    mu1, th1, a1, b1, w1 = mu.copy(), theta.copy(), a.copy(), b.copy(), w.copy()
    _mstep(st, ws.ref, mu1, th1, a1, b1, None, w1, pri)
    q0 = _q(X, h, mu1, th1, a1, b1, w1, pri, jm, jv)
    assert q0 > _q(X, h, mu, theta, a, b, w, pri, jm, jv)
    for j in range(K):
        for eps in (1e-3, -1e-3):
            # the yaw step maximises given the new mean and the *old* a (ECM order)
            t = th1.copy()
            t[j] += eps
            assert _q(X, h, mu1, t, a, b1, w1, pri, jm, jv) < _q(X, h, mu1, th1, a, b1, w1, pri, jm, jv)
            # a and b are maximised given the new yaw (a after yaw, b last)
            aa = a1.copy()
            aa[j] *= 1 + eps
            assert _q(X, h, mu1, th1, aa, b1, w1, pri, jm, jv) < q0
            bb = b1.copy()
            bb[j] *= 1 + eps
            assert _q(X, h, mu1, th1, a1, bb, w1, pri, jm, jv) < q0
    ww = w1.copy()
    ww[1] += 1e-4
    ww[2] -= 1e-4
    assert _q(X, h, mu1, th1, a1, b1, ww, pri, jm, jv) < q0


def test_mean_step_without_visibility_is_weighted_mean():
    rng = np.random.default_rng(4)
    X = _two_walls(rng)
    pri = PlanePriors(kappa_vis=0.0)
    mu, theta, a, b, w = em_fit.random_init(rng, X, 2, pri)
    jm, jv = em.junk_params(X, pri)
    ws = em_workspace.Workspace(X, 2)
    _, st = ws.estep((mu, theta, a, b, w), pri.gamma, (jm, jv))
    _, h = _naive(X, mu, theta, a, b, w, pri.gamma, jm, jv)
    mu1 = mu.copy()
    _mstep(st, ws.ref, mu1, theta.copy(), a.copy(), b.copy(), None, w.copy(), pri)
    np.testing.assert_allclose(mu1, (h[:, 1:].T @ X) / h[:, 1:].sum(0)[:, None], rtol=1e-10)


def test_truncation_holds():
    rng = np.random.default_rng(5)
    X = np.c_[rng.uniform(-1, 1, 300), 2 + 1e-4 * rng.normal(size=300), np.zeros(300) + 1e-4 * rng.normal(size=300)]
    pri = PlanePriors(a_crit=1e-3, b_crit=2e-3)
    fit = em.fit_em(X, 4, pri, n_init=2, seed=0)
    assert np.all(fit.a >= 1e-3) and np.all(fit.b >= 2e-3)
    assert np.all(np.isfinite(fit.history))


def test_recovers_two_walls():
    rng = np.random.default_rng(7)
    X = _two_walls(rng)
    fit = em.fit_em(X, 2, PlanePriors(), n_init=5, seed=1)
    order = np.argsort(fit.mu[:, 0])
    yaws = fit.theta[order]
    assert plane.yaw_difference(yaws[0], 0.0) < math.radians(2)
    assert plane.yaw_difference(yaws[1], math.pi / 2) < math.radians(2)
    np.testing.assert_allclose(fit.mu[order][:, :2], [[0, 3], [0.8, 2]], atol=0.1)
    assert fit.converged


def test_deterministic_and_thread_independent():
    rng = np.random.default_rng(8)
    X = np.vstack([_two_walls(rng)] * 8)  # several chunks
    f1 = em.fit_em(X, 3, n_init=2, seed=42, threads=1)
    f2 = em.fit_em(X, 3, n_init=2, seed=42, threads=numba.config.NUMBA_NUM_THREADS)
    f3 = em.fit_em(X, 3, n_init=2, seed=42)
    for f in (f2, f3):
        np.testing.assert_array_equal(f1.mu, f.mu)
        np.testing.assert_array_equal(f1.history, f.history)
    f4 = em.fit_em(X, 3, n_init=2, seed=43)
    assert not np.array_equal(f1.history, f4.history)


@pytest.mark.parametrize("thickness", ["fixed", "free"])
def test_threaded_screening_equals_the_serial_loop(thickness, monkeypatch):
    """Starts screened by a pool of threads (small data) give the serial loop's fits bit for bit."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one Numba thread: the pool is never used")
    rng = np.random.default_rng(9)
    X = _two_walls(rng)
    calls = []
    real = em_fit.run_em

    def spy(*a, **k):
        import threading
        import time

        calls.append(threading.current_thread().name)
        # hold the thread a moment: on a loaded machine one pool thread could otherwise take every
        # start before the others are scheduled, and the check below would say the pool never ran
        time.sleep(0.05)
        return real(*a, **k)

    monkeypatch.setattr(em_fit, "run_em", spy)
    fits = {}
    for n in (1, 4):
        monkeypatch.setattr(em_fit, "SCREEN_THREADS", n)
        calls.clear()
        fits[n] = em.fit_em(X, 3, n_init=8, seed=5, thickness=thickness, threads=2)
        fits[n, "threads"] = set(calls)
    assert len(fits[1, "threads"]) == 1 and len(fits[4, "threads"]) >= 2  # the pool really ran
    a, b = fits[1], fits[4]
    for name in ("mu", "theta", "a", "b", "weights", "history"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.best_init == b.best_init and a.all_log_post == b.all_log_post


def test_init_from_previous_fit_is_used():
    rng = np.random.default_rng(9)
    X = _two_walls(rng)
    f = em.fit_em(X, 2, n_init=3, seed=0)
    g = em.fit_em(X, 2, n_init=1, seed=5, init=(f.mu, f.theta, f.a, f.b))
    assert g.log_post >= f.log_post - 1e-6 * abs(f.log_post)
    assert g.n_iter < 30


def test_select_k_prefers_more_than_one_for_two_walls():
    rng = np.random.default_rng(10)
    X = _two_walls(rng)
    sel = em.select_k(X, range(1, 5), n_init=3, seed=0)
    assert set(sel.fits) == {1, 2, 3, 4}
    assert sel.best_k >= 2
    assert sel.scores[1] > sel.scores[2]


@pytest.mark.parametrize(
    "X, k, msg",
    [
        (np.zeros((10, 2)), 2, "shape"),
        (np.ones((20, 3)), 2, "identical"),
        (np.random.default_rng(0).normal(size=(3, 3)), 2, "too few"),
        (np.array([[0, 0, np.nan]] * 10), 1, "NaN"),
        (np.random.default_rng(0).normal(size=(30, 3)), 0, ">= 1"),
    ],
)
def test_bad_input(X, k, msg):
    with pytest.raises(InputError, match=msg):
        em.fit_em(X, k)


def test_alpha_below_one_is_refused():
    with pytest.raises(InputError, match="alpha"):
        em.fit_em(np.random.default_rng(0).normal(size=(50, 3)), 2, PlanePriors(alpha=0.5))


# ----------------------------------------------------------------------------
# the free-thickness criterion's compiled kernel, and select_k's subsample search
# ----------------------------------------------------------------------------


def _free_thickness_ref(fit, X, floor=0.015**2):
    """The NumPy implementation the compiled :meth:`EMResult.free_thickness_log_lik` replaced."""
    h = np.exp(fit.log_responsibilities(X))
    lp = np.empty_like(h)
    jm, jv = fit.junk_mean, fit.junk_var
    lp[:, 0] = math.log(fit.junk_weight) + np.sum(-0.5 * (X - jm) ** 2 / jv - 0.5 * np.log(2 * np.pi * jv), axis=1)
    for j in range(fit.k):
        u = X - fit.mu[j]
        c, s = math.cos(fit.theta[j]), math.sin(fit.theta[j])
        ud = c * u[:, 0] + s * u[:, 1]
        un = c * u[:, 1] - s * u[:, 0]
        hj = h[:, j + 1]
        nj = max(float(hj.sum()), 1e-12)
        t = max(floor, float(hj @ (un * un)) / nj)
        ad = max(fit.priors.a_crit, float(hj @ (ud * ud)) / nj)
        lp[:, j + 1] = (math.log(max(fit.weights[j], 1e-300))
                        - 0.5 * (3 * math.log(2 * math.pi) + math.log(ad) + math.log(t) + math.log(fit.b[j]))
                        - 0.5 * (ud * ud / ad + un * un / t + u[:, 2] ** 2 / fit.b[j]))
    return float(np.sum(logsumexp(lp, axis=1)))


@pytest.mark.parametrize("reps, k", [(1, 1), (1, 3), (30, 2), (30, 5)])  # 30 copies: 17k points, the parallel path
def test_free_thickness_kernel_matches_numpy(reps, k):
    rng = np.random.default_rng(11 + k)
    X = np.vstack([_two_walls(rng) for _ in range(reps)])
    fit = em.fit_em(X, k, n_init=1, seed=k, max_iter=15, warn=False)
    ref = _free_thickness_ref(fit, X)
    assert fit.free_thickness_log_lik(X) == pytest.approx(ref, rel=1e-11, abs=1e-8)
    # a partition that leaves one component with (almost) no points
    far = em.EMResult(**{**fit.__dict__, "mu": fit.mu + np.r_[[[50.0, 0, 0]], np.zeros((k - 1, 3))]})
    assert far.free_thickness_log_lik(X) == pytest.approx(_free_thickness_ref(far, X), rel=1e-11, abs=1e-8)


def test_free_thickness_is_thread_independent():
    rng = np.random.default_rng(12)
    X = np.vstack([_two_walls(rng) for _ in range(30)])
    fit = em.fit_em(X, 4, n_init=1, seed=0, max_iter=10, warn=False)
    assert -(-X.shape[0] // em.CHUNK) >= em.PARALLEL_MIN_CHUNKS
    vals = []
    for t in (1, numba.config.NUMBA_NUM_THREADS):
        numba.set_num_threads(t)
        vals.append(fit.fbic(X))
    assert vals[0] == vals[1]


def test_compiled_log_prior_matches_log_prior():
    rng = np.random.default_rng(13)
    for pri in (PlanePriors(), PlanePriors(alpha=1.5, kappa_vis=0.0, a_shape=2.0)):
        for k in (1, 6):
            mu, th = rng.normal(size=(k, 3)), rng.uniform(0, math.pi, k)
            a, b, w = rng.uniform(0.01, 1, k), rng.uniform(0.01, 1, k), rng.dirichlet(np.ones(k + 1))
            for t in (None, rng.uniform(1e-4, 1e-2, k)):
                free = t is not None
                got = em_mstep.log_prior_const(k, pri, free) + em_mstep.log_prior_terms(
                    (mu, th, a, b, t if free else a, w), free,
                    (pri.alpha, pri.a_shape, pri.a_shape * pri.a_expected, pri.b_shape, pri.b_shape * pri.b_expected,
                     pri.t_shape, pri.t_shape * pri.t_expected, pri.kappa_vis))
                assert got == pytest.approx(em.log_prior(mu, th, a, b, w, pri, t), rel=1e-12, abs=1e-12)
    # and the history EM reports is log likelihood + log_prior
    X = _two_walls(rng)
    fit = em.fit_em(X, 2, n_init=1, seed=0)
    w_all = np.r_[fit.junk_weight, fit.weights]
    assert fit.log_post == pytest.approx(fit.log_lik + em.log_prior(fit.mu, fit.theta, fit.a, fit.b, w_all,
                                                                    fit.priors), rel=1e-12)


def _dense(name):
    from sim import simulate
    from sim.lidar import LidarConfig

    return simulate(name, seed=0, config=LidarConfig(hres_deg=0.25))  # about 4x the default returns


def test_subsample_search_is_scored_and_refined_on_all_points():
    sc = _dense("box-wall")
    X = sc.points
    n = X.shape[0]
    sel = em.select_k(X, range(1, 7), seed=0, search_points=1000)
    assert n > 2000 and sel.search_points == 1000
    assert sel.best_k == min(sel.scores, key=sel.scores.get)
    assert sel.best_k in sel.refined and len(sel.refined) >= 2
    jm, jv = em.junk_params(X, PlanePriors())
    for k, f in sel.fits.items():
        assert f.n_points == n
        assert f.search_points == (0 if k in sel.refined else 1000)
        np.testing.assert_array_equal(f.junk_mean, jm)  # the whole scan's junk, also in the search
        # scores, log likelihood and log posterior are those of all the points
        assert sel.scores[k] == pytest.approx(f.fbic(X), rel=1e-12)
        ll, _ = em_workspace.Workspace(X, k).estep((f.mu, f.theta, f.a, f.b, np.r_[f.junk_weight, f.weights]), f.gamma,
                                                   (f.junk_mean, f.junk_var))
        assert f.log_lik == pytest.approx(ll, rel=1e-10)
        if k in sel.refined:  # EM iterated on all the points: its history is monotone and ends at log_post
            assert np.diff(f.history).min() >= -1e-9 * abs(f.log_post)
            assert f.history[-1] == pytest.approx(f.log_post, rel=1e-12)
    # below twice search_points there is no subsample: the same as never subsampling
    small = X[:1900]
    a = em.select_k(small, range(1, 4), seed=0, search_points=1000)
    b = em.select_k(small, range(1, 4), seed=0, search_points=None)
    assert a.search_points == 1900 and a.refined == ()
    assert a.scores == b.scores


def test_subsample_search_deterministic_and_thread_independent():
    rng = np.random.default_rng(14)
    X = np.vstack([_two_walls(rng) for _ in range(30)])  # 17k points: the refinement runs the parallel E-step
    sels = [em.select_k(X, range(1, 4), seed=3, search_points=1500, threads=t)
            for t in (1, numba.config.NUMBA_NUM_THREADS)]
    assert sels[0].refined and sels[0].search_points == 1500
    for s in sels[1:]:
        assert s.scores == sels[0].scores
        np.testing.assert_array_equal(s.best.mu, sels[0].best.mu)
        np.testing.assert_array_equal(s.best.history, sels[0].best.history)


@pytest.mark.parametrize("scene", ["box-wall", "corner-box"])
def test_subsample_search_as_good_as_full_search(scene):
    """On 4x dense named scenes the subsample search (a quarter to a fifth of the points) finds every face
    and the box's faces apart from the wall, and its criterion is within 0.1 per point of the full search's."""
    from test_em_accuracy import _face_coverage, _wall_components  # tests/unit/test_em_accuracy.py

    sc = _dense(scene)
    X = sc.points
    full = em.select_k(X, range(1, 9), seed=0, search_points=None)
    sub = em.select_k(X, range(1, 9), seed=0, search_points=800)
    assert sub.search_points == 800 and full.search_points == X.shape[0]
    assert (sub.scores[sub.best_k] - full.scores[full.best_k]) / X.shape[0] < 0.1
    rows, lab = _face_coverage(sc, sub.best)
    assert rows and min(r["covered"] for r in rows) >= 0.8, rows
    wallc = _wall_components(sc, lab)
    for r in rows:
        if r["kind"] == "box":
            m = (sc.labels == r["object"]) & (sc.faces == r["face"]) & (lab >= 0)
            assert np.bincount(lab[m]).argmax() not in wallc


@pytest.mark.slow
def test_subsample_search_dense_random_scenes_rate():
    """The subsample search on 4x dense random scenes (6-12k returns, a 2,500-point search) covers >= 95 % of
    the walls and docking faces (tests/unit/test_em_accuracy.py's rule).

    Seen: all 43 faces of seeds 0-11 covered; the full search misses one of them (seed 5).
    """
    from test_em_accuracy import _face_coverage  # tests/unit/test_em_accuracy.py

    from sim import simulate
    from sim.lidar import LidarConfig

    rows = []
    for s in range(12):
        sc = simulate("random", seed=s, config=LidarConfig(hres_deg=0.125))
        sel = em.select_k(sc.points, range(1, 21), seed=0, search_points=2500)
        assert sel.search_points == 2500 or sc.n_points <= 5000
        got, _ = _face_coverage(sc, sel.best)
        rows += [dict(r, seed=s) for r in got if r["kind"] == "wall" or (r["dock"] and r["n"] >= 30)]
    missed = [r for r in rows if r["covered"] < 0.8]
    assert len(rows) >= 40
    assert len(missed) <= 0.05 * len(rows), missed


# ----------------------------------------------------------------------------
# the free-thickness family (thickness="free": t is each component's own)
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 129, 5000])
def test_free_thickness_estep_matches_numpy(n):
    rng = np.random.default_rng(100 + n)
    X = rng.normal(size=(n, 3)) * [2, 2, 0.5] + [0, 3, 0]
    K = 3
    pri = PlanePriors()
    mu, theta = rng.normal(size=(K, 3)) + [0, 3, 0], rng.uniform(0, math.pi, K)
    a, t, b = rng.uniform(0.05, 0.5, K), rng.uniform(1e-4, 0.3, K), rng.uniform(0.02, 0.3, K)
    w = rng.dirichlet(np.ones(K + 1))
    jm, jv = em.junk_params(X, pri)
    ll, st = em_workspace.Workspace(X, K).estep((mu, theta, a, b, w), pri.gamma, (jm, jv), t)
    ll_ref, h = _naive_free(X, mu, theta, a, t, b, w, jm, jv)
    assert ll == pytest.approx(ll_ref, rel=1e-12)
    for j in range(1, K + 1):
        u, hj = X - mu[j - 1], h[:, j]
        ref = [hj.sum(), *(hj @ u), hj @ (u[:, 0] ** 2), hj @ (u[:, 0] * u[:, 1]), hj @ (u[:, 1] ** 2),
               hj @ (u[:, 2] ** 2)]
        np.testing.assert_allclose(st[j], ref, rtol=1e-9, atol=1e-9)
    # the result object's responsibilities agree with the kernel's
    fit = em.EMResult(mu=mu, theta=theta, a=a, b=b, weights=w[1:], junk_weight=w[0], junk_mean=jm, junk_var=jv,
                      gamma=pri.gamma, log_lik=ll, log_post=0.0, n_iter=0, converged=True, history=np.zeros(1),
                      priors=pri, n_points=n, t=t)
    np.testing.assert_allclose(np.exp(fit.log_responsibilities(X)), h, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("kappa", [0.0, 3.0])
def test_free_thickness_log_posterior_never_decreases(seed, kappa):
    rng = np.random.default_rng(seed)
    X = _two_walls(rng)
    pri = PlanePriors(kappa_vis=kappa, alpha=1.5, a_shape=2.0)
    fit = em.fit_em(X, 3, pri, n_init=3, seed=seed, max_iter=200, tol=0.0, warn=False, thickness="free")
    d = np.diff(fit.history)
    assert len(fit.history) > 20
    assert d.min() >= -1e-9 * abs(fit.history[-1]), d.min()
    # the reported log posterior is the log likelihood plus log_prior with t
    w_all = np.r_[fit.junk_weight, fit.weights]
    assert fit.log_post == pytest.approx(fit.log_lik + em.log_prior(fit.mu, fit.theta, fit.a, fit.b, w_all, pri,
                                                                    fit.t), rel=1e-10)
    assert fit.free and fit.n_params == 8 * fit.k and np.all(fit.t >= pri.t_crit)


def _q_free(X, h, mu, theta, a, t, b, w_all, pri, jm, jvar):
    lp = np.empty_like(h)
    lp[:, 0] = np.log(w_all[0]) + np.sum(-0.5 * (X - jm) ** 2 / jvar - 0.5 * np.log(2 * np.pi * jvar), axis=1)
    lp[:, 1:] = np.log(w_all[1:]) + _free_logpdf(X, mu, theta, a, t, b)
    return np.sum(h * lp) + em.log_prior(mu, theta, a, b, w_all, pri, t)


@pytest.mark.parametrize("kappa", [0.0, 2.0])
def test_free_thickness_mstep_maximises_each_block(kappa):
    """The free family's conditional M-steps (yaw, then a and t, then b) are maxima of Q."""
    rng = np.random.default_rng(7)
    X = _two_walls(rng)
    pri = PlanePriors(kappa_vis=kappa, alpha=2.0, a_shape=2.0, b_shape=1.5, t_shape=3.0)
    K = 2
    mu, theta, a, b, w = em_fit.random_init(rng, X, K, pri)
    t = pri.gamma * a
    jm, jv = em.junk_params(X, pri)
    ws = em_workspace.Workspace(X, K)
    _, st = ws.estep((mu, theta, a, b, w), pri.gamma, (jm, jv), t)
    _, h = _naive_free(X, mu, theta, a, t, b, w, jm, jv)
    mu1, th1, a1, t1, b1, w1 = mu.copy(), theta.copy(), a.copy(), t.copy(), b.copy(), w.copy()
    _mstep(st, ws.ref, mu1, th1, a1, b1, t1, w1, pri)
    q0 = _q_free(X, h, mu1, th1, a1, t1, b1, w1, pri, jm, jv)
    assert q0 > _q_free(X, h, mu, theta, a, t, b, w, pri, jm, jv)
    for j in range(K):
        for eps in (1e-3, -1e-3):
            th = th1.copy()
            th[j] += eps  # yaw: given the new mean and the old a, t
            assert (_q_free(X, h, mu1, th, a, t, b1, w1, pri, jm, jv)
                    < _q_free(X, h, mu1, th1, a, t, b1, w1, pri, jm, jv))
            for arr, pos in ((a1, 0), (t1, 1), (b1, 2)):
                p = [a1.copy(), t1.copy(), b1.copy()]
                p[pos][j] *= 1 + eps
                assert _q_free(X, h, mu1, th1, p[0], p[1], p[2], w1, pri, jm, jv) < q0


def test_free_thickness_long_wall_is_thin():
    """A 5 m wall with 1 cm noise: the free family's thickness is the noise, the fixed family's gamma a."""
    rng = np.random.default_rng(11)
    n = 1500
    X = np.c_[rng.uniform(-2.5, 2.5, n), 3 + 0.01 * rng.normal(size=n), rng.uniform(-0.5, 0.5, n)]
    free = em.fit_em(X, 1, n_init=2, seed=0, thickness="free")
    fixed = em.fit_em(X, 1, n_init=2, seed=0)
    assert 0.008 < math.sqrt(free.t[0]) < 0.013
    assert free.weights[0] > 0.9  # one thin component holds the wall
    # the fixed family cannot be long and thin: one component covers a piece, the junk the rest
    assert math.sqrt(fixed.thickness_var[0]) > 0.05 and fixed.junk_weight > 0.5
    assert abs(math.sin(free.theta[0])) < 0.01
    assert free.log_lik > fixed.log_lik + 2.0 * n  # thin: far more likely
    c = free.components()[0]
    assert c["t"] == free.t[0] and "t" not in fixed.components()[0]
    # the pipeline's labels for a free component agree with the fit's own
    from bayesdock.pipeline import component_labels

    res = {"components": free.components(), "junk_weight": free.junk_weight, "diagnostics": {}}
    np.testing.assert_array_equal(component_labels(X, res), free.labels(X))


def test_free_thickness_select_k_and_bad_family():
    rng = np.random.default_rng(12)
    X = _two_walls(rng)
    sel = em.select_k(X, range(1, 5), seed=0, thickness="free")
    assert all(f.free for f in sel.fits.values())
    assert sel.best_k >= 2  # two walls at right angles are never one plane
    with pytest.raises(InputError, match="thickness"):
        em.fit_em(X, 2, thickness="thin")


def _summary_by_hand(scatter, n, mu, start, pr):
    """The fixed family's held-mean summary written out in plain Python (the classifier's own copy of
    the M-step before it called ``summarise_fixed``)."""
    sxx, sxy, syy, szz = scatter
    g1 = 1.0 / pr.gamma - 1.0
    phi = math.atan2(mu[1], mu[0]) + 0.5 * math.pi
    th, a = start[0], max(pr.a_crit, start[1])
    for _ in range(20):
        cc = g1 / (2.0 * a)
        px = cc * 0.5 * (sxx - syy) + pr.kappa_vis * math.cos(2 * phi)
        py = cc * sxy + pr.kappa_vis * math.sin(2 * phi)
        if px != 0.0 or py != 0.0:
            th = (0.5 * math.atan2(py, px)) % math.pi
        c0, s0 = math.cos(th), math.sin(th)
        nsn = max(sxx * s0 * s0 - 2 * sxy * s0 * c0 + syy * c0 * c0, 0.0)
        a_new = max(pr.a_crit, (0.5 * (sxx + syy + g1 * nsn) + pr.a_shape * pr.a_expected) / (n + pr.a_shape + 1.0))
        done = abs(a_new - a) <= 1e-9 * a
        a = a_new
        if done:
            break
    return th, a, max(pr.b_crit, (0.5 * szz + pr.b_shape * pr.b_expected) / (0.5 * n + pr.b_shape + 1.0))


@pytest.mark.parametrize("seed", range(4))
def test_summarise_fixed_is_the_m_step_to_its_fixed_point(seed):
    """``m_step.summarise_fixed`` (what ``classify.em_equivalent`` calls) gives the hand-written
    conditional M-steps' answer, and that answer is a fixed point of the M-step's own updates."""
    rng = np.random.default_rng(seed)
    pr = PlanePriors()
    n = int(rng.integers(3, 400))
    th0 = rng.uniform(0, math.pi)
    c, s = math.cos(th0), math.sin(th0)
    u = rng.normal(size=(n, 3)) * [rng.uniform(0.05, 0.6), 0.01, rng.uniform(0.05, 0.4)]
    P = np.c_[c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1], u[:, 2]]
    scatter = (float(P[:, 0] @ P[:, 0]), float(P[:, 0] @ P[:, 1]), float(P[:, 1] @ P[:, 1]), float(P[:, 2] @ P[:, 2]))
    mu = (rng.uniform(-3, 3), rng.uniform(1, 5))
    start = (rng.uniform(0, math.pi), rng.uniform(0.001, 0.5))
    th, a, b = em_mstep.summarise_fixed(scatter, float(n), mu, start, em_mstep.mstep_hyper(pr))
    ref = _summary_by_hand(scatter, float(n), mu, start, pr)
    assert (th, a, b) == pytest.approx(ref, rel=1e-12, abs=1e-12)
    g1 = 1.0 / pr.gamma - 1.0
    th2 = em_mstep.yaw_update(scatter[:3], mu, a, g1, pr.kappa_vis, th)
    a2 = em_mstep.fixed_a_update(scatter[:3], th2, float(n), g1, (pr.a_shape, pr.a_expected, pr.a_crit))
    assert th2 == pytest.approx(th, abs=1e-6) and a2 == pytest.approx(a, rel=1e-7)
