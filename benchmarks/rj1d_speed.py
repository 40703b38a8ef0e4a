"""Speed of the compiled Richardson & Green (1997) sampler against P. J. Green's Nmix.

Times 200,000 sweeps (one chain, in this process) on each of R&G's three data sets,
after a warm-up call that compiles the kernels (or loads them from Numba's cache);
the compile/load time is reported on its own.  Prints sweeps/s and the ratio to
the Nmix reference times, the galaxy p(k) against R&G's Table 1, and writes
``reports/rj1d_speed.json``.

The Nmix reference times (200,000 sweeps: galaxy 1.2 s, enzyme 2.7 s, acidity 1.9 s)
are figures quoted in the project's issue, measured with Green's Fortran Nmix on
this machine class; they are not re-measured here.

Usage::

    python benchmarks/rj1d_speed.py            # 200,000 sweeps per data set
    python benchmarks/rj1d_speed.py --quick    # 20,000 sweeps (smoke test)
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from samplers.families import normal1d as nd

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "rg1997"

#: seconds for 200,000 sweeps with Green's Fortran Nmix (quoted, see module docstring)
NMIX_SECONDS_200K = {"galaxy": 1.2, "enzyme": 2.7, "acidity_log": 1.9}

#: R&G (1997) Table 1, galaxy data
TABLE1_GALAXY = {3: .061, 4: .128, 5: .182, 6: .199, 7: .160, 8: .109, 9: .071,
                 10: .040, 11: .023, 12: .013, 13: .006, 14: .003}


def tv(p: dict, q: dict) -> float:
    """Total variation distance between two dicts k -> probability."""
    ks = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in ks)


def main(argv=None) -> dict:
    """Run the benchmark; returns the report dict."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20,000 sweeps instead of 200,000")
    ap.add_argument("--sweeps", type=int, default=None, help="sweeps per data set")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per data set (best kept)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "rj1d_speed.json")
    args = ap.parse_args(argv)
    sweeps = args.sweeps or (20_000 if args.quick else 200_000)
    repeats = 1 if args.quick else max(1, args.repeats)

    t0 = time.perf_counter()
    y0 = nd.read_data(DATA / "galaxy.dat")
    nd.run_chain(np.random.default_rng(0), y0, 10, nd.Normal1dPriors.from_data(y0))
    compile_s = time.perf_counter() - t0

    rows = []
    galaxy_pk = None
    for name in ("galaxy", "enzyme", "acidity_log"):
        y = nd.read_data(DATA / f"{name}.dat")
        pr = nd.Normal1dPriors.from_data(y)
        best, out = np.inf, None
        for r in range(repeats):
            o = nd.run_chain(np.random.default_rng([args.seed, r]), y, sweeps, pr, chunk=sweeps)
            if o["seconds"] < best:
                best, out = o["seconds"], o
        burn = sweeps // 10
        k = out["k"][burn:].astype(int)
        pk = {int(j): float(c) / k.size for j, c in enumerate(np.bincount(k)) if c}
        mv, ac = out["move"][burn:], out["accepted"][burn:]
        acc = {}
        for m, mid, col in (("split", nd.MOVE_SPLIT, 0), ("merge", nd.MOVE_MERGE, 0),
                            ("birth", nd.MOVE_BIRTH, 1), ("death", nd.MOVE_DEATH, 1)):
            sel = mv[:, col] == mid
            acc[m] = float(ac[sel, col + 1].mean())
        nmix = NMIX_SECONDS_200K[name] * sweeps / 200_000
        rows.append(dict(data=name, n=int(y.size), sweeps=sweeps, seconds=best,
                         sweeps_per_s=sweeps / best, nmix_seconds=nmix,
                         speed_vs_nmix=nmix / best, mean_k=float(k.mean()),
                         k_posterior=pk, acceptance=acc))
        if name == "galaxy":
            galaxy_pk = pk

    print(f"compile / cache load: {compile_s:.2f} s (not included below)")
    print(f"{'data':<12}{'n':>5}{'sweeps':>9}{'seconds':>9}{'sweeps/s':>11}"
          f"{'Nmix s':>8}{'x Nmix':>8}   acceptance split/merge/birth/death")
    for r in rows:
        a = r["acceptance"]
        print(f"{r['data']:<12}{r['n']:>5}{r['sweeps']:>9}{r['seconds']:>9.3f}"
              f"{r['sweeps_per_s']:>11,.0f}{r['nmix_seconds']:>8.2f}{r['speed_vs_nmix']:>8.2f}"
              f"   {a['split']:.3f}/{a['merge']:.3f}/{a['birth']:.3f}/{a['death']:.3f}")
    print("(x Nmix > 1: faster than Nmix; Nmix times are quoted figures, not measured here)")
    d = tv(galaxy_pk, TABLE1_GALAXY)
    print(f"\ngalaxy p(k) after {sweeps - sweeps // 10:,} sweeps vs R&G Table 1 "
          f"(TV = {d:.4f}):")
    print("   k  ours   Table 1")
    for j in range(1, 16):
        print(f"  {j:>2}  {galaxy_pk.get(j, 0.0):.3f}  {TABLE1_GALAXY.get(j, 0.0):.3f}")

    report = dict(
        schema="bayesdock.bench.rj1d_speed/1", sweeps=sweeps, repeats=repeats,
        compile_seconds=compile_s, rows=rows, galaxy_tv_table1=d,
        nmix_reference="quoted Nmix (Fortran) times for 200,000 sweeps, from the issue: "
                       "galaxy 1.2 s, enzyme 2.7 s, acidity 1.9 s",
        machine=dict(python=platform.python_version(), processor=platform.processor(),
                     machine=platform.machine()),
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from bayesdock.files import atomic_write_text

    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out}")
    return report


if __name__ == "__main__":
    main()
