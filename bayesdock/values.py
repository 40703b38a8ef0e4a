"""The values the stages pass each other: scan -> :class:`Fit` -> :class:`Labelling` -> :class:`Interpretation`
-> :class:`DockPlan` -> RESULT.json.

Each stage takes values and returns a new one; none changes what it was given.  The one place
that turns them into the ``bayesdock.result/1`` dictionary and back is :mod:`bayesdock.result`
(:func:`~bayesdock.result.to_result`, :func:`~bayesdock.result.fit_from_result`).

A :class:`Component` is frozen and names its family as a field.  It also reads as the RESULT.json
component it stands for (``c["mean"]``, ``"t" in c``, ``c.get("extent")``): the stages' public
functions take the components of a result file or of a script as they come, dictionaries or
values alike, and a component's JSON view is written once, here.  Objects and the dock entry are
still JSON-shaped inside their values (:attr:`Interpretation.objects`, :attr:`DockPlan.dock`); their
own typed fields are the next step (issue #9's note).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FAMILIES", "Extent", "Component", "Fit", "Labelling", "Interpretation", "DockPlan",
           "family_of", "family_of_component", "is_patch", "has_free_thickness"]

#: the component families, as :attr:`Component.family` names them
FAMILIES = ("patch", "gaussian")

@dataclass(frozen=True)
class Extent:
    """A patch's edges (m) from its centre: ``along`` its in-plane direction and ``up``."""

    along: tuple[float, float]
    up: tuple[float, float]

    def as_dict(self) -> dict:
        """``{"along": [lo, hi], "up": [lo, hi]}`` (RESULT.json's ``extent``)."""
        return {"along": [float(v) for v in self.along], "up": [float(v) for v in self.up]}


@dataclass(frozen=True, eq=False)
class Component(Mapping):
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

    # the RESULT.json view (read-only: a stage that needs another component makes a new one)
    def __getitem__(self, key):
        return self._view[key]

    def __iter__(self):
        return iter(self._view)

    def __len__(self):
        return len(self._view)

    def __eq__(self, other):
        if isinstance(other, Component):
            return self._view == other._view and self.family == other.family
        return NotImplemented

    __hash__ = None

    def as_dict(self) -> dict:
        """The RESULT.json component (a new dictionary, nested lists and ``sd`` copied)."""
        return copy.deepcopy(self._view)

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


@dataclass(frozen=True)
class Interpretation:
    """The scene's objects (RESULT.json ``objects``, in order) and how they were found
    (``diagnostics.interpret``)."""

    objects: tuple = ()
    info: Mapping = field(default_factory=dict)


@dataclass(frozen=True)
class DockPlan:
    """The planner's answer: RESULT.json's ``dock`` entry and, for a found target, how its goal's
    standard deviations were made (``diagnostics.goal_sd_method``)."""

    dock: Mapping
    goal_sd_method: str | None = None

    @property
    def found(self) -> bool:
        """Whether a target was found (``dock.found``)."""
        return bool(self.dock.get("found"))
