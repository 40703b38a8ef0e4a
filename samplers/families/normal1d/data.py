"""Reading the 1-D data sets (one value per line or whitespace-separated, R&G's files) and checking them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bayesdock.errors import InputError


def read_data(path) -> np.ndarray:
    """Read a text file of numbers.

    Values are separated by white space or commas.  A first line holding a single
    integer ``n`` is taken as the count when ``n`` values follow it; when it is
    followed by a different number of values, the file is an error unless every
    value in it is an integer (then the first line is read as data).

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    numpy.ndarray
        The values, float64, in file order.

    Raises
    ------
    bayesdock.errors.InputError
        Missing or unreadable file, no numbers, a token that is not a number, NaN or
        infinite values, a count that does not match, fewer than 2 values, or all
        values identical (R&G's priors need a positive range).
    """
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", p)
    if p.is_dir():
        raise InputError("is a directory, not a data file", p)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise InputError("not a text file of numbers", p) from None
    except OSError as e:
        raise InputError(f"cannot read file ({e.strerror or e})", p) from None

    lines = [ln.replace(",", " ").split() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise InputError("empty file: no numbers in it", p)
    tokens = [t for ln in lines for t in ln]
    vals = np.empty(len(tokens))
    for i, t in enumerate(tokens):
        try:
            vals[i] = float(t)
        except ValueError:
            raise InputError(f"value {i + 1} is not a number: {t[:30]!r}", p) from None
    bad = np.flatnonzero(~np.isfinite(vals))
    if bad.size:
        raise InputError(f"value {bad[0] + 1} is not finite: {tokens[bad[0]]!r}", p)

    first = lines[0]
    if len(first) == 1 and _is_int_literal(first[0]) and len(tokens) > 1:
        count = int(first[0])
        rest = vals[1:]
        if rest.size == count:
            vals = rest
        elif not all(_is_int_literal(t) for t in tokens):
            raise InputError(
                f"first line gives the count n = {count} but {rest.size} values follow", p)
    if vals.size < 2:
        raise InputError(f"need at least 2 values, found {vals.size}", p)
    if np.ptp(vals) == 0.0:
        raise InputError("all values are identical (the data range is 0)", p)
    return vals


def _is_int_literal(t: str) -> bool:
    return t.isdigit() or (len(t) > 1 and t[0] in "+" and t[1:].isdigit())


def check_data(y) -> np.ndarray:
    """``y`` as a contiguous float64 vector of at least 2 finite values, else an InputError."""
    y = np.ascontiguousarray(np.asarray(y, dtype=np.float64).ravel())
    if y.size < 2:
        raise InputError(f"need at least 2 data values, got {y.size}")
    if not np.all(np.isfinite(y)):
        raise InputError("data contain NaN or infinite values")
    return y
