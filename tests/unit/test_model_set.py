"""The posterior model set (samplers/posterior.py): which draws a model's components summarise."""

from __future__ import annotations

import numpy as np

from bayesdock.priors import PlanePriors
from samplers.families import plane3d as P
from samplers.posterior import MATCH_THRESHOLD, PlanePosterior

K_MAX = 4


def _row(x, y, yaw, a, b, w, n):
    r = np.full(P.NPAR + 1, np.nan)
    r[[P.MX, P.MY, P.MZ, P.TH, P.A, P.B, P.W, P.T, P.N_ALLOC]] = [x, y, 0.0, yaw, a, b, w, 1e-4, n]
    return r


def _posterior(draws, log_post):
    """One chain whose kept draws are ``draws`` (lists of component rows), burn 0."""
    D = len(draws)
    par = np.full((1, D, K_MAX + 1, P.NPAR + 1), np.nan)
    for d, comps in enumerate(draws):
        par[0, d, 0, P.W] = 0.05
        for j, c in enumerate(comps):
            par[0, d, j + 1] = c
    k = np.array([[len(c) for c in draws]])
    lp = np.asarray(log_post, dtype=float)[None, :]
    return PlanePosterior(k=k, log_lik=lp, log_post=lp, hyp=np.zeros((1, D, 3)), info=np.zeros((1, D, 12)),
                          par=par, counts=np.zeros((1, len(P.MOVES), 2)), burn=0, thin=1, k_max=K_MAX,
                          n_points=100, priors=PlanePriors(k_max=K_MAX), box=np.array([[-5.0, -5, -2], [5, 5, 2]]))


def _scene_draws(rng):
    """30 draws of a wall piece and a box face; 10 of the same wall piece and a component 1.5 m from the face."""
    wall = lambda: _row(0.0 + rng.normal(0, 0.01), 0.0, 0.0, 1.0, 0.1, 0.6, 60)  # noqa: E731
    face = lambda: _row(2.0 + rng.normal(0, 0.01), 0.0, 1.0, 0.04, 0.04, 0.35, 30)  # noqa: E731
    other = lambda: _row(2.0, 1.5, 1.0, 0.04, 0.04, 0.35, 30)  # noqa: E731
    draws = [[wall(), face()] for _ in range(30)] + [[wall(), other()] for _ in range(10)]
    lp = np.concatenate([np.linspace(10, 11, 30), np.linspace(0, 1, 10)])
    return draws, lp


def test_left_over_draws_add_mass_but_not_components():
    """With room for one model per k the 10 other draws are left over: they count in its probability,
    but its components are the 30 members' (averaging them in put the face 0.375 m off, between the two)."""
    draws, lp = _scene_draws(np.random.default_rng(0))
    # the other component is far from the face by the matching distance
    from samplers.posterior import component_distance

    assert component_distance(draws[-1][1][None, :], draws[0][1][None, :])[0, 0] > MATCH_THRESHOLD
    post = _posterior(draws, lp)
    ms = post.model_set(max_per_k=1)
    assert len(ms) == 1 and abs(ms[0].probability - 1.0) < 1e-12
    m = ms[0]
    assert m.n_draws == 30
    j = int(np.argmin(np.abs(m.mean[:, 0] - 2.0)))
    assert abs(m.mean[j, 1]) < 0.01 and abs(m.mean[j, 0] - 2.0) < 0.01
    assert m.sd_mean[j, 1] < 0.01


def test_distinct_models_each_summarise_their_own_draws():
    draws, lp = _scene_draws(np.random.default_rng(1))
    ms = _posterior(draws, lp).model_set()
    assert [round(m.probability, 6) for m in ms] == [0.75, 0.25]
    assert [m.n_draws for m in ms] == [30, 10]
    ys = [sorted(m.mean[:, 1].round(3).tolist()) for m in ms]
    assert ys == [[0.0, 0.0], [0.0, 1.5]]


def test_a_member_stays_in_the_first_model_it_matches():
    """A draw within the threshold of the first reference belongs to that model even when a later
    reference matches it more closely: membership is decided once, in reference order, so the
    models' probabilities do not depend on which references come after."""
    r = 0.2 * np.sqrt(MATCH_THRESHOLD)  # the face's matching radius (sqrt(a) = 0.2 m)
    wall = lambda: _row(0.0, 0.0, 0.0, 1.0, 0.1, 0.6, 60)  # noqa: E731
    face = lambda y: _row(2.0, y, 1.0, 0.04, 0.04, 0.35, 30)  # noqa: E731
    draws = [[wall(), face(0.0)]] + [[wall(), face(0.9 * r)] for _ in range(5)] + [[wall(), face(1.5 * r)]
                                                                                  for _ in range(4)]
    lp = np.concatenate([[20.0], np.linspace(0, 1, 5), np.linspace(5, 6, 4)])
    ms = _posterior(draws, lp).model_set()
    assert [m.n_draws for m in ms] == [6, 4]
    assert [round(m.probability, 6) for m in ms] == [0.6, 0.4]
