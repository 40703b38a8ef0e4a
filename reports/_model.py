"""Turn an untrusted RESULT.json dict into clean, typed values for the report.

A result file can be written by anyone, so nothing here trusts a field: every
number is checked to be a finite real, every list its length, and a field that
does not make sense becomes ``None`` (shown as "—") plus, where it matters, a
note for the page.  Strings are kept as they are; escaping them is the HTML
writer's job (:mod:`reports.html`) and making them safe for matplotlib text is
:func:`plot_text`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CLASSES",
    "Component",
    "Obj",
    "Dock",
    "Model",
    "normalise",
    "num",
    "coord",
    "MAX_COORD",
    "plot_text",
    "R_HALF",
    "command_path",
    "wrap_angle",
]

#: the classifier's labels, in legend order
CLASSES = ("wall", "box", "leg", "error")

#: Mahalanobis radius of the probability-0.5 ellipse of a 2-D Gaussian:
#: sqrt(chi2.ppf(0.5, df=2)) = sqrt(2 ln 2)
R_HALF = math.sqrt(2.0 * math.log(2.0))

#: diagnostics keys the report shows in their own places (the rest are "settings")
KNOWN_DIAGNOSTICS = {
    "seconds",
    "chains",
    "sweeps",
    "rhat_k",
    "ess_k",
    "gamma",
    "timings",
    "per_move_acceptance",
    "k_trace",
    "loglik_trace",
    "point_labels",
}


def num(x) -> float | None:
    """Return ``x`` as a finite float, or ``None`` (bools, strings, nan, inf are not numbers)."""
    if isinstance(x, bool) or x is None:
        return None
    if isinstance(x, (int, float, np.integer, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return None


def plot_text(s, limit: int = 40) -> str:
    """Make an untrusted string safe for matplotlib text (no mathtext, bounded length)."""
    s = str(s).replace("\n", " ").replace("\r", " ")
    if len(s) > limit:
        s = s[: limit - 1] + "…"
    return s


#: coordinates (m) and sizes (m²) beyond these are treated as invalid: nothing a LIDAR
#: scan can hold, and they would only overflow the drawing
MAX_COORD = 1e5
MAX_SIZE = 1e10


def coord(x) -> float | None:
    """Return ``x`` as a finite float of magnitude at most :data:`MAX_COORD`, or ``None``."""
    v = num(x)
    return None if v is None or abs(v) > MAX_COORD else v


def _size(x) -> float | None:
    v = num(x)
    return None if v is None or abs(v) > MAX_SIZE else v


def _positive_size(x) -> float | None:
    """A size that must be > 0 (a free thickness t); None when absent or invalid (then gamma a is drawn)."""
    v = _size(x)
    return v if v is not None and v > 0 else None


def _vec(x, n: int) -> list[float] | None:
    if not isinstance(x, (list, tuple)) or len(x) != n:
        return None
    out = [coord(v) for v in x]
    return None if any(v is None for v in out) else out  # type: ignore[return-value]


@dataclass
class Component:
    """One mixture component as the report uses it."""

    index: int
    label: str
    mean: list[float] | None
    yaw: float | None
    a: float | None
    b: float | None
    weight: float | None
    label_probs: dict[str, float]
    #: variance across the plane (m^2) for free-thickness components; None: gamma a
    t: float | None = None
    #: "patch" for the sensor-space patch family (a flat rectangle), else None (a Gaussian)
    family: str | None = None
    #: a patch's extents about its mean, ``((along_lo, along_hi), (up_lo, up_hi))`` in metres
    extent: tuple[tuple[float, float], tuple[float, float]] | None = None

    def thickness(self, gamma: float) -> float:
        """Variance across the plane: ``t`` when the component has one, else ``gamma a``."""
        return self.t if self.t is not None else gamma * self.a

    @property
    def drawable(self) -> bool:
        """Whether the component has the parameters needed to draw its ellipses."""
        return (
            self.mean is not None
            and self.yaw is not None
            and self.a is not None
            and self.b is not None
            and self.a > 0
            and self.b > 0
        )


@dataclass
class Obj:
    """One interpreted object of the scene."""

    index: int
    kind: str
    center: list[float] | None
    yaw: float | None
    probability: float | None
    components: list[int]


@dataclass
class Dock:
    """The docking plan (``found`` False when there is none)."""

    present: bool
    found: bool
    object: int | None
    probability: float | None
    goal: dict[str, float | None]
    goal_sd: dict[str, float | None]
    command: dict[str, float | None]
    reason: str | None


@dataclass
class Model:
    """Everything the report draws, cleaned up."""

    schema: str | None
    method: str | None
    n_points: float | None
    k_map: float | None
    k_posterior: list[tuple[int, float]]
    components: list[Component]
    junk_weight: float | None
    objects: list[Obj]
    dock: Dock
    diagnostics: dict
    gamma: float
    notes: list[str] = field(default_factory=list)


def _dict(x) -> dict:
    return x if isinstance(x, dict) else {}


def _list(x) -> list:
    return x if isinstance(x, list) else []


def _extent(e) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """A patch's ``extent`` dict as two ordered finite intervals, or None when malformed."""
    if not isinstance(e, dict):
        return None
    out = []
    for key in ("along", "up"):
        v = e.get(key)
        if not (isinstance(v, list) and len(v) == 2):
            return None
        lo, hi = num(v[0]), num(v[1])
        if lo is None or hi is None or not lo < hi or hi - lo > 1e3:
            return None
        out.append((lo, hi))
    return out[0], out[1]


def normalise(result: dict) -> Model:
    """Check and tidy a RESULT.json dict (schema ``bayesdock.result/1``).

    Parameters
    ----------
    result : dict
        The parsed RESULT.json.

    Returns
    -------
    Model
        Clean values; problems found are listed in ``Model.notes``.

    Raises
    ------
    TypeError
        If ``result`` is not a dict.
    """
    if not isinstance(result, dict):
        raise TypeError(f"result must be a dict (parsed RESULT.json), not {type(result).__name__}")
    notes: list[str] = []
    schema = result.get("schema")
    schema = None if schema is None else str(schema)
    if schema is not None and schema != "bayesdock.result/1":
        notes.append(f"unexpected schema {schema!r}; drawn as bayesdock.result/1")
    method = result.get("method")
    method = None if method is None else str(method)
    diagnostics = _dict(result.get("diagnostics"))
    gamma = _gamma(diagnostics, notes)
    kd = _dict(result.get("k"))
    k_post = _k_posterior(kd, notes)
    k_map = num(kd.get("map"))
    comps = _components(result, notes)
    objs = _objects(result, len(comps))
    dock = _dock(result, len(objs), notes)
    return Model(
        schema=schema,
        method=method,
        n_points=num(result.get("n_points")),
        k_map=k_map,
        k_posterior=k_post,
        components=comps,
        junk_weight=num(result.get("junk_weight")),
        objects=objs,
        dock=dock,
        diagnostics=diagnostics,
        gamma=gamma,
        notes=notes,
    )


def _gamma(diagnostics: dict, notes: list[str]) -> float:
    """``diagnostics["gamma"]`` where it is a number in (0, 1], else 0.1 (with a note when it was given)."""
    gamma = num(diagnostics.get("gamma"))
    if gamma is None or not 0 < gamma <= 1:
        if "gamma" in diagnostics:
            notes.append("diagnostics.gamma is not a number in (0, 1]; 0.1 used")
        gamma = 0.1
    return gamma


def _k_posterior(kd: dict, notes: list[str]) -> list[tuple[int, float]]:
    """``k.posterior`` as sorted ``(k, p)`` pairs: non-integer keys noted and skipped, invalid or
    negative probabilities dropped."""
    k_post: list[tuple[int, float]] = []
    for key, p in _dict(kd.get("posterior")).items():
        try:
            kk = int(str(key))
        except ValueError:
            notes.append("a non-integer key in k.posterior was skipped")
            continue
        pv = num(p)
        if pv is None or pv < 0:
            continue
        k_post.append((kk, pv))
    k_post.sort()
    return k_post


def _component(i: int, c) -> Component:
    """Component ``i`` of the result, every field checked (class probabilities clipped to [0, 1])."""
    c = _dict(c)
    probs = {}
    for lab, p in _dict(c.get("label_probs")).items():
        pv = num(p)
        if pv is not None:
            probs[str(lab)] = min(max(pv, 0.0), 1.0)
    label = c.get("label")
    label = "?" if label is None else str(label)
    return Component(
        index=i,
        label=label,
        mean=_vec(c.get("mean"), 3),
        yaw=coord(c.get("yaw")),
        a=_size(c.get("a")),
        b=_size(c.get("b")),
        weight=num(c.get("weight")),
        label_probs=probs,
        t=_positive_size(c.get("t")),
        family="patch" if c.get("family") == "patch" else None,
        extent=_extent(c.get("extent")),
    )


def _components(result: dict, notes: list[str]) -> list[Component]:
    """The result's components (a note counts those that cannot be drawn)."""
    comps: list[Component] = []
    bad = 0
    for i, c in enumerate(_list(result.get("components"))):
        comp = _component(i, c)
        if not comp.drawable:
            bad += 1
        comps.append(comp)
    if bad:
        notes.append(f"{bad} component(s) with missing or invalid mean/yaw/a/b are not drawn")
    return comps


def _objects(result: dict, n_comps: int) -> list[Obj]:
    """The result's objects, their component indices kept where they index the ``n_comps`` components."""
    objs: list[Obj] = []
    for i, o in enumerate(_list(result.get("objects"))):
        o = _dict(o)
        kind = o.get("kind")
        idx = []
        for j in _list(o.get("components")):
            if isinstance(j, int) and not isinstance(j, bool) and 0 <= j < n_comps:
                idx.append(j)
        objs.append(
            Obj(
                index=i,
                kind="?" if kind is None else str(kind),
                center=_vec(o.get("center"), 3),
                yaw=coord(o.get("yaw")),
                probability=num(o.get("probability")),
                components=idx,
            )
        )
    return objs


def _dock(result: dict, n_objs: int, notes: list[str]) -> Dock:
    """The result's docking plan (``present`` False without one; ``object`` None unless it indexes
    the ``n_objs`` objects)."""
    d = result.get("dock")
    present = isinstance(d, dict)
    d = _dict(d)
    obj_i = d.get("object")
    if not (isinstance(obj_i, int) and not isinstance(obj_i, bool) and 0 <= obj_i < n_objs):
        if obj_i is not None:
            notes.append("dock.object does not index objects")
        obj_i = None
    goal = _dict(d.get("goal"))
    sd = _dict(d.get("goal_sd"))
    cmd = _dict(d.get("command"))
    reason = d.get("reason")
    dock = Dock(
        present=present,
        found=d.get("found") is True,
        object=obj_i,
        probability=num(d.get("probability")),
        goal={k: coord(goal.get(k)) for k in ("x", "y", "yaw")},
        goal_sd={k: coord(sd.get(k)) for k in ("x", "y", "yaw")},
        command={k: coord(cmd.get(k)) for k in ("turn", "forward", "final_turn")},
        reason=None if reason is None else str(reason),
    )
    if dock.found and None in dock.command.values():
        notes.append("dock.found is true but dock.command is incomplete")
    return dock


def command_path(command: dict[str, float | None]):
    """Poses along the planned move: start, after the first turn and drive, final.

    Parameters
    ----------
    command : dict
        ``turn``, ``forward``, ``final_turn`` (radians, metres; counter-clockwise
        positive), from the origin heading +y.

    Returns
    -------
    tuple or None
        ``(h0, h1, (x1, y1), h2)``: the start heading, the heading after the
        first turn, the end of the straight drive and the final heading, all
        in radians from +x; ``None`` if the command is incomplete.
    """
    t1, d, t2 = command.get("turn"), command.get("forward"), command.get("final_turn")
    if t1 is None or d is None or t2 is None:
        return None
    h0 = math.pi / 2
    h1 = h0 + t1
    end = (d * math.cos(h1), d * math.sin(h1))
    return h0, h1, end, h1 + t2


def wrap_angle(x: float) -> float:
    """Wrap an angle to (−π, π]."""
    y = math.remainder(x, 2 * math.pi)
    return math.pi if y == -math.pi else y
