"""The one place that sets Numba's flags for the whole project.

Every compiled kernel in ``bayesdock``, ``samplers`` and ``sim`` is decorated
with :data:`njit` or :data:`pjit` from here, never with a bare ``numba.njit``,
so caching and fast-math choices stay uniform.

* ``cache=True``: compiled code is cached on disk where Numba puts it: in
  ``$NUMBA_CACHE_DIR`` when that is set, else in the ``__pycache__`` folder beside
  each source file (ignored by git, so a checkout stays clean), or in the user's
  cache folder where the source's folder is read-only.
* fast-math is limited to re-association and contraction flags.  ``nnan`` and
  ``ninf`` are left out on purpose: the samplers depend on ``-inf``
  log-densities comparing and propagating correctly.

Importing this module sets nothing: the runtime settings (:func:`bayesdock.runtime.configure`)
are an explicit call that the command line and the API entry points make.
"""

from __future__ import annotations

import contextlib
import importlib.util
import sys
import threading
import time

import numba
import numba.core.event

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

njit_exact_unchecked = numba.njit(cache=True, nogil=True, error_model="numpy")
""":data:`njit_exact` without the division-by-zero checks, for small kernels called once a point whose
divisions are guarded (or by constants).  A check is an exception exit, and an exception exit keeps
Numba's pruning pass from removing the reference counts of the arrays the function takes: an atomic
add in and out for each array, each call (``benchmarks/refcounts.py`` counts them)."""

pjit_exact = numba.njit(cache=True, nogil=True, parallel=True)
"""Parallel kernel decorator without fast-math (see :data:`njit_exact`)."""

njit_inline = numba.njit(inline="always", cache=True, nogil=True)
"""Decorator of the small shared pieces of arithmetic (the plane density's quadratic form, an M-step
update): Numba inlines them into the calling kernel before it compiles, so each caller keeps its own
flags (fast-math in EM, exact in the samplers) and its bits are those of the code written in place."""

prange = numba.prange


def is_cached(dispatcher) -> bool:
    """Whether the compiled kernel ``dispatcher`` would run without compiling: it has code in this
    process already, or Numba's disk cache holds a fresh entry for it.

    The disk check is Numba's own reader of the kernel's cache index (``FunctionCache``), so it
    looks where Numba caches (``$NUMBA_CACHE_DIR``, ``__pycache__`` beside the source, the
    per-user folder) and accepts an entry only when Numba would (the source's stamp and Numba's
    version match).  It reaches Numba's private ``_cache._cache_file``; False when unsure (no disk
    cache, or a Numba whose internals differ).
    """
    try:
        if dispatcher.overloads:
            return True
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - a heuristic: unsure means "not cached"
        return False


def caches_to_disk(dispatcher) -> bool:
    """Whether Numba saves ``dispatcher``'s compiled code to a disk cache (``cache=True`` and a
    writable cache folder found, JIT not disabled)."""
    from numba.core.caching import FunctionCache

    return not numba.config.DISABLE_JIT and isinstance(getattr(dispatcher, "_cache", None), FunctionCache)


def set_threads(n: int | None) -> None:
    """Set the number of Numba threads (``None`` keeps the default)."""
    if n is not None:
        numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))


@contextlib.contextmanager
def deferred_blas_probe():
    """Numba's first start in this process, inside the block, without its SciPy BLAS probe.

    Numba's first compile or cache load in a process imports its NumPy support, and
    ``numba.np.arraymath`` asks at import whether SciPy's BLAS is there by importing
    ``scipy.linalg`` (most of SciPy's shared code: 0.15-0.3 s, a sixth of ``bayesdock rj1d``'s
    start-up).  The answer (``_HAVE_BLAS``) only chooses how its compiled ``np.convolve`` and
    ``np.correlate`` take inner products.  Inside the block the probe answers "no" at once; after
    it the answer is set to whether SciPy is installed, which is what the probe finds when SciPy
    imports, so nothing compiled afterwards differs.  Compiled ``np.dot`` and ``np.linalg``
    import SciPy's BLAS themselves when a kernel first needs them, as always.  Where Numba has
    started already, or its modules are not as expected, the block changes nothing.
    """
    if "numba.np.arraymath" in sys.modules:
        yield
        return
    from numba.np import linalg as nplinalg

    probe = getattr(nplinalg, "ensure_blas", None)

    def answer_no():
        raise ImportError("SciPy's BLAS probe deferred (bayesdock.jit.deferred_blas_probe)")

    if probe is not None:
        nplinalg.ensure_blas = answer_no
    try:
        yield
    finally:
        if probe is not None:
            nplinalg.ensure_blas = probe
            arraymath = sys.modules.get("numba.np.arraymath")
            if arraymath is not None and getattr(arraymath, "ensure_blas", None) is answer_no:
                arraymath.ensure_blas = probe
                arraymath._HAVE_BLAS = importlib.util.find_spec("scipy") is not None


#: the packages whose kernels :func:`compile_progress` counts (others' compiles, e.g. ArviZ's, are not ours)
OWN_PACKAGES = ("bayesdock", "samplers", "sim")


class _CompileWatch(numba.core.event.Listener):
    """Counts this project's compiles (Numba's ``numba:compile`` events fire only on a cache miss)
    and reports them through ``say``: ``first`` once compiling has gone on for ``after`` seconds,
    then a line at the end of a compile every ``every`` seconds.

    Numba calls it inside its compiler lock, from whichever thread compiles (chains in threads
    included), so compiles never interleave; nothing it does may raise into a compile, so a
    failing ``say`` (a closed stderr) is ignored."""

    def __init__(self, say, every: float, first: str, after: float):
        self.say, self.every, self.first, self.after = say, float(every), first, float(after)
        self.lock = threading.Lock()
        self.done = 0
        self.depth = 0
        self.busy = 0.0  # seconds inside outermost compiles
        self.started = self.last = self.outer = None
        self.announced = False

    @staticmethod
    def _ours(event) -> bool:
        fn = getattr((event.data or {}).get("dispatcher"), "py_func", None)
        return (getattr(fn, "__module__", "") or "").split(".")[0] in OWN_PACKAGES

    def _tell(self, line: str) -> None:
        try:
            self.say(line)
        except Exception:  # noqa: BLE001 - never break a compile over a progress line
            pass

    def _maybe_announce(self, now: float) -> None:
        if not self.announced and now - self.started >= self.after:
            self.announced = True
            self.last = now
            if self.first:
                self._tell(self.first)

    def on_start(self, event):
        if not self._ours(event):
            return
        with self.lock:
            now = time.perf_counter()
            if self.started is None:
                self.started = self.last = now
            if self.depth == 0:
                self.outer = now
            self.depth += 1
            self._maybe_announce(now)

    def on_end(self, event):
        if not self._ours(event) or self.started is None:
            return
        with self.lock:
            now = time.perf_counter()
            self.done += 1
            self.depth = max(0, self.depth - 1)
            if self.depth == 0 and self.outer is not None:
                self.busy += now - self.outer
            self._maybe_announce(now)
            if self.announced and self.every > 0 and now - self.last >= self.every:
                self.last = now
                self._tell(f"bayesdock: still compiling: {self.done} kernels so far, {_minutes(now - self.started)}")

    def summary(self, at_least: float = 10.0) -> None:
        """Say how many kernels compiled and for how long, if it took ``at_least`` seconds."""
        if self.done and self.busy >= at_least:
            self._tell(f"bayesdock: compiled {self.done} kernels in {_minutes(self.busy)}; "
                       "they are cached for the next run")


def _minutes(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s} s" if m else f"{s} s"


@contextlib.contextmanager
def compile_progress(say=None, *, every: float = 20.0, after: float = 2.0, first: str | None = None,
                     summary_after: float | None = 10.0):
    """Inside the block, tell the user about Numba compiling this project's kernels.

    Nothing is said when every kernel loads from the cache (Numba compiles, and fires its
    ``numba:compile`` event, only on a miss), nor for compiles shorter than ``after`` seconds.
    Otherwise ``say(line)`` (default: a line on stderr) gets ``first`` (default: that it compiles
    once, for this machine) when compiling has gone on for ``after`` seconds, then, at the end of a
    compile, a line every ``every`` seconds (how many kernels, how long since the first started),
    and when the block ends normally, if the compiles took ``summary_after`` seconds or more, how
    many kernels and how long (``summary_after=None``: no summary; call ``watch.summary()``
    yourself).  Yields the watch (``done``: kernels compiled, ``busy``: seconds compiling).
    """
    if say is None:
        def say(line):
            print(line, file=sys.stderr, flush=True)
    if first is None:
        first = ("bayesdock: compiling the kernels for this machine (once: later runs load them from Numba's cache"
                 + (f"; a line every {every:g} s or so while it goes on)" if every > 0 else ")"))
    watch = _CompileWatch(say, every, first, after)
    with numba.core.event.install_listener("numba:compile", watch):
        yield watch
    if summary_after is not None:
        watch.summary(summary_after)
