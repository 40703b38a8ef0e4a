"""The report's figures, drawn with matplotlib's object API (no pyplot).

Every function builds a :class:`matplotlib.figure.Figure`, renders it with the
Agg canvas and returns PNG bytes, so the report can be built in any thread and
without a display, and never changes matplotlib's global state.
"""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Arc, Ellipse, FancyArrow, Patch, Polygon, Rectangle

from bayesdock.traces import plot_trace as arviz_plot_trace
from reports._model import CLASSES, R_HALF, Model, command_path, plot_text

__all__ = [
    "CLASS_COLOURS",
    "class_colour",
    "component_colours",
    "png",
    "scene_top",
    "scene_side",
    "is_patch",
    "k_posterior",
    "traces",
]

#: fixed colours of the classifier labels (colour-blind-safe palette)
CLASS_COLOURS = {
    "wall": "#1f5fbf",
    "box": "#e0600b",
    "leg": "#23913b",
    "error": "#a02ca8",
}
OTHER_COLOUR = "#6e6e6e"
JUNK_COLOUR = "#b4b4b4"
PLAN_COLOUR = "#111111"
GOAL_COLOUR = "#c8102e"
DPI = 130


def class_colour(label: str) -> str:
    """Return the fixed colour of a label (grey for a label outside the four classes)."""
    return CLASS_COLOURS.get(label, OTHER_COLOUR)


def _shade(hex_colour: str, t: float) -> tuple[float, float, float]:
    """Mix ``hex_colour`` toward black (t < 0) or white (t > 0) by ``|t|``."""
    h = hex_colour.lstrip("#")
    rgb = np.array([int(h[i : i + 2], 16) / 255 for i in (0, 2, 4)])
    target = np.ones(3) if t > 0 else np.zeros(3)
    out = rgb + abs(t) * (target - rgb)
    return float(out[0]), float(out[1]), float(out[2])


def component_colours(model: Model) -> list[tuple[float, float, float]]:
    """One colour per component: its label's colour, shaded apart within a label."""
    seen: dict[str, int] = {}
    count: dict[str, int] = {}
    for c in model.components:
        count[c.label] = count.get(c.label, 0) + 1
    out = []
    for c in model.components:
        j = seen.get(c.label, 0)
        seen[c.label] = j + 1
        n = count[c.label]
        t = 0.0 if n == 1 else -0.30 + 0.65 * j / (n - 1)
        out.append(_shade(class_colour(c.label), t))
    return out


def png(fig: Figure) -> bytes:
    """Render ``fig`` with the Agg canvas to PNG bytes (no timestamps: reproducible)."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


# --------------------------------------------------------------------------- scene


def _point_colours(model: Model, n: int, labels: np.ndarray | None):
    cols = np.tile(np.array(_shade(JUNK_COLOUR, 0.0)), (n, 1))
    if labels is None:
        return cols
    ccols = component_colours(model)
    for i, c in enumerate(ccols):
        cols[labels == i] = c
    return cols


def _bulk(v: np.ndarray, q: float = 1.0) -> np.ndarray:
    """The q-th and (100-q)-th percentiles of the points: the view frames the scene, not stray returns."""
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 20:
        return v
    return np.percentile(v, [q, 100.0 - q])


def _limits(values: list[np.ndarray], pad: float = 0.08, min_span: float = 1.0):
    v = np.concatenate([np.asarray(x, dtype=float).ravel() for x in values if np.size(x)])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return -1.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    return mid - 0.5 * span * (1 + 2 * pad), mid + 0.5 * span * (1 + 2 * pad)


def _robot(ax, scale: float) -> None:
    s = scale
    tri = np.array([[0.0, 1.0], [-0.6, -0.6], [0.0, -0.25], [0.6, -0.6]]) * s
    ax.add_patch(Polygon(tri, closed=True, facecolor="#333333", edgecolor="white", lw=1.0,
                         zorder=6))


def _common_legend(ax, *, plan: bool, points: bool) -> None:
    handles = [
        Patch(facecolor=(*_shade(CLASS_COLOURS[c], 0.75),), edgecolor=CLASS_COLOURS[c], lw=1.8,
              label=c)
        for c in CLASSES
    ]
    if points:
        handles.append(Line2D([], [], ls="", marker="o", ms=4, color=JUNK_COLOUR,
                              label="junk / unassigned"))
    handles.append(Line2D([], [], ls="", marker="^", ms=8, color="#333333", label="robot"))
    if plan:
        handles.append(Line2D([], [], color=PLAN_COLOUR, ls="--", lw=1.6, label="planned path"))
        handles.append(Line2D([], [], color=GOAL_COLOUR, lw=2.5, label="dock goal"))
    ax.figure.legend(handles=handles, loc="outside lower center", fontsize=7.5, frameon=False,
                     ncol=5 if len(handles) > 7 else 4, handlelength=1.6, borderpad=0.2,
                     columnspacing=1.0)


def _object_segment(model: Model, obj) -> tuple[np.ndarray, np.ndarray] | None:
    """End points of an object's outline along its yaw (the span of its components)."""
    if obj.center is None or obj.yaw is None:
        return None
    d = np.array([math.cos(obj.yaw), math.sin(obj.yaw)])
    c = np.array(obj.center[:2])
    ts = []
    for j in obj.components:
        comp = model.components[j]
        if not comp.drawable:
            continue
        m = np.array(comp.mean[:2])
        cd = np.array([math.cos(comp.yaw), math.sin(comp.yaw)])
        half = R_HALF * math.sqrt(comp.a)
        for sgn in (-1, 1):
            ts.append(float(np.dot(m + sgn * half * cd - c, d)))
    if not ts:
        return None
    return c + min(ts) * d, c + max(ts) * d


def scene_top(model: Model, points: np.ndarray | None, labels: np.ndarray | None) -> bytes:
    """Top (x–y) view: points, components (patches as segments, Gaussians as 0.5-probability
    ellipses), objects, robot, goal and path.

    Parameters
    ----------
    model : Model
        The cleaned result.
    points : ndarray, shape (N, 3), or None
    labels : ndarray of int, shape (N,), or None
        Most probable component of each point (anything outside 0..K−1 is junk).

    Returns
    -------
    bytes
        PNG image.
    """
    fig = Figure(figsize=(6.0, 5.4), layout="constrained")
    ax = fig.add_subplot()
    xs, ys = [np.zeros(1)], [np.zeros(1)]
    if points is not None and len(points):
        ax.scatter(points[:, 0], points[:, 1], s=5, c=_point_colours(model, len(points), labels),
                   linewidths=0, zorder=2)
        xs.append(_bulk(points[:, 0]))
        ys.append(_bulk(points[:, 1]))
    ccols = component_colours(model)
    for comp, col in zip(model.components, ccols):
        if not comp.drawable:
            continue
        mx, my = comp.mean[0], comp.mean[1]
        if comp.extent is not None:  # a patch: its footprint is a segment of its length
            (lo, hi), _ = comp.extent
            c, s = math.cos(comp.yaw), math.sin(comp.yaw)
            ax.plot([mx + lo * c, mx + hi * c], [my + lo * s, my + hi * s], color=col, lw=3.0,
                    solid_capstyle="butt", zorder=3)
            w = h = hi - lo
        else:
            w = 2 * R_HALF * math.sqrt(comp.a)
            h = 2 * R_HALF * math.sqrt(comp.thickness(model.gamma))
            ax.add_patch(Ellipse((mx, my), w, h, angle=math.degrees(comp.yaw),
                                 facecolor=(*col, 0.12), edgecolor=col, lw=2.0, zorder=3))
        ax.annotate(str(comp.index), (mx, my), xytext=(-9, -9), textcoords="offset points",
                    fontsize=7, ha="center", va="center", color=col, fontweight="bold",
                    zorder=7, annotation_clip=True,
                    bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec=col, lw=0.8, alpha=0.9))
        half = 0.5 * max(w, h)
        xs.append(np.array([mx - half, mx + half]))
        ys.append(np.array([my - half, my + half]))
    for obj in model.objects:
        if obj.center is None:
            continue
        col = class_colour(obj.kind)
        seg = _object_segment(model, obj)
        if seg is not None:
            ax.plot([seg[0][0], seg[1][0]], [seg[0][1], seg[1][1]], color=col, lw=6, alpha=0.35,
                    solid_capstyle="round", zorder=4)
        ax.plot(obj.center[0], obj.center[1], marker="D", ms=6, mfc="white", mec=col, mew=2,
                ls="", zorder=8)
        p = "" if obj.probability is None else f" {obj.probability:.2f}"
        ax.annotate(plot_text(f"{obj.kind}{p}", 24), (obj.center[0], obj.center[1]),
                    xytext=(7, 7), textcoords="offset points", fontsize=8.5, color=col,
                    fontweight="bold", zorder=9, annotation_clip=True,
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8))
        xs.append(np.array([obj.center[0]]))
        ys.append(np.array([obj.center[1]]))
    plan = _draw_plan(ax, model, xs, ys)
    xl, yl = _limits(xs), _limits(ys)
    # equal aspect with both ranges covered
    span = max(xl[1] - xl[0], yl[1] - yl[0])
    cx, cy = 0.5 * sum(xl), 0.5 * sum(yl)
    ax.set_xlim(cx - span / 2, cx + span / 2)
    ax.set_ylim(cy - span / 2, cy + span / 2)
    _robot(ax, 0.035 * span)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("y (m, forward)")
    ax.set_title("Top view (x–y)", fontsize=10, loc="left")
    ax.grid(True, lw=0.4, alpha=0.5)
    _common_legend(ax, plan=plan, points=points is not None and labels is not None)
    return png(fig)


def _draw_plan(ax, model: Model, xs: list, ys: list) -> bool:
    dock = model.dock
    drew = False
    path = command_path(dock.command) if dock.found else None
    if path is not None:
        h0, h1, (x1, y1), h2 = path
        ax.plot([0, x1], [0, y1], color=PLAN_COLOUR, ls="--", lw=1.6, zorder=5)
        r = max(0.12, 0.08 * math.hypot(x1, y1))
        for (px, py), ha, hb in (((0.0, 0.0), h0, h1), ((x1, y1), h1, h2)):
            if abs(hb - ha) > 1e-3:
                lo, hi = sorted((math.degrees(ha), math.degrees(hb)))
                ax.add_patch(Arc((px, py), 2 * r, 2 * r, theta1=lo, theta2=hi, color=PLAN_COLOUR,
                                 lw=1.4, zorder=5))
        xs.append(np.array([x1]))
        ys.append(np.array([y1]))
        drew = True
    g = dock.goal
    if dock.found and g["x"] is not None and g["y"] is not None:
        sd = dock.goal_sd
        if sd["x"] and sd["y"]:
            ax.add_patch(Ellipse((g["x"], g["y"]), 4 * sd["x"], 4 * sd["y"], facecolor="none",
                                 edgecolor=GOAL_COLOUR, ls=":", lw=1.2, zorder=5))
        if g["yaw"] is not None:
            L = 0.35
            ax.add_patch(FancyArrow(g["x"], g["y"], L * math.cos(g["yaw"]),
                                    L * math.sin(g["yaw"]), width=0.025, head_width=0.12,
                                    head_length=0.12, length_includes_head=True,
                                    color=GOAL_COLOUR, zorder=9))
        ax.plot(g["x"], g["y"], marker="o", ms=5, color=GOAL_COLOUR, zorder=9)
        xs.append(np.array([g["x"]]))
        ys.append(np.array([g["y"]]))
        drew = True
    return drew


def scene_side(model: Model, points: np.ndarray | None, labels: np.ndarray | None) -> bytes:
    """Side (y–z) view: points and each component (a patch's rectangle or a Gaussian's ellipse).

    The y–z marginal of Σ = R(θ) diag(a, γa, b) R(θ)ᵀ is diagonal with
    var y = a (sin²θ + γ cos²θ) and var z = b.

    Parameters
    ----------
    model : Model
    points : ndarray, shape (N, 3), or None
    labels : ndarray of int, shape (N,), or None

    Returns
    -------
    bytes
        PNG image.
    """
    fig = Figure(figsize=(5.0, 2.9), layout="constrained")
    ax = fig.add_subplot()
    ys, zs = [np.zeros(1)], [np.zeros(1)]
    if points is not None and len(points):
        ax.scatter(points[:, 1], points[:, 2], s=5, c=_point_colours(model, len(points), labels),
                   linewidths=0, zorder=2)
        ys.append(_bulk(points[:, 1]))
        zs.append(_bulk(points[:, 2]))
    for comp, col in zip(model.components, component_colours(model)):
        if not comp.drawable:
            continue
        s, c = math.sin(comp.yaw), math.cos(comp.yaw)
        my, mz = comp.mean[1], comp.mean[2]
        if comp.extent is not None:  # a patch: its y-z shadow is a rectangle
            (lo, hi), (zlo, zhi) = comp.extent
            ylo, yhi = sorted((my + lo * s, my + hi * s))
            w, h = max(yhi - ylo, 0.01), zhi - zlo
            ax.add_patch(Rectangle((ylo if yhi - ylo >= 0.01 else my - 0.005, mz + zlo), w, h,
                                   facecolor=(*col, 0.12), edgecolor=col, lw=2.0, zorder=3))
            my, mz = 0.5 * (ylo + yhi), mz + 0.5 * (zlo + zhi)
        else:
            vy = comp.a * s * s + comp.thickness(model.gamma) * c * c
            w, h = 2 * R_HALF * math.sqrt(vy), 2 * R_HALF * math.sqrt(comp.b)
            ax.add_patch(Ellipse((my, mz), w, h, facecolor=(*col, 0.12), edgecolor=col, lw=2.0,
                                 zorder=3))
        ys.append(np.array([my - w / 2, my + w / 2]))
        zs.append(np.array([mz - h / 2, mz + h / 2]))
    ax.plot(0, 0, marker="^", ms=9, color="#333333", mec="white", zorder=6, ls="")
    g = model.dock.goal
    if model.dock.found and g["y"] is not None:
        ax.axvline(g["y"], color=GOAL_COLOUR, lw=1.0, ls=":", zorder=1)
        ax.text(g["y"], 1.0, " goal y", transform=ax.get_xaxis_transform(), color=GOAL_COLOUR,
                fontsize=7.5, va="top", parse_math=False)
        ys.append(np.array([g["y"]]))
    ax.set_xlim(*_limits(ys, min_span=1.0))
    ax.set_ylim(*_limits(zs, min_span=0.5))
    ax.set_xlabel("y (m, forward)")
    ax.set_ylabel("z (m, up)")
    ax.set_title("Side view (y–z)", fontsize=10, loc="left")
    ax.grid(True, lw=0.4, alpha=0.5)
    return png(fig)


# --------------------------------------------------------------------------- posterior


def _dict_get(diag, key) -> tuple[int, int] | None:
    """``(must, may)`` from ``diagnostics[key]`` when it is a well-formed count pair."""
    t = diag.get(key) if isinstance(diag, dict) else None
    if not isinstance(t, dict):
        return None
    must, may = t.get("must"), t.get("may")
    ok = all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 1000 for v in (must, may))
    return (must, may) if ok else None


def is_patch(model: Model) -> bool:
    """Whether the result's components are the patch family's."""
    return any(c.family == "patch" for c in model.components)


def k_posterior(model: Model) -> bytes | None:
    """Bar chart of the posterior of k (the MAP k highlighted); ``None`` if there is none."""
    if not model.k_posterior:
        return None
    ks = np.array([k for k, _ in model.k_posterior])
    ps = np.array([p for _, p in model.k_posterior])
    fig = Figure(figsize=(5.0, 2.3), layout="constrained")
    ax = fig.add_subplot()
    kmap = model.k_map if model.k_map is not None else float(ks[np.argmax(ps)])
    cols = ["#1f5fbf" if k == kmap else "#9db8e3" for k in ks]
    ax.bar(ks, ps, color=cols, width=0.75, zorder=3)
    for k, p in zip(ks, ps):
        if p >= 0.01:
            ax.text(k, p, f"{p:.2f}", ha="center", va="bottom", fontsize=7.5, parse_math=False)
    ax.set_xticks(ks if len(ks) <= 20 else ks[:: max(1, len(ks) // 20)])
    ax.set_ylim(0, max(1e-9, float(ps.max())) * 1.18)
    lo, hi = float(ks.min()), float(ks.max())
    if hi - lo < 4:  # a point mass (EM) or a narrow posterior: keep bars bar-shaped
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid - 2.5, mid + 2.5)
    truth = _dict_get(model.diagnostics, "true_surfaces")
    if truth is not None:  # a simulated scene: mark the range of right answers
        must, may = truth
        ax.axvspan(must - 0.45, must + may + 0.45, color="#23913b", alpha=0.15, zorder=1,
                   label=f"true surfaces ({must}" + (f"-{must + may})" if may else ")"))
        ax.legend(fontsize=7.5, loc="upper right", frameon=False)
        lo, hi = min(lo, must), max(hi, must + may)
        if hi - lo < 4:
            mid = 0.5 * (lo + hi)
            ax.set_xlim(mid - 2.5, mid + 2.5)
    ax.set_xlabel("k (number of surfaces)" if is_patch(model) else "k (number of object components)")
    ax.set_ylabel("posterior p(k)")
    title = "Posterior of k" if model.method != "em" else "k (EM: a point estimate)"
    ax.set_title(title, fontsize=10, loc="left")
    ax.grid(True, axis="y", lw=0.4, alpha=0.5, zorder=0)
    return png(fig)


# --------------------------------------------------------------------------- traces


def _thin(x: np.ndarray, limit: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    step = max(1, int(math.ceil(len(x) / limit)))
    idx = np.arange(0, len(x), step)
    return idx, x[idx]


def _manual_trace(arrays: dict[str, list[np.ndarray]], fig: Figure) -> None:
    n = len(arrays)
    axes = fig.subplots(n, 2, squeeze=False, gridspec_kw={"width_ratios": [1, 2.2]})
    cmap = ["#1f5fbf", "#e0600b", "#23913b", "#a02ca8", "#8c564b", "#17becf", "#bcbd22", "#7f7f7f"]
    for row, (name, chains) in zip(axes, arrays.items()):
        left, right = row
        allv = np.concatenate(chains)
        discrete = np.all(np.equal(np.mod(allv, 1), 0))
        for c, x in enumerate(chains):
            col = cmap[c % len(cmap)]
            idx, xt = _thin(x)
            if discrete:  # chains side by side within each k, so they do not hide each other
                xt = xt + (c - (len(chains) - 1) / 2) * 0.5 / max(len(chains), 1)
            right.plot(idx, xt, color=col, lw=0.6 if discrete else 0.7, alpha=0.85,
                       drawstyle="steps-post" if discrete else "default")
            if discrete:
                vals, cnt = np.unique(x, return_counts=True)
                off = (c - (len(chains) - 1) / 2) * 0.8 / max(len(chains), 1)
                left.bar(vals + off, cnt / len(x), width=0.8 / max(len(chains), 1), color=col,
                         alpha=0.85)
            else:
                lo, hi = float(allv.min()), float(allv.max())
                bins = np.linspace(lo, hi if hi > lo else lo + 1, 30)
                left.hist(x, bins=bins, density=True, histtype="step", color=col, lw=1.0)
        if discrete:
            from matplotlib.ticker import MaxNLocator

            for ax in row:
                (ax.xaxis if ax is left else ax.yaxis).set_major_locator(
                    MaxNLocator(integer=True))
        left.set_title(name, fontsize=9, loc="left")
        right.set_title(f"{name} per sweep ({len(chains)} chain{'s' * (len(chains) != 1)})",
                        fontsize=9, loc="left")
        right.set_xlabel("retained sweep", fontsize=8)
        for ax in row:
            ax.tick_params(labelsize=7.5)
            ax.grid(True, lw=0.4, alpha=0.5)


def traces(arrays: dict[str, list[np.ndarray]], *, use_arviz: bool) -> tuple[bytes, str | None]:
    """Trace plots of k and the log-likelihood.

    Parameters
    ----------
    arrays : dict of str to list of ndarray
        Variable name to per-chain 1-D arrays of draws.
    use_arviz : bool
        Draw with :func:`arviz.plot_trace` (through :mod:`bayesdock.traces`);
        on any failure fall back to plain matplotlib.

    Returns
    -------
    png : bytes
    note : str or None
        Why ArviZ was not used although asked for.
    """
    note = None
    height = 1.0 + 1.55 * len(arrays)
    if use_arviz:
        fig = Figure(figsize=(8.6, height), layout="constrained")
        axes = fig.subplots(len(arrays), 2, squeeze=False)
        try:
            n = min(len(x) for v in arrays.values() for x in v)
            stacked = {}
            for k, v in arrays.items():
                a = np.stack([x[:n] for x in v])
                if np.all(np.equal(np.mod(a, 1), 0)):
                    a = a.astype(np.int64)
                stacked[k] = a
            arviz_plot_trace(stacked, axes)
            for ax in axes.ravel():
                ax.tick_params(labelsize=7.5)
                ax.title.set_fontsize(9)
            return png(fig), None
        except Exception as exc:  # noqa: BLE001 - ArviZ problems must not stop the report
            note = f"ArviZ trace plot failed ({type(exc).__name__}: {exc}); drawn with matplotlib"
    fig = Figure(figsize=(8.6, height), layout="constrained")
    _manual_trace(arrays, fig)
    return png(fig), note
