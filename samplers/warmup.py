"""Compile the patch sampler ahead, in a background process, while the foreground compiles EM.

On an empty Numba cache the first ``fit --method rjmcmc`` compiles patch EM's kernels (about a
minute on 2 cores) and then the sampler's (about as long again), one after the other: Numba
compiles in one thread under a lock, and the sampler's kernels are only typed when the chains
start.  :func:`compile_ahead` starts ``python -m samplers.warmup patch``, which runs the sampler
for a few sweeps on a small synthetic scan that needs no EM (two patches written down, not
fitted: :func:`synthetic_problem`), so its kernels compile on the second core and land in the
cache; the fit waits for it (:meth:`Ahead.wait`) before its own chains start, and then loads
them from the cache.  The kernels take plain arrays, int64 and float64 (one typing each), so
the synthetic scan's typings are the real scan's; anything it did not reach compiles in the
foreground as before.

It only starts where the sampler's cache looks cold (:func:`bayesdock.jit.cache_is_warm`), and
never when ``$BAYESDOCK_COMPILE_AHEAD`` is ``0`` (the background process itself runs with it
set).  Results do not depend on it: the cached code is the code the foreground would compile.
Measured with ``python benchmarks/cold_start.py``.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: set to "0" to never compile ahead
AHEAD_VARIABLE = "BAYESDOCK_COMPILE_AHEAD"
#: at most this long a fit waits for the background compile (then it compiles what is left itself)
WAIT_LIMIT_S = 600.0

__all__ = ["AHEAD_VARIABLE", "Ahead", "compile_ahead", "synthetic_scan", "synthetic_problem", "run_patch_sampler"]


def synthetic_scan(seed: int = 0) -> np.ndarray:
    """A 16-channel, 0.5-degree scan of a 5 m wall 3 m ahead and a 0.6 m box face 1.8 m ahead
    (sensor 0.5 m above the floor, 1 cm range noise, 20 stray returns)."""
    rng = np.random.default_rng(seed)
    az = np.radians(np.arange(-55.0, 55.0, 0.5))
    el = np.radians(np.linspace(-15.0, 15.0, 16))
    A, E = np.meshgrid(az, el)
    d = np.stack([np.cos(E) * np.sin(A), np.cos(E) * np.cos(A), np.sin(E)], axis=-1).reshape(-1, 3)
    best = np.full(d.shape[0], np.inf)
    for y, (x0, x1), (z0, z1) in ((3.0, (-2.5, 2.5), (-0.5, 1.5)), (1.8, (-0.3, 0.3), (-0.5, 0.0))):
        r = y / d[:, 1]
        p = d * r[:, None]
        hit = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 2] >= z0) & (p[:, 2] <= z1)
        best = np.where(hit & (r < best), r, best)
    ok = np.isfinite(best)
    pts = d[ok] * (best[ok] + 0.01 * rng.standard_normal(ok.sum()))[:, None]
    stray = d[rng.choice(d.shape[0], 20, replace=False)] * rng.uniform(0.5, 6.0, 20)[:, None]
    return np.vstack([pts, stray])


def synthetic_problem(priors=None):
    """``(points, PatchSelection)``: :func:`synthetic_scan` and a selection holding one 'fit' at
    K = 2, the wall and the box face as written down (no EM), for chains to start from."""
    from bayesdock.priors import PatchPriors
    from bayesdock.sensor import scan_sensor
    from samplers.families.patch import select as patch_select
    from samplers.families.patch.em import PatchFit

    priors = priors or PatchPriors()
    X = synthetic_scan()
    prob = patch_select.make_problem(X, scan_sensor(X), priors, floor_z=-0.5)
    # the seen parts (the wall up to the top channel's height), so that the start is inside the prior
    truth = [{"mean": [0.0, 3.0, 0.15], "yaw": 0.0, "extent": {"along": [-2.5, 2.5], "up": [-0.65, 0.65]},
              "t": 1e-4, "weight": 0.84},
             {"mean": [0.0, 1.8, -0.25], "yaw": 0.0, "extent": {"along": [-0.3, 0.3], "up": [-0.25, 0.25]},
              "t": 1e-4, "weight": 0.14}]
    comp, glob = patch_select.start_from_components(truth, priors)
    fit = PatchFit(comp=comp, glob=glob, log_lik=0.0, log_post=0.0, n_iter=0, converged=True,
                   history=np.zeros(1), n_points=X.shape[0], start="samplers.warmup")
    return X, patch_select.PatchSelection(fits={2: fit}, best_k=2, scores={2: 0.0}, problem=prob)


def run_patch_sampler(sweeps: int = 40, chains: int = 2):
    """A short run of :func:`samplers.rjmcmc.sample_patches` on :func:`synthetic_problem` (what the
    background process runs; it compiles every kernel that run reaches)."""
    from samplers.rjmcmc import sample_patches

    X, sel = synthetic_problem()
    return sample_patches(X, sel.problem.priors, sensor=sel.problem.sensor, chains=chains, sweeps=sweeps,
                          seed=0, init=sel, threads=1, progress=False)


class Ahead:
    """A background compile started by :func:`compile_ahead`."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.started = time.perf_counter()
        self.waited = 0.0

    def wait(self, limit: float = WAIT_LIMIT_S, say=None) -> float:
        """Wait for it to finish (at most ``limit`` seconds, then stop it); the seconds waited.
        ``say(line)`` gets one line if there is a wait of more than a second."""
        t = time.perf_counter()
        if self.proc.poll() is None and say is not None:
            say("bayesdock: waiting for the sampler's kernels, compiling in the background")
        try:
            self.proc.wait(timeout=max(0.0, limit))
        except subprocess.TimeoutExpired:
            self.stop()
        self.waited = time.perf_counter() - t
        return self.waited

    def stop(self) -> None:
        """Stop it if it still runs (the kernels it saved stay in the cache)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False


def compile_ahead(family: str = "patch") -> Ahead | None:
    """Start compiling ``family``'s sampler in a background process, where its cache looks cold;
    None where it looks warm, for the Gaussian family (not done), or when ``$BAYESDOCK_COMPILE_AHEAD``
    is ``0``.  Use the result as a context manager (it stops the process on the way out)."""
    if family != "patch" or os.environ.get(AHEAD_VARIABLE, "1").strip() == "0":
        return None
    from bayesdock.jit import cache_is_warm
    from samplers.families.patch import sweep

    if cache_is_warm(sweep.__file__):
        return None
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, AHEAD_VARIABLE: "0", "NUMBA_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}
    try:
        proc = subprocess.Popen([sys.executable, "-m", "samplers.warmup", family], env=env, cwd=root,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None
    return Ahead(proc)


def main(argv=None) -> int:
    """``python -m samplers.warmup patch``: run :func:`run_patch_sampler` (exit 0 when it ran)."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args != ["patch"]:
        print("usage: python -m samplers.warmup patch", file=sys.stderr)
        return 2
    from bayesdock.runtime import configure

    configure()
    post = run_patch_sampler()
    return 0 if math.isfinite(float(np.nanmax(post.log_lik))) else 1


if __name__ == "__main__":
    sys.exit(main())
