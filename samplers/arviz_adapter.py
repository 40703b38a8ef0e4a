"""The one thin layer between bayesdock and ArviZ.

ArviZ 0.2x (what Python 3.11 gets) and ArviZ 1.x (Python >= 3.12) differ in
where things live (``arviz.from_dict`` / ``InferenceData`` against
``arviz_base.from_dict`` / ``xarray.DataTree``; ``arviz.rhat`` against
``arviz_stats``).  Everything else in the project calls only these functions.
"""

from __future__ import annotations

import warnings

import numpy as np

from bayesdock.files import atomic_path

with warnings.catch_warnings():
    warnings.simplefilter("ignore", FutureWarning)
    import arviz as az

ARVIZ_MAJOR = int(az.__version__.split(".")[0])

__all__ = ["ARVIZ_MAJOR", "from_chains", "rhat", "ess", "to_netcdf", "from_netcdf", "groups", "posterior_dataset"]


def from_chains(posterior: dict, sample_stats: dict | None = None, attrs: dict | None = None):
    """Build ArviZ data from arrays of shape (chains, draws, ...).

    Returns an ``InferenceData`` (ArviZ 0.x) or a ``DataTree`` (ArviZ 1.x).
    """
    posterior = {k: np.asarray(v) for k, v in posterior.items()}
    sample_stats = {k: np.asarray(v) for k, v in (sample_stats or {}).items()}
    kw = {"posterior": posterior}
    if sample_stats:
        kw["sample_stats"] = sample_stats
    with warnings.catch_warnings():
        # ArviZ 0.x warns about a "log_likelihood" variable in sample_stats; we keep
        # the per-sweep total there on purpose (it is a trace, not pointwise values)
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        if ARVIZ_MAJOR >= 1:
            data = az.from_dict(kw)
        else:
            data = az.from_dict(**kw)
    if attrs:
        for g in groups(data):
            _group(data, g).attrs.update({k: _attr(v) for k, v in attrs.items()})
    return data


def _attr(v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if v is None:
        return "none"
    return v


def groups(data) -> list[str]:
    """Names of the groups present (``posterior``, ``sample_stats``, ...)."""
    if ARVIZ_MAJOR >= 1:
        return [g.lstrip("/") for g in data.children]
    return list(data.groups())


def _group(data, name):
    if ARVIZ_MAJOR >= 1:
        return data[name].dataset if hasattr(data[name], "dataset") else data[name]
    return getattr(data, name)


def posterior_dataset(data):
    """The posterior group as an ``xarray.Dataset``."""
    g = _group(data, "posterior")
    return g.to_dataset() if hasattr(g, "to_dataset") else g


def _as_2d(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise ValueError(f"expected (chains, draws), got shape {x.shape}")
    return x


def rhat(x) -> float:
    """Rank-normalised split R-hat of a (chains, draws) array; nan if undefined."""
    x = _as_2d(x)
    if x.shape[1] < 4 or np.all(x == x.flat[0]):
        return float("nan") if not np.all(x == x.flat[0]) else 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if ARVIZ_MAJOR >= 1:
            import arviz_stats

            return float(arviz_stats.rhat(x, chain_axis=0, draw_axis=1))
        return float(az.rhat(az.convert_to_dataset(x)).to_array().values.ravel()[0])


def ess(x, method: str = "bulk") -> float:
    """Bulk (or ``tail``) effective sample size of a (chains, draws) array."""
    x = _as_2d(x)
    if x.shape[1] < 4:
        return float("nan")
    if np.all(x == x.flat[0]):
        return float(x.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if ARVIZ_MAJOR >= 1:
            import arviz_stats

            kw = {"prob": (0.05, 0.95)} if method == "tail" else {}
            return float(arviz_stats.ess(x, chain_axis=0, draw_axis=1, method=method, **kw))
        return float(az.ess(az.convert_to_dataset(x), method=method).to_array().values.ravel()[0])


def to_netcdf(data, path) -> None:
    """Write ArviZ data to NetCDF (atomically: a temporary file then a rename)."""
    with atomic_path(path) as tmp:
        if ARVIZ_MAJOR >= 1:
            data.to_netcdf(tmp)
        else:
            data.to_netcdf(str(tmp))


def from_netcdf(path):
    """Read ArviZ data written by :func:`to_netcdf`."""
    if ARVIZ_MAJOR >= 1:
        return az.from_netcdf(path)
    return az.from_netcdf(str(path))
