"""Batch speed: ``bayesdock batch`` on N simulated scans, serially and on local worker processes.

Each run is the command users type, as a whole process, on a warm Numba cache (one small batch
runs first and is not counted), into a fresh output folder, so every scan is fitted.  It reports
the wall time of ``--workers 1`` (in one process), ``--workers W`` and, with ``--dask``, a Dask
``LocalCluster`` of W single-threaded worker processes, and their ratios to the serial time
(issue #10's target: 2 local workers <= 0.6 x serial).  It checks that every run's results are
the serial run's, wall times aside.

    python benchmarks/batch_speed.py                     # 8 scans, EM, 2 workers
    python benchmarks/batch_speed.py --scans 4 --method rjmcmc --dask

Writes reports/batch_speed.json.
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
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bayesdock.result import write_json  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
from helpers import without_times  # noqa: E402


def _bayesdock(args, env=None) -> float:
    """Wall seconds of one whole ``bayesdock`` process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **(env or {})}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "bayesdock.cli", *args], check=True, capture_output=True, env=env)
    return time.perf_counter() - t


def _results(folder: Path) -> dict:
    out = {}
    for p in sorted(folder.glob("*.json")):
        if p.name != "summary.json":
            res = without_times(json.loads(p.read_text()))
            res["diagnostics"].pop("batch", None)
            out[p.name] = res
    return out


def _dask_run(scans, fit_args, out: Path, workers: int) -> float:
    """Wall seconds of the batch on a LocalCluster of ``workers`` processes (cluster start included)."""
    from distributed import LocalCluster

    t = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        _bayesdock(["batch", *scans, *fit_args, "--dask", c.scheduler_address, "--out", str(out)])
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=8)
    ap.add_argument("--method", choices=("em", "rjmcmc"), default="em")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster")
    ap.add_argument("--out", default=str(ROOT / "reports" / "batch_speed.json"))
    a = ap.parse_args(argv)
    from sim import simulate

    fit_args = ["--method", a.method] + (["--chains", "2", "--sweeps", "200"] if a.method == "rjmcmc" else [])
    with tempfile.TemporaryDirectory(prefix="bd-batch-") as tmp:
        tmp = Path(tmp)
        scans = []
        for s in range(a.scans):
            p = tmp / f"scan{s:02d}.npz"
            simulate("box-wall" if s % 2 == 0 else "shifted", seed=100 + s).save(p)
            scans.append(str(p))
        _bayesdock(["batch", scans[0], *fit_args, "--workers", "1", "--out", str(tmp / "warm")])  # warm the cache
        runs = {"serial": _bayesdock(["batch", *scans, *fit_args, "--workers", "1", "--out", str(tmp / "serial")])}
        runs[f"{a.workers} local workers"] = _bayesdock(["batch", *scans, *fit_args, "--workers", str(a.workers),
                                                         "--out", str(tmp / "local")])
        same = {"local": _results(tmp / "local") == _results(tmp / "serial")}
        if a.dask:
            runs[f"dask, {a.workers} workers"] = _dask_run(scans, fit_args, tmp / "dask", a.workers)
            same["dask"] = _results(tmp / "dask") == _results(tmp / "serial")
        # each run's fits' own seconds, summed and the longest: the work the workers shared out
        folders = {"serial": "serial", f"{a.workers} local workers": "local", f"dask, {a.workers} workers": "dask"}
        fits = {name: [r["seconds"] for r in json.loads((tmp / folders[name] / "summary.json").read_text())["rows"]]
                for name in runs}
    serial = runs["serial"]
    print(f"{a.scans} scans, --method {a.method}, {os.cpu_count()} cores")
    for name, sec in runs.items():
        print(f"  {name:<22} {sec:7.1f} s   {sec / serial:5.2f} x serial   "
              f"(fits {sum(fits[name]):.1f} s summed, longest {max(fits[name]):.1f} s)")
    print("  results identical to the serial run's: "
          + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in same.items()))
    write_json(a.out, {"benchmark": "batch_speed", "scans": a.scans, "method": a.method, "workers": a.workers,
                       "cpu_count": os.cpu_count(), "machine": platform.platform(), "seconds": runs,
                       "ratio_to_serial": {k: v / serial for k, v in runs.items()}, "fit_seconds": fits,
                       "identical": same})
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
