"""The patch sampler compiled ahead in a background process (``samplers.warmup``): when it starts,
that it runs, that a fit waits for it, and (slow) that afterwards the sampler compiles nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import bayesdock.jit
from bayesdock.pipeline import fit_scan
from samplers import warmup

ROOT = Path(__file__).resolve().parents[2]


def test_compile_ahead_starts_only_where_the_sampler_looks_cold_and_not_when_turned_off(monkeypatch):
    monkeypatch.setattr(bayesdock.jit, "cache_is_warm", lambda source: True)
    assert warmup.compile_ahead("patch") is None
    monkeypatch.setattr(bayesdock.jit, "cache_is_warm", lambda source: False)
    monkeypatch.setenv(warmup.AHEAD_VARIABLE, "0")
    assert warmup.compile_ahead("patch") is None
    monkeypatch.delenv(warmup.AHEAD_VARIABLE)
    assert warmup.compile_ahead("gaussian") is None  # not done for the Gaussian family
    with warmup.compile_ahead("patch") as ahead:
        said = []
        ahead.wait(say=said.append)
    assert ahead.proc.returncode == 0  # it ran the sampler on its synthetic scan
    assert len(said) <= 1


def test_a_stopped_background_compile_leaves_nothing_running(monkeypatch):
    monkeypatch.setattr(bayesdock.jit, "cache_is_warm", lambda source: False)
    with warmup.compile_ahead("patch") as ahead:
        pass
    assert ahead.proc.poll() is not None
    with warmup.compile_ahead("patch") as ahead:
        ahead.wait(limit=0.0)  # past its limit at once: stopped
    assert ahead.proc.returncode != 0


def test_the_synthetic_scan_holds_its_two_surfaces_and_the_chains_keep_them():
    X, sel = warmup.synthetic_problem()
    assert X.shape[0] > 1500 and np.isfinite(X).all()
    y = X[:, 1]
    assert ((np.abs(y - 3.0) < 0.05).sum() > 1000) and ((np.abs(y - 1.8) < 0.05).sum() > 100)
    post = warmup.run_patch_sampler(sweeps=40)
    # the written-down start is inside the prior's support, so every draw has a finite log posterior
    assert np.isfinite(post.log_post).all() and np.mean(post.k == 2) > 0.9


def test_a_patch_rjmcmc_fit_waits_for_the_background_compile(monkeypatch):
    from sim import simulate

    monkeypatch.setattr(bayesdock.jit, "cache_is_warm", lambda source: False)
    res = fit_scan(simulate("box-wall", seed=0).points, method="rjmcmc", chains=1, sweeps=30, seed=0, progress=False)
    assert "compile_ahead_wait_seconds" in res["diagnostics"]["timings"]
    em = fit_scan(simulate("box-wall", seed=0).points, method="em", seed=0, progress=False)
    assert "compile_ahead_wait_seconds" not in em["diagnostics"]["timings"]


_AFTER = """
import json, sys
import numba.core.event as ev
from bayesdock.priors import PatchPriors
from bayesdock.sensor import scan_sensor
from samplers.families.patch import select as patch_select
from samplers.rjmcmc import sample_patches
from sim import simulate

X = simulate("box-wall", seed=3).points
prob = patch_select.make_problem(X, scan_sensor(X), PatchPriors())
sel = patch_select.select_k(prob, range(1, 4), seed=0)

class Count(ev.Listener):
    names = []
    def on_start(self, e): pass
    def on_end(self, e):
        f = e.data["dispatcher"].py_func
        if f.__module__.split(".")[0] in ("bayesdock", "samplers"):
            self.names.append(f.__module__ + "." + f.__qualname__)

with ev.install_listener("numba:compile", Count()):
    sample_patches(X, PatchPriors(), sensor=prob.sensor, chains=2, sweeps=60, init=sel, progress=False)
print(json.dumps(Count.names))
"""


@pytest.mark.slow
def test_after_the_background_compile_the_sampler_compiles_nothing(tmp_path):
    """On an empty cache: ``python -m samplers.warmup patch``, then another scan's EM and chains in a new
    process; the chains' kernels all load from the cache (the typings are the same)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT),
           warmup.AHEAD_VARIABLE: "0"}
    subprocess.run([sys.executable, "-m", "samplers.warmup", "patch"], env=env, cwd=ROOT, check=True)
    out = subprocess.run([sys.executable, "-c", _AFTER], env=env, cwd=ROOT, check=True, capture_output=True, text=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
