"""Cold start: each command's wall time on an empty Numba cache, then again on the cache it left.

    python benchmarks/cold_start.py                      # this checkout
    python benchmarks/cold_start.py --root /path/to/other/checkout --label before

Each command runs as a whole process (the ``bayesdock`` command line, ``bayesdock.cli.main``, with
the checkout first on ``PYTHONPATH``), once with ``NUMBA_CACHE_DIR`` pointing at a new empty folder (every kernel is
compiled) and once more with the same folder (every kernel is loaded). The difference is the
compile time a first-time user waits for. The commands share nothing: each gets its own cache
folder, so a kernel two commands use is compiled in both. Scans are simulated first, by the
checkout under test.  Each cold run also counts the typings this project's kernels compiled in
the command's process (a ``numba:compile`` listener; a background compile's, ``samplers.warmup``,
are not counted) and names the kernels typed more than once.  Writes
``reports/cold_start.json`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bayesdock.result import write_json  # noqa: E402

#: name -> the command's arguments after ``bayesdock`` (``{scan}``: a simulated box-wall scan,
#: ``{out}``: a result file in the run's folder, ``{galaxy}``: R&G's galaxy data)
COMMANDS = {
    "fit em (patch)": ["fit", "{scan}", "--method", "em", "--out", "{out}"],
    "fit rjmcmc (patch)": ["fit", "{scan}", "--method", "rjmcmc", "--chains", "2", "--sweeps", "200", "--out", "{out}"],
    "fit rjmcmc (gaussian)": ["fit", "{scan}", "--method", "rjmcmc", "--family", "gaussian", "--chains", "2",
                              "--sweeps", "200", "--out", "{out}"],
    "fit rjmcmc (patch) without compile ahead": ["fit", "{scan}", "--method", "rjmcmc", "--chains", "2",
                                                 "--sweeps", "200", "--out", "{out}"],
    "rj1d": ["rj1d", "{galaxy}", "--sweeps", "20000", "--out", "{out}"],
}
#: name -> environment the command runs with (the sampler compiled in the foreground only: samplers.warmup)
COMMAND_ENV = {"fit rjmcmc (patch)": {"BAYESDOCK_COMPILE_AHEAD": "1"},
               "fit rjmcmc (patch) without compile ahead": {"BAYESDOCK_COMPILE_AHEAD": "0"}}


#: the command line, with a ``numba:compile`` listener that counts this project's typings per function
#: (Numba fires the event once per typing compiled, only on a cache miss) into ``$COLD_START_TYPINGS``
_MAIN = """
import collections, json, os, sys
import numba.core.event as ev
typings = collections.Counter()
class Count(ev.Listener):
    def on_start(self, e):
        pass
    def on_end(self, e):
        f = e.data["dispatcher"].py_func
        if f.__module__.split(".")[0] in ("bayesdock", "samplers", "sim"):
            typings[f.__module__ + "." + f.__qualname__] += 1
from bayesdock.cli import main
with ev.install_listener("numba:compile", Count()):
    rc = main(sys.argv[1:])
with open(os.environ["COLD_START_TYPINGS"], "w") as f:
    json.dump(typings, f)
sys.exit(rc)
"""


def _run(root: Path, args: list[str], cache: Path, env=None) -> tuple[float, list[str], dict]:
    """Wall seconds of the command, the lines it wrote about compiling (``bayesdock.jit.compile_progress``)
    and the typings it compiled per function (this process's, not a background compile's)."""
    counts = cache.with_name(cache.name + "-typings.json")
    env = {**os.environ, **(env or {}), "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(root),
           "COLD_START_TYPINGS": str(counts)}
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _MAIN, *args], cwd=root, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({done.returncode}): {done.stderr[-2000:]}")
    return seconds, [line for line in done.stderr.splitlines() if "compil" in line], json.loads(counts.read_text())


def main(argv=None) -> dict:
    """Time every command cold and warm; returns the report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout to measure (default: this one)")
    ap.add_argument("--label", default="", help="a name for the checkout in the report")
    ap.add_argument("--commands", default=",".join(COMMANDS), help="comma-separated names of COMMANDS")
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "cold_start.json")
    a = ap.parse_args(argv)
    root = a.root.resolve()
    names = [n.strip() for n in a.commands.split(",") if n.strip()]
    unknown = [n for n in names if n not in COMMANDS]
    if unknown:
        ap.error(f"unknown command names {unknown} (known: {list(COMMANDS)})")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bayesdock-cold-") as tmp:
        tmp = Path(tmp)
        scan = tmp / "box-wall.npz"
        _run(root, ["simulate", "--scene", "box-wall", "--seed", "0", "--out", str(scan)], tmp / "cache-sim")
        galaxy = root / "tests" / "data" / "rg1997" / "galaxy.dat"
        for i, name in enumerate(names):
            cache = tmp / f"cache-{i}"
            cache.mkdir()
            args = [x.format(scan=scan, out=tmp / f"out-{i}.json", galaxy=galaxy) for x in COMMANDS[name]]
            cold, said, typed = _run(root, args, cache, COMMAND_ENV.get(name))
            warm, said_warm, _ = _run(root, args, cache, COMMAND_ENV.get(name))
            several = {f: n for f, n in sorted(typed.items()) if n > 1}
            rows.append({"command": name, "cold_seconds": cold, "warm_seconds": warm, "compile_seconds": cold - warm,
                         "compile_lines_cold": said, "compile_lines_warm": said_warm,
                         "typings": sum(typed.values()), "kernels_typed": len(typed), "typed_more_than_once": several})
            print(f"{name:38s} cold {cold:7.1f} s  warm {warm:6.1f} s  compile {cold - warm:7.1f} s  "
                  f"({sum(typed.values())} typings of {len(typed)} kernels here)", flush=True)
            for line in said[-1:]:
                print(f"    {line}", flush=True)
            for f, n in several.items():
                print(f"    typed {n} times: {f}", flush=True)
    report = {"benchmark": "cold_start", "root": str(root), "label": a.label, "python": platform.python_version(),
              "machine": platform.machine(), "cpus": os.cpu_count(), "rows": rows}
    write_json(a.out, report)  # makes the folder
    print(f"wrote {a.out}")
    return report


if __name__ == "__main__":
    main()
