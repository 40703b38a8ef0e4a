"""Cost of one RJ sweep against one EM E-step at the same N and K.

Run: ``python benchmarks/plane3d_speed.py [--quick]``; writes
``reports/plane3d_speed.json``.  Both are timed in this one process, after a
warm-up call (compile time is measured apart), in interleaved rounds whose
minimum is kept (robust to other load), with all threads and with one.  The
sweep runs from an EM fit with K components and ``k_max = K`` (so k <= K);
the E-step is :meth:`bayesdock.em.workspace.Workspace.estep` at the EM fit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np


def _scene(rng, n, k):
    """k vertical planes facing the sensor, points split evenly, 2% clutter."""
    per = n // k
    parts = []
    for j in range(k):
        ang = -0.9 + 1.8 * j / max(1, k - 1)
        r = 3.0 + 0.5 * (j % 3)
        c = np.array([r * math.sin(ang), r * math.cos(ang)])
        yaw = -ang  # perpendicular to the bearing
        t = rng.uniform(-0.4, 0.4, per)
        d = np.array([math.cos(yaw), math.sin(yaw)])
        nrm = np.array([-d[1], d[0]])
        xy = c + t[:, None] * d + 0.01 * rng.standard_normal(per)[:, None] * nrm
        parts.append(np.c_[xy, rng.uniform(-0.4, 0.4, per)])
    X = np.vstack(parts)
    m = n - X.shape[0]
    if m > 0:
        X = np.vstack([X, rng.uniform(X.min(0), X.max(0), (m, 3))])
    return X


def _time(fn, min_time=0.5, min_reps=3):
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        el = time.perf_counter() - t0
        if el > min_time and reps >= min_reps:
            return el / reps


def main(argv=None):
    """Measure and write the report."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--out", default="reports/plane3d_speed.json")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (minimum kept)")
    args = ap.parse_args(argv)

    from bayesdock.em import fit_em, junk_params
    from bayesdock.em.workspace import Workspace
    from bayesdock.jit import set_threads
    from bayesdock.priors import PlanePriors
    from samplers.families import plane3d as P

    sizes = [(2000, 4), (10000, 4), (10000, 8)] if args.quick else [(2000, 4), (10000, 4), (10000, 8),
                                                                    (50000, 4), (50000, 8), (200000, 8)]
    rows = []
    t_compile = None
    for n, k in sizes:
        rng = np.random.default_rng(n + k)
        X = _scene(rng, n, k)
        pr = PlanePriors(k_max=k)  # k stays <= K: the same K as the E-step
        fit = fit_em(X, k, pr, n_init=1, seed=0, max_iter=100, warn=False)
        jm, jvar = junk_params(X, pr)
        ws = Workspace(X, k)
        w_all = np.concatenate([[fit.junk_weight], fit.weights])

        def estep():
            ws.estep((fit.mu, fit.theta, fit.a, fit.b, w_all), pr.gamma, (jm, jvar))

        model = P.make_model(X, pr)
        state = P.state_from_em(rng, model, fit)
        t0 = time.perf_counter()
        P.run_chain(rng, model, state, 2)
        if t_compile is None:
            t_compile = time.perf_counter() - t0
        state = P.run_chain(rng, model, state, 20)["state"]
        n_sw = max(10, int(5e6 // (n * (k + 1))))
        box = {"state": state, "k": []}

        def sweeps():
            out = P.run_chain(rng, model, box["state"], n_sw)
            box["state"] = out["state"]
            box["k"].append(out["k"].mean())

        for threads in (None, 1):
            set_threads(threads if threads else os.cpu_count())
            # interleaved rounds; the minimum per call is robust to other load on the machine
            te, ts = [], []
            for _ in range(args.rounds):
                te.append(_time(estep, 0.2))
                ts.append(_time(sweeps, 0.2, 1) / n_sw)
            t_em, t_sw = min(te), min(ts)
            rows.append({"n": n, "k": k, "threads": threads or os.cpu_count(), "k_sweep_mean": float(np.mean(box["k"])),
                         "sweep_s": t_sw, "estep_s": t_em, "ratio_sweep_over_estep": t_sw / t_em,
                         "sweep_s_median": float(np.median(ts)), "estep_s_median": float(np.median(te))})
            print(f"N={n:>7} K={k} threads={threads or os.cpu_count()}: sweep {1e3 * t_sw:8.3f} ms, "
                  f"E-step {1e3 * t_em:8.3f} ms, ratio {t_sw / t_em:5.2f}", flush=True)
    set_threads(None)
    import numba

    rep = {"benchmark": "plane3d_speed", "target": "sweep <= 3 x E-step", "rows": rows,
           "compile_seconds_first_sweep": t_compile, "numba_threads": numba.get_num_threads(),
           "cpu_count": os.cpu_count(), "machine": platform.processor() or platform.machine(),
           "python": platform.python_version(), "numba": numba.__version__}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    from bayesdock.files import atomic_write_text

    atomic_write_text(Path(args.out), json.dumps(rep, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
