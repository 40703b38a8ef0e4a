"""Recognition from geometry: class probabilities from extents, and the features read off the points."""

import math

import numpy as np
import pytest

from bayesdock.geometry import component_geometry, polar, through_returns, unexplained_gap
from bayesdock.interpret import face_ends_seen
from bayesdock.recognition import geometric_probs
from bayesdock.result import LABELS

VIEW = {"azimuth_step": math.radians(0.5), "elevation_step": math.radians(2.0),
        "elevation_min": math.radians(-15.0), "elevation_max": math.radians(15.0)}


def _g(width, height, *, r=3.0, top_seen=True, floor=-0.5, z_bottom=-0.5, thickness=0.015, gap=0.0, fill=0.8):
    cell_az, cell_el = r * VIEW["azimuth_step"], r * VIEW["elevation_step"]
    beams = (width / cell_az + 1) * (height / cell_el + 1)
    return {"width": width, "height": height, "z_bottom": z_bottom, "z_top": z_bottom + height, "top_seen": top_seen,
            "reach_top": r * math.tan(VIEW["elevation_max"]), "floor_z": floor, "bottom_gap": z_bottom - floor,
            "bottom_cut": False, "thickness": thickness, "range": r, "cell_az": cell_az, "cell_el": cell_el,
            "n_points": int(fill * beams), "beams": beams, "fill": fill, "gap": gap}


def _p(g, **kw):
    p = geometric_probs(g, **kw)
    assert p.shape == (4,) and p.sum() == pytest.approx(1.0) and np.all(p >= 0)
    return dict(zip(LABELS, p, strict=True))


def test_each_class_is_recognised_from_its_shape():
    assert _p(_g(4.0, 1.3, top_seen=False))["wall"] > 0.9
    assert _p(_g(0.6, 0.5))["box"] > 0.8
    assert _p(_g(0.05, 0.7))["leg"] > 0.8
    assert _p(_g(0.8, 0.4, gap=0.6))["error"] > 0.9  # two things with nothing between them
    assert _p(_g(0.6, 0.5, thickness=0.15))["error"] > 0.9  # returns spread far across the plane


def test_a_box_larger_than_the_old_training_boxes_is_still_a_box():
    """The learned classifier called a 0.52 x 0.78 m box a wall (issue #8); geometry does not care."""
    for w, h in ((0.52, 0.78), (0.9, 0.9), (1.1, 1.0)):
        assert _p(_g(w, h))["box"] > 0.6, (w, h)


def test_sizes_outside_the_box_range_are_not_boxes():
    assert _p(_g(2.5, 1.0))["box"] < 0.1
    # a target box bigger than the default range widens the class
    assert _p(_g(1.6, 1.0), box_sides=(0.2, 1.7))["box"] > 0.6


def test_a_floating_surface_is_less_likely_a_standing_one():
    on = _p(_g(0.6, 0.4))
    off = _p(_g(0.6, 0.4, z_bottom=0.3))
    assert off["error"] > on["error"] and off["box"] < on["box"]


def test_sparse_returns_over_a_large_footprint_are_no_surface():
    assert _p(_g(0.8, 0.5, fill=0.02))["error"] > 0.9
    assert _p(_g(0.8, 0.5, fill=0.3))["box"] > 0.8


def _ring(az_deg, r=3.0, z=(-0.4, -0.2, 0.0)):
    a = np.radians(np.asarray(az_deg, float))
    return np.array([[r * math.cos(t), r * math.sin(t), zz] for t in a for zz in z])


def test_unexplained_gap_tells_two_things_from_a_shadowed_surface():
    left = _ring(np.arange(80.0, 85.0, 0.5))
    right = _ring(np.arange(95.0, 100.0, 0.5))
    P = np.vstack([left, right])
    assert unexplained_gap(P, P, VIEW["azimuth_step"]) > 0.5
    shadow = _ring(np.arange(85.5, 95.0, 0.5), r=1.5)  # something nearer fills the gap
    X = np.vstack([P, shadow])
    assert unexplained_gap(P, X, VIEW["azimuth_step"]) == 0.0
    # one stray return off the end is no gap
    stray = np.vstack([left, _ring([95.0], z=(-0.3,))])
    assert unexplained_gap(stray, stray, VIEW["azimuth_step"]) == 0.0


def test_component_geometry_reads_top_and_bottom():
    P = _ring(np.arange(85.0, 95.0, 0.5), r=3.0, z=np.arange(-0.48, 0.0, 0.1))
    comp = {"mean": [0.0, 3.0, -0.25], "yaw": 0.0, "a": 0.1, "b": 0.02,
            "extent": {"along": [-0.26, 0.26], "up": [-0.25, 0.25]}}
    g = component_geometry(comp, P, VIEW, -0.5, P)
    assert g["top_seen"] and not g["bottom_cut"] and g["bottom_gap"] == pytest.approx(0.0, abs=1e-9)
    # the edges, cut back to the returns' span plus half a cell at each end
    c = g["cell_az"]
    expect = min(0.26, P[:, 0].max() + c / 2) - max(-0.26, P[:, 0].min() - c / 2)
    ce = g["cell_el"]
    expect_h = min(0.0, P[:, 2].max() + ce / 2) - max(-0.5, P[:, 2].min() - ce / 2)
    assert g["width"] == pytest.approx(expect) and g["height"] == pytest.approx(expect_h)
    stray = np.vstack([P, [[0.9, 3.0, -0.3]]])  # one return 0.6 m past the end does not widen it
    wide = dict(comp, extent={"along": [-0.26, 0.95], "up": [-0.25, 0.25]})
    assert component_geometry(wide, stray, VIEW, -0.5, stray)["width"] == pytest.approx(
        P[:, 0].max() + c / 2 - max(-0.26, P[:, 0].min() - c / 2))
    # nor do two together (shifted 6022: a leg's 9 returns and 2 of a box behind, read as a 1.28 m wall)
    pair = np.vstack([P, [[0.9, 3.0, -0.3], [0.91, 3.0, -0.25]]])
    assert component_geometry(wide, pair, VIEW, -0.5, pair)["width"] == pytest.approx(
        P[:, 0].max() + c / 2 - max(-0.26, P[:, 0].min() - c / 2))
    tall = dict(comp, mean=[0.0, 3.0, 0.4], extent={"along": [-0.26, 0.26], "up": [-0.9, 0.4]})
    Pt = _ring(np.arange(85.0, 95.0, 0.5), r=3.0, z=np.arange(-0.48, 0.8, 0.1))  # up to the top ring's reach
    assert not component_geometry(tall, Pt, VIEW, -0.5, Pt)["top_seen"]  # 0.8 m above the sensor at 3 m
    # returns that end well below the patch's top: the top is where they end, in view
    assert component_geometry(tall, P, VIEW, -0.5, P)["top_seen"]


def test_face_ends_are_hidden_by_nearer_returns():
    face = {"center": [0.0, 3.0, -0.25], "yaw": 0.0, "width": 0.52, "height": 0.5, "z_bottom": -0.5, "z_top": 0.0}
    P = _ring(np.arange(85.0, 95.0, 0.5), r=3.0, z=np.arange(-0.48, 0.0, 0.1))
    behind = _ring(np.arange(95.0, 97.0, 0.5), r=5.0, z=np.arange(-0.48, 0.0, 0.1))
    assert face_ends_seen(dict(face), np.vstack([P, behind]), VIEW)
    nearer = _ring(np.arange(95.2, 97.0, 0.5), r=2.0, z=np.arange(-0.48, 0.0, 0.1))
    assert not face_ends_seen(dict(face), np.vstack([P, nearer]), VIEW)


def test_a_previous_scans_labels_are_the_prior_of_what_matches_them():
    from bayesdock.recognition import CLASS_PRIOR, previous_class_prior, with_class_prior

    comps = [{"mean": [0.0, 1.0, 0.0], "yaw": 0.0}, {"mean": [2.0, 3.0, 0.0], "yaw": 1.0}]
    prev = [{"mean": [0.1, 1.05, 0.0], "yaw": 0.05, "label_probs": {"wall": 0.02, "box": 0.95, "leg": 0.02,
                                                                     "error": 0.01}}]
    pr = previous_class_prior(comps, prev)
    base = [CLASS_PRIOR[c] for c in LABELS]
    assert pr[0][LABELS.index("box")] > 0.7 and np.allclose(pr[1], base)
    # a tall face near the sensor: the geometry alone leans to a wall, the previous scan's box wins
    P = np.array([[0.8, 0.18, 0.0, 0.02], [0.8, 0.18, 0.0, 0.02]])
    Q = with_class_prior(P, pr)
    assert Q[0, LABELS.index("box")] > 0.6 and np.allclose(Q[1], P[1])
    assert np.allclose(Q.sum(axis=1), 1.0)
    # nothing matches (too far, or turned): no prior
    assert previous_class_prior(comps, [dict(prev[0], mean=[1.0, 1.0, 0.0])]) is None
    assert previous_class_prior(comps, [dict(prev[0], yaw=0.6)]) is None
    assert with_class_prior(P, None) is P


def test_a_component_of_one_return_is_no_surface():
    """Scatter and gaps of one return say nothing; its footprint's empty beams say it is no surface."""
    g = _g(0.09, 0.1, r=0.7, fill=0.0)
    g["n_points"] = 1
    p = _p(g)
    assert p["error"] > 0.9, p


def _face_pts(x_lo=-0.26, x_hi=0.26, y=3.0, z=np.arange(-0.48, 0.0, 0.1), step_deg=0.5):
    """Returns of a flat face on the line y = const between x_lo and x_hi (one column per azimuth step)."""
    a = np.arange(math.atan2(y, x_hi), math.atan2(y, x_lo), math.radians(step_deg))
    return np.array([[y / math.tan(t), y, zz] for t in a for zz in z])


def test_end_status_tells_seen_hidden_and_continued_ends():
    from bayesdock.geometry import polar
    from bayesdock.recognition import end_status

    P = _face_pts()
    end, inner = np.array([0.26, 3.0]), np.array([0.21, 3.0])
    assert end_status(end, inner, -0.5, 0.0, polar(P), VIEW) == "seen"  # nothing past it
    behind = _face_pts(0.27, 0.5, y=5.0)
    X = np.vstack([P, behind])
    assert end_status(end, inner, -0.5, 0.0, polar(X), VIEW) == "seen"  # something farther: still the end
    nearer = _face_pts(0.2, 0.4, y=2.0)
    X = np.vstack([P, nearer])
    assert end_status(end, inner, -0.5, 0.0, polar(X), VIEW) == "hidden"  # something nearer may hide more
    # the other end, untouched by the nearer surface, is still seen
    assert end_status(np.array([-0.26, 3.0]), np.array([-0.21, 3.0]), -0.5, 0.0, polar(X), VIEW) == "seen"
    # the same surface going on in another component: continued, not ended
    more = _face_pts(0.27, 0.6)
    X = np.vstack([P, more])
    owners = np.r_[np.zeros(len(P), bool), np.ones(len(more), bool)]
    assert end_status(end, inner, -0.5, 0.0, polar(X), VIEW, owners) == "continued"
    # without the owners those returns are at the end's range: neither nearer nor continued
    assert end_status(end, inner, -0.5, 0.0, polar(X), VIEW) == "seen"


def test_an_end_may_be_lost_to_the_field_of_view_grazing_or_the_lowest_ring():
    from bayesdock.geometry import polar
    from bayesdock.recognition import END_GRAZING_DEG, end_status

    P = _face_pts()
    end, inner = np.array([0.26, 3.0]), np.array([0.21, 3.0])
    ae = math.atan2(3.0, 0.26)
    # a sensor whose field of view ends at the face's end (the end's azimuth decreases past it)
    fov = dict(VIEW, full_turn=False, azimuth_min=ae - math.radians(0.3), azimuth_max=math.pi)
    assert end_status(end, inner, -0.5, 0.0, polar(P), fov) == "hidden"
    wide = dict(fov, azimuth_min=ae - math.radians(20.0))
    assert end_status(end, inner, -0.5, 0.0, polar(P), wide) == "seen"
    # a surface along the beams: the returns stop where detection does
    e = np.array([1.0, 3.0])
    for ang, want in ((END_GRAZING_DEG + 10.0, "hidden"), (END_GRAZING_DEG - 20.0, "seen")):
        # a surface through e whose normal is ang degrees off the beam to e
        b = math.atan2(e[1], e[0])
        d = np.array([math.cos(b + math.radians(90.0 - ang)), math.sin(b + math.radians(90.0 - ang))])
        assert end_status(e, e - 0.05 * d, -0.5, 0.0, polar(P), VIEW) == want, ang
    # a low face near the sensor, seen only by the lowest ring: it may go on under it
    low = math.tan(VIEW["elevation_min"]) * 3.0
    assert end_status(end, inner, low - 0.1, low + 0.05, polar(P), VIEW) == "hidden"
    assert end_status(end, inner, low + 0.4, low + 0.8, polar(P), VIEW) == "seen"


def test_geometries_mark_the_ends_a_coplanar_neighbour_continues():
    from bayesdock.recognition import geometries

    left, right = _face_pts(-0.8, 0.0), _face_pts(0.01, 0.8)
    X = np.vstack([left, right])
    labels = np.r_[np.zeros(len(left), int), np.ones(len(right), int)]
    comps = [{"mean": [-0.4, 3.0, -0.25], "yaw": 0.0, "a": 0.05, "b": 0.02,
              "extent": {"along": [-0.4, 0.4], "up": [-0.25, 0.25]}},
             {"mean": [0.4, 3.0, -0.25], "yaw": 0.0, "a": 0.05, "b": 0.02,
              "extent": {"along": [-0.4, 0.4], "up": [-0.25, 0.25]}}]
    gs = geometries(X, comps, labels)
    assert gs[0]["end_status"] == ["seen", "continued"] and gs[1]["end_status"] == ["continued", "seen"]
    assert gs[0]["ends_seen"] is False and gs[1]["ends_seen"] is False
    # one component for the whole surface: both ends seen
    one = geometries(X, [dict(comps[0], mean=[0.0, 3.0, -0.25], extent={"along": [-0.8, 0.8], "up": [-0.25, 0.25]})],
                     np.zeros(len(X), int))
    assert one[0]["end_status"] == ["seen", "seen"] and one[0]["ends_seen"] is True


def test_a_narrow_face_with_both_ends_seen_is_a_box_not_a_wall_in_part():
    """Seen whole, a 0.35 m wide face that ends inside the field of view is an object's width."""
    g = _g(0.35, 1.3, top_seen=False)
    seen, hidden, unknown = _p(dict(g, ends_seen=True)), _p(dict(g, ends_seen=False)), _p(dict(g, ends_seen=None))
    assert seen["box"] > hidden["box"] and seen["wall"] < hidden["wall"]
    assert seen["wall"] < unknown["wall"]
    # a wide one stays a wall whether or not its ends were seen
    assert _p(dict(_g(4.0, 1.3, top_seen=False), ends_seen=True))["wall"] > 0.9


def test_seen_in_part_width_densities_are_the_marginals_of_a_uniform_part():
    """w ~ U[0, W], W ~ U[lo, hi] (or log-uniform): the closed forms integrate to one and match sampling."""
    from internals import _part_of_log_uniform, _part_of_uniform
    from scipy.integrate import quad

    rng = np.random.default_rng(1)
    for f, lo, hi, draw in ((_part_of_uniform, 0.2, 1.2, lambda n: rng.uniform(0.2, 1.2, n)),
                            (_part_of_log_uniform, 0.5, 30.0,
                             lambda n: np.exp(rng.uniform(math.log(0.5), math.log(30.0), n)))):
        total = quad(lambda x, f=f, lo=lo, hi=hi: f(x, lo, hi), 0.0, hi, points=[lo], limit=200)[0]
        assert total == pytest.approx(1.0, abs=1e-6)
        w = rng.uniform(0.0, 1.0, 400_000) * draw(400_000)
        for a, b in ((0.05, 0.15), (0.3, 0.5), (0.8, 1.1)):
            want = np.mean((w > a) & (w < b))
            got = quad(lambda x, f=f, lo=lo, hi=hi: f(x, lo, hi), a, b)[0]
            assert got == pytest.approx(want, abs=3e-3), (f.__name__, a, b)


def test_an_end_next_to_empty_beams_and_then_a_nearer_object_is_hidden():
    """A nearer box's side at grazing incidence blocks beams without returning: the far surface's
    end beside that empty stretch may go on behind it."""
    from bayesdock.geometry import polar
    from bayesdock.recognition import END_SHADOW_M, end_status

    P = _face_pts(-0.26, 0.26, y=3.0)
    end, inner = np.array([-0.26, 3.0]), np.array([-0.21, 3.0])  # the end at larger azimuth
    ae = math.atan2(3.0, -0.26)
    step = VIEW["azimuth_step"]

    def near_object(gap_cells, r=1.2):
        a0 = ae + gap_cells * step
        a = np.arange(a0, a0 + 10 * step, step)
        return np.array([[r * math.cos(t), r * math.sin(t), zz] for t in a for zz in (-0.4, -0.3, -0.2)])

    for gap, want in ((6, "hidden"), (20, "hidden")):
        X = np.vstack([P, near_object(gap)])
        assert end_status(end, inner, -0.5, 0.0, polar(X), VIEW) == want, gap
    # farther than a side could reach across the beams at that range: a real end
    far_gap = int(END_SHADOW_M / 1.2 / step) + 5
    assert end_status(end, inner, -0.5, 0.0, polar(np.vstack([P, near_object(far_gap)])), VIEW) == "seen"
    # empty beams and then something farther: the end was seen
    X = np.vstack([P, near_object(6, r=5.0)])
    assert end_status(end, inner, -0.5, 0.0, polar(X), VIEW) == "seen"


def test_returns_behind_a_components_footprint_went_through_it():
    """A surface blocks the beams of its footprint; a component over a leg and two stray returns does not."""
    z = np.arange(-0.48, 0.0, 0.1)
    face = _ring(np.arange(85.0, 95.0, 0.5), r=3.0, z=z)
    beside = _ring(np.arange(95.5, 100.0, 0.5), r=5.0, z=z)  # a wall behind, past the face's end
    X = np.vstack([face, beside])
    mu = face.mean(axis=0)
    assert through_returns(face, mu, 0.0, polar(X), VIEW, 0.01) == 0
    # the same wall behind the face's own beams (the face removed): every footprint beam went through
    wall = _ring(np.arange(85.5, 94.5, 0.5), r=5.0, z=z * 5.0 / 3.0)  # on the face's beams
    two_ends = np.vstack([_ring([85.0], r=3.0, z=z), _ring([94.5], r=3.0, z=z)])
    m = through_returns(two_ends, mu, 0.0, polar(np.vstack([two_ends, wall])), VIEW, 0.01)
    assert m == wall.shape[0]
    # nearer returns there (an occluder in front) are no evidence against the surface
    front = _ring(np.arange(85.5, 94.5, 0.5), r=1.5, z=z)
    assert through_returns(two_ends, mu, 0.0, polar(np.vstack([two_ends, front])), VIEW, 0.01) == 0
    g = component_geometry({"mean": list(mu), "yaw": 0.0, "a": 0.02, "b": 0.02}, two_ends, VIEW, -0.5,
                           polar(np.vstack([two_ends, wall])))
    assert g["through"] == wall.shape[0]


def test_the_through_ratio_is_the_ratio_of_the_two_binomial_marginals():
    from internals import _through_ratio
    from scipy.integrate import quad
    from scipy.stats import binom

    from bayesdock.geometry import THROUGH_MAX_SHARE

    for m, n in ((0, 40), (3, 40), (32, 5), (10, 10)):
        surf = quad(lambda q: binom.pmf(m, n + m, q), 0.0, THROUGH_MAX_SHARE)[0] / THROUGH_MAX_SHARE
        err = quad(lambda q: binom.pmf(m, n + m, q), 0.0, 1.0)[0]
        assert _through_ratio(m, n) == pytest.approx(surf / err, rel=1e-6), (m, n)


def test_a_component_the_beams_went_through_is_a_clustering_error():
    g = _g(0.6, 0.5)
    assert _p(dict(g, through=0))["box"] > 0.8
    assert _p(dict(g, through=int(0.05 * g["n_points"])))["box"] > 0.8  # an edge misjudged by a cell
    assert _p(dict(g, through=g["n_points"]))["error"] > 0.9  # half the footprint's beams went through
    # the 6031 case (closed loop, shifted): 5 returns, a leg's and two strays, with 26 behind them
    sparse = _g(0.37, 0.09, r=1.44, fill=0.14)
    assert _p(dict(sparse, through=26))["error"] > 0.99


def _lattice_face(y, x_lo, x_hi, z_lo, z_hi, view, az_step_deg=0.5):
    """The returns a ring lattice (``view``'s elevation steps from its lowest channel up, azimuth
    columns ``az_step_deg`` apart) gets from a face on the line y = const, x in [x_lo, x_hi],
    standing from z_lo to z_hi (sensor at the origin)."""
    els = np.arange(view["elevation_min"], view["elevation_max"] + 1e-9, view["elevation_step"])
    azs = np.arange(math.atan2(y, x_hi), math.atan2(y, x_lo), math.radians(az_step_deg))
    pts = []
    for a in azs:
        rho = y / math.sin(a)
        for e in els:
            z = rho * math.tan(e)
            if z_lo <= z <= z_hi:
                pts.append([rho * math.cos(a), y, z])
    return np.array(pts)


def test_edge_intervals_hold_the_edges_between_the_rings_that_hit_and_the_next_ones():
    """The top lies between the highest ring's returns and the next ring up (if it met nothing
    nearer and the field of view has it); likewise the bottom, down to the next ring below."""
    from bayesdock.geometry import edge_intervals

    sparse = dict(VIEW, elevation_step=math.radians(4.0), elevation_min=math.radians(-14.0),
                  elevation_max=math.radians(14.0))
    y, top, bottom = 3.5, 0.55, -0.45  # rings hit at 3.5 tan(-6, -2, 2, 6 deg); 10 deg passes above, -10 below
    P = _lattice_face(y, -0.3, 0.3, bottom, top, sparse)
    mu = P.mean(axis=0)
    (t_lo, t_hi), (b_lo, b_hi) = edge_intervals(P, mu, 0.0, polar(P), sparse)
    rho = np.hypot(P[:, 0], P[:, 1])
    assert t_lo == pytest.approx(P[:, 2].max()) and b_hi == pytest.approx(P[:, 2].min())
    # the far bounds: the next ring's height at the edge row's median range
    assert t_lo <= top <= t_hi and t_hi == pytest.approx(np.median(rho) * math.tan(math.radians(10.0)), rel=1e-3)
    assert b_lo <= bottom <= b_hi and b_lo == pytest.approx(np.median(rho) * math.tan(math.radians(-10.0)), rel=1e-3)
    # a stray return two rings above (an empty ring between) is not the top; a sparse top row next
    # to the others is
    stray = np.array([[0.0, y, y * math.tan(math.radians(14.0))]])
    Ps = np.vstack([P, stray])
    assert edge_intervals(Ps, mu, 0.0, polar(Ps), sparse)[0][0] == pytest.approx(t_lo)
    near_row = np.array([[0.0, y, y * math.tan(math.radians(10.0))]])
    Pn = np.vstack([P, near_row])
    assert edge_intervals(Pn, mu, 0.0, polar(Pn), sparse)[0][0] == pytest.approx(near_row[0, 2])
    # the highest channel at 6 degrees: nothing above it can bound the top
    capped = dict(sparse, elevation_max=math.radians(6.0))
    assert edge_intervals(P, mu, 0.0, polar(P), capped)[0][1] == math.inf
    # something nearer on the ring above: the face may go on behind it
    occ = _lattice_face(2.0, -0.3, 0.3, 0.3, 0.5, sparse)  # meets the 10-degree ring at 2 m
    X = np.vstack([P, occ])
    assert edge_intervals(P, mu, 0.0, polar(X), sparse)[0][1] == math.inf
    assert edge_intervals(P, mu, 0.0, polar(X), sparse)[1][0] == pytest.approx(b_lo)  # the bottom is still bounded
    # something farther on the ring above is no occluder
    far = _lattice_face(6.0, -0.6, 0.6, 0.8, 1.2, sparse)
    assert edge_intervals(P, mu, 0.0, polar(np.vstack([P, far])), sparse)[0][1] == pytest.approx(t_hi)


def test_the_floor_lies_below_every_return_and_above_the_bottoms_that_reach_it():
    from bayesdock.geometry import floor_interval

    gs = [{"n_points": 40, "bottom_interval": [-0.62, -0.48]},   # a box face: a ring below missed it
          {"n_points": 90, "bottom_interval": [-math.inf, -0.51]},  # a wall down past the lowest channel
          {"n_points": 30, "bottom_interval": [0.2, 0.3]},      # on a table: its bottom above the lowest return
          {"n_points": 2, "bottom_interval": [-0.4, -0.9]}]     # too few returns to count
    assert floor_interval(gs) == [-0.62, -0.51]
    assert floor_interval([{"n_points": 90, "bottom_interval": [-math.inf, -0.51]}]) == [-math.inf, -0.51]
    assert floor_interval([]) == [-math.inf, math.inf]


def test_a_named_target_taller_than_the_sensor_reaches_is_a_box_not_a_short_wall():
    """Without a size a 0.5 m face rising out of view is likelier a wall (a box of 0.2-1.2 m would
    show its top here); told the target is 0.45 x 0.5 x 1.25 m, it is the target (shifted 6056).
    A face of another size gains nothing from the target: the box class keeps its generic half."""
    g = _g(0.5, 1.3, top_seen=False)  # floor -0.5 to the highest channel's reach, 0.80 m at 3 m
    g["ends_seen"] = True
    plain = _p(g)
    told = _p(g, target=(0.45, 0.5, 1.25, 0.1))
    assert plain["wall"] > 0.5 > plain["box"]
    assert told["box"] > 0.5 > told["wall"]
    other = _g(0.9, 0.4)
    other["ends_seen"] = True
    p0, p1 = _p(other), _p(other, target=(0.45, 0.5, 1.25, 0.1))
    assert p1["box"] <= p0["box"] + 1e-12 and p1["box"] > 0.5


def test_a_ring_grazing_a_faces_top_edge_leaves_no_unexplained_gap():
    """One ring across a low face 1 m away meets it only where the face is far enough for the ring
    to dip under its top edge: the gap in the middle, where the ring passes over, is the top edge,
    not two things (closed loop, shifted 6000).  Two rings that both meet the face beside a gap and
    would meet it in the gap too still show two things."""
    one = dict(VIEW, elevation_min=math.radians(-24.3), elevation_max=math.radians(-24.3))
    P = _lattice_face(1.0, -0.5, 0.5, -0.8, -0.47, one)
    a = np.degrees(np.arctan2(P[:, 1], P[:, 0]))
    assert P.shape[0] > 20 and np.ptp(a) > 50 and np.max(np.diff(np.sort(a))) > 10  # a gap in the middle
    mu = P.mean(axis=0)
    assert unexplained_gap(P, P, VIEW["azimuth_step"]) > 0.3
    assert unexplained_gap(P, P, VIEW["azimuth_step"], (mu, 0.0), VIEW["elevation_step"]) == 0.0
    # two boxes side by side, 0.6 m apart, on two rings that stay on both faces
    two = dict(VIEW, elevation_min=math.radians(-12.0), elevation_max=math.radians(-10.0))
    Q = np.vstack([_lattice_face(3.0, -0.9, -0.3, -0.8, 0.0, two), _lattice_face(3.0, 0.3, 0.9, -0.8, 0.0, two)])
    assert unexplained_gap(Q, Q, VIEW["azimuth_step"], (Q.mean(axis=0), 0.0), VIEW["elevation_step"]) > 0.3


def test_edge_scale_is_the_seen_extents_error_on_the_lattice():
    """A seen extent (first to last return on a lattice of cell c, plus c/2 at each end) errs by
    the sum of two uniforms on +-c/2: sd c/sqrt(6); with the range noise, the logistic edge of
    edge_scale has that sd (pi s / sqrt 3)."""
    from bayesdock.geometry import EDGE_NOISE_M, edge_scale

    rng = np.random.default_rng(5)
    c = 0.05
    W = rng.uniform(0.3, 1.0, 200_000)
    off = rng.uniform(0.0, c, W.size)  # the lattice's phase against the object's first edge
    first = off  # first beam inside [0, W]
    last = off + np.floor((W - off) / c) * c
    err = (last - first + c) - W
    assert np.mean(err) == pytest.approx(0.0, abs=2e-4)
    assert np.std(err) == pytest.approx(c / math.sqrt(6.0), rel=0.01)
    assert math.pi * edge_scale(c) / math.sqrt(3.0) == pytest.approx(math.hypot(c / math.sqrt(6.0), EDGE_NOISE_M))


def test_a_face_five_columns_wide_with_both_ends_seen_is_a_box_not_a_leg():
    """A 0.26 m face at 3 m on a 1 degree lattice (5 columns) is no 0.1 m leg (decoy 6259's small
    box read as a leg while class edges were a cell plus 2 cm soft)."""
    g = _g(0.26, 0.4)
    g.update(cell_az=3.0 * math.radians(1.0), ends_seen=True)
    p = _p(g)
    assert p["box"] > 0.9 and p["leg"] < 0.05
    # and a leg of two columns stays a leg
    leg = _g(0.1, 0.7)
    leg.update(cell_az=3.0 * math.radians(1.0), ends_seen=True)
    assert _p(leg)["leg"] > 0.8


def _cast(segments, view, az_deg=(60.0, 150.0), az_step_deg=0.5):
    """Returns of a ring lattice (``view``'s rings, azimuth columns ``az_step_deg`` apart, sensor at
    the origin) from vertical rectangles ``(x0, y0, x1, y1, z_lo, z_hi)``: each beam's nearest hit."""
    els = np.arange(view["elevation_min"], view["elevation_max"] + 1e-9, view["elevation_step"])
    pts = []
    for a in np.radians(np.arange(az_deg[0], az_deg[1], az_step_deg)):
        d = np.array([math.cos(a), math.sin(a)])
        for e in els:
            best = None
            for x0, y0, x1, y1, z_lo, z_hi in segments:
                p, q = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
                den = d[0] * q[1] - d[1] * q[0]
                if abs(den) < 1e-12:
                    continue
                rho = (p[0] * q[1] - p[1] * q[0]) / den  # the beam's range to the rectangle's line
                t = (p[0] * d[1] - p[1] * d[0]) / den  # where along the rectangle it crosses
                z = rho * math.tan(e)
                if rho > 0 and 0.0 <= t <= 1.0 and z_lo <= z <= z_hi and (best is None or rho < best):
                    best = rho
            if best is not None:
                pts.append([best * d[0], best * d[1], best * math.tan(e)])
    return np.array(pts)


def test_past_a_seen_end_a_boxs_side_returns_and_a_panels_beams_go_through():
    """A face 0.6 m wide, 0.5 m tall, 3 m in front, seen from 2 m beyond its right end: a box's side runs
    back from that end and takes the beams just past it; past a wall panel's end they go on to the
    wall behind (or meet nothing).  Seen from in front, no side faces the beams."""
    from bayesdock.recognition import side_ratios, side_returns

    front = (-2.6, 3.0, -2.0, 3.0, -0.5, 0.0)
    side = (-2.0, 3.0, -2.0, 3.6, -0.5, 0.0)
    back_wall = (-6.0, 5.0, 4.0, 5.0, -1.0, 1.5)  # down to where the lowest beams meet it
    end, inner = np.array([-2.0, 3.0]), np.array([-2.05, 3.0])
    z_lo, z_hi = -0.5 - 0.05, 0.0 + 0.05  # the returns' span plus about half a ring
    box = polar(_cast([front, side, back_wall], VIEW))
    s, m, B = side_returns(end, inner, z_lo, z_hi, box, VIEW, 0.01)
    assert B > 5 and s >= 0.7 * B and m == 0
    panel = polar(_cast([front, back_wall], VIEW))
    s, m, B2 = side_returns(end, inner, z_lo, z_hi, panel, VIEW, 0.01)
    assert s == 0 and m >= 0.7 * B2 and B2 == pytest.approx(B)
    alone = polar(_cast([front], VIEW))
    assert side_returns(end, inner, z_lo, z_hi, alone, VIEW, 0.01)[:2] == (0, 0)
    # the face's other end: the side there faces away from the sensor
    assert side_returns(np.array([-2.6, 3.0]), np.array([-2.55, 3.0]), z_lo, z_hi, box, VIEW, 0.01) is None
    # something nearer in the wedge: its beams never reached the side, and do not count as missed
    post = (-1.45, 2.05, -1.35, 2.05, -1.0, 1.0)
    s2, m2, B3 = side_returns(end, inner, z_lo, z_hi, polar(_cast([front, side, back_wall, post], VIEW)), VIEW, 0.01)
    rb, ro = side_ratios((s2, m2, B3))
    assert B3 < B and rb > 100.0 * ro  # still a box's side, not a panel's missing one
    # the field of view ends just past the end: only the beams within it count, none past it
    a_end, a_back = math.atan2(3.0, -2.0), math.atan2(3.2, -2.0)  # the wedge's 0.2 m, to lower azimuths
    fov = dict(VIEW, full_turn=False, azimuth_min=a_end + 0.5 * (a_back - a_end), azimuth_max=math.radians(170.0))
    s3, m3, B4 = side_returns(end, inner, z_lo, z_hi, box, fov, 0.01)
    rb, ro = side_ratios((s3, m3, B4))
    assert B4 < B and rb > 100.0 * ro
    # a face seen from in front (past its end the side would meet the beams beyond 60 deg): not looked for
    ahead = (-0.3, 3.0, 0.3, 3.0, -0.5, 0.0)
    X = polar(_cast([ahead, (0.3, 3.0, 0.3, 3.6, -0.5, 0.0)], VIEW))
    assert side_returns(np.array([0.3, 3.0]), np.array([0.25, 3.0]), z_lo, z_hi, X, VIEW, 0.01) is None


def test_a_shallow_targets_side_is_looked_for_only_as_deep_as_the_target_allows():
    """A target 0.12 m deep: past its face's seen end the side ends after 0.12 m, and the beams past
    that go on to the wall behind.  Looked for over the generic 0.2 m, the side reads as partly gone
    through (evidence against a box); over the target's smallest side less its tolerance (0.02 m,
    so the 5 cm floor) it is a side."""
    from bayesdock.recognition import SIDE_DEPTH_M, SIDE_MIN_DEPTH_M, side_depth, side_ratios, side_returns
    from bayesdock.target import Target

    front = (-2.6, 3.0, -2.0, 3.0, -0.5, 0.0)
    side = (-2.0, 3.0, -2.0, 3.12, -0.5, 0.0)
    back_wall = (-6.0, 5.0, 4.0, 5.0, -1.0, 1.5)
    end, inner = np.array([-2.0, 3.0]), np.array([-2.05, 3.0])
    pol = polar(_cast([front, side, back_wall], VIEW))
    sides = Target(size=(0.6, 0.12, 0.5)).box_sides
    assert side_depth() == SIDE_DEPTH_M and side_depth(sides) == SIDE_MIN_DEPTH_M
    assert side_depth((0.15, 1.2)) == pytest.approx(0.15)
    generic = side_returns(end, inner, -0.55, 0.05, pol, VIEW, 0.01)
    shallow = side_returns(end, inner, -0.55, 0.05, pol, VIEW, 0.01, side_depth(sides))
    assert generic[1] > 0.2 * (generic[0] + generic[1])  # beams past the 0.12 m went through
    rb_generic = side_ratios(generic)[0]
    assert rb_generic < 1.0  # against a box (next to a clustering error's reading)
    assert shallow[1] == 0 and shallow[0] >= 0.7 * shallow[2]
    rb, ro = side_ratios(shallow)
    assert rb > 1.0 and rb > 5.0 * rb_generic and rb > 10.0 * ro


def test_the_side_share_ratio_is_the_ratio_of_the_two_binomial_marginals():
    from internals import _share_ratio
    from scipy.integrate import quad
    from scipy.stats import binom

    for k, n, lo, hi in ((0, 12, 0.1, 1.0), (9, 12, 0.1, 1.0), (0, 12, 0.0, 0.2), (5, 30, 0.0, 0.2), (0, 0, 0.1, 1.0)):
        num = quad(lambda q: binom.pmf(k, n, q), lo, hi)[0] / (hi - lo)
        den = quad(lambda q: binom.pmf(k, n, q), 0.0, 1.0)[0]
        assert _share_ratio(k, n, lo, hi) == pytest.approx(num / den, rel=1e-6), (k, n, lo, hi)


def test_a_panel_with_no_side_past_its_seen_end_is_a_wall_and_a_face_with_one_is_a_box():
    """Decoy 6239: a 0.92 x 0.68 m wall panel, both ends seen, read as a box face.  Past the end
    where a box's side would face the beams (33 of them), nothing returned; a box's face there
    ends at its side (decoy 6247: 505 returns of 587 beams)."""
    g = _g(0.92, 0.68, r=3.97)
    g.update(ends_seen=True)
    assert _p(g)["box"] > 0.5  # the face alone: the box range holds it
    assert _p(dict(g, side=[(0, 0, 33.0), None]))["wall"] > 0.8
    assert _p(dict(g, side=[(0, 25, 33.0), None]))["wall"] > 0.99  # its beams went on to a wall behind
    assert _p(dict(g, side=[(28, 0, 33.0), None]))["box"] > 0.99
    # one beam's worth says little either way
    p0, p1 = _p(g)["box"], _p(dict(g, side=[(0, 0, 1.0), None]))["box"]
    assert 0.5 * p0 < p1 < p0


def test_a_faces_centre_errs_by_half_its_two_ends_errors():
    """The centre of a seen extent (the middle of first and last return, each end moved by the
    range noise along the face, sd EDGE_NOISE_M / sqrt 2 per end as edge_scale has it) errs by
    sqrt(c^2 / 24 + EDGE_NOISE_M^2 / 4): the sd interpret gives a patch face's centre along it."""
    from bayesdock.geometry import EDGE_NOISE_M

    rng = np.random.default_rng(6)
    c = 0.05
    W = rng.uniform(0.3, 1.0, 200_000)
    off = rng.uniform(0.0, c, W.size)
    first = off + rng.normal(0.0, EDGE_NOISE_M / math.sqrt(2.0), W.size)
    last = off + np.floor((W - off) / c) * c + rng.normal(0.0, EDGE_NOISE_M / math.sqrt(2.0), W.size)
    err = 0.5 * (first - 0.5 * c + last + 0.5 * c) - 0.5 * W
    assert np.mean(err) == pytest.approx(0.0, abs=2e-4)
    assert np.std(err) == pytest.approx(math.sqrt(c**2 / 24.0 + EDGE_NOISE_M**2 / 4.0), rel=0.01)
    # the extent from the same ends: edge_scale's sd
    ext = (last + 0.5 * c) - (first - 0.5 * c) - W
    assert np.std(ext) == pytest.approx(math.hypot(c / math.sqrt(6.0), EDGE_NOISE_M), rel=0.01)


def test_a_surface_cut_into_a_piece_and_the_strip_above_it_is_read_as_one():
    """Decoy 6236: EM cut a wall into a 0.22 m wide piece from the floor and a strip above it, past
    the top channel; the piece alone has a seen top at box height, which is only the cut."""
    from bayesdock.geometry import stack_vertically

    r = 2.23
    lower, upper = _g(0.22, 1.03, r=r), _g(0.49, 0.16, r=r, z_bottom=0.53, top_seen=False)
    beside = _g(0.3, 0.5, r=r, z_bottom=0.53)  # coplanar, above, but beside the piece: not its continuation
    ahead = _g(0.22, 0.4, r=r, z_bottom=0.53)  # over the piece, but 0.3 m in front of its plane
    for g, (lo, hi) in zip((lower, upper, beside, ahead), ((0.0, 0.22), (-0.1, 0.39), (1.0, 1.3), (0.0, 0.22)),
                           strict=True):
        g["ends"] = [[lo, r], [hi, r]]
        g["top_interval"] = [g["z_top"], g["z_top"] + 0.1 if g["top_seen"] else math.inf]
        g["bottom_interval"] = [g["z_bottom"] - 0.1, g["z_bottom"]]
    comps = [{"mean": [0.5 * (lo + hi), r + off, 0.0], "yaw": 0.0}
             for (lo, hi), off in (((0.0, 0.22), 0.0), ((-0.1, 0.39), 0.0), ((1.0, 1.3), 0.0), ((0.0, 0.22), -0.3))]
    assert _p(lower)["box"] > 0.5  # alone: a box face
    gs = [dict(g) for g in (lower, upper, beside, ahead)]
    stack_vertically(comps, gs)
    for g in gs[:2]:
        assert g["stack"] == [0, 1] and g["top_seen"] is False
        assert g["z_bottom"] == pytest.approx(-0.5) and g["z_top"] == pytest.approx(0.69)
        assert g["height"] == pytest.approx(1.19) and g["bottom_gap"] == pytest.approx(0.0)
        assert g["top_interval"] == upper["top_interval"] and g["bottom_interval"] == lower["bottom_interval"]
    assert "stack" not in gs[2] and "stack" not in gs[3] and gs[2] == beside and gs[3] == ahead
    assert _p(gs[0])["wall"] > _p(gs[0])["box"]  # the piece is the foot of a surface rising out of view
