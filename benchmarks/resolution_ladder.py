"""The resolution ladder: the same scenes scanned at finer and finer azimuth steps; k must not grow.

    python benchmarks/resolution_ladder.py [--seeds 5000-5003] [--steps 1,0.5,0.25,0.1]
                                           [--methods rjmcmc,rjmcmc-gaussian] [--sweeps 1000] [--json FILE]

Each scene (``sim.random_scene(seed)`` and the canonical ``box-wall``) is scanned by the default
16-channel sensor at each azimuth step, all of its returns kept (no point budget: the finest scan
has ten times the coarsest's returns), and fitted as ``bayesdock fit`` fits.  Reported per method
and step: the mode of k and its posterior mass, and the number of returns.  A family whose
components describe how the sensor sees a surface keeps its k as the returns multiply; the
paper's Gaussian family is the negative control (more returns buy more pieces).  Writes
``reports/resolution_ladder.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.surface_count import parse_seeds  # noqa: E402
from sim import visible_surfaces  # noqa: E402


def ladder_scan(scene: str, seed: int, step_deg: float):
    """The scene scanned by the default sensor with another azimuth step (same scene, same seed's noise stream)."""
    from sim import LidarConfig, simulate

    return simulate(scene, seed=seed, config=LidarConfig(hres_deg=float(step_deg)))


def fit_k(method: str, sc, seed: int = 0, chains: int = 4, sweeps: int = 1000) -> dict:
    """k's mode and posterior of one scan by ``method`` (``rjmcmc``, ``em``, ``*-gaussian``), all returns kept."""
    from bayesdock.pipeline import fit_scan
    from bayesdock.scan import Scan, preprocess

    meth, _, family = method.partition("-")
    family = family or "patch"
    pre = preprocess(Scan(sc.points), lattice_aware=family == "patch", voxel=None, max_points=None)
    kw = dict(method=meth, seed=seed, family=family, progress=False, preprocess_info=pre.diagnostics)
    if meth == "rjmcmc":
        kw.update(chains=chains, sweeps=sweeps)
    t0 = time.perf_counter()
    res = fit_scan(pre.points, **kw)
    post = {int(k): float(v) for k, v in res["k"]["posterior"].items()}
    k = int(res["k"]["map"])
    return {"k": k, "mass": post.get(k, 0.0), "posterior": {str(a): b for a, b in sorted(post.items())},
            "n_points": int(pre.points.shape[0]), "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="5000-5003", help="random scenes (box-wall is always added)")
    ap.add_argument("--steps", default="1,0.5,0.25,0.1", help="azimuth steps (degrees)")
    ap.add_argument("--methods", default="rjmcmc,rjmcmc-gaussian")
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--sweeps", type=int, default=1000)
    ap.add_argument("--json", default=str(ROOT / "reports" / "resolution_ladder.json"))
    a = ap.parse_args(argv)
    steps = [float(s) for s in a.steps.split(",")]
    methods = [m for m in a.methods.split(",") if m]
    scenes = [("box-wall", 0)] + [("random", s) for s in parse_seeds(a.seeds)]
    t0 = time.perf_counter()
    rows = []
    for name, seed in scenes:
        row = {"scene": name, "seed": seed, "steps": {}}
        for step in steps:
            sc = ladder_scan(name, seed, step)
            must, may = visible_surfaces(sc.truth)
            row["steps"][str(step)] = {"must": must, "may": may,
                                       **{m: fit_k(m, sc, chains=a.chains, sweeps=a.sweeps) for m in methods}}
            print(f"{name} {seed} step {step}: " + ", ".join(
                f"{m} k={row['steps'][str(step)][m]['k']} (N={row['steps'][str(step)][m]['n_points']})"
                for m in methods), file=sys.stderr, flush=True)
        rows.append(row)
    summary = {}
    for m in methods:
        grows = 0
        for r in rows:
            ks = [r["steps"][str(s)][m]["k"] for s in steps]
            grows += int(ks[-1] > ks[0])
        summary[m] = {"scenes": len(rows), "k_grew_from_coarsest_to_finest": grows,
                      "k_by_step": {r["scene"] + f":{r['seed']}": [r["steps"][str(s)][m]["k"] for s in steps]
                                    for r in rows}}
    doc = {"steps_deg": steps, "methods": methods, "sweeps": a.sweeps, "scenes": rows, "summary": summary,
           "seconds": time.perf_counter() - t0}
    from bayesdock.result import write_json

    write_json(a.json, doc)
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
