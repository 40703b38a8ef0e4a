"""One self-contained HTML page for the benchmark suite (``benchmarks/suite.py``).

:func:`build_benchmarks_page` is the only public function.  Like the single-result
report (:mod:`reports.html`) the page has no JavaScript and fetches nothing: the
figures are PNGs drawn with matplotlib's object API (``Figure`` +
``FigureCanvasAgg``, no pyplot) and embedded as base64 ``data:`` URIs, the CSS is
inline, a Content-Security-Policy forbids anything else, every string is escaped
with :func:`html.escape`, and the file is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from bayesdock.files import atomic_write_text
from reports._plots import png
from reports.html import CSP, esc, img_tag

__all__ = ["build_benchmarks_page"]

METHOD_COLOURS = {
    "em": "#1f5fbf",
    "rjmcmc": "#c8102e",
    "em-patch": "#5f9be8",
    "rjmcmc-patch": "#f0646e",
    "sklearn_gmm": "#e0a00b",
    "sklearn_dpgmm": "#23913b",
    "ransac": "#7a4fb0",
}
SHORT = {"em": "EM (ours)", "rjmcmc": "RJMCMC (ours)", "em-patch": "EM patch (ours)",
         "rjmcmc-patch": "RJMCMC patch (ours)", "sklearn_gmm": "sk GMM+BIC",
         "sklearn_dpgmm": "sk DP-GMM", "ransac": "RANSAC"}


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _f(v, d: int = 2, unit: str = "") -> str:
    x = _num(v)
    if x is None:
        return "—"
    s = f"{x:.{d}f}".replace("-", "−")
    return s + unit


def _colour(m: str) -> str:
    return METHOD_COLOURS.get(m, "#6e6e6e")


def _short(m: str) -> str:
    return SHORT.get(m, m)


# --------------------------------------------------------------------------- figures


def _fig_f1(methods: dict) -> bytes | None:
    rows = [(m, d["summary"]) for m, d in methods.items() if d["summary"].get("n_ok")]
    if not rows:
        return None
    fig = Figure(figsize=(6.4, 3.2), layout="constrained")
    ax = fig.add_subplot()
    keys = [("face_recall", "face recall", 0.35), ("face_precision", "face precision", 0.6),
            ("face_f1", "face F1", 1.0), ("object", "object F1 (all kinds)", 0.8)]
    w = 0.8 / len(keys)
    x = np.arange(len(rows))
    for j, (key, lab, alpha) in enumerate(keys):
        vals = []
        for _, s in rows:
            if key == "object":
                v = ((s.get("object") or {}).get("all") or {}).get("f1")
            else:
                v = s.get(key)
            vals.append(np.nan if v is None else v)
        cols = [_colour(m) for m, _ in rows]
        hatch = "//" if key == "object" else None
        ax.bar(x + (j - 1.5) * w, vals, w * 0.92, color=cols, alpha=alpha, hatch=hatch,
               edgecolor="white" if hatch is None else "#333333", lw=0.4, label=lab)
        for xi, v in zip(x, vals):
            if key == "face_f1" and np.isfinite(v):
                ax.text(xi + (j - 1.5) * w, v + 0.015, f"{v:.2f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [_short(m) for m, _ in rows], fontsize=8)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("fraction")
    ax.set_title("Finding the planes and objects (higher is better)", fontsize=9.5)
    ax.grid(axis="y", alpha=0.3)
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(facecolor="#555555", alpha=a, label=lab, hatch="//" if k == "object" else None)
                       for k, lab, a in keys], fontsize=7, ncol=4, loc="upper center",
              bbox_to_anchor=(0.5, -0.1), frameon=False)
    return png(fig)


def _fig_time(methods: dict) -> bytes | None:
    rows = [(m, d["summary"].get("seconds_values") or []) for m, d in methods.items()]
    rows = [(m, v) for m, v in rows if v]
    if not rows:
        return None
    fig = Figure(figsize=(6.4, 2.6), layout="constrained")
    ax = fig.add_subplot()
    data = [np.maximum(np.asarray(v, float), 1e-3) for _, v in rows]
    bp = ax.boxplot(data, vert=False, widths=0.55, patch_artist=True, showfliers=True)
    for patch, (m, _) in zip(bp["boxes"], rows):
        patch.set_facecolor(_colour(m))
        patch.set_alpha(0.55)
    for med in bp["medians"]:
        med.set_color("#111111")
    rng = np.random.default_rng(0)
    for i, d in enumerate(data):
        ax.scatter(d, i + 1 + rng.uniform(-0.12, 0.12, d.size), s=6, color="#222222", alpha=0.5, zorder=3)
    ax.set_yticks(np.arange(1, len(rows) + 1), [_short(m) for m, _ in rows], fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("seconds per scan (log scale)")
    ax.set_title("Time per scan", fontsize=9.5)
    ax.grid(axis="x", alpha=0.3, which="both")
    return png(fig)


def _fig_em_mcmc(doc: dict) -> bytes | None:
    cases = doc.get("cases") or []
    by = {}
    for c in cases:
        if c.get("status") == "ok":
            by.setdefault(c["method"], {})[c["scene"]] = c
    if "em" not in by:
        return None
    fig = Figure(figsize=(6.4, 2.7), layout="constrained")
    a1, a2 = fig.subplots(1, 2)
    ks = {m: [c["k"] for c in by[m].values()] for m in ("em", "rjmcmc") if m in by}
    allk = [k for v in ks.values() for k in v]
    bins = np.arange(min(allk) - 0.5, max(allk) + 1.5)
    for m, v in ks.items():
        a1.hist(v, bins=bins, histtype="stepfilled" if m == "em" else "step", alpha=0.45 if m == "em" else 1,
                lw=1.8, color=_colour(m), label=f"{_short(m)} k" + (" (MAP)" if m == "rjmcmc" else ""))
    if "rjmcmc" in by:
        km = [c.get("extra", {}).get("k_mean") for c in by["rjmcmc"].values()]
        km = [k for k in km if k is not None]
        if km:
            a1.hist(km, bins=bins, histtype="step", ls="--", lw=1.2, color="#555555", label="RJMCMC E[k]")
    from matplotlib.ticker import MaxNLocator

    a1.xaxis.set_major_locator(MaxNLocator(integer=True))
    a1.yaxis.set_major_locator(MaxNLocator(integer=True))
    a1.set_xlabel("k (components)")
    a1.set_ylabel("scenes")
    a1.legend(fontsize=7, frameon=False)
    a1.set_title("number of components", fontsize=9)
    if "rjmcmc" in by:
        common = sorted(set(by["em"]) & set(by["rjmcmc"]))
        x = [by["em"][s]["face"]["f1"] for s in common]
        y = [by["rjmcmc"][s]["face"]["f1"] for s in common]
        pts = [(a, b) for a, b in zip(x, y) if a is not None and b is not None]
        if pts:
            p = np.asarray(pts)
            jit = np.random.default_rng(1).uniform(-0.01, 0.01, p.shape)
            a2.scatter(p[:, 0] + jit[:, 0], p[:, 1] + jit[:, 1], s=14, color=_colour("rjmcmc"), alpha=0.7)
        lo = 0.0
        if pts:
            lo = max(0.0, math.floor(10 * (float(np.min(p)) - 0.05)) / 10)
        a2.plot([lo, 1], [lo, 1], color="#888888", lw=0.8, ls="--")
        a2.set_xlim(lo - 0.02, 1.02)
        a2.set_ylim(lo - 0.02, 1.02)
        a2.set_xlabel("EM face F1 (per scene)")
        a2.set_ylabel("RJMCMC face F1")
        a2.set_title("per-scene face F1", fontsize=9)
    else:
        a2.axis("off")
        a2.text(0.5, 0.5, "RJMCMC not run or unavailable", ha="center", va="center", fontsize=8)
    return png(fig)


def _fig_rg(rg: dict) -> bytes | None:
    rows = rg.get("rows") or []
    if not rows:
        return None
    rows = [r for r in rows if r["k"] <= 16]
    k = np.array([r["k"] for r in rows])
    p = np.array([r["p"] for r in rows])
    err = np.array([2 * max(_num(r.get("mcse_ess")) or 0, _num(r.get("mcse_chains")) or 0) for r in rows])
    fig = Figure(figsize=(6.0, 2.8), layout="constrained")
    ax = fig.add_subplot()
    ax.bar(k - 0.2, p, 0.4, color="#1f5fbf", yerr=err, capsize=2, error_kw={"lw": 0.9},
           label="rj1d (ours), ± 2 MC s.e.")
    t = [(r["k"], r["table1"]) for r in rows if r.get("table1") is not None]
    if t:
        tk, tp = zip(*t)
        ax.bar(np.array(tk) + 0.2, tp, 0.4, color="#e0600b", label="R&G (1997) Table 1")
    ax.set_xticks(k)
    ax.set_xlabel("k")
    ax.set_ylabel("p(k | galaxy data)")
    ax.set_title(f"Galaxy data: posterior of k (TV distance {rg.get('tv_to_table1', float('nan')):.3f})",
                 fontsize=9.5)
    ax.legend(fontsize=7.5, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    return png(fig)


def _fig_reliability(ds: dict) -> bytes | None:
    """Reliability diagram of the components' box probability, one line per domain-shift run."""
    runs = [(n, r["calibration"]) for n, r in (ds.get("runs") or {}).items()
            if (r.get("calibration") or {}).get("table")]
    if not runs:
        return None
    fig = Figure(figsize=(4.6, 3.6), layout="constrained")
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], color="#999999", lw=0.8, ls="--", label="calibrated")
    for i, (name, cal) in enumerate(runs):
        t = cal["table"]
        x = [b["mean_p"] for b in t]
        y = [b["frequency"] for b in t]
        size = [12 + 60 * math.sqrt(b["n"] / max(cal["n"], 1)) for b in t]
        col = f"C{i}"
        ax.plot(x, y, color=col, lw=1.0, alpha=0.8)
        ax.scatter(x, y, s=size, color=col, alpha=0.8,
                   label=f"{name}: Brier {_f(cal.get('brier'), 3)}, ECE {_f(cal.get('ece'), 3)}")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("box probability (bin mean)")
    ax.set_ylabel("share that are boxes")
    ax.set_title("Is the box probability calibrated? (marker area: components)", fontsize=9)
    ax.legend(fontsize=6.5, loc="upper left", frameon=False)
    ax.grid(alpha=0.3)
    return png(fig)


def _domain_table(ds: dict) -> str:
    runs = ds.get("runs") or {}
    if not runs:
        return f"<p class='muted'>{esc(ds.get('note') or 'Not run: python benchmarks/domain_shift.py')}</p>"
    def name(n, r):
        sd = r.get("seeds")
        return n if not sd or sd in n else f"{n} {sd}"

    head = "".join(f"<th class='num'>{esc(name(n, r))}</th>" for n, r in runs.items())

    def row(label, f):
        return (f"<tr><td>{esc(label)}</td>" + "".join(f"<td class='num'>{esc(f(r))}</td>" for r in runs.values())
                + "</tr>")

    body = "".join(row(f"F1 {k}", lambda r, k=k: _f((r.get("per_kind") or {}).get(k, {}).get("f1"), 3))
                   for k in ("wall", "box", "leg"))
    d = lambda r: r.get("dock") or {}  # noqa: E731
    body += row("dock success (5 cm, 3°)",
                lambda r: f"{d(r).get('success', '—')} / {d(r).get('scenes_with_dockable_box', '—')}")
    body += row("wrong refusals", lambda r: d(r).get("wrong_refusals", "—"))
    body += row("docks at no true box", lambda r: d(r).get("docked_at_no_true_box", "—"))
    body += row("docks at a decoy", lambda r: d(r).get("docked_at_decoy", "—"))
    loops = [r["closed_loop"] for r in runs.values() if r.get("closed_loop")]
    most = {lp.get("max_scans") for lp in loops}
    scans = f" (≤ {most.pop()} scans)" if len(most) == 1 and None not in most else ""
    body += row(f"closed loop docked{scans}",
                lambda r: f"{r['closed_loop']['docked']} / {r['closed_loop']['n']}" if r.get("closed_loop") else "—")
    body += row("box probability Brier", lambda r: _f((r.get("calibration") or {}).get("brier"), 3))
    body += row("box probability ECE", lambda r: _f((r.get("calibration") or {}).get("ece"), 3))
    return (f"<table class='grid small'><tr><th></th>{head}</tr>{body}</table>"
            f"<p class='small muted'>{esc(ds.get('source', ''))}: train = the training simulator's ranges, "
            "shifted = other sensors, sizes and layouts (benchmarks/domain_shift.py).</p>")


def _figure(fn, *args, notes):
    try:
        with np.errstate(all="ignore"):
            return fn(*args)
    except Exception as exc:  # noqa: BLE001 - one bad figure must not lose the page
        notes.append(f"a figure could not be drawn ({type(exc).__name__}: {exc})")
        return None


# --------------------------------------------------------------------------- tables


def _status_cell(d: dict) -> str:
    st = d.get("status", "?")
    cls = {"ok": "", "partial": "warn-text", "unavailable": "muted", "failed": "bad-text"}.get(st, "")
    return f"<td class='{cls}'>{esc(st)}</td>"


def _methods_table(methods: dict) -> str:
    head = ("<tr><th>method</th><th>status</th><th class='num'>scenes</th><th class='num'>faces found</th>"
            "<th class='num'>recall</th><th class='num'>precision</th><th class='num'>face F1</th>"
            "<th class='num'>yaw err. walls</th><th class='num'>yaw err. box faces</th>"
            "<th class='num'>k median [range]</th><th class='num'>s / scan (median)</th>"
            "<th class='num'>object F1 wall / box / leg</th></tr>")
    best = max((d["summary"].get("face_f1") or -1 for d in methods.values()), default=-1)
    rows = []
    for m, d in methods.items():
        s = d["summary"]
        ks = s.get("k_values") or []
        krange = f"{_f(s.get('k_median'), 0)} [{min(ks)}–{max(ks)}]" if ks else "—"
        if s.get("k_at_limit"):
            krange += f" ({s['k_at_limit']}× at {s.get('k_limit', 'K max')})"
        obj = s.get("object")
        objtxt = " / ".join(_f((obj.get(kd) or {}).get("f1")) for kd in ("wall", "box", "leg")) if obj else "—"
        found = f"{s.get('faces_found')}/{s.get('faces')}" if s.get("faces") is not None else "—"
        f1 = s.get("face_f1")
        f1cls = " class='num best'" if f1 is not None and f1 == best else " class='num'"
        rows.append(
            f"<tr><td class='nw'><span class='sw' style='background:{_colour(m)}'></span>{esc(d.get('label', m))}"
            f"</td>{_status_cell(d)}<td class='num'>{esc(s.get('n_ok', 0))}/{esc(s.get('n_cases', 0))}</td>"
            f"<td class='num'>{esc(found)}</td><td class='num'>{esc(_f(s.get('face_recall')))}</td>"
            f"<td class='num'>{esc(_f(s.get('face_precision')))}</td><td{f1cls}>{esc(_f(f1))}</td>"
            f"<td class='num'>{esc(_f(s.get('yaw_error_wall_median_deg'), 2, '°'))}</td>"
            f"<td class='num'>{esc(_f(s.get('yaw_error_box_median_deg'), 2, '°'))}</td>"
            f"<td class='num'>{esc(krange)}</td><td class='num'>{esc(_f(s.get('seconds_median'), 2))}</td>"
            f"<td class='num'>{esc(objtxt)}</td></tr>")
    reasons = [(m, d) for m, d in methods.items() if d.get("reason")]
    extra = ""
    if reasons:
        extra = "<ul class='small'>" + "".join(
            f"<li><b>{esc(_short(m))}</b> ({esc(d['status'])}): {esc(d['reason'])}</li>" for m, d in reasons) + "</ul>"
    return f"<table class='grid'>{head}{''.join(rows)}</table>{extra}"


def _extra_median(doc: dict, d: dict, key: str):
    m = next((k for k, v in (doc.get("methods") or {}).items() if v is d), None)
    v = [c.get("extra", {}).get(key) for c in doc.get("cases", []) if c.get("method") == m and c.get("status") == "ok"]
    v = [x for x in v if _num(x) is not None]
    return float(np.median(v)) if v else None


def _em_mcmc_table(methods: dict, doc: dict) -> str:
    if "em" not in methods:
        return ""
    cols = [m for m in ("em", "rjmcmc") if m in methods]
    rows = [("status", lambda d, s: d["status"]),
            ("face F1 (pooled)", lambda d, s: _f(s.get("face_f1"))),
            ("face F1 (mean per scene)", lambda d, s: _f(s.get("face_f1_per_scene_mean"))),
            ("object F1 (all)", lambda d, s: _f(((s.get("object") or {}).get("all") or {}).get("f1"))),
            ("k median", lambda d, s: _f(s.get("k_median"), 0)),
            ("k mean", lambda d, s: _f(np.mean(s["k_values"]) if s.get("k_values") else None, 1)),
            ("s / scan median", lambda d, s: _f(s.get("seconds_median"))),
            ("… of which EM (select_k), median", lambda d, s: _f(_extra_median(doc, d, "em_seconds"))),
            ("… of which RJMCMC sampling, median", lambda d, s: _f(_extra_median(doc, d, "rjmcmc_seconds"))),
            ("s / scan mean", lambda d, s: _f(s.get("seconds_mean")))]
    rj = [c for c in doc.get("cases", []) if c["method"] == "rjmcmc" and c.get("status") == "ok"]
    body = ""
    for lab, fn in rows:
        body += f"<tr><th>{esc(lab)}</th>" + "".join(
            f"<td class='num'>{esc(fn(methods[m], methods[m]['summary']))}</td>" for m in cols) + "</tr>"
    if rj:
        rh = [c["extra"].get("rhat_k") for c in rj if c.get("extra", {}).get("rhat_k") is not None]
        km = [c["extra"].get("k_mean") for c in rj if c.get("extra", {}).get("k_mean") is not None]
        body += (f"<tr><th>RJMCMC posterior mean k (median over scenes)</th><td class='num'>—</td>"
                 f"<td class='num'>{esc(_f(np.median(km) if km else None, 1))}</td></tr>"
                 f"<tr><th>RJMCMC R̂(k) (median over scenes)</th><td class='num'>—</td>"
                 f"<td class='num'>{esc(_f(np.median(rh) if rh else None, 2))}</td></tr>")
    st = doc.get("settings", {})
    return ("<table class='grid'><tr><th></th>" + "".join(f"<th class='num'>{esc(_short(m))}</th>" for m in cols)
            + f"</tr>{body}</table><p class='muted small'>RJMCMC: {esc(st.get('rj_chains'))} chains × "
            f"{esc(st.get('rj_sweeps'))} sweeps per scan (a quarter burn-in), started from the EM fits; "
            "its time includes the EM run it starts from. Times per scan are the whole of fit_scan (fit, "
            "classifier, objects, dock plan).</p>")


def _loop_html(cl: dict) -> str:
    if not cl or not cl.get("n"):
        return "<p class='muted'>Closed loop not run.</p>"
    rate = cl.get("rate")
    head = (f"<p class='big'>{esc(cl.get('docked', 0))} / {esc(cl.get('with_target', 0))} docked"
            f" <span class='muted'>({esc(_f(100 * rate, 0) + ' %' if rate is not None else '—')})</span></p>")
    sub = (f"<p class='small muted'>{esc(cl['n'])} loops (EM, scenes {esc(cl['runs'][0]['scene'])}…): "
           f"{esc(cl.get('no_target', 0))} without a box to dock at, {esc(cl.get('failed', 0))} failed. "
           "Success: within 5 cm and 3° of the true goal.</p>")
    rows = "".join(
        f"<tr><td>{esc(r['scene'])}</td><td>{esc(r['status'])}</td>"
        f"<td>{esc('yes' if r.get('docked') else 'no' if r.get('has_target') else 'no box')}</td>"
        f"<td class='num'>{esc(r.get('scans'))}</td>"
        f"<td class='num'>"
        f"{esc(_f(None if r.get('final_distance_error') is None else 100 * r['final_distance_error'], 1))}</td>"
        f"<td class='num'>"
        f"{esc(_f(None if r.get('final_heading_error') is None else math.degrees(r['final_heading_error']), 1))}"
        "</td></tr>"
        for r in cl.get("runs", []))
    fails = "".join(f"<li>scene {esc(f['scene'])}: {esc(f['reason'])}</li>" for f in cl.get("failures", []))
    return (head + sub + "<table class='grid small'><tr><th>scene</th><th>run</th><th>docked</th>"
            "<th class='num'>scans</th><th class='num'>final error cm</th><th class='num'>final error °</th></tr>"
            + rows + "</table>" + (f"<ul class='small bad-text'>{fails}</ul>" if fails else ""))


def _rg_table(rg: dict) -> str:
    if not rg.get("rows"):
        return (f"<p class='muted'>R&amp;G reproduction: {esc(rg.get('status', 'not run'))} "
                f"{esc(rg.get('reason') or '')}</p>")
    rows = "".join(
        f"<tr><td class='num'>{r['k']}</td><td class='num'>{esc(_f(r['p'], 3))}</td>"
        f"<td class='num'>{esc(_f(r['mcse_ess'], 4))}</td><td class='num'>{esc(_f(r['mcse_chains'], 4))}</td>"
        f"<td class='num'>{esc(_f(r.get('table1'), 3))}</td>"
        f"<td class='num'>{esc(_f(None if r.get('table1') is None else r['p'] - r['table1'], 3))}</td></tr>"
        for r in rg["rows"] if r["k"] <= 15)
    return (f"<p class='small'>{esc(rg['chains'])} chains × {esc(rg['sweeps'])} sweeps ({esc(rg['burn'])} burn-in), "
            f"TV distance to Table 1 = <b>{esc(_f(rg['tv_to_table1'], 3))}</b>, largest |Δp| = "
            f"{esc(_f(rg['max_abs_diff'], 3))} ({esc(_f(rg.get('max_diff_in_mcse'), 1))} MC s.e.), "
            f"R̂(k) = {esc(_f(rg.get('rhat_k'), 3))}, ESS(k) = {esc(_f(rg.get('ess_k'), 0))}.</p>"
            "<table class='grid small'><tr><th class='num'>k</th><th class='num'>p(k) ours</th>"
            "<th class='num'>MC s.e. (ESS)</th><th class='num'>MC s.e. (chains)</th>"
            "<th class='num'>R&amp;G Table 1</th><th class='num'>difference</th></tr>" + rows + "</table>"
            "<p class='muted small'>MC s.e. (ESS): √(p(1−p)/ESS) of the indicator of k; (chains): the "
            "spread of the per-chain p(k) / √chains. Table 1 is itself a Monte Carlo estimate.</p>")


def _em_speed_table(es: dict) -> str:
    rows = es.get("rows") or []
    if not rows:
        return f"<p class='muted'>EM speed table: {esc(es.get('status', 'absent'))} {esc(es.get('reason') or '')}</p>"
    body = "".join(
        f"<tr><td class='num'>{esc(r.get('N'))}</td><td class='num'>{esc(r.get('K'))}</td>"
        f"<td class='num'>{esc(r.get('threads'))}</td><td class='num'>{esc(_f(r.get('ours_ms'), 3))}</td>"
        f"<td class='num'>{esc(_f(r.get('sklearn_ms'), 2))}</td><td class='num'>{esc(_f(r.get('ratio'), 1))}×</td></tr>"
        for r in rows)
    cold = es.get("compile_seconds_cold")
    return ("<table class='grid small'><tr><th class='num'>N</th><th class='num'>K</th><th class='num'>threads</th>"
            "<th class='num'>ours ms/iter</th><th class='num'>sklearn ms/iter</th><th class='num'>speed-up</th></tr>"
            + body + "</table>"
            f"<p class='muted small'>Source: {esc(es.get('source', '—'))}; first-call compile "
            f"{esc(_f(cold, 1))} s. Per EM iteration, same data and K, fixed iteration count.</p>")


def _sps_table(sps: dict) -> str:
    rows = []
    if sps.get("rj1d"):
        r = sps["rj1d"]
        rows.append(("rj1d (R&G univariate), galaxy n = " + str(r.get("n")), _f(r.get("sweeps_per_s"), 0),
                     r.get("source", "")))
    for r in (sps.get("rj1d_reports") or {}).get("rows", []):
        rows.append((f"rj1d, {r.get('data')} n = {r.get('n')}", _f(r.get("sweeps_per_s"), 0),
                     f"reports/rj1d_speed.json ({_f(r.get('speed_vs_nmix'), 2)}× Nmix)"))
    p3 = sps.get("plane3d")
    if p3:
        if p3.get("status") == "ok":
            rows.append((f"plane RJMCMC, scene {p3['scene']} N = {p3['n_points']}, EM k = {p3['em_k']}",
                         _f(p3.get("sweeps_per_s"), 1),
                         f"{p3['sweeps']} sweeps, one chain from the EM fit, best of {p3.get('repeats', 1)}"))
        else:
            rows.append(("plane RJMCMC", "—", f"{p3.get('status')}: {p3.get('reason')}"))
    if not rows:
        return "<p class='muted'>No sampler timings.</p>"
    return ("<table class='grid small'><tr><th>sampler</th><th class='num'>sweeps / s</th><th>how</th></tr>"
            + "".join(f"<tr><td>{esc(a)}</td><td class='num'>{esc(b)}</td><td class='small'>{esc(c)}</td></tr>"
                      for a, b, c in rows) + "</table>")


def _settings_table(doc: dict) -> str:
    st = dict(doc.get("settings") or {})
    st["executor"] = doc.get("executor")
    st["wall seconds"] = _f(doc.get("wall_seconds"), 0)
    m = doc.get("machine") or {}
    for k in ("python", "numpy", "numba", "sklearn", "pyransac3d", "distributed", "cpus", "load_average_at_start"):
        if k in m:
            st[k] = m[k]
    return "<table class='kv settings'>" + "".join(
        f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in st.items()) + "</table>"


def _headline(methods: dict) -> tuple[str, str]:
    scored = [(d["summary"].get("face_f1"), m) for m, d in methods.items() if d["summary"].get("face_f1") is not None]
    if not scored:
        return "No method produced results", "bad"
    f1, best = max(scored)
    timed = [(d["summary"].get("seconds_median"), m) for m, d in methods.items()
             if d["summary"].get("seconds_median") is not None]
    t, fast = min(timed)
    obj = [(((d["summary"].get("object") or {}).get("all") or {}).get("f1"), m) for m, d in methods.items()]
    obj = [(v, m) for v, m in obj if v is not None]
    s = f"Best at finding the planes: {_short(best)} (face F1 {f1:.2f})"
    if obj:
        v, m = max(obj)
        s += f"; objects: {_short(m)} (F1 {v:.2f})"
    s += f"; fastest: {_short(fast)} ({t:.2f} s per scan)"
    return s, "good"


CSS = """
*{box-sizing:border-box}
body{margin:0;font:13px/1.4 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
 color:#1b1d21;background:#f3f4f6}
header{padding:10px 18px 8px;background:#fff;border-bottom:1px solid #d9dce1}
header h1{margin:0;font-size:19px;font-weight:650}
header .title{font-size:12px;color:#5b616b;margin-bottom:2px}
header .sub{color:#444a53;margin-top:3px}
h1.good{color:#11603a} h1.bad{color:#a3122a}
main{padding:10px 14px;display:grid;gap:10px}
.row{display:grid;grid-template-columns:minmax(0,1fr) minmax(0,1fr);gap:10px}
.card{background:#fff;border:1px solid #d9dce1;border-radius:8px;padding:8px 10px;min-width:0;overflow-x:auto}
.card img{width:100%;height:auto;display:block;max-width:900px}
h2{font-size:14px;margin:2px 0 6px}
table{border-collapse:collapse;width:100%}
td,th{padding:2px 6px;text-align:left;vertical-align:middle}
table.grid tr:nth-child(even) td{background:#f6f7f9}
table.grid th{border-bottom:1px solid #cfd3d9;font-weight:600;font-size:12px}
table.kv th{font-weight:600;color:#444a53;width:38%;font-size:12px}
table.settings td{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:11.5px;word-break:break-all}
.num{text-align:right;font-variant-numeric:tabular-nums}
.best{font-weight:700;color:#11603a}
.nw{white-space:nowrap}
.sw{display:inline-block;width:10px;height:10px;border-radius:2px;margin-right:5px;vertical-align:-1px}
.muted{color:#6b717b} .small{font-size:11.5px} .big{font-size:20px;margin:4px 0}
.bad-text{color:#a3122a;font-weight:600} .warn-text{color:#8a5a00;font-weight:600}
.notes li{margin:2px 0}
footer{padding:4px 18px 12px;color:#8a9099;font-size:11px}
@media (max-width:1000px){.row{grid-template-columns:minmax(0,1fr)}}
"""


def build_benchmarks_page(doc: dict, out_path) -> Path:
    """Write the benchmark page for a ``benchmarks/suite.py`` JSON document.

    Parameters
    ----------
    doc : dict
        The suite's output (schema ``bayesdock.bench.suite/1``).
    out_path : str or os.PathLike
        Where to write the page (atomically; parent folders are made).

    Returns
    -------
    pathlib.Path
    """
    if not isinstance(doc, dict):
        raise TypeError("doc must be the suite's JSON dict")
    out = Path(out_path)
    notes = list(doc.get("notes") or [])
    methods = doc.get("methods") or {}
    f1png = _figure(_fig_f1, methods, notes=notes)
    tpng = _figure(_fig_time, methods, notes=notes)
    empng = _figure(_fig_em_mcmc, doc, notes=notes)
    rg = doc.get("rg1997") or {}
    rgpng = _figure(_fig_rg, rg, notes=notes)
    ds = doc.get("domain_shift") or {}
    relpng = _figure(_fig_reliability, ds, notes=notes)
    headline, hcls = _headline(methods)
    st = doc.get("settings") or {}
    sub = (f"{st.get('scenes', '?')} random simulated scenes (seeds {st.get('seed_base', '?')}…), "
           f"{'quick settings, ' if doc.get('quick') else ''}K ≤ {st.get('k_max', '?')}, "
           f"created {doc.get('created', '—')}, {doc.get('executor', '')}")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{CSP}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>bayesdock benchmarks — {esc(headline)}</title>
<style>{CSS}</style></head>
<body>
<header><div class="title">bayesdock benchmarks: EM, RJMCMC and peer methods on the same scans</div>
<h1 class="{hcls}">{esc(headline)}</h1>
<div class="sub">{esc(sub)}</div></header>
<main>
<section class="card"><h2>Which method finds the objects best</h2>{_methods_table(methods)}</section>
<div class="row">
 <section class="card">{img_tag(f1png, "recall, precision and F1 per method")}</section>
 <section class="card">{img_tag(tpng, "time per scan per method")}</section>
</div>
<div class="row">
 <section class="card"><h2>EM versus RJMCMC</h2>{img_tag(empng, "k distribution and per-scene F1, EM vs RJMCMC")}
 {_em_mcmc_table(methods, doc)}</section>
 <section class="card"><h2>Closed-loop docking (ours, EM)</h2>{_loop_html(doc.get("closed_loop") or {})}</section>
</div>
<div class="row">
 <section class="card"><h2>Does rj1d reproduce Richardson &amp; Green (1997)?</h2>
 {img_tag(rgpng, "p(k) of the galaxy data against R&G Table 1")}{_rg_table(rg)}</section>
 <section class="card"><h2>EM speed against scikit-learn</h2>{_em_speed_table(doc.get("em_speed") or {})}
 <h2>Sampler sweeps per second</h2>{_sps_table(doc.get("sweeps_per_second") or {})}</section>
</div>
<div class="row">
 <section class="card"><h2>Recognition and docking under domain shift</h2>{_domain_table(ds)}</section>
 <section class="card">{img_tag(relpng, "reliability diagram of the box probability")}</section>
</div>
<div class="row">
 <section class="card notes"><h2>How to read this page</h2><ul>{"".join(f"<li>{esc(n)}</li>" for n in notes)}</ul>
 </section>
 <section class="card"><h2>Settings</h2>{_settings_table(doc)}</section>
</div>
</main>
<footer>bayesdock benchmark page · self-contained (no scripts, no network) · \
schema {esc(doc.get("schema", "—"))}</footer>
</body></html>
"""
    atomic_write_text(out, page)
    return out
