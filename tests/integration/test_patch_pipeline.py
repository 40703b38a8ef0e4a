"""The patch family end to end: checkpoints resume bit for bit, the command line, the result's contract."""

import json

import numpy as np
import pytest

from bayesdock.cli import main
from bayesdock.scan import Scan, preprocess
from bayesdock.sensor import Sensor
from samplers.families.patch.select import make_problem, select_k
from sim import simulate


@pytest.fixture(scope="module")
def scan():
    sc = simulate("box-wall", seed=0)
    pre = preprocess(Scan(sc.points), lattice_aware=True)
    X = pre.points[::2]
    prob = make_problem(X, Sensor.from_dict(pre.diagnostics["sensor"]))
    return X, prob, select_k(prob, range(1, 4), n_init=2)


def test_a_resumed_run_equals_an_uninterrupted_one(scan, tmp_path):
    from samplers.rjmcmc import sample_patches

    X, prob, sel = scan
    kw = dict(sensor=prob.sensor, chains=2, seed=5, init=sel, processes=1, progress=False, burn=20, mode_jump=True)
    ref = sample_patches(X, sweeps=90, **kw)
    ck = tmp_path / "run.npz"
    first = sample_patches(X, sweeps=50, checkpoint=ck, checkpoint_every=25, **kw)
    assert first.sweeps == 50
    resumed = sample_patches(X, sweeps=90, checkpoint=ck, resume=True, **kw)
    for name in ("k", "log_lik", "log_post", "par", "rows", "globs"):
        assert np.array_equal(getattr(resumed, name), getattr(ref, name), equal_nan=True), name
    # the mode jump ran: tried once per sweep in each chain (the resumed run rebuilt the same library from
    # its pilots, or the checkpoint's model digest would have refused it)
    from samplers.families.patch.layout import Move

    assert np.all(ref.counts[:, Move.JUMP, 0] == 90) and np.all(resumed.counts[:, Move.JUMP, 0] == 90)
    assert ref.jump_mode_k and all(1 <= v <= 3 for v in ref.jump_mode_k) and resumed.jump_mode_k == ref.jump_mode_k
    assert ref.diagnostics()["jump_mode_k"] == list(ref.jump_mode_k) and "jump" in ref.acceptance()
    off = sample_patches(X, sweeps=90, **{k: v for k, v in kw.items() if k != "mode_jump"})  # off by default
    assert np.all(off.counts[:, Move.JUMP, 0] == 0) and off.jump_mode_k is None
    assert "jump_mode_k" not in off.diagnostics()
    # another seed is refused: a checkpoint for other settings
    from bayesdock.errors import InputError

    with pytest.raises(InputError):
        sample_patches(X, sweeps=90, checkpoint=ck, resume=True, **{**kw, "seed": 6})


def test_fit_writes_patch_components_with_extents(tmp_path, capsys):
    sc = simulate("box-wall", seed=1)
    scan_file = tmp_path / "s.npz"
    sc.save(scan_file)
    out = tmp_path / "r.json"
    assert main(["fit", str(scan_file), "--method", "em", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["diagnostics"]["family"] == "patch" and d["diagnostics"]["measure"] == "lattice"
    assert d["k"]["map"] == len(d["components"]) == 2
    for c in d["components"]:
        assert c["family"] == "patch"
        lo, hi = c["extent"]["along"]
        zlo, zhi = c["extent"]["up"]
        assert c["a"] == pytest.approx((hi - lo) ** 2 / 12) and c["b"] == pytest.approx((zhi - zlo) ** 2 / 12)
        assert {"mean", "yaw", "a", "b", "weight", "label", "label_probs"} <= set(c)
    # the wall is about 5 m long, the box face 0.5 m
    lengths = sorted(c["extent"]["along"][1] - c["extent"]["along"][0] for c in d["components"])
    assert lengths[0] == pytest.approx(0.5, abs=0.08) and lengths[1] == pytest.approx(5.0, abs=0.3)
    # a Gaussian-family priors file is refused with the patch family: one line, exit 2
    pri = tmp_path / "p.toml"
    pri.write_text("[priors]\ngamma = 0.05\n")
    capsys.readouterr()
    rc = main(["fit", str(scan_file), "--method", "em", "--priors", str(pri), "--out", str(tmp_path / "x.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown prior" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.json").exists()
    pri.write_text("[priors]\nk_poisson = 2.0\nlength_median = 0.8\n")
    assert main(["fit", str(scan_file), "--method", "em", "--priors", str(pri), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["diagnostics"]["priors"]["k_poisson"] == 2.0


def test_thickness_is_an_option_of_the_gaussian_family(tmp_path, capsys):
    sc = simulate("wall", seed=0)
    f = tmp_path / "s.npz"
    sc.save(f)
    rc = main(["fit", str(f), "--thickness", "fixed", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "--family gaussian" in err


def test_chains_start_only_from_fits_near_the_best_bic():
    """patch_starts: the chosen K first, then K within the BIC window, the rest from the chosen K again."""
    from types import SimpleNamespace

    from samplers.rjmcmc import START_BIC_WINDOW, patch_starts

    def fit(k, bic):
        return SimpleNamespace(comp=np.full((k, 8), float(k)), glob=np.zeros(5), bic=lambda: bic)

    fits = {1: fit(1, 500.0), 2: fit(2, 100.0), 3: fit(3, 100.0 + START_BIC_WINDOW / 2),
            4: fit(4, 100.0 + 8 * START_BIC_WINDOW), 5: fit(5, 100.0 + START_BIC_WINDOW - 1)}
    sel = SimpleNamespace(fits=fits, best_k=2)
    ks = [c.shape[0] for c, _ in patch_starts(sel, 4)]
    assert ks == [2, 3, 5, 2]  # K = 4 (far worse) and K = 1 are not starts
    assert [c.shape[0] for c, _ in patch_starts(sel, 2)] == [2, 3]
    assert [c.shape[0] for c, _ in patch_starts(sel, 1)] == [2]
    alone = SimpleNamespace(fits={2: fits[2], 4: fits[4]}, best_k=2)
    assert [c.shape[0] for c, _ in patch_starts(alone, 3)] == [2, 2, 2]


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    """`bayesdock demo`: RJMCMC on the patch family, p(k) on the true surface count, a box to dock at."""
    import re

    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    res = json.loads((out / "result.json").read_text())
    d = res["diagnostics"]
    assert res["method"] == "rjmcmc" and d["family"] == "patch"
    assert d["true_surfaces"] == {"must": 2, "may": 0}
    assert res["k"]["map"] == 2 and res["k"]["posterior"]["2"] > 0.9
    assert d["k_chains_agree"] and d["measure"] == "lattice"
    assert res["dock"]["found"], res["dock"].get("reason")
    assert any(o["kind"] == "box" for o in res["objects"])
    html = (out / "report.html").read_text(encoding="utf-8")
    assert len(re.findall(r'src="data:image/png;base64,', html)) == 4  # top, side, p(k), traces
    assert "flat rectangular patch" in html
    assert sorted(p.name for p in out.iterdir()) == ["report.html", "result.json", "scan.npz", "trace.nc"]
