"""Where a sweep of ``bayesdock rj1d``'s sampler spends its time: each move's share, in timestamp-counter ticks.

The sweep of :func:`samplers.families.normal1d.sweep.run_sweeps` written out again with the CPU's
timestamp counter (``llvm.readcyclecounter``) read between its moves, so each move's cost is
measured in the compiled loop itself (a profiler sees one inlined function).  The moves, their order
and their random draws are the sampler's own, so the chain is the sampler's chain; only the trace is
not recorded.  After a burn-in of ``--burn`` sweeps from R&G's start, ``--sweeps`` sweeps are timed.

Ticks are the counter's (constant rate on current x86 CPUs: ``ticks / seconds`` is printed), not core
cycles; compare moves within one run, and runs on one machine.

Usage::

    python benchmarks/rj1d_moves.py                  # the three R&G data sets, 200,000 sweeps each
    python benchmarks/rj1d_moves.py --data galaxy --sweeps 50000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from samplers.families import normal1d as nd  # noqa: E402
from samplers.families.normal1d.layout import ALPHA, DELTA, MOVE_SPLIT, Consts, G, H  # noqa: E402
from samplers.families.normal1d.moves.allocation import gibbs_alloc  # noqa: E402
from samplers.families.normal1d.moves.birthdeath import birth_death  # noqa: E402
from samplers.families.normal1d.moves.fixed import (  # noqa: E402
    gibbs_beta,
    gibbs_means,
    gibbs_variances,
    gibbs_weights,
)
from samplers.families.normal1d.moves.splitmerge import split_merge  # noqa: E402
from samplers.families.normal1d.sweep import init_state, new_state  # noqa: E402

DATA = ROOT / "tests" / "data" / "rg1997"
FILES = {"galaxy": "galaxy.dat", "enzyme": "enzyme.dat", "acidity": "acidity_log.dat"}
MOVES = ("weights", "means", "variances", "allocations", "beta", "split/merge", "birth/death")


@intrinsic
def _ticks(typingctx):
    """The CPU's timestamp counter."""
    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=ir.FunctionType(ir.IntType(64), []))
        return builder.call(fn, [])
    return types.int64(), codegen


@njit(cache=False)
def timed_sweeps(rng, cst, st, wk, cur, beta, n_sweeps, acc):
    """``n_sweeps`` sweeps as ``run_sweeps`` makes them; ``acc[m]`` += the ticks of move m, ``acc[7]``
    the ticks of the splits, ``acc[8]`` their number, ``acc[9]`` the sum of k."""
    P, kmax, K = cst.P, cst.kmax, st.K
    alpha, g, h, delta = P[ALPHA], P[G], P[H], P[DELTA]
    for _ in range(n_sweeps):
        t0 = _ticks()
        gibbs_weights(rng, cur, st, delta)
        t1 = _ticks()
        gibbs_means(rng, cur, cst, st, wk)
        t2 = _ticks()
        sp = gibbs_variances(rng, cur, cst, st, beta, wk)[2]
        t3 = _ticks()
        gibbs_alloc(rng, cur, cst, st, wk)
        t4 = _ticks()
        beta = gibbs_beta(rng, K[cur], sp, alpha, g, h)
        t5 = _ticks()
        t6 = t5
        t7 = t5
        if kmax > 1:
            cur, mv, _, _ = split_merge(rng, cur, cst, beta, st, wk)
            t6 = _ticks()
            cur = birth_death(rng, cur, cst, beta, st)[0]
            t7 = _ticks()
            if mv == MOVE_SPLIT:
                acc[7] += t6 - t5
                acc[8] += 1
        acc[0] += t1 - t0
        acc[1] += t2 - t1
        acc[2] += t3 - t2
        acc[3] += t4 - t3
        acc[4] += t5 - t4
        acc[5] += t6 - t5
        acc[6] += t7 - t6
        acc[9] += K[cur]
    return cur, beta


def measure(name: str, sweeps: int, burn: int, seed: int) -> dict:
    """Ticks a sweep of each move on data set ``name``, with the ticks per second and the mean k."""
    y = nd.read_data(DATA / FILES[name])
    pri = nd.Normal1dPriors.from_data(y).validate()
    cst = Consts(y, pri.as_array(), int(pri.k_max), 1.0, 0)
    st, wk = new_state(y.size, cst.kmax)
    rng = np.random.default_rng(seed)
    beta = init_state(rng, cst, st)
    acc = np.zeros(10, dtype=np.int64)
    cur, beta = timed_sweeps(rng, cst, st, wk, 0, beta, burn, acc)
    acc[:] = 0
    t = time.perf_counter()
    timed_sweeps(rng, cst, st, wk, cur, beta, sweeps, acc)
    dt = time.perf_counter() - t
    per = {m: acc[i] / sweeps for i, m in enumerate(MOVES)}
    splits = int(acc[8])
    return {"n": int(y.size), "seconds": dt, "ticks_per_second": float(acc[:7].sum() / dt), "mean_k": acc[9] / sweeps,
            "per_sweep": per, "split": acc[7] / max(splits, 1),
            "merge": (acc[5] - acc[7]) / max(sweeps - splits, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", default=list(FILES), choices=list(FILES))
    ap.add_argument("--sweeps", type=int, default=200_000)
    ap.add_argument("--burn", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    for name in a.data:
        r = measure(name, a.sweeps, a.burn, a.seed)
        tot = sum(r["per_sweep"].values())
        print(f"{name} (n = {r['n']}, mean k {r['mean_k']:.2f}): {tot:,.0f} ticks a sweep, {r['seconds']:.3f} s for "
              f"{a.sweeps:,} sweeps ({r['ticks_per_second'] / 1e9:.2f} G ticks/s)")
        for m, v in r["per_sweep"].items():
            print(f"  {m:12s} {v:8,.0f}  {100 * v / tot:5.1f} %")
        print(f"  a split {r['split']:,.0f}, a merge {r['merge']:,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
