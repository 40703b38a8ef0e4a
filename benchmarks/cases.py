"""One benchmark case: one method on one simulated scene, or one closed docking loop.

:func:`run_case` is what the local process pool and a Dask cluster both run;
it takes and returns plain JSON-able dicts, so the same function works in any
executor.  Every case simulates its scene afresh from the scene seed (cheap),
and every random choice inside derives from the case's seed, itself derived
from the scene seed and the method name (:func:`case_seed`): the same scene
seeds give the same results whatever the executor or the order of the cases.
"""

from __future__ import annotations

import math
import time
import traceback
import zlib

import numpy as np

__all__ = ["METHODS", "LABELS", "case_seed", "run_case", "strip_timing"]

#: method keys in page order
METHODS = ("em", "rjmcmc", "em-patch", "rjmcmc-patch", "sklearn_gmm", "sklearn_dpgmm", "ransac")
#: our methods: ``em`` / ``rjmcmc`` fit the paper's Gaussian family, ``-patch`` the sensor-space patch family
OURS = ("em", "rjmcmc", "em-patch", "rjmcmc-patch")
LABELS = {
    "em": "bayesdock MAP-EM + fBIC, the paper's Gaussian family (ours)",
    "rjmcmc": "bayesdock RJMCMC, the paper's Gaussian family (ours)",
    "em-patch": "bayesdock MAP-EM + BIC, sensor-space patch family (ours; bayesdock fit's default)",
    "rjmcmc-patch": "bayesdock RJMCMC, sensor-space patch family (ours; bayesdock fit's default)",
    "sklearn_gmm": "scikit-learn GMM (full) + BIC",
    "sklearn_dpgmm": "scikit-learn Dirichlet-process GMM",
    "ransac": "RANSAC multi-plane (pyransac3d)",
}

_WARM = set()


def case_seed(scene_seed: int, name: str) -> int:
    """A 31-bit seed from the scene seed and a method (or loop) name."""
    ss = np.random.SeedSequence([int(scene_seed), zlib.crc32(name.encode())])
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


def _threads(n: int) -> None:
    from bayesdock.jit import set_threads

    set_threads(n)


def _warm(method: str) -> None:
    """Load the compiled kernels once per process, so the first case's time is not a load time."""
    if method in _WARM:
        return
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, 300), 2 + 0.01 * rng.normal(size=300), rng.uniform(-0.3, 0.3, 300)]
    if method in ("em", "rjmcmc"):  # the Gaussian family (the closed loop fits patches)
        from bayesdock.em import fit_em

        fit_em(X, 2, n_init=1, max_iter=5, warn=False)
    if method in ("em-patch", "rjmcmc-patch", "loop"):
        from bayesdock.pipeline import fit_scan

        try:
            fit_scan(X, method="em", family="patch", k_range=[1, 2], interpret=False)
        except Exception:  # noqa: BLE001 - the case itself reports what is wrong
            pass
    if method == "rjmcmc-patch":
        try:
            _rj_call(lambda: __import__("samplers.rjmcmc", fromlist=["x"]).sample_patches(
                X, chains=1, sweeps=3, seed=0, progress=False))
        except Exception:  # noqa: BLE001
            pass
    if method == "rjmcmc":
        try:
            _rj_call(lambda: __import__("samplers.rjmcmc", fromlist=["x"]).sample_planes(
                X, chains=1, sweeps=3, seed=0, progress=False))
        except Exception:  # noqa: BLE001 - the case itself reports what is wrong
            pass
    _WARM.add(method)


def _rj_call(fn):
    """Run ``fn`` with RJMCMC chains in this process (one case per core already)."""
    import samplers.rjmcmc as rj

    old = rj.default_workers
    rj.default_workers = lambda chains: 1
    try:
        return fn()
    finally:
        rj.default_workers = old


def _fit_from_result(points, res):
    from bayesdock.pipeline import component_labels
    from benchmarks.metrics import PlaneFit

    comps = res.get("components") or []
    planes = [{"center": [float(v) for v in c["mean"]],
               "yaw": None if c.get("yaw") is None else float(c["yaw"]) % math.pi} for c in comps]
    return PlaneFit(planes=planes, labels=component_labels(points, res), k=int(res["k"]["map"]))


def _em_only(points, seed, st, err):
    """EM planes without the pipeline's later stages (they failed with ``err``): no objects."""
    from bayesdock.em import select_k
    from benchmarks.metrics import PlaneFit

    t0 = time.perf_counter()
    sel = select_k(points, range(1, st["k_max"] + 1), n_init=st["n_init"], seed=np.random.default_rng(seed))
    fit = sel.best
    pf = PlaneFit(planes=[{"center": [float(v) for v in fit.mu[j]], "yaw": float(fit.theta[j])}
                          for j in range(fit.k)], labels=fit.labels(points), k=fit.k,
                  extra={"pipeline_error": f"{type(err).__name__}: {err}"})
    return pf, [], time.perf_counter() - t0


def _run_ours(method, points, seed, st):
    from bayesdock.pipeline import fit_scan

    method, _, family = method.partition("-")
    family = family or "gaussian"
    kw = dict(method=method, seed=seed, k_range=range(1, st["k_max"] + 1), n_init=st["n_init"], progress=False,
              family=family)
    extra = {}
    if method == "rjmcmc":
        kw.update(chains=st["rj_chains"], sweeps=st["rj_sweeps"])
        res = _rj_call(lambda: fit_scan(points, **kw))
        kp = {int(k): float(v) for k, v in res["k"]["posterior"].items()}
        extra = {"k_posterior": {str(k): v for k, v in sorted(kp.items())},
                 "k_mean": float(sum(k * v for k, v in kp.items())),
                 "rhat_k": res["diagnostics"].get("rhat_k"), "ess_k": res["diagnostics"].get("ess_k")}
    else:
        from bayesdock.errors import InputError

        try:
            res = fit_scan(points, **kw)
        except InputError:
            raise
        except Exception as e:  # noqa: BLE001 - a later stage (classifier, objects, dock) broke
            if family != "gaussian":
                raise  # the fallback below is the Gaussian EM's planes; the case reports the failure
            return _em_only(points, seed, st, e)
    t = res["diagnostics"].get("timings", {})
    extra.update({k: float(v) for k, v in t.items()})
    pf = _fit_from_result(points, res)
    pf.extra.update(extra)
    pf.extra["dock_found"] = bool(res.get("dock", {}).get("found"))
    return pf, res.get("objects") or [], float(res["diagnostics"]["seconds"])


def _scene_case(case):
    from benchmarks import metrics, peers
    from sim import simulate

    st = case["settings"]
    method, seed = case["method"], int(case["seed"])
    sc = simulate("random", seed=int(case["scene"]))
    X = np.ascontiguousarray(sc.points, dtype=np.float64)
    out = {"n_points": int(X.shape[0])}
    objects = None
    if method in OURS:
        if method.startswith("rjmcmc"):
            try:
                import samplers.rjmcmc  # noqa: F401
            except (ImportError, NotImplementedError) as e:
                return {**out, "status": "unavailable", "reason": f"{type(e).__name__}: {e}"}
        _warm(method)
        try:
            fit, objects, secs = _run_ours(method, X, seed, st)
        except (ImportError, NotImplementedError) as e:
            return {**out, "status": "unavailable", "reason": f"{type(e).__name__}: {e}"}
    else:
        t0 = time.perf_counter()
        if method == "sklearn_gmm":
            fit = peers.sklearn_gmm(X, range(1, st["k_max"] + 1), seed)
        elif method == "sklearn_dpgmm":
            fit = peers.sklearn_dpgmm(X, st["k_max"], seed)
        elif method == "ransac":
            fit = peers.ransac_planes(X, seed, thresh=st["ransac_thresh"], min_inliers=st["ransac_min_inliers"],
                                      max_planes=st["ransac_max_planes"], max_iteration=st["ransac_iterations"])
        else:
            raise ValueError(f"unknown method {method!r}")
        secs = time.perf_counter() - t0
    fm = metrics.face_metrics(sc, fit)
    out.update(status="ok", seconds=float(secs), k=int(fit.k), face=fm, extra=fit.extra,
               n_true_objects=len(metrics.true_objects(sc)))
    if objects:
        out["objects"] = metrics.object_metrics(sc, objects)
        out["n_objects"] = len(objects)
    return out


def _loop_case(case):
    from sim.closed_loop import run_closed_loop

    st = case["settings"]
    _warm("loop")
    t0 = time.perf_counter()
    r = run_closed_loop(scene="random", seed=int(case["scene"]), method="em", max_scans=st["loop_max_scans"],
                        fit_kwargs={"k_range": range(1, st["k_max"] + 1), "n_init": st["n_init"]})
    return {"status": "ok", "seconds": time.perf_counter() - t0, "docked": bool(r.get("docked")),
            "has_target": r.get("goal") is not None, "scans": int(r.get("scans", 0)),
            "believes_docked": bool(r.get("believes_docked")),
            "final_distance_error": r.get("final_distance_error"),
            "final_heading_error": r.get("final_heading_error"), "summary": str(r.get("summary", ""))}


def run_case(case: dict) -> dict:
    """Run one case; never raises (a failure is recorded with its reason)."""
    import numba
    from threadpoolctl import threadpool_limits

    from bayesdock.runtime import configure

    configure()  # before numba starts its thread pool (get_num_threads below)
    t0 = time.perf_counter()
    old_threads = numba.get_num_threads()
    _threads(case["settings"].get("threads", 1))
    head = {k: case[k] for k in ("id", "kind", "scene", "method", "seed")}
    try:
        with threadpool_limits(case["settings"].get("threads", 1)), np.errstate(all="ignore"):
            body = _loop_case(case) if case["kind"] == "loop" else _scene_case(case)
    except Exception as e:  # noqa: BLE001 - one failing case must not stop the suite
        body = {"status": "failed", "reason": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=6)}
    finally:
        _threads(old_threads)
    body["case_seconds"] = time.perf_counter() - t0
    return {**head, **_jsonable(body)}


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if v is None or isinstance(v, (str, int)):
        return v
    return str(v)


_TIMING = {"seconds", "case_seconds", "em_seconds", "rjmcmc_seconds", "traceback"}


def strip_timing(v):
    """A case record without its timings (for comparing runs)."""
    if isinstance(v, dict):
        return {k: strip_timing(x) for k, x in v.items() if k not in _TIMING and not k.endswith("_seconds")}
    if isinstance(v, list):
        return [strip_timing(x) for x in v]
    return v
