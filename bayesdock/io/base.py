"""What every reader shares: the :class:`Scan` it returns, the checks on its points and file."""

from __future__ import annotations

import os
import stat
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError

#: coordinates beyond this (metres) are taken as a unit or format error
MAX_ABS_COORD = 1.0e4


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
        Filled by :func:`bayesdock.preprocess.preprocess` (counts removed per step, floor/ceiling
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




def check_path(path: Path) -> int:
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


def read_bytes(path: Path) -> bytes:
    """The whole file; :class:`InputError` naming it where it cannot be read."""
    try:
        with open(path, "rb") as f:
            return f.read()
    except PermissionError:
        raise InputError("permission denied", path) from None
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror or exc})", path) from None


def missing_extra(ext: str, extra: str, path):
    """The :class:`InputError` for a format whose optional extra (``las``, ``ros``) is not installed."""
    what = "a ROS bag" if extra == "ros" else ext
    return InputError(
        f"reading {what} needs the {extra!r} extra: pip install 'bayesdock[{extra}]'", path
    )
