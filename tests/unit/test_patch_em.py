"""MAP-EM of the patch family: monotone, deterministic, and its K lands on the surfaces."""

import math
import warnings

import numba
import numpy as np
import pytest

from bayesdock.scan import Scan, preprocess
from bayesdock.sensor import estimate_sensor
from samplers.families.patch.em import fit_em, from_gaussian
from samplers.families.patch.layout import Col
from samplers.families.patch.select import make_problem, merge_rows, select_k
from sim import simulate


def _problem(scene="box-wall", seed=0):
    sc = simulate(scene, seed=seed)
    sensor = estimate_sensor(sc.points)
    X = preprocess(Scan(sc.points), voxel=None).points
    return make_problem(X, sensor), sc


@pytest.fixture(scope="module")
def box_wall():
    return _problem()


@pytest.fixture(scope="module")
def gaussian_fits(box_wall):
    from bayesdock.em import select_k as gselect
    from bayesdock.priors import PlanePriors

    prob, _ = box_wall
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gselect(prob.points, range(1, 5), PlanePriors(), n_init=2, seed=0, thickness="free", patience=None).fits


def _start(g, prob):
    return from_gaussian(g.mu, g.theta, g.a, g.b, g.weights, g.junk_weight, g.t,
                         beta_t=prob.priors.t_expected * prob.priors.t_shape)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_the_log_posterior_never_decreases(box_wall, gaussian_fits, k):
    prob, _ = box_wall
    fit = fit_em(prob.pts, prob.grid, prob.prior, *_start(gaussian_fits[k], prob), max_iter=25)
    assert fit.history.size >= 2
    assert np.all(np.diff(fit.history) >= -1e-9 * np.abs(fit.history[1:])), np.diff(fit.history).min()
    assert np.isfinite(fit.log_post)


def test_a_bad_start_still_climbs(box_wall):
    """Small patches at arbitrary points: the objective rises monotonically from far below."""
    prob, _ = box_wall
    X = prob.points
    comp = np.zeros((2, 8))
    comp[:, Col.W] = 0.45
    comp[:, Col.CX:Col.CZ + 1] = X[[10, len(X) // 2]]
    comp[:, Col.TH] = [0.5, 2.0]
    comp[:, Col.LEN] = 0.3
    comp[:, Col.HGT] = 0.3
    comp[:, Col.LT] = math.log(4e-4)
    glob = np.array([0.1, 0.5, 8e-4, 0.0, 0.0])
    fit = fit_em(prob.pts, prob.grid, prob.prior, comp, glob, max_iter=20)
    assert np.all(np.diff(fit.history) >= -1e-9 * np.abs(fit.history[1:]))
    assert fit.history[-1] > fit.history[0] + 100.0


def test_a_fit_is_deterministic_and_independent_of_the_thread_count(box_wall, gaussian_fits):
    prob, _ = box_wall
    start = _start(gaussian_fits[2], prob)
    prev = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a = fit_em(prob.pts, prob.grid, prob.prior, *start, max_iter=10)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        b = fit_em(prob.pts, prob.grid, prob.prior, *start, max_iter=10)
    finally:
        numba.set_num_threads(prev)
    assert np.array_equal(a.comp, b.comp) and a.log_post == b.log_post


def test_the_box_wall_fit_finds_the_wall_and_the_box_face(box_wall):
    """K by BIC is the number of surfaces (2); their extents are the true ones to within a few cm."""
    prob, sc = box_wall
    sel = select_k(prob, range(1, 6), n_init=2, n_random=0)
    assert sel.best_k == 2
    comp = sel.best.comp
    wall = comp[np.argmax(comp[:, Col.LEN])]
    box = comp[np.argmin(comp[:, Col.LEN])]
    truth = {t["kind"]: t for t in sc.truth}
    assert wall[Col.LEN] == pytest.approx(truth["wall"]["extent"][0], abs=0.15)
    assert box[Col.LEN] == pytest.approx(truth["box"]["extent"][0], abs=0.05)
    assert box[Col.HGT] == pytest.approx(truth["box"]["extent"][2], abs=0.06)
    # the wall's one piece fits better than the best two-piece cut of it (the prior volume decides)
    assert sel.scores[2] < sel.scores[3]


def test_merge_rows_covers_both_pieces():
    a = np.array([0.3, 0.0, -1.0, 3.0, 0.0, 2.0, 1.0, -8.0])
    b = np.array([0.2, 0.0, 1.0, 3.0, 0.1, 2.0, 1.2, -8.5])
    m = merge_rows(a, b)
    assert m[Col.W] == pytest.approx(0.5)
    assert m[Col.LEN] == pytest.approx(4.0)
    assert m[Col.CX] == pytest.approx(0.0) and m[Col.CY] == pytest.approx(3.0)
    assert m[Col.CZ] - m[Col.HGT] / 2 == pytest.approx(-0.5) and m[Col.CZ] + m[Col.HGT] / 2 == pytest.approx(0.7)


def test_the_resolution_ladder_on_a_small_case():
    """Four times the azimuth resolution, four times the returns: the patch family's K stays on the surfaces,
    the Gaussian family's K (plain BIC, the negative control) grows with the returns."""
    from bayesdock.em import select_k as gselect
    from bayesdock.priors import PlanePriors
    from benchmarks.resolution_ladder import ladder_scan

    ks_patch, ks_gauss, ns = [], [], []
    for step in (1.0, 0.25):
        sc = ladder_scan("box-wall", 0, step)
        pre = preprocess(Scan(sc.points), lattice_aware=True, voxel=None, max_points=None)
        prob = make_problem(pre.points, estimate_sensor(sc.points))
        ks_patch.append(select_k(prob, range(1, 6), n_init=2).best_k)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g = gselect(pre.points, range(1, 25), PlanePriors(), n_init=2, seed=0, criterion="bic", patience=4)
        ks_gauss.append(g.best_k)
        ns.append(pre.points.shape[0])
    assert ns[1] > 3 * ns[0]
    assert ks_patch == [2, 2]
    assert ks_gauss[1] > ks_gauss[0]


def test_select_k_keeps_to_the_k_range_it_was_given(box_wall):
    """A k_range without K - 1 (here one K) is searched as given: the merge starts only go down
    into K that the range holds (they went to K - 1 and failed there with a KeyError)."""
    prob, _ = box_wall
    sel = select_k(prob, [2], n_init=1, n_random=0)
    assert set(sel.fits) == {2} and sel.best_k == 2
    two = select_k(prob, [2, 3], n_init=1, n_random=0)
    assert set(two.fits) == {2, 3}


def test_select_k_skips_a_k_that_no_start_reaches(box_wall, monkeypatch):
    """Where the Gaussian search stopped below a K and nothing at K - 1 grows, that K has no start:
    it is skipped, not scored (a closed loop's scan raised KeyError: 7 there)."""
    import samplers.families.patch.select as S

    prob, _ = box_wall
    real = S._gaussian_fits
    monkeypatch.setattr(S, "_gaussian_fits",
                        lambda X, ks, rng, n: {k: f for k, f in real(X, ks, rng, n).items() if k <= 2})
    monkeypatch.setattr(S, "_grow_starts", lambda fit, prob: [])
    sel = S.select_k(prob, range(1, 5), n_init=1, n_random=0)
    assert set(sel.fits) == {1, 2} and sel.best_k in (1, 2)
    assert [e["k"] for e in sel.log if e.get("skipped")] == [3, 4]
