"""The RJ sampler's within-model posterior against emcee at fixed k (allocations summed out).

Same model and priors, in both thickness families: the RJ hyperprior on the
IG scales is made so tight (g = h_rel = 1e5) that beta is pinned at fixedk's
value s * expected.  On two short, well-separated planes (k = 2 most probable
at k_max = 3) the posterior means and sds of each component's position, yaw and
log sizes (and log thickness, free family) must agree within Monte Carlo error.
"""

import math

import numpy as np
import pytest

from bayesdock.em import fit_em
from bayesdock.priors import PlanePriors


def _scene():
    rng = np.random.default_rng(11)
    t = rng.uniform(-0.3, 0.3, 70)
    P1 = np.c_[-0.8 + t, 2.5 + 0.015 * rng.normal(size=70), rng.uniform(-0.3, 0.2, 70)]
    t = rng.uniform(-0.25, 0.25, 60)
    P2 = np.c_[0.9 + 0.015 * rng.normal(size=60), 2.0 + t, rng.uniform(-0.4, 0.0, 60)]
    return np.vstack([P1, P2])


def _axial_mean(th):
    return 0.5 * math.atan2(np.mean(np.sin(2 * th)), np.mean(np.cos(2 * th))) % math.pi


PRI = PlanePriors(k_max=3, scale_g=1e5, scale_h_rel=1e5, kappa_vis=1.0)


@pytest.fixture(scope="module", params=["fixed", "free"])
def rj_and_em(request):
    from samplers.rjmcmc import sample_planes

    X = _scene()
    em = fit_em(X, 2, PRI, n_init=4, seed=0)
    post = sample_planes(X, PRI, chains=2, sweeps=6000, seed=2, init=[em], processes=1, progress=False,
                         thickness=request.param)
    return X, em, post, request.param


def test_rj_within_model_posterior_matches_emcee(rj_and_em):
    from samplers.fixedk import sample_fixed_k

    X, em, post, thickness = rj_and_em
    ek = sample_fixed_k(X, em, PRI, steps=2500, burn=700, thin=5, seed=1, thickness=thickness)
    bad = _disagreements(em, post, ek, thickness)
    assert not bad, bad


def test_negative_control_a_different_prior_is_detected(rj_and_em):
    """emcee under another expected size for a (free family: also for t): the comparison must see it."""
    from samplers.fixedk import sample_fixed_k

    X, em, post, thickness = rj_and_em
    other = PRI.replace(a_expected=0.6, a_shape=3.0, t_expected=0.01, t_shape=5.0)
    ek = sample_fixed_k(X, em, other, steps=2500, burn=700, thin=5, seed=1, thickness=thickness)
    bad = _disagreements(em, post, ek, thickness)
    assert any(name == "log a" for _, name, *_ in bad), bad
    if thickness == "free":
        assert any(name == "log t" for _, name, *_ in bad), bad


def _disagreements(em, post, ek, thickness):
    bad = []
    # the k = 2 model (two occupied components); in the fixed family one of
    # the two chains may spend most of its time with a plane cut in two
    # (docs/rjmcmc_plane.md §8), which does not change the k = 2 model's posterior
    model = next(m for m in post.model_set() if m.k == 2)
    assert model.n_draws >= 2000, (model.n_draws, post.k_occupied_posterior())
    rj = model.draws  # (n, 2, 8): relabelled draws
    # match RJ components to emcee's (ordered as the EM fit) by position
    order = [int(np.argmin(np.linalg.norm(model.mean[:, :2] - em.mu[j, :2], axis=1))) for j in range(2)]
    assert sorted(order) == [0, 1]
    n_em = ek.mu.shape[0]
    tau = float(np.nanmean(ek.autocorr)) if ek.autocorr is not None else 50.0
    neff_em = max(20.0, n_em * 5 / max(tau, 1.0))  # thin = 5
    neff_rj = 150.0  # conservative for 2 chains x 4500 kept sweeps
    from samplers.families.plane3d import MX, TH, A, B, T  # column indices of the draws

    MY = MX + 1

    for j in range(2):
        r = rj[:, order[j]]
        pairs = {
            "x": (r[:, MX], ek.mu[:, j, 0]),
            "y": (r[:, MY], ek.mu[:, j, 1]),
            "log a": (np.log(r[:, A]), np.log(ek.a[:, j])),
            "log b": (np.log(r[:, B]), np.log(ek.b[:, j])),
        }
        if thickness == "free":
            pairs["log t"] = (np.log(r[:, T]), np.log(ek.t[:, j]))
        for name, (u, v) in pairs.items():
            sd = 0.5 * (u.std() + v.std())
            tol = 4.0 * sd * math.sqrt(1 / neff_rj + 1 / neff_em)
            if not abs(u.mean() - v.mean()) < tol:
                bad.append((j, name, "mean", float(u.mean()), float(v.mean()), tol))
            if not 0.6 < u.std() / v.std() < 1.6:
                bad.append((j, name, "sd", float(u.std()), float(v.std())))
        d = abs((_axial_mean(r[:, TH]) - _axial_mean(ek.theta[:, j]) + math.pi / 2) % math.pi - math.pi / 2)
        sd_th = np.std(ek.theta[:, j])
        if not d < 4.0 * sd_th * math.sqrt(1 / neff_rj + 1 / neff_em) + 1e-3:
            bad.append((j, "yaw", "mean", d, sd_th))
    return bad
