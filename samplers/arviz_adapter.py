"""The old import path of the ArviZ layer, kept for scripts written against it: the layer is
:mod:`bayesdock.traces` now (one for the samplers and the reports)."""

from bayesdock.traces import arviz_major, ess, from_chains, from_netcdf, groups, posterior_dataset, rhat, to_netcdf

#: ArviZ's major version (as :func:`bayesdock.traces.arviz_major`)
ARVIZ_MAJOR = arviz_major()

__all__ = ["ARVIZ_MAJOR", "from_chains", "rhat", "ess", "to_netcdf", "from_netcdf", "groups", "posterior_dataset"]
