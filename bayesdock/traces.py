"""The one layer between bayesdock and ArviZ: traces built, read, diagnosed and written.

ArviZ 0.2x (what Python 3.11 gets) and ArviZ 1.x (Python >= 3.12) differ in where things live
(``arviz.from_dict`` / ``InferenceData`` against ``arviz_base.from_dict`` / ``xarray.DataTree``;
``arviz.rhat`` against ``arviz_stats``; plotting in ``arviz_plots``).  The samplers (which build
and diagnose traces) and the reports (which read and draw them) call only these functions, so a
new ArviZ needs changes here only.

Two kinds of callers, two kinds of answer:

* the samplers' :func:`rhat` and :func:`ess` give a float (``nan`` where undefined) and need
  ArviZ (a dependency of the project), as does :func:`psislw` (Pareto-smoothed importance
  weights, for the leave-one-out densities of :mod:`samplers.stacking`);
* the report's :func:`report_rhat`, :func:`report_ess` (the same diagnostics) and
  :func:`trace_arrays` are defensive: a missing ArviZ, another API or an undefined value give
  ``None``, and :func:`plot_trace` raises :class:`ArvizUnavailable`, so the page notes it instead
  of failing.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np

from bayesdock.files import atomic_path

__all__ = [
    "ArvizUnavailable",
    "LOGLIK_NAMES",
    "arviz_major",
    "arviz_version",
    "from_chains",
    "groups",
    "group",
    "posterior_dataset",
    "to_netcdf",
    "from_netcdf",
    "rhat",
    "ess",
    "psislw",
    "report_rhat",
    "report_ess",
    "trace_arrays",
    "plot_trace",
]

#: posterior / sample-stats names taken as "the log-likelihood" of a sweep, in order
LOGLIK_NAMES = ("log_likelihood", "loglik", "log_lik", "loglikelihood", "lp", "log_posterior", "logp")


class ArvizUnavailable(RuntimeError):
    """ArviZ is not importable or lacks an API the caller uses."""


_AZ = None


def _az():
    """ArviZ, imported once and quietly (it warns about its 1.x migration on import)."""
    global _AZ
    if _AZ is None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import arviz
        except Exception as exc:  # noqa: BLE001 - any import failure means "no ArviZ"
            raise ArvizUnavailable(f"ArviZ cannot be imported ({type(exc).__name__})") from exc
        _AZ = arviz
    return _AZ


def arviz_version() -> str | None:
    """The installed ArviZ version, or ``None`` when it cannot be imported."""
    try:
        return str(_az().__version__)
    except ArvizUnavailable:
        return None


@functools.cache
def arviz_major() -> int:
    """ArviZ's major version (0 where it cannot be imported)."""
    try:
        return int(str(arviz_version()).split(".")[0])
    except (TypeError, ValueError):
        return 0


# --------------------------------------------------------------------------
# building and writing (the samplers)
# --------------------------------------------------------------------------


def from_chains(posterior: dict, sample_stats: dict | None = None, attrs: dict | None = None,
                log_likelihood: dict | None = None):
    """ArviZ data from arrays of shape (chains, draws, ...).

    ``log_likelihood``: ArviZ's group of that name (the samplers put each draw's log likelihood of
    the whole scan there, one observation: ``{"scan": (chains, draws)}``).
    Returns an ``InferenceData`` (ArviZ 0.x) or a ``DataTree`` (ArviZ 1.x).
    """
    az = _az()
    groups_in = {"posterior": posterior, "sample_stats": sample_stats, "log_likelihood": log_likelihood}
    kw = {g: {k: np.asarray(v) for k, v in d.items()} for g, d in groups_in.items() if d}
    data = az.from_dict(kw) if arviz_major() >= 1 else az.from_dict(**kw)
    if attrs:
        for g in groups(data):
            group(data, g).attrs.update({k: _attr(v) for k, v in attrs.items()})
    return data


def _attr(v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if v is None:
        return "none"
    return v


def groups(data) -> list[str]:
    """Names of the groups present (``posterior``, ``sample_stats``, ...)."""
    if arviz_major() >= 1:
        return [g.lstrip("/") for g in data.children]
    return list(data.groups())


def group(data, name):
    """Group ``name`` of an ``InferenceData`` / ``DataTree`` (its dataset where the container has one)."""
    if arviz_major() >= 1:
        return data[name].dataset if hasattr(data[name], "dataset") else data[name]
    return getattr(data, name)


def posterior_dataset(data):
    """The posterior group as an ``xarray.Dataset``."""
    g = group(data, "posterior")
    return g.to_dataset() if hasattr(g, "to_dataset") else g


def to_netcdf(data, path) -> None:
    """Write ArviZ data to NetCDF (atomically: a temporary file then a rename)."""
    with atomic_path(path) as tmp:
        data.to_netcdf(tmp if arviz_major() >= 1 else str(tmp))


def from_netcdf(path):
    """Read ArviZ data written by :func:`to_netcdf`."""
    az = _az()
    return az.from_netcdf(path if arviz_major() >= 1 else str(path))


# --------------------------------------------------------------------------
# diagnostics
# --------------------------------------------------------------------------


def _as_2d(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise ValueError(f"expected (chains, draws), got shape {x.shape}")
    return x


def _diagnostic(name: str, x: np.ndarray, **kw) -> float:
    """ArviZ's ``rhat`` or ``ess`` of a (chains, draws) array."""
    az = _az()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if arviz_major() >= 1:
            import arviz_stats

            return float(np.asarray(getattr(arviz_stats, name)(x, chain_axis=0, draw_axis=1, **kw)).ravel()[0])
        return float(getattr(az, name)(az.convert_to_dataset(x), **kw).to_array().values.ravel()[0])


def rhat(x) -> float:
    """Rank-normalised split R-hat of a (chains, draws) array; 1 for a constant array, nan if undefined."""
    x = _as_2d(x)
    if x.shape[1] < 4 or np.all(x == x.flat[0]):
        return float("nan") if not np.all(x == x.flat[0]) else 1.0
    return _diagnostic("rhat", x)


def ess(x, method: str = "bulk") -> float:
    """Bulk (or ``tail``) effective sample size of a (chains, draws) array; the number of draws for a
    constant array, nan with fewer than 4 draws."""
    x = _as_2d(x)
    if x.shape[1] < 4:
        return float("nan")
    if np.all(x == x.flat[0]):
        return float(x.size)
    kw = {"prob": (0.05, 0.95)} if method == "tail" and arviz_major() >= 1 else {}
    return _diagnostic("ess", x, method=method, **kw)


def psislw(log_ratios, r_eff: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Pareto-smoothed importance log weights and the Pareto shape estimate k-hat, by ArviZ.

    Parameters
    ----------
    log_ratios : ndarray of shape (..., S)
        Log importance ratios, the S draws on the last axis (for leave-one-out: minus the
        pointwise log likelihood, one row per point).
    r_eff : float
        Relative efficiency of the draws (ESS / S); it only sets the length of the fitted
        tail, ``ceil(min(S / 5, 3 sqrt(S / r_eff)))``.

    Returns
    -------
    log_weights : ndarray of shape (..., S)
        Smoothed log weights, normalised to sum to one along the last axis.
    khat : ndarray of shape (...)
        The fitted tail's shape; ``inf`` where the tail has 4 or fewer draws (no fit, and the
        weights then are the raw ones).

    Raises
    ------
    ArvizUnavailable
        Without ArviZ, or with ArviZ 1.x, whose ``psislw`` has another signature and sign
        convention that this layer does not call (yet).
    """
    if arviz_major() >= 1:
        raise ArvizUnavailable("ArviZ >= 1 is not wired for psislw in bayesdock.traces")
    az = _az()
    x = np.asarray(log_ratios, dtype=np.float64)
    # ArviZ 0.2x's psislw warns nothing of its own; NumPy warns where a tail is degenerate (its
    # draws all equal to the cut-off): the fit then gives non-finite weights, which callers check
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lw, khat = az.psislw(x, reff=float(r_eff))
    return np.asarray(lw, dtype=np.float64), np.asarray(khat, dtype=np.float64)


def _defensive(diagnostic, x, **kw) -> float | None:
    """``diagnostic(x)`` for the report: ``None`` where the value is undefined (not (chains, draws),
    fewer than 4 draws, non-finite values) or ArviZ is missing or fails."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] < 4 or not np.all(np.isfinite(x)):
        return None
    try:
        val = diagnostic(x, **kw)
    except Exception:  # noqa: BLE001 - a diagnostic that cannot be computed is shown as "—"
        return None
    return val if np.isfinite(val) else None


def report_rhat(x) -> float | None:
    """:func:`rhat` for the report: 1.0 for a constant array, ``None`` where undefined or ArviZ fails."""
    x = np.asarray(x, dtype=float)
    if x.size and np.all(x == x.flat[0]):
        return 1.0
    return _defensive(rhat, x)


def report_ess(x, method: str = "bulk") -> float | None:
    """:func:`ess` for the report: the number of draws for a constant array, ``None`` where undefined."""
    x = np.asarray(x, dtype=float)
    if x.size and np.all(x == x.flat[0]):
        return float(x.size)
    return _defensive(ess, x, method=method)


# --------------------------------------------------------------------------
# reading and drawing (the reports)
# --------------------------------------------------------------------------


def _safe_group(data, name):
    """Group ``name`` as a Dataset, or ``None`` (an absent group or an unknown container)."""
    try:
        if hasattr(data, "groups") and callable(data.groups) and not hasattr(data, "children"):
            if name not in data.groups():
                return None
            return getattr(data, name)
        node = data[name]  # xarray.DataTree (ArviZ 1.x)
        return node.to_dataset() if hasattr(node, "to_dataset") else node
    except Exception:  # noqa: BLE001 - an absent group or an unknown container
        return None


def _as_chains(values) -> np.ndarray | None:
    """A float (chains, draws) array from ``values``, or ``None``."""
    try:
        x = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return None
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim > 2:  # e.g. a pointwise log-likelihood (chain, draw, obs): sum over obs
        x = x.reshape(x.shape[0], x.shape[1], -1).sum(axis=2)
    if x.ndim != 2 or x.shape[1] == 0:
        return None
    return x


def _named_log_likelihood(g) -> np.ndarray | None:
    """The first of :data:`LOGLIK_NAMES` in a group, as (chains, draws)."""
    names = list(getattr(g, "data_vars", {})) if g is not None else []
    for cand in LOGLIK_NAMES:
        if cand in names:
            ll = _as_chains(g[cand].values)
            if ll is not None:
                return ll
    return None


def _log_likelihood(post, stats, ll_group) -> np.ndarray | None:
    ll = _named_log_likelihood(post)
    if ll is None and ll_group is not None:
        names = list(getattr(ll_group, "data_vars", {}))
        if names:
            ll = _as_chains(ll_group[names[0]].values)
    return ll if ll is not None else _named_log_likelihood(stats)


def trace_arrays(data) -> dict[str, np.ndarray]:
    """The ``k`` and log-likelihood draws of ArviZ data.

    Parameters
    ----------
    data : arviz.InferenceData or xarray.DataTree or xarray.Dataset
        The trace.  ``k`` is looked for in the posterior group; the log-likelihood in the
        posterior (the first of :data:`LOGLIK_NAMES`), then the ``log_likelihood`` group (its first
        variable, summed over observations: where the samplers write it), then ``sample_stats``
        (the first of :data:`LOGLIK_NAMES`: traces written before the group was used).

    Returns
    -------
    dict of str to ndarray
        Keys ``"k"`` and/or ``"log_likelihood"`` mapped to (chains, draws) float arrays; empty when
        nothing usable is found.
    """
    out: dict[str, np.ndarray] = {}
    post = _safe_group(data, "posterior")
    if post is None and hasattr(data, "data_vars"):
        post = data
    if post is not None and "k" in getattr(post, "data_vars", {}):
        k = _as_chains(post["k"].values)
        if k is not None:
            out["k"] = k
    ll = _log_likelihood(post, _safe_group(data, "sample_stats"), _safe_group(data, "log_likelihood"))
    if ll is not None:
        out["log_likelihood"] = ll
    return out


def plot_trace(arrays: dict[str, np.ndarray], axes: np.ndarray) -> None:
    """Draw ArviZ's trace plot of ``arrays`` onto existing matplotlib axes.

    Parameters
    ----------
    arrays : dict of str to ndarray
        Variable name to (chains, draws) array.
    axes : ndarray of matplotlib.axes.Axes, shape (len(arrays), 2)
        Axes of a :class:`matplotlib.figure.Figure` (no pyplot state is used).

    Raises
    ------
    ArvizUnavailable
        When ArviZ is missing or its plotting API is not the 0.x one (1.x plots through
        ``arviz_plots``; the caller then draws the traces itself).
    Exception
        Whatever ArviZ raises while plotting; the caller catches it.
    """
    az = _az()
    if arviz_major() >= 1 or not hasattr(az, "plot_trace"):
        raise ArvizUnavailable("ArviZ >= 1 plotting is not wired up; drawn without ArviZ")
    ds = az.convert_to_dataset({k: np.asarray(v) for k, v in arrays.items()})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        az.plot_trace(ds, var_names=list(arrays), axes=axes, compact=False, show=False)
