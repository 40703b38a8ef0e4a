"""Speed of ``bayesdock rj1d`` against P. J. Green's Nmix, as whole commands, on R&G's three data sets.

What a user waits for is the whole command, so that is what is timed: ``python -m bayesdock.cli
rj1d DATA --sweeps N --burn 0 --out ...`` (the ``bayesdock`` console script's ``main``), started as
a new process, wall time from start to exit.  Beside it:

* the kernel alone: ``normal1d.run_chain`` for N sweeps in this process, compiled code loaded and
  warm (what the old version of this benchmark reported on its own);
* the start-up: the whole command with ``--sweeps 1`` (interpreter, imports, Numba's target and
  the kernels' cache, the result file).  Whole minus kernel minus start-up is the rest (the
  diagnostics and the trace's summaries).

One untimed run per data set first fills Numba's cache and this checkout's bytecode cache, the
state of an installed package.

With ``NMIX=/path/to/Nmix`` (Green's Fortran program, built by the user from its published
source) Nmix runs in the same repeats, back to back with ours: ``Nmix -nN -nb0 galx`` in a
temporary folder holding ``galx.dat`` (Nmix reads ``<stem>.dat`` and writes into ``<stem>/``, which
must exist; ``enz`` and ``lnacid`` for the other two).  Without it the ratios are against the
issue's quoted Nmix figures for 200,000 sweeps (galaxy 1.2 s, enzyme 2.7 s, acidity 1.9 s), scaled
to N and labelled as not measured in this run.

Each process's CPU time (user + system) is recorded beside its wall time: on a shared machine a
process that waits for a core stretches its wall time much more than its CPU time.

It prints min and median over the repeats, the ratios (ours / Nmix: below 1 is faster than Nmix),
p(k) of the kernel runs (burn-in N/10) against R&G's Table 1 (galaxy) and against Nmix's own p(k)
when Nmix ran, and writes ``reports/rj1d_speed.json``.

Usage::

    python benchmarks/rj1d_speed.py                      # 200,000 sweeps, 3 repeats
    NMIX=/tmp/nmix/Nmix python benchmarks/rj1d_speed.py  # with Nmix measured side by side
    python benchmarks/rj1d_speed.py --quick              # 20,000 sweeps, 1 repeat (smoke test)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bayesdock.files import atomic_write_text
from samplers.families import normal1d as nd

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "rg1997"

#: our data file's stem -> the stem of the same data among Nmix's example files
NMIX_STEMS = {"galaxy": "galx", "enzyme": "enz", "acidity_log": "lnacid"}

#: seconds of wall time for 200,000 sweeps with Green's Fortran Nmix (quoted in the issue; not measured here)
NMIX_SECONDS_200K = {"galaxy": 1.2, "enzyme": 2.7, "acidity_log": 1.9}

#: user + system CPU seconds of each process that _wall ran, in order (a shared machine stretches the
#: wall time of a process that waits for a core; its CPU time much less)
CPU_SECONDS: list = []

#: R&G (1997) Table 1, galaxy data
TABLE1_GALAXY = {3: .061, 4: .128, 5: .182, 6: .199, 7: .160, 8: .109, 9: .071,
                 10: .040, 11: .023, 12: .013, 13: .006, 14: .003}


def tv(p: dict, q: dict) -> float:
    """Total variation distance between two dicts k -> probability."""
    ks = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in ks)


def _wall(cmd, cwd, write_bytecode=False) -> float:
    """Wall seconds of one process, from start to exit (its output thrown away).

    ``write_bytecode``: let Python write this checkout's ``__pycache__`` (an installed package has
    its bytecode; a shell that sets ``PYTHONDONTWRITEBYTECODE`` would otherwise time the compiling
    of the project's sources on every run).  The warm-up runs do; the timed runs read it.
    """
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    if write_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({proc.returncode}): {proc.stderr[-1000:]}")
    CPU_SECONDS.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
    return t


def ours_command(data: Path, sweeps: int, out: Path, seed: int) -> list:
    """The command a user runs (``bayesdock rj1d``), as this interpreter's ``-m bayesdock.cli``."""
    return [sys.executable, "-m", "bayesdock.cli", "rj1d", str(data), "--sweeps", str(sweeps), "--burn", "0",
            "--seed", str(seed), "--out", str(out)]


def nmix_k_posterior(folder: Path) -> dict:
    """p(k) from Nmix's ``1.k`` (its first block: k = 1..30)."""
    vals = [float(v) for v in (folder / "1.k").read_text().split()[:30]]
    return {k + 1: p for k, p in enumerate(vals) if p > 0}


def kernel_run(name: str, sweeps: int, seed: int) -> tuple[float, dict]:
    """Seconds of ``run_chain`` (compiled code, warm) and p(k) after N/10 burn-in."""
    y = nd.read_data(DATA / f"{name}.dat")
    out = nd.run_chain(np.random.default_rng(seed), y, sweeps, nd.Normal1dPriors.from_data(y), chunk=sweeps)
    k = out["k"][sweeps // 10:].astype(np.int64)
    return out["seconds"], {int(j): float(c) / k.size for j, c in enumerate(np.bincount(k)) if c}


def measure(names, sweeps: int, repeats: int, nmix: str | None, seed: int) -> dict:
    """Every timing, repeats interleaved (ours, then Nmix, per data set, per repeat)."""
    t = {n: {"ours": [], "startup": [], "kernel": [], "nmix": [], "ours_cpu": [], "nmix_cpu": []} for n in names}
    pk, nmix_pk = {}, {}
    y0 = nd.read_data(DATA / "galaxy.dat")
    nd.run_chain(np.random.default_rng(0), y0, 10, nd.Normal1dPriors.from_data(y0))  # load the kernels
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in names:
            _wall(ours_command(DATA / f"{name}.dat", 1, tmp / "warm.json", seed), ROOT, True)  # the caches
        for r in range(repeats):
            for name in names:
                data = DATA / f"{name}.dat"
                t[name]["ours"].append(_wall(ours_command(data, sweeps, tmp / "r.json", seed), ROOT))
                t[name]["ours_cpu"].append(CPU_SECONDS[-1])
                if nmix:
                    stem = NMIX_STEMS[name]
                    run = tmp / f"nmix{r}"
                    (run / stem).mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(data, run / f"{stem}.dat")
                    t[name]["nmix"].append(_wall([nmix, f"-n{sweeps}", "-nb0", stem], run))
                    t[name]["nmix_cpu"].append(CPU_SECONDS[-1])
                    nmix_pk[name] = nmix_k_posterior(run / stem)
                t[name]["startup"].append(_wall(ours_command(data, 1, tmp / "s.json", seed), ROOT))
                s, pk[name] = kernel_run(name, sweeps, seed + r)
                t[name]["kernel"].append(s)
    return {"times": t, "k_posterior": pk, "nmix_k_posterior": nmix_pk}


def _stats(xs):
    return {"min": min(xs), "median": statistics.median(xs), "all": xs} if xs else None


def summarise(m: dict, names, sweeps: int, nmix_measured: bool) -> list:
    """One row per data set: min/median of each timing, the ratios and p(k)'s distances."""
    rows = []
    for name in names:
        tt = m["times"][name]
        ours, kern, start = _stats(tt["ours"]), _stats(tt["kernel"]), _stats(tt["startup"])
        if nmix_measured:
            nm = _stats(tt["nmix"])
        else:
            q = NMIX_SECONDS_200K[name] * sweeps / 200_000
            nm = {"min": q, "median": q, "all": []}
        pk = m["k_posterior"][name]
        row = dict(data=name, n=int(nd.read_data(DATA / f"{name}.dat").size), sweeps=sweeps,
                   ours_wall=ours, nmix_wall=nm, nmix_measured=nmix_measured, kernel=kern, startup=start,
                   rest_median=ours["median"] - kern["median"] - start["median"],
                   ratio_wall_min=ours["min"] / nm["min"], ratio_wall_median=ours["median"] / nm["median"],
                   ratio_kernel_min=kern["min"] / nm["min"], ratio_kernel_median=kern["median"] / nm["median"],
                   sweeps_per_s=sweeps / kern["min"], speed_vs_nmix=nm["median"] / ours["median"],
                   ours_cpu=_stats(tt["ours_cpu"]), nmix_cpu=_stats(tt["nmix_cpu"]),
                   k_posterior=pk, mean_k=sum(k * p for k, p in pk.items()))
        if name == "galaxy":
            row["tv_table1"] = tv(pk, TABLE1_GALAXY)
        if name in m["nmix_k_posterior"]:
            row["nmix_k_posterior"] = m["nmix_k_posterior"][name]
            row["tv_nmix"] = tv(pk, m["nmix_k_posterior"][name])
        rows.append(row)
    return rows


def report(rows, sweeps: int, repeats: int, nmix_measured: bool) -> None:
    """The table on stdout."""
    print(f"{sweeps:,} sweeps, {repeats} repeat(s), seconds as min / median; ratio = ours / Nmix "
          "(below 1: faster than Nmix)")
    print(f"{'data':<12}{'Nmix wall':>14}{'ours wall':>14}{'ratio':>12}{'kernel':>14}{'k/Nmix':>12}"
          f"{'start-up':>14}{'rest':>7}")
    for r in rows:
        def mm(s):
            return f"{s['min']:.2f}/{s['median']:.2f}"
        print(f"{r['data']:<12}{mm(r['nmix_wall']):>14}{mm(r['ours_wall']):>14}"
              f"{r['ratio_wall_min']:>6.2f}/{r['ratio_wall_median']:.2f}{mm(r['kernel']):>14}"
              f"{r['ratio_kernel_min']:>6.2f}/{r['ratio_kernel_median']:.2f}{mm(r['startup']):>14}"
              f"{r['rest_median']:>7.2f}")
    if nmix_measured:
        print("Nmix: measured in this run, back to back with ours; CPU seconds (user + system, min / median): "
              + "; ".join(f"{r['data']} Nmix {r['nmix_cpu']['min']:.2f}/{r['nmix_cpu']['median']:.2f}, ours "
                          f"{r['ours_cpu']['min']:.2f}/{r['ours_cpu']['median']:.2f}" for r in rows))
    else:
        print("Nmix: NOT MEASURED IN THIS RUN - the issue's quoted figures (galaxy 1.2 s, enzyme 2.7 s, "
              "acidity 1.9 s for 200,000 sweeps), scaled to the sweeps; set NMIX=/path/to/Nmix to measure")
    for r in rows:
        extra = [f"TV to Table 1 = {r['tv_table1']:.4f}"] if "tv_table1" in r else []
        extra += [f"TV to Nmix's p(k) = {r['tv_nmix']:.4f}"] if "tv_nmix" in r else []
        print(f"{r['data']}: mean k {r['mean_k']:.2f}" + ("; " + ", ".join(extra) if extra else ""))


def main(argv=None) -> dict:
    """Run the benchmark; returns the report dict."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20,000 sweeps, 1 repeat")
    ap.add_argument("--sweeps", type=int, default=None, help="sweeps per data set (default 200,000)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per data set and program")
    ap.add_argument("--data", nargs="+", default=list(NMIX_STEMS), choices=list(NMIX_STEMS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "rj1d_speed.json")
    args = ap.parse_args(argv)
    sweeps = args.sweeps or (20_000 if args.quick else 200_000)
    repeats = 1 if args.quick else max(1, args.repeats)
    nmix = os.environ.get("NMIX") or None
    if nmix and not (Path(nmix).is_file() and os.access(nmix, os.X_OK)):
        raise SystemExit(f"NMIX={nmix} is not an executable file")
    load_before = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    m = measure(args.data, sweeps, repeats, nmix, args.seed)
    rows = summarise(m, args.data, sweeps, bool(nmix))
    report(rows, sweeps, repeats, bool(nmix))
    if load_before:
        print(f"load average (1, 5, 15 min) before the run: {', '.join(f'{v:.2f}' for v in load_before)} "
              f"on {os.cpu_count()} cores")
    doc = dict(schema="bayesdock.bench.rj1d_speed/2", sweeps=sweeps, repeats=repeats, rows=rows,
               command="python -m bayesdock.cli rj1d DATA --sweeps N --burn 0 --seed S --out OUT",
               nmix_command="Nmix -nN -nb0 STEM" if nmix else None, nmix_measured=bool(nmix),
               nmix_reference=None if nmix else "quoted Nmix (Fortran) wall times for 200,000 sweeps, from the "
                                                "issue, not measured in this run: galaxy 1.2 s, enzyme 2.7 s, "
                                                "acidity 1.9 s",
               machine=dict(python=platform.python_version(), processor=platform.processor(),
                            machine=platform.machine(), cpus=os.cpu_count(), load_average_before=load_before,
                            load_average=list(os.getloadavg()) if hasattr(os, "getloadavg") else None))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    print(f"\nwrote {args.out}")
    return doc


if __name__ == "__main__":
    main()
