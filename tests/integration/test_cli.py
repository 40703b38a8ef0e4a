"""The command line: contract fields, determinism, and bad input (exit 2, one line, no output file)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import without_times

from bayesdock.cli import main

CONTRACT_KEYS = {"schema", "method", "n_points", "k", "components", "junk_weight", "objects", "dock", "diagnostics"}


def _run(argv, capsys):
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scan") / "scan.npz"
    assert main(["simulate", "--scene", "box-wall", "--seed", "1", "--out", str(p)]) == 0
    return p


def _strip_times(d):
    return without_times(d, drop=("timings", "scan"))


def test_fit_em_writes_contract_result(scan_file, tmp_path, capsys):
    out = tmp_path / "r.json"
    rc, err = _run(["fit", str(scan_file), "--method", "em", "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads(out.read_text())
    assert CONTRACT_KEYS <= set(d)
    assert d["schema"] == "bayesdock.result/1" and d["method"] == "em"
    assert d["k"]["map"] == len(d["components"]) >= 2
    assert d["k"]["posterior"] == {str(d["k"]["map"]): 1.0}
    for c in d["components"]:
        assert {"mean", "yaw", "a", "b", "weight", "label", "label_probs"} <= set(c)
        assert 0 <= c["yaw"] < np.pi and c["a"] > 0 and c["b"] > 0
    assert isinstance(d["dock"]["found"], bool)
    assert d["diagnostics"]["rhat_k"] is None and d["diagnostics"]["ess_k"] is None
    assert d["diagnostics"]["seconds"] > 0
    w = sum(c["weight"] for c in d["components"]) + d["junk_weight"]
    assert w == pytest.approx(1.0)


def test_same_seed_same_result(scan_file, tmp_path, capsys):
    outs = []
    for i in range(2):
        out = tmp_path / f"r{i}.json"
        assert main(["fit", str(scan_file), "--method", "em", "--seed", "3", "--out", str(out)]) == 0
        outs.append(_strip_times(json.loads(out.read_text())))
    assert outs[0] == outs[1]


def _write(tmp_path, name, content):
    p = tmp_path / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    elif isinstance(content, np.ndarray):
        if name.endswith(".npy"):
            np.save(p, content)
        else:
            np.savez(p, points=content)
    else:
        p.write_text(content)
    return p


BAD = [
    ("empty.csv", "", "empty"),
    ("shape.npy", np.zeros((10, 2)), "shape"),
    ("text.csv", "x,y,z\n1,2,3\n4,five,6\n" + "1,2,3\n" * 20, "numeric"),
    ("allnan.npz", np.full((30, 3), np.nan), "NaN or infinite"),
    ("few.csv", "1 2 3\n4 5 6\n7 8 9\n", "points"),
    ("same.npz", np.ones((50, 3)), "identical"),
    ("scan.bin", b"\x00\x01", "extension"),
]


@pytest.mark.parametrize("name, content, phrase", BAD, ids=[b[0] for b in BAD])
def test_bad_scan_exit_2_one_line_no_output(tmp_path, capsys, name, content, phrase):
    p = _write(tmp_path, name, content)
    out = tmp_path / "out.json"
    rc, err = _run(["fit", str(p), "--method", "em", "--out", str(out)], capsys)
    assert rc == 2
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert name in lines[0] and phrase.lower() in lines[0].lower(), lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_nan_rows_dropped_with_warning(tmp_path, capsys):
    rng = np.random.default_rng(0)
    t = rng.uniform(-1, 1, 300)
    X = np.c_[t, 3 + 0.01 * rng.normal(size=300), rng.uniform(-0.4, 0.4, 300)]
    X[::10] = np.nan
    p = _write(tmp_path, "nan.npz", X)
    out = tmp_path / "out.json"
    rc, err = _run(["fit", str(p), "--method", "em", "--out", str(out)], capsys)
    assert rc == 0, err
    assert "warning" in err and "30" in err
    assert json.loads(out.read_text())["n_points"] <= 270


@pytest.mark.parametrize(
    "argv, phrase",
    [
        (["fit", "x.npz", "--method", "magic", "--out", "o.json"], "invalid choice"),
        (["fit", "x.npz", "--standoff", "-1", "--out", "o.json"], "standoff"),
        (["fit", "x.npz", "--chains", "0", "--out", "o.json"], "chains"),
        (["fit", "x.npz", "--thickness", "thin", "--out", "o.json"], "invalid choice"),
        (["simulate", "--scene", "nowhere", "--out", "s.npz"], "unknown scene"),
        (["simulate", "--out", "s.txt"], ".npz"),
        (["report", "missing.json", "--out", "r.html"], "no such file"),
        (["nonsense"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, capsys, monkeypatch, argv, phrase):
    monkeypatch.chdir(tmp_path)
    rc, err = _run(argv, capsys)
    assert rc == 2
    assert phrase in err and len(err.strip().splitlines()) == 1, err


def test_priors_file(scan_file, tmp_path, capsys):
    pri = tmp_path / "p.toml"
    pri.write_text("[priors]\ngamma = 0.05\nkappa_vis = 0.0\n")
    out = tmp_path / "r.json"
    rc, err = _run(["fit", str(scan_file), "--method", "em", "--family", "gaussian", "--priors", str(pri), "--out",
                    str(out)], capsys)
    assert rc == 0, err
    assert json.loads(out.read_text())["diagnostics"]["gamma"] == 0.05
    pri.write_text("[priors]\ngama = 0.05\n")
    rc, err = _run(["fit", str(scan_file), "--method", "em", "--family", "gaussian", "--priors", str(pri), "--out",
                    str(out)], capsys)
    assert rc == 2 and "unknown prior" in err and "gama" in err


def test_rj1d_command(tmp_path, capsys):
    from pathlib import Path

    data = Path(__file__).parents[1] / "data" / "rg1997" / "galaxy.dat"
    out = tmp_path / "g.json"
    rc, err = _run(["rj1d", str(data), "--sweeps", "20000", "--seed", "1", "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads(out.read_text())
    assert d["schema"] == "bayesdock.rj1d/1" and d["n"] == 82 and d["sweeps"] == 20000
    assert sum(d["k_posterior"].values()) == pytest.approx(1.0)
    assert set(d["acceptance"]) == {"split", "merge", "birth", "death"}


_RJ1D_IMPORTS = r"""
import json, sys, threading
from bayesdock.cli import main
rc = main(["rj1d", sys.argv[1], "--sweeps", sys.argv[2], "--burn", "0", "--out", sys.argv[3]])
for t in threading.enumerate():
    if t is not threading.main_thread():
        t.join()
import numba.np.arraymath as arraymath
mods, have_blas = sorted(sys.modules), arraymath._HAVE_BLAS
dot = None
if sys.argv[2] != "1":  # after the command, a kernel that needs SciPy's BLAS still compiles and runs
    import numba
    import numpy as np
    dot = float(numba.njit(lambda a, b: np.dot(a, b))(np.arange(3.0), np.ones(3)))
print(json.dumps({"rc": rc, "modules": mods, "have_blas": have_blas, "dot": dot}))
"""


@pytest.mark.parametrize("sweeps", [1, 400])
def test_rj1d_command_imports_only_what_it_uses(tmp_path, sweeps):
    """rj1d's start-up: no ArviZ, xarray, pandas, matplotlib, SciPy's statistics or linear algebra (Numba's BLAS
    probe deferred, its answer still SciPy's), and SciPy's special functions only when the diagnostics need them."""
    from pathlib import Path

    data = Path(__file__).parents[1] / "data" / "rg1997" / "galaxy.dat"
    r = subprocess.run([sys.executable, "-c", _RJ1D_IMPORTS, str(data), str(sweeps), str(tmp_path / "g.json")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.splitlines()[-1])
    mods = set(d["modules"])
    assert d["rc"] == 0 and d["have_blas"] is True
    assert not {"arviz", "xarray", "pandas", "matplotlib", "scipy.stats", "scipy.linalg", "tqdm"} & mods
    assert ("scipy.special" in mods) is (sweeps > 1)
    assert d["dot"] == (None if sweeps == 1 else 3.0)
    assert not {m for m in mods if m.startswith(("samplers.families.patch", "samplers.families.plane3d",
                                                 "bayesdock.pipeline", "bayesdock.em"))}


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "bayesdock.cli", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and "bayesdock" in r.stdout


@pytest.mark.parametrize("thickness", ["free", "fixed"])
def test_fit_rjmcmc_thickness_family(scan_file, tmp_path, capsys, thickness):
    """``fit --method rjmcmc --thickness``: the family is used and said; k counts occupied components."""
    out = tmp_path / "r.json"
    rc, err = _run(["fit", str(scan_file), "--method", "rjmcmc", "--family", "gaussian", "--thickness", thickness,
                    "--sweeps", "60", "--chains", "2", "--seed", "3", "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads(out.read_text())
    assert d["diagnostics"]["thickness"] == thickness
    comps = d["components"]
    assert comps and all("t" in c for c in comps)
    gamma = d["diagnostics"]["priors"]["gamma"]
    tied = [abs(c["t"] - gamma * c["a"]) <= 1e-9 * max(1.0, c["a"]) for c in comps]
    assert all(tied) if thickness == "fixed" else not all(tied)
    assert d["k"]["map"] == len(comps) or str(len(comps)) in d["k"]["posterior"]


@pytest.mark.parametrize("thickness", [None, "free", "fixed"])
def test_fit_em_thickness_family(scan_file, tmp_path, capsys, thickness):
    """``fit --method em [--thickness]``: free by default (components carry t), the paper's gamma a on request."""
    out = tmp_path / "r.json"
    argv = ["fit", str(scan_file), "--method", "em", "--family", "gaussian", "--out", str(out)]
    rc, err = _run(argv + ([] if thickness is None else ["--thickness", thickness]), capsys)
    assert rc == 0, err
    d = json.loads(out.read_text())
    want = thickness or "free"
    assert d["diagnostics"]["thickness"] == want and d["diagnostics"]["em"]["thickness"] == want
    comps = d["components"]
    assert comps
    if want == "free":
        assert all(0 < c["t"] < c["a"] for c in comps)  # thin planes
    else:
        assert not any("t" in c for c in comps)


def test_import_sets_no_environment():
    """Importing the library writes nothing into the environment; configure() is the explicit call,
    and it keeps a value the user set."""
    code = ("import os, json; before = dict(os.environ); "
            "import bayesdock, bayesdock.pipeline, bayesdock.em, samplers.rjmcmc; "
            "changed = sorted(k for k in os.environ if os.environ.get(k) != before.get(k)); "
            "from bayesdock.runtime import configure; configure(); "
            "print(json.dumps([changed, os.environ.get('OMP_WAIT_POLICY')]))")
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "NUMBA_CACHE_DIR")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert json.loads(out.stdout.splitlines()[-1]) == [[], "PASSIVE"]
    env["OMP_WAIT_POLICY"] = "ACTIVE"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert json.loads(out.stdout.splitlines()[-1]) == [[], "ACTIVE"]
