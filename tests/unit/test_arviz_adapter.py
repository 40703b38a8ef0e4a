"""The ArviZ adapter (checked by hand on ArviZ 0.23 / Python 3.11 and ArviZ 1.3 / Python 3.12)."""

import numpy as np
import pytest

from bayesdock import traces as A


def test_rhat_and_ess_behave():
    rng = np.random.default_rng(0)
    good = rng.normal(size=(4, 1000))
    assert A.rhat(good) == pytest.approx(1.0, abs=0.01)
    assert 2500 < A.ess(good) < 5500
    assert A.ess(good, "tail") > 1000
    bad = good + np.arange(4)[:, None]  # chains at different places
    assert A.rhat(bad) > 1.5
    ar = np.empty((2, 2000))
    for c in range(2):  # AR(1) with phi = 0.9: ESS ~ n (1 - phi) / (1 + phi)
        e = rng.normal(size=2000)
        ar[c, 0] = e[0]
        for t in range(1, 2000):
            ar[c, t] = 0.9 * ar[c, t - 1] + e[t]
    assert 100 < A.ess(ar) < 500
    assert A.rhat(np.ones((4, 100))) == 1.0


def test_round_trip_netcdf(tmp_path):
    x = np.random.default_rng(1).normal(size=(2, 50))
    d = A.from_chains({"k": x}, {"lp": x}, {"method": "rjmcmc", "flag": True, "none": None})
    assert set(A.groups(d)) >= {"posterior", "sample_stats"}
    p = tmp_path / "t.nc"
    A.to_netcdf(d, p)
    back = A.from_netcdf(p)
    np.testing.assert_allclose(A.posterior_dataset(back)["k"].values, x)
    assert not list(tmp_path.glob(".*tmp*"))


def test_the_log_likelihood_goes_in_arviz_log_likelihood_group(tmp_path):
    """Each draw's log likelihood travels in ArviZ's own group (no warning to silence), survives
    NetCDF, and is what the report reads first, before a log posterior in sample_stats."""
    import warnings

    rng = np.random.default_rng(2)
    ll, lp = rng.normal(size=(2, 40)), rng.normal(size=(2, 40))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # ArviZ warns where a log_likelihood sits in sample_stats
        d = A.from_chains({"k": ll}, {"lp": lp}, {"method": "rjmcmc"}, log_likelihood={"scan": ll})
    assert {"posterior", "sample_stats", "log_likelihood"} <= set(A.groups(d))
    p = tmp_path / "t.nc"
    A.to_netcdf(d, p)
    got = A.trace_arrays(A.from_netcdf(p))
    np.testing.assert_allclose(got["log_likelihood"], ll)
    # a trace written before the group was used: sample_stats' log_likelihood is still read
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        old = A.from_chains({"k": ll}, {"log_likelihood": lp, "lp": ll})
    np.testing.assert_allclose(A.trace_arrays(old)["log_likelihood"], lp)
