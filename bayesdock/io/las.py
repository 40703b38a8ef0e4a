"""ASPRS ``.las`` / ``.laz`` through laspy (the optional ``las`` extra)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.base import missing_extra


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


def read_las(path: Path, size: int, ext: str):
    """The scaled x, y, z of a LAS / LAZ file (``size`` bytes), header checked first: ``(points, meta)``."""
    try:
        import laspy
    except ImportError:
        raise missing_extra(ext, "las", path) from None
    _check_las_header(path, size, ext)
    try:
        with laspy.open(path) as f:
            hdr = f.header
            n = int(hdr.point_count)
            rec = int(hdr.point_format.size)
            compressed = bool(getattr(hdr, "are_points_compressed", ext == ".laz"))
            if compressed and not laspy.LazBackend.detect_available():
                raise missing_extra(ext, "las", path)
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
