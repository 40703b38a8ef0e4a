"""Stanford ``.ply``: ascii and binary, the vertex element's x y z."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.base import read_bytes
from bayesdock.io.text import decode_text, parse_numeric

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


def _ply_header_text(buf: bytes, path):
    """The header's text up to ``end_header`` and the offset of the body, the header's frame checked."""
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
    return head, nl + 1


def _parse_ply_header(buf: bytes, path):
    """Parse a PLY header: (format, elements, comments, offset of the body)."""
    head, body_offset = _ply_header_text(buf, path)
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
            fmt = _ply_format(toks, line, lineno, path)
            continue
        if fmt is None:
            raise InputError(f"PLY header line {lineno}: {key[:20]!r} before the format line",
                             path)
        if key == "element":
            elements.append(_ply_element(toks, lineno, elements, path))
            continue
        if key == "property":
            if not elements:
                raise InputError(f"PLY header line {lineno}: property before any element", path)
            _ply_add_property(elements[-1], toks, line, lineno, path)
            continue
        raise InputError(f"PLY header line {lineno}: unexpected {key[:20]!r}", path)
    if fmt is None:
        raise InputError("PLY header has no format line", path)
    return fmt, elements, comments, body_offset


def _ply_format(toks: list, line: str, lineno: int, path) -> str:
    """The encoding a ``format`` header line names, the line checked."""
    if len(toks) != 3 or toks[1] not in _PLY_FORMATS:
        raise InputError(
            f"PLY header line {lineno}: bad format line {line[:60]!r} (ascii, "
            "binary_little_endian or binary_big_endian, version 1.0)", path)
    if toks[2] not in ("1.0", "1"):
        raise InputError(f"PLY header line {lineno}: unsupported PLY version "
                         f"{toks[2][:20]!r} (1.0)", path)
    return toks[1]


def _ply_element(toks: list, lineno: int, elements: list, path) -> _PlyElement:
    """The element an ``element`` header line declares, checked against those before it."""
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
    return _PlyElement(toks[1], count, lineno)


def _ply_add_property(el: _PlyElement, toks: list, line: str, lineno: int, path) -> None:
    """Append the property a ``property`` header line declares (scalar or list) to ``el``."""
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


def read_ply(path: Path):
    """The vertex x, y, z of a PLY file (ascii or binary): ``(points, meta)``."""
    buf = read_bytes(path)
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
    text = decode_text(bytes(buf[off:]), path, "PLY ascii body")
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
        data = parse_numeric(rows, first + pos, path, ncols_expected=len(vert.props))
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
