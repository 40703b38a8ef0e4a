"""One self-contained HTML page for a bayesdock result.

:func:`build_report` is the only public function.  The page has no JavaScript,
fetches nothing (images are base64 ``data:`` URIs, CSS is inline, and a
Content-Security-Policy forbids anything else) and every string taken from the
result, the title or the file system is escaped with :func:`html.escape`.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from bayesdock import traces
from bayesdock.errors import InputError
from bayesdock.files import atomic_write_text
from reports import _plots
from reports._model import (
    CLASSES,
    KNOWN_DIAGNOSTICS,
    MAX_COORD,
    Model,
    command_path,
    normalise,
    num,
)

__all__ = ["build_report", "esc", "img_tag", "CSP"]

MAX_PLOT_POINTS = 50_000

#: the page may show inline CSS and data: images, nothing else (no scripts, no fetches)
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"


def esc(x) -> str:
    """Escape anything for HTML text or a quoted attribute."""
    return html.escape(str(x), quote=True)


def _deg(x: float | None, signed: bool = False) -> str:
    if x is None:
        return "—"
    v = math.degrees(x)
    s = f"{v:+.0f}°" if signed else f"{v:.0f}°"
    return s.replace("-", "−")


def _fmt(x, digits: int = 2) -> str:
    v = num(x)
    if v is None:
        return "—"
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 10 ** (-digits)):
        return f"{v:.{max(digits, 1)}e}".replace("-", "−")
    return f"{v:.{digits}f}".replace("-", "−")


def img_tag(data: bytes | None, alt: str, cls: str = "") -> str:
    """An ``<img>`` with the PNG ``data`` inline (a note where there is nothing to draw)."""
    if data is None:
        return f'<p class="muted">{esc(alt)}: nothing to draw.</p>'
    b64 = base64.b64encode(data).decode("ascii")
    return f'<img class="{esc(cls)}" alt="{esc(alt)}" src="data:image/png;base64,{b64}">'


# --------------------------------------------------------------------------- inputs


def _points(points) -> tuple[np.ndarray | None, np.ndarray | None, list[str]]:
    """Validate the scan; return (finite points, mask of kept rows, notes)."""
    if points is None:
        return None, None, []
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"points must be a numeric (N, 3) array ({exc})") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), not {p.shape}")
    with np.errstate(invalid="ignore"):
        keep = np.all(np.isfinite(p) & (np.abs(p) <= MAX_COORD), axis=1)
    notes = []
    if not keep.all():
        notes.append(
            f"{int((~keep).sum())} scan point(s) with non-finite or absurd (> {MAX_COORD:g} m) "
            "coordinates not drawn"
        )
    return p[keep], keep, notes


def _labels(raw, n_rows: int, keep: np.ndarray | None, n_comp: int, notes: list[str]):
    """Most probable component per kept point, or ``None``."""
    if raw is None or keep is None:
        return None
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        notes.append("point_labels is not numeric; points drawn grey")
        return None
    if arr.ndim == 2:  # responsibilities (N, K) or (N, K + 1), junk last
        if arr.shape[0] != n_rows or arr.shape[1] < 1:
            notes.append("responsibilities do not match the scan; points drawn grey")
            return None
        arr = np.where(np.all(np.isfinite(arr), axis=1), np.argmax(np.nan_to_num(arr), axis=1), -1)
    if arr.ndim != 1 or arr.shape[0] != n_rows:
        notes.append(
            f"point_labels has {arr.shape[0] if arr.ndim else 0} entries for {n_rows} points; "
            "points drawn grey"
        )
        return None
    arr = np.where(np.isfinite(arr), arr, -1).astype(np.int64)
    arr[(arr < 0) | (arr >= n_comp)] = -1
    return arr[keep]


def _trace_from_diagnostics(diag: dict, notes: list[str]) -> dict[str, list[np.ndarray]]:
    out: dict[str, list[np.ndarray]] = {}
    for key, name in (("k_trace", "k"), ("loglik_trace", "log_likelihood")):
        raw = diag.get(key)
        if raw is None:
            continue
        chains = []
        ok = isinstance(raw, list)
        for ch in raw if ok else []:
            try:
                x = np.asarray(ch, dtype=float)
            except (TypeError, ValueError):
                ok = False
                break
            if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)):
                ok = False
                break
            chains.append(x)
        if ok and chains:
            out[name] = chains
        else:
            notes.append(f"diagnostics.{key} is not a list of per-chain numeric lists; not drawn")
    return out


# --------------------------------------------------------------------------- page parts


def _verdict(m: Model) -> tuple[str, str]:
    """Return (headline, css class)."""
    d = m.dock
    if not d.present:
        return "No dock plan in this result", "bad"
    if not d.found:
        reason = d.reason or "the fit found no object to dock at"
        return f"No dock target: {reason}", "bad"
    kind = m.objects[d.object].kind if d.object is not None else "target"
    kind = kind[:1].upper() + kind[1:]
    p = f" with p = {d.probability:.2f}" if d.probability is not None else ""
    c = d.command
    if None in c.values():
        return f"{kind} found{p} — no complete move command", "warn"
    return (
        f"{kind} found{p} — turn {_deg(c['turn'])}, drive {_fmt(c['forward'])} m, "
        f"turn {_deg(c['final_turn'])}",
        "good",
    )


def _subline(m: Model, n_drawn: int | None) -> str:
    diag = m.diagnostics
    bits = []
    if m.method:
        bits.append(m.method.upper())
    ch, sw = num(diag.get("chains")), num(diag.get("sweeps"))
    if ch is not None and sw is not None:
        bits.append(f"{ch:.0f} chains × {sw:.0f} sweeps")
    if m.k_map is not None:
        pk = dict(m.k_posterior).get(int(m.k_map))
        bits.append(f"k̂ = {m.k_map:.0f}" + (f" (p = {pk:.2f})" if pk is not None else ""))
    if m.n_points is not None:
        bits.append(f"N = {m.n_points:.0f} points")
    elif n_drawn is not None:
        bits.append(f"N = {n_drawn} points")
    s = num(diag.get("seconds"))
    if s is not None:
        bits.append(f"fit {s:.2f} s")
    rh = num(diag.get("rhat_k"))
    if rh is not None:
        bits.append(f"R̂(k) = {rh:.3f}")
    return " · ".join(esc(b) for b in bits)


def _plan_card(m: Model) -> str:
    d = m.dock
    rows = []
    if d.found:
        if d.object is not None:
            o = m.objects[d.object]
            rows.append(("target", f"{o.kind} (object {o.index})"))
        if d.probability is not None:
            rows.append(("probability", f"{d.probability:.3f}"))
        g, sd = d.goal, d.goal_sd

        def pm(v, s, unit, ang=False):
            if v is None:
                return "—"
            val = _deg(v) if ang else f"{_fmt(v)} {unit}"
            if s is None:
                return val
            return val + " ± " + (_deg(s) if ang else f"{_fmt(s)} {unit}")

        rows.append(("goal x", pm(g["x"], sd["x"], "m")))
        rows.append(("goal y", pm(g["y"], sd["y"], "m")))
        rows.append(("goal heading ψ", pm(g["yaw"], sd["yaw"], "", ang=True)))
        body = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in rows)
        c = d.command
        steps = ""
        if None not in c.values():

            def side(t):
                return "left" if t > 0 else "right" if t < 0 else ""

            steps = (
                "<ol class='steps'>"
                f"<li>turn <b>{esc(_deg(c['turn']))}</b> <span class='muted'>"
                f"{esc(side(c['turn']))}</span></li>"
                f"<li>drive <b>{esc(_fmt(c['forward']))} m</b></li>"
                f"<li>turn <b>{esc(_deg(c['final_turn']))}</b> <span class='muted'>"
                f"{esc(side(c['final_turn']))}</span></li></ol>"
                "<p class='muted small'>from the origin heading +y; counter-clockwise positive</p>"
            )
            path = command_path(c)
            if path is not None and g["x"] is not None and g["y"] is not None:
                (x1, y1) = path[2]
                gap = math.hypot(x1 - g["x"], y1 - g["y"])
                if gap > 0.05:
                    m.notes.append(
                        f"the move command ends at ({x1:.2f}, {y1:.2f}) m, {gap:.2f} m from "
                        f"the goal ({g['x']:.2f}, {g['y']:.2f}) m"
                    )
        return f"<h2>Docking plan</h2>{steps}<table class='kv'>{body}</table>"
    reason = d.reason or ("no dock section in the result" if not d.present else "none given")
    return (
        "<h2>Docking plan</h2><p class='bad-text'>No dock target.</p>"
        f"<p class='small'>Reason: {esc(reason)}</p>"
    )


def _objects_table(m: Model) -> str:
    if not m.objects:
        return "<h2>Objects</h2><p class='muted'>No objects interpreted.</p>"
    rows = []
    for o in m.objects:
        col = _plots.class_colour(o.kind)
        star = " ★" if m.dock.found and m.dock.object == o.index else ""
        c = o.center
        ctr = "—" if c is None else f"{_fmt(c[0])}, {_fmt(c[1])}, {_fmt(c[2])}"
        comps = ", ".join(str(j) for j in o.components) or "—"
        rows.append(
            f"<tr><td>{o.index}</td><td class='nw'><span class='sw' style='background:{col}'>"
            "</span>"
            f"{esc(o.kind)}{esc(star)}</td><td>{esc(_fmt(o.probability))}</td>"
            f"<td class='nw'>{esc(ctr)}</td>"
            f"<td>{esc(_deg(o.yaw))}</td><td>{esc(comps)}</td></tr>"
        )
    return (
        "<h2>Objects</h2><table class='grid objs'><tr><th>#</th><th>kind</th><th>p</th>"
        "<th>center x, y, z (m)</th><th>yaw</th><th>comp.</th></tr>" + "".join(rows) + "</table>"
    )


def _prob_bar(probs: dict[str, float]) -> str:
    segs = []
    keys = list(CLASSES) + sorted(k for k in probs if k not in CLASSES)
    for k in keys:
        p = probs.get(k)
        if p is None or p <= 0:
            continue
        col = _plots.class_colour(k)
        segs.append(
            f"<span class='seg' style='width:{100 * p:.1f}%;background:{col}' "
            f"title='{esc(k)} {p:.3f}'></span>"
        )
    cells = "".join(
        f"<td class='num'>{esc(_fmt(probs.get(k)))}</td>" for k in CLASSES
    )
    return f"<td class='barcell'><div class='pbar'>{''.join(segs)}</div></td>{cells}"


def _components_table(m: Model) -> str:
    if not m.components:
        return "<h2>Components</h2><p class='muted'>No components.</p>"
    cc = _plots.component_colours(m)
    patches = _plots.is_patch(m)
    rows = []
    for comp, col in zip(m.components, cc):
        hexcol = "#%02x%02x%02x" % tuple(int(round(255 * v)) for v in col)
        mean = "—" if comp.mean is None else ", ".join(_fmt(v) for v in comp.mean)
        sa = "—" if comp.a is None or comp.a < 0 else _fmt(math.sqrt(comp.a))
        sb = "—" if comp.b is None or comp.b < 0 else _fmt(math.sqrt(comp.b))
        if patches and comp.extent is not None:  # a patch: its length and height
            sa = _fmt(comp.extent[0][1] - comp.extent[0][0])
            sb = _fmt(comp.extent[1][1] - comp.extent[1][0])
        tv = None if comp.a is None or comp.a < 0 else comp.thickness(m.gamma)
        st = "—" if tv is None or tv < 0 else _fmt(math.sqrt(tv))
        rows.append(
            f"<tr><td>{comp.index}</td><td><span class='sw' style='background:{hexcol}'></span>"
            f"{esc(comp.label)}</td><td class='num'>{esc(_fmt(comp.weight, 3))}</td>"
            f"<td>{esc(mean)}</td><td class='num'>{esc(_deg(comp.yaw))}</td>"
            f"<td class='num'>{esc(sa)}</td><td class='num'>{esc(st)}</td><td class='num'>{esc(sb)}</td>"
            f"{_prob_bar(comp.label_probs)}</tr>"
        )
    if m.junk_weight is not None:
        rows.append(
            f"<tr class='muted'><td></td><td><span class='sw' style='background:"
            f"{_plots.JUNK_COLOUR}'></span>junk</td><td class='num'>"
            f"{esc(_fmt(m.junk_weight, 3))}</td><td colspan='9'>broad outlier component "
            "(not counted in k)</td></tr>"
        )
    head = "".join(
        f"<th class='num'><span class='sw' style='background:{_plots.class_colour(c)}'></span>"
        f"{esc(c)}</th>"
        for c in CLASSES
    )
    if patches:
        sizes = "<th class='num'>length</th><th class='num'>√t</th><th class='num'>height</th>"
        caption = ("Each component is a flat rectangular patch (a surface): its length and height "
                   "(m), yaw, and √t the spread of returns across it; top view draws it as a "
                   "segment, side view as a rectangle.")
    else:
        sizes = "<th class='num'>√a</th><th class='num'>√t</th><th class='num'>√b</th>"
        caption = (f"Σ = R(θ) diag(a, t, b) R(θ)ᵀ: t is the component's own (free thickness) "
                   f"or γa with γ = {esc(_fmt(m.gamma, 3))} (the paper's family); "
                   "ellipses drawn at probability 0.5 (Mahalanobis radius √(2 ln 2)).")
    return (
        "<h2>Components and class probabilities</h2><table class='grid comps'>"
        "<tr><th>#</th><th>label</th><th class='num'>weight</th><th>mean x, y, z (m)</th>"
        f"<th class='num'>yaw</th>{sizes}"
        f"<th>p(class)</th>{head}</tr>" + "".join(rows) + "</table>"
        f"<p class='muted small'>{caption}</p>"
    )


def _diag_table(m: Model, arrays: dict[str, list[np.ndarray]]) -> str:
    diag = m.diagnostics
    rows = []

    def rcls(r):
        if r is None:
            return ""
        return " class='bad-text'" if r > 1.1 else " class='warn-text'" if r > 1.01 else ""

    rh, es = num(diag.get("rhat_k")), num(diag.get("ess_k"))
    rows.append(
        "<tr><td>k (reported by the fit)</td><td class='num'>—</td><td class='num'>—</td>"
        f"<td class='num'{rcls(rh)}>{esc(_fmt(rh, 3))}</td><td class='num'>{esc(_fmt(es, 0))}</td>"
        "<td class='num'>—</td><td class='num'>—</td></tr>"
    )
    for name, chains in arrays.items():
        n = min(len(x) for x in chains)
        a = np.stack([x[:n] for x in chains])
        r = traces.report_rhat(a)
        eb, et = traces.report_ess(a, "bulk"), traces.report_ess(a, "tail")
        with np.errstate(all="ignore"):
            mean, sd = float(a.mean()), float(a.std())
        rows.append(
            f"<tr><td>{esc(name)}</td><td class='num'>{esc(_fmt(mean))}</td>"
            f"<td class='num'>{esc(_fmt(sd))}</td>"
            f"<td class='num'{rcls(r)}>{esc(_fmt(r, 3))}</td><td class='num'>{esc(_fmt(eb, 0))}</td>"
            f"<td class='num'>{esc(_fmt(et, 0))}</td><td class='num'>{a.shape[0]} × {a.shape[1]}"
            "</td></tr>"
        )
    note = ""
    cw = diag.get("chain_weighting")
    wts = diag.get("chain_weights")
    if isinstance(cw, dict) and str(cw.get("method", "")).startswith("stacking") and isinstance(wts, list):
        ws = ", ".join(_fmt(num(w), 3) for w in wts)
        note = (
            "<p class='small'>The chains explore different modes (" + esc(str(cw.get("why", ""))) + "): p(k), "
            "the model set and the class and goal averages weight them by stacking their leave-one-out "
            "predictive densities (docs/rjmcmc_plane.md §13), chain weights " + esc(ws) + ". That is a "
            "predictive combination of the modes found, not the exact posterior."
            + _pareto_note(cw) + "</p>"
        )
    if m.method == "em" or (rh is None and not arrays):
        note = (
            "<p class='muted small'>EM gives a single MAP fit: no posterior over k beyond a "
            "point mass, no R̂ or ESS.</p>"
        )
    return (
        "<table class='grid'><tr><th>quantity</th><th class='num'>mean</th>"
        "<th class='num'>sd</th><th class='num'>R̂</th><th class='num'>ESS bulk</th>"
        "<th class='num'>ESS tail</th><th class='num'>chains × draws</th></tr>"
        + "".join(rows) + "</table>" + note
    )



def _pareto_note(cw: dict) -> str:
    """The sentence on the chains' PSIS k-hat (points whose LOO estimate is unreliable), or ''."""
    bad, thr = cw.get("pareto_k_bad"), num(cw.get("pareto_k_threshold"))
    if not isinstance(bad, list) or thr is None or not any(isinstance(b, int) and b > 0 for b in bad):
        return ""
    return (" The leave-one-out estimates of " + esc(", ".join(str(b) for b in bad)) + " points (per chain) have "
            "Pareto k̂ above " + esc(_fmt(thr, 2)) + ": those are unreliable, and so may the weights be.")

def _short(v, limit: int = 90) -> str:
    try:
        s = json.dumps(v, ensure_ascii=False, default=str, allow_nan=True)
    except (TypeError, ValueError):
        s = str(v)
    if isinstance(v, str):
        s = v
    return s if len(s) <= limit else s[: limit - 1] + "…"


def _kv_bars(d: dict, unit: str, title: str, as_percent: bool = False) -> str:
    items = [(str(k), num(v)) for k, v in d.items()]
    if not items:
        return ""
    top = max((v for _, v in items if v is not None and v > 0), default=1.0)
    rows = []
    for k, v in items:
        if as_percent:
            width, txt = (0.0 if v is None else 100 * min(max(v, 0), 1)), (
                "—" if v is None else f"{100 * v:.1f} %"
            )
        else:
            width = 0.0 if v is None or v < 0 else 100 * v / top
            txt = "—" if v is None else f"{_fmt(v, 3)}{unit}"
        rows.append(
            f"<tr><th>{esc(k)}</th><td class='barcell'><div class='hbar'><span "
            f"style='width:{width:.1f}%'></span></div></td><td class='num'>{esc(txt)}</td></tr>"
        )
    return f"<h3>{esc(title)}</h3><table class='kv'>{''.join(rows)}</table>"


def _settings(m: Model, extra: dict) -> str:
    diag = m.diagnostics
    parts = []
    timings = diag.get("timings")
    if isinstance(timings, dict):
        parts.append(_kv_bars(timings, " s", "Timings"))
    acc = diag.get("per_move_acceptance")
    if isinstance(acc, dict):
        parts.append(_kv_bars(acc, "", "Acceptance per move", as_percent=True))
    rows = [("method", m.method or "—"), ("schema", m.schema or "—")]
    rows += [(k, _short(diag.get(k))) for k in ("seconds", "chains", "sweeps", "gamma")
             if k in diag]
    rows += [(str(k), _short(v)) for k, v in sorted(diag.items(), key=lambda kv: str(kv[0]))
             if k not in KNOWN_DIAGNOSTICS]
    rows += list(extra.items())
    body = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in rows)
    parts.append(f"<h3>Settings</h3><table class='kv settings'>{body}</table>")
    return "".join(parts)


CSS = """
*{box-sizing:border-box}
body{margin:0;font:13px/1.35 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
 color:#1b1d21;background:#f3f4f6}
header{padding:10px 18px 8px;background:#fff;border-bottom:1px solid #d9dce1}
header h1{margin:0;font-size:22px;font-weight:650}
header .title{font-size:12px;color:#5b616b;margin-bottom:2px}
header .sub{color:#444a53;margin-top:3px}
h1.good{color:#11603a} h1.warn{color:#8a5a00} h1.bad{color:#a3122a}
main{padding:10px 14px;display:grid;gap:10px}
.row1{display:grid;grid-template-columns:minmax(0,1.18fr) minmax(0,1fr) minmax(0,0.78fr);gap:10px}
.row2{display:grid;grid-template-columns:minmax(0,1.35fr) minmax(0,1fr);gap:10px}
.card{background:#fff;border:1px solid #d9dce1;border-radius:8px;padding:8px 10px;min-width:0}
.card img{width:100%;height:auto;display:block}
.stack{display:grid;gap:10px;align-content:start}
h2{font-size:14px;margin:2px 0 6px}
h3{font-size:12.5px;margin:10px 0 4px}
table{border-collapse:collapse;width:100%}
td,th{padding:2px 6px;text-align:left;vertical-align:middle}
table.grid tr:nth-child(even) td{background:#f6f7f9}
table.grid th{border-bottom:1px solid #cfd3d9;font-weight:600;font-size:12px}
table.kv th{font-weight:600;color:#444a53;width:38%;font-size:12px}
table.settings td{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:11.5px;
 word-break:break-all}
.nw{white-space:nowrap}
table.objs td,table.objs th{padding:2px 3px;font-size:11.5px}
.card{overflow-x:auto}
.num{text-align:right;font-variant-numeric:tabular-nums}
.sw{display:inline-block;width:10px;height:10px;border-radius:2px;margin-right:5px;
 vertical-align:-1px}
.pbar{display:flex;height:12px;width:100%;min-width:90px;background:#eceef1;border-radius:3px;
 overflow:hidden}
.pbar .seg{display:block;height:100%}
.hbar{height:9px;background:#eceef1;border-radius:3px;overflow:hidden;min-width:60px}
.hbar span{display:block;height:100%;background:#6b8fd6}
.barcell{width:30%}
.steps{margin:0 0 6px;padding-left:22px;font-size:15px}
.steps li{margin:2px 0}
.muted{color:#6b717b} .small{font-size:11.5px}
.bad-text{color:#a3122a;font-weight:600} .warn-text{color:#8a5a00;font-weight:600}
.notes{background:#fff8e6;border-color:#f0d48a}
.notes li{margin:2px 0}
footer{padding:4px 18px 12px;color:#8a9099;font-size:11px}
"""


def build_report(result: dict, points=None, out_path=None, *, trace=None, title: str | None = None,
                 responsibilities_labels=None) -> Path:
    """Write a self-contained HTML report of a bayesdock fit.

    Parameters
    ----------
    result : dict
        The RESULT.json dict (schema ``bayesdock.result/1``).  Untrusted: every
        field is checked and every string escaped; fields that do not make
        sense are shown as "—" and listed under *Notes*.
    points : array_like, shape (N, 3), optional
        The scan (metres; x right, y forward, z up).  Rows with non-finite
        coordinates are left out.
    out_path : str or os.PathLike
        Where to write the page.  Written atomically (a temporary file in the
        same folder, then :func:`os.replace`); missing parent folders are made.
    trace : arviz.InferenceData, optional
        Posterior draws with a variable ``k`` and a log-likelihood variable
        (``log_likelihood``, ``loglik``, ``lp``, ... in the posterior or
        ``sample_stats``).  When given, trace plots are drawn with
        :func:`arviz.plot_trace` and R-hat / ESS computed with ArviZ; otherwise
        ``diagnostics["k_trace"]`` / ``["loglik_trace"]`` (per-chain lists)
        are drawn with matplotlib.
    title : str, optional
        Shown above the verdict and as the page title (e.g. the scan's file
        name); default ``"bayesdock report"``.
    responsibilities_labels : array_like, optional
        Per-point most probable component index, shape (N,) (any value
        outside ``0..K-1`` means junk), or responsibilities of shape (N, K) or
        (N, K+1) (junk in the last column) whose row-wise argmax is used.
        Defaults to ``result["diagnostics"]["point_labels"]``; without either,
        points are grey.

    Returns
    -------
    pathlib.Path
        The written file.

    Raises
    ------
    TypeError
        If ``result`` is not a dict.
    bayesdock.errors.InputError
        If ``points`` is not an (N, 3) numeric array, or ``out_path`` is missing.
    """
    if out_path is None:
        raise InputError("build_report needs out_path")
    out = Path(out_path)
    m = normalise(result)
    pts, labels = _plot_points(m, points, responsibilities_labels)
    arrays, use_arviz = _trace_arrays(m, trace)
    figures = _figures(m, pts, labels, arrays, use_arviz)
    atomic_write_text(out, _page(m, title, pts, figures, arrays))
    return out


def _plot_points(m: Model, points, responsibilities_labels):
    """``(points, labels)`` to draw: the scan's finite rows (at most :data:`MAX_PLOT_POINTS`, evenly
    picked) and their components (None: grey); what was left out or ignored goes to ``m.notes``."""
    pts, keep, pnotes = _points(points)
    m.notes.extend(pnotes)

    raw_labels = responsibilities_labels
    if raw_labels is None:
        raw_labels = m.diagnostics.get("point_labels")
    labels = None
    if pts is not None:
        labels = _labels(raw_labels, int(keep.shape[0]), keep, len(m.components), m.notes)
        if len(pts) > MAX_PLOT_POINTS:
            idx = np.linspace(0, len(pts) - 1, MAX_PLOT_POINTS).astype(np.int64)
            m.notes.append(f"{len(pts)} points: every {len(pts) / MAX_PLOT_POINTS:.1f}th drawn")
            pts = pts[idx]
            labels = None if labels is None else labels[idx]
    elif raw_labels is not None and responsibilities_labels is not None:
        m.notes.append("responsibilities_labels given without points; ignored")
    return pts, labels


def _trace_arrays(m: Model, trace) -> tuple[dict[str, list[np.ndarray]], bool]:
    """``(per-chain traces by name, whether they are ArviZ's)``: the ArviZ data first, then the
    diagnostics lists."""
    arrays: dict[str, list[np.ndarray]] = {}
    use_arviz = False
    if trace is not None:
        try:
            got = traces.trace_arrays(trace)
        except Exception as exc:  # noqa: BLE001 - a bad trace must not stop the report
            got = {}
            m.notes.append(f"could not read the ArviZ trace ({type(exc).__name__})")
        if got:
            arrays = {k: list(v) for k, v in got.items()}
            use_arviz = True
        else:
            m.notes.append("the ArviZ trace has no k or log-likelihood variable")
    if not arrays:
        arrays = _trace_from_diagnostics(m.diagnostics, m.notes)
    return arrays, use_arviz


def _figures(m: Model, pts, labels, arrays, use_arviz: bool) -> tuple:
    """``(top view, side view, posterior of k, trace section's HTML)``: the figures as PNG bytes (None
    where one could not be drawn, with a note)."""
    top = _figure("top view", m.notes, _plots.scene_top, m, pts, labels)
    side = _figure("side view", m.notes, _plots.scene_side, m, pts, labels)
    kpost = _figure("posterior of k", m.notes, _plots.k_posterior, m)
    trace_html = ""
    tr = None
    if arrays:
        tr = _figure("trace plot", m.notes, _plots.traces, arrays, use_arviz=use_arviz)
    if tr is not None:
        tpng, tnote = tr
        if tnote:
            m.notes.append(tnote)
        src = "ArviZ" if use_arviz and not tnote else "matplotlib"
        trace_html = (
            img_tag(tpng, "trace plots of k and the log-likelihood", "trace")
            + f"<p class='muted small'>Traces drawn with {esc(src)}.</p>"
        )
    elif m.method != "em":
        trace_html = "<p class='muted'>No per-sweep traces in this result.</p>"
    return top, side, kpost, trace_html


def _page(m: Model, title: str | None, pts, figures: tuple, arrays) -> str:
    """The page's HTML: the verdict, the figures of :func:`_figures`, the plan, the tables and the notes."""
    top, side, kpost, trace_html = figures
    headline, vcls = _verdict(m)
    page_title = title if title is not None else "bayesdock report"
    plan_html = _plan_card(m)  # may add a note: build before the notes block
    extra = {}
    if pts is not None:
        extra["points drawn"] = str(len(pts))
    av = traces.arviz_version()
    if av:
        extra["ArviZ"] = av
    notes_html = ""
    if m.notes:
        notes_html = (
            "<section class='card notes'><h2>Notes</h2><ul>"
            + "".join(f"<li>{esc(n)}</li>" for n in m.notes)
            + "</ul></section>"
        )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{CSP}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{esc(page_title)} — {esc(headline)}</title>
<style>{CSS}</style></head>
<body>
<header><div class="title">{esc(page_title)}</div>
<h1 class="{vcls}">{esc(headline)}</h1>
<div class="sub">{_subline(m, None if pts is None else len(pts))}</div></header>
<main>
<div class="row1">
 <section class="card">{img_tag(top, "top view of the scan and fit")}</section>
 <div class="stack">
  <section class="card">{img_tag(side, "side view of the scan and fit")}</section>
  <section class="card">{img_tag(kpost, "posterior of k")}</section>
 </div>
 <div class="stack">
  <section class="card">{plan_html}</section>
  <section class="card">{_objects_table(m)}</section>
 </div>
</div>
{notes_html}
<div class="row2">
 <section class="card"><h2>Convergence</h2>{trace_html}{_diag_table(m, arrays)}</section>
 <section class="card"><h2>Timings and settings</h2>{_settings(m, extra)}</section>
</div>
<section class="card">{_components_table(m)}</section>
</main>
<footer>bayesdock report · self-contained page (no scripts, no network) · schema
{esc(m.schema or "—")}</footer>
</body></html>
"""


def _figure(name: str, notes: list[str], fn, *args, **kw):
    """Call a figure function; on failure note it on the page and return ``None``."""
    try:
        with np.errstate(all="ignore"):
            return fn(*args, **kw)
    except Exception as exc:  # noqa: BLE001 - one bad figure must not lose the whole page
        notes.append(f"the {name} could not be drawn ({type(exc).__name__}: {exc})")
        return None


