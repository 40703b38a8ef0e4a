"""The patch family's costs at the same N and K: an RJ sweep, a patch-EM iteration, a Gaussian-EM iteration.

    python benchmarks/patch_speed.py [--scenes box-wall:0,random:5000,random:5003,legs:0,shifted:6003] [--json FILE]

Per scene (preprocessed as ``bayesdock fit --family patch`` does), at the K that patch EM chooses:
the mean wall time of one sweep of the RJ sampler (``samplers.families.patch.model.run_chain``,
300 sweeps from the EM fit), of one patch-EM iteration (``samplers.families.patch.em.fit_em``, 10
iterations from the fit) and of one Gaussian plane-EM iteration (``bayesdock.em.fit_em``, free
thickness, same points and K).  All three run in this process, one after another, compiled first.
Targets of issue #7: a sweep at most 3 patch-EM iterations, a patch-EM iteration at most 2
Gaussian-EM iterations.  Writes ``reports/patch_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def measure(name: str, seed: int) -> dict:
    from bayesdock.em import fit_em as gaussian_em
    from bayesdock.priors import PlanePriors
    from bayesdock.scan import Scan, preprocess
    from bayesdock.sensor import Sensor
    from samplers.families.patch import model as M
    from samplers.families.patch.em import fit_em
    from samplers.families.patch.select import make_problem, select_k
    from sim import simulate

    sc = simulate(name, seed=seed)
    pre = preprocess(Scan(sc.points), lattice_aware=True, max_points=6000)
    prob = make_problem(pre.points, Sensor.from_dict(pre.diagnostics["sensor"]))
    sel = select_k(prob, seed=0)
    f = sel.best
    k = f.k
    m = M.make_model(None, problem=prob, fits=list(sel.fits.values()))
    st = M.state_from_fit(m, f.comp, f.glob)
    M.run_chain(np.random.default_rng(0), m, st, 3)
    t0 = time.perf_counter()
    M.run_chain(np.random.default_rng(1), m, st, 300)
    sweep = (time.perf_counter() - t0) / 300
    fit_em(prob.pts, prob.grid, prob.prior, f.comp, f.glob, max_iter=1, tol=-1.0, init_edges=False)
    t0 = time.perf_counter()
    g = fit_em(prob.pts, prob.grid, prob.prior, f.comp, f.glob, max_iter=10, tol=-1.0, init_edges=False)
    patch_iter = (time.perf_counter() - t0) / max(g.n_iter, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gaussian_em(prob.points, k, PlanePriors(), n_init=1, max_iter=2, seed=0, thickness="free", warn=False)
        t0 = time.perf_counter()
        gf = gaussian_em(prob.points, k, PlanePriors(), n_init=1, max_iter=50, tol=0.0, seed=0, thickness="free",
                         warn=False)
        gauss_iter = (time.perf_counter() - t0) / max(gf.n_iter, 1)
    return {"scene": f"{name}:{seed}", "n_points": int(prob.points.shape[0]), "k": int(k), "sweep_s": sweep,
            "patch_em_iteration_s": patch_iter, "gaussian_em_iteration_s": gauss_iter,
            "sweep_over_patch_iteration": sweep / patch_iter, "patch_over_gaussian_iteration": patch_iter / gauss_iter}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="box-wall:0,random:5000,random:5003,legs:0,shifted:6003")
    ap.add_argument("--json", default=str(ROOT / "reports" / "patch_speed.json"))
    a = ap.parse_args(argv)
    rows = []
    for spec in a.scenes.split(","):
        name, seed = spec.split(":")
        r = measure(name, int(seed))
        rows.append(r)
        print(f"{r['scene']}: N {r['n_points']} K {r['k']}: sweep {1e3 * r['sweep_s']:.2f} ms, patch-EM iteration "
              f"{1e3 * r['patch_em_iteration_s']:.2f} ms, "
              f"Gaussian-EM iteration {1e3 * r['gaussian_em_iteration_s']:.3f} ms"
              f" (ratios {r['sweep_over_patch_iteration']:.2f}, {r['patch_over_gaussian_iteration']:.1f})",
              file=sys.stderr, flush=True)
    doc = {"rows": rows,
           "median_sweep_over_patch_iteration": float(np.median([r["sweep_over_patch_iteration"] for r in rows])),
           "median_patch_over_gaussian_iteration": float(np.median([r["patch_over_gaussian_iteration"] for r in rows]))}
    from bayesdock.result import write_json

    write_json(a.json, doc)
    print(json.dumps({k: v for k, v in doc.items() if k != "rows"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
