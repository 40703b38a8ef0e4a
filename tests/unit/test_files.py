"""bayesdock.files: a failed or interrupted write leaves the old file whole and no temporary file."""

import os
import stat

import numpy as np
import pytest

from bayesdock.files import atomic_path, atomic_write, atomic_write_text


def test_a_write_replaces_the_file_whole(tmp_path):
    p = tmp_path / "sub" / "out.json"  # missing parents are made
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o666 & ~umask  # as a plain open() would give it
    assert sorted(os.listdir(p.parent)) == ["out.json"]


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, exc):
    p = tmp_path / "out.npz"
    with atomic_write(p, "wb") as fh:
        np.savez(fh, points=np.zeros((3, 3)))
    before = p.read_bytes()
    with pytest.raises(exc):
        with atomic_write(p, "wb") as fh:
            fh.write(b"half a file")
            raise exc()
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == ["out.npz"]
    # a new file never appears
    q = tmp_path / "new.txt"
    with pytest.raises(exc):
        with atomic_path(q) as tmp:
            tmp.write_text("partial")
            raise exc()
    assert not q.exists() and os.listdir(tmp_path) == ["out.npz"]


def test_only_write_modes(tmp_path):
    with pytest.raises(ValueError, match="mode must be"):
        with atomic_write(tmp_path / "x", "a"):
            pass
