"""The patch family's density (docs/patch_model.md §1-§3): identities, a brute-force reference, normalisation."""

import math

import numpy as np
import patch_reference as R
import pytest

from bayesdock.sensor import Sensor
from samplers.families.patch import density as D
from samplers.families.patch.layout import NGEO, Col, Points

DEG = math.pi / 180


def sensor(lattice: bool, full: bool = False) -> Sensor:
    kw = dict(azimuth_step=0.5 * DEG, elevation_step=2.0 * DEG, azimuth_min=-math.pi if full else 0.0,
              azimuth_max=math.pi, elevation_min=-16 * DEG, elevation_max=16 * DEG, range_min=0.1, range_max=12.0)
    if lattice:
        return Sensor(lattice=True, channels=tuple(np.radians(np.linspace(-15, 15, 16))), **kw)
    return Sensor(lattice=False, **kw)


WALL = np.array([0.6, 0.3, 0.2, 3.0, 0.1, 2.0, 0.8, math.log(2e-4)])
BOX = np.array([0.3, 2.9, -0.4, 1.8, -0.2, 0.4, 0.5, math.log(2e-4)])
LEG = np.array([0.05, 0.0, -0.25, 1.3, -0.1, 0.03, 0.7, math.log(1e-4)])  # in front of the box and the wall


def geo_of(comp, grid):
    comp = np.ascontiguousarray(comp, dtype=np.float64)
    geo = np.zeros((comp.shape[0], NGEO))
    D.geometry(comp, comp.shape[0], grid, geo)
    return geo


def norms(comp, grid, kappa):
    geo = geo_of(comp, grid)
    return np.array([D.normaliser(geo, len(comp), j, kappa, grid) for j in range(len(comp))])


def densities(comp, grid, kappa, w0, pts):
    """w_j p_j at every point (N, k) and the junk's term, by the kernels."""
    comp = np.ascontiguousarray(comp, dtype=np.float64)
    k = comp.shape[0]
    geo = geo_of(comp, grid)
    norm = norms(comp, grid, kappa)
    dens = np.zeros((pts.phi.size, k + 1))
    cols = np.ones(k + 1, np.bool_)
    s = [np.zeros(k, dtype) for dtype in (np.int64, float, float, float, float)]
    D.density_columns(pts, grid, (0, pts.phi.size), (geo, k, norm, kappa, w0), cols, dens, tuple(s))
    return dens


def points_near(comps, rng, n=4000, lattice_grid=None):
    """Returns scattered over the components' bearings, at ranges near their planes."""
    phi = np.sort(rng.uniform(1.0, 2.2, n))
    if lattice_grid is not None:
        ch = np.asarray(lattice_grid.chan)
        eps = ch[rng.integers(0, ch.size, n)]
    else:
        eps = rng.uniform(-0.3, 0.3, n)
    r = np.empty(n)
    for i in range(n):
        g = R.geometry(comps[i % len(comps)])
        rh = R.rho(g, phi[i])
        r[i] = (rh if np.isfinite(rh) else 3.0) / math.cos(eps[i]) + rng.normal(0, 0.01)
    return Points(phi=phi, eps=eps, r=r, ceps=np.cos(eps))


def cut_along(row, u):
    th = row[Col.TH]
    d = np.array([math.cos(th), math.sin(th)])
    L = row[Col.LEN]
    c = row[[Col.CX, Col.CY]]
    a, b = row.copy(), row.copy()
    a[[Col.CX, Col.CY]] = c + d * (-L / 2 + u * L / 2)
    a[Col.LEN] = u * L
    b[[Col.CX, Col.CY]] = c + d * (L / 2 - (1 - u) * L / 2)
    b[Col.LEN] = (1 - u) * L
    return a, b


def cut_up(row, u):
    H, z = row[Col.HGT], row[Col.CZ]
    a, b = row.copy(), row.copy()
    a[Col.CZ], a[Col.HGT] = z - H / 2 + u * H / 2, u * H
    b[Col.CZ], b[Col.HGT] = z + H / 2 - (1 - u) * H / 2, (1 - u) * H
    return a, b


@pytest.mark.parametrize("lattice", [False, True])
@pytest.mark.parametrize("kappa", [0.0, 1.3])
def test_normaliser_matches_a_brute_force_double_sum(lattice, kappa):
    """Three components: a wall, a box face in front, a leg in front of both (two occluders on some beams)."""
    grid = D.make_grid(sensor(lattice))
    comp = np.stack([WALL, BOX, LEG])
    got = norms(comp, grid, kappa)
    ref = np.array([R.normaliser(comp, j, kappa, grid) for j in range(3)])
    np.testing.assert_allclose(got, ref, rtol=2e-9)
    # the occluders matter: the wall alone has a larger normaliser
    assert norms(WALL[None], grid, kappa)[0] > got[0] * 1.05


@pytest.mark.parametrize("lattice", [False, True])
def test_point_density_matches_the_reference(lattice):
    grid = D.make_grid(sensor(lattice))
    comp = np.stack([WALL, BOX, LEG])
    rng = np.random.default_rng(1)
    pts = points_near(comp, rng, lattice_grid=grid if lattice else None)
    got = densities(comp, grid, 0.7, 0.1, pts)
    lref, ljunk = R.log_density(comp, norms(comp, grid, 0.7), 0.7, 0.1, grid, pts.phi, pts.eps, pts.r)
    ref = np.exp(lref)
    # compare where the density is not in the soft edges' far tails (the reference loses precision there)
    big = ref > 1e-12 * ref.max()
    assert big.sum() > 500
    np.testing.assert_allclose(got[:, 1:][big], ref[big], rtol=1e-9, atol=1e-10 * ref.max())
    assert np.all(got[:, 1:][~big] <= 1e-10 * ref.max())
    np.testing.assert_allclose(got[:, 0], math.exp(ljunk))


@pytest.mark.parametrize("lattice", [False, True])
@pytest.mark.parametrize("cut", ["along", "up"])
@pytest.mark.parametrize("occluded", [False, True])
def test_abutting_cut_gives_every_point_the_parent_density(lattice, cut, occluded):
    """Two abutting pieces with weights in proportion to their angular areas: the same density everywhere."""
    grid = D.make_grid(sensor(lattice))
    rest = [BOX] if occluded else []
    rng = np.random.default_rng(2)
    pts = points_near([WALL] + rest, rng, lattice_grid=grid if lattice else None)
    parent = np.stack([WALL] + rest)
    p0 = densities(parent, grid, 0.5, 0.05, pts)
    for u in (0.3, 0.5371):
        a, b = (cut_along if cut == "along" else cut_up)(WALL, u)
        pieces = np.stack([a, b] + rest)
        n = norms(pieces, grid, 0.5)
        pieces[0, Col.W] = WALL[Col.W] * n[0] / (n[0] + n[1])
        pieces[1, Col.W] = WALL[Col.W] * n[1] / (n[0] + n[1])
        p1 = densities(pieces, grid, 0.5, 0.05, pts)
        tot0 = p0.sum(axis=1)
        tot1 = p1.sum(axis=1)
        np.testing.assert_allclose(tot1, tot0, rtol=1e-10)
        assert abs(n[0] + n[1] - norms(parent, grid, 0.5)[0]) < 1e-10 * n.sum()


def test_one_piece_per_ring_equals_the_band_in_the_lattice_measure():
    """A wall band of m channels cut between its channels into m pieces, each weighted by its share: no gain."""
    grid = D.make_grid(sensor(True))
    ch = np.asarray(grid.chan)
    wall = WALL.copy()
    rho = 3.0
    # edges midway between channels, in metres at the wall's nearest range (cut_up keeps the plane)
    lo_e, hi_e = ch[3] - DEG, ch[11] + DEG
    z_lo, z_hi = rho * math.tan(lo_e), rho * math.tan(hi_e)
    wall[Col.TH], wall[Col.CX], wall[Col.CY] = 0.0, 0.0, rho
    wall[Col.CZ], wall[Col.HGT] = 0.5 * (z_lo + z_hi), z_hi - z_lo
    pieces = [wall]
    for c in range(4, 12):
        top = pieces.pop()
        z_cut = rho * math.tan(0.5 * (ch[c - 1] + ch[c]))
        u = (z_cut - (top[Col.CZ] - top[Col.HGT] / 2)) / top[Col.HGT]
        a, b = cut_up(top, u)
        pieces += [a, b]
    assert len(pieces) == 9
    P = np.stack(pieces)
    n = norms(P, grid, 0.5)
    P[:, Col.W] = wall[Col.W] * n / n.sum()
    rng = np.random.default_rng(3)
    pts = points_near([wall], rng, lattice_grid=grid)
    np.testing.assert_allclose(densities(P, grid, 0.5, 0.05, pts).sum(axis=1),
                               densities(wall[None], grid, 0.5, 0.05, pts).sum(axis=1), rtol=1e-10)


@pytest.mark.parametrize("lattice", [False, True])
def test_density_integrates_to_one(lattice):
    """Sum over a fine azimuth grid, the channels (or a fine elevation grid) and a range grid of p_j: 1."""
    grid = D.make_grid(sensor(lattice))
    comp = np.stack([WALL, BOX])
    comp[:, Col.W] = 1.0  # the component's own density
    k = 2
    nrm = norms(comp, grid, 0.4)
    for j in range(k):
        g = R.geometry(comp[j])
        w = grid.w_phi
        dphi = 0.2 * w
        phi = R.wrap(g["beta"] + np.arange(g["lo"] - 10 * w, g["hi"] + 10 * w, dphi))
        if lattice:
            eps, deps = np.asarray(grid.chan), grid.chan_w
        else:
            deps = 0.2 * grid.w_eps
            eps = np.arange(-0.35, 0.35, deps)
        P, E = np.meshgrid(phi, eps, indexing="ij")
        # the range integral, Gauss-Hermite about the plane's hit: exactly 1 for a Gaussian
        x, wts = np.polynomial.hermite_e.hermegauss(20)
        rh = R.rho(g, P) / np.cos(E)
        tot = 0.0
        for xi, wi in zip(x, wts, strict=True):
            r = rh + math.sqrt(g["t"]) * xi
            ok = np.isfinite(r)
            pp = Points(phi=P[ok].ravel(), eps=E[ok].ravel(), r=r[ok].ravel(), ceps=np.cos(E[ok].ravel()))
            dens = densities(comp, grid, 0.4, 0.0, pp)[:, 1 + j]
            # r = r0 + sqrt(t) x, dr = sqrt(t) dx; the rule integrates against exp(-x^2 / 2)
            tot += np.sum(dens * math.sqrt(g["t"]) * wi * math.exp(0.5 * xi * xi)) * dphi * deps
        assert tot == pytest.approx(1.0, abs=1e-8), (j, tot, nrm[j])


def test_junk_density_integrates_to_one_over_the_field():
    for lattice in (False, True):
        s = sensor(lattice)
        grid = D.make_grid(s)
        area_eps = len(s.channels) * s.elevation_step if lattice else s.elevation_max - s.elevation_min
        total = math.exp(grid.log_junk) * (s.azimuth_max - s.azimuth_min) * area_eps * (s.range_max - s.range_min)
        assert total == pytest.approx(1.0, rel=1e-12)


def test_visible_footprints_never_exceed_the_beam():
    """On every beam the visible footprints of overlapping components sum to at most 1 (nearer first)."""
    grid = D.make_grid(sensor(False))
    comp = np.stack([WALL, BOX, LEG, BOX + np.array([0, 0.05, 0.01, 0.0, 0, 0, 0, 0])])
    geo = geo_of(comp, grid)
    k = comp.shape[0]
    idx, rho, hp, v = np.zeros(k, np.int64), np.zeros(k), np.zeros(k), np.zeros(k)
    worst = 0.0
    for phi in np.linspace(1.3, 2.0, 200):
        m = D.column_setup(geo, k, phi, grid, idx, rho, hp)
        for eps in np.linspace(-0.3, 0.3, 61):
            v[:] = 0.0
            D.column_visible(geo, idx, m, rho, hp, eps, grid, v)
            worst = max(worst, v.sum())
    # two coincident box faces (within the margin) do not occlude each other and may sum past 1; without the copy:
    assert worst <= 2.0 + 1e-12
    geo3 = geo_of(comp[:3], grid)
    worst = 0.0
    for phi in np.linspace(1.3, 2.0, 200):
        m = D.column_setup(geo3, 3, phi, grid, idx, rho, hp)
        for eps in np.linspace(-0.3, 0.3, 61):
            v[:] = 0.0
            D.column_visible(geo3, idx, m, rho, hp, eps, grid, v)
            worst = max(worst, v[:3].sum())
    assert worst <= 1.0 + 1e-12


@pytest.mark.parametrize("lattice", [False, True])
def test_a_hidden_component_has_no_normaliser_and_explains_no_return(lattice):
    """A strip of the wall behind a nearer, larger patch: N_j = 0 (density.VISIBLE_MIN), not the rounding
    of F - P (which once gave 5e-93 and a density of 1e78 at the returns its soft edges reached)."""
    grid = D.make_grid(sensor(lattice))
    strip = WALL.copy()
    strip[Col.LEN], strip[Col.HGT] = 0.4, 0.1  # on the wall's plane, well inside the screen's bearings
    screen = np.array([0.3, 0.0, 0.0, 1.5, 0.1, 0.8, 0.6, math.log(2e-4)])  # nearer, covers the strip's beams
    comp = np.stack([WALL, strip, screen])
    geo = geo_of(comp, grid)
    F, P, T = np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3, 3))
    n_parts = [D.parts(geo, 3, j, 0.5, grid, F, P, T) for j in range(3)]
    got = norms(comp, grid, 0.5)
    assert got[1] == 0.0 and n_parts[1] == 0.0 and F[1] > 0.0
    assert got[0] > 0.0 and got[2] > 0.0
    np.testing.assert_allclose(n_parts, got, rtol=1e-12)
    pts = points_near([WALL, screen], np.random.default_rng(1), lattice_grid=grid if lattice else None)
    dens = densities(comp, grid, 0.5, 0.05, pts)
    assert np.all(dens[:, 2] == 0.0) and np.all(np.isfinite(dens))
    # the same strip in front of the screen is seen
    front = strip.copy()
    front[Col.CY] = 1.0
    assert norms(np.stack([WALL, front, screen]), grid, 0.5)[1] > 0.0


@pytest.mark.parametrize("field, value", [("azimuth_step", 0.0), ("elevation_step", -0.01),
                                          ("azimuth_step", float("nan"))])
def test_a_sensor_step_that_is_not_positive_is_refused_with_its_value(field, value):
    """The footprint kernels divide by the soft edges' widths without a check (their divisions are
    guarded here): a zero, negative or NaN step is an input error naming both steps."""
    from dataclasses import replace

    from bayesdock.errors import InputError

    with pytest.raises(InputError, match="steps must be positive and finite") as e:
        D.make_grid(replace(sensor(False), **{field: value}))
    assert repr(value) in str(e.value)
