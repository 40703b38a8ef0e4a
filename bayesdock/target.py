r"""What the robot docks at: the target specification (``fit --target``, ``--target-size``, ``--min-probability``).

A :class:`Target` names the kind docked at and, for a box, optionally its dimensions:

* **with a size** ``(W, D, H)`` (metres: the front face's width, the depth, the height), a box
  is a target only when what was seen of it is consistent with those dimensions within
  ``tolerance`` (:func:`size_consistency`), and the dock goal is in front of a face whose
  width matches ``W`` (the box's front);
* **without a size**, any box is a target (a cuboid standing on the floor with sides of
  :data:`BOX_SIDES` metres, the recognition's rule) and any seen vertical face may be docked:
  the one seen best.

``min_probability``: the least posterior probability of the target at which a dock is
planned; below it ``dock.found`` is false with the reason (:data:`MIN_PROBABILITY` by default).

The same specification comes from the Python API (``fit_scan(target=Target(...))``), the
command line and a ``[target]`` table in the priors TOML file::

    [target]
    kind = "box"
    size = [0.6, 0.4, 0.5]     # W, D, H in metres
    tolerance = 0.1            # metres
    min_probability = 0.5

**Consistency with a size.** A box object carries its faces' seen widths and its height
(``extent = [face widths..., height]``) and, per face, whether its ends and its top were seen
inside the field of view and unoccluded (``width_complete``, ``top_seen``).  A seen width can
only be smaller than the true one (a face's end may be hidden or cut by the field of view),
so a face of seen width :math:`w` fits a side :math:`S` when :math:`w \le S + \tau` and, if
both its ends were seen, :math:`|w - S| \le \tau` (:math:`\tau` the tolerance plus one azimuth
cell at the face's range: an edge is known to about a cell).  The height: a face's top lies
between the highest ring that hit it and the next ring up, its bottom between the lowest and the
next ring down, and a box stands on the floor (:func:`height_interval`,
:func:`bayesdock.geometry.edge_intervals`); :math:`H` must lie in that interval widened by the
tolerance, and where the top or the bottom is unbounded (out of view, behind an occluder) the
interval gives only a lower bound.  Two seen faces must fit ``W``
and ``D`` in some order; where both orders fit, the likelier one is taken (a face seen whole:
width ~ N(side, sd); in part: ~ U[0, side]).  A single face that fits both sides is the front
only where that reading is the likelier, with the prior W / (W + D) that a seen face is the
front (a face's chance of being seen grows with its width), or where W and D agree within the
tolerance: a 0.74 m face with W 1.09 and D 0.73 m is the side seen whole, not a part of the
front (decoy 6239, where the planner docked at that side).  A box whose faces fit no
assignment is not the target; the object says why in ``target_match``.  How well a consistent
box fits (``log_likelihood``: the widths' under the likelier reading plus the height's) ranks
the boxes for the planner (:func:`bayesdock.dock.plan`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from bayesdock.errors import InputError
from bayesdock.priors import PriorsError, read_toml
from bayesdock.values import SceneObject, TargetCheck

__all__ = ["Target", "MIN_PROBABILITY", "TOLERANCE", "BOX_SIDES", "parse_size", "size_consistency",
           "target_from_toml", "load_target"]

#: the least target probability at which a dock is planned (``--min-probability``)
MIN_PROBABILITY = 0.5
#: default tolerance on each of a target box's dimensions (m): a few lattice cells at docking range
TOLERANCE = 0.1
#: a box without a target size: a cuboid with sides in this range (m)
BOX_SIDES = (0.2, 1.2)
#: probability that a face is seen whole where both its ends were seen / where one was not:
#: an end judged seen may still be a dark stretch or a dropout, one judged hidden may not hide much
WHOLE_IF_ENDS_SEEN, WHOLE_IF_ENDS_HIDDEN = 0.9, 0.5
KINDS = ("box", "wall", "leg")


def parse_size(text, what: str = "--target-size") -> tuple[float, float, float]:
    """``"W,D,H"`` (or three numbers) -> ``(W, D, H)``; :class:`InputError` unless three positive finite numbers."""
    parts = [p.strip() for p in text.split(",")] if isinstance(text, str) else text
    try:
        vals = [float(p) for p in parts]
    except (TypeError, ValueError):
        raise InputError(f"{what} must be three numbers W,D,H in metres, got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) and v > 0 for v in vals):
        raise InputError(f"{what} must be three positive numbers W,D,H in metres, got {text!r}")
    return tuple(vals)


@dataclass(frozen=True)
class Target:
    """The docking target: kind, optional box dimensions ``(W, D, H)``, tolerance and least probability."""

    kind: str = "box"
    size: tuple | None = None
    tolerance: float = TOLERANCE
    min_probability: float = MIN_PROBABILITY
    source: str = field(default="", compare=False)

    def __post_init__(self):
        where = f"{self.source}: " if self.source else ""
        if self.kind not in KINDS:
            raise InputError(f"{where}target kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.size is not None:
            if self.kind != "box":
                raise InputError(f"{where}a target size is for --target box, not {self.kind}")
            object.__setattr__(self, "size", parse_size(self.size, f"{where}target size"))
        for name, lo, hi in (("tolerance", 0.0, math.inf), ("min_probability", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                rng = f">= {lo:g}" if hi == math.inf else f"in [{lo:g}, {hi:g}]"
                raise InputError(f"{where}target {name} must be a number {rng}, got {v!r}")
            object.__setattr__(self, name, float(v))

    @classmethod
    def of(cls, target) -> "Target":
        """A :class:`Target` from a Target, a kind name or None (a box)."""
        if isinstance(target, Target):
            return target
        return cls(kind=target or "box")

    def with_(self, **kw) -> "Target":
        """A copy with some fields replaced (``None`` values leave a field as it is)."""
        return replace(self, **{k: v for k, v in kw.items() if v is not None})

    @property
    def rule(self) -> str:
        """The recognition rule in words (objects, probabilities and refusals cite it)."""
        if self.kind != "box":
            return f"any {self.kind}"
        if self.size is None:
            lo, hi = BOX_SIDES
            return f"any box (a cuboid on the floor, sides {lo:g}-{hi:g} m); any seen face may be docked"
        w, d, h = self.size
        return (f"target box {w:g} x {d:g} x {h:g} m (W x D x H, +-{self.tolerance:g} m); "
                f"docked at its {w:g} m wide face")

    @property
    def box_sides(self) -> tuple[float, float]:
        """The box class's range of sides and heights (m): :data:`BOX_SIDES`, widened to a target size."""
        if self.size is None:
            return BOX_SIDES
        return (min(BOX_SIDES[0], min(self.size) - self.tolerance), max(BOX_SIDES[1], max(self.size) + self.tolerance))

    @property
    def box_target(self):
        """``(W, D, H, tolerance)`` for the box class's likelihood (the box named is likelier a box,
        :func:`bayesdock.recognition.geometric_probs`), or None without a size."""
        if self.size is None or self.kind != "box":
            return None
        return (*(float(v) for v in self.size), float(self.tolerance))

    def to_dict(self) -> dict:
        """The specification as the result's ``dock.target_spec`` records it."""
        return {"kind": self.kind, "size": None if self.size is None else list(self.size),
                "tolerance": self.tolerance, "min_probability": self.min_probability, "rule": self.rule}


def target_from_toml(data: dict, source: str = "") -> Target | None:
    """The ``[target]`` table of a parsed TOML document (None when there is none)."""
    t = data.get("target")
    if t is None:
        return None
    where = f"{source}: " if source else ""
    if not isinstance(t, dict):
        raise InputError(f"{where}[target] must be a table")
    unknown = sorted(set(t) - {"kind", "size", "tolerance", "min_probability"})
    if unknown:
        raise InputError(f"{where}[target] has unknown key(s) {', '.join(unknown)} "
                         "(known: kind, size, tolerance, min_probability)")
    return Target(kind=t.get("kind", "box"), size=t.get("size"), tolerance=t.get("tolerance", TOLERANCE),
                  min_probability=t.get("min_probability", MIN_PROBABILITY), source=source)


def load_target(path) -> Target | None:
    """The ``[target]`` table of a priors TOML file (None when it has none); :class:`InputError` names the file."""
    try:
        data = read_toml(path)
    except PriorsError as e:
        raise InputError(str(e)) from None
    return target_from_toml(data, source=str(path))


def _fits(seen: float, true: float, complete: bool, tol: float) -> bool:
    return seen <= true + tol and (not complete or abs(seen - true) <= tol)


def _or(v, default):
    """A face's optional field, or ``default`` where it is not known."""
    return default if v is None else v


def height_interval(obj):
    """``(lo, hi)``: where a box object's height can lie (m; ``hi`` None where the top or the
    bottom is unbounded).

    From its faces' edge intervals: a box has one top and one bottom, so the faces' intervals for
    each are intersected (where they do not overlap, the highest top and the lowest bottom seen
    are kept); the height then lies between the lowest top less the highest bottom and the other
    way round (:func:`bayesdock.geometry.edge_intervals`; the bottom is the floor where the scan
    shows one).  Faces without edge intervals (not read off a scan's lattice: the Gaussian family)
    give the seen height within half a ring where a top was seen (above the floor where one is
    known), else the seen height as a lower bound.  ``obj``: a
    :class:`~bayesdock.values.SceneObject` or a RESULT.json object.
    """
    obj = SceneObject.from_mapping(obj)
    faces = [f for f in obj.faces or () if f.top_interval and f.bottom_interval]
    if not faces:
        faces = obj.faces or ()
        ext = obj.extent or ()
        seen_top = [f for f in faces if f.top_seen and f.height_above_floor is not None]
        if seen_top:
            f = max(seen_top, key=lambda f: f.height_above_floor)
            h, half = float(f.height_above_floor), 0.5 * float(_or(f.cell_up, 0.0))
            return h - half, h + half
        h = max((float(_or(f.height, 0.0)) for f in faces), default=float(ext[-1]) if ext else 0.0)
        half = 0.5 * max((float(_or(f.cell_up, 0.0)) for f in faces), default=0.0)
        if any(bool(_or(f.top_seen, False)) for f in faces):
            return h - half, h + half
        return h - half, None
    inf = math.inf
    t_lo = max(float(f.top_interval[0]) for f in faces)
    t_hi = min(inf if f.top_interval[1] is None else float(f.top_interval[1]) for f in faces)
    b_hi = min(float(f.bottom_interval[1]) for f in faces)
    b_lo = max(-inf if f.bottom_interval[0] is None else float(f.bottom_interval[0]) for f in faces)
    t_hi, b_lo = max(t_hi, t_lo), min(b_lo, b_hi)
    lo, hi = t_lo - b_hi, t_hi - b_lo
    return float(lo), (float(hi) if math.isfinite(hi) else None)


def _height_log_likelihood(hv, H: float, sd: float) -> float:
    """log p(the height interval read | the target's height H): the box's height is H within
    ``sd`` (N(H, sd), the tolerance's half), and the reading is the lattice cell it falls in, so
    with bounds the density is P(lo <= height <= hi) / (hi - lo) (a Gaussian density of a
    point reading as the cell shrinks); unbounded (the top or the bottom out of view or behind an
    occluder), the seen part is a uniform share of the height, P(height >= lo) / (H + sd)."""
    from scipy.special import ndtr as Phi

    lo, hi = hv
    if hi is None:
        return math.log(max(Phi((H - lo) / sd), 1e-300)) - math.log(H + sd)
    w = max(hi - lo, 1e-3)
    return math.log(max(Phi((hi - H) / sd) - Phi((lo - H) / sd), 1e-300)) - math.log(w)


def size_consistency(obj, target: Target) -> TargetCheck:
    """Whether box object ``obj`` can be the target of size ``target.size``; which face is its front.

    ``obj``: a :class:`~bayesdock.values.SceneObject` or a RESULT.json object.  Returns the
    :class:`~bayesdock.values.TargetCheck` (``consistent``, ``front_faces``: the indices of the faces
    whose width fits W, ``why``; with a size and consistent, ``log_likelihood``).  Without a size
    every box is consistent and every face may be docked.
    """
    obj = SceneObject.from_mapping(obj)
    faces = obj.faces or ()
    if target.size is None:
        return TargetCheck(target.rule, True, "no target size: any box", tuple(range(len(faces))))
    W, D, H = target.size
    tol = target.tolerance
    if not faces:
        return TargetCheck(target.rule, False, "no vertical face seen")
    hv = height_interval(obj)
    h_lo, h_hi = hv
    if H < h_lo - tol or (h_hi is not None and H > h_hi + tol):
        seen = f"{h_lo:.2f}-{h_hi:.2f} m" if h_hi is not None else f"at least {h_lo:.2f} m"
        return TargetCheck(target.rule, False, f"height {seen} (between the rings that hit it and the next ones) "
                                               f"against the target's {H:g} m (+-{tol:g})")
    widths = [(float(f.width), bool(_or(f.width_complete, False)), tol + float(_or(f.cell_along, 0.0)))
              for f in faces]
    # the faces, in order, must take W and D alternately (adjacent faces of a box are W and D)
    ok_w = [_fits(w, W, c, t) for w, c, t in widths]
    ok_d = [_fits(w, D, c, t) for w, c, t in widths]
    if len(faces) == 1:
        if not (ok_w[0] or ok_d[0]):
            w, c, _ = widths[0]
            return TargetCheck(target.rule, False, f"face width {w:.2f} m {'seen whole' if c else 'at least'} "
                                                   f"fits neither W {W:g} nor D {D:g} m (+-{tol:g})")
    assign_a = all(ok_w[i] if i % 2 == 0 else ok_d[i] for i in range(len(faces)))
    assign_b = all(ok_d[i] if i % 2 == 0 else ok_w[i] for i in range(len(faces)))
    if not (assign_a or assign_b):
        desc = ", ".join(f"{w:.2f}{'' if c else '+'}" for w, c, _ in widths)
        return TargetCheck(target.rule, False,
                           f"face widths {desc} m do not fit W {W:g} and D {D:g} m (+-{tol:g}; + = at least)")
    def loglik(w_first):
        """log p(seen widths | the faces take W, D alternately, W first or not): a face is seen
        whole (its width ~ N(side, sd)) with probability 0.9 where both its ends were seen, 0.5
        where not (:data:`WHOLE_IF_ENDS_SEEN`/``HIDDEN``), else in part
        (its width ~ U[0, side])."""
        tot = 0.0
        for i, (w, c, t) in enumerate(widths):
            side = W if (i % 2 == 0) == w_first else D
            sd = max(0.5 * t, 0.01)
            whole = WHOLE_IF_ENDS_SEEN if c else WHOLE_IF_ENDS_HIDDEN
            dens = (whole * math.exp(-0.5 * ((w - side) / sd) ** 2) / (sd * math.sqrt(2 * math.pi))
                    + (1 - whole) * (1.0 if w <= side + sd else 0.0) / (side + sd))
            tot += math.log(max(dens, 1e-300))
        return tot

    def logpost(w_first):
        """loglik plus, for a single face, the log prior that it is the W face: W / (W + D), a
        face's chance of being seen growing with its width (with this prior a part seen of either
        side is read either way alike, and a part narrower than both goes to W, the first)."""
        if len(faces) != 1:
            return loglik(w_first)
        return loglik(w_first) + math.log((W if w_first else D) / (W + D))

    valid = [a for a, ok in ((True, assign_a), (False, assign_b)) if ok]
    # both fit where faces were seen in part: the likelier reading (one face 0.74 m wide, seen with
    # W 1.09 and D 0.73, is the D face seen whole, not a part of the front: decoy 6239)
    w_first = max(valid, key=logpost)
    front = [i for i in range(len(faces)) if (i % 2 == 0) == w_first]
    if len(faces) == 1 and not front and ok_w[0] and abs(W - D) <= tol:
        front = [0]  # W and D alike within the tolerance: either side is a W-wide face to dock at
    # how well the box fits the size: the widths' log likelihood (the likelier reading) and the
    # height's (:func:`_height_log_likelihood`); each
    # term is a density against a generic box's of about 1 / m (sides 0.2-1.2 m), so it is near
    # a log Bayes factor of "the target" against "another box" (the planner ranks boxes by it)
    log_lik = float(logpost(w_first) + _height_log_likelihood(hv, H, max(0.5 * tol, 0.01)))
    if len(faces) == 1:
        why = "one face seen; " + ("its width fits W" if front else
                                   ("it fits D better than W" if ok_w[0] else "it fits D only")
                                   + ": the front is not seen")
        return TargetCheck(target.rule, True, why, front, log_lik)
    return TargetCheck(target.rule, True, "faces fit W and D", front, log_lik)
