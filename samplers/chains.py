"""Run several MCMC chains in parallel, reproducibly, with progress: in threads of this process by
default, in spawned processes as an option, or one after another.

A *worker* is a module-level function ``worker(rng, chain, task, report)``:

* ``rng`` - this chain's own ``numpy.random.Generator``, a child of the
  seed's generator made with ``Generator.spawn`` (so chain ``c`` is the same
  stream whatever the backend and the number of workers), or - when ``rng_states`` is
  given - that generator moved to a saved ``bit_generator.state``;
* ``chain`` - the chain's index;
* ``task`` - any object (data, settings, initial state); picklable for processes.  The
  chains share it in threads: a worker must not change it;
* ``report(n)`` - call it with the number of sweeps just finished, to drive
  the progress bar (cheap: it batches messages).  ``report.send(obj)``
  hands an object to the caller's ``on_message(chain, obj)`` (in order, in the
  calling thread, as soon as it reads it; used for checkpoints).  In threads the object
  itself travels (no copy): the worker must not change it after sending it.

It returns a result (usually a dict of arrays; picklable for processes).
:func:`run_chains` returns the results in chain order.

Where the chains run (:func:`chain_workers` decides, from ``threads`` / ``processes``):

* ``"threads"`` (the default, one per core, at most one per chain): daemon threads of this
  process.  The chains' sweeps are compiled ``nogil`` (:mod:`bayesdock.jit`), so they run
  in parallel while the Python between blocks takes turns.  Nothing is pickled and nothing
  is re-imported, so a script without an ``if __name__ == "__main__":`` guard, or read
  from stdin, samples as well.  A chain's Numba parallel kernels (the plane family's
  allocation pass, the EM responsibilities its start draws from) are then launched from
  several threads at once: Numba's ``tbb`` and ``omp`` threading layers allow that; its
  ``workqueue`` layer aborts the process when it sees it, so with that layer the chains run
  one after another instead (with a warning that says how to get threads).
* ``"processes"`` (``processes=N`` with N > 1): spawned worker processes, each re-importing
  the main module (scripts need the main guard).  For work that must not share this
  interpreter (a layer without thread safety, memory to give back when the chains end).
* ``"serial"`` (``threads=1`` or ``processes=1``): one chain after another in the calling
  thread.

All three give the same chains, bit for bit: each chain draws only from its own generator
and writes only its own state and scratch; the parallel kernels' results do not depend on
their thread count.

Interrupts: while :func:`run_chains` runs in the main thread, a first
SIGINT (Ctrl-C) does not kill anything half-way: the chains stop (worker processes are
terminated; threads and the serial loop stop at the chain's next ``report``, a block
end), the complete messages they had sent are delivered, and :class:`ChainsInterrupted`
(a ``KeyboardInterrupt``) is raised with the results of the chains that had finished.  A
second SIGINT raises ``KeyboardInterrupt`` at once (threads still running stop at their
next ``report``).

Failures: an exception in a worker reaches the caller as that exception (from a process,
with the child's traceback as its cause).  A worker process that dies gives a
``RuntimeError`` saying how (its exit code or signal) and when: before it started, the
likely reason is a main module that a spawned process cannot re-import.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import pickle
import queue
import signal
import sys
import threading
import time
import traceback
import warnings
from multiprocessing.connection import wait as _wait_conns
from typing import Any, Callable

import numba
import numpy as np

from bayesdock.runtime import cores

__all__ = ["run_chains", "chain_generators", "chain_workers", "default_workers", "default_processes",
           "layer_is_thread_safe", "ChainsInterrupted", "BACKENDS"]

#: where :func:`run_chains` may run the chains (:func:`chain_workers`)
BACKENDS = ("threads", "processes", "serial")

#: Numba threading layers whose parallel kernels may be launched from several threads at once
THREAD_SAFE_LAYERS = ("tbb", "omp")


class ChainsInterrupted(KeyboardInterrupt):
    """SIGINT stopped :func:`run_chains`; ``results[c]`` is chain c's result or None."""

    def __init__(self, results):
        super().__init__("interrupted")
        self.results = results


class _Stop(Exception):
    """Raised inside an in-process worker (from ``report``) to stop it at a block end."""


def default_workers(chains: int) -> int:
    """One worker (thread or process) per core this process may use (:func:`bayesdock.runtime.cores`),
    at most one per chain."""
    return max(1, min(chains, cores()))


#: the name this function had when the chains ran only in processes
default_processes = default_workers


def layer_is_thread_safe() -> tuple[bool, str]:
    """``(safe, name)`` of Numba's threading layer (started here if it was not yet).

    ``safe``: its parallel kernels may be launched from several threads at once (``tbb``,
    ``omp``); ``workqueue`` aborts the process when two threads launch at once.
    """
    numba.get_num_threads()  # starts the layer, so that it has a name
    name = str(numba.threading_layer())
    return name in THREAD_SAFE_LAYERS, name


def chain_workers(chains: int, *, threads: int | None = None, processes: int | None = None) -> tuple[str, int]:
    """Where :func:`run_chains` runs ``chains`` chains: ``(backend, workers)``.

    ``processes`` given: ``("processes", n)`` with n = min(processes, chains) > 1, else
    ``("serial", 1)``.  Otherwise threads: ``threads`` of them (default
    :func:`default_workers`), at most ``chains``; one is ``("serial", 1)``, and so is any
    number under a threading layer that is not thread-safe (:func:`layer_is_thread_safe`;
    with a ``RuntimeWarning``).  ``threads`` and ``processes`` together are a ``ValueError``.
    """
    if threads is not None and processes is not None:
        raise ValueError("give threads or processes, not both")
    if processes is not None:
        n = min(max(1, int(processes)), int(chains))
        return ("processes", n) if n > 1 else ("serial", 1)
    n = default_workers(chains) if threads is None else min(max(1, int(threads)), int(chains))
    if n == 1:
        return "serial", 1
    safe, layer = layer_is_thread_safe()
    if not safe:
        warnings.warn(f"chains run one after another: Numba's threading layer {layer!r} cannot launch parallel "
                      "kernels from several threads at once (install tbb, `pip install tbb`, to run them in "
                      "threads, or ask for processes)", RuntimeWarning, stacklevel=2)
        return "serial", 1
    return "threads", n


def chain_generators(seed, chains: int) -> list[np.random.Generator]:
    """The per-chain generators: children of ``default_rng(seed)``."""
    return np.random.default_rng(seed).spawn(chains)


class _Reporter:
    """The ``report`` a worker gets: ``report(n)`` and ``report.send(obj)``.

    ``sink(item)`` delivers ``("p", chain, n)`` / ``("m", chain, obj)``;
    ``check()`` may raise to stop the worker.
    """

    def __init__(self, sink, chain, every=0.2, check=None):
        self.sink, self.chain, self.every, self.check = sink, chain, every, check
        self.pending, self.last = 0, time.monotonic()

    def __call__(self, n: int):
        self.pending += int(n)
        now = time.monotonic()
        if self.sink is not None and (now - self.last) > self.every:
            self.flush()
            self.last = now
        if self.check is not None:
            self.check()

    def send(self, obj):
        self.flush()
        if self.sink is not None:
            self.sink(("m", self.chain, obj))
        if self.check is not None:
            self.check()

    def flush(self):
        if self.sink is not None and self.pending:
            self.sink(("p", self.chain, self.pending))
        self.pending = 0


def _progress_bar(total, desc, enabled, initial=0):
    if not enabled or total <= 0:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, initial=min(int(initial), total), desc=desc, unit="sweep", file=sys.stderr,
                leave=False, mininterval=0.5, dynamic_ncols=True)


def _swap_sigint(handler):
    """Install ``handler`` for SIGINT and return the previous one.

    None (and nothing changed) outside the main thread, or when the previous
    handler was set from C and so could not be put back.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        prev = signal.getsignal(signal.SIGINT)
        if prev is None:  # set from C: it could not be put back
            return None
        signal.signal(signal.SIGINT, handler)
    except ValueError:  # pragma: no cover - not the main interpreter
        return None
    return prev


class _SigintFlag:
    """While active (main thread only): the first SIGINT sets ``hit``, the second raises."""

    def __init__(self):
        self.hit = False
        self.prev = None

    def _handler(self, signum, frame):
        if self.hit:
            raise KeyboardInterrupt
        self.hit = True

    def __enter__(self):
        self.prev = _swap_sigint(self._handler)
        return self

    def __exit__(self, *exc):
        if self.prev is not None:
            signal.signal(signal.SIGINT, self.prev)
        return False


class _RemoteTraceback(Exception):
    def __init__(self, tb):
        self.tb = tb

    def __str__(self):
        return self.tb


@dataclasses.dataclass
class _Job:
    """What every backend gets: the worker, the chains' generators, the task, where messages go."""

    worker: Callable[..., Any]
    rngs: list
    task: Any
    deliver: Callable[[tuple], None]
    flag: _SigintFlag
    on_idle: Callable[[], None] | None


def run_chains(
    worker: Callable[..., Any],
    task: Any,
    *,
    seed,
    chains: int = 4,
    threads: int | None = None,
    processes: int | None = None,
    total_sweeps_per_chain: int = 0,
    progress: bool | None = None,
    desc: str = "sampling",
    rng_states=None,
    initial_sweeps=None,
    on_message: Callable[[int, Any], None] | None = None,
    on_idle: Callable[[], None] | None = None,
) -> list[Any]:
    """Run ``chains`` chains of ``worker`` and return their results in order.

    Parameters
    ----------
    worker : callable
        Module-level function ``worker(rng, chain, task, report)``.
    task : object
        Passed to every chain (shared in threads; pickled once per process for processes).
    seed : int, None or SeedSequence
        The whole run's seed; chain ``c`` uses ``default_rng(seed).spawn(chains)[c]``.
    chains : int
    threads, processes : int, optional
        Where the chains run (:func:`chain_workers`): by default in threads, one per core; ``threads=N``
        N at once; ``processes=N`` in N spawned processes (scripts need the main guard); 1, serially here.
    total_sweeps_per_chain : int
        For the progress bar.
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).
    rng_states : list of (dict or None), optional
        Per chain, a ``bit_generator.state`` to continue from instead of the
        spawned generator's start (None: the spawned start).
    initial_sweeps : list of int, optional
        Sweeps per chain already done (the progress bar starts there).
    on_message : callable, optional
        ``on_message(chain, obj)`` in the calling thread for each ``report.send(obj)``.
    on_idle : callable, optional
        Called in the calling thread after each batch of messages (e.g. to write a
        checkpoint once for several chains' messages).

    Raises
    ------
    ChainsInterrupted
        On SIGINT (see the module doc).
    """
    if chains < 1:
        raise ValueError("chains must be >= 1")
    backend, workers = chain_workers(chains, threads=threads, processes=processes)
    rngs = chain_generators(seed, chains)
    for c, st in enumerate(rng_states or []):
        if st is not None:
            rngs[c].bit_generator.state = st
    done0 = sum(int(x) for x in initial_sweeps) if initial_sweeps is not None else 0
    bar = _progress_bar(total_sweeps_per_chain * chains, desc, sys.stderr.isatty() if progress is None else progress,
                        done0)

    def deliver(item):
        kind, c, payload = item
        if kind == "p":
            if bar is not None:
                bar.update(payload)
        elif kind == "m" and on_message is not None:
            on_message(c, payload)

    try:
        with _SigintFlag() as flag:
            job = _Job(worker, rngs, task, deliver, flag, on_idle)
            if backend == "threads":
                return _ChainThreads(job, workers).run()
            if backend == "processes":
                return _run_pool(job, workers)
            return _run_here(job)
    finally:
        if bar is not None:
            bar.close()


def _run_here(job: _Job):
    chains = len(job.rngs)
    results: list[Any] = [None] * chains

    def check():
        if job.flag.hit:
            raise _Stop

    def sink(item):
        job.deliver(item)
        if item[0] == "m" and job.on_idle is not None:
            job.on_idle()

    for c in range(chains):
        rep = _Reporter(sink, c, check=check)
        try:
            out = job.worker(job.rngs[c], c, job.task, rep)
        except _Stop:
            raise ChainsInterrupted(results) from None
        rep.flush()
        results[c] = out
        if job.flag.hit and c < chains - 1:
            raise ChainsInterrupted(results)
    return results


class _ChainThreads:
    """The chains on ``n`` daemon threads of this process, ``job.deliver`` called in the calling one.

    The threads take chains in order from one queue and put everything they have to say
    (progress, messages, results, an exception, their own end) in another, which the
    calling thread reads; the first Ctrl-C (``job.flag``) or a chain's exception sets
    ``stop``, which each chain's ``report`` checks.  The threads are daemons, so a second
    Ctrl-C can end the program without waiting for a compiled block to finish.
    """

    def __init__(self, job: _Job, n: int):
        self.job, self.n = job, int(n)
        self.inbox: queue.Queue = queue.Queue()
        self.todo: queue.SimpleQueue = queue.SimpleQueue()
        for c in range(len(job.rngs)):
            self.todo.put(c)
        self.stop = threading.Event()

    def _check(self):
        if self.stop.is_set():
            raise _Stop

    def _body(self):
        c = None
        try:
            while not self.stop.is_set():
                try:
                    c = self.todo.get_nowait()
                except queue.Empty:
                    break
                rep = _Reporter(self.inbox.put, c, check=self._check)
                out = self.job.worker(self.job.rngs[c], c, self.job.task, rep)
                rep.flush()
                self.inbox.put(("r", c, out))
        except _Stop:
            pass
        except BaseException as e:  # noqa: BLE001 - every failure goes to the calling thread
            self.stop.set()
            self.inbox.put(("e", c, e))
        finally:
            self.inbox.put(("x", None, None))

    def _take(self) -> list[tuple]:
        """What the threads put since the last call: waits up to 50 ms for the first item."""
        try:
            items = [self.inbox.get(timeout=0.05)]
        except queue.Empty:
            return []
        while True:
            try:
                items.append(self.inbox.get_nowait())
            except queue.Empty:
                return items

    def run(self) -> list[Any]:
        results: list[Any] = [None] * len(self.job.rngs)
        error = None
        running = self.n
        for i in range(self.n):
            threading.Thread(target=self._body, name=f"bayesdock-chains-{i}", daemon=True).start()
        try:
            while running:
                if self.job.flag.hit:
                    self.stop.set()  # each chain stops at its next report; their messages still come
                got = False
                for kind, c, payload in self._take():
                    if kind == "x":
                        running -= 1
                    elif kind == "r":
                        results[c] = payload
                    elif kind == "e":
                        error = error or (c, payload)
                    elif error is None:
                        self.job.deliver((kind, c, payload))
                        got = got or kind == "m"
                if got and self.job.on_idle is not None:
                    self.job.on_idle()
        finally:
            self.stop.set()  # also on a second Ctrl-C, or an error in on_message / on_idle
        if error is not None:
            c, exc = error
            exc.add_note(f"(in the thread of chain {c})")
            raise exc
        if self.job.flag.hit and any(r is None for r in results):
            raise ChainsInterrupted(results)
        return results


def _process_main(worker, rngs, task, conn):
    """A worker process: say it started, run the chains the parent sends (``None`` ends), send
    everything back."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C does
    try:
        conn.send(("s", -1, os.getpid()))
        while True:
            c = conn.recv()
            if c is None:
                break
            rep = _Reporter(conn.send, c)
            try:
                out = worker(rngs[c], c, task, rep)
                rep.flush()
                conn.send(("r", c, out))
            except BaseException as e:  # noqa: BLE001 - every failure goes to the parent
                tb = traceback.format_exc()
                try:
                    pickle.dumps(e)
                except Exception:  # noqa: BLE001
                    e = RuntimeError(f"{type(e).__name__}: {e}")
                conn.send(("e", c, e, tb))
                break
    except (EOFError, OSError, BrokenPipeError):  # the parent went away
        pass
    finally:
        conn.close()


def _main_module_problem() -> str | None:
    """Why a spawned process could not re-import this program's main module (None: it can).

    A spawned worker first runs the main module again (as ``__mp_main__``), from its name or
    its file; a program read from stdin (``python - < script.py``) has the file ``<stdin>``,
    which does not exist.  (An interactive session has no file, and spawn then skips it.)
    """
    main = sys.modules.get("__main__")
    if main is None or getattr(getattr(main, "__spec__", None), "name", None) is not None:
        return None
    path = getattr(main, "__file__", None)
    if path is None or os.path.isfile(path):
        return None
    return (f"the main module's file {path!r} does not exist (a program read from stdin or a pipe), "
            "so a spawned worker process cannot re-import it")


def _death_message(chain: int, exitcode, started: bool) -> str:
    """The error of a worker process that died running ``chain``: how, and the likely reason."""
    if exitcode is None:
        how = "exit code unknown"
    elif exitcode < 0:
        try:
            how = f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exit code {exitcode}"
    msg = f"the worker process of chain {chain} died ({how})"
    if not started:
        return (msg + " before it started: a spawned worker first re-imports the main module, and that failed "
                "(its traceback, if any, is on stderr above).  A script that samples in processes must do so "
                "under `if __name__ == \"__main__\":`; threads, the default (leave processes unset), need no guard")
    if exitcode == -signal.SIGKILL:
        return msg + " while sampling: out of memory (the kernel's OOM killer), or killed from outside"
    return msg + " while sampling: a crash in compiled code, or os._exit / sys.exit in the worker"


def _run_pool(job: _Job, processes: int):
    why = _main_module_problem()
    if why is not None:
        raise RuntimeError(f"cannot run the chains in worker processes: {why}; run them in threads "
                           "(the default: leave processes unset)")
    chains = len(job.rngs)
    ctx = mp.get_context("spawn")  # fork is unsafe after Numba's threads have started
    procs, conns = [], []
    results: list[Any] = [None] * chains
    finished = [False] * chains
    pending = list(range(chains))
    busy: dict[int, int] = {}  # connection index -> chain
    started: set[int] = set()  # connection indices whose process said it started
    try:
        with _sigint_ignored():  # the children start with SIGINT ignored (kept across exec)
            for _ in range(processes):
                parent_end, child_end = ctx.Pipe(duplex=True)
                p = ctx.Process(target=_process_main, args=(job.worker, job.rngs, job.task, child_end), daemon=True)
                p.start()
                child_end.close()  # so a dead child reads as EOF here, never as a hang
                procs.append(p)
                conns.append(parent_end)
        for i in range(processes):
            c = pending.pop(0)
            conns[i].send(c)
            busy[i] = c
        alive = set(range(processes))
        while not all(finished):
            if job.flag.hit:
                raise _Stop
            got = False
            for conn in _wait_conns([conns[i] for i in alive], timeout=0.05):
                i = conns.index(conn)
                try:
                    item = conn.recv()
                except (EOFError, OSError):
                    alive.discard(i)
                    if i in busy:
                        procs[i].join(timeout=1.0)
                        raise RuntimeError(_death_message(busy[i], procs[i].exitcode, i in started)) from None
                    continue
                kind, c = item[0], item[1]
                if kind == "s":
                    started.add(i)
                elif kind == "e":
                    exc, tb = item[2], item[3]
                    exc.__cause__ = _RemoteTraceback(tb)
                    raise exc
                elif kind == "r":
                    results[c], finished[c] = item[2], True
                    nxt = pending.pop(0) if pending else None
                    conn.send(nxt)
                    if nxt is None:
                        busy.pop(i, None)
                    else:
                        busy[i] = nxt
                else:
                    job.deliver(item)
                    got = got or kind == "m"
            if got and job.on_idle is not None:
                job.on_idle()
        for p in procs:
            p.join(timeout=2.0)
        return results
    except _Stop:
        _stop(procs)
        got = _drain(conns, job.deliver, results)
        if got and job.on_idle is not None:
            job.on_idle()
        raise ChainsInterrupted(results) from None
    finally:
        _stop(procs)
        for conn in conns:
            conn.close()


class _sigint_ignored:
    """Ignore SIGINT for a moment (main thread only).

    A process started meanwhile inherits the ignored signal from its very
    first instruction, so a Ctrl-C at a terminal (which reaches the whole
    process group) never prints a traceback from a starting worker.
    """

    def __enter__(self):
        self.prev = _swap_sigint(signal.SIG_IGN)
        return self

    def __exit__(self, *exc):
        if self.prev is not None:
            signal.signal(signal.SIGINT, self.prev)
        return False


def _stop(procs):
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5.0)
        if p.is_alive():  # pragma: no cover
            p.kill()
            p.join(timeout=5.0)


def _drain(conns, deliver, results):
    """After the workers are gone: deliver every complete message still in the pipes."""
    got = False
    for conn in conns:
        while True:
            try:
                if not conn.poll(0):
                    break
                item = conn.recv()
            except (EOFError, OSError, pickle.UnpicklingError, ValueError):
                break  # the end of the pipe, or a message cut off by the termination
            if item[0] == "r":
                results[item[1]] = item[2]
            elif item[0] in ("p", "m"):
                deliver(item)
                got = got or item[0] == "m"
    return got
