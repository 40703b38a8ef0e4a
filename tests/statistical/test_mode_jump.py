"""Tests of the mode jump (k) of the plane sampler (docs/rjmcmc_plane.md §15).

The proposal density is rebuilt here independently (SciPy, a brute-force sum over the k!
labellings), the acceptance ratio is assembled from the NumPy log likelihood and the log prior,
the draws are checked against the density, and prior recovery runs with the move on (with a
negative control).  Not here: Geweke's test with the move on.  With a library as broad as the
prior, on the Geweke test's 8-point data, a one-off try of 20 000 sweeps accepted the jump
almost never, so that test would not check the move.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import special, stats
from test_plane3d import _scene

from bayesdock.priors import PlanePriors
from samplers.families import plane3d as P
from samplers.families.labelling import log_permanent
from samplers.families.plane3d.model import stats_from_z


def _fake_runs(rng, model, ks=(1, 2, 3), n=150, spread=0.05):
    """Pilot-like runs: per k, ``n`` jittered copies of one prior draw with that k."""
    runs = []
    for k in ks:
        while True:
            s = P.state_from_prior(rng, model)
            if s.k == k:
                break
        par = np.full((n, model.k_max + 1, P.NPAR + 1), np.nan)
        for d in range(n):
            q = s.par[:k + 1, :].copy()
            q[1:, 0:3] += spread * rng.standard_normal((k, 3))
            q[1:, P.TH] = np.mod(q[1:, P.TH] + spread * rng.standard_normal(k), np.pi)
            for col in (P.A, P.B, P.T):
                q[1:, col] *= np.exp(spread * rng.standard_normal(k))
            q[1:, P.A] = np.maximum(q[1:, P.A], model.pri[P.P_ACRIT])
            q[1:, P.B] = np.maximum(q[1:, P.B], model.pri[P.P_BCRIT])
            q[1:, P.T] = np.maximum(q[1:, P.T], model.pri[P.P_TCRIT])
            w = rng.dirichlet(200 * q[:, P.W] + 1)
            q[:, P.W] = w
            par[d, :k + 1, :P.NPAR] = q
        runs.append({"par": par})
    return runs


def _model_with_jump(thickness="free", seed=3, n=200):
    rng = np.random.default_rng(seed)
    X, _, _ = _scene(rng, n_wall=n)
    pr = PlanePriors(k_max=5)
    model = P.make_model(X, pr, thickness=thickness)
    return P.with_jump(model, P.jump_library(model, _fake_runs(rng, model))), rng


def _numpy_log_q(model, k, par):
    """The proposal density, written out: equal mixture over the modes with k components of a
    Dirichlet times independent components, averaged over all k! labellings."""
    jlib, jmodes = model.jlib, model.jmodes
    pri = model.pri
    free = pri[P.P_FREE] != 0
    crit = (pri[P.P_ACRIT], pri[P.P_BCRIT], pri[P.P_TCRIT])
    vals = []
    for m in range(jmodes.shape[0]):
        if int(jmodes[m, 1]) != k:
            continue
        off = int(jmodes[m, 0])
        rows = jlib[off:off + k]
        alpha0 = jmodes[m, 2]

        def comp(p, r):
            c, s = math.cos(r[3]), math.sin(r[3])
            dx, dy, dz = p[0] - r[0], p[1] - r[1], p[2] - r[2]
            lq = (stats.norm.logpdf(c * dx + s * dy, 0, r[7]) + stats.norm.logpdf(-s * dx + c * dy, 0, r[8])
                  + stats.norm.logpdf(dz, 0, r[9]))
            kap = r[P.JKAPPA]
            # theta in [0, pi): 2 theta ~ von Mises(2 theta_c, kappa), so p(theta) = 2 vM(2 theta)
            lq += math.log(2.0) + stats.vonmises.logpdf(2 * p[3], kap, loc=2 * r[3])
            for q, col in enumerate((P.A, P.B, P.T)[:3 if free else 2]):
                if p[col] < crit[q]:
                    return -np.inf
                x = math.log(p[col])
                a = (math.log(crit[q]) - r[4 + q]) / r[11 + q]
                lq += stats.truncnorm.logpdf(x, a, np.inf, loc=r[4 + q], scale=r[11 + q]) - x
            return lq

        terms = []
        for perm in itertools.permutations(range(k)):
            lq = sum(comp(par[j + 1], rows[perm[j]]) for j in range(k))
            al = np.concatenate([[alpha0], rows[list(perm), P.JALPHA]])
            w = par[:k + 1, P.W] / par[:k + 1, P.W].sum()
            lq += stats.dirichlet.logpdf(w, al)
            terms.append(lq)
        vals.append(special.logsumexp(terms) - math.log(math.factorial(k)))
    if not vals:
        return -np.inf
    return float(special.logsumexp(vals) - math.log(jmodes.shape[0]))


def test_log_permanent_is_the_sum_over_labellings():
    rng = np.random.default_rng(1)
    for k in range(1, 6):
        G = rng.normal(scale=30.0, size=(k, k)) - 500.0  # far from 0: the log-domain recursion must cope
        G[rng.random((k, k)) < 0.2] = -np.inf
        terms = [sum(G[j, p[j]] for j in range(k)) for p in itertools.permutations(range(k))]
        ref = special.logsumexp(terms)
        got = log_permanent(G.copy(), k, np.empty(1 << k))
        if np.isfinite(ref):
            assert got == pytest.approx(ref, abs=1e-9)
        else:
            assert got == -np.inf


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_jump_density_matches_an_independent_numpy_version(thickness):
    model, rng = _model_with_jump(thickness)
    assert model.jmodes.shape[0] == 3 and model.tune[P.T_JUMP] == 1.0
    for mode in range(3):
        for _ in range(3):
            k, par = P.jump_draw(rng, model, mode)
            # also a state a little off the draw (another labelling's terms matter there)
            par2 = par.copy()
            par2[1:k + 1, 0:3] += 0.02 * rng.standard_normal((k, 3))
            for pp in (par, par2):
                ref = _numpy_log_q(model, k, pp)
                got = P.jump_log_q(model, k, pp)
                assert np.isfinite(ref)
                assert got == pytest.approx(ref, rel=1e-9, abs=1e-7)
    # off the support: a k no mode has, and a size below its floor
    k, par = P.jump_draw(rng, model, 2)
    assert P.jump_log_q(model, 4, np.vstack([par[:4], par[1:2], par[5:]])) == -np.inf
    bad = par.copy()
    bad[1, P.B] = 0.5 * model.pri[P.P_BCRIT]
    assert P.jump_log_q(model, k, bad) == -np.inf


def test_jump_draws_follow_the_density():
    """Draws of a one-component mode against the marginals its density defines (K-S)."""
    model, rng = _model_with_jump("free")
    r = model.jlib[int(model.jmodes[0, 0])]
    draws = np.array([P.jump_draw(rng, model, 0)[1][1] for _ in range(3000)])
    c, s = math.cos(r[3]), math.sin(r[3])
    ed = c * (draws[:, 0] - r[0]) + s * (draws[:, 1] - r[1])
    en = -s * (draws[:, 0] - r[0]) + c * (draws[:, 1] - r[1])
    p = {"d": stats.kstest(ed / r[7], "norm").pvalue, "n": stats.kstest(en / r[8], "norm").pvalue,
         "z": stats.kstest((draws[:, 2] - r[2]) / r[9], "norm").pvalue,
         "yaw": stats.kstest(np.mod(2 * draws[:, P.TH] - 2 * r[3] + np.pi, 2 * np.pi) - np.pi,
                             stats.vonmises(r[P.JKAPPA]).cdf).pvalue}
    crit = (model.pri[P.P_ACRIT], model.pri[P.P_BCRIT], model.pri[P.P_TCRIT])
    for q, (name, col) in enumerate((("a", P.A), ("b", P.B), ("t", P.T))):
        a = (math.log(crit[q]) - r[4 + q]) / r[11 + q]
        p[name] = stats.kstest(np.log(draws[:, col]), stats.truncnorm(a, np.inf, loc=r[4 + q],
                                                                      scale=r[11 + q]).cdf).pvalue
    al = np.array([model.jmodes[0, 2], r[P.JALPHA]])
    p["w"] = stats.kstest(draws[:, P.W], stats.beta(al[1], al[0]).cdf).pvalue
    assert min(p.values()) > 1e-3, p


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_draws_of_a_two_component_mode_pair_each_component_with_its_weight(thickness):
    """Labelling and weights: in a k = 2 mode's draws the component nearest library row l carries a
    weight with that row's Beta(alpha_l, sum alpha - alpha_l) marginal; the fixed family's t is gamma a."""
    model, rng = _model_with_jump(thickness)
    mode = [int(v) for v in model.jmodes[:, P.JM_K]].index(2)
    off = int(model.jmodes[mode, P.JM_OFF])
    rows = model.jlib[off:off + 2]
    al = np.r_[model.jmodes[mode, P.JM_ALPHA0], rows[:, P.JALPHA]]
    w_of = [[], []]
    first = [0, 0]
    for _ in range(2000):
        k, par = P.jump_draw(rng, model, mode)
        assert k == 2
        for j in (1, 2):
            d = [np.sum((par[j, 0:3] - r[0:3]) ** 2) for r in rows]
            w_of[int(np.argmin(d))].append(par[j, P.W])
        first[int(np.argmin([np.sum((par[1, 0:3] - r[0:3]) ** 2) for r in rows]))] += 1
        if thickness == "fixed":
            assert np.allclose(par[1:3, P.T], model.pri[P.P_GAMMA] * par[1:3, P.A])
    for q in range(2):
        assert len(w_of[q]) == 2000
        assert stats.kstest(w_of[q], stats.beta(al[q + 1], al.sum() - al[q + 1]).cdf).pvalue > 1e-3
    # the order is uniformly random (the density is symmetrised, the draw shuffled)
    assert stats.binomtest(first[0], 2000).pvalue > 1e-3


def test_with_jump_rejects_a_library_the_kernels_cannot_use():
    model, _ = _model_with_jump("free")
    jlib, jmodes = model.jlib.copy(), model.jmodes.copy()
    bad = jmodes.copy()
    bad[0, P.JM_K] = model.k_max + 1
    with pytest.raises(ValueError, match="k = "):
        P.with_jump(model, (jlib, bad))
    low = jlib.copy()
    low[0, P.JC + 5] = math.log(model.pri[P.P_BCRIT]) - 1.0
    with pytest.raises(ValueError, match="floor"):
        P.with_jump(model, (low, jmodes))


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_mode_jump_ratio_is_the_posterior_over_proposal_ratio(thickness):
    model, rng = _model_with_jump(thickness)
    s = P.state_from_prior(rng, model)
    while s.k > 3:
        s = P.state_from_prior(rng, model)
    # a current state the proposal covers: a draw of the mode with its k
    mode = [int(v) for v in model.jmodes[:, 1]].index(s.k)
    k0, par0 = P.jump_draw(rng, model, mode)
    s = P.PlaneState(k0, par0, s.z, s.stats, s.hyp)
    checked = 0
    for m in range(3):
        k2, par2 = P.jump_draw(rng, model, m)
        lr = P.mode_jump_log_ratio(model, s, k2, par2)
        s2 = P.PlaneState(k2, par2, s.z, s.stats, s.hyp)
        ref = ((P.log_posterior(model, s2) - _numpy_log_q(model, k2, par2))
               - (P.log_posterior(model, s) - _numpy_log_q(model, k0, par0)))
        if np.isfinite(ref):
            assert lr == pytest.approx(ref, rel=1e-9, abs=1e-6)
            checked += 1
        else:
            assert lr == -np.inf
    assert checked >= 2


def test_mode_jump_move_is_pure_and_redraws_the_allocations():
    model, rng = _model_with_jump("free")
    # make the jump certain to be tried from a state on its support
    k0, par0 = P.jump_draw(rng, model, 1)
    s = P.make_state(model, par0[1:k0 + 1, 0:3], par0[1:k0 + 1, P.TH], par0[1:k0 + 1, P.A], par0[1:k0 + 1, P.B],
                     par0[:k0 + 1, P.W], t=par0[1:k0 + 1, P.T])
    before = s.copy()
    accepted = 0
    for _ in range(30):
        s2, info = P.mode_jump_move(rng, model, s)
        assert info["move"] == "jump"
        np.testing.assert_array_equal(s.par, before.par)
        if info["accepted"]:
            accepted += 1
            # the allocations follow the new parameters (stats consistent with z)
            st = np.zeros_like(s2.stats)
            stats_from_z(model.xc, model.yc, model.zc, s2.z, s2.k, st)
            np.testing.assert_allclose(st, s2.stats, atol=1e-9)
        else:
            np.testing.assert_array_equal(s2.par, s.par)
    assert 1 <= accepted < 30, accepted


# ----------------------------------------------------------------------------- prior recovery with the jump


def _prior_library(rng, model, n=400):
    """A mode per k = 1..k_max whose 'pilot draws' are independent prior draws with that k (any fixed
    library is valid; this one is as broad as the prior, so that the jump is accepted under it)."""
    runs = []
    for k in range(1, model.k_max + 1):
        par = np.full((n, model.k_max + 1, P.NPAR + 1), np.nan)
        d = 0
        while d < n:
            s = P.state_from_prior(rng, model)
            if s.k == k:
                par[d, :k + 1, :P.NPAR] = s.par[:k + 1]
                d += 1
        runs.append({"par": par})
    return P.jump_library(model, runs)


def _prior_run_jump(sweeps, seed, shift=0.0, k_max=3):
    from test_plane3d import _library, _tune

    rng = np.random.default_rng(seed)
    X, _, _ = _scene(rng, n_wall=40)
    pr = PlanePriors(k_max=k_max, kappa_vis=2.0)
    model = P.make_model(X, pr, prior_only=True, tune=_tune(), library=_library(rng, P.default_box(X)))
    jlib, jmodes = _prior_library(rng, model)
    jmodes = jmodes.copy()
    jmodes[0, P.JM_CONST] += shift  # negative control: the k = 1 mode's density off by a constant
    model = P.with_jump(model, (jlib, jmodes), attempts=2)
    out = P.run_chain(rng, model, P.state_from_prior(rng, model), sweeps, burn=1000, thin=25)
    return model, out


def test_prior_recovery_with_mode_jump():
    from test_plane3d import _prior_pvalues

    model, out = _prior_run_jump(60_000, seed=31)
    acc = out["counts"][P.M_JUMP]
    assert acc[0] == 120_000 and acc[1] > 1_000, acc  # tried twice per sweep, accepted ~1.6 %
    pv = _prior_pvalues(model, out)
    assert min(pv.values()) > 1e-3, pv


def test_prior_recovery_with_mode_jump_negative_control():
    from test_plane3d import _prior_pvalues

    # q's density for the k = 1 mode understated by 2 nats (its draws unchanged): the ratio is
    # then wrong whenever that mode is involved, and p(k) must notice
    model, out = _prior_run_jump(60_000, seed=31, shift=-2.0)
    pv = _prior_pvalues(model, out)
    assert pv["k"] < 1e-3, pv


# ----------------------------------------------------------------------------- through sample_planes


def test_mode_jump_run_is_reproducible_and_resumes_bit_for_bit(tmp_path):
    """The pilots are a function of the data and seed: a resumed run rebuilds the same library
    (the checkpoint's model digest matches) and continues the chains exactly."""
    from test_checkpoint import PRI, X, _same

    from samplers.rjmcmc import em_starts, sample_planes

    starts = em_starts(X, PRI, None, seed=5)
    kw = dict(chains=2, sweeps=200, burn=40, seed=5, processes=1, progress=False, init=starts, mode_jump=True)
    ref = sample_planes(X, PRI, **kw)
    assert np.all(ref.counts[:, P.M_JUMP, 0] == 200)  # tried once per sweep in each chain
    f = tmp_path / "ck.npz"
    sample_planes(X, PRI, **{**kw, "sweeps": 90}, checkpoint=f, checkpoint_every=30)
    res = sample_planes(X, PRI, **kw, checkpoint=f, checkpoint_every=30, resume=True)
    _same(ref, res)
    # the library's modes are reported: one per distinct EM start that gave a mode, each its k
    ks = ref.jump_mode_k
    assert ks is not None and 1 <= len(ks) <= len({id(f) for f in starts})
    assert all(isinstance(v, int) and 1 <= v <= P.JUMP_KMAX for v in ks)
    assert ref.diagnostics()["jump_mode_k"] == list(ks) and res.jump_mode_k == ks
    off = sample_planes(X, PRI, **{**kw, "mode_jump": False})
    assert np.all(off.counts[:, P.M_JUMP, 0] == 0)
    assert off.jump_mode_k is None and "jump_mode_k" not in off.diagnostics()
    # the trace's mean acceptance counts the jump's flag only where the jump ran
    for post, ran in ((ref, True), (off, False)):
        st = post.trace.sample_stats
        flags = [st[f"accept_{m}"].values for m in ("split_merge", "birth_death", "merge_split", "junk_birth_death")]
        flags += [st["accept_mode_jump"].values] if ran else []
        assert np.sum(flags[0] + flags[1]) > 0  # so that the count of flags matters
        np.testing.assert_allclose(st["acceptance"].values, sum(flags) / len(flags))
