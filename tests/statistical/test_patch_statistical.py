"""The patch sampler is correct when statistics say so: prior recovery (k and every parameter), with
negative controls that must fail.  The long runs (split/merge alone, Geweke) are marked slow."""

import math

import arviz as az
import numpy as np
import pytest
from scipy import stats

from bayesdock.priors import PatchPriors
from bayesdock.scan import Scan, preprocess
from bayesdock.sensor import estimate_sensor
from samplers.families.patch import model as M
from samplers.families.patch.layout import NGLOB, Col, Glob
from sim import simulate

K_MAX = 8
LAM = 2.5


def _broad(tune, **kw):
    """Proposal scales that move a component across its prior (the default ones are tuned to data)."""
    kw.setdefault("p_junk", 0.5)  # births from the junk too (off by default), so prior recovery checks their ratio
    return tune._replace(s_d=0.5, s_n=300.0, s_th=50.0, s_th_max=0.8, s_edge=20.0, s_kappa=0.6, **kw)


@pytest.fixture(scope="module")
def prior_model():
    sc = simulate("box-wall", seed=0)
    sensor = estimate_sensor(sc.points)
    X = preprocess(Scan(sc.points), voxel=None).points[::20]
    m = M.make_model(X, sensor, PatchPriors(k_max=K_MAX, k_poisson=LAM), prior_only=True)
    return M.PatchModel(problem=m.problem, tune=_broad(m.tune), library=m.library, prior_only=True)


def _start(m):
    comp = np.array([[0.5, 0.2, 0.0, 3.0, 0.0, 1.0, 0.5, math.log(4e-4)]])
    glob = np.zeros(NGLOB)
    glob[Glob.W0], glob[Glob.KAPPA], glob[Glob.BETA_T] = 0.5, 0.5, 8e-4
    return M.state_from_fit(m, comp, glob)


def _k_prior(lam, k_max):
    p = np.array([lam ** (k - 1) / math.factorial(k - 1) for k in range(1, k_max + 1)])
    return p / p.sum()


def _ess(x):
    return float(az.ess(np.asarray(x, float)[None, :], method="bulk"))


def _z(draws, ref_mean, ref_se=0.0):
    """z of the chain's mean against a reference mean (MCSE from the bulk ESS)."""
    x = np.asarray(draws, float)
    mcse = x.std() / math.sqrt(max(_ess(x), 1.0))
    return (x.mean() - ref_mean) / math.sqrt(mcse ** 2 + ref_se ** 2)


def _independent_components(pr, rng, n, beta=None):
    """Component rows drawn from the prior with NumPy alone (no sampler code): (cx, cy, cz, yaw, L, H, t)."""
    b = pr.box
    out = []
    while len(out) < n:
        cx, cy = (rng.uniform(b[0, i], b[1, i]) for i in range(2))
        R = math.hypot(cx, cy)
        h0 = R * pr.hgt_cell
        cz = rng.uniform(max(b[0, 2], pr.z_floor + h0 / 2), min(b[1, 2], pr.z_ceil - h0 / 2))
        bearing = math.atan2(cy, cx)
        # yaw: density ~ exp(kappa cos 2(theta - bearing - pi/2)) on [0, pi): rejection from the uniform
        while True:
            th = rng.uniform(0, math.pi)
            if rng.random() < math.exp(pr.kappa_vis * (math.cos(2 * (th - bearing - math.pi / 2)) - 1.0)):
                break
        hmax = min(pr.hgt_max, 2 * (cz - pr.z_floor), 2 * (pr.z_ceil - cz))
        lo_l, lo_h = R * pr.len_cell, R * pr.hgt_cell
        while True:
            L = math.exp(pr.len_mu + pr.len_sd * rng.standard_normal())
            if lo_l < L < pr.len_max:
                break
        while True:
            H = math.exp(pr.hgt_mu + pr.hgt_sd * rng.standard_normal())
            if lo_h < H < hmax:
                break
        bt = rng.gamma(pr.t_g, 1.0 / pr.t_h) if beta is None else beta
        t = bt / rng.gamma(pr.t_shape, 1.0)
        out.append((cx, cy, cz, th, L, H, t))
    return np.array(out)


@pytest.fixture(scope="module")
def prior_run(prior_model):
    return M.run_chain(np.random.default_rng(11), prior_model, _start(prior_model), 40000, burn=2000, thin=2)


def test_prior_recovery_of_k(prior_run):
    """Likelihood off: p(k) is the truncated Poisson; a Poisson with another rate is told apart (negative control)."""
    k = prior_run["k"][2000:]
    p = _k_prior(LAM, K_MAX)
    for j in range(1, 6):
        assert abs(_z(k == j, p[j - 1])) < 4.0, (j, np.mean(k == j), p[j - 1])
    assert abs(_z(k, float(np.arange(1, K_MAX + 1) @ p))) < 4.0
    wrong = _k_prior(LAM + 1.0, K_MAX)
    assert abs(_z(k, float(np.arange(1, K_MAX + 1) @ wrong))) > 6.0


def test_prior_recovery_of_the_components(prior_model, prior_run):
    """Every component parameter's marginal matches draws from the prior made without sampler code (K-S)."""
    rows = prior_run["rows"]
    fin = np.isfinite(rows[:, :, Col.W])
    # one component per draw, chosen at random (a slot's occupant depends on the moves' history),
    # the draws thinned to about their effective sample size
    pick = np.random.default_rng(3)
    first = np.stack([r[pick.integers(int(np.sum(np.isfinite(r[:, 0]))))] for r in rows])
    n_eff = int(min(_ess(np.log(first[:, Col.LEN])), _ess(first[:, Col.CX]), _ess(first[:, Col.TH]),
                    _ess(first[:, Col.CZ]), _ess(np.log(first[:, Col.HGT]))))
    assert n_eff > 300
    sel = np.linspace(0, first.shape[0] - 1, n_eff).astype(int)
    ref = _independent_components(prior_model.problem.prior, np.random.default_rng(5), 20000)
    cols = {"cx": (Col.CX, 0), "cy": (Col.CY, 1), "cz": (Col.CZ, 2), "len": (Col.LEN, 4), "hgt": (Col.HGT, 5)}
    for name, (c, r) in cols.items():
        p = stats.ks_2samp(first[sel, c], ref[:, r]).pvalue
        assert p > 1e-3, (name, p)
    # the yaw, relative to the bearing of the centre (what the visibility prior shapes)
    rel = lambda th, x, y: np.mod(th - np.arctan2(y, x), np.pi)  # noqa: E731
    p = stats.ks_2samp(rel(first[sel, Col.TH], first[sel, Col.CX], first[sel, Col.CY]),
                       rel(ref[:, 3], ref[:, 0], ref[:, 1])).pvalue
    assert p > 1e-3, ("yaw", p)
    # t moves through the scan-wide beta_t (a Gibbs pair that mixes slowly under the prior alone):
    # thinned to its own effective sample size
    n_t = int(_ess(first[:, Col.LT]))
    assert n_t > 50
    sel_t = np.linspace(0, first.shape[0] - 1, n_t).astype(int)
    p = stats.ks_2samp(np.exp(first[sel_t, Col.LT]), ref[:, 6]).pvalue
    assert p > 1e-3, ("t", p)
    # negative control: a length prior with another median is told apart
    pr2 = prior_model.problem.prior._replace(len_mu=math.log(0.9))
    ref2 = _independent_components(pr2, np.random.default_rng(6), 20000)
    assert stats.ks_2samp(first[sel, Col.LEN], ref2[:, 4]).pvalue < 1e-4
    assert fin.sum() > rows.shape[0]


def test_prior_recovery_of_the_scan_wide_values(prior_model, prior_run):
    """kappa ~ Exponential(rate); the junk's weight ~ Beta(alpha, k alpha) mixed over p(k)."""
    g = prior_run["glob"]
    pr = prior_model.problem.prior
    assert abs(_z(g[:, Glob.KAPPA], 1.0 / pr.kappa_rate)) < 4.0
    k = np.array([int(np.sum(np.isfinite(r[:, 0]))) for r in prior_run["rows"]])
    # E[w0 | k] = 1 / (k + 1) under Dirichlet(1) over (junk, k components)
    assert abs(_z(g[:, Glob.W0], float(np.mean(1.0 / (k + 1))))) < 4.0
    p = _k_prior(LAM, K_MAX)
    assert abs(_z(g[:, Glob.W0], float(p @ (1.0 / (np.arange(1, K_MAX + 1) + 1))))) < 4.0
    assert abs(_z(g[:, Glob.KAPPA], 2.0 / pr.kappa_rate)) > 6.0  # negative control


@pytest.mark.slow
def test_prior_recovery_with_split_and_merge_alone(prior_model):
    """Births and deaths off: k moves by split/merge only, and its prior is still recovered."""
    t = _broad(prior_model.tune, p_bd=0.0, sm_th=0.3, sm_th_wide=1.0, sm_p_wide=0.5, sm_n=0.8, sm_z=0.4, sm_h=0.6,
               sm_lt=0.8, sm_gap=0.4, sm_conc=2.0, mg_th=3.0, mg_off=5.0, mg_gap=5.0)
    pk = PatchPriors(k_max=3, k_poisson=1.0)
    m = M.make_model(prior_model.problem.points, prior_model.problem.sensor, pk, prior_only=True)
    m = M.PatchModel(problem=m.problem, tune=t, library=m.library, prior_only=True)
    ks = []
    for seed in (21, 22, 23):
        out = M.run_chain(np.random.default_rng(seed), m, _start(m), 250000, burn=5000, thin=5)
        assert out["counts"][0, 1] > 1000 and out["counts"][2, 0] == 0  # splits accepted, no birth tried
        ks.append(out["k"][5000:])
    k = np.concatenate(ks)
    p = _k_prior(1.0, 3)
    ess = sum(_ess(x) for x in ks)
    for j in (1, 2, 3):
        se = math.sqrt(p[j - 1] * (1 - p[j - 1]) / ess)
        assert abs(np.mean(k == j) - p[j - 1]) < 4 * se, (j, np.mean(k == j), p[j - 1], ess)


# ------------------------------------------------------------------------------------------ Geweke


def _geweke_setup():
    """A small world: 8 channels of 3 degrees, 1 degree steps over 90 degrees, patches 2 m ahead."""
    from bayesdock.sensor import Sensor
    from samplers.families.patch.select import make_problem

    sensor = Sensor(lattice=True, channels=tuple(np.radians(np.arange(-10.5, 10.6, 3.0))),
                    azimuth_step=math.radians(1.0), elevation_step=math.radians(3.0),
                    azimuth_min=math.radians(45), azimuth_max=math.radians(135),
                    elevation_min=math.radians(-12), elevation_max=math.radians(12), range_min=0.5, range_max=4.0)
    priors = PatchPriors(k_max=3, k_poisson=1.0, length_median=0.3, height_median=0.25, height_log_sd=0.5,
                         t_expected=9e-4, kappa_vis=4.0)
    box = np.array([[-0.5, 1.9, -0.2], [0.5, 2.5, 0.2]])
    X0 = np.array([[0.0, 2.2, 0.0], [0.2, 2.1, 0.05], [-0.1, 2.3, -0.05]])
    prob = make_problem(X0, sensor, priors, box=box)
    grid = prob.grid._replace(c_min=1e-9)
    return sensor, priors, box, grid, prob


def _geweke_model(X, sensor, priors, box, grid, prior_only=False):
    from samplers.families.patch.select import make_problem

    prob = make_problem(X, sensor, priors, box=box, likelihood=not prior_only)
    prob = prob.__class__(**{**prob.__dict__, "grid": grid, "sensor": sensor})
    m = M.make_model(None, problem=prob, prior_only=prior_only)
    # births from the junk on (off by default): the test checks their ratio with the likelihood on
    return M.PatchModel(problem=m.problem, tune=m.tune._replace(p_lib=0.0, p_junk=0.5), library=m.library,
                        prior_only=prior_only)


def _stats_of(rows, glob, X):
    k = int(np.sum(np.isfinite(rows[:, 0])))
    r = rows[:k]
    return np.array([k, np.mean(np.log(r[:, Col.LEN])), np.mean(r[:, Col.CZ]), glob[Glob.W0], glob[Glob.KAPPA],
                     np.mean(r[:, Col.LT]), float(np.mean(np.linalg.norm(X, axis=1)))])


def _geweke(n_iter, seed, wrong_noise=1.0, n_points=30):
    """(marginal-conditional statistics, successive-conditional statistics) of Geweke (2004)."""
    from samplers.families.patch.predictive import sample_returns
    from samplers.families.patch.sweep import refresh_state

    sensor, priors, box, grid, prob = _geweke_setup()
    rng = np.random.default_rng(seed)
    # marginal-conditional: parameters from a long prior-only chain, data given each
    m0 = _geweke_model(prob.points, sensor, priors, box, grid, prior_only=True)
    m0 = M.PatchModel(problem=m0.problem, tune=_broad(m0.tune), library=m0.library, prior_only=True)
    start = np.array([[0.5, 0.0, 0.0, 2.2, 0.0, 0.3, 0.25, math.log(9e-4)]])
    out = M.run_chain(rng, m0, M.state_from_fit(m0, start, np.array([0.5, 0.5, 1e-3, 0.0, 0.0])), 20 * n_iter,
                      burn=2000, thin=20)
    mc = []
    for rows, glob in zip(out["rows"][:n_iter], out["glob"][:n_iter], strict=True):
        k = int(np.sum(np.isfinite(rows[:, 0])))
        X = sample_returns(rng, rows[:k], glob, grid, n_points, sensor=sensor)
        mc.append(_stats_of(rows, glob, X))
    # successive-conditional: data from the current parameters, then a sweep given the data
    rows, glob = out["rows"][-1], out["glob"][-1]
    k = int(np.sum(np.isfinite(rows[:, 0])))
    comp, gl = rows[:k].copy(), glob.copy()
    sc = []
    for _ in range(n_iter):
        gen = comp.copy()
        gen[:, Col.LT] += math.log(wrong_noise)  # the negative control simulates with the wrong noise
        X = sample_returns(rng, gen, gl, grid, n_points, sensor=sensor)
        m = _geweke_model(X, sensor, priors, box, grid)
        st = M._empty_state(m.n, m.k_max)  # the parameters as they are (state_from_fit would floor tiny weights)
        st.comp[:k] = comp
        st.glob[:] = gl
        st.k[0] = k
        refresh_state(m.problem.kernel(), st.kernel(), M.make_scratch(m.n, m.k_max))
        res = M.run_chain(rng, m, st, 2)
        s = res["state"]
        k = s.n_components
        comp, gl = s.comp[:k].copy(), s.glob.copy()
        sc.append(_stats_of(s.comp, s.glob, X))
        _ = refresh_state
    return np.array(mc), np.array(sc)


def _geweke_z(mc, sc):
    z = []
    for c in range(mc.shape[1]):
        a, b = mc[:, c], sc[:, c]
        se = math.sqrt(a.var() / max(_ess(a), 1) + b.var() / max(_ess(b), 1))
        z.append((a.mean() - b.mean()) / se if se > 0 else 0.0)
    return np.array(z)


@pytest.mark.slow
def test_geweke_joint_distribution():
    """The sampler and the data simulator agree on the joint distribution of (parameters, data) (Geweke 2004);
    a simulator with four times the range noise is told apart (negative control)."""
    mc, sc = _geweke(6000, 3)
    z = _geweke_z(mc, sc)
    assert np.all(np.abs(z) < 4.0), z
    mc2, sc2 = _geweke(3000, 4, wrong_noise=2.0)
    assert np.max(np.abs(_geweke_z(mc2, sc2))) > 5.0
