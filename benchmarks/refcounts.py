"""Where compiled code spends its reference counts: Numba's NRT_incref / NRT_decref calls per kernel.

Every array a Numba function binds to a variable (an argument, a tuple's member, an attribute) is
counted in and out with an atomic add on its memory record, unless Numba's pruning pass removes the
pair.  A helper called once a point with a tuple of arrays pays a dozen of them a point: in a warm
patch EM fit on 1k points they were a quarter of the time (``perf``, before 7960678), and they are
invisible in any profile of the kernels themselves (they run in Numba's runtime).

This script records, for one fit, the return address of every NRT_incref and NRT_decref call (the
two functions are rebuilt with a counter in front, before Numba compiles them) and names the
compiled function each address lies in.  It compiles everything itself, in a fresh Numba cache
(code loaded from a cache has no function names to map addresses to), so it takes a cold compile's
time (about a minute for EM, a few for RJMCMC), and it turns the background compile off.

Usage::

    python benchmarks/refcounts.py                           # patch EM on a 1k-point scan
    python benchmarks/refcounts.py --method rjmcmc --sweeps 400
    python benchmarks/refcounts.py --top 40

Counts are per fit and deterministic for a seed; times are not reported (the counter slows the
calls).  The function names are Numba's mangled ones with the type suffix cut.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import gc
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the histogram has 2**SLOT_BITS slots of 2**GRAIN_BITS bytes each, from the lowest compiled function
#: (2 GB: Numba's libraries are spread over 1-2 GB of address space)
SLOT_BITS, GRAIN_BITS = 27, 4


def _instrument(hist, base):
    """Rebuild NRT_incref / NRT_decref with ``hist[row, min((address - base[0]) >> GRAIN_BITS, last)] += 1`` in front
    (``base[0]`` is set once the kernels are compiled: the lowest address of their code)."""
    import llvmlite.ir as ir
    import numba.core.runtime.nrtdynmod as nrtdyn
    from numba.core import cgutils

    i64, i32 = ir.IntType(64), ir.IntType(32)
    last = hist.shape[1] - 1

    def record(module, name, row):
        fn = module.get_global(name)
        entry = fn.blocks[0]
        b = ir.IRBuilder(fn.insert_basic_block(0, name="count"))
        ra_fn = cgutils.get_or_insert_function(module, ir.FunctionType(ir.IntType(8).as_pointer(), [i32]),
                                               "llvm.returnaddress")
        ra = b.ptrtoint(b.call(ra_fn, [ir.Constant(i32, 0)]), i64)
        off = b.lshr(b.sub(ra, b.load(b.inttoptr(ir.Constant(i64, base.ctypes.data), i64.as_pointer()))),
                     ir.Constant(i64, GRAIN_BITS))
        slot = b.select(b.icmp_unsigned("<", off, ir.Constant(i64, last)), off, ir.Constant(i64, last))
        row0 = ir.Constant(i64, hist.ctypes.data + row * hist.shape[1] * hist.itemsize)
        p = b.inttoptr(b.add(row0, b.mul(slot, ir.Constant(i64, hist.itemsize))), i32.as_pointer())
        b.store(b.add(b.load(p), ir.Constant(i32, 1)), p)
        b.branch(entry)

    inc, dec = nrtdyn._define_nrt_incref, nrtdyn._define_nrt_decref

    def counted_inc(module, atomic):
        inc(module, atomic)
        record(module, "NRT_incref", 0)

    def counted_dec(module, atomic):
        dec(module, atomic)
        record(module, "NRT_decref", 1)

    nrtdyn._define_nrt_incref, nrtdyn._define_nrt_decref = counted_inc, counted_dec


def _functions():
    """(address, name) of every compiled function this process has, sorted."""
    from numba.core.codegen import JITCodeLibrary

    def is_lib(o):
        try:
            return type(o) is JITCodeLibrary
        except ReferenceError:  # a weak proxy whose object is gone
            return False

    out = set()
    for lib in [o for o in gc.get_objects() if is_lib(o)]:
        try:
            fns = [f for f in lib._final_module.functions if not f.is_declaration]
        except Exception:  # noqa: BLE001 - a library without a module (not finalised)
            continue
        for f in fns:
            try:
                addr = lib.get_pointer_to_function(f.name)
            except Exception:  # noqa: BLE001 - internal symbols have no address
                continue
            if addr:
                out.add((addr, f.name))
    return sorted(out)


def _short(name: str) -> str:
    """``samplers.families.patch.footprint.column_visible`` from Numba's mangled name (the length-
    prefixed parts after ``_ZN``, up to the ABI tags; ``cfunc.`` / ``cpython.`` wrappers keep their
    prefix)."""
    prefix, _, rest = name.rpartition("_ZN")
    parts, i = [], 0
    while i < len(rest) and rest[i].isdigit():
        j = i
        while j < len(rest) and rest[j].isdigit():
            j += 1
        n = int(rest[i:j])
        parts.append(rest[j:j + n])
        i = j + n
    return prefix + ".".join(parts) if parts else name


def attribute(hist, base, functions) -> dict:
    """{(function, 'inc' or 'dec'): calls} from the histogram; addresses past every named function's
    code, or past the histogram, under '?'."""
    import numpy as np

    starts = [a for a, _ in functions]
    out = collections.Counter()
    for row, kind in ((0, "inc"), (1, "dec")):
        for s in np.flatnonzero(hist[row]):
            addr = base + (int(s) << GRAIN_BITS)
            k = bisect.bisect_right(starts, addr) - 1
            end = starts[k + 1] if k + 1 < len(starts) else starts[k] + (1 << 20)
            inside = k >= 0 and s < hist.shape[1] - 1 and addr < min(end, starts[k] + (1 << 20))
            out[(_short(functions[k][1]) if inside else "?", kind)] += int(hist[row, s])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="em", choices=["em", "rjmcmc"])
    ap.add_argument("--family", default="patch", choices=["patch", "gaussian"])
    ap.add_argument("--size", default="1k", choices=["1k", "2k", "15k"])
    ap.add_argument("--sweeps", type=int, default=400, help="RJMCMC sweeps of the counted fit")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args(argv)
    cache = tempfile.mkdtemp(prefix="bayesdock-refcounts-")
    try:
        return _count(a, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def _count(a, cache) -> int:
    os.environ["NUMBA_CACHE_DIR"] = cache
    os.environ["BAYESDOCK_COMPILE_AHEAD"] = "0"
    import numpy as np

    hist = np.zeros((2, 1 << SLOT_BITS), dtype=np.int32)
    base = np.zeros(1, dtype=np.int64)
    _instrument(hist, base)
    sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]
    import latency

    kw = dict(method=a.method, family=a.family)
    if a.method == "rjmcmc":
        kw["sweeps"] = 40
    t0 = time.perf_counter()
    print(f"compiling in a fresh cache ({cache}) ...", file=sys.stderr)
    latency.timed_fit(latency.simulated_scan(a.size, 0).points, seed=0, **kw)
    print(f"compiled in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    functions = _functions()
    base[0] = functions[0][0]
    hist[:] = 0
    if a.method == "rjmcmc":
        kw["sweeps"] = a.sweeps
    latency.timed_fit(latency.simulated_scan(a.size, a.seed).points, seed=a.seed, **kw)
    counts = attribute(hist, int(base[0]), functions)
    span = (functions[-1][0] - functions[0][0]) / 2**20
    print(f"{a.method} {a.family} {a.size} seed {a.seed}: {int(hist[0].sum(dtype=np.int64)):,} increfs, "
          f"{int(hist[1].sum(dtype=np.int64)):,} decrefs; {len(functions)} compiled functions named, "
          f"their code over {span:.0f} MB")
    for (name, kind), c in counts.most_common(a.top):
        print(f"{c:14,d}  {kind}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
