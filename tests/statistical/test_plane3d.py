"""Tests of the plane-family RJ sampler (samplers/families/plane3d.py, rjmcmc.py, posterior.py).

The default run is quick; the long statistical versions are marked ``slow``
(``pytest -m slow``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats

from bayesdock.plane import logpdf, yaw_difference
from bayesdock.priors import PlanePriors
from samplers.families import plane3d as P
from samplers.families.plane3d.kernel import new_scratch
from samplers.families.plane3d.model import stats_from_z
from samplers.families.plane3d.moves.allocation import alloc_pass
from samplers.families.plane3d.moves.datadriven import cdd_fill, draw_u_dd, log_q_mix, points_of
from samplers.families.plane3d.moves.junk import lib_draw
from samplers.families.plane3d.moves.splitmerge import pair_logq
from samplers.families.plane3d.prior import birth_prob, death_prob, log_prior
from samplers.families.plane3d.wrappers import mix_ll
from samplers.rjmcmc import sample_planes

# ----------------------------------------------------------------------------- helpers


def _scene(rng, n_wall=300, noise=0.01, n_junk=10):
    """Two perpendicular walls and a small box face, plus uniform clutter.

    Returns the points and the true planes as (centre (3,), yaw, half-width, points mask).
    """
    parts, planes = [], []
    x = rng.uniform(-2, 2, n_wall)
    parts.append(np.c_[x, 3 + noise * rng.standard_normal(n_wall), rng.uniform(-0.5, 0.5, n_wall)])
    planes.append(((0.0, 3.0), 0.0, 2.0))
    m = n_wall // 2
    y = rng.uniform(0.5, 3, m)
    parts.append(np.c_[2.5 + noise * rng.standard_normal(m), y, rng.uniform(-0.5, 0.5, m)])
    planes.append(((2.5, 1.75), 0.5 * math.pi, 1.25))
    nb = 60
    parts.append(np.c_[rng.uniform(-0.7, -0.3, nb), 1.5 + noise * rng.standard_normal(nb),
                       rng.uniform(-0.5, -0.2, nb)])
    planes.append(((-0.5, 1.5), 0.0, 0.2))
    parts.append(rng.uniform([-3, 0, -0.5], [3, 4, 0.5], (n_junk, 3)))
    labels = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
    labels[labels == 3] = -1
    return np.vstack(parts), planes, labels


def _family(thickness, gamma=0.1):
    """A model carrying the thickness family (the maps read only its prior constants)."""
    return P.make_model(np.random.default_rng(0).normal(size=(20, 3)), PlanePriors(gamma=gamma),
                        thickness=thickness)


def _random_parent(rng, thickness="free", gamma=0.1):
    p = np.array([rng.uniform(-2, 2), rng.uniform(0.5, 4), rng.uniform(-0.4, 0.4), rng.uniform(0, np.pi),
                  rng.uniform(0.005, 0.5), rng.uniform(0.005, 0.2), rng.uniform(0.05, 0.6),
                  math.exp(rng.uniform(math.log(1e-5), math.log(1e-2)))])
    if thickness == "fixed":
        p[P.T] = gamma * p[P.A]
    return p


def _random_u(rng, tune=P.DEFAULT_TUNE):
    return np.array([rng.beta(2, 2), rng.beta(2, 2), rng.uniform(), rng.standard_normal(), rng.standard_normal(),
                     rng.uniform(-1, 1) * math.pi / (4 * tune[P.T_SDTH]) * 0.9, rng.standard_normal(),
                     rng.standard_normal()])


def _logpdf(X, c):
    """NumPy log density of points X (n, 3) under component rows c (k, NPAR): (n, k)."""
    u = X[:, None, :] - c[None, :, 0:3]
    cs, sn = np.cos(c[:, P.TH]), np.sin(c[:, P.TH])
    ud = cs * u[..., 0] + sn * u[..., 1]
    un = cs * u[..., 1] - sn * u[..., 0]
    return (-0.5 * (3 * math.log(2 * math.pi) + np.log(c[:, P.A] * c[:, P.T] * c[:, P.B]))
            - 0.5 * (ud ** 2 / c[:, P.A] + un ** 2 / c[:, P.T] + u[..., 2] ** 2 / c[:, P.B]))


def _chi2_k(k_trace, logpk, ess):
    """ESS-adjusted chi-square p-value of a k trace against the prior."""
    km = len(logpk) - 1
    obs = np.bincount(k_trace.ravel(), minlength=km + 1)[1:].astype(float)
    exp = np.exp(logpk[1:]) * obs.sum()
    chi2 = float(np.sum((obs - exp) ** 2 / exp)) * ess / k_trace.size
    return float(stats.chi2.sf(chi2, km - 1))


def _tig_cdf(x, shape, scale, crit):
    """CDF of IG(shape, scale) truncated to >= crit: 1 - P(s, scale/x) / P(s, scale/crit), in log space."""
    x = np.asarray(x, dtype=float)
    scale = np.broadcast_to(np.asarray(scale, dtype=float), x.shape)
    return np.array([-math.expm1(P.log_gammainc_p(shape, sc / xi) - P.log_gammainc_p(shape, sc / crit))
                     for xi, sc in zip(x, scale)])


def _vis_cdf(theta, mu, kappa):
    """CDF of the visibility prior of theta in [0, pi), from phi - pi/2 (numerical)."""
    phi = np.mod(np.arctan2(mu[:, 1], mu[:, 0]) + 0.5 * np.pi, np.pi)
    d = np.mod(theta - phi + 0.5 * np.pi, np.pi) - 0.5 * np.pi  # in [-pi/2, pi/2)
    # CDF of psi = 2 d ~ von Mises(0, kappa) on [-pi, pi)
    return stats.vonmises.cdf(2.0 * d, kappa)


# ----------------------------------------------------------------------------- special functions


def test_log_gammainc_matches_scipy():
    for s in (0.2, 1.0, 1.5, 7.0, 60.0):
        for x in (1e-6, 0.01, 0.5, 1.0, 3.0, 10.0, 100.0, 2500.0):
            ref = special.gammainc(s, x)
            if ref < 1e-300:  # scipy underflows; ours stays finite in log space
                assert np.isfinite(P.log_gammainc_p(s, x)) and P.log_gammainc_p(s, x) < -690
                continue
            assert P.log_gammainc_p(s, x) == pytest.approx(math.log(ref), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("shape,scale,crit", [(1.0, 0.003, 4e-4), (1.0, 1e-6, 4e-4), (30.0, 0.002, 4e-4),
                                              (300.0, 0.01, 4e-4), (2.5, 0.5, 0.1), (0.5, 1e-3, 1e-3)])
def test_truncated_inverse_gamma_sampler(shape, scale, crit):
    rng = np.random.default_rng(1)
    x = np.array([P.rtrunc_ig(rng, shape, scale, crit) for _ in range(4000)])
    assert np.all(x >= crit)
    p = stats.kstest(_tig_cdf(x, shape, scale, crit), "uniform").pvalue
    assert p > 1e-3


@pytest.mark.parametrize("kappa", [0.0, 1e-6, 0.5, 4.0, 300.0])
def test_von_mises_sampler(kappa):
    rng = np.random.default_rng(2)
    x = np.array([P.rvonmises(rng, 1.0, kappa) for _ in range(4000)])
    assert np.all((x >= 0) & (x < 2 * np.pi))
    d = np.mod(x - 1.0 + np.pi, 2 * np.pi) - np.pi
    cdf = stats.vonmises.cdf(d, kappa) if kappa > 0 else (d + np.pi) / (2 * np.pi)
    assert stats.kstest(cdf, "uniform").pvalue > 1e-3


# ----------------------------------------------------------------------------- split / merge maps


@pytest.mark.parametrize("vertical", [False, True], ids=["horizontal", "vertical"])
@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_split_jacobian_finite_differences(thickness, vertical):
    """The analytic log |J| against a finite-difference Jacobian of the map's free coordinates:
    16 x 16 in the free family, 14 x 14 in the fixed one (there t = gamma a and u8 is unused);
    both maps (the vertical one of docs/rjmcmc_plane.md §14)."""
    rng = np.random.default_rng(3)
    fam = _family(thickness)
    npar, nu = (8, 8) if thickness == "free" else (7, 7)
    gamma = 0.1

    def full(v):
        p = np.empty(P.NPAR)
        p[:npar] = v[:npar]
        if thickness == "fixed":
            p[P.T] = gamma * p[P.A]
        u = np.zeros(P.NU)
        u[:nu] = v[npar:]
        return p, u

    def f(v):
        p, u = full(v)
        c1, c2, _ = P.split_transform(p, u, fam, vertical=vertical)
        # unwrap the children's yaws (the map is smooth before the mod-pi wrap)
        sd = P.DEFAULT_TUNE[P.T_SDTH]
        c1 = c1.copy()
        c2 = c2.copy()
        c1[P.TH] = p[P.TH] - sd * u[5]
        c2[P.TH] = p[P.TH] + sd * u[5]
        return np.concatenate([c1[:npar], c2[:npar]])

    d = npar + nu
    for _ in range(20):
        v = np.concatenate([_random_parent(rng, thickness)[:npar], _random_u(rng)[:nu]])
        J = np.empty((d, d))
        for i in range(d):
            h = 1e-6 * v[i] if (thickness == "free" and i == P.T) else 1e-6 * max(1.0, abs(v[i]))
            e = np.zeros(d)
            e[i] = h
            J[:, i] = (f(v + e) - f(v - e)) / (2 * h)
        _, logdet = np.linalg.slogdet(J)
        _, _, lj = P.split_transform(*full(v), fam, vertical=vertical)
        assert lj == pytest.approx(logdet, abs=1e-5)


def test_jacobian_check_detects_a_wrong_term():
    """Negative control: dropping the free family's 2 sigma_t t factor is visible to the same check."""
    fam_free, fam_fixed = _family("free"), _family("fixed")
    rng = np.random.default_rng(3)
    p, u = _random_parent(rng), _random_u(rng)
    _, _, lj_free = P.split_transform(p, u, fam_free)
    q = p.copy()
    q[P.T] = 0.1 * q[P.A]
    _, _, lj_fixed = P.split_transform(q, u, fam_fixed)
    extra = math.log(2 * P.DEFAULT_TUNE[P.T_SDT] * p[P.T]) + 0.5 * math.log(p[P.T] / q[P.T])
    assert lj_free - lj_fixed == pytest.approx(extra, abs=1e-9)
    assert abs(extra) > 1.0


@pytest.mark.parametrize("vertical", [False, True], ids=["horizontal", "vertical"])
@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_split_then_merge_is_identity(thickness, vertical):
    rng = np.random.default_rng(4)
    fam = _family(thickness)
    nu = 8 if thickness == "free" else 7
    for _ in range(200):
        p = _random_parent(rng, thickness)
        u = _random_u(rng)
        c1, c2, _ = P.split_transform(p, u, fam, vertical=vertical)
        if thickness == "fixed":
            assert c1[P.T] == pytest.approx(0.1 * c1[P.A]) and c2[P.T] == pytest.approx(0.1 * c2[P.A])
        if vertical:  # the first child is the lower one; the vertical second moment is matched
            assert c1[P.MZ] < c2[P.MZ]
            w1, w2 = c1[P.W], c2[P.W]
            mz = (w1 * c1[P.MZ] + w2 * c2[P.MZ]) / (w1 + w2)
            m2 = (w1 * (c1[P.B] + (c1[P.MZ] - mz) ** 2) + w2 * (c2[P.B] + (c2[P.MZ] - mz) ** 2)) / (w1 + w2)
            assert m2 == pytest.approx(p[P.B], rel=1e-10)
        for a_, b_, swapped in ((c1, c2, False), (c2, c1, True)):
            q, v, sw = P.merge_transform(a_, b_, fam, vertical=vertical)
            assert sw == swapped
            assert np.allclose(q, p, rtol=1e-10, atol=1e-10)
            assert np.allclose(v[:nu], u[:nu], rtol=1e-8, atol=1e-9)
        # children keep the plane form and theta's axial nature
        assert 0 <= c1[P.TH] < np.pi and 0 <= c2[P.TH] < np.pi
        assert c1[P.A] > 0 and c2[P.A] > 0 and c1[P.B] > 0 and c2[P.B] > 0


def test_split_outside_domain_is_refused():
    p = _random_parent(np.random.default_rng(5))
    u = _random_u(np.random.default_rng(6))
    u[5] = math.pi / (4 * P.DEFAULT_TUNE[P.T_SDTH]) * 1.01
    c1, c2, lj = P.split_transform(p, u, _family("free"))
    assert c1 is None and lj == -np.inf


def _data_state(seed=7, k=3, thickness="free"):
    rng = np.random.default_rng(seed)
    X, _, _ = _scene(rng, n_wall=120)
    model = P.make_model(X, PlanePriors(k_max=8), thickness=thickness)
    from bayesdock.em import fit_em

    fit = fit_em(X, k, model.priors, n_init=2, seed=seed, warn=False)
    return rng, model, P.state_from_em(rng, model, fit)


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_split_ratio_is_minus_merge_ratio(thickness):
    rng, model, state = _data_state(thickness=thickness)
    n_checked = 0
    for _ in range(60):
        j = int(rng.integers(1, state.k + 1))
        u = _random_u(rng)
        u[3:5] *= 0.3
        ualloc = rng.random(model.n)
        lr_s, prop = P.split_log_ratio(model, state, j, u, ualloc)
        if not np.isfinite(lr_s):
            continue
        lr_m, back = P.merge_log_ratio(model, prop, j, prop.k)
        assert lr_s == pytest.approx(-lr_m, rel=1e-9, abs=1e-8)
        # the merge restores the state
        assert back.k == state.k
        assert np.array_equal(back.z, state.z)
        assert np.allclose(back.par, state.par, rtol=1e-10, atol=1e-12, equal_nan=True)
        assert np.allclose(back.stats, state.stats, rtol=1e-9, atol=1e-9)
        n_checked += 1
    assert n_checked >= 20


@pytest.mark.parametrize("vertical", [False, True], ids=["horizontal", "vertical"])
@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_collapsed_split_ratio_is_minus_merge_ratio(thickness, vertical):
    """Move (i): log A_split(s, u) = -log A_merge(s') and the merge gives back the parameters, for blind
    and data-driven u (the reverse's data-driven density comes from the merged state's points)."""
    rng, model, state = _data_state(thickness=thickness)
    n_checked = n_dd = 0
    for r in range(80):
        j = int(rng.integers(1, state.k + 1))
        u = _random_u(rng)
        u[3:5] *= 0.3
        if r % 2:  # a draw near the data-driven target of j's points
            ll, amax = mix_ll(model, state.k, state.par)
            idx = np.empty(model.n, dtype=np.int64)
            m = points_of(amax, j, idx)
            dd = np.empty(2 * P.NU + 1)
            cdd_fill(model.kernel_inputs()[0], idx[:m], state.par[j], model.pri, model.tune, dd, int(vertical))
            if dd[0] > 0:
                draw_u_dd(rng, dd[1:1 + P.NU], dd[1 + P.NU:], u)
                n_dd += 1
        lr_s, k1, par1 = P.collapsed_split_log_ratio(model, state, j, u, vertical=vertical)
        if not np.isfinite(lr_s):
            continue
        prop = P.PlaneState(k1, par1, state.z.copy(), state.stats.copy(), state.hyp.copy())
        lr_m, k0, par0, pu = P.collapsed_merge_log_ratio(model, prop, j, k1, vertical=vertical)
        assert lr_s == pytest.approx(-lr_m, rel=1e-9, abs=1e-8)
        assert k0 == state.k
        assert np.allclose(par0, state.par, rtol=1e-10, atol=1e-12, equal_nan=True)
        nu = P.NU if thickness == "free" else P.NU - 1
        assert np.allclose(pu[:nu], u[:nu], rtol=1e-8, atol=1e-10)
        n_checked += 1
    assert n_checked >= 20 and n_dd >= 10


@pytest.mark.parametrize("vertical", [False, True], ids=["horizontal", "vertical"])
def test_collapsed_ratio_is_the_posterior_ratio_times_the_proposal_terms(vertical):
    """The collapsed split's log ratio, assembled independently: the change of the NumPy log
    posterior (z summed out), the unordered-set factor log(k + 1), the move choice (split b_k and
    1/k, merge d_{k+1} and its pair probability), the Jacobian and the mixture density of u."""
    rng, model, state = _data_state(seed=11)
    v = int(vertical)
    k = state.k
    tune, pri = model.tune, model.pri
    lp0 = P.log_posterior(model, state)
    n_checked = 0
    for _ in range(40):
        j = int(rng.integers(1, k + 1))
        u = _random_u(rng)
        u[3:5] *= 0.3
        lr, k1, par1 = P.collapsed_split_log_ratio(model, state, j, u, vertical=vertical)
        if not np.isfinite(lr):
            continue
        lp1 = P.log_posterior(model, P.PlaneState(k1, par1, state.z, state.stats, state.hyp))
        _, amax = mix_ll(model, k, state.par)
        idx = np.empty(model.n, dtype=np.int64)
        m = points_of(amax, j, idx)
        dd = np.empty(2 * P.NU + 1)
        cdd_fill(model.kernel_inputs()[0], idx[:m], state.par[j], pri, tune, dd, v)
        lq = log_q_mix(u, pri, tune, dd[0] > 0, dd[1:1 + P.NU], dd[1 + P.NU:])
        want = (lp1 - lp0 + math.log(k + 1) + math.log(death_prob(k + 1, model.k_max))
                + pair_logq(k1, par1, j, k1, tune) - math.log(birth_prob(k, model.k_max)) + math.log(k)
                + P.split_transform(state.par[j], u, model, vertical=vertical)[2] - lq)
        assert lr == pytest.approx(want, rel=1e-9, abs=1e-7)
        n_checked += 1
    assert n_checked >= 15


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_collapsed_repartition_ratio_is_minus_its_reverse(thickness):
    """Move (j): re-partitioning {i, l} with u, then the new pair with the u that rebuilds the old
    one, gives opposite log ratios and the old components back; for every pairing of the maps
    (the reverse of merge-by-m1-then-split-by-m2 merges by m2 and splits by m1)."""
    rng, model, state = _data_state(seed=12, k=4, thickness=thickness)
    k = state.k
    n_checked = 0
    for r in range(80):
        vm, vs = bool(r % 2), bool((r // 2) % 2)
        i, l = sorted(int(v) for v in rng.choice(np.arange(1, k + 1), 2, replace=False))
        u = _random_u(rng)
        u[3:5] *= 0.3
        lr, par1, pu = P.collapsed_repartition_log_ratio(model, state, i, l, u, vmerge=vm, vsplit=vs)
        if not np.isfinite(lr):
            continue
        s1 = P.PlaneState(k, par1, state.z, state.stats, state.hyp)
        lr_back, par0, _ = P.collapsed_repartition_log_ratio(model, s1, i, k, pu, vmerge=vs, vsplit=vm)
        assert lr == pytest.approx(-lr_back, rel=1e-9, abs=1e-7)
        key = lambda p: np.round(p[1:k + 1][np.argsort(p[1:k + 1, P.MX])], 9)  # noqa: E731
        assert np.allclose(key(par0), key(state.par), rtol=1e-8, atol=1e-10)
        n_checked += 1
    assert n_checked >= 30


def test_moves_do_not_change_their_input():
    rng, model, state = _data_state(seed=8)
    ref = state.copy()
    for move in (P.split_move, P.birth_move, P.merge_split_move, P.collapsed_move, P.weights_move, P.components_move,
                 P.hyper_move, P.allocation_move, P.sweep):
        for _ in range(20):
            new, info = move(rng, model, state)
            assert np.array_equal(state.par, ref.par, equal_nan=True) and np.array_equal(state.z, ref.z)
            assert state.k == ref.k
            if isinstance(info, dict) and "accepted" in info and not info["accepted"]:
                assert new.k == state.k and np.array_equal(new.par, state.par, equal_nan=True)
                assert np.array_equal(new.z, state.z)


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_allocation_pass_matches_numpy(thickness):
    rng, model, state = _data_state(seed=9, thickness=thickness)
    k = state.k
    c = state.par[1:k + 1]
    if thickness == "fixed":  # the paper's density, t = gamma a
        lf = logpdf(model.points(), c[:, 0:3], c[:, P.TH], c[:, P.A], c[:, P.B], model.pri[P.P_GAMMA])
        assert np.allclose(lf, _logpdf(model.points(), c), rtol=1e-12, atol=1e-9)
    else:
        lf = _logpdf(model.points(), c)
    lf = np.column_stack([model.lj + np.log(state.par[0, P.W]), lf + np.log(c[:, P.W])])
    ll_ref = float(np.sum(special.logsumexp(lf, axis=1)))
    # one sweep with every transdimensional and parameter move rejected is hard to force;
    # check the kernel directly
    st = state.copy()
    ll = alloc_pass(rng, model.kernel_inputs()[0], st.chain(), new_scratch(model.n, model.k_max))
    assert ll == pytest.approx(ll_ref, rel=1e-12)
    ref_stats = np.zeros_like(st.stats)
    stats_from_z(model.xc, model.yc, model.zc, st.z, k, ref_stats)
    assert np.allclose(st.stats, ref_stats)
    assert P.log_posterior(model, state) == pytest.approx(
        ll_ref + log_prior(k, state.par, state.hyp, model.pri, model.logpk), rel=1e-12)


# ----------------------------------------------------------------------------- prior recovery


def _tune(**kw):
    t = P.collapsed_tune()  # the collapsed split/merge and re-partition (i), (j) too
    t[P.T_MSPROB] = 1.0  # exercise the fixed-k merge-split move too
    # children's normal offset ~ tau_n sqrt(t): in the free family t is ~1e-4
    # (a piece of one wall sits within its thickness), so under the prior, where
    # means are uniform on the box, a default split is accepted ~10x less often
    # than in the fixed family; a wider offset keeps the prior test exploring
    t[P.T_TAUN] = 10.0
    for k, v in kw.items():
        t[k] = v
    return t


def _library(rng, box, n=4):
    """A fixed, broad candidate library for the junk birth/death move (any fixed library is valid)."""
    lo, hi = np.asarray(box)
    lib = np.full((n, P.NPAR), np.nan)
    lib[:, 0:3] = rng.uniform(lo, hi, (n, 3))
    lib[:, P.TH] = rng.uniform(0, np.pi, n)
    lib[:, P.A] = np.exp(rng.uniform(np.log(0.01), np.log(0.3), n))
    lib[:, P.B] = np.exp(rng.uniform(np.log(0.005), np.log(0.1), n))
    lib[:, P.T] = np.exp(rng.uniform(np.log(1e-4), np.log(1e-2), n))
    sd = np.tile([0.4, 0.3, 0.6, 0.8, 0.8, 0.8], (n, 1))
    return lib, sd


def _prior_run(sweeps, seed, tune=None, k_max=5, kappa=2.0, thickness="free"):
    tune = _tune() if tune is None else tune
    rng = np.random.default_rng(seed)
    X, _, _ = _scene(rng, n_wall=40)
    pr = PlanePriors(k_max=k_max, kappa_vis=kappa)
    model = P.make_model(X, pr, prior_only=True, tune=tune, thickness=thickness,
                         library=_library(rng, P.default_box(X)))
    out = P.run_chain(rng, model, P.state_from_prior(rng, model), sweeps, burn=1000, thin=25)
    return model, out


def _prior_pvalues(model, out, kappa_ref=None, h_scale=1.0):
    from bayesdock.traces import ess

    pri = model.pri
    k = out["k"][1000:]
    res = {"k": _chi2_k(k, model.logpk, ess(k[None, :].astype(float)))}
    par = out["par"]
    first = par[:, 1, :]  # the first component of each kept draw (exchangeable)
    beta = out["hyp"][1000::25][: len(par)]
    res["a"] = stats.kstest(_tig_cdf(first[:, P.A], pri[P.P_SA], beta[:, 0], pri[P.P_ACRIT]), "uniform").pvalue
    res["b"] = stats.kstest(_tig_cdf(first[:, P.B], pri[P.P_SB], beta[:, 1], pri[P.P_BCRIT]), "uniform").pvalue
    kap = pri[P.P_KAPPA] if kappa_ref is None else kappa_ref
    res["theta"] = stats.kstest(_vis_cdf(first[:, P.TH], first[:, 0:2], kap), "uniform").pvalue
    res["beta_a"] = stats.kstest(stats.gamma.cdf(beta[:, 0], pri[P.P_G], scale=1 / (pri[P.P_HA] * h_scale)),
                                 "uniform").pvalue
    res["beta_b"] = stats.kstest(stats.gamma.cdf(beta[:, 1], pri[P.P_G], scale=1 / pri[P.P_HB]), "uniform").pvalue
    if pri[P.P_FREE]:
        res["t"] = stats.kstest(_tig_cdf(first[:, P.T], pri[P.P_ST], beta[:, 2], pri[P.P_TCRIT]), "uniform").pvalue
        res["beta_t"] = stats.kstest(stats.gamma.cdf(beta[:, 2], pri[P.P_G], scale=1 / pri[P.P_HT]),
                                     "uniform").pvalue
    else:
        assert np.allclose(first[:, P.T], pri[P.P_GAMMA] * first[:, P.A])
    box = model.box
    res["mu_x"] = stats.kstest((first[:, 0] - box[0, 0]) / (box[1, 0] - box[0, 0]), "uniform").pvalue
    kd = np.sum(np.isfinite(par[:, 1:, P.A]), axis=1)
    alpha = pri[P.P_ALPHA]
    res["w0"] = stats.kstest(stats.beta.cdf(par[:, 0, P.W], alpha, kd * alpha), "uniform").pvalue
    return res


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_prior_recovery(thickness):
    model, out = _prior_run(80_000, seed=10, thickness=thickness)
    pv = _prior_pvalues(model, out)
    assert ("t" in pv) == (thickness == "free")
    assert min(pv.values()) > 1e-3, pv
    acc = out["counts"]
    assert acc[P.M_SPLIT, 1] > 20 and acc[P.M_MERGE, 1] > 20 and acc[P.M_BIRTH, 1] > 100
    assert acc[P.M_JBIRTH, 1] >= 10 and acc[P.M_JDEATH, 1] >= 10
    # detailed balance per move pair: at stationarity each pair's accepted
    # jumps up and down balance (k is bounded); a junk birth that ignored the
    # means' box broke this (57 births vs 24 deaths) before the p-values noticed
    for up, down in ((P.M_SPLIT, P.M_MERGE), (P.M_BIRTH, P.M_DEATH), (P.M_JBIRTH, P.M_JDEATH),
                     (P.M_CSPLIT, P.M_CMERGE)):
        nu, nd = acc[up, 1], acc[down, 1]
        assert abs(nu - nd) <= 4 * math.sqrt(nu + nd) + 5, (P.MOVES[up], nu, nd)
    assert acc[P.M_MERGESPLIT, 1] > 2  # exercised (it is rare under the prior)
    # the collapsed moves (both maps) run in every sweep
    assert acc[P.M_CSPLIT, 1] > 100 and acc[P.M_CREPART, 1] > 5


def test_prior_recovery_negative_controls():
    model, out = _prior_run(80_000, seed=10)
    # the right draws against wrong references must fail ...
    pv = _prior_pvalues(model, out, kappa_ref=1.0, h_scale=2.0)
    assert pv["theta"] < 1e-3 and pv["beta_a"] < 1e-3
    # ... and a sampler whose split/merge ratio lacks the Jacobian must fail on p(k)
    tune = _tune()
    tune[P.T_JACW] = 0.0
    pr = PlanePriors(k_max=5)
    rng = np.random.default_rng(11)
    X, _, _ = _scene(rng, n_wall=40)
    bad = P.make_model(X, pr, prior_only=True, tune=tune, library=_library(rng, P.default_box(X)))
    out_bad = P.run_chain(rng, bad, P.state_from_prior(rng, bad), 80_000, burn=1000, thin=25)
    pv_bad = _prior_pvalues(bad, out_bad)
    assert min(pv_bad.values()) < 1e-3, pv_bad


def test_prior_only_through_public_api():
    rng = np.random.default_rng(12)
    X, _, _ = _scene(rng, n_wall=60)
    post = sample_planes(X, PlanePriors(k_max=4), chains=2, sweeps=10_000, seed=1, processes=1, progress=False,
                         prior_only=True)
    kp = post.k_posterior()
    assert set(kp) <= {1, 2, 3, 4}
    logpk = np.r_[-np.inf, np.log(np.full(4, 0.25))]
    assert _chi2_k(post.k[:, post.burn:], logpk, post.ess_k) > 1e-3


@pytest.mark.slow
def test_prior_recovery_long():
    for seed, kappa, th in ((20, 2.0, "free"), (21, 0.0, "free"), (22, 8.0, "free"), (23, 2.0, "fixed")):
        model, out = _prior_run(600_000, seed=seed, k_max=8, kappa=kappa, thickness=th)
        pv = _prior_pvalues(model, out)
        assert min(pv.values()) > 1e-4, (kappa, pv)


# ----------------------------------------------------------------------------- Geweke (2004)

GEWEKE_BOX = np.array([[0.5, 1.0, -0.5], [2.5, 3.0, 0.5]])
GEWEKE_JUNK = (np.array([1.5, 2.0, 0.0]), np.array([0.5, 0.5, 0.1]))


def _simulate(rng, state, n):
    X = np.empty((n, 3))
    jm, jv = GEWEKE_JUNK
    for i in range(n):
        j = state.z[i]
        if j == 0:
            X[i] = jm + np.sqrt(jv) * rng.standard_normal(3)
        else:
            mx, my, mz, th, a, b, _, t = state.par[j]
            e = rng.standard_normal(3) * np.sqrt([a, t, b])
            c, s = math.cos(th), math.sin(th)
            X[i] = [mx + c * e[0] - s * e[1], my + s * e[0] + c * e[1], mz + e[2]]
    return X


def _g(state, X):
    k = state.k
    c = state.par[1:k + 1]
    phi = np.arctan2(c[:, 1], c[:, 0]) + 0.5 * np.pi
    return np.array([k, math.log(state.hyp[0]), math.log(state.hyp[1]), math.log(state.hyp[2]), state.par[0, P.W],
                     np.mean(state.z == 0), np.mean(np.log(c[:, P.A])), np.mean(np.log(c[:, P.B])),
                     np.mean(np.log(c[:, P.T])), np.mean(np.cos(2 * (c[:, P.TH] - phi))), np.mean(c[:, 0]),
                     X[:, 0].mean(), X[:, 2].var(), np.mean(np.log1p(X[:, 1] ** 2))])


def _geweke(m, seed, n=8, thickness="free"):
    # t's prior nearer the a's so that the data inform it on a few points
    pr = PlanePriors(k_max=4, a_expected=0.1, b_expected=0.05, t_expected=0.01)
    rng = np.random.default_rng(seed)
    dummy = np.zeros((n, 3))
    lib = _library(np.random.default_rng(99), GEWEKE_BOX)
    m0 = P.make_model(dummy, pr, box=GEWEKE_BOX, junk=GEWEKE_JUNK, tune=_tune(), thickness=thickness, library=lib)
    g_mc = []
    for _ in range(m):
        s = P.state_from_prior(rng, m0)
        g_mc.append(_g(s, _simulate(rng, s, n)))
    g_mc = np.array(g_mc)
    s = P.state_from_prior(rng, m0)
    X = _simulate(rng, s, n)
    g_sc = []
    for _ in range(m):
        model = P.make_model(X, pr, box=GEWEKE_BOX, junk=GEWEKE_JUNK, tune=_tune(), thickness=thickness,
                             library=lib)
        stats_from_z(model.xc, model.yc, model.zc, s.z, s.k, s.stats)
        s, _ = P.sweep(rng, model, s)
        X = _simulate(rng, s, n)
        g_sc.append(_g(s, X))
    g_sc = np.array(g_sc)
    from bayesdock.traces import ess

    n_eff = np.array([ess(g_sc[None, :, i]) for i in range(g_sc.shape[1])])
    se = np.sqrt(g_mc.var(axis=0) / m + g_sc.var(axis=0) / n_eff)
    z = (g_mc.mean(axis=0) - g_sc.mean(axis=0)) / se
    if thickness == "fixed":  # beta_t and t = gamma a carry no separate information
        z = np.delete(z, [3, 8])
    return z


@pytest.mark.parametrize("thickness,m", [("free", 60_000), ("fixed", 20_000)])
def test_geweke_joint_distribution(thickness, m):
    # the free family runs longer: with the collapsed moves (i), (j) on, 20 000 iterations
    # left one slow excursion of the junk weight in the successive-conditional chain (its z
    # 6.8 for seed 14; -1.2 at 60 000, and every |z| <= 2.2 at 20 000 for seeds 15 and 16)
    zs = _geweke(m, seed=14, thickness=thickness)
    assert np.all(np.abs(zs) < 4.0), zs


@pytest.mark.slow
@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_geweke_joint_distribution_long(thickness):
    zs = _geweke(200_000, seed=14, n=12, thickness=thickness)
    assert np.all(np.abs(zs) < 4.0), zs


# ----------------------------------------------------------------------------- robustness, determinism


@pytest.mark.parametrize("case", ["line", "duplicates", "few"])
def test_degenerate_data_stays_finite(case):
    rng = np.random.default_rng(15)
    if case == "line":
        t = np.linspace(-1, 1, 40)
        X = np.c_[t, np.full(40, 2.0), np.zeros(40)]
    elif case == "duplicates":
        X = np.repeat(np.array([[0.0, 2.0, 0.0], [0.5, 2.0, 0.1], [0.2, 2.5, -0.1]]), 30, axis=0)
    else:
        X = rng.normal([0, 2, 0], 0.3, (3, 3))
    post = sample_planes(X, PlanePriors(k_max=4), chains=1, sweeps=10_000, seed=2, processes=1, progress=False)
    for arr in (post.log_lik, post.log_post, post.hyp):
        assert np.all(np.isfinite(arr))
    kd = post.k_draws
    for c in range(post.chains):
        for d in range(post.par.shape[1]):
            assert np.all(np.isfinite(post.par[c, d, : kd[c, d] + 1, P.W]))
            assert np.all(np.isfinite(post.par[c, d, 1: kd[c, d] + 1, :]))


def test_same_seed_same_chains():
    X, _, _ = _scene(np.random.default_rng(16), n_wall=80)
    kw = dict(chains=2, sweeps=300, seed=7, progress=False)
    p1 = sample_planes(X, **kw, processes=1)
    p2 = sample_planes(X, **kw, processes=1)
    assert np.array_equal(p1.k, p2.k)
    assert np.array_equal(p1.log_post, p2.log_post)
    assert np.array_equal(p1.par, p2.par, equal_nan=True)
    # chain c is the same stream in a worker process.  Exact equality holds when
    # both processes run the same machine code; a kernel compiled in this
    # process and the same kernel loaded from Numba's cache can differ in the
    # last bits (fast-math contraction across inlined calls), so compare the
    # first sweeps to rounding.
    p3 = sample_planes(X, **kw, processes=2)
    assert np.array_equal(p1.k[:, :100], p3.k[:, :100])
    assert np.allclose(p1.log_post[:, :100], p3.log_post[:, :100], rtol=1e-9, atol=1e-9)
    p4 = sample_planes(X, **{**kw, "seed": 8}, processes=1)
    assert not np.array_equal(p1.log_post, p4.log_post)


def test_collapsed_moves_are_opt_in():
    """sample_planes runs (i) and (j) only with collapsed=True; then they are proposed every sweep
    and the same seed still gives the same chains."""
    X, _, _ = _scene(np.random.default_rng(16), n_wall=80)
    kw = dict(chains=2, sweeps=300, seed=7, progress=False, processes=1)
    off = sample_planes(X, **kw)
    on = sample_planes(X, **kw, collapsed=True)
    on2 = sample_planes(X, **kw, collapsed=True)
    c_off, c_on = off.counts.sum(axis=0), on.counts.sum(axis=0)
    for m in (P.M_CSPLIT, P.M_CMERGE, P.M_CREPART):
        assert c_off[m, 0] == 0
    a, b = P.COLLAPSED_ATTEMPTS
    assert c_on[P.M_CSPLIT, 0] + c_on[P.M_CMERGE, 0] == 2 * 300 * a
    assert c_on[P.M_CREPART, 0] == 2 * 300 * b
    assert np.array_equal(on.log_post, on2.log_post)
    assert not np.array_equal(on.log_post, off.log_post)


# ----------------------------------------------------------------------------- a simulated scene


def test_scene_posterior_is_sensible(tmp_path):
    X, planes, labels = _scene(np.random.default_rng(17))
    post = sample_planes(X, PlanePriors(), chains=2, sweeps=1000, seed=3, processes=1, progress=False)
    m = post.best_model()
    assert m.probability > 0
    # assign every point to the best model's most responsible component
    lf = _logpdf(X, m.rows()) + np.log(m.weight)
    owner = np.argmax(lf, axis=1)
    for i, (centre, yaw, half) in enumerate(planes):
        pts = labels == i
        ok = yaw_difference(m.yaw[owner[pts]], yaw) < math.radians(5.0)
        # distance of the owning component's mean from the plane's line and extent
        d = m.mean[owner[pts], :2] - np.asarray(centre)
        nrm = np.array([-math.sin(yaw), math.cos(yaw)])
        dirv = np.array([math.cos(yaw), math.sin(yaw)])
        on = (np.abs(d @ nrm) < 0.05) & (np.abs(d @ dirv) < half + 0.05)
        assert np.mean(ok & on) > 0.9, (i, np.mean(ok), np.mean(on))
    pres = post.presence_probability(m)
    assert pres.shape == (m.k,) and np.all((pres >= 0) & (pres <= 1)) and np.median(pres) > 0.5
    # the API around it
    assert abs(sum(x.probability for x in post.model_set()) - 1.0) < 1e-9
    assert abs(sum(post.k_posterior().values()) - 1.0) < 1e-9
    assert np.isfinite(post.rhat_k) or math.isnan(post.rhat_k)
    assert post.ess_k > 0
    s = post.summary()
    assert "p(k)" in s and "best model" in s
    comps = m.components()
    assert len(comps) == m.k and all(0 <= c["yaw"] < math.pi for c in comps)
    tr = post.trace
    from bayesdock.traces import groups, posterior_dataset

    assert {"posterior", "sample_stats"} <= set(groups(tr))
    ds = posterior_dataset(tr)
    assert {"k", "yaw_sorted", "n_large", "beta_a"} <= set(ds.data_vars)
    post.to_netcdf(tmp_path / "trace.nc")
    assert (tmp_path / "trace.nc").stat().st_size > 0


# ----------------------------------------------------------------------------- junk birth / death


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_junk_birth_ratio_is_minus_death_ratio(thickness):
    """A junk birth and the death of the component it made have opposite log ratios, and the
    junk birth of a candidate that matches points in the junk is favourable."""
    rng = np.random.default_rng(31)
    X, _, labels = _scene(rng, n_wall=120)
    from bayesdock.em import fit_em

    pr = PlanePriors(k_max=8)
    fits = [fit_em(X, k, pr, n_init=2, seed=1, warn=False) for k in (2, 3)]
    model = P.make_model(X, pr, thickness=thickness, library=P.library_from_fits(X, fits, pr))
    assert model.lib.shape[0] >= 3
    state = P.state_from_em(rng, model, fits[0])
    # send the box face's points to the junk, as if the fit had missed it
    z = state.z.copy()
    z[labels == 2] = 0
    state = P.make_state(model, state.par[1:state.k + 1, 0:3], state.par[1:state.k + 1, P.TH],
                         state.par[1:state.k + 1, P.A], state.par[1:state.k + 1, P.B], state.par[:state.k + 1, P.W],
                         z=z, hyp=state.hyp, t=state.par[1:state.k + 1, P.T])
    n_checked, best = 0, -np.inf
    for _ in range(200):
        row = np.empty(P.NPAR)
        lib_draw(rng, model.lib, model.libsd, model.pri, row)
        wstar = rng.beta(1.0, state.k + 1.0)
        lr_b, prop = P.junk_birth_log_ratio(model, state, row, wstar, rng.random(model.n))
        if not np.isfinite(lr_b):
            continue
        best = max(best, lr_b)
        lr_d = P.junk_death_log_ratio(model, prop, prop.k)
        assert lr_b == pytest.approx(-lr_d, rel=1e-9, abs=1e-8)
        n_checked += 1
    assert n_checked >= 50
    assert best > 0.0  # the box face's candidate takes its points back from the junk
