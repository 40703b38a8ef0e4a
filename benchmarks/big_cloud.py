"""Load + preprocess + EM fit (select_k) of a synthetic 10^6-point cloud.

Run: ``python benchmarks/big_cloud.py [--quick] [--threads T] [--repeat R]``;
writes ``reports/big_cloud.json``.  ``--quick``: 10^5 points.  ``--repeat``:
time ``select_k`` R times per file (the machine may be shared: the report
gives the best, the median and the largest; the stage's seconds are the best).

The scene (sensor at the origin, 360 deg): a 7 x 12 m room (four walls, 2.6 m
high), a floor at z = -0.8 m and a ceiling at 1.8 m, two boxes (one behind the
sensor, y < 0), and 5 % clutter.  Points are drawn on the surfaces with 1 cm
range noise, then written as ``.npz`` and as binary ``.pcd``.  For each file
the stages are timed (wall clock): ``load_scan``, ``preprocess`` (defaults,
which include the voxel budget of 20 000 points), ``select_k`` (defaults).
Peak memory is reported two ways: ``tracemalloc`` (Python/NumPy allocations
per stage) and ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (the process's
peak resident set, which also counts Numba, libraries and the interpreter).
The times come from runs with tracemalloc off and the traced peaks from one
more run of each stage: tracing hooks every Python allocation and slows
``select_k`` (the report's ``em_select_k_traced_s`` is that traced run's time,
to set against ``em_select_k``), a cost no user pays.  Targets: EM fit <= 10 s,
peak <= 2 GB.

The preprocessing's voxel budget bounds EM's cost: whatever the cloud's size,
EM sees at most 20 000 points, so the fit costs the same for 10^5 and 10^6
points; load and preprocess scale linearly.  Of those, ``select_k`` searches
over K on a 5 000-point subsample and refines the best K on all of them
(``em_search_points``, ``em_refined_k`` in the report).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET_EM_S = 10.0
TARGET_PEAK_BYTES = 2 * 1024**3


def scene(n, seed=0):
    """(n, 3) float64 points of the room scene described in the module docstring."""
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1, zf, zc = -3.0, 4.0, -5.0, 7.0, -0.8, 1.8
    n_clutter = n // 20
    n_floor = n // 5
    n_ceil = n // 10
    n_box = n // 20
    n_wall = n - n_clutter - n_floor - n_ceil - 2 * n_box
    parts = []
    # walls: point counts proportional to length
    walls = [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]
    lens = np.array([math.dist(a, b) for a, b in walls])
    counts = rng.multinomial(n_wall, lens / lens.sum())
    for (a, b), m in zip(walls, counts):
        t = rng.uniform(0, 1, m)
        xy = np.array(a) + t[:, None] * (np.array(b) - np.array(a))
        parts.append(np.column_stack([xy, rng.uniform(zf, zc, m)]))
    parts.append(np.column_stack([rng.uniform(x0, x1, n_floor), rng.uniform(y0, y1, n_floor),
                                  np.full(n_floor, zf)]))
    parts.append(np.column_stack([rng.uniform(x0, x1, n_ceil), rng.uniform(y0, y1, n_ceil),
                                  np.full(n_ceil, zc)]))
    # two boxes' visible faces (one in front, one behind the sensor)
    for cx, cy, yaw in ((1.0, 3.0, 0.3), (-1.0, -2.5, -0.5)):
        m = n_box
        u = rng.uniform(-0.3, 0.3, m)
        face = rng.integers(0, 2, m)
        c, s = math.cos(yaw), math.sin(yaw)
        d = np.where(face == 0, -0.3, 0.3) * (1 if cy < 0 else -1)
        lx = np.where(face == 0, u, d)
        ly = np.where(face == 0, d, u)
        parts.append(np.column_stack([cx + c * lx - s * ly, cy + s * lx + c * ly,
                                      rng.uniform(zf, zf + 0.6, m)]))
    parts.append(np.column_stack([rng.uniform(x0, x1, n_clutter), rng.uniform(y0, y1, n_clutter),
                                  rng.uniform(zf, zc, n_clutter)]))
    P = np.vstack(parts)
    # range noise along the ray
    r = np.linalg.norm(P, axis=1, keepdims=True)
    P = P + P / np.maximum(r, 1e-9) * rng.normal(0, 0.01, (len(P), 1))
    return P[rng.permutation(len(P))]


def write_pcd_binary(path, pts):
    """A PCD v0.7 ``DATA binary`` file with float32 x y z."""
    n = len(pts)
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n")
    with open(path, "wb") as f:
        f.write(head.encode())
        f.write(np.ascontiguousarray(pts, dtype="<f4").tobytes())


def _rss_bytes():
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r if sys.platform == "darwin" else r * 1024)


def _timed(fn, *args, **kw):
    """Run ``fn(*args, **kw)``: (result, wall-clock seconds)."""
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def _traced_peak(fn, *args, **kw):
    """Run ``fn(*args, **kw)`` under tracemalloc: (peak traced bytes, seconds under tracing)."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    try:
        _, dt = _timed(fn, *args, **kw)
        return int(tracemalloc.get_traced_memory()[1]), dt
    finally:
        tracemalloc.stop()


def run(n, threads=None, seed=0, workdir=None, repeat=1):
    """Time the pipeline on ``.npz`` and ``.pcd`` files of an ``n``-point scene."""
    from bayesdock.em import select_k
    from bayesdock.scan import load_scan, preprocess, save_points_npz

    # warm the Numba caches (compile or load) outside the timed stages; 50 000
    # points leave enough after preprocessing for the parallel kernels too
    warm = scene(50_000, seed=1)
    select_k(preprocess(load_scan_array(warm)).points, k_range=[1, 2], seed=0, threads=threads)

    P = scene(n, seed)
    out = {"n_points": int(n), "files": {}}
    with tempfile.TemporaryDirectory(dir=workdir) as d:
        paths = {"npz": Path(d) / "big.npz", "pcd": Path(d) / "big.pcd"}
        save_points_npz(paths["npz"], P)
        write_pcd_binary(paths["pcd"], P)
        del P
        for kind, path in paths.items():
            scan, t_load = _timed(load_scan, path)
            pre, t_pre = _timed(preprocess, scan)
            sel, t_em = _timed(select_k, pre.points, seed=seed, threads=threads)
            t_ems = [t_em]
            for _ in range(repeat - 1):
                t_ems.append(_timed(select_k, pre.points, seed=seed, threads=threads)[1])
            t_em = min(t_ems)
            m_load = _traced_peak(load_scan, path)[0]
            m_pre = _traced_peak(preprocess, scan)[0]
            m_em, t_em_traced = _traced_peak(select_k, pre.points, seed=seed, threads=threads)
            fit = sel.best
            lab = fit.labels(pre.points)
            behind = pre.points[:, 1] < 0
            out["files"][kind] = {
                "bytes": path.stat().st_size,
                "seconds": {"load": round(t_load, 3), "preprocess": round(t_pre, 3),
                            "em_select_k": round(t_em, 3),
                            "total": round(t_load + t_pre + t_em, 3)},
                "tracemalloc_peak_bytes": {"load": m_load, "preprocess": m_pre, "em": m_em},
                "n_after_preprocess": pre.n_points,
                "voxel_size": pre.diagnostics.get("voxel_size"),
                "floor_z": pre.diagnostics.get("floor_z"),
                "ceiling_z": pre.diagnostics.get("ceiling_z"),
                "em_select_k_runs_s": {"best": round(min(t_ems), 3), "median": round(float(np.median(t_ems)), 3),
                                       "max": round(max(t_ems), 3), "n": len(t_ems)},
                "em_select_k_traced_s": round(t_em_traced, 3),
                "em_k": fit.k,
                "em_k_tried": sorted(sel.fits),
                "em_search_points": int(sel.search_points),
                "em_refined_k": list(sel.refined),
                "em_fbic": round(float(sel.scores[sel.best_k]), 1),
                "fraction_fitted_behind_sensor": round(float(behind.mean()), 3),
                "behind_sensor_to_components": round(float((lab[behind] >= 0).mean()), 3)
                if behind.any() else None,
            }
            del scan, pre, sel
    out["ru_maxrss_bytes"] = _rss_bytes()
    em_max = max(f["seconds"]["em_select_k"] for f in out["files"].values())
    tm_max = max(max(f["tracemalloc_peak_bytes"].values()) for f in out["files"].values())
    em_med = max(f["em_select_k_runs_s"]["median"] for f in out["files"].values())
    out["targets"] = {
        "em_seconds_max": em_max, "em_seconds_median_max": em_med, "em_target_s": TARGET_EM_S,
        "em_ok": em_max <= TARGET_EM_S,
        "peak_rss_bytes": out["ru_maxrss_bytes"], "peak_tracemalloc_bytes": tm_max,
        "peak_target_bytes": TARGET_PEAK_BYTES,
        "peak_ok": out["ru_maxrss_bytes"] <= TARGET_PEAK_BYTES,
    }
    return out


def load_scan_array(P):
    """A :class:`bayesdock.scan.Scan` from an array (for the warm-up)."""
    from bayesdock.scan import Scan

    return Scan(points=P)


def main(argv=None):
    """Run and write ``reports/big_cloud.json``."""
    from bayesdock.runtime import configure

    configure()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10^5 points instead of 10^6")
    ap.add_argument("--n", type=int, default=None, help="points (overrides --quick)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=1, help="time select_k this many times per file")
    ap.add_argument("--out", default=str(ROOT / "reports" / "big_cloud.json"))
    a = ap.parse_args(argv)
    import numba

    n = a.n or (100_000 if a.quick else 1_000_000)
    res = run(n, threads=a.threads, repeat=max(1, a.repeat))
    res.update({"schema": "bayesdock.bench.big_cloud/2", "timed_under_tracemalloc": False, "quick": bool(a.quick),
                "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                            "numba_threads": a.threads or numba.config.NUMBA_NUM_THREADS,
                            "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY")}})
    for kind, f in res["files"].items():
        s, m = f["seconds"], f["tracemalloc_peak_bytes"]
        print(f"{kind}: {n} points ({f['bytes'] / 1e6:.1f} MB) -> {f['n_after_preprocess']} after "
              f"preprocess (voxel {f['voxel_size']}), EM k = {f['em_k']}; load {s['load']:.2f} s, "
              f"preprocess {s['preprocess']:.2f} s, EM {s['em_select_k']:.2f} s"
              + (f" (of {f['em_select_k_runs_s']['n']}: median {f['em_select_k_runs_s']['median']:.2f}, "
                 f"max {f['em_select_k_runs_s']['max']:.2f})" if f['em_select_k_runs_s']['n'] > 1 else "")
              + f"; under tracemalloc {f['em_select_k_traced_s']:.2f} s"
              + f", search on {f['em_search_points']} points, refined K {f['em_refined_k']}; tracemalloc peak "
              f"load {m['load'] / 2**20:.0f} MiB, preprocess {m['preprocess'] / 2**20:.0f} MiB, "
              f"EM {m['em'] / 2**20:.0f} MiB", file=sys.stderr)
    t = res["targets"]
    print(f"peak RSS (ru_maxrss) {t['peak_rss_bytes'] / 2**20:.0f} MiB (target <= 2048: "
          f"{'ok' if t['peak_ok'] else 'MISSED'}); EM max {t['em_seconds_max']:.2f} s (target <= "
          f"{TARGET_EM_S:g}: {'ok' if t['em_ok'] else 'MISSED'}; medians up to {t['em_seconds_median_max']:.2f} s)",
          file=sys.stderr)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from bayesdock.files import atomic_write_text

    atomic_write_text(out, json.dumps(res, indent=1))
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
