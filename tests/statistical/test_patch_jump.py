"""Tests of the patch family's mode jump (``docs/patch_model.md`` §9, ``moves/jump.py``, ``modes.py``).

The proposal density is rebuilt here independently (SciPy distributions, the k! labellings
summed by brute force), its draws are checked against it, and prior recovery runs with k moved by
the jump alone, with a negative control that must fail.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import special, stats
from test_patch_statistical import _k_prior, _z, prior_model  # noqa: F401  (a fixture)

from samplers.families.patch import model as M
from samplers.families.patch import modes
from samplers.families.patch.layout import NCOL, NGLOB, Col, Glob
from samplers.families.patch.layout import JumpCol as J
from samplers.families.patch.moves import jump as JM


def _prior_rows(pr, rng, k, n):
    """n configurations of k components drawn from the prior with NumPy (no sampler code)."""
    from test_patch_statistical import _independent_components

    comp = _independent_components(pr, rng, n * k).reshape(n, k, 7)
    rows = np.full((n, k, NCOL), np.nan)
    rows[:, :, Col.CX], rows[:, :, Col.CY], rows[:, :, Col.CZ] = comp[..., 0], comp[..., 1], comp[..., 2]
    rows[:, :, Col.TH], rows[:, :, Col.LEN], rows[:, :, Col.HGT] = comp[..., 3], comp[..., 4], comp[..., 5]
    rows[:, :, Col.LT] = np.log(comp[..., 6])
    w = rng.dirichlet(np.ones(k + 1), size=n)
    rows[:, :, Col.W] = w[:, 1:]
    return rows, w[:, 0]


def _fake_runs(model, rng, ks=(1, 2, 3), n=400, spread=None):
    """Pilot-like runs: per k, n draws; ``spread`` None: straight from the prior (a library as broad as the
    prior), else jittered copies of one prior draw."""
    runs = []
    km = model.k_max
    for k in ks:
        rows, w0 = _prior_rows(model.problem.prior, rng, k, 1 if spread is not None else n)
        if spread is not None:
            base = rows[0]
            rows = np.repeat(base[None], n, axis=0)
            rows[:, :, [Col.CX, Col.CY, Col.CZ]] += spread * rng.standard_normal((n, k, 3))
            rows[:, :, Col.TH] = np.mod(rows[:, :, Col.TH] + spread * rng.standard_normal((n, k)), np.pi)
            rows[:, :, Col.LEN] *= np.exp(spread * rng.standard_normal((n, k)))
            rows[:, :, Col.HGT] *= np.exp(0.3 * spread * rng.standard_normal((n, k)))
            rows[:, :, Col.LT] += spread * rng.standard_normal((n, k))
            w = rng.dirichlet(50 * np.concatenate([[0.3], np.full(k, 0.7 / k)]), size=n)
            rows[:, :, Col.W] = w[:, 1:]
            w0 = w[:, 0]
        R = np.full((n, km, NCOL), np.nan)
        R[:, :k] = rows
        g = np.zeros((n, NGLOB))
        g[:, Glob.W0] = w0
        runs.append({"rows": R, "glob": g})
    return runs


def _scipy_template_logpdf(x, t, pr):
    """One template's density of a row, from SciPy distributions."""
    ct, st = t[J.CT], t[J.ST]
    dx, dy = x[Col.CX] - t[J.CX], x[Col.CY] - t[J.CY]
    u, v = ct * dx + st * dy, -st * dx + ct * dy
    a, b = u - x[Col.LEN] / 2, u + x[Col.LEN] / 2
    zl, zh = x[Col.CZ] - x[Col.HGT] / 2, x[Col.CZ] + x[Col.HGT] / 2
    lp = stats.norm.logpdf(a, t[J.M_A], t[J.S_A]) + stats.norm.logpdf(b, t[J.M_B], t[J.S_B])
    lp += stats.norm.logpdf(v, t[J.M_V], t[J.S_V]) + stats.norm.logpdf(x[Col.LT], t[J.M_LT], t[J.S_LT])
    lo = (pr.z_floor - t[J.M_ZL]) / t[J.S_ZL]
    lp += stats.truncnorm.logpdf(zl, lo, np.inf, loc=t[J.M_ZL], scale=t[J.S_ZL])
    hi = (pr.z_ceil - t[J.M_ZH]) / t[J.S_ZH]
    lp += stats.truncnorm.logpdf(zh, -np.inf, hi, loc=t[J.M_ZH], scale=t[J.S_ZH])
    # theta in [0, pi): 2 theta ~ von Mises(2 TH, KAPPA) on the circle, so p(theta) = 2 vm(2 theta)
    lp += math.log(2.0) + stats.vonmises.logpdf(2 * x[Col.TH], t[J.KAPPA], loc=2 * t[J.TH])
    return lp


def _scipy_log_q(jl, comp, k, w0, pr):
    """The proposal's density written out: the modes with k components, all k! labellings."""
    terms = []
    M_ = jl.k.shape[0]
    for m in range(M_):
        if jl.k[m] != k:
            continue
        T = jl.rows[jl.off[m]:jl.off[m] + k]
        s = []
        for perm in itertools.permutations(range(k)):
            alpha = np.concatenate([[jl.alpha0[m]], T[list(perm), J.ALPHA]])
            w = np.concatenate([[w0], comp[:k, Col.W]])
            lp = stats.dirichlet.logpdf(w / w.sum(), alpha)
            lp += sum(_scipy_template_logpdf(comp[j], T[perm[j]], pr) for j in range(k))
            s.append(lp)
        terms.append(special.logsumexp(s) - math.log(math.factorial(k)))
    return special.logsumexp(terms) - math.log(M_) if terms else -np.inf


@pytest.fixture(scope="module")
def jump_model(prior_model):  # noqa: F811  (the fixture imported above)
    rng = np.random.default_rng(5)
    runs = _fake_runs(prior_model, rng, spread=0.05)
    return modes.with_jump(prior_model, modes.jump_library(prior_model, runs))


def test_library_has_one_mode_per_run(jump_model):
    jl = jump_model.jump
    assert list(jl.k) == [1, 2, 3] and list(jl.off) == [0, 1, 3] and jl.rows.shape == (6, len(J))
    assert np.all(jl.rows[:, [J.S_A, J.S_B, J.S_V, J.S_ZL, J.S_ZH, J.S_LT]] > 0)


def test_jump_density_matches_an_independent_scipy_version(jump_model):
    jl, pr = jump_model.jump, jump_model.problem.prior
    rng = np.random.default_rng(7)
    sc = M.make_scratch(jump_model.n, jump_model.k_max)
    comp = np.zeros((jump_model.k_max, NCOL))
    n = 0
    for m in range(3):
        for _ in range(5):
            k, w0 = JM.jump_draw(rng, jl, m, pr, comp)
            if np.any(comp[:k, Col.LEN] <= 0) or np.any(comp[:k, Col.HGT] <= 0):
                continue
            got = JM.jump_log_q(comp, k, w0, jl, pr, sc.perm_g, sc.perm_f)
            want = _scipy_log_q(jl, comp, k, w0, pr)
            assert np.isfinite(want) and got == pytest.approx(want, abs=1e-8), (m, got, want)
            n += 1
    assert n >= 12
    # off the support: a k no mode has, a bottom edge below the floor
    assert JM.jump_log_q(comp, 4, 0.2, jl, pr, sc.perm_g, sc.perm_f) == -np.inf
    k, w0 = JM.jump_draw(rng, jl, 0, pr, comp)
    comp[0, Col.HGT] = 2 * (comp[0, Col.CZ] - pr.z_floor) + 0.01
    assert JM.jump_log_q(comp, k, w0, jl, pr, sc.perm_g, sc.perm_f) == -np.inf


def test_jump_draws_follow_the_density(jump_model):
    """One-component mode: each coordinate's draws against its marginal (K-S), the weight's Beta marginal."""
    jl, pr = jump_model.jump, jump_model.problem.prior
    t = jl.rows[0]
    rng = np.random.default_rng(9)
    comp = np.zeros((jump_model.k_max, NCOL))
    n = 3000
    cols = {q: np.empty(n) for q in ("a", "b", "v", "zl", "zh", "lt", "th", "w0")}
    for i in range(n):
        _, w0 = JM.jump_draw(rng, jl, 0, pr, comp)
        x = comp[0]
        dx, dy = x[Col.CX] - t[J.CX], x[Col.CY] - t[J.CY]
        u, v = t[J.CT] * dx + t[J.ST] * dy, -t[J.ST] * dx + t[J.CT] * dy
        cols["a"][i], cols["b"][i], cols["v"][i] = u - x[Col.LEN] / 2, u + x[Col.LEN] / 2, v
        cols["zl"][i], cols["zh"][i] = x[Col.CZ] - x[Col.HGT] / 2, x[Col.CZ] + x[Col.HGT] / 2
        cols["lt"][i], cols["th"][i], cols["w0"][i] = x[Col.LT], x[Col.TH], w0
    ref = {"a": stats.norm(t[J.M_A], t[J.S_A]), "b": stats.norm(t[J.M_B], t[J.S_B]),
           "v": stats.norm(t[J.M_V], t[J.S_V]), "lt": stats.norm(t[J.M_LT], t[J.S_LT]),
           "zl": stats.truncnorm((pr.z_floor - t[J.M_ZL]) / t[J.S_ZL], np.inf, loc=t[J.M_ZL], scale=t[J.S_ZL]),
           "zh": stats.truncnorm(-np.inf, (pr.z_ceil - t[J.M_ZH]) / t[J.S_ZH], loc=t[J.M_ZH], scale=t[J.S_ZH]),
           "w0": stats.beta(jl.alpha0[0], t[J.ALPHA])}
    for q, dist in ref.items():
        assert stats.kstest(cols[q], dist.cdf).pvalue > 1e-3, q
    # the yaw: 2 theta von Mises about 2 TH, folded onto [0, pi)
    d = np.mod(2 * cols["th"] - 2 * t[J.TH] + np.pi, 2 * np.pi) - np.pi
    assert stats.kstest(d, stats.vonmises(t[J.KAPPA]).cdf).pvalue > 1e-3
    # a wrong scale is told apart (the test has power)
    assert stats.kstest(cols["v"], stats.norm(t[J.M_V], 1.3 * t[J.S_V]).cdf).pvalue < 1e-3


def test_draws_of_a_mode_come_in_a_uniformly_random_order(jump_model):
    jl, pr = jump_model.jump, jump_model.problem.prior
    rng = np.random.default_rng(4)
    comp = np.zeros((jump_model.k_max, NCOL))
    T = jl.rows[jl.off[2]:jl.off[2] + 3]
    first = np.zeros(3)
    for _ in range(1500):
        JM.jump_draw(rng, jl, 2, pr, comp)
        first[np.argmin(np.hypot(comp[0, Col.CX] - T[:, J.CX], comp[0, Col.CY] - T[:, J.CY]))] += 1
    assert stats.chisquare(first).pvalue > 1e-3, first


def test_with_jump_refuses_a_library_the_kernels_cannot_use(jump_model):
    jl = jump_model.jump
    with pytest.raises(ValueError, match="mode 0"):
        modes.with_jump(jump_model, jl._replace(k=np.array([JM.JUMP_KMAX + 1, 2, 3])))
    bad = jl.rows.copy()
    bad[0, J.S_V] = 0.0
    with pytest.raises(ValueError, match="scale"):
        modes.with_jump(jump_model, jl._replace(rows=bad))


@pytest.fixture(scope="module")
def small_world():
    """Likelihood off, in a small world (``test_patch_statistical._geweke_setup``'s) where t and beta_t are
    tight: there an independence proposal fitted to prior draws is close enough to the prior to be
    accepted a few per cent of the time; split/merge and birth/death off, so only the jump changes k."""
    import dataclasses

    from test_patch_statistical import _broad, _geweke_setup

    sensor, priors, box, _, prob = _geweke_setup()
    priors = dataclasses.replace(priors, t_shape=10.0, scale_g=400.0, scale_h_rel=400.0, k_max=3)
    m = M.make_model(prob.points, sensor, priors, box=box, prior_only=True)
    return M.PatchModel(problem=m.problem, tune=_broad(m.tune, p_sm=0.0, p_bd=0.0), library=m.library,
                        prior_only=True)


def _prior_run_jump(model, sweeps, seed, shift=0.0):
    rng = np.random.default_rng(seed)
    jl = modes.jump_library(model, _fake_runs(model, rng), tries=2)
    if shift:  # the k = 1 mode's density misstated (its draws unchanged)
        rows = jl.rows.copy()
        rows[0, J.K0] += shift
        jl = jl._replace(rows=rows)
    m = modes.with_jump(model, jl)
    rows, w0 = _prior_rows(model.problem.prior, rng, 1, 1)
    glob = np.zeros(NGLOB)
    glob[Glob.W0], glob[Glob.KAPPA], glob[Glob.BETA_T] = w0[0], 0.5, 9e-3
    return M.run_chain(np.random.default_rng(seed + 10), m, M.state_from_fit(m, rows[0], glob), sweeps, burn=1000)


@pytest.fixture(scope="module")
def jump_prior_run(small_world):
    return _prior_run_jump(small_world, 100_000, seed=1)


def test_prior_recovery_with_the_jump_alone(jump_prior_run):
    """Likelihood off, k moved only by the jump between modes with k = 1, 2, 3: p(k) is the prior's on 1..3."""
    out = jump_prior_run
    tried, acc = out["counts"][M.Move.JUMP]
    assert tried == 200_000 and acc > 2000, (tried, acc)  # twice per sweep; accepted ~3 %
    assert out["counts"][M.Move.BIRTH, 0] == 0 and out["counts"][M.Move.SPLIT, 0] == 0
    k = out["k"][1000:]
    assert set(np.unique(k)) == {1, 2, 3}
    p = _k_prior(1.0, 3)
    for j in (1, 2, 3):
        assert abs(_z(k == j, p[j - 1])) < 4.0, (j, np.mean(k == j), p[j - 1])


def test_prior_recovery_with_the_jump_negative_control(small_world):
    """The k = 1 mode's density understated by 2 nats: p(k) must notice."""
    out = _prior_run_jump(small_world, 100_000, seed=1, shift=-2.0)
    k = out["k"][1000:]
    p = _k_prior(1.0, 3)
    assert abs(_z(k == 1, p[0])) > 6.0, (np.mean(k == 1), p[0])
