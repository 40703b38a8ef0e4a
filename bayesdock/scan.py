"""Reading LIDAR scans and preparing them for the mixture fit.

A *scan* is a cloud of ``N`` points in the sensor frame (sensor at the origin,
x right, y forward, z up, metres).  This module turns a file into a
:class:`Scan` (:func:`load_scan`) and cleans it for fitting
(:func:`preprocess`): near-zero returns, range cropping, self-returns, floor and
ceiling removal and voxel downsampling.

Formats (chosen by extension, case-insensitive):

``.npz``
    an array ``points`` of shape ``(N, 3)`` (another key with ``topic=``).
``.npy``
    an array of shape ``(N, 3)``, ``(N, >=4)`` (the first three columns are
    used) or a structured array with fields ``x``, ``y``, ``z``.
    Pickled (object) arrays are never loaded.
``.csv``, ``.xyz``, ``.txt``
    ``x y z`` columns separated by commas, semicolons (then a decimal comma is
    allowed) or runs of spaces/tabs; ``#`` / ``//`` comment lines; an optional
    header line of column names (columns named ``x``, ``y``, ``z`` are used,
    otherwise the first three); an optional first line holding the point count.
``.pcd``
    Point Cloud Library PCD v0.5-0.7, ``DATA ascii``, ``binary`` and
    ``binary_compressed`` (LZF, field-by-field layout), fields ``x y z`` of any
    ``TYPE``/``SIZE`` (F2/F4/F8, I/U 1-8 bytes) and ``COUNT``, other fields
    skipped, organized clouds (``HEIGHT > 1``) with NaN holes.
``.ply``
    Stanford PLY, ``ascii``, ``binary_little_endian`` and
    ``binary_big_endian``: the ``vertex`` element's ``x y z`` of any numeric
    type; other properties and elements (faces, ...) are skipped.  Own reader
    (no plyfile); counts are checked against the file size before anything
    is allocated.
``.las``, ``.laz``
    ASPRS LAS 1.0-1.4 through laspy (LAZ also needs lazrs): the optional
    ``las`` extra, ``pip install 'bayesdock[las]'``.  Scaled x, y, z.
``.bag`` (ROS 1), ``.db3`` / ``.mcap`` or a ROS 2 bag folder (holding ``metadata.yaml``)
    ``sensor_msgs/PointCloud2`` messages through rosbags: the optional
    ``ros`` extra, ``pip install 'bayesdock[ros]'``.  ``topic=`` chooses the
    topic (default: the only PointCloud2 topic) and ``index=`` the message on
    it (default 0, negative counts from the end).  Fields x, y, z are decoded
    with their datatype, offset, ``point_step``, ``row_step`` and
    ``is_bigendian`` (:func:`decode_pointcloud2`); NaN points are dropped.

Every problem with a file raises :class:`bayesdock.errors.InputError` with a
one-line message naming the file.  Rows with NaN/inf coordinates are dropped
with a :class:`ScanWarning`.

:func:`preprocess` defaults: drop returns closer than 5 cm, no range crop,
drop self-returns (a dense shell all around the sensor, :func:`find_self_returns`),
remove the floor and the ceiling when found (:func:`find_horizontal_surface`),
a 2 cm voxel grid (:data:`DEFAULT_VOXEL`: evens out the near field's ``1/r^2``
oversampling) and at most 20 000 points (a larger voxel is then chosen
automatically).  Vectorised NumPy throughout: 10^6 points take a second or two.
"""

from __future__ import annotations

import math
import os
import stat
import struct
import tempfile
import time
import tokenize
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from bayesdock._jit import njit
from bayesdock.errors import InputError

__all__ = [
    "Scan",
    "ScanWarning",
    "SUPPORTED_EXTENSIONS",
    "MAX_ABS_COORD",
    "load_scan",
    "validate_points",
    "preprocess",
    "find_horizontal_surface",
    "find_self_returns",
    "DEFAULT_VOXEL",
    "voxel_downsample",
    "save_points_npz",
    "lzf_decompress",
    "decode_pointcloud2",
    "POINTFIELD_TYPES",
    "BAG_EXTENSIONS",
]

#: file extensions :func:`load_scan` understands
SUPPORTED_EXTENSIONS = (".npz", ".npy", ".csv", ".xyz", ".txt", ".pcd", ".ply", ".las", ".laz",
                        ".bag", ".db3", ".mcap")

#: extensions read as ROS bags (besides a ROS 2 bag folder)
BAG_EXTENSIONS = (".bag", ".db3", ".mcap")

#: coordinates beyond this (metres) are taken as a unit or format error
MAX_ABS_COORD = 1.0e4

# a PCD header longer than this is not a PCD header
_MAX_PCD_HEADER = 1 << 20
# LZF: a 3-byte back reference yields at most 264 bytes
_LZF_MAX_RATIO = 88


class ScanWarning(UserWarning):
    """A scan was usable but something in it was dropped or odd."""


@dataclass
class Scan:
    """A point cloud in the sensor frame.

    Attributes
    ----------
    points : ndarray, shape (N, 3), float64, C-contiguous
        x, y, z in metres (sensor at the origin, x right, y forward, z up).
    source : str or None
        The file the points came from.
    meta : dict
        What the reader learned: ``format``, ``original_count`` (points in the
        file), ``fields``, ``dropped_nonfinite``, notes, ...
    diagnostics : dict
        Filled by :func:`preprocess` (counts removed per step, floor/ceiling
        z, voxel size, ...).
    """

    points: np.ndarray
    source: str | None = None
    meta: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self):
        pts = np.ascontiguousarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"Scan.points must have shape (N, 3), got {pts.shape}")
        self.points = pts
        if self.source is not None:
            self.source = str(self.source)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_points(self) -> int:
        """Number of points ``N``."""
        return int(self.points.shape[0])


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------


def validate_points(points, path=None, *, min_points: int = 10, what: str = "points"):
    """Check and clean an ``(N, 3)`` array of coordinates.

    Rows with a NaN or infinite coordinate are dropped (with a
    :class:`ScanWarning` saying how many).

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Numeric coordinates.
    path : str or path-like, optional
        The file they came from, for messages.
    min_points : int
        Fewest points accepted (after dropping non-finite rows).
    what : str
        How to call the points in messages.

    Returns
    -------
    points : ndarray, shape (M, 3), float64, C-contiguous
        The finite rows.
    n_dropped : int
        Rows dropped for NaN/inf.

    Raises
    ------
    InputError
        Wrong shape or dtype, no points, nothing finite, coordinates beyond
        :data:`MAX_ABS_COORD`, fewer than ``min_points`` points, or all points
        identical.
    """
    arr = np.asarray(points)
    if arr.dtype.kind not in "biuf":
        raise InputError(f"{what} have non-numeric dtype {arr.dtype}", path)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got shape {arr.shape}", path)
    n0 = int(arr.shape[0])
    if n0 == 0:
        raise InputError(f"no {what} (0 rows)", path)
    with np.errstate(invalid="ignore", over="ignore"):
        pts = np.ascontiguousarray(arr, dtype=np.float64)
    finite = np.isfinite(pts).all(axis=1)
    n_bad = int(n0 - np.count_nonzero(finite))
    if n_bad == n0:
        raise InputError(f"all {n0} {what} have NaN or infinite coordinates", path)
    if n_bad:
        pts = np.ascontiguousarray(pts[finite])
        name = f"{path}: " if path is not None else ""
        warnings.warn(
            f"{name}dropped {n_bad} of {n0} {what} with NaN or infinite coordinates",
            ScanWarning,
            stacklevel=3,
        )
    big = np.abs(pts) > MAX_ABS_COORD
    if big.any():
        n_big = int(np.count_nonzero(big.any(axis=1)))
        vmax = float(np.abs(pts).max())
        raise InputError(
            f"coordinates absurdly large: {n_big} {what} beyond {MAX_ABS_COORD:g} m "
            f"(max |coordinate| {vmax:.3g}); the units must be metres",
            path,
        )
    n = int(pts.shape[0])
    if n < min_points:
        raise InputError(
            f"too few {what}: {n} usable, at least {min_points} needed", path
        )
    if n >= 2 and float(np.ptp(pts, axis=0).max()) == 0.0:
        x, y, z = pts[0]
        raise InputError(
            f"all {n} {what} are identical (at {x:g}, {y:g}, {z:g})", path
        )
    return pts, n_bad


# --------------------------------------------------------------------------
# the entry point
# --------------------------------------------------------------------------


def _check_path(path: Path) -> int:
    """Raise InputError unless ``path`` is a readable, non-empty regular file."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            target = os.readlink(path)
            raise InputError(
                f"broken symbolic link (its target {target} does not exist)", path
            ) from None
        raise InputError("no such file", path) from None
    except PermissionError:
        raise InputError("permission denied", path) from None
    except OSError as exc:
        raise InputError(f"cannot access file ({exc.strerror or exc})", path) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError("is a directory, not a scan file", path)
    if not stat.S_ISREG(st.st_mode):
        raise InputError("not a regular file", path)
    if not os.access(path, os.R_OK):
        raise InputError("permission denied (file is not readable)", path)
    if st.st_size == 0:
        raise InputError("empty file (0 bytes)", path)
    return int(st.st_size)


def _read_bytes(path: Path) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read()
    except PermissionError:
        raise InputError("permission denied", path) from None
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror or exc})", path) from None


def load_scan(path, *, topic: str | None = None, index: int = 0,
              min_points: int = 10) -> Scan:
    """Read a scan file.

    Parameters
    ----------
    path : str or path-like
        A ``.npz``, ``.npy``, ``.csv``, ``.xyz``, ``.txt``, ``.pcd``, ``.ply``,
        ``.las``, ``.laz``, ``.bag``, ``.db3`` or ``.mcap`` file, or a ROS 2
        bag folder.
    topic : str, optional
        For ``.npz``: the array to read (default ``"points"``).  For a ROS
        bag: the PointCloud2 topic (default: the only one in the bag).  The
        other formats hold a single cloud and refuse a topic.
    index : int
        For a ROS bag: which message on the topic (0 the first, -1 the last).
        The other formats refuse any index but 0.
    min_points : int
        Fewest usable points accepted.

    Returns
    -------
    Scan
        ``points`` of shape (N, 3) with non-finite rows dropped; ``meta`` with
        ``format``, ``original_count``, ``fields``, ``dropped_nonfinite`` and
        format-specific entries.

    Raises
    ------
    InputError
        Any problem with the file (missing, a directory, unreadable, empty,
        unknown extension, malformed, truncated, wrong shape, non-numeric,
        nothing finite, absurd coordinates, too few or identical points).
    """
    p = Path(os.fspath(path))
    ext = p.suffix.lower()
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise InputError(f"the message index must be an integer, got {index!r}", p)
    index = int(index)
    bag_dir = False
    try:
        bag_dir = p.is_dir() and (p / "metadata.yaml").is_file()
    except OSError:
        pass
    if bag_dir:
        size = 0
        ext = ".ros2"
    else:
        size = _check_path(p)
    if not bag_dir and ext not in SUPPORTED_EXTENSIONS:
        raise InputError(
            f"unknown scan file extension {p.suffix or '(none)'!r}; supported: "
            + ", ".join(SUPPORTED_EXTENSIONS),
            p,
        )
    is_bag = bag_dir or ext in BAG_EXTENSIONS
    if topic is not None and ext != ".npz" and not is_bag:
        raise InputError(
            f"a topic ({topic!r}) can only be chosen in a .npz file or a ROS bag", p)
    if index != 0 and not is_bag:
        raise InputError(f"a message index ({index}) can only be chosen in a ROS bag", p)
    try:
        # signalling NaNs in binary data raise "invalid value" when cast
        with np.errstate(invalid="ignore", over="ignore"):
            if ext == ".npz":
                raw, meta = _read_npz(p, "points" if topic is None else topic)
            elif ext == ".npy":
                raw, meta = _read_npy(p, size)
            elif ext == ".pcd":
                raw, meta = _read_pcd(p)
            elif ext == ".ply":
                raw, meta = _read_ply(p)
            elif ext in (".las", ".laz"):
                raw, meta = _read_las(p, size, ext)
            elif is_bag:
                raw, meta = _read_bag(p, topic, index)
            else:
                raw, meta = _read_text(p)
            raw = np.ascontiguousarray(raw, dtype=np.float64)
    except InputError:
        raise
    except MemoryError:
        raise InputError("too large to load into memory", p) from None
    except (
        ValueError,
        OSError,
        EOFError,
        struct.error,
        zipfile.BadZipFile,
        zlib.error,
        UnicodeError,
        NotImplementedError,
    ) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {ext} file ({msg})", p) from None
    meta["format"] = "ros2" if bag_dir else ext[1:]
    meta.setdefault("original_count", int(raw.shape[0]))
    pts, n_bad = validate_points(raw, p, min_points=min_points)
    meta["dropped_nonfinite"] = n_bad
    return Scan(points=pts, source=str(p), meta=meta)


# --------------------------------------------------------------------------
# NumPy formats
# --------------------------------------------------------------------------


try:  # the .npy v3.0 header reader (utf-8 field names) is private in NumPy
    from numpy.lib._format_impl import _read_array_header as _read_npy_header_any
except ImportError:  # pragma: no cover - older NumPy
    _read_npy_header_any = getattr(np.lib.format, "_read_array_header", None)


def _npy_header(fp, path, what):
    """Read an ``.npy`` header: (shape, fortran_order, dtype, header_bytes)."""
    fmt = np.lib.format
    start = fp.tell()
    try:
        version = fmt.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(fp)
        elif version == (3, 0) and _read_npy_header_any is not None:
            shape, fortran, dtype = _read_npy_header_any(fp, version)
        else:
            raise InputError(
                f"{what} is not a valid .npy array (unsupported format version "
                f"{version[0]}.{version[1]})",
                path,
            )
    except (ValueError, EOFError, SyntaxError, TypeError, AttributeError, tokenize.TokenError,
            RecursionError, MemoryError, OverflowError) as exc:
        # numpy parses the header's dict with tokenize / ast: an unbalanced bracket
        # raises tokenize.TokenError, deep nesting RecursionError
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{what} is not a valid .npy array ({msg})", path) from None
    return shape, fortran, dtype, fp.tell() - start


def _check_npy(shape, dtype, available, path, what):
    if dtype.hasobject:
        raise InputError(
            f"{what} is an object (pickled) array; only numeric arrays are loaded "
            "(allow_pickle is off)",
            path,
        )
    need = math.prod(int(s) for s in shape) * dtype.itemsize
    if need > available:
        raise InputError(
            f"{what} is truncated: its header claims shape {tuple(shape)} "
            f"({need} bytes) but only {available} bytes of data follow",
            path,
        )


def _to_xyz(arr: np.ndarray, path, what: str, meta: dict) -> np.ndarray:
    """(N, 3), (N, >=4) or structured x/y/z -> (N, 3) numeric array."""
    if arr.dtype.names:
        names = [n.lower() for n in arr.dtype.names]
        if not all(k in names for k in "xyz"):
            raise InputError(
                f"{what} is a structured array without fields x, y, z "
                f"(fields: {', '.join(arr.dtype.names)})",
                path,
            )
        cols = [arr[arr.dtype.names[names.index(k)]] for k in "xyz"]
        for c in cols:
            if c.dtype.kind not in "biuf" or c.ndim != 1:
                raise InputError(f"{what} fields x, y, z must be numeric scalars", path)
        meta["fields"] = list(arr.dtype.names)
        meta["note"] = "structured array: fields x, y, z used"
        return np.stack(cols, axis=1).astype(np.float64)
    if arr.dtype.kind not in "biuf":
        raise InputError(f"{what} has non-numeric dtype {arr.dtype}", path)
    if arr.ndim == 2 and arr.shape[0] == 3 and arr.shape[1] > 3:
        raise InputError(
            f"{what} must have shape (N, 3), got shape {arr.shape} (it looks transposed)",
            path,
        )
    if arr.ndim != 2 or arr.shape[1] < 3:
        hint = ""
        raise InputError(
            f"{what} must have shape (N, 3), got shape {arr.shape}{hint}", path
        )
    meta["fields"] = ["x", "y", "z"]
    if arr.shape[1] > 3:
        meta["note"] = f"{arr.shape[1]} columns: the first three taken as x, y, z"
        meta["columns"] = int(arr.shape[1])
        arr = arr[:, :3]
    return arr


def _read_npy(path: Path, size: int):
    what = "the array"
    with open(path, "rb") as f:
        shape, _fortran, dtype, hlen = _npy_header(f, path, what)
    _check_npy(shape, dtype, size - hlen, path, what)
    arr = np.load(path, allow_pickle=False)
    meta = {"shape": list(arr.shape), "dtype": str(arr.dtype)}
    return _to_xyz(arr, path, what, meta), meta


def _read_npz(path: Path, key: str):
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise InputError("not a valid .npz file (not a zip archive, or truncated)",
                         path) from None
    with zf:
        members = {n[:-4] if n.endswith(".npy") else n: n for n in zf.namelist()}
        if key not in members:
            present = ", ".join(sorted(members)) or "none"
            raise InputError(
                f"no array {key!r} in the .npz (arrays present: {present})", path
            )
        info = zf.getinfo(members[key])
        what = f"array {key!r}"
        with zf.open(info) as f:
            shape, _fortran, dtype, hlen = _npy_header(f, path, what)
        _check_npy(shape, dtype, info.file_size - hlen, path, what)
    with np.load(path, allow_pickle=False) as z:
        try:
            arr = z[key]
        except ValueError as exc:
            raise InputError(f"{what} cannot be loaded ({exc})", path) from None
    meta = {"key": key, "arrays": sorted(members), "shape": list(arr.shape),
            "dtype": str(arr.dtype)}
    return _to_xyz(arr, path, what, meta), meta


# --------------------------------------------------------------------------
# text formats
# --------------------------------------------------------------------------

_COMMENT_PREFIXES = ("#", "//", "%")


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _decode_text(buf: bytes, path, what="text file") -> str:
    if b"\x00" in buf[: 1 << 16]:
        raise InputError(f"binary data (NUL bytes) in a {what}", path)
    if buf.startswith(b"\xef\xbb\xbf"):
        buf = buf[3:]
    return buf.decode("utf-8", errors="replace")


def _normaliser(delim: str):
    if delim == ";":
        return str.maketrans({";": " ", ",": "."})
    if delim == ",":
        return str.maketrans({",": " "})
    return None


def _detect_delim(line: str) -> str:
    if ";" in line:
        return ";"
    if "," in line:
        return ","
    return " "


def _parse_numeric(lines, first_lineno: int, path, ncols_expected=None):
    """Parse whitespace-separated numeric rows.

    Parameters
    ----------
    lines : list of str
        Already normalised rows (blank and ``#`` comment lines allowed).
    first_lineno : int
        File line number of ``lines[0]`` (1-based), for messages.
    ncols_expected : int, optional
        Required number of values per row.

    Returns
    -------
    ndarray, shape (M, C), float64
    """
    data = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loadtxt's "empty input" warning
            data = np.loadtxt(lines, dtype=np.float64, comments=("#", "//", "%"),
                              ndmin=2)
    except (ValueError, TypeError, OverflowError):
        data = None
    if data is not None and (ncols_expected is None or data.shape[1] == ncols_expected
                             or data.shape[0] == 0):
        return data
    # slow path: find the offending line for the message
    ncols = ncols_expected
    rows = []
    for i, line in enumerate(lines):
        body = line
        for c in _COMMENT_PREFIXES:
            j = body.find(c)
            if j >= 0:
                body = body[:j]
        toks = body.split()
        if not toks:
            continue
        lineno = first_lineno + i
        for tok in toks:
            if not _is_float(tok):
                shown = tok if len(tok) <= 20 else tok[:17] + "..."
                raise InputError(f"line {lineno}: non-numeric value {shown!r}", path)
        if ncols is None:
            ncols = len(toks)
        elif len(toks) != ncols:
            raise InputError(
                f"line {lineno}: expected {ncols} values, found {len(toks)}", path
            )
        rows.append([float(t) for t in toks])
    if data is not None:
        return data
    # every token is a Python float that loadtxt refused (e.g. "1_000")
    return np.array(rows, dtype=np.float64).reshape(len(rows), ncols or 0)


def _read_text(path: Path):
    text = _decode_text(_read_bytes(path), path)
    head = text[: 1 << 16].splitlines()
    probe = next((s for s in head
                  if s.strip() and not s.lstrip().startswith(_COMMENT_PREFIXES)),
                 next((s for s in head if s.strip()), ""))
    delim = _detect_delim(probe)
    table = _normaliser(delim)
    if table is not None:  # one pass over the whole text: delimiters -> spaces
        text = text.translate(table)
    lines = text.splitlines()
    # first content line
    idx = None
    for i, line in enumerate(lines):
        if line.strip():
            idx = i
            break
    if idx is None:
        raise InputError("contains no data (only blank lines)", path)
    meta: dict = {"delimiter": {" ": "whitespace", ",": "comma", ";": "semicolon"}[delim]}

    header = None
    start = idx
    # a header line: names, possibly behind a comment marker (CloudCompare "//X,Y,Z")
    for i in range(idx, len(lines)):
        s = lines[i].strip()
        if not s:
            continue
        bare = s
        commented = False
        for c in _COMMENT_PREFIXES:
            if bare.startswith(c):
                bare = bare[len(c):].strip()
                commented = True
                break
        toks = bare.split()
        if not toks:
            start = i + 1
            continue
        if all(_is_float(t) for t in toks) and not commented:
            start = i
            break
        names = [t.strip("\"'").lower() for t in toks]
        if commented and not all(k in names for k in "xyz"):
            start = i + 1  # an ordinary comment
            continue
        if not commented and any(_is_float(t) for t in toks) and \
                not all(k in names for k in "xyz"):
            # a data row with a bad value: leave it to the parser to report
            start = i
            break
        header = names
        start = i + 1
        break
    else:
        start = len(lines)
    if header is not None:
        meta["header"] = header
    body = lines[start:]
    count_line = None
    # an optional first line holding the number of points
    for j, s in enumerate(body):
        toks = s.split("#")[0].split()
        if not toks:
            continue
        if len(toks) == 1 and toks[0].isdigit():
            count_line = (start + j + 1, int(toks[0]))
            body = body[j + 1:]
            start = start + j + 1
        break
    if not any(s.strip() and not s.lstrip().startswith(_COMMENT_PREFIXES) for s in body):
        if header is not None or count_line is not None:
            raise InputError("header only: no data rows after the header line", path)
        raise InputError("contains no data rows (only comments)", path)
    data = _parse_numeric(body, start + 1, path)
    ncols = int(data.shape[1])
    if count_line is not None and count_line[1] != data.shape[0]:
        raise InputError(
            f"line {count_line[0]} says {count_line[1]} points but "
            f"{data.shape[0]} data rows follow",
            path,
        )
    if ncols < 3:
        raise InputError(
            f"expected at least 3 columns (x y z), found {ncols}", path
        )
    cols = [0, 1, 2]
    if header is not None:
        if all(k in header for k in "xyz"):
            cols = [header.index(k) for k in "xyz"]
            if max(cols) >= ncols:
                raise InputError(
                    f"the header names {len(header)} columns but the rows have {ncols}",
                    path,
                )
            meta["note"] = "columns named x, y, z used"
        elif ncols > 3:
            meta["note"] = "no columns named x, y, z: the first three used"
    elif ncols > 3:
        meta["note"] = f"{ncols} columns: the first three taken as x, y, z"
    meta["columns"] = ncols
    meta["fields"] = header if header is not None else ["x", "y", "z"][:ncols] + [
        f"c{k}" for k in range(3, ncols)]
    return data[:, cols], meta


# --------------------------------------------------------------------------
# PCD
# --------------------------------------------------------------------------


@njit
def _lzf_kernel(src, dst):  # pragma: no cover - compiled
    """LZF-decompress ``src`` into ``dst``; bytes written or a negative error.

    -1: output overflow, -2: input ends inside an instruction, -3: back
    reference before the start of the output.
    """
    n = src.shape[0]
    m = dst.shape[0]
    ip = 0
    op = 0
    while ip < n:
        ctrl = np.int64(src[ip])
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if ip + length > n:
                return -2
            if op + length > m:
                return -1
            for k in range(length):
                dst[op + k] = src[ip + k]
            op += length
            ip += length
        else:
            length = ctrl >> 5
            ref = op - ((ctrl & 0x1F) << 8) - 1
            if length == 7:
                if ip >= n:
                    return -2
                length += np.int64(src[ip])
                ip += 1
            if ip >= n:
                return -2
            ref -= np.int64(src[ip])
            ip += 1
            length += 2
            if ref < 0:
                return -3
            if op + length > m:
                return -1
            for k in range(length):
                dst[op + k] = dst[ref + k]
            op += length
    return op


def lzf_decompress(data: bytes, out_size: int) -> bytes:
    """Decompress an LZF stream (liblzf format, as in PCD ``binary_compressed``).

    Parameters
    ----------
    data : bytes
        The compressed stream.
    out_size : int
        The exact decompressed size.

    Returns
    -------
    bytes
        ``out_size`` bytes.

    Raises
    ------
    ValueError
        If the stream is corrupt or does not decompress to exactly
        ``out_size`` bytes.
    """
    if out_size > _LZF_MAX_RATIO * len(data) + 8:
        raise ValueError(
            f"{len(data)} compressed bytes cannot expand to {out_size} bytes"
        )
    src = np.frombuffer(data, dtype=np.uint8)
    dst = np.empty(out_size, dtype=np.uint8)
    if src.size == 0:
        if out_size:
            raise ValueError("empty LZF stream")
        return b""
    n = int(_lzf_kernel(src, dst))
    if n == -1:
        raise ValueError(f"LZF data expand beyond the stated {out_size} bytes")
    if n == -2:
        raise ValueError("LZF data end in the middle of an instruction")
    if n == -3:
        raise ValueError("LZF data hold an invalid back reference")
    if n != out_size:
        raise ValueError(f"LZF data expand to {n} bytes, not the stated {out_size}")
    return dst.tobytes()


_PCD_KEYS = ("VERSION", "FIELDS", "COLUMNS", "SIZE", "TYPE", "COUNT", "WIDTH",
             "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_TYPES = {("F", 2): "<f2", ("F", 4): "<f4", ("F", 8): "<f8",
              ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
              ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


def _pcd_int(vals, key, path, lineno, minimum=0):
    if len(vals) != 1:
        raise InputError(f"PCD header line {lineno}: {key} needs one integer", path)
    try:
        v = int(vals[0])
    except ValueError:
        raise InputError(
            f"PCD header line {lineno}: {key} {vals[0]!r} is not an integer", path
        ) from None
    if v < minimum:
        raise InputError(f"PCD header line {lineno}: {key} {v} is out of range", path)
    return v


def _parse_pcd_header(buf: bytes, path):
    """Parse the header; returns (header dict, offset of the data)."""
    hdr: dict = {}
    pos = 0
    lineno = 0
    limit = min(len(buf), _MAX_PCD_HEADER)
    while True:
        if pos >= limit:
            if hdr:
                raise InputError("PCD header has no DATA line", path)
            raise InputError("not a PCD file (no header)", path)
        end = buf.find(b"\n", pos, limit)
        if end < 0:
            end = limit
            nxt = limit
        else:
            nxt = end + 1
        raw = buf[pos:end]
        pos = nxt
        lineno += 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise InputError(
                f"not a PCD header: non-text bytes on line {lineno} before the DATA line",
                path,
            ) from None
        if not line or line.startswith("#"):
            continue
        if not line.replace("\t", " ").isprintable():
            raise InputError(
                f"not a PCD header: binary data on line {lineno} before the DATA line",
                path,
            )
        toks = line.split()
        key = toks[0].upper()
        vals = toks[1:]
        if key not in _PCD_KEYS:
            raise InputError(
                f"not a PCD header: unexpected {toks[0][:20]!r} on line {lineno}", path
            )
        if key == "COLUMNS":
            key = "FIELDS"
        if key in hdr:
            raise InputError(f"PCD header line {lineno}: {key} given twice", path)
        if key in ("WIDTH", "HEIGHT"):
            hdr[key] = _pcd_int(vals, key, path, lineno, minimum=0)
        elif key == "POINTS":
            hdr[key] = _pcd_int(vals, key, path, lineno, minimum=0)
        elif key == "DATA":
            if len(vals) != 1:
                raise InputError(f"PCD header line {lineno}: DATA needs one value", path)
            enc = vals[0].lower()
            if enc not in ("ascii", "binary", "binary_compressed"):
                raise InputError(
                    f"unknown PCD DATA encoding {vals[0][:30]!r} (ascii, binary or "
                    "binary_compressed)",
                    path,
                )
            hdr[key] = enc
            return hdr, pos
        else:
            hdr[key] = vals


def _pcd_layout(hdr: dict, path):
    """Fields, numpy dtypes and counts from the header, with consistency checks."""
    if "FIELDS" not in hdr or not hdr["FIELDS"]:
        raise InputError("PCD header has no FIELDS line", path)
    fields = hdr["FIELDS"]
    nf = len(fields)
    sizes_t = hdr.get("SIZE")
    if sizes_t is None:
        raise InputError("PCD header has no SIZE line", path)
    types_t = hdr.get("TYPE")
    counts_t = hdr.get("COUNT", ["1"] * nf)
    for key, vals in (("SIZE", sizes_t), ("TYPE", types_t), ("COUNT", counts_t)):
        if vals is not None and len(vals) != nf:
            raise InputError(
                f"PCD field count mismatch: {key} has {len(vals)} entries but FIELDS "
                f"has {nf}",
                path,
            )
    try:
        sizes = [int(s) for s in sizes_t]
        counts = [int(c) for c in counts_t]
    except ValueError:
        raise InputError("PCD SIZE and COUNT must be integers", path) from None
    if types_t is None:  # PCD v0.5: no TYPE line; floats
        types_t = ["F"] * nf
    dtypes = []
    for name, t, s, c in zip(fields, types_t, sizes, counts):
        code = _PCD_TYPES.get((t.upper(), s))
        if code is None:
            raise InputError(
                f"unsupported PCD TYPE/SIZE {t}{s} for field {name!r}", path
            )
        if c < 1 or c > 1 << 20:
            raise InputError(f"bad PCD COUNT {c} for field {name!r}", path)
        dtypes.append(np.dtype(code))
    lower = [f.lower() for f in fields]
    missing = [k for k in "xyz" if k not in lower]
    if missing:
        raise InputError(
            f"PCD has no field{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(fields: {' '.join(fields)})",
            path,
        )
    # points
    width, height, npts = hdr.get("WIDTH"), hdr.get("HEIGHT"), hdr.get("POINTS")
    if width is None and npts is None:
        raise InputError("PCD header has neither WIDTH nor POINTS", path)
    if height is None:
        height = 1
    if width is None:
        width = npts if height == 1 else None
        if width is None:
            raise InputError("PCD header has HEIGHT but no WIDTH", path)
    if npts is None:
        npts = width * height
    if width * height != npts:
        raise InputError(
            f"PCD header inconsistent: WIDTH {width} x HEIGHT {height} = "
            f"{width * height} but POINTS {npts}",
            path,
        )
    if npts == 0:
        raise InputError("PCD header says 0 points", path)
    return fields, lower, dtypes, counts, sizes, width, height, npts


def _read_pcd(path: Path):
    buf = _read_bytes(path)
    hdr, off = _parse_pcd_header(buf, path)
    fields, lower, dtypes, counts, sizes, width, height, npts = _pcd_layout(hdr, path)
    enc = hdr["DATA"]
    point_size = sum(s * c for s, c in zip(sizes, counts))
    meta = {
        "fields": list(fields),
        "pcd_version": " ".join(hdr.get("VERSION", [])) or None,
        "encoding": enc,
        "width": width,
        "height": height,
        "organized": height > 1,
        "original_count": npts,
    }
    if "VIEWPOINT" in hdr:
        meta["viewpoint"] = hdr["VIEWPOINT"]
    data = memoryview(buf)[off:]
    avail = len(data)
    xyz_idx = [lower.index(k) for k in "xyz"]
    if avail == 0 or (enc == "ascii" and not bytes(data).strip()):
        raise InputError(
            f"header only: no point data after the DATA line (header claims {npts} points)",
            path,
        )
    if enc == "ascii":
        text = _decode_text(bytes(data), path, "PCD ascii body")
        lines = text.splitlines()
        first = buf[:off].count(b"\n") + 1
        nvals = sum(counts)
        # only parse the lines needed: never more than the claim (plus trailing)
        rows = _parse_numeric(lines, first, path, ncols_expected=nvals)
        if rows.shape[0] < npts:
            raise InputError(
                f"PCD header claims {npts} points but the data has only {rows.shape[0]} rows",
                path,
            )
        if rows.shape[0] > npts:
            meta["note"] = f"{rows.shape[0] - npts} rows beyond POINTS ignored"
            rows = rows[:npts]
        col0 = np.cumsum([0] + counts[:-1])
        out = rows[:, [int(col0[i]) for i in xyz_idx]]
        return out, meta
    if enc == "binary":
        need = npts * point_size
        if avail < need:
            raise InputError(
                f"truncated binary PCD: header claims {npts} points ({need} bytes) but "
                f"only {avail} bytes of data follow",
                path,
            )
        if avail > need:
            meta["trailing_bytes"] = avail - need
        names = [f"f{i}" for i in range(len(fields))]
        dt = np.dtype([(nm, d, (c,)) if c > 1 else (nm, d)
                       for nm, d, c in zip(names, dtypes, counts)])
        assert dt.itemsize == point_size
        arr = np.frombuffer(data, dtype=dt, count=npts)
        cols = []
        for i in xyz_idx:
            col = arr[names[i]]
            cols.append(col[:, 0] if col.ndim == 2 else col)
        return np.stack(cols, axis=1).astype(np.float64), meta
    # binary_compressed
    if avail < 8:
        raise InputError(
            f"truncated binary_compressed PCD: {avail} bytes after the header, the 8-byte "
            "size prefix is incomplete",
            path,
        )
    comp, uncomp = struct.unpack("<II", data[:8])
    need = npts * point_size
    if comp > avail - 8:
        raise InputError(
            f"truncated binary_compressed PCD: compressed size {comp} bytes but only "
            f"{avail - 8} bytes follow",
            path,
        )
    if uncomp != need:
        raise InputError(
            f"bad binary_compressed PCD sizes: uncompressed size {uncomp} bytes, but "
            f"{npts} points x {point_size} bytes = {need}",
            path,
        )
    if need > _LZF_MAX_RATIO * comp + 8:
        raise InputError(
            f"bad binary_compressed PCD sizes: {comp} compressed bytes cannot hold "
            f"{npts} points ({need} bytes)",
            path,
        )
    meta["compressed_bytes"] = int(comp)
    try:
        raw = lzf_decompress(bytes(data[8:8 + comp]), uncomp)
    except ValueError as exc:
        raise InputError(f"corrupt binary_compressed PCD: {exc}", path) from None
    # field-by-field layout: all points' values of field 0, then field 1, ...
    offsets = np.cumsum([0] + [npts * s * c for s, c in zip(sizes, counts)])
    cols = []
    for i in xyz_idx:
        a = np.frombuffer(raw, dtype=dtypes[i], count=npts * counts[i],
                          offset=int(offsets[i]))
        cols.append(a[:: counts[i]] if counts[i] > 1 else a)
    return np.stack(cols, axis=1).astype(np.float64), meta


# --------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------

# a PLY header longer than this is not a PLY header
_MAX_PLY_HEADER = 1 << 20
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _PlyElement:
    name: str
    count: int
    lineno: int
    # (name, dtype) for scalars, (name, count dtype, item dtype) for lists
    props: list = field(default_factory=list)

    @property
    def has_list(self) -> bool:
        return any(len(p) == 3 for p in self.props)


def _parse_ply_header(buf: bytes, path):
    """Parse a PLY header: (format, elements, comments, offset of the body)."""
    if not (buf.startswith(b"ply\n") or buf.startswith(b"ply\r\n")):
        raise InputError("not a PLY file (it does not start with the line 'ply')", path)
    end = buf.find(b"end_header", 0, _MAX_PLY_HEADER)
    if end < 0:
        if len(buf) >= _MAX_PLY_HEADER:
            raise InputError(f"PLY header has no end_header line in its first "
                             f"{_MAX_PLY_HEADER} bytes", path)
        raise InputError("PLY header has no end_header line (truncated header?)", path)
    nl = buf.find(b"\n", end)
    if nl < 0:
        raise InputError("PLY header ends without a newline after end_header", path)
    if buf[end:nl].strip() != b"end_header":
        raise InputError("PLY header: unexpected text after end_header", path)
    try:
        head = buf[:end].decode("ascii")
    except UnicodeDecodeError:
        raise InputError("PLY header holds non-ASCII bytes", path) from None
    fmt = None
    elements: list[_PlyElement] = []
    comments = []
    for lineno, raw in enumerate(head.splitlines()[1:], start=2):
        line = raw.strip()
        if not line:
            continue
        toks = line.split()
        key = toks[0]
        if key in ("comment", "obj_info"):
            comments.append(line[len(key):].strip())
            continue
        if key == "format":
            if fmt is not None:
                raise InputError(f"PLY header line {lineno}: format given twice", path)
            if len(toks) != 3 or toks[1] not in _PLY_FORMATS:
                raise InputError(
                    f"PLY header line {lineno}: bad format line {line[:60]!r} (ascii, "
                    "binary_little_endian or binary_big_endian, version 1.0)", path)
            if toks[2] not in ("1.0", "1"):
                raise InputError(f"PLY header line {lineno}: unsupported PLY version "
                                 f"{toks[2][:20]!r} (1.0)", path)
            fmt = toks[1]
            continue
        if fmt is None:
            raise InputError(f"PLY header line {lineno}: {key[:20]!r} before the format line",
                             path)
        if key == "element":
            if len(toks) != 3:
                raise InputError(f"PLY header line {lineno}: element needs a name and a count",
                                 path)
            try:
                count = int(toks[2])
            except ValueError:
                raise InputError(f"PLY header line {lineno}: element count {toks[2][:20]!r} "
                                 "is not an integer", path) from None
            if count < 0:
                raise InputError(f"PLY header line {lineno}: element count {count} is negative",
                                 path)
            if any(e.name == toks[1] for e in elements):
                raise InputError(f"PLY header line {lineno}: element {toks[1]!r} given twice",
                                 path)
            elements.append(_PlyElement(toks[1], count, lineno))
            continue
        if key == "property":
            if not elements:
                raise InputError(f"PLY header line {lineno}: property before any element", path)
            el = elements[-1]
            if len(toks) == 5 and toks[1] == "list":
                ct, it, name = toks[2], toks[3], toks[4]
                for t in (ct, it):
                    if t not in _PLY_TYPES:
                        raise InputError(f"PLY header line {lineno}: unknown property type "
                                         f"{t[:20]!r}", path)
                if _PLY_TYPES[ct][0] == "f":
                    raise InputError(f"PLY header line {lineno}: list count type {ct} is not "
                                     "an integer type", path)
                prop = (name, _PLY_TYPES[ct], _PLY_TYPES[it])
            elif len(toks) == 3 and toks[1] != "list":
                if toks[1] not in _PLY_TYPES:
                    raise InputError(f"PLY header line {lineno}: unknown property type "
                                     f"{toks[1][:20]!r}", path)
                prop = (toks[2], _PLY_TYPES[toks[1]])
            else:
                raise InputError(f"PLY header line {lineno}: bad property line "
                                 f"{line[:60]!r}", path)
            if any(p[0] == prop[0] for p in el.props):
                raise InputError(f"PLY header line {lineno}: property {prop[0]!r} given twice "
                                 f"in element {el.name!r}", path)
            el.props.append(prop)
            continue
        raise InputError(f"PLY header line {lineno}: unexpected {key[:20]!r}", path)
    if fmt is None:
        raise InputError("PLY header has no format line", path)
    return fmt, elements, comments, nl + 1


def _ply_scalar_dtype(el: _PlyElement, order: str) -> np.dtype:
    return np.dtype([(f"p{i}", order + p[1]) for i, p in enumerate(el.props)])


def _ply_walk_binary(data, off: int, el: _PlyElement, order: str, path, keep=None):
    """Walk ``el.count`` records that hold list properties; returns (end offset, columns).

    ``keep``: indices of scalar properties whose values are collected.
    """
    n_avail = len(data)
    # every record takes at least this many bytes: check before any allocation
    min_rec = sum(np.dtype(p[1]).itemsize for p in el.props)
    if el.count * min_rec > n_avail - off:
        raise InputError(
            f"truncated PLY: element {el.name!r} claims {el.count} records (at least "
            f"{el.count * min_rec} bytes) but only {n_avail - off} bytes follow", path)
    keep = keep or []
    cols = {i: np.empty(el.count) for i in keep}
    structs = [(struct.Struct(order + np.dtype(p[1]).char), None if len(p) == 2 else
                np.dtype(p[2]).itemsize) for p in el.props]
    for r in range(el.count):
        for i, (st, item) in enumerate(structs):
            if off + st.size > n_avail:
                raise InputError(f"truncated PLY: element {el.name!r} ends inside record {r}",
                                 path)
            (v,) = st.unpack_from(data, off)
            off += st.size
            if item is None:
                if i in cols:
                    cols[i][r] = v
            else:
                if v < 0:
                    raise InputError(f"corrupt PLY: negative list length {v} in element "
                                     f"{el.name!r} record {r}", path)
                off += int(v) * item
        if off > n_avail:
            raise InputError(f"truncated PLY: element {el.name!r} ends inside record {r}", path)
    return off, cols


def _read_ply(path: Path):
    buf = _read_bytes(path)
    fmt, elements, comments, off = _parse_ply_header(buf, path)
    names = [e.name for e in elements]
    vi = next((i for i, e in enumerate(elements) if e.name.lower() == "vertex"), None)
    if vi is None:
        raise InputError("PLY has no 'vertex' element (elements: "
                         f"{', '.join(names) or 'none'})", path)
    vert = elements[vi]
    pnames = [p[0] for p in vert.props]
    lower = [n.lower() for n in pnames]
    missing = [k for k in "xyz" if k not in lower]
    if missing:
        raise InputError(
            f"PLY vertex element has no propert{'ies' if len(missing) > 1 else 'y'} "
            f"{', '.join(missing)} (properties: {' '.join(pnames) or 'none'})", path)
    xyz_idx = [lower.index(k) for k in "xyz"]
    for i in xyz_idx:
        if len(vert.props[i]) == 3:
            raise InputError(f"PLY vertex property {pnames[i]!r} is a list, not a number", path)
    if vert.count == 0:
        raise InputError("PLY header says 0 vertices", path)
    meta = {"fields": pnames, "encoding": fmt, "elements": {e.name: e.count for e in elements},
            "original_count": vert.count}
    if comments:
        meta["comments"] = comments[:10]
    body = memoryview(buf)[off:]
    if len(body) == 0:
        raise InputError(f"header only: no data after end_header (header claims "
                         f"{vert.count} vertices)", path)
    if fmt == "ascii":
        return _read_ply_ascii(buf, off, elements, vi, xyz_idx, path), meta
    order = _PLY_FORMATS[fmt]
    pos = 0
    for el in elements[:vi]:  # skip what comes before the vertices
        if el.has_list:
            pos, _ = _ply_walk_binary(body, pos, el, order, path)
        else:
            need = el.count * _ply_scalar_dtype(el, order).itemsize
            if need > len(body) - pos:
                raise InputError(
                    f"truncated PLY: element {el.name!r} claims {el.count} records "
                    f"({need} bytes) but only {len(body) - pos} bytes follow", path)
            pos += need
    if vert.has_list:
        _, cols = _ply_walk_binary(body, pos, vert, order, path, keep=xyz_idx)
        return np.stack([cols[i] for i in xyz_idx], axis=1), meta
    dt = _ply_scalar_dtype(vert, order)
    need = vert.count * dt.itemsize
    avail = len(body) - pos
    if need > avail:
        raise InputError(
            f"truncated binary PLY: header claims {vert.count} vertices ({need} bytes) but "
            f"only {avail} bytes of vertex data follow", path)
    arr = np.frombuffer(body, dtype=dt, count=vert.count, offset=pos)
    return np.stack([arr[f"p{i}"] for i in xyz_idx], axis=1).astype(np.float64), meta


def _read_ply_ascii(buf: bytes, off: int, elements, vi: int, xyz_idx, path):
    """ASCII PLY body: one record per line."""
    text = _decode_text(bytes(buf[off:]), path, "PLY ascii body")
    lines = text.splitlines()
    first = buf[:off].count(b"\n") + 1  # file line number of lines[0]
    pos = 0
    for el in elements[:vi]:
        if el.count > len(lines) - pos:
            raise InputError(
                f"truncated PLY: element {el.name!r} claims {el.count} lines but only "
                f"{len(lines) - pos} lines follow", path)
        pos += el.count
    vert = elements[vi]
    if vert.count > len(lines) - pos:
        raise InputError(
            f"truncated ascii PLY: header claims {vert.count} vertices but only "
            f"{len(lines) - pos} lines of data follow", path)
    rows = lines[pos:pos + vert.count]
    if not vert.has_list:
        data = _parse_numeric(rows, first + pos, path, ncols_expected=len(vert.props))
        if data.shape[0] != vert.count:
            raise InputError(
                f"ascii PLY: header claims {vert.count} vertices but {data.shape[0]} of the "
                f"{vert.count} vertex lines hold values (blank or comment lines?)", path)
        return data[:, xyz_idx]
    out = np.empty((vert.count, 3))
    for r, line in enumerate(rows):
        toks = line.split()
        vals = []
        t = 0
        try:
            for p in vert.props:
                if len(p) == 2:
                    vals.append(float(toks[t]))
                    t += 1
                else:
                    n = int(toks[t])
                    if n < 0:
                        raise ValueError
                    vals.append(None)
                    t += 1 + n
            if t != len(toks):
                raise ValueError
        except (ValueError, IndexError):
            raise InputError(f"line {first + pos + r}: bad PLY vertex record", path) from None
        out[r] = [vals[i] for i in xyz_idx]
    return out


# --------------------------------------------------------------------------
# LAS / LAZ (optional: the 'las' extra, laspy + lazrs)
# --------------------------------------------------------------------------


def _missing_extra(ext: str, extra: str, path):
    what = "a ROS bag" if extra == "ros" else ext
    return InputError(
        f"reading {what} needs the {extra!r} extra: pip install 'bayesdock[{extra}]'", path
    )


def _check_las_header(path: Path, size: int, ext: str) -> None:
    """Validate the LAS public header block before laspy sees it.

    laspy walks the claimed number of VLRs and points; hostile counts would
    make it loop for minutes or allocate gigabytes, so they are checked
    against the file size here first.
    """
    with open(path, "rb") as f:
        h = f.read(375)
    kind = ext[1:].upper()
    if len(h) < 227:
        raise InputError(f"not a {kind} file: {len(h)} bytes, shorter than a LAS header "
                         "(227 bytes)", path)
    if h[:4] != b"LASF":
        raise InputError(f"not a {kind} file (no LASF signature)", path)
    major, minor = h[24], h[25]
    if major != 1 or minor > 4:
        raise InputError(f"unsupported LAS version {major}.{minor} (1.0-1.4)", path)
    hsize, start, n_vlr = struct.unpack_from("<HII", h, 94)
    fmt_byte, rec = struct.unpack_from("<BH", h, 104)
    (n,) = struct.unpack_from("<I", h, 107)
    if minor >= 4 and len(h) >= 255:
        (n14,) = struct.unpack_from("<Q", h, 247)
        n = n14 or n
    if not 227 <= hsize <= start <= size:
        raise InputError(
            f"bad LAS header: header size {hsize}, point data offset {start}, file size "
            f"{size}", path)
    if n_vlr * 54 > start - hsize:
        raise InputError(
            f"bad LAS header: {n_vlr} VLRs cannot fit in the {start - hsize} bytes before "
            "the point data", path)
    if n == 0:
        raise InputError("LAS header says 0 points", path)
    compressed = bool(fmt_byte & 0xC0)
    if not compressed and start + n * rec > size:
        raise InputError(
            f"truncated LAS: header claims {n} points ({n * rec} bytes from offset {start}) "
            f"but the file has {size} bytes", path)
    if compressed and n > 100 * (size - start):
        raise InputError(f"bad LAZ header: {size - start} bytes of point data cannot hold "
                         f"{n} points", path)


def _read_las(path: Path, size: int, ext: str):
    try:
        import laspy
    except ImportError:
        raise _missing_extra(ext, "las", path) from None
    _check_las_header(path, size, ext)
    try:
        with laspy.open(path) as f:
            hdr = f.header
            n = int(hdr.point_count)
            rec = int(hdr.point_format.size)
            compressed = bool(getattr(hdr, "are_points_compressed", ext == ".laz"))
            if compressed and not laspy.LazBackend.detect_available():
                raise _missing_extra(ext, "las", path)
            start = int(hdr.offset_to_point_data)
            if n == 0:
                raise InputError("LAS header says 0 points", path)
            if not compressed and start + n * rec > size:
                raise InputError(
                    f"truncated LAS: header claims {n} points ({n * rec} bytes from offset "
                    f"{start}) but the file has {size} bytes", path)
            if compressed and n * rec > 1000 * size:
                raise InputError(
                    f"bad LAZ header: {size} bytes cannot hold {n} points", path)
            las = f.read()
            pts = np.stack([np.asarray(las.x, dtype=np.float64),
                            np.asarray(las.y, dtype=np.float64),
                            np.asarray(las.z, dtype=np.float64)], axis=1)
            meta = {
                "fields": list(las.point_format.dimension_names),
                "las_version": str(hdr.version),
                "point_format": int(hdr.point_format.id),
                "compressed": compressed,
                "original_count": n,
            }
    except (InputError, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - laspy/lazrs raise many kinds
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {ext} file ({msg[:200]})", path) from None
    if pts.shape[0] < n:
        raise InputError(
            f"truncated {ext[1:].upper()}: header claims {n} points but only "
            f"{pts.shape[0]} could be read", path)
    return pts, meta


# --------------------------------------------------------------------------
# ROS bags with sensor_msgs/PointCloud2 (optional: the 'ros' extra, rosbags)
# --------------------------------------------------------------------------

#: sensor_msgs/PointField datatypes -> NumPy type codes (byte order added later)
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def decode_pointcloud2(*, height, width, fields, point_step, row_step, is_bigendian, data,
                       path=None) -> np.ndarray:
    """Decode the x, y, z of a ``sensor_msgs/PointCloud2`` message.

    Parameters
    ----------
    height, width : int
        Rows and points per row (``height > 1``: an organized cloud).
    fields : sequence of (name, offset, datatype, count)
        The message's ``PointField`` entries (datatype 1..8: INT8, UINT8,
        INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64).
    point_step, row_step : int
        Bytes per point and per row.
    is_bigendian : bool
    data : bytes-like
        ``height * row_step`` bytes (at least ``(height - 1) * row_step +
        width * point_step``).
    path : optional
        For messages.

    Returns
    -------
    ndarray, shape (height * width, 3), float64
        Invalid (NaN) points are kept; :func:`validate_points` drops them.

    Raises
    ------
    InputError
        Missing x/y/z, unknown datatypes, fields beyond ``point_step``, rows
        beyond ``row_step``, or fewer data bytes than the layout needs.
    """
    height, width = int(height), int(width)
    point_step, row_step = int(point_step), int(row_step)
    if height < 0 or width < 0 or height * width == 0:
        raise InputError(f"PointCloud2 message holds no points (width {width}, height "
                         f"{height})", path)
    byname = {}
    for name, off, dt, cnt in fields:
        byname.setdefault(str(name).lower(), (str(name), int(off), int(dt), int(cnt)))
    missing = [k for k in "xyz" if k not in byname]
    if missing:
        raise InputError(
            f"PointCloud2 has no field{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(fields: {' '.join(str(f[0]) for f in fields) or 'none'})", path)
    order = ">" if is_bigendian else "<"
    specs = []
    for k in "xyz":
        name, off, dt, cnt = byname[k]
        if dt not in POINTFIELD_TYPES:
            raise InputError(f"PointCloud2 field {name!r} has unknown datatype {dt}", path)
        d = np.dtype(order + POINTFIELD_TYPES[dt])
        if off < 0 or off + d.itemsize > point_step:
            raise InputError(
                f"PointCloud2 field {name!r} (offset {off}, {d.itemsize} bytes) lies beyond "
                f"point_step {point_step}", path)
        specs.append((off, d))
    if row_step < width * point_step:
        raise InputError(
            f"PointCloud2 row_step {row_step} is smaller than width {width} x point_step "
            f"{point_step}", path)
    buf = memoryview(data).cast("B") if not isinstance(data, np.ndarray) else \
        np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    nbytes = int(buf.nbytes if isinstance(buf, np.ndarray) else len(buf))
    need = (height - 1) * row_step + width * point_step
    if nbytes < need:
        raise InputError(
            f"truncated PointCloud2: {height} x {width} points need {need} bytes "
            f"(row_step {row_step}, point_step {point_step}) but data has {nbytes}", path)
    cols = []
    for off, d in specs:
        a = np.ndarray(shape=(height, width), dtype=d, buffer=buf, offset=off,
                       strides=(row_step, point_step))
        cols.append(a.reshape(-1).astype(np.float64))
    return np.stack(cols, axis=1)


def _is_pointcloud2(msgtype: str) -> bool:
    return msgtype.replace("/msg/", "/") == "sensor_msgs/PointCloud2"


def _read_bag(path: Path, topic: str | None, index: int):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise _missing_extra(".bag", "ros", path) from None
    is_dir = path.is_dir()
    kind = "ROS 2 bag" if is_dir or path.suffix.lower() != ".bag" else "ROS 1 bag"
    try:
        # ROS 2 bags before Iron carry no message definitions: use Humble's
        store = get_typestore(Stores.ROS2_HUMBLE)
        with AnyReader([path], default_typestore=store) as reader:
            conns = list(reader.connections)
            present = {}
            for c in conns:
                present.setdefault(c.topic, c.msgtype)
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(present.items())) or "none"
            clouds = sorted(t for t, m in present.items() if _is_pointcloud2(m))
            if topic is None:
                if not clouds:
                    raise InputError(
                        f"{kind} has no sensor_msgs/PointCloud2 topic (topics: {listing})", path)
                if len(clouds) > 1:
                    raise InputError(
                        f"{kind} has {len(clouds)} PointCloud2 topics, choose one with topic= "
                        f"(PointCloud2 topics: {', '.join(clouds)})", path)
                topic = clouds[0]
            elif topic not in present:
                raise InputError(f"no topic {topic!r} in the {kind} (topics: {listing})", path)
            elif not _is_pointcloud2(present[topic]):
                raise InputError(
                    f"topic {topic!r} holds {present[topic]}, not sensor_msgs/PointCloud2 "
                    f"(PointCloud2 topics: {', '.join(clouds) or 'none'})", path)
            sel = [c for c in conns if c.topic == topic]
            n_msgs = sum(int(c.msgcount) for c in sel)
            i = index + n_msgs if index < 0 else index
            if not 0 <= i < n_msgs:
                raise InputError(
                    f"message index {index} out of range: topic {topic!r} has {n_msgs} "
                    f"message{'s' if n_msgs != 1 else ''}", path)
            found = None
            for j, (conn, stamp, raw) in enumerate(reader.messages(connections=sel)):
                if j == i:
                    found = (conn, stamp, raw)
                    break
            if found is None:
                raise InputError(
                    f"message index {index} out of range: topic {topic!r} yields fewer "
                    f"messages than its count {n_msgs}", path)
            conn, stamp, raw = found
            msg = reader.deserialize(raw, conn.msgtype)
    except (InputError, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags/sqlite/mcap/yaml raise many kinds
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {kind} ({msg[:200]})", path) from None
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    try:
        pts = decode_pointcloud2(height=msg.height, width=msg.width, fields=fields,
                                 point_step=msg.point_step, row_step=msg.row_step,
                                 is_bigendian=bool(msg.is_bigendian), data=msg.data)
    except InputError as exc:
        raise InputError(f"topic {topic!r} message {i}: {exc}", path) from None
    header = getattr(msg, "header", None)
    meta = {
        "bag": "ros2" if kind.startswith("ROS 2") else "ros1",
        "topic": topic,
        "index": i,
        "n_messages": n_msgs,
        "topics": present,
        "msgtype": conn.msgtype,
        "timestamp_ns": int(stamp),
        "frame_id": getattr(header, "frame_id", None),
        "fields": [f[0] for f in fields],
        "width": int(msg.width),
        "height": int(msg.height),
        "organized": int(msg.height) > 1,
        "is_dense": bool(msg.is_dense),
        "original_count": int(msg.width) * int(msg.height),
    }
    return pts, meta


# --------------------------------------------------------------------------
# preprocessing
# --------------------------------------------------------------------------


# the "column" test of find_horizontal_surface: xy cell (m), gap and height above
_COLUMN_CELL, _COLUMN_GAP, _COLUMN_HEIGHT = 0.25, 0.10, 0.6


def _covered(points: np.ndarray, cell: float, lo: float, hi: float):
    """Per point: does its xy cell hold another point ``lo``..``hi`` above / below it?

    Walls are *covered* (their other scan lines lie straight above and
    below); floor points seen in open space have nothing just above them,
    ceiling points nothing just below.  Vectorised: one sort of (cell, z) keys.

    Returns
    -------
    above, below : ndarray of bool, shape (N,)
    """
    n = points.shape[0]
    z = points[:, 2]
    c = np.floor(points[:, :2] / cell).astype(np.int64)
    c -= c.min(axis=0)
    ckey = c[:, 0] * (int(c[:, 1].max()) + 1) + c[:, 1]
    _, rank = np.unique(ckey, return_inverse=True)
    z0 = float(z.min())
    span = float(z.max()) - z0 + hi + 1.0
    key = rank.reshape(-1) * span + (z - z0)
    order = np.argsort(key)
    ks = key[order]
    j = np.searchsorted(ks, ks + lo, side="right")
    up = (j < n) & (ks[np.minimum(j, n - 1)] <= ks + hi)
    j = np.searchsorted(ks, ks - lo, side="left") - 1
    down = (j >= 0) & (ks[np.maximum(j, 0)] >= ks - hi)
    above = np.empty(n, dtype=bool)
    below = np.empty(n, dtype=bool)
    above[order] = up
    below[order] = down
    return above, below


def find_horizontal_surface(
    points: np.ndarray,
    side: str = "floor",
    *,
    bin_width: float = 0.01,
    half_thickness: float = 0.03,
    min_fraction: float = 0.01,
    min_count: int = 15,
    contrast: float = 3.0,
    beyond_fraction: float = 0.05,
    beyond_plane_fraction: float = 0.02,
    min_offset: float = 0.10,
    max_tilt_deg: float = 8.0,
    min_extent: float = 0.25,
    max_thickness: float = 0.15,
    column_cell: float = _COLUMN_CELL,
    column_gap: float = _COLUMN_GAP,
    column_height: float = _COLUMN_HEIGHT,
    max_column_fraction: float = 0.5,
    covered: tuple | None = None,
):
    """Find the floor (or ceiling): a dense, thin, horizontal surface at the low (high) end.

    Method (for a ceiling read "below" for "above" and vice versa):

    1. Each point is *covered* when its xy cell (``column_cell`` metres) holds
       another point ``column_gap``..``column_height`` metres above it.  Walls
       are covered (their other scan lines lie straight above); a floor seen
       in open space is not, so the search uses the uncovered points only and
       scan lines on walls, however dense and thin, do not compete.
    2. Candidate levels: thin slabs (``±half_thickness``) of uncovered points
       that hold at least ``min_fraction`` of all points (and ``min_count``),
       are ``contrast`` times denser than the 0.3 m of uncovered points above
       them, have at most ``beyond_fraction`` of all points below them and lie
       at least ``min_offset`` below the sensor (z = 0).  The fullest wins.
    3. A plane ``z = a x + b y + c`` is fitted to its points (least squares,
       trimmed three times); it must tilt less than ``max_tilt_deg``, and at most
       ``beyond_plane_fraction`` of all points may lie more than ``2 half_thickness`` (5 cm at
       least) beyond it (a tilted fit to one scan line has the walls below it, a box's top
       the box's faces).
    4. The surface's half-thickness: from the plane toward the room, the first
       1 cm shell whose density is at most twice the background density (0.15-0.45 m
       into the room), at least 2 cm, at most ``max_thickness``.
    5. It must be a surface, not a line: its points spread at least
       ``min_extent`` metres (twice the smaller horizontal standard deviation),
       and at most ``max_column_fraction`` of them may be covered.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    side : {"floor", "ceiling"}
    covered : (ndarray of bool, ndarray of bool), optional
        ``_covered(points, column_cell, column_gap, column_height)`` if already
        computed (shared by the floor and ceiling searches).

    Returns
    -------
    dict
        ``found`` (bool); if not, ``reason``; if so, ``z`` (the surface at the
        sensor's xy), ``plane`` ``(a, b, c)`` with ``z = a x + b y + c``,
        ``tilt_deg``, ``thickness`` (half-thickness used to remove points),
        ``count`` (points within it), ``extent`` and ``column_fraction``.
    """
    if side not in ("floor", "ceiling"):
        raise ValueError("side must be 'floor' or 'ceiling'")
    n = points.shape[0]
    if n < max(min_count, 3):
        return {"found": False, "reason": "too few points"}
    sgn = 1.0 if side == "floor" else -1.0
    z = sgn * points[:, 2]  # the surface looked for is at the low end of z
    zall = np.sort(z)
    lo, hi = float(zall[0]), float(zall[-1])
    if hi - lo < 4 * half_thickness:
        return {"found": False, "reason": "scan too flat"}
    top = min(hi, -min_offset)
    if top <= lo:
        return {"found": False, "reason": f"no points {min_offset} m beyond the sensor"}
    if covered is None:
        covered = _covered(points, column_cell, column_gap, column_height)
    cov = covered[0] if side == "floor" else covered[1]
    zf = np.sort(z[~cov])
    bw = max(bin_width, (top - lo) / 200000.0)
    centres = np.arange(lo + 0.5 * half_thickness, top + bw, bw)
    centres = centres[centres <= top]
    if centres.size == 0 or zf.size == 0:
        return {"found": False, "reason": "no candidate levels"}
    a = np.searchsorted(zf, centres - half_thickness, side="left")
    b = np.searchsorted(zf, centres + half_thickness, side="right")
    slab = b - a
    shell = 0.3
    c = np.searchsorted(zf, centres + half_thickness + shell, side="right")
    dens_slab = slab / (2 * half_thickness)
    dens_above = (c - b) / shell
    beyond = np.searchsorted(zall, centres - half_thickness, side="left") / n
    ok = (
        (slab >= max(min_count, min_fraction * n))
        & (dens_slab >= contrast * dens_above)
        & (beyond <= beyond_fraction)
    )
    if not ok.any():
        return {"found": False, "reason": "no dense thin level at the end of the z range"}
    k = int(np.argmax(np.where(ok, slab, -1)))
    zc = float(centres[k])
    sel = (np.abs(z - zc) <= half_thickness) & ~cov
    zc = float(np.median(z[sel]))
    sel = (np.abs(z - zc) <= half_thickness) & ~cov
    P = points[sel]
    zz = z[sel]
    A = np.column_stack([P[:, 0], P[:, 1], np.ones(P.shape[0])])
    coef = np.array([0.0, 0.0, zc])
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(A, zz, rcond=None)
        res = zz - A @ coef
        s = 1.4826 * float(np.median(np.abs(res - np.median(res)))) + 1e-4
        keep = np.abs(res) <= max(3 * s, 0.01)
        if keep.sum() < 3:
            break
        A, zz = A[keep], zz[keep]
    tilt = math.degrees(math.atan(math.hypot(coef[0], coef[1])))
    if tilt > max_tilt_deg:
        return {"found": False, "reason": f"densest level tilts {tilt:.1f} deg"}
    # d > 0: toward the room
    d = z - (points[:, 0] * coef[0] + points[:, 1] * coef[1] + coef[2])
    # nothing lies beyond a floor: a tilted fit to one scan line, or a box's top, has the walls or the
    # box's faces below it
    past = float(np.mean(d < -max(2.0 * half_thickness, 0.05)))
    if past > beyond_plane_fraction:
        return {"found": False, "reason": f"{past:.0%} of the points lie beyond the fitted plane"}
    step = 0.01
    ds = np.sort(d)
    cnt = np.diff(np.searchsorted(ds, np.arange(0.0, max_thickness + step / 2, step)))
    bg = (np.searchsorted(ds, 0.45) - np.searchsorted(ds, 0.15)) / 0.3
    low = np.nonzero(cnt / step <= 2.0 * bg)[0]
    thick = (int(low[0]) + 1) * step if low.size else max_thickness
    thick = float(min(max_thickness, max(0.02, thick)))
    inslab = np.abs(d) <= thick
    P = points[inslab]
    xy = P[:, :2] - P[:, :2].mean(axis=0)
    ev = np.linalg.eigvalsh(xy.T @ xy / max(1, xy.shape[0]))
    extent = 2.0 * math.sqrt(max(float(ev[0]), 0.0))
    if extent < min_extent:
        return {"found": False,
                "reason": f"level is a line, not a surface (extent {extent:.2f} m)"}
    colfrac = float(cov[inslab].mean())
    if colfrac > max_column_fraction:
        return {"found": False,
                "reason": f"level looks like scan lines on walls ({colfrac:.0%} of it "
                          "lies under other points)"}
    plane = (sgn * float(coef[0]), sgn * float(coef[1]), sgn * float(coef[2]))
    return {
        "found": True,
        "z": plane[2],
        "plane": plane,
        "tilt_deg": tilt,
        "thickness": thick,
        "count": int(inslab.sum()),
        "extent": extent,
        "column_fraction": colfrac,
    }


#: default voxel edge of :func:`preprocess` (metres); see its docstring for why 2 cm
DEFAULT_VOXEL = 0.02

# the self-return search of find_self_returns: ranges searched (m), window width
# (m), window step (m), bearing bins, coverage needed, points per occupied bin
_SELF_MAX_RANGE, _SELF_WINDOW, _SELF_STEP = 1.0, 0.10, 0.01
_SELF_BEARING_BINS, _SELF_MIN_COVERAGE, _SELF_MIN_PER_BIN = 72, 0.8, 2


def find_self_returns(
    points: np.ndarray,
    *,
    max_range: float = _SELF_MAX_RANGE,
    window: float = _SELF_WINDOW,
    step: float = _SELF_STEP,
    bearing_bins: int = _SELF_BEARING_BINS,
    min_coverage: float = _SELF_MIN_COVERAGE,
    min_per_bin: int = _SELF_MIN_PER_BIN,
):
    """Find returns from the sensor's own housing or mount: a dense shell all around it.

    A sensor's mount, base plate or the robot's body returns a shell of
    points at an almost constant range *in nearly every direction*; an object
    in the scene, however close, covers only the sector it subtends (a
    0.4 m box face at 0.5 m: about 45 deg of bearing), and nearby furniture
    lies at ranges that change with bearing.  Method:

    1. Ranges ``R = |p|`` (3-D) below ``max_range``; bearings
       ``atan2(y, x)`` in ``bearing_bins`` equal sectors of the full circle
       (5 deg by default).
    2. Range windows ``[R0, R0 + window)`` for ``R0 = 0, step, 2 step, ...``: a window
       *qualifies* when at least ``min_coverage`` of all sectors of the full
       360 deg (not only of those the scan sees) hold at least ``min_per_bin``
       of its points each.  A sensor with a narrower field of view never
       qualifies, so a scene in front of it is never taken for a mount.
    3. The innermost run of consecutive qualifying windows is the shell; its
       outer edge is the 99.5th percentile of the ranges of the points in it
       plus one ``step``.  The self-returns are the points at a range up to
       that edge (the shell and anything inside it).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Sensor frame (sensor at the origin).

    Returns
    -------
    dict
        ``found`` (bool); if not, ``reason`` and ``coverage`` (the best
        window's share of sectors); if so, ``inner`` (0.5th percentile of the
        shell's ranges, m), ``outer`` (its outer edge, m), ``coverage`` (the
        best qualifying window's share of sectors) and ``count`` (points at a
        range up to ``outer``, i.e. those to remove: ``|p| <= outer``).
    """
    n = points.shape[0]
    if n == 0:
        return {"found": False, "reason": "no points", "coverage": 0.0}
    R = np.sqrt(np.einsum("ij,ij->i", points, points))
    near = R < max_range
    if not near.any():
        return {"found": False, "reason": f"no returns within {max_range:g} m", "coverage": 0.0}
    Rn = R[near]
    bear = np.arctan2(points[near, 1], points[near, 0]) % (2.0 * math.pi)
    sector = np.minimum((bear * (bearing_bins / (2.0 * math.pi))).astype(np.int64),
                        bearing_bins - 1)
    # per (1-step range bin, sector) counts; a window sums consecutive range bins
    nb = int(math.ceil(max_range / step))
    rbin = np.minimum((Rn / step).astype(np.int64), nb - 1)
    counts = np.zeros((nb, bearing_bins), dtype=np.int64)
    np.add.at(counts, (rbin, sector), 1)
    w = max(1, int(round(window / step)))
    csum = np.vstack([np.zeros((1, bearing_bins), dtype=np.int64), np.cumsum(counts, axis=0)])
    starts = np.arange(0, max(1, nb - w + 1))
    win = csum[np.minimum(starts + w, nb)] - csum[starts]
    cover = (win >= min_per_bin).sum(axis=1) / bearing_bins
    best = float(cover.max())
    ok = cover >= min_coverage
    if not ok.any():
        return {"found": False, "coverage": round(best, 3),
                "reason": f"no shell around the sensor: the best {window:g} m range window within "
                          f"{max_range:g} m holds returns in {best:.0%} of the bearings "
                          f"(needs {min_coverage:.0%})"}
    i0 = int(np.argmax(ok))
    i1 = i0
    while i1 + 1 < ok.size and ok[i1 + 1]:
        i1 += 1
    lo, hi = starts[i0] * step, (starts[i1] + w) * step
    sel = (Rn >= lo) & (Rn < hi)
    inner, outer = (float(v) for v in np.quantile(Rn[sel], [0.005, 0.995]))
    outer += step
    return {"found": True, "inner": inner, "outer": outer,
            "coverage": round(float(cover[i0:i1 + 1].max()), 3),
            "count": int(np.count_nonzero(R <= outer))}


def _voxel_keys(points: np.ndarray, voxel: float):
    g = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = g.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2.0**62:
        return (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]
    # very fine grid: unique rows instead
    _, inv = np.unique(g, axis=0, return_inverse=True)
    return inv.reshape(-1)


def _voxel_count(points: np.ndarray, voxel: float) -> int:
    k = np.sort(_voxel_keys(points, voxel))
    return int(1 + np.count_nonzero(k[1:] != k[:-1])) if k.size else 0


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Replace the points in each cubic voxel by their centroid.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    voxel : float
        Edge length (metres); the grid starts at the minimum corner.

    Returns
    -------
    ndarray, shape (M, 3), M <= N
        Centroids, ordered by voxel index (deterministic).
    """
    if points.shape[0] == 0:
        return points.copy()
    keys = _voxel_keys(points, voxel)
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv, minlength=uniq.size).astype(np.float64)
    out = np.empty((uniq.size, 3))
    for d in range(3):
        out[:, d] = np.bincount(inv, weights=points[:, d], minlength=uniq.size) / cnt
    return out


def _auto_voxel(points: np.ndarray, max_points: int, start: float | None = None):
    """Smallest voxel (to ~3%) that leaves at most ``max_points`` centroids."""
    ext = np.ptp(points, axis=0)
    # points lie on surfaces: count ~ area / v^2
    area = max(float(ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2]), 1e-6)
    v = start if start else math.sqrt(area / max_points) * 0.25
    v = max(v, 1e-4)
    lo, hi = 0.0, None
    for _ in range(40):
        cnt = _voxel_count(points, v)
        if cnt <= max_points:
            hi = v
            break
        lo = v
        v *= max(1.1, min(4.0, math.sqrt(cnt / max_points) * 1.05))
    if hi is None:
        return None
    if lo <= 0:  # the first guess already fits: find a voxel below it that does not
        for _ in range(40):
            v = hi / 2.0
            if v < 1e-4:
                break
            if _voxel_count(points, v) > max_points:
                lo = v
                break
            hi = v
    for _ in range(12):  # bisection to within 3%
        if lo <= 0 or hi / lo < 1.03:
            break
        mid = math.sqrt(lo * hi)
        if _voxel_count(points, mid) <= max_points:
            hi = mid
        else:
            lo = mid
    return hi


def preprocess(
    scan: Scan,
    *,
    max_range: float | None = None,
    min_range: float = 0.05,
    remove_self: bool = True,
    remove_floor: bool = True,
    remove_ceiling: bool = True,
    voxel: float | None = DEFAULT_VOXEL,
    max_points: int | None = 20000,
    seed: int = 0,
    min_points: int = 10,
    lattice_aware: bool = False,
) -> Scan:
    """Clean a scan for fitting; returns a new :class:`Scan`.

    Steps, each counted in ``diagnostics``:

    1. drop returns closer than ``min_range`` (zero / near-zero returns);
    2. drop returns beyond ``max_range`` (if given);
    3. drop *self-returns*: a dense shell of returns all around the sensor
       (its housing, mount or the robot's body) and anything inside it, found
       by :func:`find_self_returns` -- only when the shell holds returns in at
       least 80 % of the bearings of the full circle within 1 m; a docking
       target, however close, covers a narrow sector and is kept;
    4. remove the floor (and points below it) and the ceiling (and points above
       it), found by :func:`find_horizontal_surface`;
    5. voxel downsampling (centroid per voxel) with edge ``voxel``, by default
       :data:`DEFAULT_VOXEL` = 2 cm (``None``: none); if more than ``max_points``
       remain, a larger voxel is chosen automatically (deterministic);
    6. if still more than ``max_points`` (a pathological cloud), a random
       subset drawn with ``seed``.

    The sensor (:func:`bayesdock.sensor.estimate_sensor`: its channel lattice, azimuth step and
    field of view) is read off the returns after step 3, before the floor is removed, and kept in
    ``diagnostics["sensor"]``.  With ``lattice_aware`` (the patch family's preprocessing) and a
    lattice found, step 5 keeps the lattice: no voxel, and over ``max_points`` every m-th
    azimuth column is kept instead (the sensor's azimuth step then m times larger).

    Why a 2 cm voxel by default: a LIDAR samples a fixed angular grid, so a
    surface's point density grows as ``1/r^2`` toward the sensor, and a real
    scan's near field (clutter on the desk or cart carrying the sensor, the
    robot's own mount) can hold most of the points; every point weighs the
    same in the mixture's likelihood.  Merging points closer than 2 cm loses
    nothing the fit can resolve -- 2 cm is the priors' floor on a component's
    size (``sqrt(a_crit) = sqrt(b_crit)``) and the order of a LIDAR's range noise
    (VLP-16: about 3 cm; the simulator: 1.5 cm) -- and caps the density at
    one point per 2 cm, which only the near field exceeds.  Measured: the
    VLP-16 room frame (0.2 deg azimuth step) goes from 14 831 to 9 354 points,
    its returns within 1 m from 44 % to 26 % of them; the simulator's sparse
    scans (0.5 deg step) lose a median 0.4 % (at most 6 %) of their points;
    a box face 0.5 m ahead (samples 4 mm apart along a scan line, 17 mm
    between lines) keeps about one point per 2 cm cell of its face.
    Pass ``voxel=None`` for the raw density.

    Parameters
    ----------
    scan : Scan
        ``points`` of shape (N, 3).
    max_range, min_range : float
        Range limits (metres, distance from the sensor).
    remove_self : bool
        Whether to look for and remove self-returns (step 3).
    remove_floor, remove_ceiling : bool
        Whether to look for and remove the floor / ceiling.
    voxel : float or None
        Voxel edge (metres); default :data:`DEFAULT_VOXEL`; ``None``: no
        fixed voxel (only the ``max_points`` budget may choose one).
    max_points : int or None
        Most points kept (None: no limit).
    seed : int
        Seed of the final random subsampling (only used in step 6).
    min_points : int
        Fewest points that must survive; otherwise :class:`InputError`.

    Returns
    -------
    Scan
        ``points`` of shape (M, 3); ``diagnostics`` with ``n_in``, ``n_out``,
        ``removed`` (per step: ``near_zero``, ``max_range``, ``self_returns``,
        ``floor``, ``below_floor``, ``ceiling``, ``above_ceiling``, ``voxel``,
        ``subsample``), ``self_returns`` / ``floor`` / ``ceiling`` (search
        results), ``floor_z``, ``ceiling_z``, ``voxel_size`` (edge used or
        None), ``voxel_auto`` (chosen by the budget), ``voxel_default`` (the
        default edge was used), ``params`` and ``seconds``.

    Raises
    ------
    InputError
        Fewer than ``min_points`` points left, or bad arguments.
    """
    t0 = time.perf_counter()
    if min_range < 0:
        raise InputError(f"min_range must be >= 0, got {min_range}")
    if max_range is not None and not max_range > min_range:
        raise InputError(f"max_range ({max_range}) must exceed min_range ({min_range})")
    if voxel is not None and not (voxel > 0 and math.isfinite(voxel)):
        raise InputError(f"voxel must be a positive length, got {voxel}")
    if max_points is not None and max_points < 1:
        raise InputError(f"max_points must be >= 1, got {max_points}")
    pts = scan.points
    n_in = int(pts.shape[0])
    removed: dict = {}
    diag: dict = {"n_in": n_in, "removed": removed, "params": {
        "max_range": max_range, "min_range": min_range, "remove_self": remove_self,
        "remove_floor": remove_floor, "remove_ceiling": remove_ceiling, "voxel": voxel,
        "max_points": max_points, "seed": seed}}

    r = np.sqrt(np.einsum("ij,ij->i", pts, pts))
    keep = r >= max(min_range, 1e-9)
    removed["near_zero"] = int(n_in - np.count_nonzero(keep))
    if max_range is not None:
        far = r > max_range
        removed["max_range"] = int(np.count_nonzero(far & keep))
        keep &= ~far
    else:
        removed["max_range"] = 0
    pts = pts[keep]
    r = r[keep]

    removed["self_returns"] = 0
    if remove_self:
        res = find_self_returns(pts)
        diag["self_returns"] = res
        if res["found"]:
            mine = r <= res["outer"]
            removed["self_returns"] = int(np.count_nonzero(mine))
            pts = pts[~mine]
    else:
        diag["self_returns"] = {"found": False, "reason": "not requested"}

    from bayesdock.sensor import estimate_sensor

    sensor = estimate_sensor(pts) if pts.shape[0] else None
    diag["sensor"] = sensor.to_dict() if sensor is not None else None
    keep_lattice = bool(lattice_aware and sensor is not None and sensor.lattice)
    # both searches look at the same points; their removals are then combined
    covered = None
    if (remove_floor or remove_ceiling) and pts.shape[0] >= 3:
        covered = _covered(pts, _COLUMN_CELL, _COLUMN_GAP, _COLUMN_HEIGHT)
    drop = np.zeros(pts.shape[0], dtype=bool)
    for side, enabled in (("floor", remove_floor), ("ceiling", remove_ceiling)):
        beyond_key = "below_floor" if side == "floor" else "above_ceiling"
        removed[side] = 0
        removed[beyond_key] = 0
        diag[f"{side}_z"] = None
        if not enabled:
            diag[side] = {"found": False, "reason": "not requested"}
            continue
        res = find_horizontal_surface(pts, side, covered=covered)
        diag[side] = res
        if not res["found"]:
            continue
        a, b, c = res["plane"]
        d = pts[:, 2] - (a * pts[:, 0] + b * pts[:, 1] + c)
        on = np.abs(d) <= res["thickness"]
        past = d < -res["thickness"] if side == "floor" else d > res["thickness"]
        removed[side] = int(np.count_nonzero(on & ~drop))
        removed[beyond_key] = int(np.count_nonzero(past & ~on & ~drop))
        diag[f"{side}_z"] = res["z"]
        drop |= on | past
    if drop.any():
        pts = pts[~drop]

    n_before_voxel = int(pts.shape[0])
    unvoxelled = pts
    vsize = None
    auto = False
    diag["column_decimation"] = 1
    if keep_lattice:
        voxel = None
        if max_points is not None and pts.shape[0] > max_points:
            m = int(math.ceil(pts.shape[0] / max_points))
            az = np.arctan2(pts[:, 1], pts[:, 0])
            col = np.rint((az - sensor.azimuth_min) / sensor.azimuth_step).astype(np.int64)
            pts = pts[col % m == 0]
            diag["column_decimation"] = m
            diag["sensor"] = sensor.decimated(m).to_dict()
    if voxel is not None and pts.shape[0]:
        vsize = float(voxel)
        pts = voxel_downsample(pts, vsize)
    if max_points is not None and pts.shape[0] > max_points:
        # the larger voxel is applied to the points before the fixed one (no centroids of centroids)
        v = _auto_voxel(unvoxelled, max_points, start=vsize * 1.1 if vsize else None)
        if v is not None:
            vsize = float(v)
            auto = True
            pts = voxel_downsample(unvoxelled, vsize)
    removed["voxel"] = n_before_voxel - int(pts.shape[0])
    removed["subsample"] = 0
    if max_points is not None and pts.shape[0] > max_points:
        rng = np.random.default_rng(seed)
        idx = np.sort(rng.choice(pts.shape[0], size=max_points, replace=False))
        removed["subsample"] = int(pts.shape[0] - max_points)
        pts = pts[idx]
    diag["voxel_size"] = vsize
    diag["voxel_auto"] = auto
    diag["voxel_default"] = voxel is not None and voxel == DEFAULT_VOXEL and not auto
    diag["n_out"] = int(pts.shape[0])
    diag["seconds"] = time.perf_counter() - t0
    if pts.shape[0] < min_points:
        steps = ", ".join(f"{k} {v}" for k, v in removed.items() if v)
        raise InputError(
            f"only {pts.shape[0]} points left after preprocessing "
            f"(from {n_in}; removed: {steps or 'nothing'}), at least {min_points} needed",
            scan.source,
        )
    return replace(scan, points=np.ascontiguousarray(pts), meta=dict(scan.meta),
                   diagnostics=diag)


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------


def save_points_npz(path, points, **extra) -> Path:
    """Write ``points`` (and extra arrays) to an ``.npz`` file atomically.

    The data go to a temporary file in the same directory, which then replaces
    ``path`` (``os.replace``), so readers never see a half-written file.

    Parameters
    ----------
    path : str or path-like
        Destination (written as given; conventionally ``*.npz``).
    points : array_like, shape (N, 3)
        Stored as float64 under the key ``points``.
    **extra : array_like
        Further arrays to store (no object arrays).

    Returns
    -------
    Path
        The path written.
    """
    p = Path(os.fspath(path))
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if "points" in extra:
        raise ValueError("'points' given twice")
    arrays = {"points": pts}
    for k, v in extra.items():
        a = np.asarray(v)
        if a.dtype.hasobject:
            raise ValueError(f"extra array {k!r} is an object array")
        arrays[k] = a
    d = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return p
