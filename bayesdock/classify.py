r"""The higher level's classifier (paper §4): a label for every fitted component.

Each component gets a feature vector :math:`f` (:func:`component_features`)
and a posterior over the classes ``wall``, ``box``, ``leg`` and ``error`` (a
clustering error: a box merged with a wall, two objects or two faces of a box
at different yaws in one component, a component on spurious returns):

.. math::

    p(O \mid f) \propto p(O)\, p(f \mid O)^{1/T},

with class-conditional densities :math:`p(f \mid O)` that are Gaussian
mixtures (1–3 full-covariance terms per class, chosen by BIC, shrunk toward
their diagonals) on transformed features, class priors
:math:`p(O)` and a temperature :math:`T \ge 1` that calibrates the Gaussian
tails; all learned from labelled simulated scenes by
``benchmarks/train_classifier.py`` and shipped as ``bayesdock/data/classifier.json``.

Features of component :math:`j` (its points: those it is most responsible
for; :math:`d`, :math:`n` its in-plane direction and horizontal normal):

=================  ==========================================================
``log_a``           log of the fitted horizontal size a (m²)
``log_b``           log of the fitted vertical size b (m²)
``log_n``           log of the number of points
``log_thick``       log sd of the points across the plane (along n)
``log_len``         log of the extent along d (5–95 % quantiles, robust)
``log_height``      log of the vertical extent (5–95 % quantiles)
``log_range``       log of the horizontal range of the mean
``incidence``       angle between the normal and the bearing of the mean (rad)
``log_fill``        log of the fraction of the beams of the component's
                    angular sector (azimuth x elevation) that returned, for the
                    default sensor (16 channels from -15 to 15 deg, 0.5 deg
                    steps) or the sensor given
``skew_n``          skewness of the points along n
``skew_d``          skewness along d
``kurt_n``          excess kurtosis along n (a bimodal spread is < 0)
``z_top``           95th percentile of the points' height (m, sensor frame):
                    boxes and legs end below the sensor, walls rise above it
``bend``            sagitta (m) of a parabola fitted to the offsets across the
                    plane against the position along it, normal toward the
                    robot: about 0 for a plane, negative for a convex
                    cylinder (a bin) seen from outside
=================  ==========================================================

Under RJMCMC (``posterior`` given) the class probabilities of the
representative model's components are averaged over the posterior model set:
every model, weighted by its probability, labels its own components; each
point inherits the class probabilities of the component it belongs to in that
model; a representative component's ``label_probs`` is the model-weighted
average over its points.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from bayesdock.components import component_labels
from bayesdock.em.m_step import mstep_hyper, summarise_fixed
from bayesdock.files import atomic_write_text
from bayesdock.priors import PlanePriors
from bayesdock.recognition import GEOMETRIC_FEATURES, classify_geometric, previous_class_prior, with_class_prior
from bayesdock.result import LABELS, fit_from_result, label_fields
from bayesdock.sensor import DEFAULT_SENSOR
from bayesdock.values import Fit, Labelling, family_of, has_free_thickness  # family_of: also this module's API

__all__ = [
    "FEATURES",
    "DEFAULT_SENSOR",
    "model_set",
    "Classifier",
    "load_classifier",
    "component_features",
    "assign_points",
    "classify_components",
    "features_of",
    "label_fit",
    "label_result",
    "family_of",
    "CLASSIFIER_FILES",
]

FEATURES = ("log_a", "log_b", "log_n", "log_thick", "log_len", "log_height", "log_range", "incidence",
            "log_fill", "skew_n", "skew_d", "kurt_n", "z_top", "bend")


_SCHEMA = "bayesdock.classifier/1"


# ----------------------------------------------------------------------------
# features
# ----------------------------------------------------------------------------


def _moments(v):
    """Skewness and excess kurtosis (0, 0 for fewer than 3 points or no spread)."""
    if v.size < 3:
        return 0.0, 0.0
    c = v - v.mean()
    s2 = float(np.mean(c * c))
    if s2 < 1e-12:
        return 0.0, 0.0
    skew = float(np.mean(c**3)) / s2**1.5
    kurt = float(np.mean(c**4)) / s2**2 - 3.0
    return float(np.clip(skew, -10, 10)), float(np.clip(kurt, -3, 30))


def _bend(t, r, nrm, mu):
    """Sagitta of ``r ≈ c0 + c1 t + c2 t²`` over the half span, sign: normal toward the robot."""
    if t.size < 6:
        return 0.0
    h = 0.5 * _span(t)
    if h < 1e-3:
        return 0.0
    tt = t / h
    A = np.column_stack([np.ones_like(tt), tt, tt * tt])
    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
    sgn = 1.0 if float(nrm @ -np.asarray(mu[:2])) >= 0 else -1.0
    return float(np.clip(sgn * coef[2], -0.5, 0.5))


def _span(v, q=(5.0, 95.0)):
    if v.size == 0:
        return 0.0
    if v.size < 10:
        return float(v.max() - v.min())
    lo, hi = np.percentile(v, q)
    return float(hi - lo)


def component_features(comp: dict, P: np.ndarray, sensor: dict | None = None) -> np.ndarray:
    """Feature vector of one component (order :data:`FEATURES`).

    Parameters
    ----------
    comp : dict
        ``mean``, ``yaw``, ``a``, ``b`` (a RESULT.json component).
    P : ndarray of shape (n, 3)
        The points the component is most responsible for.
    sensor : dict, optional
        ``channels``, ``elev_min_deg``, ``elev_max_deg``, ``hres_deg``
        (default :data:`DEFAULT_SENSOR`).
    """
    s = dict(DEFAULT_SENSOR, **(sensor or {}))
    mu = np.asarray(comp["mean"], dtype=float)
    th = float(comp["yaw"])
    d = np.array([math.cos(th), math.sin(th)])
    nrm = np.array([-d[1], d[0]])
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    n = P.shape[0]
    if n:
        u = P[:, :2] - mu[:2]
        t = u @ d
        r = u @ nrm
        z = P[:, 2]
    else:
        t = r = z = np.zeros(0)
    thick = float(np.std(r)) if n > 1 else 0.0
    rng_xy = float(np.hypot(mu[0], mu[1]))
    bearing = np.array([mu[0], mu[1]]) / max(rng_xy, 1e-9)
    incidence = math.acos(min(1.0, abs(float(bearing @ nrm))))
    # fraction of the sector's beams that returned
    if n:
        az = np.arctan2(P[:, 1], P[:, 0])
        az0 = math.atan2(mu[1], mu[0])
        daz = np.angle(np.exp(1j * (az - az0)))
        el = np.arctan2(P[:, 2], np.hypot(P[:, 0], P[:, 1]))
        hres = math.radians(s["hres_deg"])
        n_az = (float(daz.max() - daz.min()) / hres) + 1.0
        ch = int(s["channels"])
        de = math.radians(s["elev_max_deg"] - s["elev_min_deg"]) / max(ch - 1, 1)
        n_el = (float(el.max() - el.min()) / de) + 1.0 if ch > 1 else 1.0
        fill = n / max(n_az * min(n_el, ch), 1.0)
    else:
        fill = 1e-3
    skew_n, kurt_n = _moments(r)
    skew_d, _ = _moments(t)
    return np.array([
        math.log(max(float(comp["a"]), 1e-8)),
        math.log(max(float(comp["b"]), 1e-8)),
        math.log(max(n, 1)),
        math.log(max(thick, 3e-3)),
        math.log(max(_span(t), 0.01)),
        math.log(max(_span(z), 0.01)),
        math.log(max(rng_xy, 0.05)),
        incidence,
        math.log(min(max(fill, 1e-3), 3.0)),
        skew_n,
        skew_d,
        kurt_n,
        float(np.percentile(z, 95)) if n else 0.0,
        _bend(t, r, nrm, mu),
    ])


def em_equivalent(comp: dict, P: np.ndarray, priors=None) -> dict:
    """The component as MAP-EM would summarise its points: the fixed family's (yaw, a, b).

    The classifier's class-conditionals were learned from MAP-EM components of
    the paper's fixed-thickness family (t = gamma a, inverse-gamma priors on a
    and b centred at the expected sizes), whose a, b and yaw carry that
    family's and those priors' imprint: a small leg's a is mostly prior, its
    yaw the visibility prior's mode.  A free-thickness component from the
    RJ sampler (one with a ``t``) describes the same points differently, so
    before its features are taken it is summarised as EM would: the
    conditional M-steps of ``bayesdock.em`` (yaw by the phasor with the
    visibility prior, then a, repeated to a fixed point; b:
    :func:`bayesdock.em.m_step.summarise_fixed`) on the points it is most
    responsible for, about its mean.  The partition (which points, how
    many components) is the sampler's; only the summary is EM's.
    """
    pr = priors or PlanePriors()
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    n = P.shape[0]
    if n == 0:
        return dict(comp)
    mu = np.asarray(comp["mean"], dtype=float)
    u = P - mu
    sxx, sxy, syy, szz = (float(np.sum(u[:, 0] ** 2)), float(np.sum(u[:, 0] * u[:, 1])),
                          float(np.sum(u[:, 1] ** 2)), float(np.sum(u[:, 2] ** 2)))
    th, a, b = summarise_fixed((sxx, sxy, syy, szz), float(n), (float(mu[0]), float(mu[1])),
                               (float(comp["yaw"]), float(comp["a"])), mstep_hyper(pr))
    return {**comp, "yaw": float(th), "a": float(a), "b": float(b)}


def assign_points(points, components: list[dict], junk_weight: float = 0.05, diagnostics: dict | None = None):
    """Most responsible component per point (-1 = junk) for a list of component dicts."""
    X = np.ascontiguousarray(points, dtype=np.float64)
    if not components:
        return np.full(X.shape[0], -1)
    return component_labels(X, {"components": components, "junk_weight": max(float(junk_weight), 1e-6),
                                "diagnostics": diagnostics or {}})


# ----------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------


class Classifier:
    """Class-conditional Gaussian mixtures with class priors and a temperature.

    Parameters
    ----------
    labels : sequence of str
    densities : dict label -> list of (weight, mean (F,), cov (F, F))
        ``p(f | O)``: a Gaussian mixture per class (one term is a plain Gaussian).
    prior : dict label -> float
    temperature : float
        ``p(O | f) ∝ p(O) p(f | O)^(1/T)``.
    features : sequence of str
    """

    def __init__(self, labels, densities, prior, temperature=1.0, features=FEATURES, meta=None):
        from scipy.linalg import cholesky

        self.labels = tuple(labels)
        self.features = tuple(features)
        self.densities = {c: [(float(w), np.asarray(m, dtype=float), np.asarray(S, dtype=float))
                              for w, m, S in densities[c]] for c in self.labels}
        self.prior = {c: float(prior[c]) for c in self.labels}
        self.temperature = float(temperature)
        self.meta = dict(meta or {})
        self._terms = {}
        for c in self.labels:
            terms = []
            for w, m, S in self.densities[c]:
                L = cholesky(S, lower=True)
                terms.append((math.log(w), m, L, 2.0 * float(np.sum(np.log(np.diag(L))))))
            self._terms[c] = terms

    @property
    def cov(self):
        """Covariance of each class's first mixture term (for checks)."""
        return {c: self.densities[c][0][2] for c in self.labels}

    # -- fitting -----------------------------------------------------------
    @classmethod
    def fit(cls, F, y, labels=LABELS, *, shrink: float = 0.1, prior_power: float = 1.0, temperature=None,
            max_terms: int = 3, seed: int = 0, meta=None):
        """Fit from features ``F`` (n, F) and labels ``y`` (n,) of str.

        Per class a Gaussian mixture of 1..``max_terms`` terms (chosen by BIC;
        scikit-learn's EM, used at training time only), every covariance
        shrunk toward its diagonal by ``shrink`` plus a small ridge; classes
        with few samples lean on the pooled covariance.  Priors are the
        smoothed class frequencies raised to ``prior_power`` and renormalised;
        the temperature maximises the training log likelihood of the labels
        when not given.
        """
        F = np.asarray(F, dtype=float)
        y = np.asarray(y)
        nf = F.shape[1]
        pooled = np.cov(F.T) if F.shape[0] > 1 else np.eye(nf)
        dens, prior = {}, {}

        def regular(S, n):
            wgt = min(1.0, n / (5.0 * nf))
            S = wgt * S + (1 - wgt) * pooled
            S = (1 - shrink) * S + shrink * np.diag(np.diag(S))
            return S + np.eye(nf) * (1e-4 + 1e-3 * np.mean(np.diag(S)))

        for c in labels:
            Fc = F[y == c]
            n = Fc.shape[0]
            terms = None
            if n >= 2:
                terms = [(1.0, Fc.mean(axis=0), regular(np.cov(Fc.T) if n > nf else np.diag(np.var(Fc, axis=0)), n))]
            if n >= 10 * nf and max_terms > 1:
                from sklearn.mixture import GaussianMixture

                best_bic = np.inf
                for m in range(1, max_terms + 1):
                    gm = GaussianMixture(m, covariance_type="full", reg_covar=1e-4, random_state=seed,
                                         n_init=2).fit(Fc)
                    b = gm.bic(Fc)
                    if b < best_bic:
                        best_bic = b
                        terms = [(float(w), mu, regular(S, n * w))
                                 for w, mu, S in zip(gm.weights_, gm.means_, gm.covariances_, strict=True)]
            if terms is None:
                terms = [(1.0, F.mean(axis=0) if n == 0 else Fc[0], pooled + np.eye(nf) * 1e-3)]
            dens[c] = terms
            prior[c] = (n + 1.0) ** prior_power
        z = sum(prior.values())
        prior = {c: v / z for c, v in prior.items()}
        model = cls(labels, dens, prior, 1.0, meta=meta)
        if temperature is None:
            best_t, best_ll = 1.0, -np.inf
            idx = np.array([model.labels.index(c) for c in y])
            for T in np.exp(np.linspace(0.0, math.log(20.0), 40)):
                model.temperature = float(T)
                P = model.predict_proba(F)
                ll = float(np.sum(np.log(np.maximum(P[np.arange(len(idx)), idx], 1e-300))))
                if ll > best_ll:
                    best_t, best_ll = float(T), ll
            model.temperature = best_t
        else:
            model.temperature = float(temperature)
        return model

    # -- prediction --------------------------------------------------------
    def log_density(self, F) -> np.ndarray:
        """``log p(f | O)`` per class, shape (n, n_classes)."""
        from scipy.linalg import solve_triangular
        from scipy.special import logsumexp

        F = np.atleast_2d(np.asarray(F, dtype=float))
        out = np.empty((F.shape[0], len(self.labels)))
        for i, c in enumerate(self.labels):
            parts = []
            for lw, m, L, logdet in self._terms[c]:
                z = solve_triangular(L, (F - m).T, lower=True)
                parts.append(lw - 0.5 * (np.sum(z * z, axis=0) + logdet + F.shape[1] * math.log(2 * math.pi)))
            out[:, i] = logsumexp(np.array(parts), axis=0)
        return out

    def predict_proba(self, F) -> np.ndarray:
        """Class probabilities, shape (n, n_classes) in the order of :attr:`labels`."""
        lp = self.log_density(F) / self.temperature + np.log([self.prior[c] for c in self.labels])
        lp -= lp.max(axis=1, keepdims=True)
        p = np.exp(lp)
        return p / p.sum(axis=1, keepdims=True)

    # -- storage -----------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-ready dictionary (schema ``bayesdock.classifier/1``)."""
        return {"schema": _SCHEMA, "features": list(self.features), "labels": list(self.labels),
                "temperature": self.temperature,
                "classes": {c: {"prior": self.prior[c],
                                "terms": [{"weight": w, "mean": m.tolist(), "cov": S.tolist()}
                                          for w, m, S in self.densities[c]]} for c in self.labels},
                "meta": self.meta}

    @classmethod
    def from_dict(cls, d: dict) -> "Classifier":
        """Inverse of :meth:`to_dict`."""
        if d.get("schema") != _SCHEMA:
            raise ValueError(f"not a bayesdock classifier (schema {d.get('schema')!r})")
        if tuple(d["features"]) != FEATURES:
            raise ValueError(f"classifier features {d['features']} do not match this version's {FEATURES}")
        cl = d["classes"]
        dens = {c: [(t["weight"], t["mean"], t["cov"]) for t in cl[c]["terms"]] for c in d["labels"]}
        return cls(d["labels"], dens, {c: cl[c]["prior"] for c in d["labels"]}, d.get("temperature", 1.0),
                   d["features"], d.get("meta"))

    def save(self, path) -> Path:
        """Write the model as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n")
        return path


#: the shipped classifier of each component family (trained by ``benchmarks/train_classifier.py --family``)
CLASSIFIER_FILES = {"gaussian": "data/classifier.json", "patch": "data/classifier_patch.json"}


@lru_cache(maxsize=4)
def _load_packaged(family: str = "gaussian") -> Classifier:
    txt = resources.files("bayesdock").joinpath(CLASSIFIER_FILES[family]).read_text()
    return Classifier.from_dict(json.loads(txt))


def load_classifier(path=None, family: str = "gaussian") -> Classifier:
    """The shipped classifier of a component family (:data:`CLASSIFIER_FILES`) or one from ``path``."""
    if path is None:
        return _load_packaged(family)
    return Classifier.from_dict(json.loads(Path(path).read_text()))


# ----------------------------------------------------------------------------
# labelling
# ----------------------------------------------------------------------------


def features_of(points, components: list[dict], labels, diagnostics=None, sensor: dict | None = None) -> np.ndarray:
    """Feature rows (K, F) of the components, given each point's component (``labels``, -1 junk).

    A free-thickness component (one with ``t``) is summarised as EM's fixed
    family first (:func:`em_equivalent`), as at training time; a patch (``family: patch``) keeps
    its own sizes (the patch classifier is trained on them).
    """
    X = np.asarray(points, dtype=float)
    if family_of(components) == "patch":
        return np.array([component_features(c, X[labels == j], sensor)
                         for j, c in enumerate(components)]).reshape(len(components), -1)
    pri = None
    if any(has_free_thickness(c) for c in components):
        pri = PlanePriors.from_result((diagnostics or {}).get("priors"))
    return np.array([component_features(em_equivalent(c, X[labels == j], pri) if has_free_thickness(c) else c,
                                        X[labels == j],
                                        sensor) for j, c in enumerate(components)]).reshape(len(components), -1)


def classify_components(points, components: list[dict], labels=None, *, classifier: Classifier | None = None,
                        sensor: dict | None = None, junk_weight: float = 0.05, diagnostics=None, box_sides=None,
                        previous=None, geoms=None, box_target=None):
    """Class probabilities of each component, shape (K, 4) in the order of :data:`LABELS`.

    ``labels`` (per point, -1 junk) are computed from the components when not given.  Patches
    are labelled from their geometry (:mod:`bayesdock.recognition`; ``box_sides`` the box class's
    side range, ``box_target`` the target's ``(W, D, H, tolerance)`` where the user named one)
    unless a ``classifier`` is given; Gaussian components by the learned classifier.
    ``previous``: the last scan's components carried into this frame; their class probabilities
    are the matching patches' priors (:func:`bayesdock.recognition.previous_class_prior`).  ``geoms``:
    the patches' :func:`bayesdock.recognition.geometries`, where the caller has them.
    """
    X = np.asarray(points, dtype=float)
    if not components:
        return np.zeros((0, len(LABELS))), np.full(X.shape[0], -1)
    if labels is None:
        labels = assign_points(X, components, junk_weight, diagnostics)
    if classifier is None and family_of(components) == "patch":
        P = classify_geometric(X, components, labels, diagnostics, box_sides=box_sides, geoms=geoms,
                               box_target=box_target)
        return with_class_prior(P, previous_class_prior(components, previous)), labels
    clf = classifier or load_classifier(family=family_of(components))
    P = clf.predict_proba(features_of(X, components, labels, diagnostics, sensor))
    order = [clf.labels.index(c) for c in LABELS]
    return P[:, order], labels


def label_fit(fit: Fit, X, posterior=None, *, classifier: Classifier | None = None, sensor: dict | None = None,
              box_sides=None, previous=None, labels=None, geoms=None, box_target=None) -> Labelling:
    """The class probabilities of a fit's components: a new :class:`~bayesdock.values.Labelling`.

    For ``posterior=None`` (EM) from the fit's components alone; for a posterior with
    ``model_set()`` the probabilities are averaged over its models (see the module doc).
    ``labels``, ``geoms``: each point's component and the components' geometry, where the caller
    has them; the other options are :func:`classify_components`'.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    comps = list(fit.components)
    diag = fit.diagnostics
    opts = {"classifier": classifier, "sensor": sensor, "diagnostics": diag, "box_sides": box_sides,
            "previous": previous, "box_target": box_target}
    P, lab = classify_components(X, comps, labels, junk_weight=fit.junk_weight, geoms=geoms, **opts)
    method = "em"
    models = model_set(posterior)
    if models and comps:
        P = _model_set_average(X, P, lab, models, opts)
        method = f"posterior model set ({len(models)} models)"
    if classifier is None and family_of(comps) == "patch":
        info = {"labels_from": method, "features": list(GEOMETRIC_FEATURES),
                "model": "geometric: class likelihoods from physical extents (bayesdock/recognition.py)"}
    else:
        info = {"labels_from": method, "features": list(FEATURES),
                "model": "Gaussian-mixture class-conditionals, bayesdock/" + CLASSIFIER_FILES[family_of(comps)]}
    return Labelling(P, info)


def _model_set_average(X, P, lab, models, opts):
    """The representative components' class probabilities averaged over the model set: each model
    labels its own components, each point inherits its component's, each representative component
    takes the model-weighted mean over its points (components no model covers keep ``P``)."""
    acc = np.zeros_like(P)
    wsum = np.zeros(P.shape[0])
    for w, mcomps, mjunk in models:
        Pm, labm = classify_components(X, mcomps, junk_weight=mjunk, **opts)
        for j in range(P.shape[0]):
            sel = lab == j
            if not sel.any():
                continue
            lm = labm[sel]
            inm = lm >= 0
            if not inm.any():
                continue
            acc[j] += w * Pm[lm[inm]].mean(axis=0) * inm.mean()
            wsum[j] += w * inm.mean()
    ok = wsum > 0
    P = P.copy()
    P[ok] = acc[ok] / wsum[ok, None]
    return P


def label_result(res: dict, X, posterior=None, **options) -> dict:
    """:func:`label_fit` for a RESULT.json dictionary: fills every component's ``label`` and
    ``label_probs`` and ``diagnostics.classifier``, in place (for scripts that hold a result file;
    the pipeline passes values).  ``options``: :func:`label_fit`'s."""
    lab = label_fit(fit_from_result(res), X, posterior, **options)
    for c, p in zip(res.get("components") or [], lab.probs, strict=True):
        c.update(label_fields(p))
    res.setdefault("diagnostics", {})["classifier"] = dict(lab.classifier)
    return res


def model_set(posterior):
    """``[(weight, components, junk_weight)]`` of a posterior's model set; [] for None or on failure."""
    if posterior is None or not hasattr(posterior, "model_set"):
        return []
    try:
        ms = list(posterior.model_set())
    except Exception:  # noqa: BLE001 - a posterior without a usable model set labels from the MAP model
        return []
    out = []
    for m in ms:
        p = float(getattr(m, "probability", 0.0))
        if p <= 0:
            continue
        comps = m.components()
        out.append((p, comps, float(getattr(m, "junk_weight", 0.05))))
    z = sum(w for w, _, _ in out)
    return [(w / z, c, j) for w, c, j in out] if z > 0 else []
