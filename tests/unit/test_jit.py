"""What the user is told while Numba compiles: nothing on a warm cache, a line when this project's
kernels start compiling, a line now and then while they go on, and how long it took."""

from __future__ import annotations

import numba
import numpy as np

from bayesdock.jit import cache_is_warm, compile_progress


def _fresh_kernel(module: str):
    """A new, uncached compiled function that says it lives in ``module``."""
    def kern(x):
        return np.sum(x * x) + 1.0

    kern.__module__ = module
    return numba.njit(cache=False)(kern)


def test_compiles_of_our_kernels_are_announced_counted_and_summed():
    said = []
    a, b = _fresh_kernel("bayesdock.probe"), _fresh_kernel("samplers.probe")
    with compile_progress(said.append, every=0.0, summary_after=0.0) as watch:
        a(np.ones(3))
        b(np.ones(3))
    assert watch.done == 2 and watch.busy > 0
    assert len(said) == 2 and "compiling the kernels" in said[0] and "compiled 2 kernels" in said[1]


def test_nothing_is_said_when_nothing_of_ours_compiles():
    said = []
    a, other = _fresh_kernel("bayesdock.probe"), _fresh_kernel("somebody_else.probe")
    a(np.ones(3))  # compiled before the block
    with compile_progress(said.append, every=0.0, summary_after=0.0) as watch:
        a(np.ones(3))  # no new typing: nothing compiles
        other(np.ones(3))  # another package's compile is not ours
    assert watch.done == 0 and said == []


def test_long_compiles_get_a_line_every_so_often_and_a_summary_only_when_long():
    said = []
    kernels = [_fresh_kernel("sim.probe") for _ in range(3)]
    with compile_progress(said.append, every=1e-9, summary_after=1e6) as watch:
        for k in kernels:
            k(np.ones(2))
    assert watch.done == 3
    # the first line, then one each time a compile ends (every ~0 s), no summary (not long enough)
    assert said[0].startswith("bayesdock: compiling") and len(said) == 4
    assert all("still compiling" in line for line in said[1:]) and "3 kernels so far" in said[-1]


def test_cache_is_warm_reads_numba_cache(tmp_path, monkeypatch):
    """Whether to compile ahead: a cache index of the module newer than its source means warm."""
    import os

    src = tmp_path / "kern.py"
    src.write_text("x = 1\n")
    cache = tmp_path / "cache"
    (cache / "pkg_abc").mkdir(parents=True)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    assert not cache_is_warm(src)  # nothing cached
    idx = cache / "pkg_abc" / "kern.f-3.py311.nbi"
    idx.write_bytes(b"")
    os.utime(src, (1_000_000, 1_000_000))
    assert cache_is_warm(src)
    os.utime(src, (idx.stat().st_mtime + 10, idx.stat().st_mtime + 10))  # source edited since
    assert not cache_is_warm(src)
    assert not cache_is_warm(tmp_path / "missing.py")


def test_cache_is_warm_looks_beside_the_source_without_numba_cache_dir(tmp_path, monkeypatch):
    """Without NUMBA_CACHE_DIR Numba caches in __pycache__ beside the source; cache_is_warm looks there."""
    import os

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    src = tmp_path / "kern.py"
    src.write_text("x = 1\n")
    assert not cache_is_warm(src)
    (tmp_path / "__pycache__").mkdir()
    idx = tmp_path / "__pycache__" / "kern.f-3.py311.nbi"
    idx.write_bytes(b"")
    os.utime(src, (1_000_000, 1_000_000))
    assert cache_is_warm(src)
