"""Chain stacking (samplers/stacking.py): LOO densities, stacking weights, their use in the posterior."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.stats import norm

from bayesdock import traces
from bayesdock.em import fit_em
from bayesdock.priors import PlanePriors
from samplers import stacking
from samplers.families import plane3d as P
from samplers.rjmcmc import sample_planes, stack_chains


def test_loo_matches_the_exact_leave_one_out_predictive():
    """Normal mean, flat prior: p(y_i | y_-i) = N(ybar_-i, 1 + 1/(n - 1)) exactly."""
    rng = np.random.default_rng(0)
    n, S = 40, 20000
    y = rng.normal(0.3, 1.0, n)
    mu = rng.normal(y.mean(), 1.0 / math.sqrt(n), S)  # exact posterior draws
    ll = norm.logpdf(y[None, :], mu[:, None], 1.0)
    got = stacking.loo_log_density(ll)
    loo_mean = (y.sum() - y) / (n - 1)
    want = norm.logpdf(y, loo_mean, math.sqrt(1.0 + 1.0 / (n - 1)))
    assert np.max(np.abs(got - want)) < 0.01
    # and it is not the in-sample density (which it must be below on average)
    insample = np.log(np.mean(np.exp(ll), axis=0))
    assert np.sum(insample - got) > 0.5



def _conjugate_normal(rng, n, S, *, outlier=0.0, m0=1.0, tau0=2.0, sigma=1.0):
    """Normal mean, prior N(m0, tau0^2), known sd: exact posterior draws, their (S, n) log lik and the exact
    p(y_i | y_-i) = N(m_-i, sigma^2 + v_-i) with the posterior N(m_-i, v_-i) of the other n - 1 points."""
    y = rng.normal(0.3, sigma, n)
    if outlier:
        y[-1] = y[:-1].mean() + outlier * sigma
    prec = 1 / tau0**2 + n / sigma**2
    mu = rng.normal((m0 / tau0**2 + y.sum() / sigma**2) / prec, 1 / math.sqrt(prec), S)
    ll = norm.logpdf(y[None, :], mu[:, None], sigma)
    prec_i = 1 / tau0**2 + (n - 1) / sigma**2
    m_i = (m0 / tau0**2 + (y.sum() - y) / sigma**2) / prec_i
    return ll, norm.logpdf(y, m_i, math.sqrt(sigma**2 + 1 / prec_i))


def test_psis_loo_matches_the_closed_form_of_a_conjugate_normal():
    """PSIS with an informative prior: every point within Monte Carlo error of the exact LOO density,
    k-hat reported per point and low (the ratios of a well-specified model have light tails)."""
    rng = np.random.default_rng(10)
    ll, want = _conjugate_normal(rng, 30, 20000)
    lpd, khat = stacking.psis_loo(ll)
    assert lpd.shape == khat.shape == (30,)
    assert np.max(np.abs(lpd - want)) < 0.005
    assert abs(lpd.sum() - want.sum()) < 0.02
    assert np.all(khat < 0.5)
    # the public entry gives the same, with the k-hat on request
    np.testing.assert_array_equal(stacking.loo_log_density(ll), lpd)
    got, k2 = stacking.loo_log_density(ll, return_khat=True)
    np.testing.assert_array_equal(got, lpd)
    np.testing.assert_array_equal(k2, khat)
    # ArviZ's smoothed weights come normalised along the draws
    lw, _ = traces.psislw(-ll.T)
    np.testing.assert_allclose(np.exp(lw).sum(axis=1), 1.0, rtol=1e-12)


def test_khat_flags_heavy_tailed_ratios_and_psis_beats_truncation_there():
    """One point 15 sd out: its ratios 1/p(y_i | mu) are heavy-tailed (the LOO posterior is far in the
    tail of the full one).  k-hat says so (> 0.7) and not for the others; over replicates PSIS is
    nearer the exact LOO density of that point than truncated importance sampling."""
    rng = np.random.default_rng(11)
    ll, want = _conjugate_normal(rng, 20, 4000, outlier=15.0)
    _, khat = stacking.psis_loo(ll)
    assert khat[-1] > 0.7
    assert np.max(khat[:-1]) < stacking.khat_threshold(4000)
    err_p, err_t = [], []
    for _ in range(40):
        ll, want = _conjugate_normal(rng, 20, 4000, outlier=10.0)
        err_p.append(stacking.psis_loo(ll)[0][-1] - want[-1])
        err_t.append(stacking.tis_loo_log_density(ll)[-1] - want[-1])
    rmse = lambda e: math.sqrt(np.mean(np.square(e)))  # noqa: E731
    assert rmse(err_p) < 0.85 * rmse(err_t)
    # the chain-level record counts the flagged points
    ll, _ = _conjugate_normal(rng, 20, 100, outlier=15.0)
    ll_ok, _ = _conjugate_normal(rng, 20, 100)
    w, elpd, info = stacking.chain_stacking([ll_ok, ll])
    assert info["loo"].startswith("PSIS") and info["pareto_k_threshold"] == pytest.approx(0.5)
    assert info["pareto_k_max"][1] > 0.7 and info["pareto_k_bad"][1] >= 1
    assert info["pareto_k_bad"][0] <= 2
    np.testing.assert_array_equal(stacking.chain_weights([ll_ok, ll])[0], w)


def test_psis_edge_cases_are_quiet_and_fall_back_to_truncation():
    """Inputs where ArviZ fits no tail (too few draws, ratios all equal, a degenerate tail that NumPy warns
    about) warn nothing: the point falls back to truncated importance sampling with k-hat inf (unreliable),
    or, where all ratios are equal, to uniform weights (exact) with k-hat -inf."""
    rng = np.random.default_rng(12)
    few = rng.normal(size=(10, 3))  # S = 10: a tail of 2 draws
    flat = np.zeros((100, 1))
    tied = -np.r_[np.zeros(95), np.full(5, 1e-300)][:, None]  # ArviZ's fit of this tail gives NaN weights
    normal = rng.normal(size=(100, 2))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lpd_few, k_few = stacking.psis_loo(few)
        lpd, khat = stacking.psis_loo(np.hstack([flat, tied, normal]))
    assert caught == []
    assert np.all(np.isinf(k_few) & (k_few > 0))
    np.testing.assert_allclose(lpd_few, stacking.tis_loo_log_density(few), rtol=1e-12)
    assert np.all(np.isfinite(lpd))
    assert khat[0] == -np.inf and lpd[0] == pytest.approx(0.0, abs=1e-12)
    assert khat[1] == np.inf and lpd[1] == pytest.approx(stacking.tis_loo_log_density(tied)[0], rel=1e-12)
    assert np.all(np.isfinite(khat[2:]))
    _, _, info = stacking.chain_stacking([np.hstack([flat, tied, normal])])
    assert info["pareto_k_bad"] == [1]


def test_without_arviz_psis_stacking_falls_back_to_truncation(monkeypatch):
    rng = np.random.default_rng(13)
    lls = [rng.normal(size=(100, 20)), rng.normal(size=(100, 20)) - 0.1]

    def unavailable(*a, **k):
        raise traces.ArvizUnavailable("no ArviZ here")

    monkeypatch.setattr(traces, "psislw", unavailable)
    w, elpd, info = stacking.chain_stacking(lls)
    assert info == {"loo": "truncated importance sampling (no ArviZ here)"}
    lpd = np.stack([stacking.tis_loo_log_density(ll) for ll in lls])
    np.testing.assert_array_equal(elpd, lpd.sum(axis=1))
    np.testing.assert_array_equal(w, stacking.stacking_weights(lpd))

def test_stacking_weights_satisfy_the_optimality_conditions():
    rng = np.random.default_rng(1)
    lpd = rng.normal(0, 1, (4, 300)) + np.array([0.0, 0.3, -2.0, 0.2])[:, None]
    w = stacking.stacking_weights(lpd)
    assert w.shape == (4,) and np.all(w >= 0) and abs(w.sum() - 1) < 1e-12
    p = np.exp(lpd)
    g = (p / (w @ p)).mean(axis=1)  # gradient / N; KKT: = 1 where w > 0, <= 1 elsewhere
    for c in range(4):
        if w[c] > 1e-6:
            assert abs(g[c] - 1) < 1e-6
        else:
            assert g[c] <= 1 + 1e-6
    obj = lambda v: np.sum(np.log(v @ p))  # noqa: E731
    for _ in range(200):  # no point of the simplex scores higher
        v = rng.dirichlet(np.ones(4))
        assert obj(v) <= obj(w) + 1e-9


def test_stacking_weights_limits():
    rng = np.random.default_rng(2)
    same = np.tile(rng.normal(size=(1, 100)), (3, 1))
    np.testing.assert_allclose(stacking.stacking_weights(same), np.full(3, 1 / 3), atol=1e-12)
    lpd = rng.normal(size=(2, 500))
    lpd[1] = lpd[0] - 0.2  # chain 1 predicts every point worse
    w = stacking.stacking_weights(lpd)
    assert w[0] > 0.999
    assert stacking.stacking_weights(lpd[:1]).tolist() == [1.0]


def _two_planes(rng):
    n = 150
    a = np.c_[rng.uniform(-1.5, 1.5, n), 3 + 0.01 * rng.standard_normal(n), rng.uniform(-0.5, 0.5, n)]
    b = np.c_[2.0 + 0.01 * rng.standard_normal(n), rng.uniform(0.5, 2.5, n), rng.uniform(-0.5, 0.5, n)]
    return np.vstack([a, b])


def test_pointwise_log_lik_sums_to_the_sampler_log_likelihood():
    X = _two_planes(np.random.default_rng(3))
    post = sample_planes(X, PlanePriors(k_max=4), chains=1, sweeps=60, burn=0, thin=1, seed=4, processes=1,
                         progress=False)
    model = P.make_model(X, PlanePriors(k_max=4), box=post.box)
    ll = P.pointwise_log_lik(model, post.par[0])
    assert ll.shape == (60, X.shape[0])
    np.testing.assert_allclose(ll.sum(axis=1), post.log_lik[0], rtol=1e-9, atol=1e-6)


def _chain_from_fit(fit, model, rng, D, k_max):
    """Draws jittered about an EM fit, shaped as one chain of ``PlanePosterior.par``."""
    par = np.full((D, k_max + 1, P.NPAR + 1), np.nan)
    par[:, 0, P.W] = fit.junk_weight
    for j in range(fit.k):
        r = par[:, j + 1]
        r[:, P.MX:P.MZ + 1] = fit.mu[j] + 0.003 * rng.standard_normal((D, 3))
        r[:, P.TH] = fit.theta[j] + 0.002 * rng.standard_normal(D)
        r[:, P.A] = fit.a[j] * np.exp(0.05 * rng.standard_normal(D))
        r[:, P.B] = fit.b[j] * np.exp(0.05 * rng.standard_normal(D))
        r[:, P.T] = fit.t[j] * np.exp(0.05 * rng.standard_normal(D))
        r[:, P.W] = fit.weights[j]
        r[:, P.N_ALLOC] = 10
    ll = P.pointwise_log_lik(model, par).sum(axis=1)
    return par, ll


def test_chains_in_different_modes_are_stacked_towards_the_better_one():
    """Two chains stuck in different modes (k = 1 and k = 2 fits of a two-plane scene).

    Built by hand (the sampler itself crosses between these two modes too easily for a test
    to pin one chain at each): each chain's draws jitter about an EM fit.
    """
    from samplers.posterior import PlanePosterior

    rng = np.random.default_rng(5)
    X = _two_planes(rng)
    k_max, D = 4, 200
    pri = PlanePriors(k_max=k_max)
    model = P.make_model(X, pri)
    fits = [fit_em(X, k, pri, seed=0, n_init=4, warn=False, thickness="free") for k in (1, 2)]
    chains = [_chain_from_fit(f, model, rng, D, k_max) for f in fits]
    par = np.stack([c[0] for c in chains])
    ll = np.stack([c[1] for c in chains])
    k = np.array([[f.k] * D for f in fits])
    post = PlanePosterior(k=k, log_lik=ll, log_post=ll, hyp=np.zeros((2, D, 3)), info=np.zeros((2, D, 12)),
                          par=par, counts=np.zeros((2, len(P.MOVES), 2)), burn=0, thin=1, k_max=k_max,
                          n_points=X.shape[0], priors=pri, box=model.box)
    assert post.k_occupied_posterior() == {1: 0.5, 2: 0.5}  # pooled: each mode half, whatever it explains
    stack_chains(post, model)
    info = post.chain_weighting
    assert info is not None and info["method"].startswith("stacking")
    assert info["loo_elpd"][1] > info["loo_elpd"][0] + 50
    # the PSIS diagnostics, per chain, of the 100 draws each chain's LOO used
    assert info["loo"].startswith("PSIS") and info["draws_per_chain"] == stacking.STACK_DRAWS
    assert info["pareto_k_threshold"] == pytest.approx(stacking.khat_threshold(stacking.STACK_DRAWS))
    assert len(info["pareto_k_max"]) == len(info["pareto_k_bad"]) == 2
    assert all(isinstance(b, int) and 0 <= b <= X.shape[0] for b in info["pareto_k_bad"])
    assert post.weights[1] > 0.99
    assert post.k_occupied_posterior().get(2, 0.0) > 0.99
    assert post.best_model().k == 2
    assert abs(sum(m.probability for m in post.model_set()) - 1) < 1e-9
    pres = post.presence_probability(post.best_model())
    assert np.all(pres > 0.99)
    d = post.diagnostics()
    assert d["chain_weights"] == pytest.approx(post.weights.tolist())
    assert "chains weighted by stacking (chains disagree" in post.summary()
    assert ("Pareto k-hat > 0.50" in post.summary()) == any(info["pareto_k_bad"])
    # with the threshold out of reach the chains stay pooled
    post.set_chain_weights(None)
    stack_chains(post, model, rhat_threshold=math.inf)
    assert post.chain_weighting is None and post.k_occupied_posterior() == {1: 0.5, 2: 0.5}


def test_mixing_chains_are_pooled():
    """Chains that agree (R-hat of the log likelihood below the threshold) keep equal weights."""
    X = _two_planes(np.random.default_rng(3))
    post = sample_planes(X, PlanePriors(k_max=4), chains=2, sweeps=400, seed=6, processes=1, progress=False)
    assert post.rhat_log_lik < stacking.STACK_RHAT
    assert post.chain_weighting is None
    np.testing.assert_array_equal(post.weights, [0.5, 0.5])
