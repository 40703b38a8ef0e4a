"""The EM-versus-MCMC benchmark suite: our methods and peer methods on the same simulated scans.

Methods (``--methods``, default all):

* ``em`` - bayesdock MAP-EM with its K criterion (``fit_scan(method="em")``:
  ``select_k`` then the classifier / objects / dock stages);
* ``rjmcmc`` - bayesdock reversible-jump MCMC (``fit_scan(method="rjmcmc")``);
  marked ``unavailable`` (with the reason) when the sampler cannot be imported
  or raises NotImplementedError; ``em`` and ``rjmcmc`` fit the paper's Gaussian family;
* ``em-patch``, ``rjmcmc-patch`` - the same with the sensor-space patch family
  (``family="patch"``, ``bayesdock fit``'s default);
* ``sklearn_gmm`` - scikit-learn GaussianMixture (full covariances), K by BIC;
* ``sklearn_dpgmm`` - scikit-learn BayesianGaussianMixture (Dirichlet process,
  n_components = the largest K; k = components with weight > 0.01);
* ``ransac`` - sequential RANSAC plane extraction (pyransac3d 0.7.0).

Scenes are ``sim.simulate("random", seed=s)`` for ``s = 7000, 7001, ...``
(outside the classifier's training seeds 1000-1399 and its test seeds 5000+).
The metrics are defined in :mod:`benchmarks.metrics`.  The closed docking loop
(``sim.closed_loop.run_closed_loop``, EM) runs on the first ``--loops``
scene seeds.  Also collected: the Richardson & Green (1997) galaxy p(k)
reproduction, the EM speed table (``reports/em_speed.json``) and sampler sweeps
per second.

Cases run in local processes (spawn, ``--workers``, default one per core;
``--workers 1`` runs them in this process) or on a Dask cluster
(``--dask ADDRESS``); each case's seed derives from its scene seed, so both
give the same results.  Dask workers must be able to import ``bayesdock``,
``sim``, ``samplers`` and ``benchmarks`` (this checkout on their ``sys.path``,
with the ``bench`` extra installed).

    python benchmarks/suite.py --quick           # 6 scenes, small settings (< 3 min on 2 cores)
    python benchmarks/suite.py                   # 50 scenes
    python benchmarks/suite.py --dask tcp://host:8786

Writes ``reports/benchmarks.json`` and ``reports/benchmarks.html``.  Top-level
keys of the JSON (schema ``bayesdock.bench.suite/1``): ``schema, created,
quick, settings, scenes, methods_requested, executor, machine, methods``
(per method: ``label, status, reason, summary``), ``cases`` (one record per
method and scene), ``closed_loop``, ``rg1997``, ``em_speed``,
``sweeps_per_second``, ``notes``, ``wall_seconds``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bayesdock.files import atomic_write_text  # noqa: E402
from benchmarks import cases as _cases  # noqa: E402  (the executors pickle benchmarks.cases.run_case)
from benchmarks.metrics import pooled_summary  # noqa: E402

SCHEMA = "bayesdock.bench.suite/1"
SEED_BASE = 7000
#: R&G (1997) Table 1, galaxy data, posterior of k
TABLE1_GALAXY = {3: .061, 4: .128, 5: .182, 6: .199, 7: .160, 8: .109, 9: .071,
                 10: .040, 11: .023, 12: .013, 13: .006, 14: .003}
REQUIRED_KEYS = ("schema", "created", "quick", "settings", "scenes", "methods_requested", "executor",
                 "machine", "methods", "cases", "closed_loop", "rg1997", "em_speed", "domain_shift",
                 "sweeps_per_second", "notes", "wall_seconds")


def settings_for(args) -> dict:
    """The run's settings from the command line (``--quick`` picks the small defaults)."""
    q = args.quick
    st = {
        "k_max": args.k_max or (8 if q else _prior_k_max()),
        "n_init": args.n_init or (2 if q else 4),
        "rj_chains": args.rj_chains or 2,
        "rj_sweeps": args.rj_sweeps or (150 if q else 1000),
        "ransac_thresh": 0.03, "ransac_min_inliers": 12, "ransac_max_planes": 20, "ransac_iterations": 1000,
        "loop_max_scans": 6,
        "threads": 1,
    }
    return st


def make_cases(scene_seeds, methods, loops, st) -> list[dict]:
    """All cases, the slow kinds first (better packing over the workers)."""
    out = []
    order = {"loop": 0, "rjmcmc-patch": 1, "rjmcmc": 2, "em-patch": 3, "em": 4, "sklearn_gmm": 5, "sklearn_dpgmm": 6,
             "ransac": 7}
    for s in scene_seeds[:loops]:
        out.append({"kind": "loop", "scene": int(s), "method": "em-closed-loop",
                    "seed": _cases.case_seed(s, "em-closed-loop"), "settings": st})
    for s in scene_seeds:
        for m in methods:
            out.append({"kind": "scene", "scene": int(s), "method": m, "seed": _cases.case_seed(s, m),
                        "settings": st})
    out.sort(key=lambda c: (order.get(c["method"] if c["kind"] == "scene" else "loop", 9), c["scene"]))
    for i, c in enumerate(out):
        c["id"] = i
    return out


def _bar(total, progress, desc):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=(None if progress is None else not progress), leave=False)


def _worker_init():
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_local(cases, workers: int, progress=None) -> list[dict]:
    """Run the cases in ``workers`` spawned processes (or here when ``workers == 1``)."""
    out = []
    with _bar(len(cases), progress, "benchmark cases") as bar:
        if workers <= 1:
            for c in cases:
                out.append(_cases.run_case(c))
                bar.update(1)
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                     initializer=_worker_init) as ex:
                futs = [ex.submit(_cases.run_case, c) for c in cases]
                for f in as_completed(futs):
                    out.append(f.result())
                    bar.update(1)
    return sorted(out, key=lambda r: r["id"])


def run_dask(cases, address: str, progress=None) -> list[dict]:
    """Run the cases on the Dask cluster at ``address`` (``Client.map`` over :func:`run_case`)."""
    from distributed import Client, as_completed

    out = []
    with Client(address) as client, _bar(len(cases), progress, "benchmark cases (dask)") as bar:
        futs = client.map(_cases.run_case, cases, pure=False)
        for f in as_completed(futs):
            out.append(f.result())
            bar.update(1)
    return sorted(out, key=lambda r: r["id"])


# --------------------------------------------------------------------------- extra tables


def tv(p: dict, q: dict) -> float:
    """Total variation distance between two dicts k -> probability."""
    ks = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in ks)


def rg_reproduction(sweeps: int, seed: int = 1, chains: int = 4) -> dict:
    """R&G (1997) galaxy p(k) from ``samplers.families.normal1d.sample`` against their Table 1."""
    from samplers.families import normal1d as nd

    y = nd.read_data(ROOT / "tests" / "data" / "rg1997" / "galaxy.dat")
    burn = sweeps // 5
    nd.sample(y, 50, 10, seed, chains=1, processes=1, progress=False)  # load the compiled kernels
    # chains one after another in this process: the cases are done, and sweeps/s is then per core
    res = nd.sample(y, sweeps, burn, seed, chains=chains, processes=1, progress=False)
    kp = res.k[:, burn:].astype(np.int64)
    kmax = int(kp.max())
    per_chain = np.stack([np.bincount(c, minlength=kmax + 1)[1:] / c.size for c in kp])  # (chains, kmax)
    pooled = {int(k): float(v) for k, v in res.k_posterior.items()}
    spread = per_chain.std(axis=0, ddof=1) / math.sqrt(chains) if chains > 1 else np.full(kmax, np.nan)
    rows = []
    for k in range(1, kmax + 1):
        rows.append({"k": k, "p": pooled.get(k, 0.0), "table1": TABLE1_GALAXY.get(k),
                     "mcse_ess": float(res.mcse.get(k, float("nan"))), "mcse_chains": float(spread[k - 1]),
                     "per_chain": [float(v) for v in per_chain[:, k - 1]]})
    ks = sum(kernel for kernel in res.kernel_seconds)
    # differences from Table 1 in units of the Monte Carlo error
    z = [abs(r["p"] - r["table1"]) / max(r["mcse_ess"], 1e-12) for r in rows if r["table1"] is not None]
    return {"data": "galaxy", "n": int(res.n), "sweeps": sweeps, "burn": burn, "chains": chains, "seed": seed,
            "rows": rows, "tv_to_table1": tv(pooled, TABLE1_GALAXY), "max_abs_diff": max(
                abs(pooled.get(k, 0.0) - v) for k, v in TABLE1_GALAXY.items()),
            "max_diff_in_mcse": float(max(z)) if z else None,
            "rhat_k": float(res.rhat_k), "ess_k": float(res.ess_k), "seconds": float(res.seconds),
            "sweeps_per_s_per_chain": float(sweeps * chains / ks) if ks > 0 else None,
            "acceptance": {k: float(res.acceptance[k]) for k in ("split", "merge", "birth", "death")}}


def domain_shift_table() -> dict:
    """The summaries of ``reports/domain_shift.json`` (``benchmarks/domain_shift.py``), when it was run."""
    p = ROOT / "reports" / "domain_shift.json"
    if not p.exists():
        return {"status": "absent", "note": "not run: python benchmarks/domain_shift.py [--cache DIR]"}
    try:
        d = json.loads(p.read_text())
        runs = {}
        for n, r in (d.get("runs") or {}).items():
            seeds = (r.get("settings") or {}).get("seeds") or []
            runs[n] = dict(r["summary"], seeds=f"{min(seeds)}-{max(seeds)}" if seeds else None)
        return {"status": "ok", "source": "reports/domain_shift.json", "runs": runs}
    except (OSError, ValueError, KeyError, TypeError) as e:
        return {"status": "failed", "note": f"reports/domain_shift.json unreadable ({e})"}


def em_speed_table(quick: bool) -> dict:
    """The EM-vs-scikit-learn per-iteration table: reports/em_speed.json, or a --quick run of it."""
    p = ROOT / "reports" / "em_speed.json"
    if p.exists():
        try:
            d = json.loads(p.read_text())
            d["source"] = "reports/em_speed.json"
            return d
        except (OSError, ValueError) as e:
            note = f"reports/em_speed.json unreadable ({e}); re-measured"
    else:
        note = "reports/em_speed.json absent; measured now with --quick"
    import importlib

    mod = importlib.import_module("benchmarks.em_speed")
    with tempfile.TemporaryDirectory() as td:
        out = Path(td) / "em_speed.json"
        mod.main(["--quick", "--out", str(out)])
        d = json.loads(out.read_text())
    d["source"] = note
    return d


def plane3d_speed(sweeps: int, st: dict, seed: int = SEED_BASE) -> dict:
    """Sweeps per second of the plane RJMCMC on one benchmark scene (one chain, this process)."""
    try:
        from samplers.rjmcmc import sample_planes
    except (ImportError, NotImplementedError) as e:
        return {"status": "unavailable", "reason": f"{type(e).__name__}: {e}"}
    from bayesdock.em import select_k
    from sim import simulate

    try:
        X = simulate("random", seed=seed).points
        sel = select_k(X, range(1, st["k_max"] + 1), n_init=st["n_init"], seed=0)
        sample_planes(X, chains=1, sweeps=20, seed=0, init=sel, processes=1, progress=False)  # warm
        best = None
        for rep in range(3):  # best of three: the machine may be shared
            t0 = time.perf_counter()
            post = sample_planes(X, chains=1, sweeps=sweeps, seed=rep, init=sel, processes=1, progress=False)
            wall = time.perf_counter() - t0
            cs = getattr(post, "chain_seconds", None)
            chain_s = float(cs[0]) if cs is not None and np.isfinite(cs[0]) else wall
            if best is None or chain_s < best[0]:
                best = (chain_s, wall, post)
        chain_s, wall, post = best
        kp = {int(k): float(v) for k, v in post.k_posterior().items()}
        return {"status": "ok", "scene": seed, "n_points": int(X.shape[0]), "em_k": int(sel.best_k),
                "sweeps": sweeps, "seconds": chain_s, "wall_seconds": wall, "sweeps_per_s": sweeps / chain_s,
                "k_mean": sum(k * v for k, v in kp.items()), "repeats": 3}
    except Exception as e:  # noqa: BLE001 - a sampler being written may fail; say so
        return {"status": "failed", "reason": f"{type(e).__name__}: {e}"}


# --------------------------------------------------------------------------- assembly


def _prior_k_max() -> int:
    from bayesdock.priors import PlanePriors

    return int(PlanePriors().k_max)


def _patch_k_max() -> int:
    from bayesdock.priors import PatchPriors

    return int(PatchPriors().k_max)


def summarise_methods(records, methods, k_max: int | None = None) -> dict:
    """Per method: status (ok / partial / unavailable / failed), reason and the pooled summary."""
    out = {}
    for m in methods:
        rs = [r for r in records if r["kind"] == "scene" and r["method"] == m]
        unav = [r for r in rs if r["status"] == "unavailable"]
        failed = [r for r in rs if r["status"] == "failed"]
        ok = [r for r in rs if r["status"] == "ok"]
        if unav and not ok:
            status, reason = "unavailable", unav[0].get("reason")
        elif failed and not ok:
            status, reason = "failed", failed[0].get("reason")
        elif failed or unav:
            status = "partial"
            reason = f"{len(failed) + len(unav)} of {len(rs)} scenes failed: " + str(
                (failed or unav)[0].get("reason"))
        else:
            status, reason = "ok", None
        fb = [r for r in ok if (r.get("extra") or {}).get("pipeline_error")]
        if fb and status == "ok":
            status = "partial"
            reason = (f"{len(fb)} of {len(rs)} scenes: the pipeline after EM failed "
                      f"({fb[0]['extra']['pipeline_error']}); their EM planes are scored, without objects")
        summ = pooled_summary(rs)
        limit = {"em": k_max, "sklearn_gmm": k_max, "sklearn_dpgmm": k_max, "rjmcmc": _prior_k_max(),
                 "em-patch": k_max, "rjmcmc-patch": _patch_k_max()}.get(m)
        if limit is not None and summ.get("k_values"):
            summ["k_limit"] = int(limit)
            summ["k_at_limit"] = sum(1 for k in summ["k_values"] if k >= limit)
        out[m] = {"label": _cases.LABELS.get(m, m), "status": status, "reason": reason, "summary": summ}
    return out


def summarise_loops(records) -> dict:
    """The closed-loop docking rate over the runs with a box to dock at."""
    rs = [r for r in records if r["kind"] == "loop"]
    if not rs:
        return {"status": "not run", "n": 0}
    ok = [r for r in rs if r["status"] == "ok"]
    with_target = [r for r in ok if r.get("has_target")]
    docked = sum(1 for r in with_target if r["docked"])
    return {"status": "ok" if ok else "failed", "n": len(rs), "failed": len(rs) - len(ok),
            "no_target": len(ok) - len(with_target), "with_target": len(with_target), "docked": docked,
            "rate": docked / len(with_target) if with_target else None,
            "failures": [{"scene": r["scene"], "reason": r.get("reason")} for r in rs if r["status"] != "ok"],
            "runs": [{k: r.get(k) for k in ("scene", "status", "docked", "has_target", "scans", "believes_docked",
                                            "final_distance_error", "final_heading_error", "seconds", "summary")}
                     for r in rs]}


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON through a temporary file in the same folder and :func:`os.replace`."""
    atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=False) + "\n")


def _machine() -> dict:
    d = {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}
    from importlib.metadata import PackageNotFoundError, version

    for mod, dist in (("numpy", "numpy"), ("numba", "numba"), ("sklearn", "scikit-learn"),
                      ("pyransac3d", "pyransac3d"), ("distributed", "distributed")):
        try:
            d[mod] = version(dist)
        except PackageNotFoundError:
            d[mod] = None
    try:
        d["load_average_at_start"] = list(os.getloadavg())
    except OSError:
        pass
    return d


NOTES = [
    "em and rjmcmc fit the paper's Gaussian plane family (fit_scan(family=\"gaussian\")); em-patch and "
    "rjmcmc-patch the sensor-space patch family that bayesdock fit and demo default to (where this run has "
    "them: --methods); the domain-shift card below is the patch family's (benchmarks/domain_shift.py), and "
    "so are the closed loops.",
    "Plain RANSAC has no vertical-plane constraint: it also returns floor-like and slanted planes; a plane "
    "whose normal is more than 10° from horizontal gets no yaw and cannot match a face.",
    "A Gaussian component of the scikit-learn mixtures is read as a plane through its mean with the normal "
    "along the covariance's smallest axis (no yaw unless that normal is within 10° of horizontal).",
    "Face recall: a vertical wall or box face with ≥ 12 returns is found when ≥ 80 % of its returns are "
    "assigned to planes within 5° yaw and 0.15 m of the face's plane "
    "(the rule of tests/unit/test_em_accuracy.py). "
    "Box tops (horizontal faces) are left out.",
    "Precision: fitted planes with ≥ 12 points that pass the same yaw/distance test for a face whose returns "
    "make up most of the plane's points; planes made mostly of table-leg returns are left out (legs are not "
    "planes). Counts are pooled over scenes before the ratios are taken.",
    "Objects (only where the pipeline interprets them; benchmarks/accuracy.py's rule, "
    "benchmarks/metrics.py::match_objects): objects with probability ≥ 0.5; same kind, centre within "
    "0.3 m (horizontal) of the true object's returns (walls: or of the wall itself; legs: 0.15 m of the leg's "
    "axis), yaw within 10° "
    "(walls mod 180°, boxes mod 90°); one-to-one, so a wall split in two counts one match and one false "
    "object; true walls with < 30 returns, boxes < 20 and legs < 8 are don't-care (finding one is neither "
    "a hit nor a false object, missing one no miss).",
    "Times are wall-clock seconds per scan with one thread per case and one case per core, on a shared "
    "machine: compare methods within this run only.",
]


def main(argv=None) -> dict:
    """Run the suite; returns the JSON document it wrote."""
    from bayesdock.runtime import configure

    configure()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=None, help="number of random scenes (default 50; quick 6)")
    ap.add_argument("--quick", action="store_true", help="6 scenes and small settings")
    ap.add_argument("--methods", default=",".join(_cases.METHODS),
                    help=f"comma-separated subset of {','.join(_cases.METHODS)}")
    ap.add_argument("--loops", type=int, default=None, help="closed docking loops (default 20; quick 3)")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default: one per core)")
    ap.add_argument("--dask", metavar="ADDRESS", default=None, help="run the cases on this Dask scheduler")
    ap.add_argument("--seed-base", type=int, default=SEED_BASE, help="first scene seed (default 7000)")
    ap.add_argument("--k-max", type=int, default=None, help="largest K tried (default PlanePriors().k_max; quick 8)")
    ap.add_argument("--n-init", type=int, default=None, help="EM random starts per K (default 4; quick 2)")
    ap.add_argument("--rj-sweeps", type=int, default=None, help="RJMCMC sweeps per chain (default 1000; quick 150)")
    ap.add_argument("--rj-chains", type=int, default=None, help="RJMCMC chains (default 2)")
    ap.add_argument("--rg-sweeps", type=int, default=None,
                    help="galaxy sweeps per chain (default 200000; quick 50000; 0 skips)")
    ap.add_argument("--speed-sweeps", type=int, default=None,
                    help="plane RJMCMC sweeps timed for sweeps/s (default 200; quick 50; 0 skips)")
    ap.add_argument("--json", type=Path, default=ROOT / "reports" / "benchmarks.json")
    ap.add_argument("--html", type=Path, default=ROOT / "reports" / "benchmarks.html")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in _cases.METHODS]
    if bad:
        ap.error(f"unknown method(s) {bad}; known: {', '.join(_cases.METHODS)}")
    n_scenes = a.scenes if a.scenes is not None else (6 if a.quick else 50)
    loops = a.loops if a.loops is not None else (3 if a.quick else 20)
    loops = max(0, min(loops, n_scenes))
    rg_sweeps = a.rg_sweeps if a.rg_sweeps is not None else (50_000 if a.quick else 200_000)
    speed_sweeps = a.speed_sweeps if a.speed_sweeps is not None else (50 if a.quick else 200)
    progress = False if a.no_progress else None
    st = settings_for(a)
    seeds = [a.seed_base + i for i in range(n_scenes)]
    cases = make_cases(seeds, methods, loops, st)
    t0 = time.perf_counter()
    if a.dask:
        executor = f"dask ({a.dask})"
        records = run_dask(cases, a.dask, progress)
    else:
        workers = a.workers or os.cpu_count() or 1
        executor = f"local processes (spawn) × {workers}" if workers > 1 else "this process (serial)"
        records = run_local(cases, workers, progress)
    case_wall = time.perf_counter() - t0
    doc = {
        "schema": SCHEMA, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "quick": bool(a.quick),
        "settings": {**st, "scenes": n_scenes, "loops": loops, "seed_base": a.seed_base, "rg_sweeps": rg_sweeps,
                     "speed_sweeps": speed_sweeps, "scene": "random"},
        "scenes": seeds, "methods_requested": methods, "executor": executor, "machine": _machine(),
    }
    doc["methods"] = summarise_methods(records, methods, st["k_max"])
    doc["cases"] = [r for r in records if r["kind"] == "scene"]
    doc["closed_loop"] = summarise_loops(records)
    doc["rg1997"] = ({"status": "skipped"} if rg_sweeps <= 0 else _guard(lambda: rg_reproduction(rg_sweeps)))
    doc["em_speed"] = _guard(lambda: em_speed_table(a.quick))
    doc["domain_shift"] = domain_shift_table()
    sps = {}
    if isinstance(doc["rg1997"], dict) and doc["rg1997"].get("sweeps_per_s_per_chain"):
        sps["rj1d"] = {"status": "ok", "data": "galaxy", "n": doc["rg1997"]["n"],
                       "sweeps_per_s": doc["rg1997"]["sweeps_per_s_per_chain"],
                       "source": "the R&G reproduction run (time in compiled code per chain)"}
    p = ROOT / "reports" / "rj1d_speed.json"
    if p.exists():
        try:
            rows = json.loads(p.read_text()).get("rows", [])
            sps["rj1d_reports"] = {"status": "ok", "source": "reports/rj1d_speed.json",
                                   "rows": [{k: r.get(k) for k in ("data", "n", "sweeps_per_s", "speed_vs_nmix")}
                                            for r in rows]}
        except (OSError, ValueError):
            pass
    if speed_sweeps > 0:
        sps["plane3d"] = plane3d_speed(speed_sweeps, st)
    doc["sweeps_per_second"] = sps
    doc["notes"] = list(NOTES)
    doc["case_wall_seconds"] = case_wall
    doc["wall_seconds"] = time.perf_counter() - t0
    doc = _cases._jsonable(doc)
    write_json_atomic(a.json, doc)
    from reports.benchmarks_page import build_benchmarks_page

    build_benchmarks_page(doc, a.html)
    _print_summary(doc, a.json, a.html)
    return doc


def _guard(fn):
    try:
        return fn()
    except Exception as e:  # noqa: BLE001 - one table failing must not lose the rest
        return {"status": "failed", "reason": f"{type(e).__name__}: {e}"}


def _print_summary(doc, jpath, hpath) -> None:
    def f(v, d=2):
        return "—" if v is None else f"{v:.{d}f}"

    print(f"{'method':<16} {'status':<11} {'recall':>6} {'prec':>6} {'F1':>6} {'yaw wall':>8} {'yaw box':>8} "
          f"{'k med':>5} {'s/scan':>7} {'obj F1':>6}")
    for m, d in doc["methods"].items():
        s = d["summary"]
        obj = (s.get("object") or {}).get("all", {}).get("f1") if s.get("object") else None
        print(f"{m:<16} {d['status']:<11} {f(s.get('face_recall')):>6} {f(s.get('face_precision')):>6} "
              f"{f(s.get('face_f1')):>6} {f(s.get('yaw_error_wall_median_deg')):>8} "
              f"{f(s.get('yaw_error_box_median_deg')):>8} {f(s.get('k_median'), 0):>5} "
              f"{f(s.get('seconds_median')):>7} {f(obj):>6}")
        if d["reason"]:
            print(f"    {d['reason']}")
    cl = doc["closed_loop"]
    if cl.get("n"):
        print(f"closed loop (EM): docked {cl['docked']}/{cl['with_target']} with a box "
              f"({cl['no_target']} without, {cl['failed']} failed)")
    rg = doc["rg1997"]
    if rg.get("rows"):
        print(f"R&G galaxy: TV to Table 1 = {rg['tv_to_table1']:.3f} ({rg['sweeps']} sweeps × {rg['chains']} chains)")
    print(f"wrote {jpath} and {hpath} in {doc['wall_seconds']:.0f} s")


if __name__ == "__main__":
    main()
