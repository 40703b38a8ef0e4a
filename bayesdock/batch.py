"""Many scans, one RESULT.json each: what ``bayesdock batch`` runs.

The inputs are scan files, or every PointCloud2 message of one topic of a ROS bag (its *frames*).
Each is fitted as ``bayesdock fit`` fits one scan, with the same settings for all, and its result
goes to ``OUT/<name>.json``; ``OUT/summary.csv`` and ``OUT/summary.json`` hold one row per input
(what was found, the dock decision, the seconds, or why the input could not be read).

* **Nothing lost, nothing half-written.**  Results travel back to this process, which writes each
  one atomically (:func:`bayesdock.result.write_json`) as soon as it arrives, so a worker that dies
  leaves no partial file and a stopped batch keeps every result it finished.
* **Resumes.**  An input whose output exists, was written by a batch with the same settings
  (``diagnostics.batch.settings``) and reads as a result is skipped; an output made with other
  settings is an error, so a rerun never mixes two settings in one folder.
* **Where the work runs.**  Local worker processes by default (one per core, at most one per
  input; each with twice its share of the cores for Numba's threads, :func:`worker_threads`; the
  largest scans start first, :func:`largest_first`), in this process with
  ``workers=1``, or on a Dask cluster (``dask="tcp://host:8786"``: the optional ``dask`` extra).
  Every input is fitted with the batch's seed, whatever worker takes it, so all three give the
  same results.
* **Bad inputs do not stop the batch**: their row says why (the one-line message ``fit`` would
  print), and the command exits with status 2 at the end.
"""

from __future__ import annotations

import csv
import io
import json
import math
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass, field
from pathlib import Path

from bayesdock.errors import InputError
from bayesdock.files import atomic_write_text
from bayesdock.io import BAG_EXTENSIONS, load_scan
from bayesdock.pipeline import fit_scan
from bayesdock.preprocess import prepared_points
from bayesdock.result import read_json, to_jsonable, write_json
from bayesdock.target import Target
from samplers.warmup import AHEAD_VARIABLE

__all__ = ["Frame", "BatchSettings", "BatchSummary", "frames_of", "fit_frame", "largest_first", "run_batch",
           "worker_threads", "SUMMARY_COLUMNS"]

#: the columns of ``summary.csv`` (and the keys of each row of ``summary.json``)
SUMMARY_COLUMNS = ("name", "source", "topic", "index", "status", "points", "k", "objects", "dock", "probability",
                   "turn_deg", "forward_m", "final_turn_deg", "seconds", "error")


@dataclass(frozen=True)
class Frame:
    """One input: a scan file, or message ``index`` of ``topic`` in a ROS bag."""

    source: str
    topic: str | None = None
    index: int = 0
    name: str = ""

    def load(self):
        """The :class:`bayesdock.io.base.Scan` (InputError naming the file on any problem)."""
        return load_scan(self.source, topic=self.topic, index=self.index)


def _is_bag(p: Path) -> bool:
    return p.suffix.lower() in BAG_EXTENSIONS or (p.is_dir() and any(p.glob("metadata.yaml")))


def frames_of(paths=(), *, bag=None, topic: str | None = None) -> list[Frame]:
    """The inputs of a batch: each of ``paths`` (a scan file), and every message of ``topic`` in ``bag``.

    Output names are the files' stems, made unique (``scan``, ``scan-2``, ...); a bag's frames are
    ``<bag stem>-<index>`` (five digits).  InputError when there is nothing to do, a path is missing
    or the bag has no such topic.
    """
    frames, used = [], set()

    def unique(stem: str) -> str:
        name, i = stem, 2
        while name in used:
            name, i = f"{stem}-{i}", i + 1
        used.add(name)
        return name

    for p in map(Path, paths):
        if not p.exists():
            raise InputError("no such file", p)
        if _is_bag(p):
            raise InputError("is a ROS bag: give it as --bag BAG (with --topic T) to fit each of its frames", p)
        frames.append(Frame(str(p.resolve()), name=unique(p.stem or p.name)))
    if bag is not None:
        first = load_scan(bag, topic=topic, index=0)
        n, topic = int(first.meta["n_messages"]), first.meta["topic"]
        stem = Path(bag).stem or Path(bag).name
        frames += [Frame(str(Path(bag).resolve()), topic, i, unique(f"{stem}-{i:05d}")) for i in range(n)]
    if not frames:
        raise InputError("nothing to fit: give scan files, or --bag BAG")
    return frames


@dataclass(frozen=True)
class BatchSettings:
    """What every input is fitted with: ``fit``'s options (``fit_scan``'s keywords) and the preprocessing."""

    method: str = "rjmcmc"
    family: str = "patch"
    seed: int = 0
    chains: int = 4
    sweeps: int | None = None
    standoff: float = 0.5
    preprocess: bool = True
    priors: object = None
    target: object = "box"
    extra: dict = field(default_factory=dict)  # further fit_scan keywords (thickness, ...)

    def fit_kwargs(self) -> dict:
        """The keywords of :func:`bayesdock.pipeline.fit_scan` (all but the points and the progress)."""
        return {"method": self.method, "family": self.family, "seed": self.seed, "chains": self.chains,
                "sweeps": self.sweeps, "standoff": self.standoff, "priors": self.priors, "target": self.target,
                **self.extra}

    def describe(self) -> dict:
        """The settings as JSON (what a resumed batch must match)."""
        d = {k: v for k, v in self.fit_kwargs().items() if k not in ("priors", "target")}
        d["preprocess"] = self.preprocess
        d["priors"] = None if self.priors is None else self.priors.to_dict()
        d["target"] = Target.of(self.target).to_dict()
        return json.loads(json.dumps(to_jsonable(d)))


def fit_frame(frame: Frame, settings: BatchSettings) -> dict:
    """Fit one input: ``{"result": RESULT dict}``, or ``{"error": message}`` when the input is bad.

    Runs wherever the batch sends it (this process, a worker process, a Dask worker); it writes nothing.
    """
    t0 = time.perf_counter()
    try:
        scan = prepared_points(frame.load(), preprocess=settings.preprocess, family=settings.family)
        res = fit_scan(scan.points, progress=False, preprocess_info=scan.diagnostics or None,
                       **settings.fit_kwargs())
    except InputError as e:
        return {"error": str(e), "seconds": time.perf_counter() - t0}
    res["diagnostics"]["scan"] = frame.source
    res["diagnostics"]["batch"] = {"name": frame.name, "source": frame.source, "topic": frame.topic,
                                   "index": frame.index, "settings": settings.describe()}
    return {"result": res, "seconds": time.perf_counter() - t0}


def _row(frame: Frame, outcome: dict, status: str) -> dict:
    """One summary row from a fit's outcome (or a kept result's)."""
    row = dict.fromkeys(SUMMARY_COLUMNS)
    row.update(name=frame.name, source=frame.source, topic=frame.topic, index=frame.index, status=status)
    if "error" in outcome:
        row.update(status="bad input", error=outcome["error"], seconds=round(outcome.get("seconds", 0.0), 3))
        return row
    res = outcome["result"]
    d = res.get("dock") or {}
    row.update(points=res.get("n_points"), k=(res.get("k") or {}).get("map"), objects=len(res.get("objects") or []),
               seconds=round(float(outcome.get("seconds") or res["diagnostics"].get("seconds") or 0.0), 3))
    if d.get("found"):
        c = d.get("command") or {}
        row.update(dock="found", probability=round(float(d.get("probability", math.nan)), 4),
                   turn_deg=round(math.degrees(c.get("turn", 0.0)), 2), forward_m=round(c.get("forward", 0.0), 4),
                   final_turn_deg=round(math.degrees(c.get("final_turn", 0.0)), 2))
    else:
        row.update(dock="refused", error=d.get("reason"))
    return row


def _kept(out: Path, frame: Frame, settings: dict):
    """The result already in ``out`` for this input and these settings, or None (no file); InputError
    when the file is another batch's or unreadable, so that nothing is overwritten by surprise."""
    if not out.exists():
        return None
    res = read_json(out)
    b = (res.get("diagnostics") or {}).get("batch") or {}
    if b.get("settings") != settings or b.get("source") != frame.source or b.get("index") != frame.index:
        raise InputError("exists and was not made by this batch with these settings: use another --out folder, "
                         "or delete it to refit", out)
    return res


@dataclass
class BatchSummary:
    """What a batch did: a row per input (``SUMMARY_COLUMNS``), and how many were fitted, kept, bad."""

    rows: list
    fitted: int = 0
    kept: int = 0
    bad: int = 0
    seconds: float = 0.0
    executor: str = ""

    def table(self) -> str:
        """The rows as an aligned text table (the columns a reader scans first)."""
        cols = ("name", "status", "points", "k", "objects", "dock", "probability", "forward_m", "seconds", "error")
        cells = [[("" if r[c] is None else str(r[c])) for c in cols] for r in self.rows]
        width = [max([len(c)] + [len(x[i]) for x in cells]) for i, c in enumerate(cols)]
        lines = ["  ".join(c.ljust(w) for c, w in zip(cols, width))]
        lines += ["  ".join(x.ljust(w) for x, w in zip(line, width)) for line in cells]
        return "\n".join(lines)


def _write_summary(out_dir: Path, summary: BatchSummary, settings: BatchSettings) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(summary.rows)
    atomic_write_text(out_dir / "summary.csv", buf.getvalue())
    write_json(out_dir / "summary.json", {"schema": "bayesdock.batch/1", "settings": settings.describe(),
                                          "executor": summary.executor, "fitted": summary.fitted,
                                          "kept": summary.kept, "bad_input": summary.bad,
                                          "seconds": summary.seconds, "rows": summary.rows})


def _init_worker(threads: int) -> None:
    """A local worker's start: the runtime settings and its threads (:func:`worker_threads`), for Numba's and
    for the chains' threads (:func:`bayesdock.runtime.cores`)."""
    from bayesdock.jit import set_threads
    from bayesdock.runtime import CORES_VARIABLE, configure

    os.environ[CORES_VARIABLE] = str(threads)
    # the workers compile side by side already: no background compile each (samplers.warmup)
    os.environ[AHEAD_VARIABLE] = "0"
    configure()
    set_threads(threads)


def largest_first(todo) -> list:
    """The inputs in the order a pool should start them: the largest scan file first, so that the
    longest fits do not come last and leave the other workers idle (longest-processing-time first,
    with the file's size as the fit's expected cost).  A bag's frames (one file, no size each) and
    files that cannot be read come after the files, in their given order; the stable sort keeps
    equal sizes in the given order.  The outputs and the summary do not depend on it."""
    def size(fr: Frame) -> int:
        if fr.topic is not None:
            return 0
        try:
            return os.path.getsize(fr.source)
        except OSError:
            return 0
    return sorted(todo, key=size, reverse=True)


def worker_threads(cores: int, workers: int) -> int:
    """Numba's threads (and the chains' threads) of each of ``workers`` local processes on ``cores``:
    twice its share of the cores, at most all of them.

    While every worker is busy the machine runs two threads a core, which costs little under the
    passive OpenMP wait policy (:func:`bayesdock.runtime.configure`); when the last, longest fits
    run with the other workers idle, each has twice its share (on 2 cores: both).  Measured with
    ``benchmarks/batch_speed.py`` (8 scans, EM, 2 cores, quiet machine): one thread a worker gave
    0.62-0.65 x the serial time, two gave 0.50 x.  Results do not depend on it (EM and the chains
    are bit-identical for any thread count).
    """
    cores, workers = max(1, int(cores)), max(1, int(workers))
    return max(1, min(cores, 2 * (cores // workers)))


def _local_results(todo, settings, workers: int):
    """``(frame, outcome)`` as the fits finish, on ``workers`` spawned processes (or here with 1)."""
    if workers <= 1 or len(todo) <= 1:
        for fr in todo:
            yield fr, fit_frame(fr, settings)
        return
    threads = worker_threads(os.cpu_count() or 1, workers)
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                             initargs=(threads,)) as pool:
        pending = {pool.submit(fit_frame, fr, settings): fr for fr in largest_first(todo)}
        while pending:
            done, _ = wait_futures(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield pending.pop(f), f.result()


def _dask_results(todo, settings, address: str):
    """The same on the Dask scheduler at ``address`` (the optional ``dask`` extra)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--dask needs Dask's distributed scheduler: pip install 'bayesdock[dask]'") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(f"cannot reach the Dask scheduler at {address} ({e})") from None
    with client:
        order = largest_first(todo)
        futures = {client.submit(fit_frame, fr, settings, key=f"bayesdock-{fr.name}-{i}", pure=False,
                                 priority=len(order) - i): fr
                   for i, fr in enumerate(order)}
        for f in as_completed(futures):
            yield futures[f], f.result()


def _bar(total: int, enabled: bool):
    if not enabled or total <= 0:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc="scans", unit="scan", file=sys.stderr, dynamic_ncols=True)


def run_batch(frames, settings: BatchSettings, out_dir, *, workers: int | None = None, dask: str | None = None,
              progress: bool | None = None, log=None) -> BatchSummary:
    """Fit every frame, write ``out_dir/<name>.json`` as each finishes, then ``summary.csv`` and ``summary.json``.

    ``workers``: local processes (default one per core, at most one per input to fit; 1: in this
    process); ``dask``: a Dask scheduler's address instead.  ``progress``: a bar on stderr (default:
    when stderr is a terminal); ``log(line)`` gets one line per input otherwise (default: stderr).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("exists and is not a folder", out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    desc = settings.describe()
    rows, todo = {}, []
    for fr in frames:
        res = _kept(out_dir / f"{fr.name}.json", fr, desc)
        if res is None:
            todo.append(fr)
        else:
            rows[fr.name] = _row(fr, {"result": res, "seconds": res["diagnostics"].get("seconds")}, "kept")
    n_workers = max(1, min(int(workers or os.cpu_count() or 1), max(1, len(todo))))
    executor = f"dask ({dask})" if dask else (f"{n_workers} local processes" if n_workers > 1 and len(todo) > 1
                                               else "this process")
    show = sys.stderr.isatty() if progress is None else bool(progress)
    log = log or (lambda line: print(line, file=sys.stderr))
    bar = _bar(len(todo), show)
    results = _dask_results(todo, settings, dask) if dask else _local_results(todo, settings, n_workers)
    try:
        for i, (fr, outcome) in enumerate(results, 1):
            if "result" in outcome:
                write_json(out_dir / f"{fr.name}.json", outcome["result"])
            row = rows[fr.name] = _row(fr, outcome, "fitted")
            if bar is not None:
                bar.update(1)
            else:
                what = row["error"] if row["status"] == "bad input" else f"k = {row['k']}, dock {row['dock']}"
                log(f"[{i}/{len(todo)}] {fr.name}: {what} ({row['seconds']} s)")
    finally:
        if bar is not None:
            bar.close()
    ordered = [rows[fr.name] for fr in frames if fr.name in rows]
    summary = BatchSummary(ordered, fitted=sum(r["status"] == "fitted" for r in ordered),
                           kept=sum(r["status"] == "kept" for r in ordered),
                           bad=sum(r["status"] == "bad input" for r in ordered),
                           seconds=round(time.perf_counter() - t0, 3), executor=executor)
    _write_summary(out_dir, summary, settings)
    return summary
