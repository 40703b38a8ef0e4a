"""Run several MCMC chains in parallel processes, reproducibly, with progress.

A *worker* is a module-level function ``worker(rng, chain, task, report)``:

* ``rng`` - this chain's own ``numpy.random.Generator``, a child of the
  seed's generator made with ``Generator.spawn`` (so chain ``c`` is the same
  stream whatever the number of processes), or - when ``rng_states`` is
  given - that generator moved to a saved ``bit_generator.state``;
* ``chain`` - the chain's index;
* ``task`` - any picklable object (data, settings, initial state);
* ``report(n)`` - call it with the number of sweeps just finished, to drive
  the progress bar (cheap: it batches messages).  ``report.send(obj)``
  hands a picklable object to the parent's ``on_message(chain, obj)`` (in
  order, as soon as the parent reads it; used for checkpoints).

It returns a picklable result (usually a dict of arrays).  :func:`run_chains`
returns the results in chain order.

Interrupts: while :func:`run_chains` runs in the main thread, a first
SIGINT (Ctrl-C) does not kill anything half-way: the parent stops the
workers (worker processes are terminated; in-process, the chain stops at
its next ``report``), reads the complete messages they had sent, and raises
:class:`ChainsInterrupted` (a ``KeyboardInterrupt``) with the results of
the chains that had finished.  A second SIGINT raises ``KeyboardInterrupt``
at once.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from multiprocessing.connection import wait as _wait_conns
from typing import Any, Callable

import numpy as np

__all__ = ["run_chains", "chain_generators", "default_processes", "ChainsInterrupted"]


class ChainsInterrupted(KeyboardInterrupt):
    """SIGINT stopped :func:`run_chains`; ``results[c]`` is chain c's result or None."""

    def __init__(self, results):
        super().__init__("interrupted")
        self.results = results


class _Stop(Exception):
    """Raised inside an in-process worker (from ``report``) to stop it at a block end."""


def default_processes(chains: int) -> int:
    """One process per core, at most one per chain."""
    return max(1, min(chains, os.cpu_count() or 1))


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


def _process_main(worker, rngs, task, conn):
    """A worker process: run the chains the parent sends (``None`` ends), send everything back."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C does
    try:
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


def run_chains(
    worker: Callable[..., Any],
    task: Any,
    *,
    seed,
    chains: int = 4,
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
        Passed to every chain (pickled once per process when processes > 1).
    seed : int, None or SeedSequence
        The whole run's seed; chain ``c`` uses ``default_rng(seed).spawn(chains)[c]``.
    chains : int
    processes : int, optional
        Worker processes (default: one per core, at most ``chains``); 1 runs in
        this process.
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
        ``on_message(chain, obj)`` in this process for each ``report.send(obj)``.
    on_idle : callable, optional
        Called in this process after each batch of messages (e.g. to write a
        checkpoint once for several chains' messages).

    Raises
    ------
    ChainsInterrupted
        On SIGINT (see the module doc).
    """
    if chains < 1:
        raise ValueError("chains must be >= 1")
    rngs = chain_generators(seed, chains)
    if rng_states is not None:
        for c, st in enumerate(rng_states):
            if st is not None:
                rngs[c].bit_generator.state = st
    processes = default_processes(chains) if processes is None else max(1, int(processes))
    processes = min(processes, chains)
    if progress is None:
        progress = sys.stderr.isatty()
    done0 = sum(int(x) for x in initial_sweeps) if initial_sweeps is not None else 0
    bar = _progress_bar(total_sweeps_per_chain * chains, desc, progress, done0)

    def deliver(item):
        kind, c, payload = item
        if kind == "p":
            if bar is not None:
                bar.update(payload)
        elif kind == "m" and on_message is not None:
            on_message(c, payload)

    try:
        with _SigintFlag() as flag:
            if processes == 1:
                return _run_here(worker, rngs, task, chains, deliver, flag, on_idle)
            return _run_pool(worker, rngs, task, chains, processes, deliver, flag, on_idle)
    finally:
        if bar is not None:
            bar.close()


def _run_here(worker, rngs, task, chains, deliver, flag, on_idle):
    results: list[Any] = [None] * chains

    def check():
        if flag.hit:
            raise _Stop

    def sink(item):
        deliver(item)
        if item[0] == "m" and on_idle is not None:
            on_idle()

    for c in range(chains):
        rep = _Reporter(sink, c, check=check)
        try:
            out = worker(rngs[c], c, task, rep)
        except _Stop:
            raise ChainsInterrupted(results) from None
        rep.flush()
        results[c] = out
        if flag.hit and c < chains - 1:
            raise ChainsInterrupted(results)
    return results


def _run_pool(worker, rngs, task, chains, processes, deliver, flag, on_idle):
    ctx = mp.get_context("spawn")  # fork is unsafe after Numba's threads have started
    procs, conns = [], []
    results: list[Any] = [None] * chains
    finished = [False] * chains
    pending = list(range(chains))
    busy: dict[int, int] = {}  # connection index -> chain
    try:
        with _sigint_ignored():  # the children start with SIGINT ignored (kept across exec)
            for _ in range(processes):
                parent_end, child_end = ctx.Pipe(duplex=True)
                p = ctx.Process(target=_process_main, args=(worker, rngs, task, child_end), daemon=True)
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
            if flag.hit:
                raise _Stop
            ready = _wait_conns([conns[i] for i in alive], timeout=0.05)
            got = False
            for conn in ready:
                i = conns.index(conn)
                try:
                    item = conn.recv()
                except (EOFError, OSError):
                    alive.discard(i)
                    if i in busy:
                        procs[i].join(timeout=1.0)
                        raise RuntimeError(f"the worker process of chain {busy[i]} died "
                                           f"(exit code {procs[i].exitcode})") from None
                    continue
                kind, c = item[0], item[1]
                if kind == "e":
                    exc, tb = item[2], item[3]
                    exc.__cause__ = _RemoteTraceback(tb)
                    raise exc
                if kind == "r":
                    results[c], finished[c] = item[2], True
                    nxt = pending.pop(0) if pending else None
                    conn.send(nxt)
                    if nxt is None:
                        busy.pop(i, None)
                    else:
                        busy[i] = nxt
                else:
                    deliver(item)
                    got = got or kind == "m"
            if got and on_idle is not None:
                on_idle()
        for p in procs:
            p.join(timeout=2.0)
        return results
    except _Stop:
        _stop(procs)
        got = _drain(conns, deliver, results)
        if got and on_idle is not None:
            on_idle()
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
