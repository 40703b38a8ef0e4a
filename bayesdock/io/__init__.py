"""Reading LIDAR scans: one module per format behind :func:`load_scan`.

A *scan* is a cloud of ``N`` points in the sensor frame (sensor at the origin,
x right, y forward, z up, metres).  This package turns a file into a
:class:`Scan` (:func:`load_scan`); :func:`bayesdock.preprocess.preprocess` then
cleans it for fitting (near-zero returns, range cropping, self-returns, floor and
ceiling removal and voxel downsampling).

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
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.bag import POINTFIELD_TYPES, decode_pointcloud2, read_bag
from bayesdock.io.base import MAX_ABS_COORD, Scan, ScanWarning, check_path, validate_points
from bayesdock.io.las import read_las
from bayesdock.io.npy import read_npy, read_npz, save_points_npz
from bayesdock.io.pcd import lzf_decompress, read_pcd
from bayesdock.io.ply import read_ply
from bayesdock.io.text import read_text

__all__ = [
    "Scan",
    "ScanWarning",
    "SUPPORTED_EXTENSIONS",
    "BAG_EXTENSIONS",
    "MAX_ABS_COORD",
    "load_scan",
    "validate_points",
    "save_points_npz",
    "lzf_decompress",
    "decode_pointcloud2",
    "POINTFIELD_TYPES",
]

#: file extensions :func:`load_scan` understands
SUPPORTED_EXTENSIONS = (".npz", ".npy", ".csv", ".xyz", ".txt", ".pcd", ".ply", ".las", ".laz",
                        ".bag", ".db3", ".mcap")

#: extensions read as ROS bags (besides a ROS 2 bag folder)
BAG_EXTENSIONS = (".bag", ".db3", ".mcap")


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
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise InputError(f"the message index must be an integer, got {index!r}", p)
    index = int(index)
    ext, size, bag_dir = _scan_kind(p)
    is_bag = bag_dir or ext in BAG_EXTENSIONS
    if topic is not None and ext != ".npz" and not is_bag:
        raise InputError(
            f"a topic ({topic!r}) can only be chosen in a .npz file or a ROS bag", p)
    if index != 0 and not is_bag:
        raise InputError(f"a message index ({index}) can only be chosen in a ROS bag", p)
    raw, meta = _read_raw(p, ext, size, is_bag, topic, index)
    meta["format"] = "ros2" if bag_dir else ext[1:]
    meta.setdefault("original_count", int(raw.shape[0]))
    pts, n_bad = validate_points(raw, p, min_points=min_points)
    meta["dropped_nonfinite"] = n_bad
    return Scan(points=pts, source=str(p), meta=meta)


def _scan_kind(p: Path):
    """The scan's extension (``.ros2`` for a ROS 2 bag folder), file size and whether it is a bag folder."""
    ext = p.suffix.lower()
    bag_dir = False
    try:
        bag_dir = p.is_dir() and (p / "metadata.yaml").is_file()
    except OSError:
        pass
    if bag_dir:
        return ".ros2", 0, True
    size = check_path(p)
    if ext not in SUPPORTED_EXTENSIONS:
        raise InputError(
            f"unknown scan file extension {p.suffix or '(none)'!r}; supported: "
            + ", ".join(SUPPORTED_EXTENSIONS),
            p,
        )
    return ext, size, False


def _read_raw(p: Path, ext: str, size: int, is_bag: bool, topic, index: int):
    """The format reader's ``(float64 points, meta)``, its low-level errors as :class:`InputError`."""
    try:
        # signalling NaNs in binary data raise "invalid value" when cast
        with np.errstate(invalid="ignore", over="ignore"):
            if ext == ".npz":
                raw, meta = read_npz(p, "points" if topic is None else topic)
            elif ext == ".npy":
                raw, meta = read_npy(p, size)
            elif ext == ".pcd":
                raw, meta = read_pcd(p)
            elif ext == ".ply":
                raw, meta = read_ply(p)
            elif ext in (".las", ".laz"):
                raw, meta = read_las(p, size, ext)
            elif is_bag:
                raw, meta = read_bag(p, topic, index)
            else:
                raw, meta = read_text(p)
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
    return raw, meta
