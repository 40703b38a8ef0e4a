"""PLY, LAS/LAZ and ROS bag (PointCloud2) readers of :mod:`bayesdock.io` (through ``bayesdock.scan``).

Every test writes its own small files: PLY bytes by hand, LAS/LAZ with laspy,
bags with rosbags' writers.  Round trips check the coordinates; the hostile
cases check that every problem is an :class:`InputError` with a one-line
message naming the file, also through the command line (exit 2, one line on
stderr, no output file).
"""

from __future__ import annotations

import struct
import sys

import numpy as np
import pytest

from bayesdock.cli import main
from bayesdock.errors import InputError
from bayesdock.scan import ScanWarning, decode_pointcloud2, load_scan

laspy = pytest.importorskip("laspy")
rosbags = pytest.importorskip("rosbags")

from bags import ROS1, ROS2, pc2_msg, string_msg, write_bag  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402


def cloud(n=40, seed=0):
    """A small non-degenerate cloud (metres)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-1, 2, n)])


def write(path, data):
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


# --------------------------------------------------------------------------
# PLY, written by hand
# --------------------------------------------------------------------------

_NP = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
       "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2",
       "uint16": "u2", "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8"}


def ply_bytes(pts, fmt="binary_little_endian", xyz_type="float", extra=True, faces=True,
              before=False, count=None, props=None):
    """A PLY file: vertex x y z (+ normals, colour), optionally faces and an element before."""
    n = len(pts)
    order = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}[fmt]
    props = props or (["x", "y", "z"] + (["nx", "red"] if extra else []))
    types = {"x": xyz_type, "y": xyz_type, "z": xyz_type, "nx": "float", "red": "uchar"}
    head = ["ply", f"format {fmt} 1.0", "comment made by hand"]
    if before:
        head += ["element camera 1", "property float view_px", "property list uchar int ids"]
    head += [f"element vertex {n if count is None else count}"]
    head += [f"property {types[p]} {p}" for p in props]
    if faces:
        head += ["element face 2", "property list uchar int vertex_indices"]
    head += ["end_header"]
    out = ("\n".join(head) + "\n").encode()
    vals = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "nx": np.zeros(n),
            "red": np.full(n, 200)}
    if order is None:
        body = ""
        if before:
            body += "1.5 3 0 1 2\n"
        for i in range(n):
            body += " ".join(repr(float(vals[p][i])) if _NP[types[p]][0] == "f"
                             else str(int(vals[p][i])) for p in props) + "\n"
        if faces:
            body += "3 0 1 2\n3 1 2 3\n"
        return out + body.encode()
    body = b""
    if before:
        body += struct.pack(order + "fB3i", 1.5, 3, 0, 1, 2)
    dt = np.dtype([(p, order + _NP[types[p]]) for p in props])
    rec = np.zeros(n, dtype=dt)
    for p in props:
        rec[p] = vals[p]
    body += rec.tobytes()
    if faces:
        body += struct.pack(order + "B3iB3i", 3, 0, 1, 2, 3, 1, 2, 3)
    return out + body


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("xyz_type", ["float", "double", "int", "short", "uchar", "float64"])
def test_ply_round_trip(tmp_path, fmt, xyz_type):
    pts = cloud(30)
    if _NP[xyz_type][0] in "iu":
        pts = np.round(pts + (10 if _NP[xyz_type][0] == "u" else 0))
    path = write(tmp_path / "c.ply", ply_bytes(pts, fmt, xyz_type, before=True))
    scan = load_scan(path)
    tol = 1e-6 if xyz_type in ("float", "float32") else 0.0
    np.testing.assert_allclose(scan.points, pts, rtol=tol, atol=tol)
    assert scan.meta["format"] == "ply"
    assert scan.meta["encoding"] == fmt
    assert scan.meta["elements"] == {"camera": 1, "vertex": 30, "face": 2}
    assert scan.meta["fields"] == ["x", "y", "z", "nx", "red"]


def test_ply_vertex_with_list_property_and_order(tmp_path):
    """Properties in any order; a list inside the vertex element is skipped."""
    pts = cloud(12)
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 12\nproperty float z\n"
            "property list uchar float extra\nproperty double X\nproperty float y\nend_header\n")
    body = b"".join(struct.pack("<fB2fdf", p[2], 2, 9.0, 9.0, p[0], p[1]) for p in pts)
    scan = load_scan(write(tmp_path / "l.ply", head.encode() + body))
    np.testing.assert_allclose(scan.points, pts, rtol=1e-6)
    text = ("ply\nformat ascii 1.0\nelement vertex 12\nproperty float z\n"
            "property list uchar float extra\nproperty double x\nproperty float y\nend_header\n")
    text += "".join(f"{p[2]} 2 9 9 {p[0]} {p[1]}\n" for p in pts)
    np.testing.assert_allclose(load_scan(write(tmp_path / "a.ply", text)).points, pts)


def test_ply_crlf_header(tmp_path):
    pts = cloud(10)
    data = ply_bytes(pts, "ascii", faces=False).replace(b"\n", b"\r\n")
    np.testing.assert_allclose(load_scan(write(tmp_path / "crlf.ply", data)).points, pts)


def _ply_header(n, extra=""):
    return (f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
            f"property float x\nproperty float y\nproperty float z\n{extra}end_header\n").encode()


# --------------------------------------------------------------------------
# LAS / LAZ, written with laspy
# --------------------------------------------------------------------------


def las_file(path, pts, version="1.2", point_format=3):
    hdr = laspy.LasHeader(point_format=point_format, version=version)
    hdr.scales = np.array([0.001, 0.001, 0.001])
    hdr.offsets = np.array([100.0, -50.0, 0.0])
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.intensity = np.arange(len(pts)) % 100
    las.write(path)
    return path


@pytest.mark.parametrize("ext", [".las", ".laz"])
@pytest.mark.parametrize("version,pf", [("1.2", 3), ("1.4", 6)])
def test_las_round_trip(tmp_path, ext, version, pf):
    pts = cloud(50)
    scan = load_scan(las_file(tmp_path / f"c{ext}", pts, version, pf))
    np.testing.assert_allclose(scan.points, pts, atol=0.0006)
    assert scan.meta["format"] == ext[1:]
    assert scan.meta["compressed"] is (ext == ".laz")
    assert scan.meta["original_count"] == 50
    assert "intensity" in scan.meta["fields"]


def _hide_module(monkeypatch, name):
    for mod in list(sys.modules):
        if mod == name or mod.startswith(name + "."):
            monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError


def test_las_missing_extra(tmp_path, monkeypatch):
    path = las_file(tmp_path / "c.las", cloud(20))
    _hide_module(monkeypatch, "laspy")
    with pytest.raises(InputError) as info:
        load_scan(path)
    assert str(info.value) == (f"{path}: reading .las needs the 'las' extra: "
                               "pip install 'bayesdock[las]'")


def test_laz_missing_lazrs(tmp_path, monkeypatch):
    path = las_file(tmp_path / "c.laz", cloud(20))
    monkeypatch.setattr(laspy.LazBackend, "detect_available", staticmethod(lambda: ()))
    with pytest.raises(InputError, match=r"reading \.laz needs the 'las' extra: pip install"):
        load_scan(path)


# --------------------------------------------------------------------------
# ROS bags, written with rosbags
# --------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["ros1", "ros2", "ros2-mcap", "ros2-db3-file"])
def test_bag_round_trip_topic_and_index(tmp_path, kind):
    ros1 = kind == "ros1"
    store = ROS1 if ros1 else ROS2
    clouds = [cloud(24, seed=s) for s in range(3)]
    topics = {"/lidar/points": [pc2_msg(store, c, ros1=ros1) for c in clouds],
              "/chatter": [string_msg(store)]}
    if ros1:
        path = write_bag(tmp_path / "scan.bag", topics, "ros1")
    elif kind == "ros2-mcap":
        path = write_bag(tmp_path / "bag2", topics, plugin=StoragePlugin.MCAP)
    else:
        path = write_bag(tmp_path / "bag2", topics)
        if kind == "ros2-db3-file":
            path = path / "bag2.db3"
    scan = load_scan(path)
    np.testing.assert_allclose(scan.points, clouds[0], rtol=1e-6)
    assert scan.meta["topic"] == "/lidar/points" and scan.meta["n_messages"] == 3
    assert scan.meta["frame_id"] == "lidar"
    assert scan.meta["bag"] == ("ros1" if ros1 else "ros2")
    np.testing.assert_allclose(load_scan(path, index=2).points, clouds[2], rtol=1e-6)
    np.testing.assert_allclose(load_scan(path, topic="/lidar/points", index=-2).points,
                               clouds[1], rtol=1e-6)


@pytest.mark.parametrize("dtype,bigendian", [("<f8", False), ("<f4", True), ("<f8", True),
                                             ("<i2", False), ("<u2", True), ("<i4", False)])
def test_bag_layouts(tmp_path, dtype, bigendian):
    """Datatypes, byte order, padded points and rows, organized clouds."""
    pts = np.round(cloud(24) * 10) + 50 if dtype[1] in "iu" else cloud(24)
    msg = pc2_msg(ROS2, pts, dtype=dtype, bigendian=bigendian, height=2,
                  offsets=[8, 0, 16], point_step=32, pad_rows=5)
    path = write_bag(tmp_path / "b", {"/p": [msg]})
    scan = load_scan(path)
    np.testing.assert_allclose(scan.points, pts, rtol=1e-6)
    assert scan.meta["organized"] and scan.meta["height"] == 2


def test_bag_nan_points_dropped(tmp_path):
    pts = cloud(30)
    pts[[3, 7, 8]] = np.nan
    path = write_bag(tmp_path / "b", {"/p": [pc2_msg(ROS2, pts, height=3)]})
    with pytest.warns(ScanWarning, match="dropped 3 of 30"):
        scan = load_scan(path)
    np.testing.assert_allclose(scan.points, pts[np.isfinite(pts).all(axis=1)], rtol=1e-6)


def test_decode_pointcloud2_direct():
    pts = cloud(6)
    raw = np.zeros((2, 3, 20), dtype=np.uint8)  # 2 rows x 3 points, point_step 20
    rec = np.zeros((2, 3), dtype=[("pad", "u1", 4), ("z", ">f4"), ("y", ">f4"), ("x", ">f4"),
                                  ("i", "u1", 4)])
    rec["x"], rec["y"], rec["z"] = (pts[:, k].reshape(2, 3) for k in range(3))
    raw[:] = rec.view(np.uint8).reshape(2, 3, 20)
    out = decode_pointcloud2(height=2, width=3, point_step=20, row_step=60, is_bigendian=True,
                             fields=[("x", 12, 7, 1), ("y", 8, 7, 1), ("z", 4, 7, 1)],
                             data=raw.tobytes())
    np.testing.assert_allclose(out, pts, rtol=1e-6)


def test_bag_missing_extra(tmp_path, monkeypatch):
    path = write_bag(tmp_path / "b.bag", {"/p": [pc2_msg(ROS1, cloud(), ros1=True)]}, "ros1")
    _hide_module(monkeypatch, "rosbags")
    with pytest.raises(InputError) as info:
        load_scan(path)
    assert str(info.value) == (f"{path}: reading a ROS bag needs the 'ros' extra: "
                               "pip install 'bayesdock[ros]'")


def test_topic_and_index_refused_elsewhere(tmp_path):
    path = write(tmp_path / "c.ply", ply_bytes(cloud()))
    with pytest.raises(InputError, match="message index"):
        load_scan(path, index=1)
    with pytest.raises(InputError, match="topic"):
        load_scan(path, topic="/p")
    with pytest.raises(InputError, match="must be an integer"):
        load_scan(path, index=1.5)


# --------------------------------------------------------------------------
# hostile input: one table, through load_scan and through the CLI
# --------------------------------------------------------------------------


def _truncate(path, keep):
    data = path.read_bytes()
    path.write_bytes(data[:keep] if keep > 0 else data[:len(data) + keep])
    return path


def _las_with_count(d, count):
    path = las_file(d / "count.las", cloud(30))
    data = bytearray(path.read_bytes())
    data[107:111] = struct.pack("<I", count)  # LAS 1.2 legacy point count
    path.write_bytes(bytes(data))
    return path


def _bag_two_clouds(d):
    return write_bag(d / "two", {"/a": [pc2_msg(ROS2, cloud())], "/b": [pc2_msg(ROS2, cloud())]})


def _bag_truncated(d):
    path = write_bag(d / "t.bag", {"/p": [pc2_msg(ROS1, cloud(400), ros1=True)]}, "ros1")
    return _truncate(path, -3000)


PLY_OK = ply_bytes(cloud(20), faces=False)

HOSTILE = {
    # --- PLY
    "ply_no_magic": (lambda d: write(d / "m.ply", b"plx\nformat ascii 1.0\n"), "not a PLY file"),
    "ply_no_end_header": (lambda d: write(d / "e.ply", _ply_header(3)[:-11]),
                          "no end_header"),
    "ply_bad_format": (lambda d: write(d / "f.ply", PLY_OK.replace(b"binary_little_endian",
                                                                   b"binary_middle_endian")),
                       "bad format line"),
    "ply_version": (lambda d: write(d / "v.ply", PLY_OK.replace(b" 1.0", b" 2.0")),
                    "unsupported PLY version"),
    "ply_no_format": (lambda d: write(d / "nf.ply", b"ply\nelement vertex 1\nend_header\n"),
                      "before the format line"),
    "ply_unknown_type": (lambda d: write(d / "t.ply", PLY_OK.replace(b"float y", b"flt y")),
                         "unknown property type 'flt'"),
    "ply_property_first": (lambda d: write(d / "p.ply", b"ply\nformat ascii 1.0\nproperty "
                                                        b"float x\nend_header\n"),
                           "property before any element"),
    "ply_no_vertex": (lambda d: write(d / "nv.ply", b"ply\nformat ascii 1.0\nelement face 1\n"
                                                    b"property list uchar int v\nend_header\n"
                                                    b"3 0 1 2\n"),
                      "no 'vertex' element (elements: face)"),
    "ply_missing_z": (lambda d: write(d / "z.ply", ply_bytes(cloud(), props=["x", "y", "nx"])),
                      "no property z (properties: x y nx)"),
    "ply_missing_xy": (lambda d: write(d / "xy.ply", ply_bytes(cloud(), props=["z", "nx"])),
                       "no properties x, y"),
    "ply_count_not_int": (lambda d: write(d / "c.ply", PLY_OK.replace(b"vertex 20",
                                                                      b"vertex twenty")),
                          "element count 'twenty' is not an integer"),
    "ply_negative_count": (lambda d: write(d / "n.ply", PLY_OK.replace(b"vertex 20",
                                                                       b"vertex -5")),
                           "is negative"),
    "ply_zero_vertices": (lambda d: write(d / "0.ply", _ply_header(0) + b"\0" * 12),
                          "0 vertices"),
    "ply_header_only": (lambda d: write(d / "h.ply", _ply_header(20)), "header only"),
    "ply_truncated_binary": (lambda d: _truncate(write(d / "tr.ply", PLY_OK), -7),
                             "truncated binary PLY: header claims 20 vertices (340 bytes) "
                             "but only 333 bytes"),
    "ply_huge_count": (lambda d: write(d / "huge.ply", _ply_header(10**15) + b"\0" * 64),
                       "truncated binary PLY: header claims 1000000000000000 vertices"),
    "ply_huge_count_before": (lambda d: write(d / "hb.ply", _ply_header(
        3, "").replace(b"element vertex", b"element cam 999999999999\nproperty list uchar int "
                                          b"i\nelement vertex") + b"\0" * 64),
        "element 'cam' claims 999999999999 records"),
    "ply_ascii_short": (lambda d: write(d / "as.ply", ply_bytes(cloud(20), "ascii", count=25,
                                                               faces=False)),
                        "truncated ascii PLY: header claims 25 vertices but only 20 lines"),
    "ply_ascii_text": (lambda d: write(d / "at.ply", ply_bytes(cloud(20), "ascii", faces=False)
                                       .replace(b"\n-", b"\nabc ", 1)),
                       "non-numeric value"),
    "ply_list_x": (lambda d: write(d / "lx.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n"
                                                 b"property list uchar float x\nproperty float"
                                                 b" y\nproperty float z\nend_header\n1 2 3 4\n"),
                   "property 'x' is a list"),
    "ply_duplicate_property": (lambda d: write(d / "dp.ply", PLY_OK.replace(b"float y",
                                                                            b"float x")),
                               "property 'x' given twice"),
    "ply_non_ascii_header": (lambda d: write(d / "na.ply", PLY_OK.replace(b"by hand",
                                                                          b"by h\xe4nd")),
                             "non-ASCII"),
    # --- LAS / LAZ
    "las_garbage": (lambda d: write(d / "g.las", b"LASF" + b"\x01" * 300), "bad LAS header"),
    "las_text": (lambda d: write(d / "t.las", "1 2 3\n"), "not a LAS file"),
    "las_short_header": (lambda d: _truncate(las_file(d / "sh.las", cloud(30)), 200),
                         "shorter than a LAS header"),
    "las_bad_signature": (lambda d: write(d / "bs.las", b"LASX" + las_file(
        d / "ok.las", cloud(30)).read_bytes()[4:]), "no LASF signature"),
    "las_truncated": (lambda d: _truncate(las_file(d / "tr.las", cloud(30)), -40),
                      "truncated LAS: header claims 30 points"),
    "las_wrong_count": (lambda d: _las_with_count(d, 10**9), "header claims 1000000000 points"),
    "las_zero_points": (lambda d: _las_with_count(d, 0), "0 points"),
    "laz_truncated": (lambda d: _truncate(las_file(d / "tr.laz", cloud(300)), -200),
                      "tr.laz"),
    "laz_garbage": (lambda d: write(d / "g.laz", b"\x00" * 400), "not a LAZ file"),
    # --- ROS bags
    "bag_unknown_topic": (lambda d: write_bag(d / "u", {"/points": [pc2_msg(ROS2, cloud())],
                                                        "/chatter": [string_msg(ROS2)]}),
                          "no topic '/velodyne' in the ROS 2 bag (topics: /chatter "
                          "(std_msgs/msg/String), /points (sensor_msgs/msg/PointCloud2))"),
    "bag_not_pointcloud": (lambda d: write_bag(d / "np", {"/points": [pc2_msg(ROS2, cloud())],
                                                          "/velodyne": [string_msg(ROS2)]}),
                           "topic '/velodyne' holds std_msgs/msg/String, not "
                           "sensor_msgs/PointCloud2 (PointCloud2 topics: /points)"),
    "bag_no_pointcloud": (lambda d: write_bag(d / "nc.bag", {"/chatter": [string_msg(ROS1)]},
                                              "ros1"),
                          "ROS 1 bag has no sensor_msgs/PointCloud2 topic (topics: /chatter"),
    "bag_two_clouds": (_bag_two_clouds, "2 PointCloud2 topics, choose one with topic= "
                                        "(PointCloud2 topics: /a, /b)"),
    "bag_index_out_of_range": (lambda d: write_bag(d / "ix.bag", {"/p": [
        pc2_msg(ROS1, cloud(), ros1=True), pc2_msg(ROS1, cloud(), ros1=True)]}, "ros1"),
        "message index 5 out of range: topic '/p' has 2 messages"),
    "bag_missing_z": (lambda d: write_bag(d / "mz", {"/p": [pc2_msg(ROS2, cloud(),
                                                                    names="xy")]}),
                      "topic '/p' message 0: PointCloud2 has no field z (fields: x y intensity)"),
    "bag_truncated_data": (lambda d: write_bag(d / "td", {"/p": [pc2_msg(ROS2, cloud(),
                                                                         data_cut=30)]}),
                           "truncated PointCloud2: 1 x 40 points need 640 bytes"),
    "bag_field_beyond_step": (lambda d: write_bag(d / "fb", {"/p": [pc2_msg(
        ROS2, cloud(), offsets=[0, 4, 8], point_step=10)]}),
        "field 'z' (offset 8, 4 bytes) lies beyond point_step 10"),
    "bag_small_row_step": (lambda d: write_bag(d / "rs", {"/p": [pc2_msg(
        ROS2, cloud(), row_step=100)]}), "row_step 100 is smaller than width 40"),
    "bag_bad_datatype": (lambda d: write_bag(d / "dt", {"/p": [pc2_msg(ROS2, cloud(),
                                                                       datatype=9)]}),
                         "field 'x' has unknown datatype 9"),
    "bag_truncated_file": (_bag_truncated, "t.bag"),
    "bag_garbage": (lambda d: write(d / "g.bag", b"#ROSBAG V2.0\n" + b"\x07" * 200),
                    "cannot read ROS 1 bag"),
    "db3_garbage": (lambda d: write(d / "g.db3", b"SQLite format 3\x00" + b"\x01" * 200),
                    "cannot read ROS 2 bag"),
    "mcap_garbage": (lambda d: write(d / "g.mcap", b"\x89MCAP0\r\n" + b"\x02" * 200),
                     "cannot read ROS 2 bag"),
    "bag_dir_bad_metadata": (lambda d: (d / "bd").mkdir() or write(d / "bd" / "metadata.yaml",
                                                                   "rosbag2_bagfile_information:"
                                                                   " [1, 2\n") and d / "bd",
                             "cannot read ROS 2 bag"),
}

# the index the load uses per case (default 0), the topic where one is chosen
_KW = {"bag_index_out_of_range": {"index": 5}, "bag_unknown_topic": {"topic": "/velodyne"},
       "bag_not_pointcloud": {"topic": "/velodyne"}}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_input(tmp_path, case):
    make, phrase = HOSTILE[case]
    path = make(tmp_path)
    with pytest.raises(InputError) as info:
        load_scan(path, **_KW.get(case, {}))
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path) + ": ")
    assert phrase in msg, msg


# the CLI has no --topic/--index: cases that need one are covered above
CLI_CASES = sorted(c for c in HOSTILE if c not in _KW)


@pytest.mark.parametrize("case", CLI_CASES)
def test_hostile_input_cli(tmp_path, case, capsys):
    make, phrase = HOSTILE[case]
    path = make(tmp_path)
    out = tmp_path / "result.json"
    rc = main(["fit", str(path), "--method", "em", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and phrase in lines[0]
    assert not out.exists()


def test_random_ply_headers_only_input_error(tmp_path):
    """Every prefix of a valid binary PLY is a clean InputError, never a crash."""
    data = ply_bytes(cloud(12), before=True)
    for cut in range(0, len(data) - 26, 7):  # 26: the faces, which are never read
        path = write(tmp_path / f"p{cut}.ply", data[:cut] or b"p")
        with pytest.raises(InputError):
            load_scan(path)
