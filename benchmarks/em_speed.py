"""EM speed: our fused Numba MAP-EM iteration against scikit-learn's full-covariance GaussianMixture.

Same 3-D data, same K, a fixed number of iterations (tol = 0) for both; the
per-iteration time of each, measured in the same run, and their ratio.  Our
iteration is one fused E-step pass plus the conditional M-steps (what
``fit_em`` runs); scikit-learn's is its ``_e_step`` + ``_m_step`` (what
``GaussianMixture.fit`` loops over), after one ``fit`` call has initialised
it.  First-call compile time is reported apart (Numba's on-disk cache is
bypassed for that one measurement by compiling a fresh copy).

    python benchmarks/em_speed.py            # N in {1e4, 1e5, 1e6}, K in {4, 8, 16}, 1 and 2 threads
    python benchmarks/em_speed.py --quick    # CI-sized

Writes reports/em_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def scene_like(n, rng):
    """Points on a few vertical planes plus clutter (what the EM sees in practice)."""
    k = 6
    yaw = rng.uniform(0, np.pi, k)
    ctr = np.c_[rng.uniform(-3, 3, k), rng.uniform(1, 6, k), np.zeros(k)]
    lab = rng.integers(0, k + 1, n)
    t = rng.uniform(-1, 1, n)
    z = rng.uniform(-0.5, 0.5, n)
    X = rng.uniform(-4, 4, (n, 3)) + [0, 3, 0]
    m = lab < k
    d = np.c_[np.cos(yaw), np.sin(yaw)][lab[m]]
    X[m, 0] = ctr[lab[m], 0] + t[m] * d[:, 0]
    X[m, 1] = ctr[lab[m], 1] + t[m] * d[:, 1]
    X[m, 2] = z[m]
    X[m] += 0.015 * rng.normal(size=(m.sum(), 3))
    return X


def time_ours(X, K, iters, threads, reps):
    from bayesdock import em
    from bayesdock.em import fit as em_fit
    from bayesdock.em import workspace as em_workspace
    from bayesdock.jit import set_threads
    from bayesdock.priors import PlanePriors

    set_threads(threads)
    pri = PlanePriors()
    rng = np.random.default_rng(0)
    ws = em_workspace.Workspace(X, K)
    jm, jv = em.junk_params(X, pri)
    init = em_fit.random_init(rng, X, K, pri)
    setup = em_fit.EMSetup(X, pri, jm, jv)
    em_fit.run_em(ws, setup, init, 2, 0.0)  # warm
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        out = em_fit.run_em(ws, setup, init, iters, 0.0)
        dt = time.perf_counter() - t0
        best = min(best, dt / (out[-1] + 1))  # iterations + the final E-step
    return best


def time_sklearn(X, K, iters, threads, reps):
    from sklearn.mixture import GaussianMixture
    from threadpoolctl import threadpool_limits

    with threadpool_limits(threads), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = GaussianMixture(K, covariance_type="full", max_iter=1, tol=0.0, init_params="random_from_data",
                            random_state=0, reg_covar=1e-6)
        g.fit(X)
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            for _ in range(iters):
                _, log_resp = g._e_step(X)
                g._m_step(X, log_resp)
            best = min(best, (time.perf_counter() - t0) / iters)
    return best


def compile_time():
    """Seconds to compile the EM kernels in a fresh process with no cache."""
    code = ("import time,numpy as np;t=time.perf_counter();from bayesdock import em;"
            "X=np.random.default_rng(0).normal(size=(500,3));em.fit_em(X,2,n_init=1,max_iter=3,warn=False);"
            "print(time.perf_counter()-t)")
    # a cache of its own, removed afterwards (it was left in /tmp, one folder per run)
    with tempfile.TemporaryDirectory(prefix="bd-nocache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        t_cold = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                                      check=True, cwd=ROOT).stdout.strip().splitlines()[-1])
        t_warm = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                                      check=True, cwd=ROOT).stdout.strip().splitlines()[-1])
    return t_cold, t_warm


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grid for CI")
    ap.add_argument("--out", default=str(ROOT / "reports" / "em_speed.json"))
    a = ap.parse_args(argv)
    import numba

    Ns = [10_000, 100_000] if a.quick else [10_000, 100_000, 1_000_000]
    Ks = [8] if a.quick else [4, 8, 16]
    threads = [t for t in (1, 2) if t <= numba.config.NUMBA_NUM_THREADS]
    rows = []
    rng = np.random.default_rng(0)
    cold, warm = compile_time()
    print(f"first call (compile, no cache): {cold:.2f} s; warm process with cache: {warm:.2f} s")
    print(f"{'N':>9} {'K':>3} {'thr':>3} {'ours ms/it':>11} {'sklearn ms/it':>14} {'speed-up':>9}")
    for N in Ns:
        X = scene_like(N, rng)
        for K in Ks:
            for th in threads:
                iters = max(3, min(30, int(3e6 / (N * K))))
                reps = 3 if N * K <= 1e6 else 2
                ours = time_ours(X, K, iters, th, reps)
                sk = time_sklearn(X, K, max(2, iters // 3), th, reps)
                rows.append({"N": N, "K": K, "threads": th, "ours_ms": ours * 1e3, "sklearn_ms": sk * 1e3,
                             "ratio": sk / ours, "ours_ns_per_point_component": ours / (N * K) * 1e9})
                print(f"{N:>9} {K:>3} {th:>3} {ours * 1e3:>11.3f} {sk * 1e3:>14.2f} {sk / ours:>8.1f}x", flush=True)
    from sklearn import __version__ as skv

    out = {"benchmark": "em_speed", "quick": a.quick, "compile_seconds_cold": cold,
           "first_result_seconds_warm_process": warm, "rows": rows,
           "machine": {"python": platform.python_version(), "numba": numba.__version__, "sklearn": skv,
                       "cpus": os.cpu_count()}}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    from bayesdock.files import atomic_write_text

    atomic_write_text(Path(a.out), json.dumps(out, indent=1))
    print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main()
