"""Wall time of the same RJ chains in threads, in spawned processes and one after another.

    python benchmarks/chain_backends.py [--family patch|gaussian] [--scene box-wall] [--seed 0]
                                        [--chains 2] [--sweeps 400] [--repeats 3]

The scene is simulated and preprocessed as ``bayesdock fit`` does; EM's selection (the chains'
starts) is made once, untimed.  Then each repeat times one ``sample_patches`` /
``sample_planes`` call per backend, in turn (``threads=C``, ``processes=C``, ``threads=1``), so a
machine's load falls on all three alike; a process call's time includes starting its workers
(spawn, imports, Numba's cache), as a user pays it.  Every call must give the same chains bit for
bit (checked).  The load average before and after is recorded: on a shared machine the figures are
noisy.  "CPU / wall" is this process's CPU time over the wall time: above 1 for threads, the chains'
compiled sweeps ran at the same time (they release the GIL); near 0 for processes (the workers' CPU
is theirs).  Writes ``reports/chain_backends.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

BACKENDS = {"threads": lambda c: {"threads": c}, "processes": lambda c: {"processes": c},
            "serial": lambda c: {"threads": 1}}


def _setup(family: str, scene: str, seed: int):
    """``(points, sampler, its keyword arguments)``: the scene's points and EM starts, as the CLI makes them."""
    from bayesdock.priors import PlanePriors
    from bayesdock.scan import Scan, preprocess
    from bayesdock.sensor import Sensor
    from samplers.rjmcmc import em_starts, sample_patches, sample_planes
    from sim import simulate

    pre = preprocess(Scan(simulate(scene, seed=seed).points), lattice_aware=family == "patch")
    X = pre.points
    if family == "patch":
        from samplers.families.patch.select import make_problem, select_k

        prob = make_problem(X, Sensor.from_dict(pre.diagnostics["sensor"]))
        return X, sample_patches, {"sensor": prob.sensor, "init": select_k(prob, seed=seed)}
    pri = PlanePriors()
    return X, sample_planes, {"priors": pri, "init": em_starts(X, pri, None, seed=seed)}


def run(family: str, scene: str, seed: int, chains: int, sweeps: int, repeats: int) -> dict:
    X, sampler, kw = _setup(family, scene, seed)
    kw.update(chains=chains, sweeps=sweeps, seed=seed, progress=False)
    sampler(X, **{**kw, "sweeps": 5, "threads": 1})  # compile or load the kernels in this process
    times: dict[str, list[float]] = {b: [] for b in BACKENDS}
    cpu: dict[str, list[float]] = {b: [] for b in BACKENDS}  # this process's CPU time (not the workers')
    ref = None
    load0 = os.getloadavg()
    for _ in range(repeats):
        for name, args in BACKENDS.items():
            t0, c0 = time.perf_counter(), time.process_time()
            post = sampler(X, **kw, **args(chains))
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            if ref is None:
                ref = post
            elif not (np.array_equal(ref.log_post, post.log_post) and np.array_equal(ref.k, post.k)):
                raise AssertionError(f"{name}: other chains than the first run's")
    med = {b: statistics.median(t) for b, t in times.items()}
    return {"family": family, "scene": scene, "seed": seed, "n_points": int(X.shape[0]), "chains": chains,
            "sweeps": sweeps, "repeats": repeats, "cpu_count": os.cpu_count(), "seconds": times, "cpu_seconds": cpu,
            "median_seconds": med, "min_seconds": {b: min(t) for b, t in times.items()},
            "threads_over_processes": med["threads"] / med["processes"],
            "threads_over_serial": med["threads"] / med["serial"], "identical": True,
            "load_average_before": list(load0), "load_average_after": list(os.getloadavg())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", default="patch", choices=("patch", "gaussian"))
    ap.add_argument("--scene", default="box-wall")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--sweeps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "reports" / "chain_backends.json"))
    a = ap.parse_args(argv)
    from bayesdock.files import atomic_write_text

    r = run(a.family, a.scene, a.seed, a.chains, a.sweeps, a.repeats)
    print(f"{r['family']} on {r['scene']} ({r['n_points']} points), {r['chains']} chains x {r['sweeps']} sweeps, "
          f"{r['cpu_count']} cores, load {r['load_average_before'][0]:.1f} -> {r['load_average_after'][0]:.1f}")
    for b in BACKENDS:
        print(f"  {b:9s} median {r['median_seconds'][b]:6.2f} s  min {r['min_seconds'][b]:6.2f} s  "
              f"({', '.join(f'{t:.2f}' for t in r['seconds'][b])}); this process's CPU / wall "
              f"{sum(r['cpu_seconds'][b]) / sum(r['seconds'][b]):.2f}")
    print(f"  threads / processes {r['threads_over_processes']:.2f}, threads / serial {r['threads_over_serial']:.2f}; "
          "identical chains: yes")
    atomic_write_text(a.out, json.dumps(r, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
