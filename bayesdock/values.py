"""The values the stages pass each other: scan -> :class:`Fit` -> :class:`Labelling` -> :class:`Interpretation`
-> :class:`DockPlan` -> RESULT.json.

Each stage takes values and returns a new one; none changes what it was given.  The one place
that turns them into the ``bayesdock.result/1`` dictionary and back is :mod:`bayesdock.result`
(:func:`~bayesdock.result.to_result`, :func:`~bayesdock.result.fit_from_result`, ...).

Every value that stands for an entry of RESULT.json is frozen, holds its fields typed and also
reads as that entry (a read-only mapping: ``c["mean"]``, ``"t" in c``, ``o.get("faces")``): the
stages' public functions take the entries of a result file or of a script as they come,
dictionaries or values alike (``from_mapping``), and an entry's JSON view is written once, here
(``as_dict``: a new dictionary).  A :class:`Component` names its family as a field; a scene's
objects are :class:`SceneObject` values (their vertical faces :class:`Face` values, their match in each
model of the posterior model set :class:`ModelFaces`, the planner's verdict on them a
:class:`TargetCheck`), and the dock entry is a :class:`Dock` (goal and its sd a :class:`Pose`
each, the move a :class:`Command`, the face docked at a :class:`DockFace`).  Keys that a value
does not type (a face's ``bottom_seen``, a script's own keys) travel in its ``extra``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

__all__ = ["FAMILIES", "Extent", "Component", "Fit", "Labelling", "Face", "ModelFaces", "TargetCheck", "SceneObject",
           "Interpretation", "Pose", "Command", "FaceSD", "Tolerance", "DockFace", "Dock", "DockPlan", "family_of",
           "family_of_component", "is_patch", "has_free_thickness"]

#: the component families, as :attr:`Component.family` names them
FAMILIES = ("patch", "gaussian")


def _json(v):
    """A field's RESULT.json form: values as their entries, tuples as lists, mappings copied."""
    if isinstance(v, _Entry):
        return v.as_dict()
    if isinstance(v, (tuple, list)):
        return [_json(x) for x in v]
    if isinstance(v, Mapping):
        return {k: _json(x) for k, x in v.items()}
    return v


class _Entry(Mapping):
    """A frozen value that also reads as its RESULT.json entry (read-only; made once, by ``_entry``).

    A subclass is a frozen dataclass (``eq=False``) that names its entry's keys in RESULT.json's
    order (``_KEYS``), the keys written even where the field is None (``_ALWAYS``; any other field
    left None is left out) and how a field is made from what a script gives (``_MAKE``: field ->
    function, e.g. a list of floats -> a tuple).  Where it has an ``extra`` field, the keys it does
    not type are kept there (a copy) and written at their place in ``_KEYS``, else after it.
    Two values are equal where their entries are.
    """

    _KEYS: ClassVar[tuple[str, ...]] = ()
    _ALWAYS: ClassVar[frozenset] = frozenset()
    _MAKE: ClassVar[dict] = {}

    def __post_init__(self):
        for name, make in self._MAKE.items():
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, make(v))
        if "extra" in self._names():
            extra = copy.deepcopy(dict(self.extra or {}))  # the value's own, not the caller's
            if set(extra) & set(self._typed()):
                raise ValueError(f"extra keys {sorted(set(extra) & set(self._typed()))} are fields")
            object.__setattr__(self, "extra", extra)
        object.__setattr__(self, "_view", self._entry())

    def _entry(self) -> dict:
        typed, extra = self._typed(), getattr(self, "extra", None) or {}
        view = {}
        for k in self._KEYS:
            if k in typed:
                v = getattr(self, k)
                if v is not None or k in self._ALWAYS:
                    view[k] = _json(v)
            elif k in extra:
                view[k] = copy.deepcopy(extra[k])
        for k, v in extra.items():
            if k not in view:
                view[k] = copy.deepcopy(v)
        return view

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.init)

    @classmethod
    def _typed(cls) -> tuple[str, ...]:
        return tuple(n for n in cls._names() if n != "extra")

    @classmethod
    def from_mapping(cls, d: Mapping):
        """The value of a RESULT.json entry (or a value of this class, returned as it is).

        The keys the class types become its fields (made as ``_MAKE`` says); where it has an
        ``extra``, the others go there (else they are dropped).  ValueError where a field the
        class needs is missing or unusable.
        """
        if isinstance(d, cls):
            return d
        typed = cls._typed()
        try:
            kw = {k: d[k] for k in typed if k in d}
            if "extra" in cls._names():
                kw["extra"] = {k: v for k, v in d.items() if k not in typed}
            return cls(**kw)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ValueError(f"not a {cls.__name__} ({e!r}): {dict(d)!r:.200}") from None

    # the RESULT.json view (read-only: a stage that needs another value makes a new one)
    def __getitem__(self, key):
        return self._view[key]

    def __iter__(self):
        return iter(self._view)

    def __len__(self):
        return len(self._view)

    def __eq__(self, other):
        if isinstance(other, _Entry) and type(other) is type(self):
            return self._view == other._view
        return NotImplemented

    __hash__ = None

    def as_dict(self) -> dict:
        """The RESULT.json entry (a new dictionary, everything nested in it copied)."""
        return copy.deepcopy(self._view)


def _floats(v) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _ints(v) -> tuple[int, ...]:
    return tuple(int(x) for x in v)


def _strs(v) -> tuple[str, ...]:
    return tuple(str(x) for x in v)


def _bounds(v) -> tuple:
    """An interval whose ends may be None (unbounded)."""
    return tuple(None if x is None else float(x) for x in v)


def _copied(v) -> dict:
    return copy.deepcopy(dict(v))


@dataclass(frozen=True)
class Extent:
    """A patch's edges (m) from its centre: ``along`` its in-plane direction and ``up``."""

    along: tuple[float, float]
    up: tuple[float, float]

    def as_dict(self) -> dict:
        """``{"along": [lo, hi], "up": [lo, hi]}`` (RESULT.json's ``extent``)."""
        return {"along": [float(v) for v in self.along], "up": [float(v) for v in self.up]}


@dataclass(frozen=True, eq=False)
class Component(_Entry):
    """One fitted component of either family (``CONTRACT.md``'s component, without its label).

    ``t``: the thickness variance (m²) of a patch or of a free-thickness Gaussian component; None
    for the paper's fixed family (t = gamma a).  ``extent``: a patch's edges (None for a Gaussian
    component, whose extents are ±√(3a), ±√(3b)).  ``sd``: posterior standard deviations of the
    parameters where a sampler gave them.
    """

    family: str
    mean: tuple[float, float, float]
    yaw: float
    a: float
    b: float
    weight: float
    t: float | None = None
    extent: Extent | None = None
    sd: Mapping | None = None
    _view: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"unknown component family {self.family!r} (use {' or '.join(FAMILIES)})")
        view = {"mean": [float(v) for v in self.mean], "yaw": float(self.yaw), "a": float(self.a),
                "b": float(self.b), "weight": float(self.weight)}
        if self.family == "patch":
            view["family"] = "patch"
        if self.t is not None:
            view["t"] = float(self.t)
        if self.extent is not None:
            view["extent"] = self.extent.as_dict()
        if self.sd is not None:
            object.__setattr__(self, "sd", copy.deepcopy(dict(self.sd)))  # the value's own, not the caller's
            view["sd"] = self.sd
        object.__setattr__(self, "_view", view)

    @classmethod
    def from_mapping(cls, c: Mapping) -> Component:
        """A component from a RESULT.json component (or a value, returned as it is).

        A patch given by its ``extent`` alone takes ``a``, ``b`` from it ((hi - lo)² / 12, as
        ``CONTRACT.md`` defines them); ``weight`` missing is NaN.
        """
        if isinstance(c, Component):
            return c
        try:
            ext = c.get("extent")
            extent = None if not ext else Extent(tuple(float(v) for v in ext["along"]),
                                                 tuple(float(v) for v in ext["up"]))
            mean = tuple(float(v) for v in c["mean"])
            # a patch given by its edges alone: a and b are its uniform-equivalent variances
            a = float(c["a"]) if "a" in c or extent is None else (extent.along[1] - extent.along[0]) ** 2 / 12.0
            b = float(c["b"]) if "b" in c or extent is None else (extent.up[1] - extent.up[0]) ** 2 / 12.0
            return cls(family=family_of_component(c), mean=mean, yaw=float(c["yaw"]), a=a, b=b,
                       weight=float(c.get("weight", math.nan)),
                       t=None if c.get("t") is None else float(c["t"]), extent=extent, sd=c.get("sd"))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"not a component ({e!r}): {dict(c)!r:.200}") from None


def family_of_component(c: Mapping) -> str:
    """A component's family: the field of a value, the ``family`` key of a RESULT.json component
    (absent: the paper's Gaussian, as ``bayesdock.result/1`` writes it)."""
    if isinstance(c, Component):
        return c.family
    return "patch" if c.get("family") == "patch" else "gaussian"


def family_of(components) -> str:
    """``"patch"`` when the components are sensor-space patches, else ``"gaussian"``."""
    return "patch" if any(family_of_component(c) == "patch" for c in components or []) else "gaussian"


def is_patch(components) -> bool:
    """Whether any of the components is a patch (a list of one family: whether they are)."""
    return family_of(components) == "patch"


def has_free_thickness(c: Mapping) -> bool:
    """Whether a component carries its own thickness ``t`` (a patch, or a free-thickness Gaussian)."""
    return (c.t is not None) if isinstance(c, Component) else ("t" in c)


@dataclass(frozen=True)
class Fit:
    """What a fit (EM or RJMCMC) hands the stages: the representative model and the k posterior.

    ``components``: the representative model (EM: the MAP fit; RJMCMC: the most probable model of
    the posterior model set).  ``diagnostics``: the fit's own (the stages add theirs to the result,
    not here).
    """

    method: str
    n_points: int
    components: tuple[Component, ...]
    k_map: int
    k_posterior: Mapping
    junk_weight: float
    diagnostics: Mapping = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "components", tuple(Component.from_mapping(c) for c in self.components))

    @property
    def family(self) -> str:
        """The components' family (:data:`FAMILIES`)."""
        return family_of(self.components)


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Labelling:
    """The classifier's answer: class probabilities (K, 4) of the components, in the order of
    :data:`bayesdock.result.LABELS`, and how they were made (``diagnostics.classifier``)."""

    probs: np.ndarray
    classifier: Mapping = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "probs", _frozen(self.probs).reshape(-1, 4))


@dataclass(frozen=True, eq=False)
class Face(_Entry):
    """A vertical face of a wall or a box (an entry of RESULT.json's ``objects[i]["faces"]``).

    The line fit (:func:`bayesdock.interpret.fit_piece`): ``center`` (3,) the middle of its visible
    extent, ``yaw`` in [0, pi), ``normal`` (3,) toward the robot, ``width``, ``height``, ``n_points``,
    the ``components`` it holds, and the scatter the planner's ``goal_sd`` reads (``sd_offset``
    across the face, ``sd_yaw``, ``sd_along``).  From the patches' edges (patch family):
    ``z_bottom``, ``z_top``, ``top_seen``, ``cell_along``, ``cell_up`` (one lattice cell along and
    up), ``height_above_floor`` (where a floor was found), ``top_interval``, ``bottom_interval``
    (where the edges can lie; None: unbounded).  From the ends' view (boxes): ``end_status``
    (``"seen"`` or ``"hidden"`` for the ends at ``center -/+ width/2`` along the yaw) and
    ``width_complete`` (both seen).  ``extra``: the keys not typed here (``bottom_seen``,
    ``column_spacing``; a Gaussian fit's ``kept_ends``, its outermost inliers; a script's own).
    """

    center: tuple[float, float, float]
    yaw: float
    width: float
    normal: tuple[float, float, float] | None = None
    height: float | None = None
    n_points: int | None = None
    components: tuple[int, ...] | None = None
    sd_offset: float | None = None
    sd_yaw: float | None = None
    sd_along: float | None = None
    z_bottom: float | None = None
    z_top: float | None = None
    top_seen: bool | None = None
    cell_along: float | None = None
    cell_up: float | None = None
    height_above_floor: float | None = None
    top_interval: tuple | None = None
    bottom_interval: tuple | None = None
    end_status: tuple[str, ...] | None = None
    width_complete: bool | None = None
    extra: Mapping = field(default_factory=dict)

    _KEYS: ClassVar = ("center", "yaw", "normal", "width", "kept_ends", "height", "n_points", "components",
                       "sd_offset", "sd_yaw", "sd_along", "z_bottom", "z_top", "top_seen", "bottom_seen",
                       "cell_along", "cell_up", "column_spacing", "height_above_floor", "top_interval",
                       "bottom_interval", "end_status", "width_complete")
    _MAKE: ClassVar = {"center": _floats, "yaw": float, "width": float, "normal": _floats, "height": float,
                       "n_points": int, "components": _ints, "sd_offset": float, "sd_yaw": float,
                       "sd_along": float, "z_bottom": float, "z_top": float, "top_seen": bool,
                       "cell_along": float, "cell_up": float, "height_above_floor": float,
                       "top_interval": _bounds, "bottom_interval": _bounds, "end_status": _strs,
                       "width_complete": bool}


def _faces(v) -> tuple[Face, ...]:
    return tuple(Face.from_mapping(f) for f in v)


@dataclass(frozen=True, eq=False)
class ModelFaces(_Entry):
    """An object's match in one model of the posterior model set: the model's ``weight`` and the
    matching object's ``faces`` there (RESULT.json ``model_faces``; the planner's ``goal_sd``)."""

    weight: float
    faces: tuple[Face, ...]

    _KEYS: ClassVar = ("weight", "faces")
    _ALWAYS: ClassVar = frozenset(_KEYS)
    _MAKE: ClassVar = {"weight": float, "faces": _faces}


@dataclass(frozen=True, eq=False)
class TargetCheck(_Entry):
    """The planner's verdict on an object of the target's kind (RESULT.json ``objects[i]["target"]``):
    the target's ``rule``, whether the object is ``consistent`` with it and ``why``, the faces it
    may be docked at (``front_faces``) and, for a box against a target size, how well it fits
    (``log_likelihood``, :func:`bayesdock.target.size_consistency`)."""

    rule: str
    consistent: bool
    why: str
    front_faces: tuple[int, ...] = ()
    log_likelihood: float | None = None

    _KEYS: ClassVar = ("rule", "consistent", "why", "front_faces", "log_likelihood")
    _ALWAYS: ClassVar = frozenset(("rule", "consistent", "why", "front_faces"))
    _MAKE: ClassVar = {"rule": str, "consistent": bool, "why": str, "front_faces": _ints, "log_likelihood": float}


#: the object kinds of a scene
KINDS = ("wall", "box", "leg")


@dataclass(frozen=True, eq=False)
class SceneObject(_Entry):
    """One object of the scene (an entry of RESULT.json's ``objects``; ``CONTRACT.md``).

    ``kind`` (:data:`KINDS`), ``center`` (3,) where its points are, ``yaw`` in [0, pi) (None for a
    leg), ``probability`` of existing as that kind, the ``components`` it is made of, ``n_points``,
    ``extent`` (a wall's ``[length, height]``, a box's ``[face widths..., height]``, a leg's
    ``[diameter, height]``) and, for walls and boxes, its ``faces``.  Under RJMCMC:
    ``probability_map_model`` (its probability in the representative model) and ``model_faces``
    (its match in each model of the model set).  ``target``: the planner's verdict where a result
    holds one (the pipeline's objects carry none: the verdicts are the plan's,
    :attr:`DockPlan.targets`).  ``extra``: a script's own keys.
    """

    kind: str
    center: tuple[float, float, float]
    yaw: float | None = None
    probability: float = 0.0
    components: tuple[int, ...] = ()
    n_points: int | None = None
    extent: tuple[float, ...] | None = None
    faces: tuple[Face, ...] | None = None
    probability_map_model: float | None = None
    model_faces: tuple[ModelFaces, ...] | None = None
    target: TargetCheck | None = None
    extra: Mapping = field(default_factory=dict)

    _KEYS: ClassVar = ("kind", "center", "yaw", "probability", "components", "n_points", "extent", "faces",
                       "probability_map_model", "model_faces", "target")
    _ALWAYS: ClassVar = frozenset(("kind", "center", "yaw", "probability", "components"))
    _MAKE: ClassVar = {"kind": str, "center": _floats, "yaw": float, "probability": float, "components": _ints,
                       "n_points": int, "extent": _floats, "faces": _faces, "probability_map_model": float,
                       "model_faces": lambda v: tuple(ModelFaces.from_mapping(m) for m in v),
                       "target": TargetCheck.from_mapping}


@dataclass(frozen=True)
class Interpretation:
    """The scene's objects (RESULT.json ``objects``, in order; :class:`SceneObject` values, made from
    mappings where given those) and how they were found (``diagnostics.interpret``)."""

    objects: tuple[SceneObject, ...] = ()
    info: Mapping = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "objects", tuple(SceneObject.from_mapping(o) for o in self.objects))


@dataclass(frozen=True, eq=False)
class Pose(_Entry):
    """A pose in the scan's frame (``{"x", "y", "yaw"}``: m, m, rad), or the standard deviations
    of one (RESULT.json ``dock.goal``, ``dock.goal_sd``)."""

    x: float
    y: float
    yaw: float

    _KEYS: ClassVar = ("x", "y", "yaw")
    _ALWAYS: ClassVar = frozenset(_KEYS)
    _MAKE: ClassVar = {"x": float, "y": float, "yaw": float}


@dataclass(frozen=True, eq=False)
class Command(_Entry):
    """The move from the current pose (heading +y): ``turn``, drive ``forward``, ``final_turn``
    (RESULT.json ``dock.command``; :func:`bayesdock.motion.command_to`)."""

    turn: float
    forward: float
    final_turn: float

    _KEYS: ClassVar = ("turn", "forward", "final_turn")
    _ALWAYS: ClassVar = frozenset(_KEYS)
    _MAKE: ClassVar = {"turn": float, "forward": float, "final_turn": float}


@dataclass(frozen=True, eq=False)
class FaceSD(_Entry):
    """The goal's standard deviations (m) ``along`` the face docked at and ``across`` it."""

    along: float
    across: float

    _KEYS: ClassVar = ("along", "across")
    _ALWAYS: ClassVar = frozenset(_KEYS)
    _MAKE: ClassVar = {"along": float, "across": float}


@dataclass(frozen=True, eq=False)
class Tolerance(_Entry):
    """A docking tolerance: ``m`` metres and ``deg`` degrees."""

    m: float
    deg: float

    _KEYS: ClassVar = ("m", "deg")
    _ALWAYS: ClassVar = frozenset(_KEYS)
    _MAKE: ClassVar = {"m": float, "deg": float}


@dataclass(frozen=True, eq=False)
class DockFace(_Entry):
    """The face docked at (RESULT.json ``dock.face``): ``center``, ``normal``, ``yaw``, ``width`` and,
    for a face seen in part and extended to the target's width from its seen end, which end
    (``anchored``: ``"-"`` or ``"+"`` along the yaw) and the ``seen_width``."""

    center: tuple[float, float, float]
    normal: tuple[float, float, float] | None
    yaw: float
    width: float | None
    anchored: str | None = None
    seen_width: float | None = None

    _KEYS: ClassVar = ("center", "normal", "yaw", "width", "anchored", "seen_width")
    _ALWAYS: ClassVar = frozenset(("center", "normal", "yaw", "width"))
    _MAKE: ClassVar = {"center": _floats, "normal": _floats, "yaw": float, "width": float, "anchored": str,
                       "seen_width": float}


@dataclass(frozen=True, eq=False)
class Dock(_Entry):
    """RESULT.json's ``dock`` entry: the planner's answer.

    Always: ``found``, the target's index in the objects (``object``), its ``probability``, the
    ``goal`` and ``goal_sd`` (:class:`Pose`), the ``command`` (None where nothing was found) and,
    where nothing was, the ``reason``.  A planned dock adds the ``standoff``, the target's
    ``target`` kind, ``rule`` and ``target_spec``, ``goal_sd_face`` (:class:`FaceSD`), the
    chance of a goal within ``goal_tolerance`` (``p_goal_within``), ``preferred`` (kept on the
    face the last plan chose) and the ``face`` docked at (None for a leg).  A refusal of a target
    seen says which object it was (``candidate``).  ``extra``: a script's own keys.
    """

    found: bool = False
    object: int | None = None
    probability: float = 0.0
    goal: Pose | None = None
    goal_sd: Pose | None = None
    command: Command | None = None
    reason: str | None = None
    standoff: float | None = None
    target: str | None = None
    rule: str | None = None
    target_spec: Mapping | None = None
    candidate: int | None = None
    goal_sd_face: FaceSD | None = None
    p_goal_within: float | None = None
    goal_tolerance: Tolerance | None = None
    preferred: bool | None = None
    face: DockFace | None = None
    extra: Mapping = field(default_factory=dict)

    _KEYS: ClassVar = ("found", "object", "probability", "goal", "goal_sd", "command", "reason", "standoff",
                       "target", "rule", "target_spec", "candidate", "goal_sd_face", "p_goal_within",
                       "goal_tolerance", "preferred", "face")
    _ALWAYS: ClassVar = frozenset(("found", "object", "probability", "goal", "goal_sd", "command", "reason"))
    _MAKE: ClassVar = {"found": bool, "object": int, "probability": float, "goal": Pose.from_mapping,
                       "goal_sd": Pose.from_mapping, "command": Command.from_mapping, "reason": str,
                       "standoff": float, "target": str, "rule": str, "target_spec": _copied, "candidate": int,
                       "goal_sd_face": FaceSD.from_mapping, "p_goal_within": float,
                       "goal_tolerance": Tolerance.from_mapping, "preferred": bool, "face": DockFace.from_mapping}


@dataclass(frozen=True)
class DockPlan:
    """The planner's answer: RESULT.json's ``dock`` entry (a :class:`Dock`, made from a mapping where
    given one), for a found target how its goal's standard deviations were made
    (``diagnostics.goal_sd_method``), and the verdict on each object planned from (``targets``, in
    the objects' order: a :class:`TargetCheck` for each object of the target's kind, else None;
    RESULT.json writes it as the object's ``target``)."""

    dock: Dock
    goal_sd_method: str | None = None
    targets: tuple[TargetCheck | None, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "dock", Dock.from_mapping(self.dock))
        object.__setattr__(self, "targets", tuple(None if t is None else TargetCheck.from_mapping(t)
                                                  for t in self.targets))

    @property
    def found(self) -> bool:
        """Whether a target was found (``dock.found``)."""
        return self.dock.found
