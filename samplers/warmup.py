"""Compile the patch sampler ahead, in a background process, while the foreground compiles EM.

On an empty Numba cache the first ``fit --method rjmcmc`` compiles patch EM's kernels (about a
minute on 2 cores) and then the sampler's (about as long again), one after the other: Numba
compiles in one thread under a lock, and the sampler's kernels are only typed when the chains
start.  :func:`compile_ahead` starts ``python -m samplers.warmup patch``, which runs the sampler
for a few sweeps on a small synthetic scan that needs no EM (two patches written down, not
fitted: :func:`synthetic_problem`), so its kernels compile on the second core and land in the
cache; the fit waits for it (:meth:`Ahead.wait`) before its own chains start, and then loads
them from the cache.  The kernels take arrays, int64 and float64, typed by their types and not
their values (no kernel of the patch EM or RJ path has more than one typing: counted on an empty
cache with a ``numba:compile`` listener), so the synthetic scan's typings are the real scan's;
anything it did not reach compiles in the foreground as before (the slow test in
``tests/integration/test_warmup.py`` checks that nothing is left for a fit's chains).

It starts only where the sampler's top kernel is not cached (:func:`bayesdock.jit.is_cached`,
Numba's own index reader), on two cores or more, and never when ``$BAYESDOCK_COMPILE_AHEAD`` is
``0`` (the background process runs with it set, and so do ``bayesdock batch``'s workers).  The
two processes compile some kernels (the density's) at the same time; Numba's cache writes each
file by an atomic rename, and both write the same code under the same key.  Stopping the child
is a SIGTERM it acts on between compiles, never inside a cache write; it stops the same way
when the fit that started it is gone.  Results do not depend on it: the cached code is the code the foreground would
compile.  Measured with ``python benchmarks/cold_start.py``.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

#: set to "0" to never compile ahead
AHEAD_VARIABLE = "BAYESDOCK_COMPILE_AHEAD"
#: the process id of the fit that started the background process (it stops when that one is gone)
_PARENT_VARIABLE = "BAYESDOCK_COMPILE_AHEAD_PARENT"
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
    """A background compile started by :func:`compile_ahead` (use it as a context manager: on the way
    out it stops the process if it still runs)."""

    def __init__(self, proc: subprocess.Popen, log):
        self.proc = proc
        self.log = log  # the process's stderr (a temporary file)
        self.started = time.perf_counter()
        self.waited = 0.0

    def wait(self, limit: float = WAIT_LIMIT_S, say=None, every: float = 20.0) -> float:
        """Wait for it to finish (at most ``limit`` seconds, then stop it); the seconds waited.
        ``say(line)`` gets a line when the wait begins with it still running, and one every
        ``every`` seconds while it goes on."""
        t = time.perf_counter()
        end = t + max(0.0, limit)
        if self.proc.poll() is None and say is not None:
            say("bayesdock: waiting for the sampler's kernels, compiling in a background process")
        while self.proc.poll() is None:
            left = end - time.perf_counter()
            if left <= 0:
                self.stop()
                break
            try:
                self.proc.wait(timeout=min(left, every))
            except subprocess.TimeoutExpired:
                if say is not None:
                    say(f"bayesdock: still waiting for the sampler's kernels ({time.perf_counter() - t:.0f} s)")
        self.waited = time.perf_counter() - t
        return self.waited

    def stop(self, grace: float = 5.0) -> None:
        """Stop it if it still runs: SIGTERM, which it acts on between two compiles (never inside
        Numba's write of a cache entry), then SIGKILL after ``grace`` seconds."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def info(self) -> dict:
        """What it did, for a fit's ``diagnostics.timings``: its exit status, the seconds waited for
        it, and the end of its stderr when it failed."""
        out = {"returncode": self.proc.poll(), "waited_seconds": self.waited,
               "ran_seconds": time.perf_counter() - self.started}
        if out["returncode"] not in (0, None):
            try:
                self.log.seek(0)
                out["stderr_tail"] = self.log.read()[-2000:].decode("utf-8", "replace")
            except (OSError, ValueError):
                pass
        return out

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        try:
            self.log.close()
        except OSError:
            pass
        return False


def compile_ahead(family: str = "patch") -> Ahead | None:
    """Start compiling ``family``'s sampler in a background process where it is not compiled yet;
    None where its top kernel is cached already (:func:`bayesdock.jit.is_cached`), where Numba
    keeps no disk cache, on one core, for the Gaussian family (not done), when
    ``$BAYESDOCK_COMPILE_AHEAD`` is ``0``, or when no process can be started."""
    if family != "patch" or os.environ.get(AHEAD_VARIABLE, "1").strip() == "0" or not sys.executable:
        return None
    from bayesdock.jit import caches_to_disk, is_cached
    from bayesdock.runtime import cores
    from samplers.families.patch import sweep

    if cores() < 2 or not caches_to_disk(sweep.run_block) or is_cached(sweep.run_block):
        return None
    root = str(Path(__file__).resolve().parents[1])
    path = [root] + [os.path.abspath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    env = {**os.environ, AHEAD_VARIABLE: "0", "NUMBA_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(path),
           _PARENT_VARIABLE: str(os.getpid())}
    if env.get("NUMBA_CACHE_DIR"):
        env["NUMBA_CACHE_DIR"] = os.path.abspath(env["NUMBA_CACHE_DIR"])  # the same folder from any cwd
    log = tempfile.TemporaryFile()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "samplers.warmup", family], env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=log)
    except (OSError, ValueError, TypeError):
        log.close()
        return None
    return Ahead(proc, log)


def _stop_between_compiles() -> None:
    """In the child: Ctrl-C is the parent's to handle; SIGTERM, or the parent's end (a fit killed
    outright), ends the process at the next compile's start or, within 0.2 s, between compiles
    (never inside Numba's write of a cache entry, which a signal could split)."""
    import threading

    import numba.core.event as ev

    asked = []
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: asked.append(signum))
    parent = os.environ.get(_PARENT_VARIABLE, "")

    def watch_parent():
        # also ends the process when it is not compiling (no compile starts to act on): under
        # Numba's compiler lock, which its compiles and cache writes hold, never inside one
        from numba.core.compiler_lock import global_compiler_lock

        while True:
            if parent and str(os.getppid()) != parent:
                asked.append("parent gone")
            if asked:
                with global_compiler_lock:
                    os._exit(128 + signal.SIGTERM)
            time.sleep(0.2)

    threading.Thread(target=watch_parent, daemon=True).start()

    class _Exit(ev.Listener):
        def on_start(self, event):
            if asked:
                os._exit(128 + signal.SIGTERM)

        def on_end(self, event):
            pass

    ev.register("numba:compile", _Exit())


def main(argv=None) -> int:
    """``python -m samplers.warmup patch``: run :func:`run_patch_sampler` (exit 0 when it ran)."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args != ["patch"]:
        print("usage: python -m samplers.warmup patch", file=sys.stderr)
        return 2
    from bayesdock.runtime import configure

    _stop_between_compiles()
    configure()
    post = run_patch_sampler()
    return 0 if math.isfinite(float(np.nanmax(post.log_lik))) else 1


if __name__ == "__main__":
    sys.exit(main())
