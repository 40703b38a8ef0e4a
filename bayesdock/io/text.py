"""Text clouds: ``.csv``, ``.xyz``, ``.txt`` (x y z columns, any common delimiter, comments,
an optional header and count line)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.base import read_bytes

_COMMENT_PREFIXES = ("#", "//", "%")


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def decode_text(buf: bytes, path, what="text file") -> str:
    """``buf`` as text (utf-8, a byte-order mark dropped); :class:`InputError` on binary data."""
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


def parse_numeric(lines, first_lineno: int, path, ncols_expected=None):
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


def _delimited_lines(text: str):
    """The text's lines with its delimiter (detected on the first data line) made spaces, and the delimiter."""
    head = text[: 1 << 16].splitlines()
    probe = next((s for s in head
                  if s.strip() and not s.lstrip().startswith(_COMMENT_PREFIXES)),
                 next((s for s in head if s.strip()), ""))
    delim = _detect_delim(probe)
    table = _normaliser(delim)
    if table is not None:  # one pass over the whole text: delimiters -> spaces
        text = text.translate(table)
    return text.splitlines(), delim


def _header_line(lines: list, idx: int):
    """The column names of a header line at or after line ``idx`` (or None) and the first line after it."""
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
            continue
        if all(_is_float(t) for t in toks) and not commented:
            return None, i
        names = [t.strip("\"'").lower() for t in toks]
        if commented and not all(k in names for k in "xyz"):
            continue  # an ordinary comment
        if not commented and any(_is_float(t) for t in toks) and \
                not all(k in names for k in "xyz"):
            # a data row with a bad value: leave it to the parser to report
            return None, i
        return names, i + 1
    return None, len(lines)


def _count_line(body: list, start: int):
    """An optional first line holding the number of points: ``(body, start, (lineno, count) or None)``."""
    count_line = None
    for j, s in enumerate(body):
        toks = s.split("#")[0].split()
        if not toks:
            continue
        if len(toks) == 1 and toks[0].isdigit():
            count_line = (start + j + 1, int(toks[0]))
            body = body[j + 1:]
            start = start + j + 1
        break
    return body, start, count_line


def _xyz_columns(header, ncols: int, meta: dict, path) -> list:
    """The indices of the x, y, z columns (named in ``header`` or the first three); notes how in ``meta``."""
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
    return cols


def read_text(path: Path):
    """The x, y, z columns of a text cloud (``.csv``, ``.xyz``, ``.txt``): ``(points, meta)``."""
    text = decode_text(read_bytes(path), path)
    lines, delim = _delimited_lines(text)
    # first content line
    idx = None
    for i, line in enumerate(lines):
        if line.strip():
            idx = i
            break
    if idx is None:
        raise InputError("contains no data (only blank lines)", path)
    meta: dict = {"delimiter": {" ": "whitespace", ",": "comma", ";": "semicolon"}[delim]}
    header, start = _header_line(lines, idx)
    if header is not None:
        meta["header"] = header
    body, start, count_line = _count_line(lines[start:], start)
    if not any(s.strip() and not s.lstrip().startswith(_COMMENT_PREFIXES) for s in body):
        if header is not None or count_line is not None:
            raise InputError("header only: no data rows after the header line", path)
        raise InputError("contains no data rows (only comments)", path)
    data = parse_numeric(body, start + 1, path)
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
    cols = _xyz_columns(header, ncols, meta, path)
    meta["columns"] = ncols
    meta["fields"] = header if header is not None else ["x", "y", "z"][:ncols] + [
        f"c{k}" for k in range(3, ncols)]
    return data[:, cols], meta
