"""NumPy files: ``.npy`` (an ``(N, 3)``, ``(N, >=4)`` or structured x/y/z array) and ``.npz``
(the array ``points``, or another key); pickled arrays are never loaded.  Also the atomic
``.npz`` writer."""

from __future__ import annotations

import ast
import math
import os
import struct
import tokenize
import zipfile
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.files import atomic_write

# numpy's own limit on a header it parses without allow_pickle
_MAX_NPY_HEADER = 10000


def _read_exactly(fp, n: int, what: str) -> bytes:
    data = fp.read(n)
    if len(data) != n:
        raise ValueError(f"EOF: reading {what}, expected {n} bytes got {len(data)}")
    return data


def _read_header_3_0(fp):
    """The header of a version 3.0 ``.npy`` (utf-8; NumPy reads it only through a private function).

    After the magic: a little-endian uint32 length, then the dict literal with the keys ``descr``,
    ``fortran_order`` and ``shape``.  The checks and their wording are NumPy's, so a damaged 3.0
    header reads as a damaged 1.0 or 2.0 one does.
    """
    (hlen,) = struct.unpack("<I", _read_exactly(fp, 4, "array header length"))
    header = _read_exactly(fp, hlen, "array header").decode("utf-8")
    if len(header) > _MAX_NPY_HEADER:
        raise ValueError(f"Header info length ({len(header)}) is large and may not be safe to load securely.")
    try:
        d = ast.literal_eval(header)
    except SyntaxError as e:
        raise ValueError(f"Cannot parse header: {header!r}") from e
    if not isinstance(d, dict):
        raise ValueError(f"Header is not a dictionary: {d!r}")
    if d.keys() != {"descr", "fortran_order", "shape"}:
        raise ValueError(f"Header does not contain the correct keys: {sorted(d.keys())!r}")
    if not isinstance(d["shape"], tuple) or not all(isinstance(x, int) for x in d["shape"]):
        raise ValueError(f"shape is not valid: {d['shape']!r}")
    if not isinstance(d["fortran_order"], bool):
        raise ValueError(f"fortran_order is not a valid bool: {d['fortran_order']!r}")
    try:
        dtype = np.lib.format.descr_to_dtype(d["descr"])
    except TypeError as e:
        raise ValueError(f"descr is not a valid dtype descriptor: {d['descr']!r}") from e
    return d["shape"], d["fortran_order"], dtype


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
        elif version == (3, 0):
            shape, fortran, dtype = _read_header_3_0(fp)
        else:
            raise InputError(
                f"{what} is not a valid .npy array (unsupported format version "
                f"{version[0]}.{version[1]})",
                path,
            )
    except (ValueError, EOFError, SyntaxError, TypeError, AttributeError, tokenize.TokenError,
            RecursionError, MemoryError, OverflowError, UnicodeDecodeError, struct.error) as exc:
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


def read_npy(path: Path, size: int):
    """The (N, 3) points of a ``.npy`` of ``size`` bytes, header and size checked before loading: ``(points, meta)``."""
    what = "the array"
    with open(path, "rb") as f:
        shape, _fortran, dtype, hlen = _npy_header(f, path, what)
    _check_npy(shape, dtype, size - hlen, path, what)
    arr = np.load(path, allow_pickle=False)
    meta = {"shape": list(arr.shape), "dtype": str(arr.dtype)}
    return _to_xyz(arr, path, what, meta), meta


def read_npz(path: Path, key: str):
    """The (N, 3) points of array ``key`` of an ``.npz``, header and size checked before loading: ``(points, meta)``."""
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
    with atomic_write(p, "wb") as f:
        np.savez(f, **arrays)
    return p
