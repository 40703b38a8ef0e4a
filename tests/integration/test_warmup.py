"""The patch sampler compiled ahead in a background process (``samplers.warmup``): when it starts,
that it runs, that a fit waits for it, and (slow) that afterwards the sampler compiles nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import bayesdock.jit
from bayesdock.pipeline import fit_scan
from samplers import warmup

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _ahead_allowed(monkeypatch):
    monkeypatch.delenv(warmup.AHEAD_VARIABLE, raising=False)
    monkeypatch.setenv("BAYESDOCK_CORES", "2")


def test_compile_ahead_starts_only_where_the_sampler_is_not_cached_and_not_when_turned_off(monkeypatch):
    monkeypatch.setattr(bayesdock.jit, "is_cached", lambda dispatcher: True)
    assert warmup.compile_ahead("patch") is None
    monkeypatch.setattr(bayesdock.jit, "is_cached", lambda dispatcher: False)
    monkeypatch.setenv(warmup.AHEAD_VARIABLE, "0")
    assert warmup.compile_ahead("patch") is None
    monkeypatch.delenv(warmup.AHEAD_VARIABLE)
    monkeypatch.setenv("BAYESDOCK_CORES", "1")
    assert warmup.compile_ahead("patch") is None  # one core: nothing to gain
    monkeypatch.setenv("BAYESDOCK_CORES", "2")
    assert warmup.compile_ahead("gaussian") is None  # not done for the Gaussian family
    with warmup.compile_ahead("patch") as ahead:
        said = []
        ahead.wait(say=said.append, every=0.5)
    assert ahead.proc.returncode == 0  # it ran the sampler on its synthetic scan
    info = ahead.info()
    assert info["returncode"] == 0 and "stderr_tail" not in info and info["waited_seconds"] >= 0
    # while it ran: one line when the wait began, then one about every half second
    assert not said or ("waiting for the sampler" in said[0] and all("still waiting" in x for x in said[1:]))


def test_stopping_the_background_compile_is_a_sigterm_it_obeys(monkeypatch):
    monkeypatch.setattr(bayesdock.jit, "is_cached", lambda dispatcher: False)
    with warmup.compile_ahead("patch") as ahead:
        time.sleep(1.0)
    # it exited on SIGTERM (its own exit status, at the next compile, or the signal) and nothing runs
    assert ahead.proc.returncode in (128 + signal.SIGTERM, -signal.SIGTERM)
    with warmup.compile_ahead("patch") as ahead:
        ahead.wait(limit=0.0)  # past its limit at once: stopped
    assert ahead.proc.returncode in (128 + signal.SIGTERM, -signal.SIGTERM)


def test_the_child_stops_when_the_fit_that_started_it_is_gone(tmp_path):
    """A fit killed outright (SIGKILL) leaves no compile running behind it."""
    code = ("import os, sys, time; import bayesdock.jit, samplers.warmup as w; "
            "bayesdock.jit.is_cached = lambda d: False; a = w.compile_ahead('patch'); "
            "print(a.proc.pid, flush=True); time.sleep(60)")
    env = {**os.environ, "BAYESDOCK_CORES": "2", "PYTHONPATH": str(ROOT)}
    env.pop(warmup.AHEAD_VARIABLE, None)
    parent = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    with parent.stdout:
        child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    for _ in range(150):  # it notices within a second, and exits at its next compile or run's end
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail("the background compile outlived its parent by 30 s")


def test_the_synthetic_scan_holds_its_two_surfaces_and_the_chains_keep_them():
    X, sel = warmup.synthetic_problem()
    assert X.shape[0] > 1500 and np.isfinite(X).all()
    y = X[:, 1]
    assert ((np.abs(y - 3.0) < 0.05).sum() > 1000) and ((np.abs(y - 1.8) < 0.05).sum() > 100)
    post = warmup.run_patch_sampler(sweeps=40)
    # the written-down start is inside the prior's support, so every draw has a finite log posterior
    assert np.isfinite(post.log_post).all() and np.mean(post.k == 2) > 0.9


def test_a_patch_rjmcmc_fit_waits_for_the_background_compile_before_its_chains(monkeypatch):
    import bayesdock.pipeline as pipeline
    from sim import simulate

    monkeypatch.setattr(bayesdock.jit, "is_cached", lambda dispatcher: False)
    started, sample = [], pipeline.sample_patches

    def compile_ahead(family):
        started.append(warmup.compile_ahead(family))
        return started[-1]

    def sample_patches(*args, **kw):
        assert started and started[0].proc.poll() == 0  # finished, and finished well, before the chains
        return sample(*args, **kw)

    monkeypatch.setattr(pipeline, "compile_ahead", compile_ahead)
    monkeypatch.setattr(pipeline, "sample_patches", sample_patches)
    res = fit_scan(simulate("box-wall", seed=0).points, method="rjmcmc", chains=1, sweeps=30, seed=0, progress=False)
    assert res["diagnostics"]["timings"]["compile_ahead"]["returncode"] == 0
    em = fit_scan(simulate("box-wall", seed=0).points, method="em", seed=0, progress=False)
    assert "compile_ahead" not in em["diagnostics"]["timings"] and len(started) == 1


_AFTER = """
import json
import numba.core.event as ev
import bayesdock.pipeline as pipeline
from sim import simulate

class Count(ev.Listener):
    names = []
    def on_start(self, e): pass
    def on_end(self, e):
        f = e.data["dispatcher"].py_func
        if f.__module__.split(".")[0] in ("bayesdock", "samplers"):
            self.names.append(f.__module__ + "." + f.__qualname__)

sample = pipeline.sample_patches
def counted(*args, **kw):
    with ev.install_listener("numba:compile", Count()):
        return sample(*args, **kw)
pipeline.sample_patches = counted
pipeline.fit_scan(simulate("box-wall", seed=3).points, method="rjmcmc", chains=2, sweeps=60, seed=1, progress=False)
print(json.dumps(Count.names))
"""


@pytest.mark.slow
def test_after_the_background_compile_the_sampler_compiles_nothing(tmp_path):
    """On an empty cache: ``python -m samplers.warmup patch``, then a fit of another scan (EM, its
    re-runs, the chains as the pipeline calls them) in a new process: the chains compile none of
    this project's kernels.  The control, on another empty cache without the warm-up, compiles them."""
    def env(cache):
        return {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / cache), "PYTHONPATH": str(ROOT),
                warmup.AHEAD_VARIABLE: "0"}

    def chains_compiled(cache):
        out = subprocess.run([sys.executable, "-c", _AFTER], env=env(cache), cwd=ROOT, check=True,
                             capture_output=True, text=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    assert len(chains_compiled("control")) > 20  # the sampler's kernels, compiled by the chains
    subprocess.run([sys.executable, "-m", "samplers.warmup", "patch"], env=env("warmed"), cwd=ROOT, check=True)
    assert chains_compiled("warmed") == []
