"""Point Cloud Library ``.pcd`` v0.5-0.7: ascii, binary and binary_compressed (LZF)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.base import read_bytes
from bayesdock.io.text import decode_text, parse_numeric
from bayesdock.jit import njit

# a PCD header longer than this is not a PCD header
_MAX_PCD_HEADER = 1 << 20
# LZF: a 3-byte back reference yields at most 264 bytes
_LZF_MAX_RATIO = 88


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


def read_pcd(path: Path):
    """The x, y, z of a PCD file (ascii, binary or binary_compressed): ``(points, meta)``."""
    buf = read_bytes(path)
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
        first = buf[:off].count(b"\n") + 1
        return _pcd_ascii(data, first, counts, npts, xyz_idx, meta, path)
    if enc == "binary":
        return _pcd_binary(data, npts, xyz_idx, meta, path, dtypes=dtypes, counts=counts,
                           point_size=point_size)
    return _pcd_compressed(data, npts, xyz_idx, meta, path, dtypes=dtypes, sizes=sizes,
                           counts=counts, point_size=point_size)


def _pcd_ascii(data, first: int, counts, npts: int, xyz_idx, meta: dict, path):
    """The x, y, z rows of a ``DATA ascii`` body (file line ``first`` on); notes extra rows in ``meta``."""
    text = decode_text(bytes(data), path, "PCD ascii body")
    lines = text.splitlines()
    nvals = sum(counts)
    # only parse the lines needed: never more than the claim (plus trailing)
    rows = parse_numeric(lines, first, path, ncols_expected=nvals)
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


def _pcd_binary(data, npts: int, xyz_idx, meta: dict, path, *, dtypes, counts, point_size):
    """The x, y, z of a ``DATA binary`` body (one record per point); notes trailing bytes in ``meta``."""
    avail = len(data)
    need = npts * point_size
    if avail < need:
        raise InputError(
            f"truncated binary PCD: header claims {npts} points ({need} bytes) but "
            f"only {avail} bytes of data follow",
            path,
        )
    if avail > need:
        meta["trailing_bytes"] = avail - need
    names = [f"f{i}" for i in range(len(dtypes))]
    dt = np.dtype([(nm, d, (c,)) if c > 1 else (nm, d)
                   for nm, d, c in zip(names, dtypes, counts)])
    assert dt.itemsize == point_size
    arr = np.frombuffer(data, dtype=dt, count=npts)
    cols = []
    for i in xyz_idx:
        col = arr[names[i]]
        cols.append(col[:, 0] if col.ndim == 2 else col)
    return np.stack(cols, axis=1).astype(np.float64), meta


def _pcd_compressed(data, npts: int, xyz_idx, meta: dict, path, *, dtypes, sizes, counts, point_size):
    """The x, y, z of a ``DATA binary_compressed`` body: sizes checked, LZF, field-by-field layout."""
    avail = len(data)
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
