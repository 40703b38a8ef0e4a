"""Golden results for the restructuring of issue #9: the same commands give the same bits.

    python tests/golden/golden.py capture   # write tests/golden/*.json from the current code
    python tests/golden/golden.py check     # rerun every case and compare with the files
    python tests/golden/golden.py near      # the same, but floats may differ by a relative 1e-9

Each case is a command a user runs (``bayesdock simulate``, ``fit --method em``, ``fit --method
rjmcmc`` with both families, ``rj1d``), run as a whole process with a fixed seed.  A result is
kept as its JSON with every wall-time field left out (keys that contain ``seconds``, and the
``timings`` table) and its temporary and data folders named ``<tmp>`` and ``<data>``; a simulated
scan as the SHA-256 of each array in its ``.npz``.  The check
compares the parsed JSON for equality, so every float must agree to the last bit.

The files are this machine's (x86-64, the Numba and NumPy of ``.venv``): another CPU or library
version may round differently (``environment.json`` says which versions the files are of, and
``check`` says so when they differ), which is why ``tests/integration/test_golden.py`` is marked slow and is not
part of the default run.  Recapture only on purpose, and say why in the commit.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if str(HERE.parent) not in sys.path:  # tests/helpers.py, also when run as a script
    sys.path.insert(0, str(HERE.parent))
from helpers import without_times  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "rg1997"

SCENES = {"box-wall": ("box-wall", 0), "shifted6001": ("shifted", 6001)}

# name: (scene, bayesdock arguments after the scan's path)
FITS = {
    "fit_em_patch_boxwall": ("box-wall", ["--method", "em", "--seed", "0"]),
    "fit_em_patch_shifted6001": ("shifted6001", ["--method", "em", "--seed", "1"]),
    "fit_em_gaussian_boxwall": ("box-wall", ["--method", "em", "--family", "gaussian", "--seed", "0"]),
    "fit_rj_patch_boxwall": ("box-wall", ["--method", "rjmcmc", "--chains", "2", "--sweeps", "400",
                                          "--seed", "3"]),
    "fit_rj_gaussian_boxwall": ("box-wall", ["--method", "rjmcmc", "--family", "gaussian", "--chains", "2",
                                             "--sweeps", "400", "--seed", "3"]),
}
RJ1D = {
    "rj1d_galaxy": ("galaxy.dat", ["--sweeps", "20000", "--burn", "2000", "--seed", "5"]),
    "rj1d_enzyme": ("enzyme.dat", ["--sweeps", "20000", "--burn", "2000", "--seed", "5"]),
}


def _strip(x, tmp: Path):
    """The result without its wall times, with the run's folders written as ``<tmp>``, ``<data>``."""
    return without_times(x, replace=((str(tmp), "<tmp>"), (str(DATA), "<data>")))


def _bayesdock(args: list[str]) -> None:
    exe = [sys.executable, "-m", "bayesdock.cli"]
    proc = subprocess.run(exe + args, capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONHASHSEED": "0"})
    if proc.returncode != 0:
        raise RuntimeError(f"bayesdock {' '.join(args)} failed ({proc.returncode}): {proc.stderr[-2000:]}")


def _npz_digest(path: Path) -> dict:
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        return {k: [str(z[k].dtype), list(z[k].shape), hashlib.sha256(np.ascontiguousarray(z[k]).tobytes())
                    .hexdigest()] for k in sorted(z.files)}


def run_all(only: set[str] | None = None) -> dict[str, object]:
    """Every case's stripped result, keyed by case name (``only``: just these)."""
    out: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scans = {}
        for name, (scene, seed) in SCENES.items():
            p = tmp / f"{name}.npz"
            _bayesdock(["simulate", "--scene", scene, "--seed", str(seed), "--out", str(p)])
            scans[name] = p
            case = f"simulate_{name}"
            if only is None or case in only:
                out[case] = _npz_digest(p)
        for case, (scene, args) in FITS.items():
            if only is not None and case not in only:
                continue
            res = tmp / f"{case}.json"
            _bayesdock(["fit", str(scans[scene]), *args, "--out", str(res)])
            out[case] = _strip(json.loads(res.read_text()), tmp)
        for case, (data, args) in RJ1D.items():
            if only is not None and case not in only:
                continue
            res = tmp / f"{case}.json"
            _bayesdock(["rj1d", str(DATA / data), *args, "--out", str(res)])
            out[case] = _strip(json.loads(res.read_text()), tmp)
    return out


def _diff(a, b, path="") -> str | None:
    """Where two results first differ (None if they are equal)."""
    if type(a) is not type(b):
        return f"{path or '/'}: {type(a).__name__} against {type(b).__name__}"
    if isinstance(a, dict):
        if a.keys() != b.keys():
            return f"{path or '/'}: keys {sorted(a.keys() ^ b.keys())} in one only"
        for k in a:
            d = _diff(a[k], b[k], f"{path}/{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path or '/'}: length {len(a)} against {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _diff(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else f"{path or '/'}: {a!r} against {b!r}"


def check(only: set[str] | None = None) -> list[str]:
    """The cases whose results differ from the golden files, each with where."""
    now = run_all(only)
    bad = []
    for case, got in now.items():
        f = HERE / f"{case}.json"
        if not f.exists():
            bad.append(f"{case}: no golden file {f.name} (run capture)")
            continue
        d = _diff(json.loads(f.read_text()), got)
        if d:
            bad.append(f"{case}: {d}")
    return bad


def _near(a, b, rtol: float, path: str, acc: dict) -> str | None:
    """Where two results differ other than by floats within ``rtol`` of each other (None if nowhere);
    ``acc`` collects the floats compared, those that differ and the largest relative difference."""
    if isinstance(a, float) and isinstance(b, float):
        acc["floats"] += 1
        if a == b or (a != a and b != b):
            return None
        rel = abs(a - b) / max(abs(a), abs(b))
        acc["differ"] += 1
        if rel > acc["max_rel"]:
            acc["max_rel"], acc["where"] = rel, path
        return None if rel <= rtol else f"{path or '/'}: {a!r} against {b!r} (relative {rel:.2e})"
    if isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys():
        return next((d for k in a if (d := _near(a[k], b[k], rtol, f"{path}/{k}", acc))), None)
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := _near(x, y, rtol, f"{path}[{i}]", acc))),
                    None)
    return _diff(a, b, path)


def near(only: set[str] | None = None, rtol: float = 1e-9) -> list[str]:
    """Every case compared with its file, floats within ``rtol``: one line per case saying how many floats
    differ and by how much at most, and ``FAIL`` where anything else differs (an integer, a string, a
    length, a float by more than ``rtol``).  For a deliberate change of rounding: recapture only when
    every case passes."""
    lines = []
    for case, got in run_all(only).items():
        f = HERE / f"{case}.json"
        acc = {"floats": 0, "differ": 0, "max_rel": 0.0, "where": ""}
        d = _near(json.loads(f.read_text()), got, rtol, "", acc) if f.exists() else "no golden file"
        lines.append(f"{case}: {'FAIL ' + d if d else 'ok'}; {acc['differ']} of {acc['floats']} floats differ, "
                     f"at most by a relative {acc['max_rel']:.2e}{' at ' + acc['where'] if acc['where'] else ''}")
    return lines


def _environment() -> dict:
    """The library versions the bits depend on (written beside the files at capture)."""
    import numba
    import numpy
    import scipy

    return {"python": sys.version.split()[0], "numpy": numpy.__version__, "numba": numba.__version__,
            "scipy": scipy.__version__}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("capture", "check", "near"):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        print("usage: golden.py capture|check|near [CASE ...]", file=sys.stderr)
        return 2
    only = set(argv[1:]) or None
    if argv[0] == "near":
        lines = near(only)
        print("\n".join(lines))
        return 1 if any(": FAIL" in line for line in lines) else 0
    if argv[0] == "capture":
        for case, res in run_all(only).items():
            (HERE / f"{case}.json").write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
            print(f"wrote {case}.json")
        (HERE / "environment.json").write_text(json.dumps(_environment(), indent=1, sort_keys=True) + "\n")
        return 0
    bad = check(only)
    for line in bad:
        print(line)
    env_file = HERE / "environment.json"
    was = json.loads(env_file.read_text()) if env_file.exists() else None
    if bad and was != _environment():
        print(f"golden: the files were captured with {was}; this is {_environment()}: last-bit differences "
              "may be the environment's (recapture from the unchanged code to tell)")
    print("golden: all cases identical" if not bad else f"golden: {len(bad)} case(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
