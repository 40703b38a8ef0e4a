"""Tests of the Richardson & Green (1997) reference sampler (samplers.families.normal1d).

Default run (``pytest``): fast versions, the whole file well under a minute once
Numba's cache is warm.  ``pytest -m slow`` runs the long statistical versions.

What is checked:

* galaxy data: p(k | y) within total variation 0.03 of R&G's Table 1 (200,000
  sweeps, 20,000 burn-in, fast; 4 x 1,000,000 in the slow run), and the
  published acceptance rates (about 11 % split/merge, 19 % birth/death);
* enzyme and acidity data run (their p(k) is printed, with ``pytest -s``);
* the split/merge map: bijection, Jacobian by finite differences, and the
  compiled log acceptance ratios against an independent computation from scipy
  densities (split and birth);
* prior recovery with the likelihood off (k uniform: chi-square with ESS-scaled
  counts; beta ~ Gamma(g, h) and a standardised mean of the mu's ~ N(0, 1): K-S on
  thinned draws), with negative controls (deliberately broken samplers and a wrong
  reference distribution are rejected);
* Geweke's (2004) joint-distribution test, with negative controls;
* determinism, move invariants, degenerate data, input errors, the JSON result.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from bayesdock.errors import InputError
from bayesdock.traces import ess
from samplers.families import normal1d as nd
from samplers.families.normal1d.layout import Consts, State
from samplers.families.normal1d.moves.birthdeath import birth_death
from samplers.families.normal1d.moves.splitmerge import split_merge
from samplers.families.normal1d.sweep import new_state

DATA = Path(__file__).parents[1] / "data" / "rg1997"

#: R&G (1997) Table 1, galaxy data, posterior of k under the default priors
TABLE1_GALAXY = {3: .061, 4: .128, 5: .182, 6: .199, 7: .160, 8: .109, 9: .071,
                 10: .040, 11: .023, 12: .013, 13: .006, 14: .003}


def tv_to_table1(k_posterior: dict) -> float:
    """Total variation distance between a p(k) dict and Table 1 (0 where not given)."""
    ks = set(k_posterior) | set(TABLE1_GALAXY)
    return 0.5 * sum(abs(k_posterior.get(k, 0.0) - TABLE1_GALAXY.get(k, 0.0)) for k in ks)


def load(name):
    return nd.read_data(DATA / f"{name}.dat")


@pytest.fixture(scope="module")
def galaxy():
    return load("galaxy")


@pytest.fixture(scope="module")
def galaxy_run(galaxy):
    return nd.sample(galaxy, sweeps=200_000, burn=20_000, seed=20240601, chains=1,
                     processes=1, progress=False)


# --------------------------------------------------------------------------- data


def test_data_files_read(galaxy):
    assert galaxy.size == 82
    assert np.sort(galaxy)[77] == pytest.approx(26.960)
    assert load("enzyme").size == 245
    assert load("acidity_log").size == 155


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("\n  \n", "empty"),
    ("1.0 2.0 abc 3.0", "value 3 is not a number"),
    ("1.0 nan 2.0", "not finite"),
    ("1.0 inf 2.0", "not finite"),
    ("3.5", "at least 2 values"),
    ("2.0 2.0 2.0", "identical"),
    ("5\n1.5 2.5 3.5", "count n = 5 but 3 values follow"),
    ("1\n1.5", "at least 2 values"),
])
def test_read_data_errors(tmp_path, text, message):
    p = tmp_path / "d.dat"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as ei:
        nd.read_data(p)
    assert str(p) in str(ei.value) and "\n" not in str(ei.value)


def test_read_data_missing_and_directory(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        nd.read_data(tmp_path / "nope.dat")
    with pytest.raises(InputError, match="directory"):
        nd.read_data(tmp_path)
    b = tmp_path / "bin.dat"
    b.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(InputError):
        nd.read_data(b)


def test_read_data_formats(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("3\n1.5, 2.5\n3.5\n")
    assert nd.read_data(p).tolist() == [1.5, 2.5, 3.5]
    p.write_text("1.5 2.5 3.5\n")                    # no count line
    assert nd.read_data(p).tolist() == [1.5, 2.5, 3.5]
    p.write_text("3\n5\n7\n")                        # integer data: first line is data
    assert nd.read_data(p).tolist() == [3.0, 5.0, 7.0]


def test_priors_defaults(galaxy):
    pr = nd.Normal1dPriors.from_data(galaxy)
    r = galaxy.max() - galaxy.min()
    assert pr.xi == pytest.approx(0.5 * (galaxy.max() + galaxy.min()))
    assert pr.kappa == pytest.approx(1 / r**2) and pr.h == pytest.approx(10 / r**2)
    assert (pr.alpha, pr.g, pr.delta, pr.k_max) == (2.0, 0.2, 1.0, 30)
    assert nd.Normal1dPriors.from_data(galaxy, k_max=10).k_max == 10
    with pytest.raises(InputError):
        nd.Normal1dPriors(kappa=-1.0).validate()
    with pytest.raises(InputError):
        nd.Normal1dPriors(k_max=0).validate()


def test_sample_argument_errors(galaxy):
    for kw in (dict(sweeps=0, burn=0), dict(sweeps=10, burn=10), dict(sweeps=10, burn=-1)):
        with pytest.raises(InputError):
            nd.sample(galaxy, seed=1, processes=1, progress=False, **kw)


# --------------------------------------------------------------------------- split/merge map


def _num_jacobian(f, x, eps=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        h = eps * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((np.asarray(f(*xp)) - np.asarray(f(*xm))) / (2 * h))
    return np.column_stack(cols)


def test_split_merge_bijection_and_jacobian():
    rng = np.random.default_rng(0)
    for _ in range(50):
        w, mu, s2 = rng.uniform(0.05, 0.9), rng.normal(0, 3), rng.uniform(0.1, 4)
        u = rng.beta(2, 2), rng.beta(2, 2), rng.beta(1, 1)
        out = nd.split_transform(w, mu, s2, *u)
        w1, w2, m1, m2, v1, v2 = out
        assert m1 < m2
        # moments kept
        assert w1 + w2 == pytest.approx(w)
        assert w1 * m1 + w2 * m2 == pytest.approx(w * mu)
        assert w1 * (m1**2 + v1) + w2 * (m2**2 + v2) == pytest.approx(w * (mu**2 + s2))
        back = nd.merge_transform(w1, w2, m1, m2, v1, v2)
        np.testing.assert_allclose(back, (w, mu, s2) + tuple(u), rtol=1e-10, atol=1e-12)
        jac = abs(np.linalg.det(_num_jacobian(nd.split_transform, (w, mu, s2) + tuple(u))))
        u1, u2, u3 = u
        formula = w * abs(m1 - m2) * v1 * v2 / (u2 * (1 - u2**2) * u3 * (1 - u3) * s2)
        assert jac == pytest.approx(formula, rel=1e-5)


def _ordered_normal_logpdf(mu, xi, kappa):
    return math.lgamma(len(mu) + 1) + stats.norm(xi, kappa**-0.5).logpdf(mu).sum()


def _inv_gamma_logpdf(v, alpha, beta):
    return stats.invgamma(alpha, scale=beta).logpdf(v).sum()


def test_split_log_ratio_independent():
    """The compiled split ratio against target and proposal densities from scipy
    and a numerical Jacobian, over whole states (other components included)."""
    rng = np.random.default_rng(1)
    pr = nd.Normal1dPriors(xi=0.3, kappa=0.7, alpha=2.0, g=0.2, h=3.0, delta=1.3, k_max=30)
    for _ in range(30):
        k = int(rng.integers(1, 8))
        w = rng.dirichlet(np.full(k, 2.0))
        mu = np.sort(rng.normal(0, 3, k))
        v = rng.uniform(0.2, 2.0, k)
        beta = rng.uniform(0.5, 2)
        j = int(rng.integers(k))
        u = (rng.beta(2, 2), rng.beta(2, 2), rng.beta(1, 1))
        w1, w2, m1, m2, v1, v2 = nd.split_transform(w[j], mu[j], v[j], *u)
        l1, l2 = int(rng.integers(0, 5)), int(rng.integers(0, 5))
        llr, lpalloc = rng.normal(), -abs(rng.normal()) * 3
        w_new = np.concatenate([w[:j], [w1, w2], w[j + 1:]])
        mu_new = np.concatenate([mu[:j], [m1, m2], mu[j + 1:]])
        v_new = np.concatenate([v[:j], [v1, v2], v[j + 1:]])
        def dl(x):
            return stats.dirichlet(np.full(x.size, pr.delta)).logpdf(x) if x.size > 1 else 0.0

        log_target = (llr
                      + dl(w_new) - dl(w)
                      + l1 * np.log(w1) + l2 * np.log(w2) - (l1 + l2) * np.log(w[j])
                      + _ordered_normal_logpdf(mu_new, pr.xi, pr.kappa)
                      - _ordered_normal_logpdf(mu, pr.xi, pr.kappa)
                      + _inv_gamma_logpdf(v_new, pr.alpha, beta) - _inv_gamma_logpdf(v, pr.alpha, beta))
        b_k = 1.0 if k == 1 else 0.5
        d_k1 = 0.5
        log_fwd = (np.log(b_k) - np.log(k) + stats.beta(2, 2).logpdf(u[0])
                   + stats.beta(2, 2).logpdf(u[1]) + lpalloc)
        log_rev = np.log(d_k1) - np.log(k)              # k adjacent pairs among k+1
        jac = abs(np.linalg.det(_num_jacobian(nd.split_transform, (w[j], mu[j], v[j]) + u)))
        expected = log_target + log_rev - log_fwd + np.log(jac)
        got = nd.split_log_ratio(k, (w[j], mu[j], v[j]), u, (l1, l2, llr, lpalloc), beta, pr)
        assert got == pytest.approx(expected, abs=1e-6)


def _birth_map(*x):
    """(w_1..w_{k-1}, w*) -> (w_1 (1-w*), ..., w_{k-1} (1-w*), w*)."""
    x = np.asarray(x)
    return np.concatenate([x[:-1] * (1 - x[-1]), [x[-1]]])


def test_birth_log_ratio_independent():
    rng = np.random.default_rng(2)
    pr = nd.Normal1dPriors(xi=-0.2, kappa=1.5, alpha=2.0, g=0.2, h=3.0, delta=0.8, k_max=30)
    n = 17
    for _ in range(30):
        k = int(rng.integers(1, 10))
        k0 = int(rng.integers(0, k + 1))
        w = rng.dirichlet(np.full(k, 1.5))
        ws = rng.beta(1, k)
        w_new = np.concatenate([w * (1 - ws), [ws]])
        def dl(x):
            return stats.dirichlet(np.full(x.size, pr.delta)).logpdf(x) if x.size > 1 else 0.0

        # allocations: each of the n points keeps its component, whose weight shrinks
        # mu*, sigma* prior densities cancel with their proposal densities; the
        # ordered-prior normaliser gives (k+1)!/k!
        log_target = dl(w_new) - dl(w) + n * np.log(1 - ws) + np.log(k + 1)
        b_k = 1.0 if k == 1 else 0.5
        d_k1 = 1.0 if k + 1 == pr.k_max else 0.5
        log_fwd = np.log(b_k) + stats.beta(1, k).logpdf(ws)
        log_rev = np.log(d_k1) - np.log(k0 + 1)
        x = np.concatenate([w[:-1], [ws]])
        jac = abs(np.linalg.det(_num_jacobian(_birth_map, x))) if k > 1 else 1.0
        expected = log_target + log_rev - log_fwd + np.log(jac)
        got = nd.birth_log_ratio(k, k0, ws, n, pr)
        assert got == pytest.approx(expected, abs=1e-6)
        assert jac == pytest.approx((1 - ws) ** (k - 1), rel=1e-6)


def _random_state(rng, y, pr, k):
    n, kmax = y.size, pr.k_max
    st = new_state(n, kmax)[0]._asdict()
    st["K"][:] = k
    st["W"][0, :k] = rng.dirichlet(np.ones(k))
    st["MU"][0, :k] = np.sort(rng.normal(pr.xi, 1 / np.sqrt(pr.kappa), k))
    st["V"][0, :k] = rng.uniform(0.5, 3, k)
    z = rng.integers(0, k, n)
    z[z == k - 1] = 0                                   # leave some empty components
    st["Z"][0] = z
    st["NJ"][0, :k] = np.bincount(z, minlength=k)
    return st


def _check_state(st, c, n):
    k = int(st["K"][c])
    w, mu, v = st["W"][c, :k], st["MU"][c, :k], st["V"][c, :k]
    z = st["Z"][c]
    assert 1 <= k
    assert np.all(np.diff(mu) > 0)
    assert w.sum() == pytest.approx(1.0) and np.all(w > 0) and np.all(v > 0)
    assert z.min() >= 0 and z.max() < k
    assert np.array_equal(np.bincount(z, minlength=k), st["NJ"][c, :k])


def _pair_alloc_terms(y, first, second, merged, in_second):
    """(log P_alloc, log likelihood ratio) of the points ``y`` of a split pair, ``in_second`` where
    each went, from SciPy's densities: the split's allocation proposal, written out again."""
    (w1, m1, v1), (w2, m2, v2), (m0, v0) = first, second, merged
    q1 = np.log(w1) + stats.norm(m1, np.sqrt(v1)).logpdf(y)
    q2 = np.log(w2) + stats.norm(m2, np.sqrt(v2)).logpdf(y)
    lse = np.logaddexp(q1, q2)
    lp = np.where(in_second, q2 - lse, q1 - lse).sum()
    new = np.where(in_second, stats.norm(m2, np.sqrt(v2)).logpdf(y), stats.norm(m1, np.sqrt(v1)).logpdf(y))
    return lp, (new - stats.norm(m0, np.sqrt(v0)).logpdf(y)).sum()


def test_split_and_merge_ratios_from_the_allocations_they_made(galaxy):
    """An accepted split's or merge's log A is R&G's ratio at the allocations it made, their
    probability and likelihood ratio computed here from SciPy's densities (the move's branch-free
    passes over the pair's points checked against the formula)."""
    pr = nd.Normal1dPriors.from_data(galaxy, k_max=8)
    P = pr.as_array()
    rng = np.random.default_rng(11)
    wk = new_state(galaxy.size, pr.k_max)[1]
    checked = {nd.MOVE_SPLIT: 0, nd.MOVE_MERGE: 0}
    for _ in range(3000):
        k = int(rng.integers(1, 8))
        st = _random_state(rng, galaxy, pr, k)
        beta = float(rng.uniform(0.5, 3.0))
        c, mid, acc, la = split_merge(rng, 0, Consts(galaxy, P, pr.k_max, 1.0, 0), beta, State(**st), wk)
        if not acc:
            continue
        w0, mu0, v0, z0 = st["W"][0, :k], st["MU"][0, :k], st["V"][0, :k], st["Z"][0]
        z1 = st["Z"][1]
        ww, mm, vv = st["W"][1], st["MU"][1], st["V"][1]
        if mid == nd.MOVE_SPLIT:           # k -> k + 1: component j became j, j + 1
            j = int(np.flatnonzero(np.r_[mm[:k] != mu0, True])[0])
            parent, ks = (w0[j], mu0[j], v0[j]), k
            pair = ((ww[j], mm[j], vv[j]), (ww[j + 1], mm[j + 1], vv[j + 1]))
            pts = z0 == j
            in_second = z1[pts] == j + 1
            assert np.all((z1[pts] == j) | in_second)
        else:                              # k -> k - 1: components j, j + 1 became j
            j = int(np.flatnonzero(np.r_[mm[:k - 1] != mu0[:k - 1], True])[0])
            parent, ks = (ww[j], mm[j], vv[j]), k - 1
            pair = ((w0[j], mu0[j], v0[j]), (w0[j + 1], mu0[j + 1], v0[j + 1]))
            pts = (z0 == j) | (z0 == j + 1)
            in_second = z0[pts] == j + 1
            assert np.all(z1[pts] == j)
        (a1, b1, c1), (a2, b2, c2) = pair
        lpa, llr = _pair_alloc_terms(galaxy[pts], pair[0], pair[1], parent[1:], in_second)
        u = nd.merge_transform(a1, a2, b1, b2, c1, c2)[3:]
        l2 = int(in_second.sum())
        expected = nd.split_log_ratio(ks, parent, u, (int(pts.sum()) - l2, l2, llr, lpa), beta, pr)
        got = la if mid == nd.MOVE_SPLIT else -la
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-8)
        checked[mid] += 1
    assert min(checked.values()) >= 20, checked


def test_moves_leave_state_untouched_when_rejected_and_valid_when_accepted(galaxy):
    pr = nd.Normal1dPriors.from_data(galaxy, k_max=8)
    P = pr.as_array()
    rng = np.random.default_rng(3)
    seen = {}
    wk = new_state(galaxy.size, pr.k_max)[1]
    for trial in range(600):
        k = int(rng.integers(1, 9))
        st = _random_state(rng, galaxy, pr, k)
        before = {key: st[key][0].copy() for key in ("W", "MU", "V", "Z", "NJ")}
        kb = int(st["K"][0])
        if trial % 2:
            c, mid, acc, la = split_merge(rng, 0, Consts(galaxy, P, pr.k_max, 1.0, 0), 1.0, State(**st), wk)
        else:
            c, mid, acc, la = birth_death(rng, 0, Consts(galaxy, P, pr.k_max, 1.0, 0), 1.0, State(**st))
        seen[(mid, acc)] = seen.get((mid, acc), 0) + 1
        for key, val in before.items():                 # the current buffer never changes
            assert np.array_equal(st[key][0], val)
        assert st["K"][0] == kb
        if acc:
            assert c == 1
            dk = {nd.MOVE_SPLIT: 1, nd.MOVE_BIRTH: 1, nd.MOVE_MERGE: -1, nd.MOVE_DEATH: -1}[mid]
            assert st["K"][1] == kb + dk
            _check_state(st, 1, galaxy.size)
        else:
            assert c == 0
        if mid in (nd.MOVE_MERGE, nd.MOVE_DEATH):
            assert kb > 1
        if mid in (nd.MOVE_SPLIT, nd.MOVE_BIRTH):
            assert kb < pr.k_max
    for mid in (nd.MOVE_SPLIT, nd.MOVE_MERGE, nd.MOVE_BIRTH, nd.MOVE_DEATH):
        assert seen.get((mid, True), 0) > 0, f"move {nd.MOVE_NAMES[mid]} never accepted"


# --------------------------------------------------------------------------- posterior


def test_galaxy_matches_table1(galaxy_run):
    """200,000 sweeps (20,000 burn-in), one chain: TV to R&G Table 1 < 0.03."""
    tv = tv_to_table1(galaxy_run.k_posterior)
    print(f"\ngalaxy p(k) TV to Table 1 = {tv:.4f}:",
          {k: round(float(p), 3) for k, p in galaxy_run.k_posterior.items() if p > 0.001})
    assert tv < 0.03
    assert sum(galaxy_run.k_posterior.values()) == pytest.approx(1.0)


def test_galaxy_acceptance_rates(galaxy_run):
    """R&G / Nmix: about 11 % for split/merge and 19 % for birth/death."""
    a = galaxy_run.acceptance
    print("\ngalaxy acceptance:", {m: round(a[m], 4) for m in a})
    for m in ("split", "merge"):
        assert 0.08 < a[m] < 0.14
    for m in ("birth", "death"):
        assert 0.15 < a[m] < 0.23
    assert np.all(np.isfinite(galaxy_run.loglik))


@pytest.mark.parametrize("name, mode", [("enzyme", {3, 4}), ("acidity_log", {2, 3, 4})])
def test_enzyme_acidity_run(name, mode):
    y = load(name)
    res = nd.sample(y, sweeps=100_000, burn=10_000, seed=7, processes=1, progress=False)
    pk = res.k_posterior
    print(f"\n{name} p(k):", {k: round(float(p), 3) for k, p in pk.items() if p > 0.001},
          "acceptance:", {m: round(v, 3) for m, v in res.acceptance.items()})
    assert max(pk, key=pk.get) in mode
    assert sum(p for k, p in pk.items() if 2 <= k <= 8) > 0.9
    assert np.all(np.isfinite(res.loglik))


@pytest.mark.slow
def test_galaxy_long_four_chains(galaxy):
    res = nd.sample(galaxy, sweeps=1_000_000, burn=100_000, seed=11, chains=4, progress=False)
    tv = tv_to_table1(res.k_posterior)
    print(f"\ngalaxy 4 x 1e6 sweeps: TV = {tv:.4f}, rhat_k = {res.rhat_k:.4f}, ess_k = {res.ess_k:.0f}")
    assert tv < 0.03          # measured: 0.019 (Table 1 is itself a Monte Carlo estimate)
    assert res.rhat_k < 1.01


# --------------------------------------------------------------------------- prior recovery


def _prior_checks(res, pr):
    """p-values: k uniform (chi-square, ESS-scaled), beta ~ Gamma(g, h) and
    (mean mu - xi) sqrt(kappa k) ~ N(0, 1) (K-S on thinned draws)."""
    k = res.k[:, res.burn:].ravel().astype(int)
    m = k.size
    e = ess(res.k[:, res.burn:])
    counts = np.bincount(k, minlength=pr.k_max + 1)[1:]
    x2 = ((counts - m / pr.k_max) ** 2 / (m / pr.k_max)).sum() * e / m
    p_k = stats.chi2(pr.k_max - 1).sf(x2)

    def thinned(x):
        x = x[:, res.burn:]
        step = int(np.ceil(x.size / ess(x)))
        return x[:, ::step].ravel()

    b = thinned(res.beta)
    p_beta = stats.kstest(b, stats.gamma(pr.g, scale=1 / pr.h).cdf).pvalue
    zmu = (res.mu_bar - pr.xi) * np.sqrt(pr.kappa * res.k)
    p_mu = stats.kstest(thinned(zmu), "norm").pvalue
    p_beta_wrong = stats.kstest(b, stats.gamma(pr.g, scale=1 / (2 * pr.h)).cdf).pvalue
    return p_k, p_beta, p_mu, p_beta_wrong


@pytest.fixture(scope="module")
def small_data(galaxy):
    return galaxy[::8].copy()                        # n = 11


def test_prior_recovery(small_data):
    pr = nd.Normal1dPriors.from_data(small_data)
    res = nd.sample(small_data, 200_000, 1_000, seed=5, prior_only=True, processes=1,
                    progress=False)
    p_k, p_beta, p_mu, p_wrong = _prior_checks(res, pr)
    print(f"\nprior recovery p-values: k {p_k:.3g}, beta {p_beta:.3g}, mu {p_mu:.3g}; "
          f"wrong beta reference {p_wrong:.2g}")
    assert min(p_k, p_beta, p_mu) > 1e-3
    assert p_wrong < 0.01                            # the K-S test has power


@pytest.mark.parametrize("flags", [nd.BUG_NO_ORDER_FACTOR, nd.BUG_BIRTH_JACOBIAN])
def test_prior_recovery_negative_control(small_data, flags):
    """Deliberately broken samplers (a factor of the acceptance ratio dropped or
    changed) must fail the k-uniformity check."""
    pr = nd.Normal1dPriors.from_data(small_data)
    res = nd.sample(small_data, 200_000, 1_000, seed=5, prior_only=True, processes=1,
                    progress=False, flags=flags)
    p_k = _prior_checks(res, pr)[0]
    print(f"\nbroken sampler {flags}: p(k uniform) = {p_k:.3g}")
    assert p_k < 1e-4


@pytest.mark.slow
def test_prior_recovery_long(galaxy):
    pr = nd.Normal1dPriors.from_data(galaxy)
    res = nd.sample(galaxy, 1_000_000, 10_000, seed=6, chains=4, prior_only=True,
                    progress=False)
    p_k, p_beta, p_mu, _ = _prior_checks(res, pr)
    print(f"\nlong prior recovery p-values: k {p_k:.3g}, beta {p_beta:.3g}, mu {p_mu:.3g}")
    assert min(p_k, p_beta, p_mu) > 1e-3


# --------------------------------------------------------------------------- Geweke


def geweke_z(mc, sc, batches=100):
    """z-scores of mean differences; SC standard errors by batch means."""
    m = sc.shape[0] // batches * batches
    bm = sc[:m].reshape(batches, -1, sc.shape[1]).mean(axis=1)
    se_sc = bm.std(axis=0, ddof=1) / np.sqrt(batches)
    se_mc = mc.std(axis=0, ddof=1) / np.sqrt(mc.shape[0])
    return (mc.mean(axis=0) - sc[:m].mean(axis=0)) / np.sqrt(se_mc**2 + se_sc**2)


GEWEKE_PRIORS = nd.Normal1dPriors(xi=0.0, kappa=1.0, alpha=2.0, g=0.2, h=10.0, delta=1.0,
                                  k_max=10)


def test_geweke_joint_distribution():
    """Marginal-conditional vs successive-conditional, n = 6, k_max = 10, 200,000
    draws each; 7 statistics, |z| < 3.8 (Bonferroni, family-wise level ~0.001)."""
    mc = nd.draw_prior(np.random.default_rng(1), 6, GEWEKE_PRIORS, 200_000)
    sc = nd.geweke_successive(np.random.default_rng(2), 6, GEWEKE_PRIORS, 200_000)
    z = geweke_z(mc, sc)
    print("\nGeweke z:", {s: round(float(v), 2) for s, v in zip(nd.GEWEKE_STATS, z)})
    assert np.all(np.abs(z) < 3.8)


@pytest.mark.parametrize("flags", [nd.BUG_NO_ORDER_FACTOR, nd.BUG_BIRTH_JACOBIAN])
def test_geweke_negative_control(flags):
    mc = nd.draw_prior(np.random.default_rng(1), 6, GEWEKE_PRIORS, 200_000)
    sc = nd.geweke_successive(np.random.default_rng(2), 6, GEWEKE_PRIORS, 200_000, flags=flags)
    z = geweke_z(mc, sc)
    print(f"\nGeweke z, broken sampler {flags}:", {s: round(float(v), 1) for s, v in zip(nd.GEWEKE_STATS, z)})
    assert np.max(np.abs(z)) > 4.5


@pytest.mark.slow
def test_geweke_long():
    pr = nd.Normal1dPriors(k_max=30)
    for n in (3, 8):
        mc = nd.draw_prior(np.random.default_rng(10 + n), n, pr, 2_000_000)
        sc = nd.geweke_successive(np.random.default_rng(20 + n), n, pr, 2_000_000)
        z = geweke_z(mc, sc)
        print(f"\nGeweke n={n} z:", {s: round(float(v), 2) for s, v in zip(nd.GEWEKE_STATS, z)})
        assert np.all(np.abs(z) < 3.8)


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_result_different_seed_differs(galaxy):
    a = nd.sample(galaxy, 3000, 500, seed=42, processes=1, progress=False)
    b = nd.sample(galaxy, 3000, 500, seed=42, processes=1, progress=False)
    c = nd.sample(galaxy, 3000, 500, seed=43, processes=1, progress=False)
    assert np.array_equal(a.k, b.k) and np.array_equal(a.loglik, b.loglik)
    assert np.array_equal(a.log_ratio, b.log_ratio, equal_nan=True)
    ja, jb = a.to_json_dict(), b.to_json_dict()
    ja.pop("seconds"), jb.pop("seconds")
    assert ja == jb
    assert not np.array_equal(a.loglik, c.loglik)


def test_chunking_does_not_change_the_chain(galaxy):
    pr = nd.Normal1dPriors.from_data(galaxy)
    a = nd.run_chain(np.random.default_rng(9), galaxy, 2500, pr, chunk=2500)
    b = nd.run_chain(np.random.default_rng(9), galaxy, 2500, pr, chunk=333)
    for key in ("k", "loglik", "beta", "move", "accepted"):
        assert np.array_equal(a[key], b[key])


def test_chains_independent_of_processes(galaxy):
    a = nd.sample(galaxy, 2000, 100, seed=3, chains=2, processes=1, progress=False)
    b = nd.sample(galaxy, 2000, 100, seed=3, chains=2, processes=2, progress=False)
    assert np.array_equal(a.k, b.k) and np.array_equal(a.loglik, b.loglik)
    assert not np.array_equal(a.k[0], a.k[1])


# --------------------------------------------------------------------------- robustness, output


@pytest.mark.parametrize("y", [
    np.array([1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 5.0]),       # many duplicates
    np.array([0.0, 1.0, 1.0]),                                # 3 points
    np.array([1e6, 1e6 + 1e-3, 1e6 + 2e-3]),                 # tiny range, large offset
])
def test_degenerate_data_stay_finite(y):
    res = nd.sample(y, 10_000, 1_000, seed=1, processes=1, progress=False)
    for arr in (res.loglik, res.beta, res.mu_bar, res.sum_prec):
        assert np.all(np.isfinite(arr))
    assert not np.any(np.isnan(res.log_ratio[:, :]) & (res.move >= 0))
    assert res.k.min() >= 1 and res.k.max() <= 30
    json.dumps(res.to_json_dict(), allow_nan=False)


def test_to_json_dict_contract(galaxy_run):
    d = galaxy_run.to_json_dict()
    json.dumps(d, allow_nan=False)
    assert d["schema"] == "bayesdock.rj1d/1"
    assert {"schema", "n", "sweeps", "burn", "k_posterior", "acceptance", "seconds"} <= set(d)
    assert d["n"] == 82 and d["sweeps"] == 200_000 and d["burn"] == 20_000
    assert set(d["acceptance"]) == {"split", "merge", "birth", "death"}
    assert list(d["k_posterior"])[0] == "1"
    assert sum(d["k_posterior"].values()) == pytest.approx(1.0)
    assert d["chains"] == 1 and d["ess_k"] > 100


def test_prior_recovery_single_component_cap(small_data):
    """k_max = 1: no trans-dimensional moves, k stays 1."""
    pr = nd.Normal1dPriors.from_data(small_data, k_max=1)
    res = nd.sample(small_data, 500, 100, seed=1, priors=pr, processes=1, progress=False)
    assert res.k_posterior == {1: 1.0}
    assert np.all(res.move == -1)


# --------------------------------------------------------------------------- diagnostics without ArviZ


def _diagnostic_cases(galaxy_run):
    """Traces like the ones rj1d diagnoses (k, the indicators of k, several chains) and others."""
    rng = np.random.default_rng(11)
    k = galaxy_run.k[:, galaxy_run.burn:]
    cases = [k] + [(k == j).astype(float) for j in range(2, 16)]
    for _ in range(30):
        chains, draws = int(rng.integers(1, 7)), int(rng.integers(4, 4000))
        kind = int(rng.integers(3))
        if kind == 0:
            x = np.cumsum(rng.integers(-1, 2, (chains, draws)), axis=1)
        elif kind == 1:
            x = (rng.random((chains, draws)) < rng.random()).astype(float)
        else:
            x = np.cumsum(rng.standard_normal((chains, draws)), axis=1)
        cases.append(x)
    cases += [np.ones((2, 50)), np.arange(3.0)[None, :], np.r_[np.zeros(99), 1.0][None, :]]
    return cases


def test_diagnostics_equal_arviz_to_the_last_bit(galaxy_run):
    """The NumPy R-hat and bulk ESS that rj1d reports give ArviZ's floats exactly."""
    from bayesdock import traces
    from samplers.families.normal1d import diagnostics as dg

    for x in _diagnostic_cases(galaxy_run):
        two = x if x.shape[0] > 1 else np.stack([x[0, :x.shape[1] // 2], x[0, x.shape[1] // 2:2 * (x.shape[1] // 2)]])
        for ours, theirs, arr in ((dg.ess, traces.ess, x), (dg.rhat, traces.rhat, two)):
            a, b = ours(arr), theirs(arr)
            assert (a == b) or (math.isnan(a) and math.isnan(b)), (ours.__name__, arr.shape, a, b)


def test_indicator_ess_equals_arviz_on_each_indicator(galaxy_run):
    from bayesdock import traces
    from samplers.families.normal1d.diagnostics import ess, indicator_ess

    k = galaxy_run.k[:, galaxy_run.burn:]
    for x in (k, np.vstack([k[:, :70_001], k[:, 90_000:160_001]])):  # one chain; two of odd length
        got = indicator_ess(x, range(1, 18))
        assert got == indicator_ess(x, range(1, 18), threads=1) == indicator_ess(x, range(1, 18), threads=3)
        for j, e in got.items():
            assert e == traces.ess((x == j).astype(float)) == ess(x == j), j


def test_next_fast_len_is_scipys():
    from scipy.fftpack import next_fast_len

    from samplers.families.normal1d.diagnostics import next_fast_len as ours

    targets = list(range(1, 3000)) + [int(t) for t in np.random.default_rng(2).integers(3000, 10**7, 500)]
    assert [ours(t) for t in targets] == [next_fast_len(t) for t in targets]


def test_result_diagnostics_are_arviz_ones(galaxy_run):
    """sample()'s rhat_k, ess_k and Monte Carlo errors are what bayesdock.traces (ArviZ) gives."""
    from bayesdock import traces
    from samplers.families.normal1d.result import rhat_of_k

    kp = galaxy_run.k[:, galaxy_run.burn:].astype(np.int64)
    assert galaxy_run.ess_k == traces.ess(kp)
    assert galaxy_run.rhat_k == rhat_of_k(kp, traces.rhat)
    for j, p in galaxy_run.k_posterior.items():
        if 0.0 < p < 1.0:
            assert galaxy_run.mcse[j] == float(np.sqrt(p * (1 - p) / traces.ess((kp == j).astype(float))))
