"""The one place that sets Numba's flags for the whole project.

Every compiled kernel in ``bayesdock``, ``samplers`` and ``sim`` is decorated
with :data:`njit` or :data:`pjit` from here, never with a bare ``numba.njit``,
so caching and fast-math choices stay uniform.

* ``cache=True``: compiled code is cached on disk.  The cache lives outside
  the source tree (``$NUMBA_CACHE_DIR``, by default
  ``~/.cache/bayesdock/numba``) so a checkout stays clean.
* fast-math is limited to re-association and contraction flags.  ``nnan`` and
  ``ninf`` are left out on purpose: the samplers depend on ``-inf``
  log-densities comparing and propagating correctly.
"""

from __future__ import annotations

import os
from pathlib import Path

if "NUMBA_CACHE_DIR" not in os.environ:
    _cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "bayesdock" / "numba"
    try:
        _cache.mkdir(parents=True, exist_ok=True)
        os.environ["NUMBA_CACHE_DIR"] = str(_cache)
    except OSError:  # read-only home: let Numba pick its default
        pass

# OpenMP threads that spin while waiting stall badly when the machine's cores are
# busy with other work (a 2-core robot computer always is); let them sleep.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402  (must come after NUMBA_CACHE_DIR is set)

#: fast-math flags that keep IEEE inf/nan semantics
FASTMATH = {"reassoc", "contract", "arcp", "nsz"}

njit = numba.njit(cache=True, fastmath=FASTMATH, nogil=True)
"""Serial kernel decorator."""

pjit = numba.njit(cache=True, fastmath=FASTMATH, nogil=True, parallel=True)
"""Parallel kernel decorator (use ``numba.prange`` inside)."""

njit_exact = numba.njit(cache=True, nogil=True)
"""Serial kernel decorator without fast-math, for code whose floating-point results
must be bit-identical whether it was compiled in this process or loaded from the
cache (an MCMC chain amplifies a last-bit difference into a different chain)."""

pjit_exact = numba.njit(cache=True, nogil=True, parallel=True)
"""Parallel kernel decorator without fast-math (see :data:`njit_exact`)."""

prange = numba.prange


def cache_is_warm(source) -> bool:
    """Whether Numba's disk cache holds code compiled from ``source`` (a module's file) as it is now.

    A heuristic for telling a user that the first run will compile: some cache
    index of the module exists and is newer than the source file (Numba
    recompiles when the source changed).  False when unsure.
    """
    src = Path(source)
    root = os.environ.get("NUMBA_CACHE_DIR")
    if not root or not src.exists():
        return False
    try:
        stamp = src.stat().st_mtime
        return any(p.stat().st_mtime >= stamp for p in Path(root).glob(f"*/{src.stem}.*.nbi"))
    except OSError:
        return False


def set_threads(n: int | None) -> None:
    """Set the number of Numba threads (``None`` keeps the default)."""
    if n is not None:
        numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
