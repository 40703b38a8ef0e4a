"""The docking target specification: parsing, the size rule, the planner's use of it, the command line."""

import json
import math

import numpy as np
import pytest

from bayesdock.cli import main
from bayesdock.dock import plan
from bayesdock.errors import InputError
from bayesdock.priors import PatchPriors, load_priors
from bayesdock.target import (
    MIN_PROBABILITY,
    TOLERANCE,
    Target,
    load_target,
    parse_size,
    size_consistency,
    target_from_toml,
)


def test_parse_size_takes_three_positive_numbers():
    assert parse_size("0.6,0.4,0.5") == (0.6, 0.4, 0.5)
    assert parse_size(" 1 , 2 ,3 ") == (1.0, 2.0, 3.0)
    for bad in ("0.6,0.4", "a,b,c", "0.6,-0.4,0.5", "0.6,0,0.5", "1,2,inf", "1,2,3,4", ""):
        with pytest.raises(InputError, match="--target-size"):
            parse_size(bad)


def test_target_validates_its_fields():
    assert Target().size is None and Target().tolerance == TOLERANCE and Target().min_probability == MIN_PROBABILITY
    assert Target(size=[0.6, 0.4, 0.5]).size == (0.6, 0.4, 0.5)
    assert Target(size="0.6,0.4,0.5").size == (0.6, 0.4, 0.5)
    with pytest.raises(InputError, match="kind"):
        Target(kind="door")
    with pytest.raises(InputError, match="--target box"):
        Target(kind="wall", size=(1, 1, 1))
    with pytest.raises(InputError, match="min_probability"):
        Target(min_probability=1.5)
    with pytest.raises(InputError, match="tolerance"):
        Target(tolerance=-0.1)
    t = Target().with_(size=(0.6, 0.4, 0.5), tolerance=None)
    assert t.size == (0.6, 0.4, 0.5) and t.tolerance == TOLERANCE
    assert "0.6 x 0.4 x 0.5" in t.rule and "any box" in Target().rule


def test_target_table_in_the_priors_file(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('k_poisson = 3.0\n[target]\nsize = [0.6, 0.4, 0.5]\ntolerance = 0.05\nmin_probability = 0.7\n')
    t = load_target(p)
    assert t == Target(size=(0.6, 0.4, 0.5), tolerance=0.05, min_probability=0.7)
    assert load_priors(p, PatchPriors).k_poisson == 3.0  # the [target] table is not a prior
    q = tmp_path / "q.toml"
    q.write_text('[priors]\nk_poisson = 3.0\n')
    assert load_target(q) is None
    with pytest.raises(InputError, match="unknown key"):
        target_from_toml({"target": {"size": [1, 1, 1], "colour": "red"}}, "x.toml")
    with pytest.raises(InputError, match="x.toml"):
        target_from_toml({"target": {"size": [1, 1]}}, "x.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[target\n")
    with pytest.raises(InputError, match="bad.toml"):
        load_target(bad)


def _face(width, height=0.5, *, complete=True, top=True, yaw=0.0, center=(0.0, 2.0, -0.2)):
    n = (-math.sin(yaw), math.cos(yaw))
    n = n if n[0] * -center[0] + n[1] * -center[1] >= 0 else (-n[0], -n[1])
    return {"center": list(center), "yaw": yaw, "normal": [n[0], n[1], 0.0], "width": width, "height": height,
            "width_complete": complete, "top_seen": top, "n_points": 100, "components": [0]}


def _box(*faces, p=0.9, center=(0.0, 2.2, -0.2)):
    return {"kind": "box", "center": list(center), "yaw": faces[0]["yaw"], "probability": p, "components": [0],
            "faces": list(faces), "extent": [f["width"] for f in faces] + [max(f["height"] for f in faces)]}


def test_size_consistency_reads_seen_widths_as_lower_bounds():
    t = Target(size=(0.6, 0.4, 0.5), tolerance=0.05)
    assert size_consistency(_box(_face(0.6)), t)["front_faces"] == [0]
    d_only = size_consistency(_box(_face(0.4)), t)
    assert d_only["consistent"] and d_only["front_faces"] == []
    wrong = size_consistency(_box(_face(0.9)), t)
    assert not wrong["consistent"] and "fits neither" in wrong["why"]
    # a face seen in part may be narrower than its side, not wider
    assert size_consistency(_box(_face(0.3, complete=False)), t)["consistent"]
    assert not size_consistency(_box(_face(0.3, complete=True)), t)["consistent"]
    # the height: exact where the top is seen, a lower bound where it is not
    assert not size_consistency(_box(_face(0.6, height=0.3, top=True)), t)["consistent"]
    assert size_consistency(_box(_face(0.6, height=0.3, top=False)), t)["consistent"]
    assert not size_consistency(_box(_face(0.6, height=0.8, top=False)), t)["consistent"]
    # two faces: W and D in either order
    two = _box(_face(0.4), _face(0.6, yaw=math.pi / 2, center=(0.3, 2.2, -0.2)))
    assert size_consistency(two, t)["front_faces"] == [1]
    assert not size_consistency(_box(_face(0.6), _face(0.6, yaw=math.pi / 2)), t)["consistent"]


def test_planner_docks_at_the_w_face_and_refuses_a_decoy():
    w_face = _face(0.6, yaw=math.pi / 2, center=(0.3, 2.2, -0.2))
    target = _box(_face(0.4), w_face, p=0.8)
    decoy = _box(_face(0.9), p=0.95, center=(-1.5, 2.0, -0.2))
    objs = [decoy, target]
    d = plan(objs, target=Target(size=(0.6, 0.4, 0.5)))
    assert d["found"] and d["object"] == 1
    assert d["face"]["width"] == pytest.approx(0.6)
    assert "0.6 x 0.4 x 0.5" in d["rule"]
    assert objs[0]["target"]["consistent"] is False and objs[1]["target"]["consistent"] is True
    # without a size the more probable box (the decoy) is docked at
    d = plan([_box(_face(0.9), p=0.95, center=(-1.5, 2.0, -0.2)), _box(_face(0.4), p=0.8)], target="box")
    assert d["found"] and d["object"] == 0 and "any box" in d["rule"]
    # only a decoy: refused, and the refusal names the rule and why
    r = plan([_box(_face(0.9), p=0.95)], target=Target(size=(0.6, 0.4, 0.5)))
    assert not r["found"] and "consistent with the target" in r["reason"] and "fits neither" in r["reason"]
    # the front not seen: refused with that reason
    r = plan([_box(_face(0.4), p=0.95)], target=Target(size=(0.6, 0.4, 0.5)))
    assert not r["found"] and "front face" in r["reason"]


def test_min_probability_is_the_refusal_threshold():
    objs = [_box(_face(0.6), p=0.6)]
    assert plan(objs, target=Target())["found"]
    r = plan(objs, target=Target(min_probability=0.7))
    assert not r["found"] and "--min-probability" in r["reason"] and r["probability"] == pytest.approx(0.6)
    assert not plan(objs, min_probability=0.9)["found"]


@pytest.mark.parametrize("args,msg", [
    (["--target-size", "1,2"], "--target-size"),
    (["--target-size", "0.5,0.4,0.5", "--target", "wall"], "--target box"),
    (["--min-probability", "1.5"], "--min-probability"),
    (["--target-tolerance", "-1"], "--target-tolerance"),
])
def test_cli_rejects_a_bad_target_with_one_line(tmp_path, capsys, args, msg):
    scan = tmp_path / "s.npz"
    np.savez(scan, points=np.random.default_rng(0).normal(size=(50, 3)))
    out = tmp_path / "r.json"
    rc = main(["fit", str(scan), "--method", "em", "--out", str(out), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and msg in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_fit_with_a_target_size_docks_at_the_right_box_only(tmp_path, capsys):
    """box-wall: one 0.5 x 0.4 x 0.5 box; its size docks, a decoy size is refused (exit 0, found false)."""
    scan = tmp_path / "s.npz"
    assert main(["simulate", "--scene", "box-wall", "--out", str(scan)]) == 0
    ok, bad = tmp_path / "ok.json", tmp_path / "bad.json"
    assert main(["fit", str(scan), "--method", "em", "--target-size", "0.5,0.4,0.5", "--out", str(ok)]) == 0
    assert main(["fit", str(scan), "--method", "em", "--target-size", "0.9,0.9,0.9", "--out", str(bad)]) == 0
    capsys.readouterr()
    r_ok, r_bad = json.loads(ok.read_text()), json.loads(bad.read_text())
    assert r_ok["dock"]["found"] and r_ok["dock"]["target_spec"]["size"] == [0.5, 0.4, 0.5]
    box = r_ok["objects"][r_ok["dock"]["object"]]
    assert box["kind"] == "box" and box["target"]["consistent"]
    assert not r_bad["dock"]["found"] and "0.9 x 0.9 x 0.9" in r_bad["dock"]["reason"]
    # the same with the [target] table of a priors file
    pri = tmp_path / "p.toml"
    pri.write_text("[target]\nsize = [0.9, 0.9, 0.9]\n")
    again = tmp_path / "again.json"
    assert main(["fit", str(scan), "--method", "em", "--priors", str(pri), "--out", str(again)]) == 0
    assert not json.loads(again.read_text())["dock"]["found"]
    # the command line's size wins over the file's
    assert main(["fit", str(scan), "--method", "em", "--priors", str(pri), "--target-size", "0.5,0.4,0.5",
                 "--out", str(again)]) == 0
    assert json.loads(again.read_text())["dock"]["found"]


def test_faces_seen_in_part_take_the_likelier_sides():
    """Both W-D readings fit two faces seen in part; the one whose widths match the sides wins."""
    t = Target(size=(0.6, 0.86, 0.5), tolerance=0.1)
    d_face = _face(0.41, complete=False)
    w_face = _face(0.6, complete=False, yaw=math.pi / 2, center=(0.3, 2.2, -0.2))
    # 0.41 fits under either side and 0.6 under either: the 0.6 face is the W one
    assert size_consistency(_box(d_face, w_face), t)["front_faces"] == [1]
    assert size_consistency(_box(w_face, d_face), t)["front_faces"] == [0]
    # seen whole the widths settle it the same way
    assert size_consistency(_box(_face(0.83), _face(0.62, yaw=math.pi / 2)), t)["front_faces"] == [1]


def test_a_front_seen_in_part_is_docked_at_its_middle():
    """One end of the W face lost to an occluder: the goal is W/2 from the end that was seen."""
    from bayesdock.dock import anchored_face

    f = dict(_face(0.35, complete=False), end_status=["seen", "hidden"], cell_along=0.02)
    a = anchored_face(f, 0.6)
    assert a["anchored"] == "-" and a["seen_width"] == pytest.approx(0.35) and a["width"] == pytest.approx(0.6)
    # the seen end (-x) stays where it was; the centre moves +x by (0.6 - 0.35) / 2
    assert a["center"][0] == pytest.approx(0.125) and a["center"][1] == pytest.approx(2.0)
    b = anchored_face(dict(f, end_status=["hidden", "seen"]), 0.6)
    assert b["anchored"] == "+" and b["center"][0] == pytest.approx(-0.125)
    # neither end seen, or both: nothing to anchor to
    assert anchored_face(dict(f, end_status=["hidden", "hidden"]), 0.6) is not None
    assert "anchored" not in anchored_face(dict(f, end_status=["hidden", "hidden"]), 0.6)
    assert "anchored" not in anchored_face(dict(f, end_status=["seen", "seen"]), 0.6)
    # seen as wide as W: unchanged
    assert "anchored" not in anchored_face(dict(f, width=0.59), 0.6)
    # an end at a corner with the box's other face was seen, though the beams past it met that face
    side = _face(0.4, yaw=math.pi / 2, center=(-0.175, 2.2, -0.2))  # its near end at (-0.175, 2.0)
    c = anchored_face(dict(f, end_status=["hidden", "hidden"]), 0.6, [side])
    assert c["anchored"] == "-" and c["center"][0] == pytest.approx(0.125)


def test_planner_goal_is_in_front_of_the_whole_front_face():
    f = dict(_face(0.35, complete=False), end_status=["seen", "hidden"], cell_along=0.02)
    # D 0.2 m: the 0.35 m face can only be a part of the 0.6 m front (with D 0.4 m it would be the
    # side seen nearly whole, the likelier reading: test_one_face_is_read_as_the_likelier_side)
    d = plan([_box(f, p=0.9)], target=Target(size=(0.6, 0.2, 0.5)), standoff=0.5)
    assert d["found"] and d["face"]["anchored"] == "-" and d["face"]["seen_width"] == pytest.approx(0.35)
    assert d["face"]["center"][0] == pytest.approx(0.125)
    # the goal stands on the face's normal through its middle
    assert d["goal"]["x"] == pytest.approx(0.125, abs=1e-6)


def test_one_face_is_read_as_the_likelier_side():
    """A single face that fits both W (as a part) and D (seen whole) is the side it likelier is
    (its width's likelihood under each reading times the prior W / (W + D) that the seen face is the front).

    Decoy 6239: the target is 1.09 x 0.73 m and only its 0.74 m D face shows; read as a part of
    the front, the planner anchored a goal 1.09 m wide on it and docked at the side.
    """
    t = Target(size=(1.087, 0.729, 0.5))
    side = size_consistency(_box(_face(0.74, complete=False)), t)
    assert side["consistent"] and side["front_faces"] == [] and "D better than W" in side["why"]
    assert not plan([_box(dict(_face(0.74, complete=False), end_status=["seen", "hidden"]))], target=t)["found"]
    # seen in part, narrower than both: U[0, S] times the prior S / (W + D) is alike for either
    # side, and the part is the front (the planner then anchors it to W from its seen end)
    assert size_consistency(_box(_face(0.3, complete=False)), t)["front_faces"] == [0]
    # W and D within the tolerance of each other: either side is a W-wide face to dock at
    near = Target(size=(0.60, 0.55, 0.5))
    assert size_consistency(_box(_face(0.55)), near)["front_faces"] == [0]
    assert size_consistency(_box(_face(0.95, complete=False)), t)["front_faces"] == [0]
    # the face seen whole at W's width is the front
    assert size_consistency(_box(_face(1.08)), t)["front_faces"] == [0]


def test_with_a_size_the_planner_takes_the_box_likeliest_the_target():
    """Decoy 6243: a box seen in part whose sides fit only as lower bounds (p 0.995) beat the target
    seen whole at its size (p 0.931); ranked by p(box) times the size's likelihood, the target wins."""
    t = Target(size=(0.588, 0.974, 0.626))
    target = _box(dict(_face(0.58, height=0.63, top=False)), p=0.931)
    other = _box(_face(0.77, height=0.51, complete=False, top=False, center=(1.5, 2.0, -0.2)),
                 _face(0.27, height=0.51, complete=False, top=False, yaw=math.pi / 2, center=(1.9, 2.2, -0.2)),
                 p=0.995, center=(1.6, 2.2, -0.2))
    for objs in ([other, target], [target, other]):
        d = plan(objs, target=t)
        assert d["found"] and objs[d["object"]] is target
        assert all("log_likelihood" in o["target"] for o in objs)
    # without a size the most probable box is still the one
    assert plan([other, target])["object"] == 0


def test_a_height_between_the_rings_is_read_as_an_interval():
    """A seen top is known only to lie between the highest ring that hit the face and the next
    ring up; a box taller than its highest return by most of a ring spacing still fits its size
    (shifted 6016: 0.41 m seen top, 0.27 m ring spacing, a 1.07 m box), one shorter does not."""
    from internals import _height_log_likelihood

    from bayesdock.target import height_interval

    t = Target(size=(0.27, 0.26, 1.07), tolerance=0.1)
    f = _face(0.27, height=0.81)
    f.update(top_interval=[0.41, 0.68], bottom_interval=[-0.45, -0.40])
    assert height_interval(_box(f)) == pytest.approx((0.81, 1.13))
    assert size_consistency(_box(f), t)["consistent"]
    short = Target(size=(0.27, 0.26, 0.6), tolerance=0.1)
    why = size_consistency(_box(f), short)
    assert not why["consistent"] and "0.81-1.13 m" in why["why"]
    tall = Target(size=(0.27, 0.26, 1.3), tolerance=0.1)
    assert not size_consistency(_box(f), tall)["consistent"]
    # unbounded above (the next ring out of view): only a lower bound, any taller box fits
    f_open = dict(f, top_interval=[0.41, None])
    assert height_interval(_box(f_open)) == pytest.approx((0.81, None))
    assert size_consistency(_box(f_open), tall)["consistent"]
    # faces of one box share its top: their intervals intersect
    g = dict(_face(0.26, height=0.8, yaw=math.pi / 2), top_interval=[0.45, 0.60], bottom_interval=[-0.5, -0.40])
    assert height_interval(_box(f, g)) == pytest.approx((0.85, 1.05))
    # the likelihood is a density of the reading: a narrow cell tends to N(H, sd); a cell holding H
    # is likelier than one beside it
    sd = 0.05
    narrow = _height_log_likelihood((0.9995, 1.0005), 1.0, sd)
    assert narrow == pytest.approx(-math.log(sd * math.sqrt(2 * math.pi)), abs=1e-3)
    assert _height_log_likelihood((0.9, 1.2), 1.07, sd) > _height_log_likelihood((0.5, 0.8), 1.07, sd)
    # it integrates to one over where a cell of fixed width falls (the reading's offset)
    from scipy.integrate import quad

    w = 0.27
    assert quad(lambda lo: math.exp(_height_log_likelihood((lo, lo + w), 1.07, sd)), -1.0, 3.0,
                points=[0.8, 1.07])[0] == pytest.approx(1.0, abs=1e-6)
