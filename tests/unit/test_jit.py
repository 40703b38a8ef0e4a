"""What the user is told while Numba compiles: nothing on a warm cache, a line when this project's
kernels start compiling, a line now and then while they go on, and how long it took."""

from __future__ import annotations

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
