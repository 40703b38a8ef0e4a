"""Writing files so that a reader never sees half of one: the one place the project does it.

Every output (RESULT.json, reports, scans, checkpoints, traces, benchmark JSON) is written to a
temporary file in the destination's folder, flushed to disk, and then moved over the destination
with :func:`os.replace`, which is atomic on POSIX and Windows within one file system.  If the
writer fails, or is interrupted, the temporary file is removed and the destination is left as it
was: an old file stays whole, a new one never appears.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

__all__ = ["atomic_path", "atomic_write", "atomic_write_text"]

#: permissions of a written file (a temporary file is created 0600)
FILE_MODE = 0o644


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that takes a file name (NetCDF, ``np.savez``).

    The block writes the file at the yielded path; on leaving it normally, the file replaces
    ``path``.  Missing parent folders are made.
    """
    path = Path(os.fspath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_write(path, mode: str = "w", *, encoding: str | None = "utf-8") -> Iterator[IO]:
    """Open ``path`` for writing atomically: ``with atomic_write(p, "wb") as fh: ...``.

    ``mode`` is ``"w"`` (text, ``encoding``) or ``"wb"``.  The data are flushed and synced to disk
    before the rename, so a crash right after leaves either the old file or the new one.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp:
        kw = {"encoding": encoding} if mode == "w" else {}
        with open(tmp, mode, **kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (utf-8) to ``path`` atomically; the path written."""
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return Path(os.fspath(path))
