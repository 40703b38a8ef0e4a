"""The patch sampler's moves: bijections and Jacobians, ratios that invert, caches that stay exact, purity."""

import math

import numpy as np
import pytest
from internals import _junk_draw  # tests/internals.py

from bayesdock.priors import PatchPriors
from bayesdock.scan import Scan, preprocess
from bayesdock.sensor import estimate_sensor
from samplers.families.patch import density as D
from samplers.families.patch import model as M
from samplers.families.patch import sweep as SW
from samplers.families.patch.layout import NCOL, NGEO, NGLOB, Col, Glob
from samplers.families.patch.moves import allocation, birthdeath, common, fixed, hyper, splitmerge
from sim import simulate


@pytest.fixture(scope="module")
def model():
    sc = simulate("box-wall", seed=0)
    sensor = estimate_sensor(sc.points)
    X = preprocess(Scan(sc.points), voxel=None).points[::3]
    lib = M.make_model(X, sensor, PatchPriors(k_max=8)).problem
    comp = np.array([[0.15, 0.12, 0.15, 1.8, -0.25, 0.5, 0.5, math.log(2.5e-4)],
                     [0.80, 0.0, 0.0, 3.2, 0.1, 4.9, 1.15, math.log(2.5e-4)]])
    from samplers.families.patch.em import PatchFit

    fit = PatchFit(comp=comp, glob=np.array([0.05, 0.3, 8e-4, 0, 0]), log_lik=0, log_post=0, n_iter=0,
                   converged=True, history=np.zeros(1), n_points=X.shape[0])
    return M.make_model(None, problem=lib, fits=[fit]), fit


def _state(model, comp=None):
    m, fit = model
    return M.state_from_fit(m, fit.comp if comp is None else comp, fit.glob)


def _assert_caches_exact(m, cs):
    """The state's cached densities equal a fresh computation (to rounding)."""
    fresh = cs.copy()
    SW.refresh_state(m.problem.kernel(), fresh.kernel(), M.make_scratch(m.n, m.k_max))
    k = cs.n_components
    np.testing.assert_allclose(cs.norm[:k], fresh.norm[:k], rtol=1e-12)
    np.testing.assert_allclose(cs.dens[:, :k + 1], fresh.dens[:, :k + 1], rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(cs.tot, fresh.tot, rtol=1e-9)
    assert cs.glob[Glob.LOGLIK] == pytest.approx(fresh.glob[Glob.LOGLIK], abs=1e-6)


@pytest.mark.parametrize("mode", [splitmerge.ALONG, splitmerge.UP, splitmerge.ALONG_NESTED, splitmerge.UP_NESTED])
def test_split_and_merge_maps_invert_each_other_and_the_jacobian_is_right(mode):
    rng = np.random.default_rng(mode)
    nested = mode in (splitmerge.ALONG_NESTED, splitmerge.UP_NESTED)
    for _ in range(20):
        par = np.array([rng.uniform(0.1, 0.6), rng.uniform(0, math.pi), rng.uniform(-2, 2), rng.uniform(1, 5),
                        rng.uniform(-0.3, 0.3), rng.uniform(0.3, 4), rng.uniform(0.2, 1.2), math.log(3e-4)])
        ext = par[Col.HGT] if mode in (splitmerge.UP, splitmerge.UP_NESTED) else par[Col.LEN]
        aux = np.array([rng.uniform(0.05, 0.95), rng.uniform(-0.3, 0.3) * ext, rng.uniform(-0.7, 0.7),
                        rng.normal(0, 0.05), rng.uniform(0.05, 0.95) if nested else rng.normal(0, 0.05),
                        rng.uniform(0.1, 0.9) if nested else rng.normal(0, 0.2), rng.normal(0, 0.2),
                        rng.uniform(0.05, 0.95), float(rng.integers(2)) if nested else 0.0])
        c1, c2 = np.zeros(NCOL), np.zeros(NCOL)
        lj = splitmerge.split_map(par, aux, mode, c1, c2)
        for a, b in ((c1, c2), (c2, c1)):  # the merge finds which child is the lower one
            p2, a2 = np.zeros(NCOL), np.zeros(splitmerge.NAUX)
            lj2, _ = splitmerge.merge_map(a, b, mode, p2, a2)
            np.testing.assert_allclose(p2[[0, 2, 3, 4, 5, 6, 7]], par[[0, 2, 3, 4, 5, 6, 7]], atol=1e-12)
            assert abs(splitmerge.axial_diff(p2[Col.TH], par[Col.TH])) < 1e-12
            np.testing.assert_allclose(a2, aux, atol=1e-12)
            assert lj2 == pytest.approx(lj, abs=1e-12)

        def F(x):
            o1, o2 = np.zeros(NCOL), np.zeros(NCOL)
            splitmerge.split_map(x[:8], np.concatenate([x[8:], aux[8:]]), mode, o1, o2)
            return np.concatenate([o1, o2])

        x0 = np.concatenate([par, aux[:8]])  # the continuous variables (which child is short is discrete)
        J = np.empty((16, 16))
        for i in range(16):
            h = 1e-6 * max(1.0, abs(x0[i]))
            e = np.zeros(16)
            e[i] = h
            J[:, i] = (F(x0 + e) - F(x0 - e)) / (2 * h)
        assert math.log(abs(np.linalg.det(J))) == pytest.approx(lj, abs=1e-6)


def test_a_nested_merge_covers_a_full_band_and_a_partial_one():
    """The up-nested map merges a band the wall's whole length with a shorter band below it into the wall."""
    upper = np.array([0.3, 0.0, 0.0, 4.0, 0.3, 5.0, 0.6, math.log(2e-4)])
    lower = np.array([0.1, 0.0, -1.2, 4.0, -0.3, 2.0, 0.6, math.log(2e-4)])
    par, aux = np.zeros(NCOL), np.zeros(splitmerge.NAUX)
    lj, _ = splitmerge.merge_map(upper, lower, splitmerge.UP_NESTED, par, aux)
    assert np.isfinite(lj)
    np.testing.assert_allclose(par[[Col.LEN, Col.HGT, Col.CX, Col.CZ]], [5.0, 1.2, 0.0, 0.0], atol=1e-12)
    # the plain up map would make the parent as long as the pieces' geometric mean
    lj0, _ = splitmerge.merge_map(upper, lower, splitmerge.UP, par, aux)
    assert par[Col.LEN] == pytest.approx(math.sqrt(10.0))


def test_log_a_of_a_split_is_minus_that_of_its_merge(model):
    """Split a state, then score the merge of the two children in the new state: the ratios cancel."""
    m, _ = model
    p = m.problem
    cs0 = _state(model)
    sc = M.make_scratch(m.n, m.k_max)
    info = np.zeros(3)
    counts = np.zeros((10, 2), np.int64)
    checked = 0
    for seed in range(60):
        cs = cs0.copy()
        st = cs.kernel()
        k0 = st.k[0]
        splitmerge.split_move(np.random.default_rng(seed), p.kernel(), m.tune, st, sc, counts, info)
        if not np.isfinite(info[2]):
            continue
        g = np.random.default_rng(seed)
        j = g.integers(0, k0)
        vertical = splitmerge.draw_mode(g, m.tune)
        big = sc.comp[:k0 + 1].copy()
        geo = np.zeros((k0 + 1, NGEO))
        D.geometry(big, k0 + 1, p.grid, geo)
        par, aux = np.zeros(NCOL), np.zeros(splitmerge.NAUX)
        lj, swapped = splitmerge.merge_map(big[j], big[k0], vertical, par, aux)
        i1, i2 = (k0, j) if swapped else (j, k0)
        kap = cs0.glob[Glob.KAPPA]
        n1, n2 = (D.normaliser(geo, k0 + 1, i, kap, p.grid) for i in (i1, i2))
        ll_split = D.refresh(p.pts, p.grid, (big, k0 + 1, sc.glob.copy()),
                             (np.zeros((k0 + 1, NGEO)), np.zeros(k0 + 1), np.zeros((m.n, k0 + 2)), np.zeros(m.n)),
                             (np.zeros(k0 + 1, np.int64), *(np.zeros(k0 + 1) for _ in range(4)),
                              np.zeros(k0 + 2, np.bool_)))
        dll = ll_split - cs0.glob[Glob.LOGLIK]
        lr_merge = -splitmerge.split_log_ratio(p.prior, m.tune, k0, dll, cs0.glob[Glob.BETA_T], (par, big[i1], big[i2]),
                                               (big, i1, i2), (aux, lj, vertical, n1 / (n1 + n2)))
        np.testing.assert_allclose(par[[2, 3, 4, 5, 6]], cs0.comp[j, [2, 3, 4, 5, 6]], atol=1e-10)
        assert info[2] == pytest.approx(-lr_merge, abs=1e-6 * max(1.0, abs(info[2])))
        checked += 1
    assert checked >= 30


def test_log_a_of_a_birth_is_minus_that_of_its_death(model):
    """A birth's proposed state, committed: the death of the newborn scores the opposite ratio (births from the
    junk on, so half the births are theirs)."""
    m, _ = model
    p = m.problem
    tune = m.tune._replace(p_junk=0.5)
    sc = M.make_scratch(m.n, m.k_max)
    counts = np.zeros((10, 2), np.int64)
    info = np.zeros(3)
    checked = 0
    for seed in range(40):
        cs = _state(model)
        st = cs.kernel()
        k0 = st.k[0]
        birthdeath.birth_move(np.random.default_rng(seed), p.kernel(), tune, m.library, st, sc, counts,
                              info)
        if not np.isfinite(info[2]):
            continue
        lr_birth = info[2]
        if st.k[0] == k0:  # rejected: commit the proposal by hand
            sc.glob[Glob.LOGLIK] = D.refresh(p.pts, p.grid, (sc.comp, k0 + 1, sc.glob),
                                             (sc.geo, sc.norm, sc.dens, sc.tot),
                                             (sc.idx, sc.rho, sc.hp, sc.v, sc.lbuf, sc.cols))
            common.commit_full(st, sc, k0 + 1, 1)
        lr_death, _ = birthdeath.death_log_ratio(p.kernel(), tune, m.library, st,
                                                 M.make_scratch(m.n, m.k_max), k0)
        assert lr_death == pytest.approx(-lr_birth, abs=1e-8 * max(1.0, abs(lr_birth)))
        checked += 1
    assert checked >= 20


@pytest.mark.parametrize("move", ["place", "yaw", "edge0", "edge1", "edge2", "edge3"])
@pytest.mark.parametrize("j", [0, 1])
def test_fixed_moves_keep_the_cached_likelihood_exact_and_a_rejection_changes_nothing(model, move, j):
    m, _ = model
    p = m.problem
    cs = _state(model)
    st = cs.kernel()
    sc = M.make_scratch(m.n, m.k_max)
    counts = np.zeros((10, 2), np.int64)
    rng = np.random.default_rng(7)
    accepted = rejected = 0
    for _ in range(40):
        before = cs.copy()
        if move == "place":
            ok = fixed.place_move(rng, p.kernel(), m.tune, st, sc, j, counts)
        elif move == "yaw":
            ok = fixed.yaw_move(rng, p.kernel(), m.tune, st, sc, j, counts)
        else:
            ok = fixed.edge_move(rng, p.kernel(), m.tune, st, sc, j, int(move[-1]), counts)
        if ok:
            accepted += 1
        else:
            rejected += 1
            for f in ("comp", "glob", "k", "geo", "norm", "dens", "tot", "nalloc"):
                assert np.array_equal(getattr(cs, f), getattr(before, f), equal_nan=True), f
    assert accepted > 0
    _assert_caches_exact(m, cs)


def test_rj_moves_and_the_allocation_block_keep_the_caches_exact(model):
    m, _ = model
    p = m.problem
    cs = _state(model)
    st = cs.kernel()
    sc = M.make_scratch(m.n, m.k_max)
    counts = np.zeros((10, 2), np.int64)
    info = np.zeros(3)
    rng = np.random.default_rng(3)
    for _ in range(30):
        splitmerge.split_merge_move(rng, p.kernel(), m.tune, st, sc, counts, info)
        birthdeath.birth_death_move(rng, p.kernel(), m.tune, m.library, st, sc, counts, info)
        hyper.kappa_move(rng, p.kernel(), m.tune, st, sc, counts)
        allocation.allocation_move(rng, p.kernel(), st, sc, counts)
    assert counts[:, 1].sum() > 30
    _assert_caches_exact(m, cs)
    # the weights still sum to one
    k = cs.n_components
    assert cs.glob[Glob.W0] + cs.comp[:k, Col.W].sum() == pytest.approx(1.0, abs=1e-12)


def test_run_chain_is_reproducible_and_blocks_do_not_change_it(model):
    m, fit = model
    cs = _state(model)
    a = M.run_chain(np.random.default_rng(5), m, cs, 60, burn=10, thin=2)
    b = M.run_chain(np.random.default_rng(5), m, cs, 60, burn=10, thin=2, block=7)
    for key in ("k", "log_lik", "par", "rows", "counts"):
        assert np.array_equal(a[key], b[key], equal_nan=True), key
    # 60 sweeps in two calls (the second continuing the first's state and generator) equal one call
    g = np.random.default_rng(5)
    first = M.run_chain(g, m, cs, 35, burn=10, thin=2)
    second = M.run_chain(g, m, first["state"], 25, burn=0, thin=2, it0=35)
    assert np.array_equal(np.concatenate([first["k"], second["k"]]), a["k"])
    assert np.array_equal(np.concatenate([first["log_lik"], second["log_lik"]]), a["log_lik"])
    assert cs.glob[Glob.LOGLIK] == M.state_from_fit(m, fit.comp, fit.glob).glob[Glob.LOGLIK]  # the start unchanged


def test_prior_only_chain_has_a_constant_likelihood(model):
    m, fit = model
    m0 = M.make_model(None, problem=m.problem, prior_only=True)
    out = M.run_chain(np.random.default_rng(1), m0, M.state_from_fit(m0, fit.comp, fit.glob), 50)
    assert np.all(out["log_lik"] == 0.0)
    assert len(np.unique(out["k"])) > 1
    _ = NGLOB


def test_junk_birth_density_matches_an_independent_numpy_version(model):
    """q_j(x) = sum_i pi_i K_j(x | return i), pi the junk's share of each return: rebuilt with NumPy and SciPy."""
    from scipy import stats

    m, _ = model
    p = m.problem
    cs = _state(model)
    st = cs.kernel()
    pts, pr, tune = p.pts, p.prior, m.tune._replace(p_junk=0.5)
    bt = cs.glob[Glob.BETA_T]
    share = cs.dens[:, 0] / cs.tot
    h = pts.r * pts.ceps
    xyz = np.stack([h * np.cos(pts.phi), h * np.sin(pts.phi), pts.r * np.sin(pts.eps)], axis=1)
    rng = np.random.default_rng(2)
    x = np.zeros(NCOL)
    checked = 0
    for _ in range(12):
        _junk_draw(rng, bt, pr, tune, pts, st.dens, st.tot, x)
        dyaw = np.mod(x[Col.TH] - (pts.phi + np.pi / 2) + np.pi / 2, np.pi) - np.pi / 2
        lk = (stats.norm.logpdf(x[Col.CX], xyz[:, 0], tune.bj_pos)
              + stats.norm.logpdf(x[Col.CY], xyz[:, 1], tune.bj_pos)
              + stats.norm.logpdf(x[Col.CZ], xyz[:, 2], tune.bj_pos) + stats.norm.logpdf(dyaw, 0, tune.bj_th)
              + stats.lognorm.logpdf(x[Col.LEN], tune.bj_log, scale=2 * h * pr.len_cell)
              + stats.lognorm.logpdf(x[Col.HGT], tune.bj_log, scale=2 * h * pr.hgt_cell)
              + stats.norm.logpdf(x[Col.LT], math.log(bt / pr.t_shape), tune.bj_lt))
        want = np.logaddexp.reduce(lk + np.log(share / share.sum()))
        got = birthdeath.junk_birth_log_q(x, bt, pr, tune, pts, st.dens, st.tot)
        assert got == pytest.approx(want, abs=1e-9)
        checked += 1
    assert checked == 12
    # the draws' returns follow the junk's shares: a draw's centre lies within 10 cm of a return the junk holds
    held = share > 0.5
    assert held.sum() >= 3
    near = 0
    for _ in range(200):
        _junk_draw(rng, bt, pr, tune, pts, st.dens, st.tot, x)
        d = np.hypot(xyz[:, 0] - x[Col.CX], xyz[:, 1] - x[Col.CY])
        near += bool(np.any(held & (d < 0.1)))
    assert near > 0.8 * 200 * share[held].sum() / share.sum()
