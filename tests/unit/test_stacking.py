"""Chain stacking (samplers/stacking.py): LOO densities, stacking weights, their use in the posterior."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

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
    assert post.weights[1] > 0.99
    assert post.k_occupied_posterior().get(2, 0.0) > 0.99
    assert post.best_model().k == 2
    assert abs(sum(m.probability for m in post.model_set()) - 1) < 1e-9
    pres = post.presence_probability(post.best_model())
    assert np.all(pres > 0.99)
    d = post.diagnostics()
    assert d["chain_weights"] == pytest.approx(post.weights.tolist())
    assert "chains weighted by stacking (chains disagree" in post.summary()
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
