r"""Priors of the plane mixture, shared by MAP-EM and the RJ sampler.

:class:`PlanePriors` holds every hyperparameter by name, with its meaning and
default; it loads from a TOML file (``bayesdock fit --priors FILE``)::

    [priors]
    gamma = 0.1
    a_expected = 0.15
    kappa_vis = 2.0

The densities (all proper):

* weights :math:`(\pi_0, \pi_1, \dots, \pi_K) \sim \mathrm{Dirichlet}(\alpha)`,
  :math:`\pi_0` the junk's weight;
* sizes :math:`a \sim \mathrm{IG}(s_a, s_a \bar a)` truncated to
  :math:`a \ge a_{crit}`, and likewise :math:`b` (:math:`s_b, \bar b, b_{crit}`).
  :math:`\bar a` is the *expected size* of the paper's §3 (in m², a variance):
  the IG density's mode is :math:`s_a \bar a / (s_a + 1)`, near :math:`\bar a`
  for large :math:`s_a`;
* yaw: the visibility prior :math:`p(\theta \mid \mu) \propto
  \exp\{\kappa_{vis} \cos 2(\theta - \phi(\mu))\}` (see :mod:`bayesdock.plane`);
* means: flat over the data's bounding box (EM) / uniform on it (RJMCMC).

MAP-EM updates (derived in ``docs/derivations.md`` §1, tested in
``tests/unit/test_em.py``), with component sufficient statistics
:math:`N_i = \sum_n h_{in}`, :math:`S_\rho = \sum_n h_{in}\rho_{in}`,
:math:`S_z = \sum_n h_{in} u_z^2`:

.. math::

    a_i = \max\Bigl(a_{crit}, \frac{S_\rho/2 + s_a \bar a}{N_i + s_a + 1}\Bigr), \qquad
    b_i = \max\Bigl(b_{crit}, \frac{S_z/2 + s_b \bar b}{N_i/2 + s_b + 1}\Bigr),

    \pi_i \propto \max(0, N_i + \alpha - 1).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

__all__ = ["PlanePriors", "PatchPriors", "PriorsError", "load_priors", "read_toml", "priors_from_toml"]


class PriorsError(ValueError):
    """A priors file or value is invalid."""


def _f(default, doc, *, positive=True):
    return field(default=default, metadata={"doc": doc, "positive": positive})


@dataclass(frozen=True)
class PlanePriors:
    """Named hyperparameters of the plane mixture (units: metres, m², radians)."""

    gamma: float = _f(0.1, "thickness-to-length aspect of a component, fixed (paper: 0.1)")
    alpha: float = _f(1.0, "Dirichlet concentration of the weights (junk included)")
    a_expected: float = _f(0.15, "expected horizontal size a (m^2, a variance along the plane)")
    a_shape: float = _f(1.0, "shape of the inverse-gamma prior on a (larger = tighter)")
    a_crit: float = _f(4e-4, "lower truncation of a (m^2): a cannot collapse below it")
    b_expected: float = _f(0.05, "expected vertical size b (m^2, a variance along z)")
    b_shape: float = _f(1.0, "shape of the inverse-gamma prior on b")
    b_crit: float = _f(4e-4, "lower truncation of b (m^2)")
    t_expected: float = _f(
        4e-4, "RJMCMC free-thickness family: expected thickness t (m^2, variance along the normal; "
        "4e-4 = (2 cm)^2, the order of a LIDAR's range noise)"
    )
    t_shape: float = _f(2.0, "RJMCMC free-thickness family: shape of the inverse-gamma prior on t")
    t_crit: float = _f(1e-6, "RJMCMC free-thickness family: lower truncation of t (m^2)")
    kappa_vis: float = _f(
        2.0, "concentration of the visibility prior on yaw (0 = off)", positive=False
    )
    junk_scale: float = _f(
        4.0, "junk component: covariance = junk_scale * per-axis data variance"
    )
    junk_weight_init: float = _f(0.05, "initial weight of the junk component in EM")
    k_max: int = _f(
        24, "largest number of object components considered (EM's K search stops earlier, once its criterion "
        "has not improved for 4 K; real rooms need more than 12: benchmarks/real_scans.py --k-max)"
    )
    # RJMCMC hyperpriors (R&G-style hierarchical scales)
    scale_g: float = _f(0.2, "RJMCMC: shape g of the Gamma hyperprior on the IG scales")
    scale_h_rel: float = _f(
        10.0, "RJMCMC: rate h of the Gamma hyperprior, relative: h = scale_h_rel / (shape*expected)"
    )
    k_poisson: float = _f(
        0.0, "RJMCMC: prior of k; 0 = uniform on 1..k_max, > 0 = Poisson(k_poisson) truncated to 1..k_max",
        positive=False,
    )

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise PriorsError(f"prior '{f.name}' must be a finite number, got {v!r}")
            if f.metadata.get("positive", True) and v <= 0:
                raise PriorsError(f"prior '{f.name}' must be > 0, got {v!r}")
            if not f.metadata.get("positive", True) and v < 0:
                raise PriorsError(f"prior '{f.name}' must be >= 0, got {v!r}")
        if self.gamma >= 1.0:
            raise PriorsError(f"prior 'gamma' must be < 1 (a plane is thinner than long), got {self.gamma}")
        if self.junk_weight_init >= 1.0:
            raise PriorsError("prior 'junk_weight_init' must be < 1")
        if int(self.k_max) != self.k_max:
            raise PriorsError(f"prior 'k_max' must be an integer, got {self.k_max}")

    def replace(self, **kw) -> "PlanePriors":
        """A copy with some values changed."""
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        """All values by name."""
        return dataclasses.asdict(self)

    @classmethod
    def describe(cls) -> dict[str, str]:
        """Name -> meaning of every hyperparameter."""
        return {f.name: f.metadata["doc"] for f in fields(cls)}

    @classmethod
    def from_result(cls, d: dict | None) -> "PlanePriors":
        """The priors a result's ``diagnostics.priors`` names; names this family does not have (the
        other family's) are left out, and missing ones take their defaults."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in (d or {}).items() if k in known})

    @classmethod
    def from_dict(cls, d: dict, source: str = "priors") -> "PlanePriors":
        """Build from a mapping, rejecting unknown names."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise PriorsError(f"{source}: unknown prior(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**d)


def read_toml(path: str | Path) -> dict:
    """A priors file's TOML document; :class:`PriorsError` naming the file if it cannot be read."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise PriorsError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise PriorsError(f"{p}: is a directory, expected a TOML file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise PriorsError(f"{p}: not valid TOML ({e})") from None


def priors_from_toml(data: dict, cls=None, source: str = "priors"):
    """Priors from a parsed priors file (keys at top level or under ``[priors]``; ``[target]`` is not a prior)."""
    cls = PlanePriors if cls is None else cls
    d = data.get("priors", {k: v for k, v in data.items() if k != "target"})
    if not isinstance(d, dict):
        raise PriorsError(f"{source}: [priors] must be a table")
    return cls.from_dict(d, source=source)


def load_priors(path: str | Path, cls=None):
    """Load priors from a TOML file (keys at top level or under ``[priors]``; a ``[target]`` table is
    the docking target's, :func:`bayesdock.target.target_from_toml`).

    ``cls``: :class:`PlanePriors` (default) or :class:`PatchPriors` (the patch family's names).
    """
    return priors_from_toml(read_toml(path), cls, str(Path(path)))


@dataclass(frozen=True)
class PatchPriors:
    """Named hyperparameters of the sensor-space patch family (``docs/patch_model.md`` §4).

    The densities (all proper): ``k - 1 ~ Poisson(k_poisson)`` truncated to ``k <= k_max``;
    weights of (junk, components) ``~ Dirichlet(alpha)``; a component's centre uniform over the
    scan's region; its yaw by the visibility prior; its length and height log-normal, truncated
    below by one lattice cell at its range and above by the region; its range variance
    ``t ~ IG(t_shape, beta_t)``, ``beta_t ~ Gamma(scale_g, h)`` with
    ``h = scale_h_rel / (t_shape * t_expected)``; the detection falloff
    ``kappa ~ Exponential(kappa_rate)``.
    """

    k_poisson: float = _f(4.0, "k - 1 ~ Poisson(k_poisson), truncated at k_max")
    k_max: int = _f(24, "largest number of components (a memory bound, not a belief)")
    alpha: float = _f(1.0, "Dirichlet concentration of the weights (junk included)")
    length_median: float = _f(0.6, "median of the log-normal prior on a patch's length along the plane (m)")
    length_log_sd: float = _f(1.0, "sd of log length")
    height_median: float = _f(0.4, "median of the log-normal prior on a patch's height (m)")
    height_log_sd: float = _f(0.7, "sd of log height")
    t_expected: float = _f(4e-4, "expected range-residual variance t (m^2; (2 cm)^2, a LIDAR's range noise)")
    t_shape: float = _f(2.0, "shape of the inverse-gamma prior on t")
    t_crit: float = _f(1e-6, "lower truncation of t (m^2)")
    scale_g: float = _f(0.2, "shape g of the Gamma hyperprior on t's inverse-gamma scale")
    scale_h_rel: float = _f(10.0, "rate of that hyperprior, relative: h = scale_h_rel / (t_shape * t_expected)")
    kappa_vis: float = _f(2.0, "concentration of the visibility prior on yaw (0 = off)", positive=False)
    kappa_rate: float = _f(1.0, "rate of the exponential prior on the detection falloff kappa")
    junk_weight_init: float = _f(0.05, "initial weight of the junk component in EM")

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise PriorsError(f"prior '{f.name}' must be a finite number, got {v!r}")
            if f.metadata.get("positive", True) and v <= 0:
                raise PriorsError(f"prior '{f.name}' must be > 0, got {v!r}")
            if not f.metadata.get("positive", True) and v < 0:
                raise PriorsError(f"prior '{f.name}' must be >= 0, got {v!r}")
        if int(self.k_max) != self.k_max:
            raise PriorsError(f"prior 'k_max' must be an integer, got {self.k_max}")
        if self.junk_weight_init >= 1.0:
            raise PriorsError("prior 'junk_weight_init' must be < 1")

    replace = PlanePriors.replace
    to_dict = PlanePriors.to_dict
    describe = classmethod(PlanePriors.describe.__func__)
    from_dict = classmethod(PlanePriors.from_dict.__func__)
