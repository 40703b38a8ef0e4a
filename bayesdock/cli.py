"""The ``bayesdock`` command line (see CONTRACT.md for the public interface).

Exit status: 0 success; 2 bad input or arguments (one line on stderr naming
the file and the problem, no traceback, no output written); 1 anything else.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import math
import os
import sys
import warnings
from pathlib import Path

from bayesdock.errors import InputError
from bayesdock.runtime import configure

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise InputError(f"{self.prog}: {message}")


def _float(name):
    def conv(s):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {s!r}")
        return v
    return conv


def _pos_int(name, minimum=1):
    def conv(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be >= {minimum}, got {v}")
        return v
    return conv


def _out_path(p: str, suffixes=None) -> Path:
    path = Path(p)
    if path.is_dir():
        raise InputError("is a directory, expected a file to write", path)
    if not path.parent.exists():
        raise InputError(f"folder {path.parent} does not exist", path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise InputError(f"output must end in {' or '.join(suffixes)}", path)
    return path


def _build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bayesdock", description="Find and dock at objects in sparse 3-D LIDAR scans.")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="cmd", parser_class=_Parser, metavar="COMMAND")

    d = sub.add_parser("demo", help="the whole pipeline on a built-in simulated scene")
    d.add_argument("--out", default="demo-out", help="output folder (default demo-out)")
    d.add_argument("--seed", type=_pos_int("--seed", 0), default=0)
    d.add_argument("--scene", default="box-wall", help="built-in scene (default box-wall)")
    d.add_argument("--method", choices=("em", "rjmcmc"), default="rjmcmc", help="rjmcmc (default) or em")
    d.add_argument("--family", choices=("patch", "gaussian"), default="patch",
                   help="component family: patch (default: k counts surfaces) or the paper's gaussian")
    d.add_argument("--chains", type=_pos_int("--chains"), default=4)

    s = sub.add_parser("simulate", help="simulate a LIDAR scan of a scene")
    s.add_argument("--scene", default="box-wall",
                   help="scene name, 'random', 'shifted' (another sensor and sizes), "
                        "'decoy' (shifted, with a box of other dimensions) or 'room' (360 degrees)")
    s.add_argument("--seed", type=_pos_int("--seed", 0), default=0)
    s.add_argument("--out", required=True, help="SCAN.npz to write")

    f = sub.add_parser("fit", help="fit a scan and plan docking")
    f.add_argument("scan", metavar="SCAN")
    _fit_options(f)
    f.add_argument("--trace", default=None, help="write the RJMCMC trace as NetCDF (.nc)")
    f.add_argument("--checkpoint", default=None, metavar="FILE",
                   help="rjmcmc: keep the chains in FILE as they run, at the end and on Ctrl-C")
    f.add_argument("--checkpoint-every", type=_pos_int("--checkpoint-every"), default=None, metavar="N",
                   help="rewrite the checkpoint after every N sweeps of a chain (default 200, at most every 30 s)")
    f.add_argument("--resume", action="store_true", help="continue the run kept in --checkpoint FILE")
    f.add_argument("--out", required=True, help="RESULT.json to write")

    b = sub.add_parser("batch", help="fit many scans (or a ROS bag's frames): one RESULT.json each and a summary")
    b.add_argument("scans", metavar="SCAN", nargs="*")
    b.add_argument("--bag", default=None, help="a ROS bag: fit every PointCloud2 message of --topic")
    b.add_argument("--topic", default=None, help="the bag's PointCloud2 topic (default: its only one)")
    _fit_options(b)
    b.add_argument("--workers", type=_pos_int("--workers"), default=None,
                   help="local worker processes (default one per core; 1: in this process)")
    b.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the scans on this Dask scheduler (tcp://host:8786) instead")
    b.add_argument("--out", required=True, help="folder for the results, summary.csv and summary.json")

    r = sub.add_parser("report", help="HTML report of a result")
    r.add_argument("result", metavar="RESULT.json")
    r.add_argument("--scan", default=None)
    r.add_argument("--trace", default=None, help="NetCDF trace written by fit --trace")
    r.add_argument("--out", required=True)

    j = sub.add_parser("rj1d", help="Richardson & Green (1997) univariate mixture with unknown k")
    j.add_argument("data", metavar="DATA")
    j.add_argument("--sweeps", type=_pos_int("--sweeps", 1), default=200000)
    j.add_argument("--burn", type=_pos_int("--burn", 0), default=None)
    j.add_argument("--seed", type=_pos_int("--seed", 0), default=0)
    j.add_argument("--chains", type=_pos_int("--chains"), default=1)
    j.add_argument("--out", required=True)
    return p


def _fit_options(f) -> None:
    """The options of one fit, shared by ``fit`` and ``batch``."""
    f.add_argument("--method", choices=("em", "rjmcmc"), default="rjmcmc")
    f.add_argument("--seed", type=_pos_int("--seed", 0), default=0)
    f.add_argument("--chains", type=_pos_int("--chains"), default=4)
    f.add_argument("--sweeps", type=_pos_int("--sweeps", 10), default=None)
    f.add_argument("--standoff", type=_float("--standoff"), default=0.5)
    f.add_argument("--target", default=None, choices=("box", "wall", "leg"), help="what to dock at (default box)")
    f.add_argument("--target-size", default=None, metavar="W,D,H",
                   help="the target box's front-face width, depth and height (m): only a box of those "
                        "dimensions is docked at, in front of its W-wide face")
    f.add_argument("--target-tolerance", type=_float("--target-tolerance"), default=None, metavar="M",
                   help="tolerance on each target dimension (m, default 0.1)")
    f.add_argument("--min-probability", type=_float("--min-probability"), default=None, metavar="P",
                   help="least target probability at which a dock is planned (default 0.5)")
    f.add_argument("--priors", default=None, help="TOML file of prior hyperparameters")
    f.add_argument("--family", choices=("patch", "gaussian"), default="patch",
                   help="component family: patch, the sensor-space flat patch (default: k counts surfaces), "
                        "or gaussian, the paper's plane-constrained Gaussian")
    f.add_argument("--thickness", choices=("free", "fixed"), default=None,
                   help="--family gaussian: free thickness or the paper's gamma*a (default: free)")
    f.add_argument("--no-preprocess", action="store_true", help="use the points as they are")


def _version():
    from bayesdock import __version__

    return f"bayesdock {__version__}"


def _load_points(path, preprocess=True, family="gaussian"):
    from bayesdock.io import load_scan
    from bayesdock.preprocess import prepared_points

    return prepared_points(load_scan(path), preprocess=preprocess, family=family)


def _cmd_simulate(a):
    from sim import simulate

    out = _out_path(a.out, (".npz",))
    try:
        sc = simulate(a.scene, seed=a.seed)
    except (KeyError, ValueError) as e:
        from sim.layouts import SCENE_NAMES

        raise InputError(f"unknown scene {a.scene!r}; known: {', '.join(SCENE_NAMES)}, "
                         "random, shifted, decoy, room") from e
    sc.save(out)
    print(f"wrote {out}: {sc.points.shape[0]} points, {len(sc.truth)} objects", file=sys.stderr)
    return 0


@dataclasses.dataclass(frozen=True)
class _Job:
    """What ``fit`` and ``demo`` ask :func:`_fit_file` for (the command line's options)."""

    method: str
    seed: int
    chains: int
    sweeps: int | None = None
    priors_path: str | None = None
    trace: object = None  # where the RJMCMC trace goes (NetCDF), or None
    preprocess: bool = True
    standoff: float = 0.5
    target: str = "box"
    family: str = "patch"


def _fit_file(a, scan_path, out, job: _Job, **rj):
    """Read ``scan_path``, fit it as ``job`` says (``rj``: the RJMCMC and EM options), write ``out``."""
    from bayesdock.pipeline import fit_scan
    from bayesdock.result import write_json

    method, family = job.method, job.family
    priors, target = _priors_and_target(a, job.priors_path, family, job.target)
    scan = _load_points(scan_path, job.preprocess, family)
    res = fit_scan(scan.points, method=method, seed=job.seed, chains=job.chains, sweeps=job.sweeps, priors=priors,
                   standoff=job.standoff, target=target, trace_path=job.trace, progress=sys.stderr.isatty(),
                   preprocess_info=scan.diagnostics or None, family=family, **rj)
    res["diagnostics"]["scan"] = str(scan_path)
    write_json(out, res)
    return res, scan


def _priors_and_target(a, priors_path, family, kind):
    """The priors and the docking target: the priors file (its [priors] and [target] tables), then the
    command line's target flags over it."""
    from bayesdock.priors import PatchPriors, PlanePriors, PriorsError, priors_from_toml, read_toml
    from bayesdock.target import target_from_toml

    priors = file_target = None
    if priors_path:
        try:
            doc = read_toml(priors_path)
            priors = priors_from_toml(doc, PatchPriors if family == "patch" else PlanePriors, str(priors_path))
        except PriorsError as e:
            raise InputError(str(e)) from None
        file_target = target_from_toml(doc, source=str(priors_path))
    return priors, _target_of(a, file_target, kind)


def _target_of(a, file_target, kind):
    """The docking target: the priors file's ``[target]`` table, then the command line's flags over it."""
    from bayesdock.target import Target, parse_size

    tg = file_target or Target()
    size = getattr(a, "target_size", None)
    return tg.with_(kind=kind, size=parse_size(size) if size is not None else None,
                    tolerance=getattr(a, "target_tolerance", None), min_probability=getattr(a, "min_probability", None))


def _check_fit_options(a):
    """The checks of the options ``fit`` and ``batch`` share, before any scan is read."""
    if a.standoff <= 0:
        raise InputError(f"--standoff must be > 0, got {a.standoff}")
    if a.min_probability is not None and not 0.0 <= a.min_probability <= 1.0:
        raise InputError(f"--min-probability must be in [0, 1], got {a.min_probability}")
    if a.target_tolerance is not None and a.target_tolerance < 0:
        raise InputError(f"--target-tolerance must be >= 0, got {a.target_tolerance}")
    if a.target_size is not None:
        from bayesdock.target import parse_size

        parse_size(a.target_size)  # a bad size fails before the scan is read
        if a.target not in (None, "box"):
            raise InputError(f"--target-size is for --target box, not {a.target}")
    if a.thickness is not None and a.family != "gaussian":
        raise InputError("--thickness is an option of --family gaussian")


def _cmd_fit(a):
    out = _out_path(a.out, (".json",))
    trace = _out_path(a.trace, (".nc",)) if a.trace else None
    _check_fit_options(a)
    rj = {}
    if a.checkpoint or a.resume or a.checkpoint_every:
        from samplers.checkpoint import precheck

        if not a.checkpoint:
            raise InputError("--resume and --checkpoint-every need --checkpoint FILE")
        if a.method != "rjmcmc":
            raise InputError("--checkpoint is for --method rjmcmc")
        state_cls = None
        if a.family == "patch":
            from samplers.families.patch.model import ChainState as state_cls
        precheck(a.checkpoint, a.resume, state_cls)
        rj = {"checkpoint": a.checkpoint, "checkpoint_every": a.checkpoint_every, "resume": a.resume}
    if a.thickness is not None:
        rj["thickness" if a.method == "rjmcmc" else "em_thickness"] = a.thickness
    interrupted = ()
    if a.method == "rjmcmc":
        from samplers.rjmcmc import SamplingInterrupted as interrupted
    try:
        job = _Job(a.method, a.seed, a.chains, a.sweeps, a.priors, trace, not a.no_preprocess, a.standoff, a.target,
                   a.family)
        res, _ = _fit_file(a, a.scan, out, job, **rj)
    except interrupted as e:
        kept = (f"kept in {e.checkpoint}; continue with the same command and --resume" if e.checkpoint else
                "not kept (--checkpoint FILE keeps them)")
        print(f"bayesdock: interrupted: chains finished {', '.join(map(str, e.done))} of {e.sweeps} sweeps, "
              f"{kept}; {out} not written", file=sys.stderr)
        return 130
    _say(res, out)
    return 0


def _say(res, out):
    d = res["dock"]
    k = res["k"]["map"]
    msg = f"wrote {out}: method {res['method']}, k = {k}, {len(res['objects'])} objects"
    if d.get("found"):
        c = d["command"]
        msg += (f"; dock at object {d['object']} (p = {d['probability']:.2f}): turn {math.degrees(c['turn']):.1f} deg, "
                f"forward {c['forward']:.2f} m, turn {math.degrees(c['final_turn']):.1f} deg")
    else:
        msg += f"; no dock target ({d.get('reason', 'not found')})"
    print(msg, file=sys.stderr)


def _cmd_report(a):
    from bayesdock.result import read_json
    from bayesdock.values import family_of

    out = _out_path(a.out, (".html", ".htm"))
    res = read_json(a.result)
    points = None
    if a.scan:
        fam = family_of(res.get("components") or [])
        points = _load_points(a.scan, preprocess=True, family=fam).points
    _write_report(res, points, out, a.trace)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _write_report(res, points, out, trace_path=None):
    from bayesdock.components import component_labels
    from reports import build_report

    trace = None
    if trace_path:
        from bayesdock.traces import from_netcdf

        try:
            trace = from_netcdf(trace_path)
        except (OSError, ValueError) as e:
            raise InputError(f"cannot read trace ({e})", trace_path) from None
    labels = component_labels(points, res) if points is not None else None
    build_report(res, points, out, trace=trace, responsibilities_labels=labels)


@contextlib.contextmanager
def _without_cyclic_gc():
    """No cyclic garbage collection inside (the previous state after).

    The start-up of a compiled command (NumPy, Numba, its target, the kernels' cache) makes a few
    hundred thousand objects that live until the process ends; the collector would walk them a few
    hundred times for nothing (0.1-0.2 s of an ``rj1d`` whose sweeps take 1-2 s).
    """
    collecting = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if collecting:
            # what was made inside goes to the oldest generation: enabling the collector would
            # otherwise start a collection over all of it at the next allocation
            gc.freeze()
            gc.unfreeze()
            gc.enable()


def _cmd_rj1d(a):
    with _without_cyclic_gc():  # nothing here makes reference cycles to collect
        from bayesdock.jit import deferred_blas_probe
        from bayesdock.result import write_json
        from samplers.families.normal1d import read_data, sample

        out = _out_path(a.out, (".json",))
        y = read_data(a.data)
        burn = a.burn if a.burn is not None else a.sweeps // 10
        if burn >= a.sweeps:
            raise InputError(f"--burn ({burn}) must be smaller than --sweeps ({a.sweeps})")
        with deferred_blas_probe():  # rj1d's kernels use no BLAS: Numba starts 0.15-0.3 s sooner
            res = sample(y, sweeps=a.sweeps, burn=burn, seed=a.seed, chains=a.chains,
                         progress=sys.stderr.isatty())
        d = res.to_json_dict()
        write_json(out, d)
    kp = d["k_posterior"]
    top = sorted(kp.items(), key=lambda kv: -kv[1])[:3]
    print(f"wrote {out}: n = {d['n']}, p(k|y) mode k = {top[0][0]} ({top[0][1]:.3f}); "
          + ", ".join(f"k={k}: {p:.3f}" for k, p in top[1:]), file=sys.stderr)
    return 0


def _cmd_batch(a):
    from bayesdock.batch import BatchSettings, frames_of, run_batch

    if a.topic is not None and a.bag is None:
        raise InputError("--topic chooses the topic of --bag BAG")
    if a.workers is not None and a.dask:
        raise InputError("--workers is for local processes; with --dask the cluster's workers run the scans")
    _check_fit_options(a)
    priors, target = _priors_and_target(a, a.priors, a.family, a.target)
    extra = {}
    if a.thickness is not None:
        extra["thickness" if a.method == "rjmcmc" else "em_thickness"] = a.thickness
    settings = BatchSettings(method=a.method, family=a.family, seed=a.seed, chains=a.chains, sweeps=a.sweeps,
                             standoff=a.standoff, preprocess=not a.no_preprocess, priors=priors, target=target,
                             extra=extra)
    frames = frames_of(a.scans, bag=a.bag, topic=a.topic)
    summary = run_batch(frames, settings, a.out, workers=a.workers, dask=a.dask)
    print(summary.table())
    print(f"bayesdock batch: {summary.fitted} fitted, {summary.kept} kept from an earlier run, {summary.bad} bad "
          f"input(s), on {summary.executor} in {summary.seconds:.1f} s; results and summary.csv in {a.out}",
          file=sys.stderr)
    return 2 if summary.bad else 0


def _cmd_demo(a):
    from bayesdock.result import write_json
    from sim import simulate

    outdir = Path(a.out)
    if outdir.exists() and not outdir.is_dir():
        raise InputError("exists and is not a folder", outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    try:
        from sim.closed_loop import run_closed_loop
    except ImportError:
        run_closed_loop = None
    sc = simulate(a.scene, seed=a.seed)
    scan_path = outdir / "scan.npz"
    sc.save(scan_path)
    print(f"simulated scene {a.scene!r} (seed {a.seed}): {sc.points.shape[0]} points -> {scan_path}",
          file=sys.stderr)
    trace = outdir / "trace.nc" if a.method == "rjmcmc" else None  # for the report's trace plots
    res, scan = _fit_file(a, scan_path, outdir / "result.json",
                          _Job(a.method, a.seed, a.chains, trace=trace, family=a.family))
    must, may = sc.surfaces()  # ground truth, for the report's p(k) plot: what k should count
    res["diagnostics"]["true_surfaces"] = {"must": must, "may": may}
    write_json(outdir / "result.json", res)
    _say(res, outdir / "result.json")
    if run_closed_loop is not None:
        loop = run_closed_loop(a.scene, seed=a.seed, method=a.method, chains=a.chains,
                               progress=sys.stderr.isatty(), fit_kwargs={"family": a.family})
        res["diagnostics"]["closed_loop"] = loop
        write_json(outdir / "result.json", res)
        print(loop.get("summary", ""), file=sys.stderr)
    try:
        _write_report(res, scan.points, outdir / "report.html", trace)  # the points the fit used
        print(f"wrote {outdir / 'report.html'}", file=sys.stderr)
    except ImportError:
        pass
    return 0


#: the commands that run compiled kernels (a cold Numba cache compiles them first)
_COMPILING = ("demo", "simulate", "fit", "batch", "report", "rj1d")
_COMMANDS = {"demo": _cmd_demo, "simulate": _cmd_simulate, "fit": _cmd_fit, "batch": _cmd_batch,
             "report": _cmd_report, "rj1d": _cmd_rj1d}


def main(argv=None) -> int:
    """Entry point of the ``bayesdock`` console script."""
    parser = _build_parser()
    try:
        a = parser.parse_args(argv)
        if not a.cmd:
            parser.print_help(sys.stderr)
            return 2
        configure()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warnings.filterwarnings("ignore", category=FutureWarning)
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            if a.cmd in _COMPILING and (a.cmd != "report" or a.scan):  # a report compiles only with --scan
                from bayesdock.jit import compile_progress

                # says so when kernels compile (a cold cache), nothing otherwise; the summary only
                # after a success, so that an error or an interruption stays the last line
                with compile_progress(summary_after=None) as watch:
                    rc = _COMMANDS[a.cmd](a)
                if rc == 0:
                    watch.summary()
            else:
                rc = _COMMANDS[a.cmd](a)
        for w in caught:
            print(f"bayesdock: warning: {w.message}", file=sys.stderr)
        if argv is None:
            # the process ends now: no final collection over everything Numba made (0.2-0.5 s)
            gc.freeze()
        return rc
    except InputError as e:
        print(f"bayesdock: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bayesdock: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - last resort: one line, exit 1
        if os.environ.get("BAYESDOCK_DEBUG"):
            raise
        print(f"bayesdock: internal error: {type(e).__name__}: {e} (set BAYESDOCK_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
