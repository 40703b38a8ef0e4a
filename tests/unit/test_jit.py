"""What the user is told while Numba compiles (nothing on a warm cache or for a short compile, a line when
this project's kernels have compiled for a while, a line now and then, how long it took), and whether a
kernel is cached (Numba's own answer)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numba
import numpy as np

from bayesdock.jit import compile_progress


def _fresh_kernel(module: str):
    """A new, uncached compiled function that says it lives in ``module``."""
    def kern(x):
        return np.sum(x * x) + 1.0

    kern.__module__ = module
    return numba.njit(cache=False)(kern)


def test_compiles_of_our_kernels_are_announced_counted_and_summed():
    said = []
    a, b = _fresh_kernel("bayesdock.probe"), _fresh_kernel("samplers.probe")
    with compile_progress(said.append, every=0.0, after=0.0, summary_after=0.0) as watch:
        a(np.ones(3))
        b(np.ones(3))
    assert watch.done == 2 and watch.busy > 0
    assert len(said) == 2 and "compiling the kernels" in said[0] and "compiled 2 kernels" in said[1]


def test_nothing_is_said_when_nothing_of_ours_compiles():
    said = []
    a, other = _fresh_kernel("bayesdock.probe"), _fresh_kernel("somebody_else.probe")
    a(np.ones(3))  # compiled before the block
    with compile_progress(said.append, every=0.0, after=0.0, summary_after=0.0) as watch:
        a(np.ones(3))  # no new typing: nothing compiles
        other(np.ones(3))  # another package's compile is not ours
    assert watch.done == 0 and said == []


def test_long_compiles_get_a_line_every_so_often_and_a_summary_only_when_long():
    said = []
    kernels = [_fresh_kernel("sim.probe") for _ in range(3)]
    with compile_progress(said.append, every=1e-9, after=0.0, summary_after=1e6) as watch:
        for k in kernels:
            k(np.ones(2))
    assert watch.done == 3
    # the first line, then one each time a compile ends (every ~0 s), no summary (not long enough)
    assert said[0].startswith("bayesdock: compiling") and len(said) == 4
    assert all("still compiling" in line for line in said[1:]) and "3 kernels so far" in said[-1]


def test_short_compiles_say_nothing_and_a_failing_say_never_breaks_a_compile():
    said = []
    with compile_progress(said.append, every=0.0, after=1e6, summary_after=None) as watch:
        _fresh_kernel("bayesdock.probe")(np.ones(3))
    assert watch.done == 1 and said == []  # compiled, but for less than `after`

    def broken(line):
        raise BrokenPipeError("stderr closed")

    with compile_progress(broken, every=0.0, after=0.0, summary_after=0.0) as watch:
        k = _fresh_kernel("bayesdock.probe")
        assert k(np.ones(3)) == 4.0  # the compile went through
    assert watch.done == 1


_CACHED = """
import importlib, json, sys
sys.path.insert(0, sys.argv[1])
import numba.core.event as ev
from bayesdock.jit import is_cached
mod = importlib.import_module("kern")
before = is_cached(mod.f)
seen = []
class L(ev.Listener):
    def on_start(self, e): seen.append(1)
    def on_end(self, e): pass
with ev.install_listener("numba:compile", L()):
    mod.f(2.0)
print(json.dumps([before, len(seen), is_cached(mod.f)]))
"""


def test_is_cached_says_what_numba_would_load_from_its_disk_cache(tmp_path):
    """A kernel is cached once compiled (in this process, and for the next one, from the disk cache);
    after its source changes it is not (Numba would compile it again)."""
    src = tmp_path / "mods" / "kern.py"
    src.parent.mkdir()
    src.write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run():
        out = subprocess.run([sys.executable, "-c", _CACHED, str(src.parent)], env=env, capture_output=True,
                             text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    assert run() == [False, 1, True]  # compiled here, then cached in this process
    assert run() == [True, 0, True]  # loaded from the disk cache, nothing compiled
    src.write_text(src.read_text().replace("1.0", "2.0"))
    assert run() == [False, 1, True]  # another source: stale, compiled again
