"""The plane parameterisation against SciPy, and its symmetries."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import multivariate_normal

from bayesdock import plane


@pytest.mark.parametrize("seed", range(5))
def test_logpdf_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    K = 4
    mu = rng.normal(size=(K, 3)) * 2
    theta = rng.uniform(0, math.pi, K)
    a = rng.uniform(0.01, 1.0, K)
    b = rng.uniform(0.01, 1.0, K)
    gamma = rng.uniform(0.01, 0.5)
    X = rng.normal(size=(200, 3)) * 3
    got = plane.logpdf(X, mu, theta, a, b, gamma)
    for j in range(K):
        ref = multivariate_normal(mu[j], plane.covariance(theta[j], a[j], b[j], gamma)).logpdf(X)
        np.testing.assert_allclose(got[:, j], ref, rtol=1e-10, atol=1e-10)


def test_covariance_structure():
    C = plane.covariance(0.3, 0.5, 0.2, 0.1)
    w, V = np.linalg.eigh(C)
    np.testing.assert_allclose(sorted(w), sorted([0.5, 0.05, 0.2]))
    d = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    np.testing.assert_allclose(C @ d, 0.5 * d, atol=1e-12)  # d is the in-plane direction
    assert math.isclose(np.linalg.det(C), 0.1 * 0.5**2 * 0.2)


def test_yaw_is_an_axis():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(50, 3))
    l1 = plane.logpdf(X, np.zeros((1, 3)), [0.4], [0.3], [0.2], 0.1)
    l2 = plane.logpdf(X, np.zeros((1, 3)), [0.4 + math.pi], [0.3], [0.2], 0.1)
    l3 = plane.logpdf(X, np.zeros((1, 3)), [0.4 - math.pi], [0.3], [0.2], 0.1)
    np.testing.assert_allclose(l1, l2, atol=1e-12)
    np.testing.assert_allclose(l1, l3, atol=1e-12)
    assert plane.wrap_yaw(0.4 + math.pi) == pytest.approx(0.4)
    assert plane.wrap_yaw(-0.1) == pytest.approx(math.pi - 0.1)
    assert plane.yaw_difference(0.05, math.pi - 0.05) == pytest.approx(0.1)


@pytest.mark.parametrize("theta", [0.0, 0.3, 1.2, 2.9])
def test_from_covariance_inverts(theta):
    C = plane.covariance(theta, 0.7, 0.3, 0.1)
    t, a, b = plane.from_covariance(C, 0.1)
    assert plane.yaw_difference(t, theta) < 1e-9
    assert a == pytest.approx(0.7) and b == pytest.approx(0.3)


def test_from_covariance_rejects_bad_shape():
    with pytest.raises(ValueError, match="shape"):
        plane.from_covariance(np.eye(2), 0.1)


@pytest.mark.parametrize("kappa", [0.5, 2.0, 30.0])
def test_visibility_prior_is_normalised_and_peaks_perpendicular(kappa):
    mu = np.array([1.0, 2.0, 0.0])
    val, _ = quad(lambda t: math.exp(plane.log_visibility_prior(t, mu, kappa)), 0, math.pi)
    assert val == pytest.approx(1.0, rel=1e-8)
    phi = plane.visibility_yaw(mu)
    # at phi the normal n = (-sin phi, cos phi) is parallel to the bearing
    n = np.array([-math.sin(phi), math.cos(phi)])
    assert abs(abs(n @ mu[:2]) / np.linalg.norm(mu[:2]) - 1) < 1e-12
    grid = np.linspace(0, math.pi, 721)
    assert plane.yaw_difference(grid[np.argmax(plane.log_visibility_prior(grid, mu, kappa))], phi) < 0.01


def test_plane_from_scatter_free_inverts_the_free_covariance():
    """The free family's ML plane of a scatter R diag(a, t, b) R' is (theta, a, t, b)."""
    for th, a, t, b in ((0.3, 2.0, 1e-4, 0.5), (2.9, 0.04, 0.01, 0.2), (1.5707, 1.0, 0.5, 1.0)):
        c, s = math.cos(th), math.sin(th)
        R = np.array([[c, -s], [s, c]])
        S = R @ np.diag([a, t]) @ R.T
        got = plane.plane_from_scatter_free(S[0, 0], S[0, 1], S[1, 1], b)
        assert got[0] == pytest.approx(th, abs=1e-9)
        assert got[1:] == pytest.approx((a, t, b), rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("seed", range(3))
def test_logpdf_with_free_thickness_matches_scipy(seed):
    """The one density (``quad_form``'s |u_xy|^2 + (a/t - 1) u_n^2 form) at each component's own t, thin
    ones included (a/t up to 1e5, where the form's g1 is large)."""
    rng = np.random.default_rng(100 + seed)
    K = 5
    mu = rng.normal(size=(K, 3))
    theta = rng.uniform(0, math.pi, K)
    a = rng.uniform(0.01, 1.0, K)
    b = rng.uniform(0.01, 1.0, K)
    t = a * 10.0 ** rng.uniform(-5, 0, K)
    X = mu[rng.integers(0, K, 300)] + rng.normal(size=(300, 3)) * 0.3
    got = plane.logpdf(X, mu, theta, a, b, t=t)
    for j in range(K):
        c, s = math.cos(theta[j]), math.sin(theta[j])
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ref = multivariate_normal(mu[j], R @ np.diag([a[j], t[j], b[j]]) @ R.T).logpdf(X)
        np.testing.assert_allclose(got[:, j], ref, rtol=1e-9, atol=1e-7)


def test_logpdf_needs_exactly_one_of_gamma_and_t():
    X = np.zeros((2, 3))
    args = (np.zeros((1, 3)), [0.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="gamma"):
        plane.logpdf(X, *args)
    with pytest.raises(ValueError, match="gamma"):
        plane.logpdf(X, *args, 0.1, t=[0.1])


def test_the_samplers_point_density_is_the_one_density():
    """plane3d's per-point ``logf`` (split/merge and junk moves) and its blocked passes give
    ``plane.logpdf``'s values: one density, evaluated in three kernels."""
    from samplers.families.plane3d import layout as L
    from samplers.families.plane3d.density import logf

    rng = np.random.default_rng(7)
    row = np.zeros(L.NPAR)
    row[[L.MX, L.MY, L.MZ]] = (1.0, 2.0, 0.3)
    row[L.TH], row[L.A], row[L.T], row[L.B], row[L.W] = 0.7, 0.2, 1e-4, 0.05, 0.5
    X = row[[L.MX, L.MY, L.MZ]] + rng.normal(size=(50, 3)) * 0.2
    ref = plane.logpdf(X, row[None, [L.MX, L.MY, L.MZ]], [row[L.TH]], [row[L.A]], [row[L.B]], t=[row[L.T]])[:, 0]
    got = np.array([logf(x, y, z, row) for x, y, z in X])
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-10)
