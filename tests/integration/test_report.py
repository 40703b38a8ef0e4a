"""Tests of the HTML report (``reports.build_report``), including a headless-Chromium check."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import warnings

import numpy as np
import pytest

from bayesdock.errors import InputError
from reports import build_report

MALICIOUS = "<script>alert(1)</script>"


# --------------------------------------------------------------------------- synthetic data


def make_scene(seed: int = 0):
    """A box in front of a wall, a second wall on the right; points and true labels."""
    rng = np.random.default_rng(seed)
    layers = np.array([-0.3, -0.1, 0.1, 0.3, 0.5, 0.7, 0.9])
    pts, lab = [], []
    # 0: front wall y = 3, x in [-1.5, 1.5]
    x = rng.uniform(-1.5, 1.5, 140)
    pts.append(np.c_[x, 3 + rng.normal(0, 0.01, x.size), rng.choice(layers, x.size)])
    lab.append(np.zeros(x.size, int))
    # 1: right wall x = 2, seen for y in [1, 2.8]
    y = rng.uniform(1.0, 2.8, 80)
    pts.append(np.c_[2 + rng.normal(0, 0.01, y.size), y, rng.choice(layers, y.size)])
    lab.append(np.ones(y.size, int))
    # 2: box face y = 1.8, x in [-0.55, -0.05], z in [-0.3, 0.1]
    x = rng.uniform(-0.55, -0.05, 45)
    pts.append(np.c_[x, 1.8 + rng.normal(0, 0.01, x.size), rng.choice(layers[:3], x.size)])
    lab.append(np.full(x.size, 2))
    # junk
    j = np.c_[rng.uniform(-2, 2.5, 12), rng.uniform(0.5, 3.5, 12), rng.uniform(-0.4, 1, 12)]
    pts.append(j)
    lab.append(np.full(12, -1))
    return np.vstack(pts), np.concatenate(lab)


def make_result(
    *, method: str = "rjmcmc", found: bool = True, label0: str = "wall", seed: int = 0
) -> dict:
    """A realistic RESULT.json dict: walls/wall/box, objects, a dock goal, k traces."""
    rng = np.random.default_rng(seed)
    comps = [
        dict(mean=[0.0, 3.0, 0.3], yaw=0.0, a=0.75, b=0.16, weight=0.50, label=label0,
             label_probs=dict(wall=0.93, box=0.04, leg=0.0, error=0.03)),
        dict(mean=[2.0, 1.9, 0.3], yaw=math.pi / 2, a=0.27, b=0.16, weight=0.29, label="wall",
             label_probs=dict(wall=0.88, box=0.07, leg=0.01, error=0.04)),
        dict(mean=[-0.3, 1.8, -0.12], yaw=0.02, a=0.021, b=0.018, weight=0.17, label="box",
             label_probs=dict(wall=0.02, box=0.97, leg=0.0, error=0.01)),
    ]
    objects = [
        dict(kind="wall", center=[0.0, 3.0, 0.3], yaw=0.0, probability=0.99, components=[0]),
        dict(kind="wall", center=[2.0, 1.9, 0.3], yaw=math.pi / 2, probability=0.95,
             components=[1]),
        dict(kind="box", center=[-0.3, 1.8, -0.12], yaw=0.02, probability=0.97, components=[2]),
    ]
    gx, gy = -0.3 + 0.5 * math.sin(0.02), 1.8 - 0.5 * math.cos(0.02)
    h1 = math.atan2(gy, gx)
    dock = dict(
        found=found, object=2 if found else None, probability=0.97 if found else 0.12,
        goal=dict(x=gx, y=gy, yaw=math.pi / 2 + 0.02),
        goal_sd=dict(x=0.03, y=0.02, yaw=0.04),
        command=dict(turn=h1 - math.pi / 2, forward=math.hypot(gx, gy),
                     final_turn=math.pi / 2 + 0.02 - h1),
    )
    if not found:
        dock["reason"] = "no box with p > 0.5 (best 0.12)"
    diag = dict(seconds=3.21, chains=4, sweeps=2000, gamma=0.1, standoff=0.5,
                timings=dict(em_init=0.21, rjmcmc=2.71, classify=0.05, dock=0.01),
                per_move_acceptance=dict(split=0.11, merge=0.12, birth=0.19, death=0.2,
                                         gibbs=1.0),
                burn=500, k_max=8)
    if method == "rjmcmc":
        k_trace = [np.where(rng.random(300) < 0.85, 3, rng.choice([2, 4], 300)).tolist()
                   for _ in range(4)]
        ll = [(-410 + rng.normal(0, 4, 300) - 15 * (np.array(kt) != 3)).tolist()
              for kt in k_trace]
        diag.update(rhat_k=1.004, ess_k=812.0, k_trace=k_trace, loglik_trace=ll)
        post = {"2": 0.07, "3": 0.85, "4": 0.08}
    else:
        diag.update(rhat_k=None, ess_k=None, chains=1, sweeps=None, restarts=5, iterations=87)
        post = {"3": 1.0}
    return {
        "schema": "bayesdock.result/1", "method": method, "n_points": 277,
        "k": {"map": 3, "posterior": post}, "components": comps, "junk_weight": 0.04,
        "objects": objects, "dock": dock, "diagnostics": diag,
    }


def data_uri_count(text: str) -> int:
    return len(re.findall(r'src="data:image/png;base64,[A-Za-z0-9+/=]{100,}"', text))


def assert_self_contained(text: str) -> None:
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert "http://" not in text and "https://" not in text
    assert not re.search(r"<script", text, re.I)
    assert not re.search(r"<link\b", text, re.I)
    assert not re.search(r"url\(", text, re.I)


# --------------------------------------------------------------------------- page content


def test_report_self_contained_and_escaped(tmp_path):
    pts, lab = make_scene()
    res = make_result(label0=MALICIOUS)
    res["objects"][0]["kind"] = MALICIOUS
    res["diagnostics"][MALICIOUS] = MALICIOUS
    res["dock"]["reason"] = MALICIOUS
    out = build_report(res, pts, tmp_path / "r.html", title=f"scan {MALICIOUS}.npz",
                       responsibilities_labels=lab)
    assert out == tmp_path / "r.html"
    text = out.read_text(encoding="utf-8")
    assert_self_contained(text)
    assert MALICIOUS not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert data_uri_count(text) == 4  # top, side, k posterior, traces
    assert "Box found with p = 0.97" in text
    assert "turn 13°, drive 1.33 m, turn −11°" in text
    assert "Content-Security-Policy" in text
    # no temporary file left behind
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]


def test_report_is_reproducible_and_overwrites(tmp_path):
    pts, lab = make_scene()
    out = tmp_path / "sub" / "r.html"
    out.parent.mkdir()
    out.write_text("old")
    build_report(make_result(), pts, out, responsibilities_labels=lab)
    first = out.read_bytes()
    build_report(make_result(), pts, out, responsibilities_labels=lab)
    assert out.read_bytes() == first
    assert first.startswith(b"<!DOCTYPE html>")


def test_em_result_without_traces(tmp_path):
    pts, _ = make_scene()
    out = build_report(make_result(method="em"), pts, tmp_path / "em.html")
    text = out.read_text(encoding="utf-8")
    assert_self_contained(text)
    assert "EM gives a single MAP fit" in text
    assert data_uri_count(text) == 3  # no trace image
    assert "restarts" in text and "iterations" in text


def test_stacked_chains_are_said(tmp_path):
    """A result whose chains were weighted by stacking says so, with the weights; a pooled one does not."""
    res = make_result()
    plain = build_report(res, None, tmp_path / "pooled.html").read_text(encoding="utf-8")
    assert "stacking" not in plain
    res["diagnostics"].update(chain_weights=[0.7, 0.3, 0.0, 0.0], chain_weighting={
        "method": "stacking of the chains' LOO predictive densities (samplers/stacking.py)",
        "why": "chains disagree: R-hat(log lik) = 2.000 > 1.05 <b>", "loo_elpd": [1.0, 0.5, -3.0, -9.0]})
    text = build_report(res, None, tmp_path / "stacked.html").read_text(encoding="utf-8")
    assert_self_contained(text)
    assert "weight them by stacking" in text and "0.700, 0.300, 0.000, 0.000" in text
    assert "&lt;b&gt;" in text and "1.05 <b>" not in text
    assert "Pareto" not in text  # no k-hat recorded, nothing said
    res["diagnostics"]["chain_weighting"].update(pareto_k_max=[0.4, 0.9, None, 0.3], pareto_k_threshold=0.5,
                                                 pareto_k_bad=[0, 3, 0, 0])
    text = build_report(res, None, tmp_path / "stacked_khat.html").read_text(encoding="utf-8")
    assert "estimates of 0, 3, 0, 0 points (per chain) have Pareto k̂ above 0.50" in text
    res["diagnostics"]["chain_weighting"]["pareto_k_bad"] = [0, 0, 0, 0]
    assert "Pareto" not in build_report(res, None, tmp_path / "stacked_ok.html").read_text(encoding="utf-8")


def test_no_dock_target(tmp_path):
    res = make_result(found=False)
    out = build_report(res, None, tmp_path / "nodock.html")
    text = out.read_text(encoding="utf-8")
    assert "No dock target: no box with p &gt; 0.5 (best 0.12)" in text
    assert "Box found" not in text


def test_arviz_trace(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import arviz as az
    res = make_result()
    k = np.asarray(res["diagnostics"].pop("k_trace"))
    ll = np.asarray(res["diagnostics"].pop("loglik_trace"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ArviZ warns about log_likelihood in the posterior
        if int(az.__version__.split(".")[0]) >= 1:
            data = az.from_dict({"posterior": {"k": k, "log_likelihood": ll}})
        else:
            data = az.from_dict(posterior={"k": k, "log_likelihood": ll})
    out = build_report(res, make_scene()[0], tmp_path / "az.html", trace=data)
    text = out.read_text(encoding="utf-8")
    assert data_uri_count(text) == 4
    assert "Traces drawn with" in text
    assert "chains × draws" in text and "4 × 300" in text


def test_responsibilities_and_bad_labels(tmp_path):
    pts, lab = make_scene()
    resp = np.zeros((len(pts), 4))
    resp[np.arange(len(pts)), np.where(lab < 0, 3, lab)] = 1.0
    out = build_report(make_result(), pts, tmp_path / "a.html", responsibilities_labels=resp)
    assert "Notes" not in out.read_text(encoding="utf-8")
    out = build_report(make_result(), pts, tmp_path / "b.html", responsibilities_labels=lab[:5])
    assert "points drawn grey" in out.read_text(encoding="utf-8")


def test_garbage_result_still_renders(tmp_path):
    res = make_result()
    res["components"][1]["a"] = "big"
    res["components"][2]["mean"] = [1, float("nan")]
    res["k"]["posterior"]["x"] = 0.1
    res["dock"]["object"] = 99
    res["dock"]["command"] = {"turn": None}
    res["diagnostics"]["k_trace"] = "nope"
    res["objects"].append({"kind": 5, "center": "here"})
    out = build_report(res, np.zeros((0, 3)), tmp_path / "g.html")
    text = out.read_text(encoding="utf-8")
    assert "not drawn" in text and "Notes" in text
    build_report({}, None, tmp_path / "empty.html")
    with pytest.raises(TypeError):
        build_report([], None, tmp_path / "x.html")
    with pytest.raises(InputError):
        build_report(res, np.zeros((4, 2)), tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


def _patch_result() -> dict:
    """make_result with its components as the patch family writes them (extents, family)."""
    res = make_result()
    for c in res["components"]:
        L, H = math.sqrt(12 * c["a"]), math.sqrt(12 * c["b"])
        c.update(family="patch", t=1e-4, extent={"along": [-L / 2, L / 2], "up": [-H / 2, H / 2]})
    return res


def test_patch_components_drawn_as_rectangles(tmp_path):
    """Patches: the table gives length and height and the model keeps their extents."""
    from internals import report_model as normalise

    res = _patch_result()
    m = normalise(res)
    assert [c.family for c in m.components] == ["patch"] * 3
    L, H = math.sqrt(12 * 0.75), math.sqrt(12 * 0.16)
    assert m.components[0].extent == ((-L / 2, L / 2), (-H / 2, H / 2))
    text = build_report(res, make_scene()[0], tmp_path / "p.html").read_text(encoding="utf-8")
    assert "<th class='num'>length</th>" in text and "flat rectangular patch" in text
    assert f"<td class='num'>{L:.2f}</td>" in text  # the front wall's length, not its sqrt(a)
    gauss = build_report(make_result(), make_scene()[0], tmp_path / "g.html").read_text(encoding="utf-8")
    assert "√a" in gauss and "flat rectangular patch" not in gauss
    # a malformed extent falls back to the ellipse (and does not break the page)
    res["components"][1]["extent"] = {"along": [1.0, -1.0], "up": "x"}
    assert normalise(res).components[1].extent is None
    build_report(res, None, tmp_path / "bad.html")


def test_true_surface_count_marked_on_k_plot():
    """A simulated scene's true surface count shades the p(k) plot; bad counts are ignored."""
    from internals import _dict_get
    from internals import report_model as normalise
    from internals import report_plots as _plots

    res = _patch_result()
    plain = _plots.k_posterior(normalise(res))
    res["diagnostics"]["true_surfaces"] = {"must": 3, "may": 1}
    marked = _plots.k_posterior(normalise(res))
    assert plain != marked and marked.startswith(b"\x89PNG")
    assert _dict_get(normalise(res).diagnostics, "true_surfaces") == (3, 1)
    for bad in ({"must": -1, "may": 0}, {"must": True, "may": 0}, {"must": 2}, "3"):
        res["diagnostics"]["true_surfaces"] = bad
        assert _plots.k_posterior(normalise(res)) == plain


# --------------------------------------------------------------------------- headless browser


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        p = shutil.which(name)
        if p:
            return p
    return "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None


def _non_white_fraction(png_path) -> tuple[float, float]:
    import matplotlib.image as mpimg

    img = mpimg.imread(png_path)[..., :3].astype(float)
    return float((img.min(axis=2) < 0.94).mean()), float(img.std())


def test_report_in_headless_chromium(tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium not installed (apt-get install -y chromium); browser check skipped")
    pts, lab = make_scene()
    res = make_result(label0=MALICIOUS)
    page = build_report(res, pts, tmp_path / "report.html", title="scene.npz",
                        responsibilities_labels=lab)
    shot = tmp_path / "shot.png"
    profile = tmp_path / "profile"
    cmd = [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-dev-shm-usage", "--hide-scrollbars", f"--user-data-dir={profile}",
        "--enable-logging=stderr", "--v=0", f"--screenshot={shot}", "--window-size=1400,1000",
        page.as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert shot.exists() and shot.stat().st_size > 10_000
    console = [ln for ln in proc.stderr.splitlines() if "CONSOLE" in ln]
    bad = [ln for ln in console if re.search(r"error|uncaught|refused|violat", ln, re.I)]
    assert not bad, bad
    frac, std = _non_white_fraction(shot)
    assert frac > 0.05 and std > 0.05, (frac, std)
    # the rendered DOM has all four images and the escaped label as text, not as an element
    dom = subprocess.run(
        cmd[:-3] + ["--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=90
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert dom.stdout.count("<img") == 4
    assert "<script" not in dom.stdout and "&lt;script&gt;" in dom.stdout
    if os.environ.get("BAYESDOCK_KEEP_SCREENSHOT"):
        shutil.copy(shot, os.environ["BAYESDOCK_KEEP_SCREENSHOT"])


def test_reports_build_in_threads(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    pts, lab = make_scene()
    serial = build_report(make_result(), pts, tmp_path / "s.html",
                          responsibilities_labels=lab).read_bytes()
    with ThreadPoolExecutor(2) as pool:
        outs = list(pool.map(
            lambda i: build_report(make_result(), pts, tmp_path / f"t{i}.html",
                                   responsibilities_labels=lab),
            range(2),
        ))
    assert all(o.read_bytes() == serial for o in outs)
