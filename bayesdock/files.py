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

_UMASK: int | None = None


def _file_mode() -> int:
    """The permissions ``open()`` would give a new file (0666 less the umask); a temporary file is
    created 0600, so it gets these before it replaces the destination."""
    global _UMASK
    if _UMASK is None:
        try:  # Linux: read the umask without changing it
            with open("/proc/self/status") as fh:
                _UMASK = next(int(ln.split()[1], 8) for ln in fh if ln.startswith("Umask:"))
        except (OSError, StopIteration, ValueError, IndexError):
            _UMASK = os.umask(0o022)
            os.umask(_UMASK)
    return 0o666 & ~_UMASK


@contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that takes a file name (NetCDF).

    The block writes the file at the yielded path (the writer must write exactly there: NumPy's
    ``np.savez(name)`` would add ``.npz``, so give it an open file from :func:`atomic_write`); on
    leaving the block normally, the file is synced to disk and replaces ``path``.  Missing parent
    folders are made.
    """
    path = Path(os.fspath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_write(path, mode: str = "w", *, encoding: str | None = "utf-8") -> Iterator[IO]:
    """Open ``path`` for writing atomically: ``with atomic_write(p, "wb") as fh: ...``.

    ``mode`` is ``"w"`` (text, ``encoding``) or ``"wb"``.  The data are flushed and synced to disk
    before the rename, so a crash right after leaves either the old file or the new one.  The file
    gets the permissions a plain ``open()`` would give it (0666 less the umask).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp:
        kw = {"encoding": encoding} if mode == "w" else {}
        with open(tmp, mode, **kw) as fh:
            yield fh


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (utf-8) to ``path`` atomically; the path written."""
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return Path(os.fspath(path))
