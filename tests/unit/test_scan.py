"""Tests of bayesdock.scan: reading every format, bad input, preprocessing."""

from __future__ import annotations

import os
import re
import struct
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from bayesdock.errors import InputError
from bayesdock.scan import (
    DEFAULT_VOXEL,
    SUPPORTED_EXTENSIONS,
    Scan,
    ScanWarning,
    find_horizontal_surface,
    find_self_returns,
    load_scan,
    lzf_decompress,
    preprocess,
    save_points_npz,
    voxel_downsample,
)

REAL = Path(__file__).parents[1] / "data" / "real"


# --------------------------------------------------------------------------
# writers used by the tests
# --------------------------------------------------------------------------


def lzf_compress(data: bytes) -> bytes:
    """A small greedy LZF compressor (liblzf stream format) for the tests."""
    out = bytearray()
    lit = bytearray()
    table: dict[bytes, int] = {}
    n = len(data)
    i = 0

    def flush():
        while lit:
            chunk = lit[:32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
            del lit[:32]

    while i < n:
        if i + 2 < n:
            key = data[i:i + 3]
            ref = table.get(key)
            table[key] = i
            if ref is not None and i - ref - 1 < 8192:
                off = i - ref - 1
                length = 3
                maxlen = min(264, n - i)
                while length < maxlen and data[ref + length] == data[i + length]:
                    length += 1
                flush()
                code = length - 2
                if code < 7:
                    out.append((code << 5) | (off >> 8))
                else:
                    out.append((7 << 5) | (off >> 8))
                    out.append(code - 7)
                out.append(off & 0xFF)
                i += length
                continue
        lit.append(data[i])
        i += 1
    flush()
    return bytes(out)


def lzf_literal(data: bytes) -> bytes:
    """A valid LZF stream made of literal runs only."""
    out = bytearray()
    for k in range(0, len(data), 32):
        chunk = data[k:k + 32]
        out.append(len(chunk) - 1)
        out.extend(chunk)
    return bytes(out)


def pcd_bytes(fields, encoding="binary", *, version="0.7", width=None, height=1,
              points=None, viewpoint=True, compressor=lzf_compress, sep=" ",
              fmt="%.17g"):
    """A PCD file.

    ``fields``: list of (name, type char, size, array of shape (N,) or (N, count)).
    """
    cols = []
    for name, t, s, a in fields:
        a = np.asarray(a)
        a2 = a.reshape(a.shape[0], -1)
        cols.append((name, t, s, a2))
    n = cols[0][3].shape[0]
    width = n if width is None else width
    points = width * height if points is None else points
    h = [f"# .PCD v{version} - Point Cloud Data file format",
         f"VERSION {version}",
         "FIELDS " + " ".join(c[0] for c in cols),
         "SIZE " + " ".join(str(c[2]) for c in cols),
         "TYPE " + " ".join(c[1] for c in cols),
         "COUNT " + " ".join(str(c[3].shape[1]) for c in cols),
         f"WIDTH {width}",
         f"HEIGHT {height}"]
    if viewpoint:
        h.append("VIEWPOINT 0 0 0 1 0 0 0")
    h += [f"POINTS {points}", f"DATA {encoding}"]
    head = ("\n".join(h) + "\n").encode()
    dts = [np.dtype(f"<{c[1].lower() if c[1] != 'F' else 'f'}{c[2]}") for c in cols]
    if encoding == "ascii":
        rows = []
        for k in range(n):
            vals = []
            for c, dt in zip(cols, dts):
                for v in c[3][k]:
                    vals.append(fmt % v if dt.kind == "f" else str(int(v)))
            rows.append(sep.join(vals))
        return head + ("\n".join(rows) + "\n").encode()
    if encoding == "binary":
        dt = np.dtype([(f"f{i}", d, (c[3].shape[1],)) for i, (c, d) in enumerate(zip(cols, dts))])
        rec = np.zeros(n, dtype=dt)
        for i, (c, d) in enumerate(zip(cols, dts)):
            rec[f"f{i}"] = c[3].astype(d)
        return head + rec.tobytes()
    raw = b"".join(np.ascontiguousarray(c[3].astype(d)).tobytes() for c, d in zip(cols, dts))
    comp = compressor(raw)
    return head + struct.pack("<II", len(comp), len(raw)) + comp


def xyz_fields(p, t="F", s=4):
    return [("x", t, s, p[:, 0]), ("y", t, s, p[:, 1]), ("z", t, s, p[:, 2])]


def cloud(n=50, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-5, 5, size=(n, 3))


def write(path: Path, data) -> Path:
    if isinstance(data, str):
        data = data.encode()
    path.write_bytes(data)
    return path


def csv_text(p, sep=",", header=None):
    lines = [] if header is None else [header]
    lines += [sep.join(repr(float(v)) for v in row) for row in p]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------
# malformed inputs: every one an InputError naming the file and the problem
# --------------------------------------------------------------------------


def _good_pcd_header(n, enc, fields="x y z", size="4 4 4", typ="F F F", count="1 1 1",
                     width=None, height=1, points=None):
    width = n if width is None else width
    points = width * height if points is None else points
    return (f"VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {typ}\nCOUNT {count}\n"
            f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {points}\nDATA {enc}\n").encode()


def _mk_npz(d: Path, name, **arrays):
    p = d / name
    with open(p, "wb") as f:
        np.savez(f, **arrays)
    return p


def _mk_npy(d: Path, name, arr, allow_pickle=False):
    p = d / name
    with open(p, "wb") as f:
        np.save(f, arr, allow_pickle=allow_pickle)
    return p


def _unbalanced_npy(d: Path):
    p = _mk_npy(d, "unbalanced.npy", cloud(20))
    b = bytearray(p.read_bytes())
    i = b.index(b"(20, 3)")
    b[i + 6] = ord(" ")  # "(20, 3 " : the shape's bracket never closes
    p.write_bytes(bytes(b))
    return p


def _compressed(d, name, *, comp=None, uncomp=None, stream=None, n=20):
    p = cloud(n).astype(np.float32)
    raw = b"".join(np.ascontiguousarray(p[:, k]).tobytes() for k in range(3))
    s = lzf_compress(raw) if stream is None else stream
    c = len(s) if comp is None else comp
    u = len(raw) if uncomp is None else uncomp
    return write(d / name, _good_pcd_header(n, "binary_compressed") + struct.pack("<II", c, u) + s)


def _truncated_npy(d):
    p = _mk_npy(d, "trunc.npy", cloud(100))
    b = p.read_bytes()
    return write(p, b[: len(b) // 2])


def _truncated_npz(d):
    p = _mk_npz(d, "trunc.npz", points=cloud(100))
    b = p.read_bytes()
    return write(p, b[: len(b) // 2])


def _broken_link(d):
    p = d / "gone.pcd"
    os.symlink(d / "does_not_exist.pcd", p)
    return p


def _fifo(d):
    p = d / "pipe.csv"
    os.mkfifo(p)
    return p


def _dir_named_npz(d):
    p = d / "scan.npz"
    p.mkdir()
    return p


def _ascii_pcd(n_rows, claimed, body=None):
    p = cloud(n_rows)
    rows = body if body is not None else "".join(f"{a} {b} {c}\n" for a, b, c in p)
    return _good_pcd_header(claimed, "ascii") + rows.encode()


_RAGGED_PCD_BODY = "".join(f"{a} {b} {c}\n" for a, b, c in cloud(12)) + "1 2\n"
_NONNUM_PCD_BODY = "".join(f"{a} {b} {c}\n" for a, b, c in cloud(12)) + "1 2 zz\n"

MALFORMED = {
    # name: (builder(tmpdir) -> path, phrase in the message)
    "empty_csv": (lambda d: write(d / "empty.csv", b""), "empty file"),
    "empty_pcd": (lambda d: write(d / "empty.pcd", b""), "empty file"),
    "blank_txt": (lambda d: write(d / "blank.txt", "\n  \n\t\n"), "no data"),
    "only_comments": (lambda d: write(d / "comments.xyz", "# a\n# b\n"), "no data"),
    "header_only_csv": (lambda d: write(d / "hdr.csv", "x,y,z\n"), "header only"),
    "header_only_pcd": (lambda d: write(d / "hdr.pcd", _good_pcd_header(100, "binary")),
                        "header only"),
    "header_only_pcd_ascii": (lambda d: write(d / "hdra.pcd", _good_pcd_header(5, "ascii")
                                              + b"\n\n"), "header only"),
    "truncated_binary_pcd": (
        lambda d: write(d / "trunc.pcd", _good_pcd_header(100, "binary")
                        + cloud(60).astype("<f4").tobytes()),
        "truncated binary PCD"),
    "huge_claim_binary_pcd": (
        lambda d: write(d / "huge.pcd", _good_pcd_header(10**13, "binary")
                        + cloud(60).astype("<f4").tobytes()),
        "header claims 10000000000000 points"),
    "huge_claim_ascii_pcd": (lambda d: write(d / "hugea.pcd", _ascii_pcd(20, 10**12)),
                             "claims 1000000000000 points"),
    "compressed_bad_uncompressed_size": (
        lambda d: _compressed(d, "badsize.pcd", uncomp=12345), "bad binary_compressed PCD sizes"),
    "compressed_size_beyond_file": (
        lambda d: _compressed(d, "beyond.pcd", comp=10**6), "truncated binary_compressed"),
    "compressed_no_size_prefix": (
        lambda d: write(d / "noprefix.pcd", _good_pcd_header(20, "binary_compressed") + b"\1\2\3"),
        "size prefix is incomplete"),
    "compressed_corrupt_stream": (
        lambda d: _compressed(d, "corrupt.pcd", stream=b"\x1f\x01\x02"),
        "corrupt binary_compressed"),
    "compressed_bad_backref": (
        lambda d: _compressed(d, "backref.pcd", stream=b"\x00\x01\xe0\xff\xff" + b"\0" * 300),
        "corrupt binary_compressed"),
    "compressed_huge_claim": (
        lambda d: write(d / "bomb.pcd", _good_pcd_header(10**8, "binary_compressed")
                        + struct.pack("<II", 4, 1_200_000_000) + b"\x00\x00\x00\x00"),
        "cannot hold"),
    "pcd_size_count_mismatch": (
        lambda d: write(d / "sizes.pcd", _good_pcd_header(20, "binary", size="4 4")
                        + cloud(20).astype("<f4").tobytes()),
        "SIZE has 2 entries but FIELDS has 3"),
    "pcd_count_mismatch": (
        lambda d: write(d / "counts.pcd", _good_pcd_header(20, "binary", count="1 1 1 1")
                        + cloud(20).astype("<f4").tobytes()),
        "COUNT has 4 entries but FIELDS has 3"),
    "pcd_no_z_field": (
        lambda d: write(d / "noz.pcd", _good_pcd_header(20, "binary", fields="x y w")
                        + cloud(20).astype("<f4").tobytes()),
        "no field z"),
    "pcd_width_height_points": (
        lambda d: write(d / "wh.pcd", _good_pcd_header(20, "binary", width=10, height=3,
                                                        points=20)
                        + cloud(30).astype("<f4").tobytes()),
        "WIDTH 10 x HEIGHT 3 = 30 but POINTS 20"),
    "pcd_bad_type_size": (
        lambda d: write(d / "f3.pcd", _good_pcd_header(20, "binary", size="3 4 4")
                        + b"\0" * 400),
        "unsupported PCD TYPE/SIZE F3"),
    "pcd_unknown_encoding": (
        lambda d: write(d / "enc.pcd", _good_pcd_header(20, "zstd") + b"\0" * 400),
        "unknown PCD DATA encoding"),
    "pcd_no_data_line": (
        lambda d: write(d / "nodata.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\n"),
        "no DATA line"),
    "pcd_garbage_text": (lambda d: write(d / "junk.pcd", "hello world\n1 2 3\n"),
                         "not a PCD header"),
    "pcd_garbage_binary": (lambda d: write(d / "bin.pcd", bytes(range(256)) * 4),
                           "not a PCD header: binary data on line 1"),
    "pcd_utf8_header": (lambda d: write(d / "u.pcd", "VERSION 0.7\nFIELDS x y \u00e9\n"),
                        "non-text bytes on line 2"),
    "pcd_ascii_wrong_values": (lambda d: write(d / "ragged.pcd",
                                               _ascii_pcd(13, 13, _RAGGED_PCD_BODY)),
                               "line 23: expected 3 values, found 2"),
    "pcd_ascii_non_numeric": (lambda d: write(d / "nonnum.pcd",
                                              _ascii_pcd(13, 13, _NONNUM_PCD_BODY)),
                              "line 23: non-numeric value 'zz'"),
    "pcd_ascii_too_few_rows": (lambda d: write(d / "few.pcd", _ascii_pcd(15, 40)),
                               "claims 40 points but the data has only 15 rows"),
    "pcd_bad_points_value": (
        lambda d: write(d / "pts.pcd", _good_pcd_header(20, "binary", points="many")),
        "POINTS 'many' is not an integer"),
    "nan_only": (lambda d: write(d / "nan.csv", "nan,nan,nan\n" * 20 + "inf,1,2\n"),
                 "all 21 points have NaN or infinite"),
    "one_point": (lambda d: write(d / "one.csv", "1,2,3\n"), "too few points: 1 usable"),
    "nine_points": (lambda d: write(d / "nine.txt", csv_text(cloud(9), " ")),
                    "at least 10 needed"),
    "duplicated_points": (lambda d: write(d / "dup.xyz", "1.5 2 3\n" * 30),
                          "all 30 points are identical"),
    "huge_coordinates": (lambda d: write(d / "mm.csv", csv_text(cloud(20) * 1e9)),
                         "absurdly large"),
    "non_numeric_csv": (lambda d: write(d / "abc.csv", "x,y,z\n1,2,3\n4,abc,6\n"),
                        "line 3: non-numeric value 'abc'"),
    "ragged_csv": (lambda d: write(d / "ragged.csv", csv_text(cloud(12)) + "1,2\n"),
                   "line 13: expected 3 values, found 2"),
    "two_columns": (lambda d: write(d / "two.txt", "1 2\n3 4\n" * 10),
                    "at least 3 columns"),
    "count_line_mismatch": (lambda d: write(d / "count.xyz", "5\n" + csv_text(cloud(12), " ")),
                            "line 1 says 5 points but 12 data rows follow"),
    "nul_bytes_in_csv": (lambda d: write(d / "nul.csv", b"1,2,3\n\x00\x00\x01\n"),
                         "binary data"),
    "wrong_extension": (lambda d: write(d / "scan.foo", "1 2 3\n"),
                        "unknown scan file extension '.foo'; supported: .npz, .npy"),
    "no_extension": (lambda d: write(d / "scan", "1 2 3\n"), "unknown scan file extension"),
    "missing_file": (lambda d: d / "nope.npz", "no such file"),
    "directory": (lambda d: d, "is a directory"),
    "directory_named_npz": (_dir_named_npz, "is a directory"),
    "broken_symlink": (_broken_link, "broken symbolic link"),
    "fifo": (_fifo, "not a regular file"),
    "npz_without_points": (lambda d: _mk_npz(d, "nokey.npz", cloud=cloud(), ids=np.arange(3)),
                           "no array 'points' in the .npz (arrays present: cloud, ids)"),
    "npz_not_zip": (lambda d: write(d / "fake.npz", b"PK but not really a zip"),
                    "not a valid .npz"),
    "npz_truncated": (_truncated_npz, "trunc.npz"),
    "npz_object_points": (
        lambda d: _mk_npz(d, "obj.npz", points=np.array([[1, 2, None]] * 12, dtype=object)),
        "object (pickled) array"),
    "npz_wrong_shape": (lambda d: _mk_npz(d, "shape.npz", points=cloud()[:, :2]),
                        "must have shape (N, 3), got shape (50, 2)"),
    "npy_wrong_shape": (lambda d: _mk_npy(d, "two.npy", cloud()[:, :2]),
                        "must have shape (N, 3), got shape (50, 2)"),
    "npy_1d": (lambda d: _mk_npy(d, "flat.npy", np.arange(30.0)), "got shape (30,)"),
    "npy_transposed": (lambda d: _mk_npy(d, "t.npy", cloud().T), "looks transposed"),
    "npy_object": (lambda d: _mk_npy(d, "obj.npy", np.array([[1.0, "a", None]] * 12,
                                                            dtype=object), allow_pickle=True),
                   "object (pickled) array"),
    "npy_strings": (lambda d: _mk_npy(d, "str.npy", np.array([["1", "2", "3"]] * 12)),
                    "non-numeric dtype"),
    "npy_truncated": (_truncated_npy, "is truncated"),
    "npy_garbage": (lambda d: write(d / "junk.npy", b"\x93NUMPY garbage"), "not a valid .npy"),
    "npy_not_npy": (lambda d: write(d / "text.npy", "1 2 3\n" * 20), "not a valid .npy"),
    "npy_empty_array": (lambda d: _mk_npy(d, "none.npy", np.zeros((0, 3))), "no points"),
    # an unbalanced bracket in the header: numpy's tokenizer raises tokenize.TokenError
    "npy_header_unbalanced": (lambda d: _unbalanced_npy(d), "not a valid .npy"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_input_raises_input_error(case, tmp_path):
    build, phrase = MALFORMED[case]
    path = build(tmp_path)
    with pytest.raises(InputError) as info:
        load_scan(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert path.name in msg
    assert msg.startswith(str(path))
    assert phrase in msg, msg


def test_malformed_table_is_large():
    assert len(MALFORMED) >= 25


def test_nan_rows_dropped_with_warning(tmp_path):
    p = cloud(30)
    p[[3, 7], 1] = np.nan
    p[11, 2] = np.inf
    path = write(tmp_path / "holes.csv", csv_text(p))
    with pytest.warns(ScanWarning, match="dropped 3 of 30 points"):
        s = load_scan(path)
    assert s.points.shape == (27, 3)
    assert s.meta["dropped_nonfinite"] == 3
    assert s.meta["original_count"] == 30


def test_signalling_nan_is_dropped_not_a_runtime_warning(tmp_path):
    p = cloud(20).astype(np.float32)
    raw = bytearray(pcd_bytes(xyz_fields(p), "binary"))
    raw[-4:] = struct.pack("<I", 0x7F800001)  # a signalling NaN in the last z
    with pytest.warns(ScanWarning, match="dropped 1 of 20"):
        s = load_scan(write(tmp_path / "snan.pcd", bytes(raw)))
    np.testing.assert_array_equal(s.points, p[:-1])


def test_permission_error_is_input_error(tmp_path, monkeypatch):
    # tests run as root, so chmod 000 cannot make a file unreadable
    import bayesdock.io.base as scan_mod

    path = write(tmp_path / "locked.csv", csv_text(cloud()))

    def deny(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(scan_mod, "open", deny, raising=False)
    with pytest.raises(InputError, match="locked.csv: permission denied"):
        load_scan(path)


def test_collinear_points_load(tmp_path):
    t = np.linspace(0, 1, 20)
    p = np.c_[t, 2 * t, -t]
    s = load_scan(write(tmp_path / "line.csv", csv_text(p)))
    np.testing.assert_array_equal(s.points, p)


def test_min_points_argument(tmp_path):
    path = write(tmp_path / "five.csv", csv_text(cloud(5)))
    assert load_scan(path, min_points=5).points.shape == (5, 3)
    with pytest.raises(InputError, match="at least 6 needed"):
        load_scan(path, min_points=6)


def test_topic(tmp_path):
    p = cloud()
    path = _mk_npz(tmp_path, "two.npz", points=p, cloud=p[:20])
    assert load_scan(path, topic="cloud").points.shape == (20, 3)
    with pytest.raises(InputError, match="no array 'other'"):
        load_scan(path, topic="other")
    with pytest.raises(InputError, match="topic"):
        load_scan(write(tmp_path / "a.csv", csv_text(p)), topic="cloud")


# --------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------


def test_scan_dataclass():
    s = Scan(points=np.asfortranarray(cloud().astype(np.float32)))
    assert s.points.dtype == np.float64 and s.points.flags.c_contiguous
    assert len(s) == 50 and s.n_points == 50
    assert s.meta == {} and s.diagnostics == {}
    with pytest.raises(ValueError):
        Scan(points=np.zeros((4, 2)))


def test_npz_round_trip_and_atomic_save(tmp_path):
    p = cloud()
    path = tmp_path / "s.npz"
    save_points_npz(path, p, labels=np.arange(50))
    save_points_npz(path, p * 2)  # overwrite in place
    assert sorted(os.listdir(tmp_path)) == ["s.npz"]  # no temp files left
    s = load_scan(path)
    np.testing.assert_array_equal(s.points, p * 2)
    assert s.meta["format"] == "npz" and s.meta["original_count"] == 50
    assert s.source == str(path)
    save_points_npz(path, p, labels=np.arange(50))
    with np.load(path) as z:
        np.testing.assert_array_equal(z["labels"], np.arange(50))
    with pytest.raises(ValueError):
        save_points_npz(tmp_path / "bad.npz", p[:, :2])
    assert not (tmp_path / "bad.npz").exists()


@pytest.mark.parametrize("ncols", [3, 4, 7])
def test_npy_round_trip(tmp_path, ncols):
    p = cloud()
    arr = np.c_[p, np.ones((50, ncols - 3))]
    s = load_scan(_mk_npy(tmp_path, "s.npy", arr))
    np.testing.assert_array_equal(s.points, p)
    assert ("note" in s.meta) == (ncols > 3)


def test_npy_int_and_structured(tmp_path):
    ints = np.arange(60, dtype=np.int16).reshape(20, 3)
    np.testing.assert_array_equal(load_scan(_mk_npy(tmp_path, "i.npy", ints)).points, ints)
    rec = np.zeros(20, dtype=[("intensity", "u1"), ("z", "f4"), ("x", "f8"), ("y", "f8")])
    p = cloud(20).astype(np.float32)
    rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
    np.testing.assert_array_equal(load_scan(_mk_npy(tmp_path, "r.npy", rec)).points, p)



def test_npy_version_3_header(tmp_path):
    """A field name outside latin-1 makes NumPy write format 3.0 (a utf-8 header): read through
    the public API, in .npy and in .npz, and a damaged 3.0 header is a one-line InputError."""
    rec = np.zeros(20, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("\u03b1", "f4")])
    p = cloud(20)
    rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "can only be read by NumPy >= 1.17"
        f = _mk_npy(tmp_path, "v3.npy", rec)
        np.savez(tmp_path / "v3.npz", points=rec)
    good = f.read_bytes()
    assert good[6:8] == b"\x03\x00"
    np.testing.assert_array_equal(load_scan(f).points, p)
    np.testing.assert_array_equal(load_scan(tmp_path / "v3.npz").points, p)
    hl = struct.unpack("<I", good[8:12])[0]

    def header(text: bytes) -> bytes:
        return good[:12] + text.ljust(hl) + good[12 + hl:]

    bad = {
        "cut": (good[:10], "EOF: reading array header length, expected 4 bytes got 2"),
        "long": (good[:8] + struct.pack("<I", 10**6) + good[12:], "EOF: reading array header"),
        "huge": (good[:8] + struct.pack("<I", 20000) + (b"{" + b" " * 19999) + good[12 + hl:],
                 "Header info length (20000) is large"),
        "keys": (header(b"{'descr': '<f8', 'shape': (20, 3)}"), "Header does not contain the correct keys"),
        "utf8": (header(b"\xff\xfe"), "can't decode"),
        "shape": (header(b"{'descr': '<f8', 'fortran_order': False, 'shape': (3, 'a')}"), "shape is not valid"),
        "nested": (header(b"[" * 3000), "not a valid .npy array"),
    }
    for name, (data, msg) in bad.items():
        path = write(tmp_path / f"{name}.npy", data)
        with pytest.raises(InputError, match=re.escape(msg)) as e:
            load_scan(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)

@pytest.mark.parametrize(
    "name,sep,header",
    [("a.csv", ",", None), ("b.csv", ", ", "x, y, z"), ("c.txt", " \t ", None),
     ("d.xyz", "   ", "# X Y Z"), ("e.csv", ";", "x;y;z"), ("f.txt", "\t", "x\ty\tz")],
)
def test_text_round_trip(tmp_path, name, sep, header):
    p = cloud()
    s = load_scan(write(tmp_path / name, csv_text(p, sep, header)))
    np.testing.assert_array_equal(s.points, p)
    assert s.meta["format"] == name.rsplit(".", 1)[1]


def test_text_variants(tmp_path):
    p = cloud(12)
    # named columns in another order, extra columns
    lines = ["intensity,Z,Y,X"] + [f"7,{z!r},{y!r},{x!r}" for x, y, z in p.tolist()]
    s = load_scan(write(tmp_path / "n.csv", "\n".join(lines) + "\n"))
    np.testing.assert_array_equal(s.points, p)
    assert s.meta["header"] == ["intensity", "z", "y", "x"]
    # more than 3 unnamed columns: the first three
    s = load_scan(write(tmp_path / "m.txt", csv_text(np.c_[p, p], " ")))
    np.testing.assert_array_equal(s.points, p)
    # CloudCompare-style commented header, CRLF, comments, blank lines, BOM
    body = "\r\n".join(f"{x!r},{y!r},{z!r},1,2,3" for x, y, z in p.tolist())
    s = load_scan(write(tmp_path / "cc.txt", b"\xef\xbb\xbf//X,Y,Z,R,G,B\r\n# c\r\n\r\n"
                        + body.encode() + b"\r\n"))
    np.testing.assert_array_equal(s.points, p)
    # semicolons with decimal commas
    q = np.round(p, 3)
    text = "\n".join(";".join(f"{v:.3f}".replace(".", ",") for v in row) for row in q)
    np.testing.assert_allclose(load_scan(write(tmp_path / "eu.csv", text)).points, q)
    # a first line holding the count
    s = load_scan(write(tmp_path / "c.xyz", f"{len(p)}\n" + csv_text(p, " ")))
    np.testing.assert_array_equal(s.points, p)


PCD_ENCODINGS = ["ascii", "binary", "binary_compressed"]


@pytest.mark.parametrize("enc", PCD_ENCODINGS)
def test_pcd_round_trip_float32(tmp_path, enc):
    p = cloud(200).astype(np.float32)
    s = load_scan(write(tmp_path / f"{enc}.pcd", pcd_bytes(xyz_fields(p), enc)))
    np.testing.assert_array_equal(s.points, p)
    assert s.meta["encoding"] == enc and s.meta["original_count"] == 200


@pytest.mark.parametrize("enc", PCD_ENCODINGS)
def test_pcd_mixed_types_counts_and_extra_fields(tmp_path, enc):
    rng = np.random.default_rng(3)
    n = 64
    p = cloud(n)
    fields = [
        ("intensity", "U", 1, rng.integers(0, 255, n)),
        ("normal", "F", 4, rng.normal(size=(n, 3))),
        ("z", "F", 8, p[:, 2]),
        ("ring", "U", 2, rng.integers(0, 16, n)),
        ("x", "F", 8, p[:, 0]),
        ("_", "U", 1, np.zeros((n, 3))),
        ("y", "F", 8, p[:, 1]),
        ("t", "I", 8, rng.integers(-(2**40), 2**40, n)),
    ]
    s = load_scan(write(tmp_path / "m.pcd", pcd_bytes(fields, enc)))
    np.testing.assert_array_equal(s.points, p)
    assert s.meta["fields"] == ["intensity", "normal", "z", "ring", "x", "_", "y", "t"]


@pytest.mark.parametrize("enc", PCD_ENCODINGS)
@pytest.mark.parametrize("t,s", [("I", 2), ("U", 4), ("I", 8), ("F", 2)])
def test_pcd_integer_and_half_coordinates(tmp_path, enc, t, s):
    p = np.random.default_rng(4).integers(0, 1000, size=(30, 3)).astype(np.float64)
    if t == "F":
        p = p / 8.0  # exact in float16
    got = load_scan(write(tmp_path / "i.pcd", pcd_bytes(xyz_fields(p, t, s), enc))).points
    np.testing.assert_array_equal(got, p)


def test_pcd_x_with_count(tmp_path):
    # a field with COUNT > 1: its first element is used
    p = cloud(20)
    for enc in PCD_ENCODINGS:
        f = [("x", "F", 8, np.c_[p[:, 0], p[:, 0] + 1]), ("y", "F", 8, p[:, 1]),
             ("z", "F", 8, p[:, 2])]
        got = load_scan(write(tmp_path / f"c{enc}.pcd", pcd_bytes(f, enc))).points
        np.testing.assert_array_equal(got, p)


@pytest.mark.parametrize("enc", PCD_ENCODINGS)
def test_pcd_organized_with_nan(tmp_path, enc):
    p = cloud(48).astype(np.float32)
    p[::5] = np.nan
    data = pcd_bytes(xyz_fields(p), enc, width=8, height=6)
    with pytest.warns(ScanWarning, match="dropped 10 of 48"):
        s = load_scan(write(tmp_path / "org.pcd", data))
    assert s.meta["organized"] and s.meta["width"] == 8 and s.meta["height"] == 6
    np.testing.assert_array_equal(s.points, p[np.isfinite(p).all(axis=1)])


def test_pcd_versions_and_layout_tolerance(tmp_path):
    p = np.round(cloud(20), 4)
    # v0.6 without VIEWPOINT, ascii with runs of spaces and tabs
    data = pcd_bytes(xyz_fields(p, "F", 8), "ascii", version="0.6", viewpoint=False,
                     sep=" \t  ", fmt="%.4f")
    s = load_scan(write(tmp_path / "v6.pcd", data))
    np.testing.assert_array_equal(s.points, p)
    assert s.meta["pcd_version"] == "0.6"
    # v0.5 style: COLUMNS, no TYPE / COUNT / WIDTH lines
    body = "".join(f"{a} {b} {c}\n" for a, b, c in p)
    text = "COLUMNS x y z\nSIZE 4 4 4\nPOINTS 20\nDATA ascii\n" + body
    np.testing.assert_array_equal(load_scan(write(tmp_path / "v5.pcd", text)).points, p)
    # literal-only LZF stream, CRLF header
    q = p.astype(np.float32)
    data = pcd_bytes(xyz_fields(q), "binary_compressed", compressor=lzf_literal)
    head, _, rest = data.partition(b"DATA binary_compressed\n")
    data = head.replace(b"\n", b"\r\n") + b"DATA binary_compressed\r\n" + rest
    np.testing.assert_array_equal(load_scan(write(tmp_path / "lit.pcd", data)).points, q)


def test_real_pcds_load(tmp_path):
    s = load_scan(REAL / "vlp16_room.pcd")
    assert s.points.shape == (14831, 3)
    assert s.meta["encoding"] == "binary" and s.meta["fields"][:3] == ["x", "y", "z"]
    assert np.isfinite(s.points).all()
    assert np.abs(s.points).max() < 20
    s2 = load_scan(REAL / "pcl_room_scan1.pcd")
    assert s2.points.shape == (112586, 3)
    assert s2.meta["encoding"] == "binary_compressed"
    assert np.isfinite(s2.points).all()
    assert np.abs(s2.points).max() < 20
    # the decompressed cloud survives a rewrite with our compressor in every encoding
    q = s2.points[::50].astype(np.float32)
    for enc in PCD_ENCODINGS:
        data = pcd_bytes(xyz_fields(q), enc, fmt="%.9g")
        got = load_scan(write(tmp_path / f"{enc}.pcd", data)).points
        np.testing.assert_array_equal(got.astype(np.float32), q)


# --------------------------------------------------------------------------
# preprocessing
# --------------------------------------------------------------------------


def room(seed=0, floor=True, ceiling=False, floor_z=-0.5, ceiling_z=1.5):
    """Walls at y = 4 and x = +-3, a box, a floor disk near the robot, maybe a ceiling."""
    rng = np.random.default_rng(seed)
    parts = {}
    n = 1500
    x = rng.uniform(-3, 3, n)
    parts["wall"] = np.c_[x, 4 + rng.normal(0, 0.01, n), rng.uniform(floor_z, ceiling_z, n)]
    y = rng.uniform(0, 4, n)
    parts["side"] = np.c_[np.where(rng.random(n) < 0.5, -3, 3) + rng.normal(0, 0.01, n), y,
                          rng.uniform(floor_z, ceiling_z, n)]
    m = 400
    parts["box"] = np.c_[rng.uniform(-0.5, 0.5, m), 2 + rng.normal(0, 0.01, m),
                         rng.uniform(floor_z, floor_z + 0.6, m)]
    if floor:
        r = 2.0 * np.sqrt(rng.random(800))
        a = rng.uniform(0, np.pi, 800)
        parts["floor"] = np.c_[r * np.cos(a), r * np.sin(a), floor_z + rng.normal(0, 0.005, 800)]
    if ceiling:
        parts["ceiling"] = np.c_[rng.uniform(-3, 3, 1200), rng.uniform(0, 4, 1200),
                                 ceiling_z + rng.normal(0, 0.005, 1200)]
    return parts


def raycast_room(elev_deg, n_az=900, floor_z=-0.5, ceiling_z=None, seed=0):
    """A sparse multi-beam sensor at the origin in a box room (x in [-3, 3],
    y in [-2, 5]) with a box at y = 2; floor (and ceiling) at the given z."""
    rng = np.random.default_rng(seed)
    e, a = np.meshgrid(np.radians(elev_deg), np.linspace(0, 2 * np.pi, n_az, endpoint=False))
    d = np.c_[(np.cos(e) * np.cos(a)).ravel(), (np.cos(e) * np.sin(a)).ravel(),
              np.sin(e).ravel()]
    t = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, val in [(0, -3.0), (0, 3.0), (1, -2.0), (1, 5.0), (2, floor_z),
                          (2, ceiling_z)]:
            if val is None:
                continue
            tt = val / d[:, axis]
            np.minimum(t, np.where(tt > 0, tt, np.inf), out=t)
        tt = 2.0 / d[:, 1]
        hit = d * tt[:, None]
        box = (tt > 0) & (np.abs(hit[:, 0]) <= 0.4) & (hit[:, 2] <= floor_z + 0.5)
        np.minimum(t, np.where(box, tt, np.inf), out=t)
    ok = np.isfinite(t)
    r = t[ok] + rng.normal(0, 0.01, ok.sum())
    return d[ok] * r[:, None]


@pytest.mark.parametrize("elev", [[-8, -4, 0, 4, 8], [-15, -10, -5, 0, 5, 10],
                                  list(range(-15, 16, 2))])
def test_sparse_sensor_floor_removed(elev):
    pts = raycast_room(elev, ceiling_z=1.5)
    on_floor = np.abs(pts[:, 2] + 0.5) < 0.02
    d = preprocess(Scan(pts), max_points=None).diagnostics
    assert d["floor"]["found"], d["floor"]
    assert abs(d["floor_z"] + 0.5) < 0.01
    assert d["removed"]["floor"] >= 0.9 * on_floor.sum()
    # what else goes is the foot of the walls and the box, within the slab
    assert d["removed"]["floor"] + d["removed"]["below_floor"] <= on_floor.sum() + 0.05 * len(pts)


def test_floor_removed():
    parts = room()
    pts = np.concatenate(list(parts.values()))
    out = preprocess(Scan(pts, source="room"), max_points=None)
    d = out.diagnostics
    assert d["floor"]["found"] and abs(d["floor_z"] + 0.5) < 0.02
    assert d["removed"]["floor"] >= 800
    assert d["removed"]["floor"] + d["removed"]["below_floor"] < 800 + 0.1 * 3400
    assert not d["ceiling"]["found"] and d["ceiling_z"] is None
    assert out.points[:, 2].min() > -0.5
    # the walls and the box stay (all but the slab at the floor)
    assert out.points.shape[0] >= 0.9 * (len(pts) - 800)
    assert out.points is not pts and len(pts) == 4200  # input untouched


def test_floor_and_ceiling_removed():
    parts = room(ceiling=True)
    pts = np.concatenate(list(parts.values()))
    d = preprocess(Scan(pts), max_points=None).diagnostics
    assert abs(d["floor_z"] + 0.5) < 0.02 and abs(d["ceiling_z"] - 1.5) < 0.02
    assert d["removed"]["ceiling"] >= 1200
    d2 = preprocess(Scan(pts), max_points=None, remove_floor=False,
                    remove_ceiling=False, voxel=None).diagnostics
    assert d2["removed"]["floor"] == d2["removed"]["ceiling"] == 0 and d2["n_out"] == len(pts)


def test_no_floor_means_nothing_removed():
    parts = room(floor=False)
    pts = np.concatenate(list(parts.values()))
    d = preprocess(Scan(pts), max_points=None).diagnostics
    assert not d["floor"]["found"] and d["removed"]["floor"] == 0


def test_wall_scan_rings_are_not_a_floor():
    # a sparse multi-beam sensor in a round room: each ring is a thin, dense,
    # 2-D spread z-level; the lowest one must not be taken for a floor
    elev = np.radians(np.arange(-7, 8, 2))
    az = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    e, a = np.meshgrid(elev, az)
    r = 4.0
    pts = np.c_[r * np.cos(a).ravel(), r * np.sin(a).ravel(), (r * np.tan(e)).ravel()]
    d = preprocess(Scan(pts), max_points=None).diagnostics
    assert not d["floor"]["found"] and not d["ceiling"]["found"]
    assert d["n_out"] == len(pts)
    # one straight wall: each ring is a line
    x = np.linspace(-3, 3, 300)
    wall = np.concatenate([np.c_[x, np.full_like(x, 3), np.full_like(x, 3 * np.tan(t))]
                           for t in elev])
    assert not find_horizontal_surface(wall, "floor")["found"]


def test_real_room_floor_and_ceiling():
    s = load_scan(REAL / "pcl_room_scan1.pcd")
    out = preprocess(s)
    d = out.diagnostics
    assert abs(d["floor_z"] + 1.27) < 0.03
    assert abs(d["ceiling_z"] - 1.65) < 0.05
    assert d["removed"]["floor"] > 8000 and d["removed"]["ceiling"] > 20000
    assert d["n_out"] <= 20000 and d["voxel_auto"]
    assert out.points[:, 2].min() > -1.3 and out.points[:, 2].max() < 1.6
    v = preprocess(load_scan(REAL / "vlp16_room.pcd")).diagnostics
    # no floor or ceiling in view (the lowest beam, -12.9 deg, reaches z = -0.71 m at
    # most; the highest stays below 2.2 m): only the 2 cm voxel thins the near field
    assert not v["floor"]["found"] and not v["ceiling"]["found"]
    assert v["removed"]["floor"] == v["removed"]["ceiling"] == 0
    assert v["voxel_default"] and v["voxel_size"] == DEFAULT_VOXEL
    assert 8500 < v["n_out"] < 10500


def test_ranges_and_diagnostics():
    pts = np.concatenate(list(room().values()))
    pts = np.r_[pts, np.zeros((5, 3)), np.full((3, 3), 0.01), [[30.0, 0, 0], [0, 40.0, 1]]]
    out = preprocess(Scan(pts), max_range=10.0, max_points=None, remove_floor=False, voxel=None)
    d = out.diagnostics
    assert d["removed"]["near_zero"] == 8
    assert d["removed"]["max_range"] == 2
    assert d["n_in"] == len(pts) and d["n_out"] == len(pts) - 10
    for key in ("self_returns", "floor", "ceiling", "floor_z", "ceiling_z", "voxel_size",
                "voxel_auto", "voxel_default", "seconds", "params"):
        assert key in d
    assert np.linalg.norm(out.points, axis=1).min() >= 0.05


def test_voxel_downsampling():
    pts = np.concatenate(list(room(ceiling=True).values()))
    out = preprocess(Scan(pts), voxel=0.2, max_points=None)
    d = out.diagnostics
    assert d["voxel_size"] == 0.2 and not d["voxel_auto"]
    assert d["n_out"] < 0.5 * len(pts) and d["removed"]["voxel"] > 0
    # automatic voxel size bounds the count, deterministically
    a = preprocess(Scan(pts), max_points=500)
    b = preprocess(Scan(pts), max_points=500, seed=3)
    assert a.diagnostics["n_out"] <= 500 and a.diagnostics["voxel_auto"]
    assert a.diagnostics["n_out"] > 250  # not over-coarsened
    np.testing.assert_array_equal(a.points, b.points)
    # the budget's voxel is about the smallest that fits, also when the first guess fits
    from bayesdock.preprocess import voxel_count as _voxel_count

    kept = preprocess(Scan(pts), voxel=None, max_points=None).points  # floor, ceiling gone
    for mp in (500, 2000):
        d = preprocess(Scan(pts), voxel=None, max_points=mp).diagnostics
        assert d["voxel_auto"] and d["n_out"] <= mp
        assert _voxel_count(kept, d["voxel_size"] / 1.15) > mp  # counts are not monotonic
    # the PCL room scan: the first guess (4.1 cm) fits the 20 000 budget; 2.7 cm is enough
    pcl = load_scan(REAL / "pcl_room_scan1.pcd")
    kept = preprocess(pcl, voxel=None, max_points=None, remove_self=False).points
    d = preprocess(pcl, voxel=None, remove_self=False).diagnostics
    assert d["voxel_auto"] and 19000 < d["n_out"] <= 20000
    assert _voxel_count(kept, d["voxel_size"] / 1.15) > 20000
    # a given voxel that leaves too many is enlarged
    c = preprocess(Scan(pts), voxel=0.01, max_points=300)
    assert c.diagnostics["n_out"] <= 300 and c.diagnostics["voxel_size"] > 0.01


def mount_ring(n=6000, seed=0):
    """Returns of a sensor's base plate: a disc 6-12 cm below it, all around."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(0.04, 0.16, n)
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-0.12, -0.06, n)]


def test_self_returns_removed():
    """A dense shell all around the sensor is dropped, with what lies inside it; the room stays."""
    room_pts = np.concatenate(list(room(floor=False).values()))
    ring = mount_ring()
    pts = np.r_[room_pts, ring]
    res = find_self_returns(pts)
    assert res["found"] and res["coverage"] >= 0.95
    assert 0.05 < res["inner"] < res["outer"] < 0.22
    out = preprocess(Scan(pts), max_points=None, voxel=None)
    d = out.diagnostics
    assert d["self_returns"]["found"]
    assert d["removed"]["self_returns"] >= 0.995 * len(ring)
    assert d["removed"]["self_returns"] <= len(ring) + 5
    assert np.count_nonzero(np.linalg.norm(out.points, axis=1) < 0.25) <= 0.005 * len(ring)
    off = preprocess(Scan(pts), max_points=None, voxel=None, remove_self=False).diagnostics
    assert off["removed"]["self_returns"] == 0 and off["self_returns"]["reason"] == "not requested"


def _box_face(dist, width, n_az_deg=0.5, seed=0):
    """A box face ``width`` wide at ``dist`` ahead (y) as the simulator scans it: 16 beams
    over +-15 deg, ``n_az_deg`` azimuth steps, 5 mm noise."""
    rng = np.random.default_rng(seed)
    half = np.arctan2(width / 2, dist)
    az = np.arange(-half, half, np.radians(n_az_deg))
    el = np.radians(np.linspace(-15, 15, 16))
    A, E = np.meshgrid(az, el)
    t = dist / (np.cos(E) * np.cos(A))
    P = np.c_[(t * np.cos(E) * np.sin(A)).ravel(), (t * np.cos(E) * np.cos(A)).ravel(),
              (t * np.sin(E)).ravel()]
    return P + rng.normal(0, 0.005, P.shape)


def test_close_docking_target_is_not_a_self_return():
    """A box face 0.5 m ahead (a narrow sector), with a wall behind, is kept, and so is a room
    seen by a 180-deg sensor: only a shell around most of the full circle counts."""
    box = _box_face(0.5, 0.4)
    wall = _box_face(3.0, 6.0, seed=1)
    pts = np.r_[box, wall]
    res = find_self_returns(pts)
    assert not res["found"] and res["coverage"] < 0.2, res
    d = preprocess(Scan(pts), max_points=None, voxel=None).diagnostics
    assert d["removed"]["self_returns"] == 0
    # the default voxel thins the box face (samples 4 mm apart along a beam, 17 mm between
    # beams) but keeps about one point per 2 cm cell of it, and its shape
    out = preprocess(Scan(pts), max_points=None).points
    near = out[np.linalg.norm(out, axis=1) < 0.7]
    assert 0.4 * len(box) < len(near) < 0.8 * len(box)
    assert np.ptp(near[:, 0]) > 0.38 and abs(np.median(near[:, 1]) - 0.5) < 0.01
    # a half circle of dense returns at 0.3 m (a 180-deg sensor against a curved hull)
    a = np.linspace(0, np.pi, 3000)
    half = np.c_[0.3 * np.cos(a), 0.3 * np.sin(a), np.zeros_like(a)]
    assert not find_self_returns(np.r_[half, wall])["found"]


def test_real_scans_self_returns():
    """The PCL scanner's base plate (all around, 0.1-0.2 m) goes; the VLP-16 frame's nearby
    objects (0.5-1 m, ranges changing with bearing, 60 % of bearings at most) stay."""
    pcl = preprocess(load_scan(REAL / "pcl_room_scan1.pcd"), voxel=None, max_points=None)
    s = pcl.diagnostics["self_returns"]
    assert s["found"] and s["coverage"] >= 0.95 and 0.08 < s["inner"] < s["outer"] < 0.25
    assert 19000 < pcl.diagnostics["removed"]["self_returns"] < 21500
    assert abs(pcl.diagnostics["floor_z"] + 1.26) < 0.02  # floor and ceiling as before
    assert abs(pcl.diagnostics["ceiling_z"] - 1.68) < 0.02
    vlp = preprocess(load_scan(REAL / "vlp16_room.pcd"), voxel=None, max_points=None)
    s = vlp.diagnostics["self_returns"]
    assert not s["found"] and 0.4 < s["coverage"] < 0.7
    assert vlp.diagnostics["n_out"] == vlp.diagnostics["n_in"]


def test_default_voxel_leaves_simulated_scans_alone():
    """The 2 cm default voxel hardly touches the simulator's sparse scans (0.5 deg steps)."""
    from sim import simulate

    lost = []
    for seed in range(5000, 5012):
        sc = simulate("random", seed=seed)
        out = preprocess(Scan(sc.points), max_points=None)
        d = out.diagnostics
        assert d["voxel_default"] and not d["self_returns"]["found"]
        lost.append(1 - d["n_out"] / d["n_in"])
    assert np.median(lost) < 0.01 and max(lost) < 0.08, lost


def test_voxel_centroids():
    p = np.array([[0.01, 0.01, 0.01], [0.03, 0.05, 0.07], [1.05, 1.05, 1.05]])
    got = voxel_downsample(p, 0.5)
    np.testing.assert_allclose(got, [[0.02, 0.03, 0.04], [1.05, 1.05, 1.05]])


def test_preprocess_everything_removed_is_input_error():
    pts = cloud(20) * 0.001
    with pytest.raises(InputError, match="points left after preprocessing"):
        preprocess(Scan(pts, source="tiny.npz"))


def test_million_points_fast():
    rng = np.random.default_rng(0)
    parts = room(seed=1, ceiling=True)
    base = np.concatenate(list(parts.values()))
    pts = np.repeat(base, 240, axis=0) + rng.normal(0, 0.003, (240 * len(base), 3))
    assert len(pts) >= 10**6
    t0 = time.perf_counter()
    out = preprocess(Scan(pts))
    dt = time.perf_counter() - t0
    assert out.diagnostics["n_out"] <= 20000
    assert out.diagnostics["floor"]["found"] and out.diagnostics["ceiling"]["found"]
    assert dt < 10.0, dt


# --------------------------------------------------------------------------
# LZF
# --------------------------------------------------------------------------


def test_lzf_known_stream():
    # "abcabcabcabc": literal "abc" then a back reference of 9 bytes, offset 3
    stream = bytes([2]) + b"abc" + bytes([(7 << 5) | 0, 9 - 2 - 7, 2])
    assert lzf_decompress(stream, 12) == b"abcabcabcabc"
    with pytest.raises(ValueError):
        lzf_decompress(stream, 11)
    with pytest.raises(ValueError):
        lzf_decompress(stream, 13)


@settings(max_examples=40, deadline=None)
@given(st.binary(max_size=2000) | st.lists(st.sampled_from([b"ab", b"\0" * 7, b"xyz"]),
                                           max_size=300).map(b"".join))
def test_lzf_round_trip(data):
    assert lzf_decompress(lzf_compress(data), len(data)) == data
    assert lzf_decompress(lzf_literal(data), len(data)) == data


# --------------------------------------------------------------------------
# property-based
# --------------------------------------------------------------------------

finite_clouds = hnp.arrays(
    np.float64,
    st.tuples(st.integers(10, 40), st.just(3)),
    elements=st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False),
).filter(lambda a: np.ptp(a, axis=0).max() > 0)

HSET = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.filter_too_much])


@HSET
@given(p=finite_clouds, sep=st.sampled_from([",", " ", "\t", ";", " , "]),
       header=st.booleans())
def test_csv_round_trip_property(tmp_path, p, sep, header):
    h = sep.join("xyz") if header else None
    path = write(tmp_path / "h.csv", csv_text(p, sep, h))
    np.testing.assert_array_equal(load_scan(path).points, p)


@HSET
@given(p=finite_clouds, enc=st.sampled_from(PCD_ENCODINGS))
def test_pcd_round_trip_property(tmp_path, p, enc):
    path = write(tmp_path / "h.pcd", pcd_bytes(xyz_fields(p, "F", 8), enc))
    np.testing.assert_array_equal(load_scan(path).points, p)


def _load_quietly(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScanWarning)
        try:
            load_scan(path)
        except InputError as exc:
            assert "\n" not in str(exc) and path.name in str(exc)


@HSET
@given(data=st.binary(min_size=1, max_size=600), ext=st.sampled_from(SUPPORTED_EXTENSIONS))
def test_random_bytes_only_input_error(tmp_path, data, ext):
    _load_quietly(write(tmp_path / f"r{ext}", data))


@HSET
@given(data=st.binary(max_size=400), enc=st.sampled_from(PCD_ENCODINGS),
       n=st.integers(1, 40))
def test_random_pcd_payload_only_input_error(tmp_path, data, enc, n):
    _load_quietly(write(tmp_path / "p.pcd", _good_pcd_header(n, enc) + data))


@HSET
@given(text=st.text(alphabet="0123456789.,;-+eE nainf#xyz\t\n", max_size=300))
def test_random_numeric_text_only_input_error(tmp_path, text):
    _load_quietly(write(tmp_path / "t.csv", text))


_BASES = {}


def _base_files():
    if not _BASES:
        p = cloud(30)
        for enc in PCD_ENCODINGS:
            _BASES[enc] = (".pcd", pcd_bytes([("i", "U", 1, np.arange(30) % 7)]
                                             + xyz_fields(p, "F", 8), enc))
        _BASES["csv"] = (".csv", csv_text(p, ",", "x,y,z").encode())
        buf = __import__("io").BytesIO()
        np.save(buf, p)
        _BASES["npy"] = (".npy", buf.getvalue())
    return _BASES


@HSET
@given(key=st.sampled_from(["ascii", "binary", "binary_compressed", "csv", "npy"]),
       muts=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=6),
       cut=st.none() | st.integers(0, 10**6))
def test_mutated_files_only_input_error(tmp_path, key, muts, cut):
    ext, data = _base_files()[key]
    b = bytearray(data)
    for pos, v in muts:
        b[pos % len(b)] = v
    if cut is not None:
        b = b[: cut % (len(b) + 1)]
    _load_quietly(write(tmp_path / f"m{ext}", bytes(b)))


@HSET
@given(data=st.binary(min_size=1, max_size=300))
def test_random_zip_members_only_input_error(tmp_path, data):
    path = tmp_path / "z.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("points.npy", data)
    _load_quietly(path)


def test_a_box_top_is_not_taken_for_the_floor():
    """A sparse sensor that sees no floor but a low box's top: the top must not become the floor
    (it would remove the box's faces below it; found on shifted scene 6050)."""
    from bayesdock.scan import Scan, preprocess
    from sim import simulate

    sc = simulate("shifted", 6050)
    pre = preprocess(Scan(sc.points), lattice_aware=True)
    assert not pre.diagnostics["floor"]["found"]
    assert pre.diagnostics["removed"]["below_floor"] == 0
    box = sc.labels == 1
    assert box.sum() > 40  # the box's returns are all still there
    kept = {tuple(p) for p in np.round(pre.points, 9)}
    assert sum(tuple(p) in kept for p in np.round(sc.points[box], 9)) >= 0.9 * box.sum()
