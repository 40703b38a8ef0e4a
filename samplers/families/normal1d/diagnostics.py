"""R-hat and bulk ESS of the sampler's traces without ArviZ: ArviZ 0.2x's diagnostics, step for step.

``bayesdock rj1d`` reports ``rhat_k``, ``ess_k`` and a Monte Carlo error per p(k) entry (from the
ESS of the indicator of each ``k``).  Through :mod:`bayesdock.traces` these cost an ArviZ import
(with xarray, pandas, SciPy's statistics and matplotlib: seconds) and ArviZ's per-lag Python loop;
a 200,000-sweep run then spent more time on its diagnostics than on its sweeps.  These functions
compute the same numbers with NumPy alone: the rank-normalised split R-hat (``arviz.rhat``,
``method="rank"``) and the bulk ESS (``arviz.ess``, ``method="bulk"``) of Vehtari et al. (2021),
as ArviZ 0.2x writes them (``arviz.stats.diagnostics._rhat_rank``, ``_ess_bulk``), operation for
operation, so that the floats agree to the last bit: the same split of the chains, average ranks,
Blom's offset, the normal quantile (``scipy.special.ndtri``, which ``scipy.stats.norm.ppf``
calls; imported when first needed, see :func:`prefetch_scipy`), the FFT autocovariance padded to
the same 5-smooth length, the variances summed in the order of ArviZ's compiled
``stats_variance_1d``, and Geyer's initial positive and monotone sequences.  Only the bookkeeping
is vectorised where that keeps every rounding (the per-lag means over chains; the quantile
computed once per distinct rank; integer traces ranked by counting) and the FFT's arrays are
reused from one trace to the next (:func:`indicator_ess`: fresh arrays for every step cost
~80,000 page faults for the Monte Carlo errors of a 200,000-sweep run).
``tests/statistical/test_rj1d.py`` checks the equality against ArviZ on random traces.

The edge cases are :func:`bayesdock.traces.rhat`'s and :func:`~bayesdock.traces.ess`'s: fewer
than 4 draws give ``nan``; a constant trace gives R-hat 1 and an ESS of its number of draws.
"""

from __future__ import annotations

import os
import sys
import threading

import numpy as np

__all__ = ["rhat", "ess", "indicator_ess", "next_fast_len", "prefetch_scipy"]

#: Blom's offset of the rank normalisation (ArviZ's ``_backtransform_ranks``)
_BLOM = 3 / 8


def prefetch_scipy() -> None:
    """Start importing ``scipy.special`` (the normal quantile) on a background thread, unless it is
    imported already.

    It is the only part of SciPy the diagnostics need, 0.1-0.2 s to import, and imported where it
    is first used (:func:`_ndtri`), so a run too short to diagnose never imports it.
    :func:`~samplers.families.normal1d.sample` calls this before its sweeps, which release the GIL:
    on a machine with a second core free the import is done by the time the diagnostics start
    (which wait for it if not).
    """
    if "scipy.special" not in sys.modules:
        threading.Thread(target=_import_quietly, args=("scipy.special",), name="import scipy.special",
                         daemon=True).start()


def _import_quietly(name: str) -> None:
    try:
        __import__(name)
    except Exception:  # noqa: BLE001 - the caller's own import raises it, with its traceback
        pass


def _ndtri(q: np.ndarray) -> np.ndarray:
    """``scipy.special.ndtri`` (what ``scipy.stats.norm.ppf`` computes), SciPy imported on first use."""
    from scipy.special import ndtri

    return ndtri(q)


def next_fast_len(target: int) -> int:
    """The least 5-smooth number (2^a 3^b 5^c) ``>= target``: ``scipy.fftpack.next_fast_len``,
    the padded length of ArviZ's FFT autocovariance."""
    target = int(target)
    if target <= 6:
        return max(target, 1)
    best = 1 << (target - 1).bit_length()  # a power of 2 is always a candidate
    p5 = 1
    while p5 < target:
        p35 = p5
        while p35 < target:
            p2 = 1 << (-(-target // p35) - 1).bit_length()  # the least power of 2 reaching target
            best = min(best, p2 * p35)
            p35 *= 3
        best = min(best, p35)
        p5 *= 5
    return min(best, p5)


def _as_2d(x) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise ValueError(f"expected (chains, draws), got shape {x.shape}")
    if x.dtype.kind not in "biu":
        x = x.astype(float, copy=False)
    elif x.size and int(x.max()) - int(x.min()) > 4 * x.size + 64:
        x = x.astype(float)  # integers too spread out to count: ranked by sorting, as floats
    return x


def _undefined(x: np.ndarray) -> bool:
    return x.dtype.kind == "f" and bool(np.isnan(x).any())


def rhat(x) -> float:
    """Rank-normalised split R-hat of a (chains, draws) array (at least 2 chains); 1 for a constant
    array, nan if undefined.  Equal to ``bayesdock.traces.rhat`` (ArviZ 0.2x) to the last bit."""
    x = _as_2d(x)
    constant = bool(np.all(x == x.flat[0]))
    if x.shape[1] < 4 or constant:
        return 1.0 if constant else float("nan")
    if x.shape[0] < 2 or _undefined(x):
        return float("nan")
    split = _split_chains(x)
    if split.dtype.kind == "f":
        bulk = _rhat_plain(_z_scale(split))
        tail = _rhat_plain(_z_scale(abs(split - np.median(split))))
    else:  # the fold |v - median| ranked as |2 v - 2 median|, integers (the median is one or a half)
        split = split.astype(np.int64)
        bulk = _rhat_plain(_z_scale(split))
        tail = _rhat_plain(_z_scale(np.abs(2 * split - round(2 * float(np.median(split))))))
    return float(max(bulk, tail))


def ess(x) -> float:
    """Bulk effective sample size of a (chains, draws) array; the number of values for a constant
    array, nan with fewer than 4 draws.  Equal to ``bayesdock.traces.ess`` (ArviZ 0.2x) to the last
    bit."""
    x = _as_2d(x)
    if x.shape[1] < 4:
        return float("nan")
    if np.all(x == x.flat[0]):
        return float(x.size)
    if _undefined(x):
        return float("nan")
    return _ess_plain(_z_scale(_split_chains(x)), _Work(2 * x.shape[0], x.shape[1] // 2))


def indicator_ess(x, values, threads: int | None = None) -> dict:
    """``{v: ess(x == v)}`` for each of ``values`` (a (chains, draws) integer trace such as k).

    Each entry equals ``ess((x == v).astype(float))``, whatever ``threads``.  The indicators are
    shared out among ``threads`` threads (default: 2 where there are 2 cores), each with one set of
    buffers for all its indicators; NumPy's FFT, most of the time, releases the GIL.
    """
    x = _as_2d(x)
    values = list(values)
    if x.shape[1] < 4:
        return {v: float("nan") for v in values}
    if threads is None:
        threads = min(2, os.cpu_count() or 1)
    threads = max(1, min(int(threads), len(values)))
    out, failed = {}, []

    def run(part):
        try:
            work = _Work(2 * x.shape[0], x.shape[1] // 2)
            ind = np.empty(x.shape, dtype=bool)
            for v in part:
                np.equal(x, v, out=ind)
                if not ind.any() or ind.all():
                    out[v] = float(x.size)
                else:
                    out[v] = _ess_plain(_z_scale(_split_chains(ind), work.z), work)
        except BaseException as exc:  # noqa: BLE001 - raised again in the calling thread
            failed.append(exc)

    if threads == 1:
        run(values)
    else:
        pool = [threading.Thread(target=run, args=(values[i::threads],), name=f"indicator ESS {i}")
                for i in range(threads)]
        for t in pool:
            t.start()
        for t in pool:
            t.join()
    if failed:
        raise failed[0]
    return {v: out[v] for v in values}


class _Work:
    """The arrays of one ESS of ``rows`` split chains of ``n`` draws, reused by the next."""

    def __init__(self, rows: int, n: int):
        m = next_fast_len(2 * n)
        self.n, self.m = n, m
        self.z = np.empty((rows, n))
        self.centred = np.empty((rows, n))
        self.spectrum = np.empty((rows, m // 2 + 1), dtype=complex)
        self.conj = np.empty((rows, m // 2 + 1), dtype=complex)
        self.cov = np.empty((rows, m))
        self.by_lag = np.empty((n, rows))
        self.lag_mean = np.empty(n)


def _split_chains(x: np.ndarray) -> np.ndarray:
    half = x.shape[1] // 2
    return np.vstack((x[:, :half], x[:, -half:]))


def _average_ranks(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct values' average ranks (1-based, ties averaged: ``scipy.stats.rankdata``'s
    ``"average"``), each value's index among them and the index array's shape's values.

    Integers (k, its indicators, their folds) are counted with ``bincount`` instead of sorted; the
    ranks are the same halves of integers either way (exact).
    """
    if values.dtype.kind == "f":
        _, inverse, counts = np.unique(values.ravel(), return_inverse=True, return_counts=True)
        codes = inverse.reshape(values.shape)
        present = None
    else:
        lo = int(values.min())
        codes = values.view(np.uint8) if values.dtype == bool else (values - lo if lo else values)
        counts = np.bincount(codes.ravel())
        present = counts > 0
        counts = counts[present]
    upto = np.concatenate(([0], np.cumsum(counts)))
    # the same halves of integers as rankdata's 0.5 * (count[dense] + count[dense - 1] + 1): exact
    return 0.5 * (upto[1:] + upto[:-1] + 1), codes, present


def _z_scale(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """ArviZ's ``_z_scale``: normal scores of the pooled average ranks, Blom's offset (into ``out``)."""
    if x.dtype == bool:  # an indicator: two scores, each value one of them (no arithmetic on it)
        ones = int(np.count_nonzero(x))
        upto = np.array([0, x.size - ones, x.size])
        scores = _ndtri((0.5 * (upto[1:] + upto[:-1] + 1) - _BLOM) / (x.size - 2 * _BLOM + 1))
        out = np.empty(x.shape) if out is None else out
        out.fill(scores[0])
        np.copyto(out, scores[1], where=x)
        return out
    ranks, codes, present = _average_ranks(x)
    scores = _ndtri((ranks - _BLOM) / (x.size - 2 * _BLOM + 1))
    if present is not None:  # a score for every integer from the least value up
        table = np.zeros(present.size)
        table[present] = scores
        scores = table
    return np.take(scores, codes, out=out, mode="clip")  # "clip": no buffer (the codes are valid)


def _var_ddof1(v: np.ndarray) -> float:
    """ArviZ's compiled ``stats_variance_1d(v, ddof=1)``: the sums of ``v`` and ``v**2`` taken in
    order (a cumulative sum adds in order, unlike ``np.sum``), then ``E[v^2] - E[v]^2``."""
    n = v.shape[0]
    s = float(np.cumsum(v)[-1])
    s2 = float(np.cumsum(v * v)[-1])
    m = s / n
    return (s2 / n - m * m) * (n / (n - 1))


def _rhat_plain(z: np.ndarray) -> float:
    """ArviZ's ``_rhat`` of a (chains, draws) array."""
    n = z.shape[1]
    chain_mean = np.mean(z, axis=1)
    chain_var = np.array([_var_ddof1(row) for row in z])
    between = n * _var_ddof1(chain_mean)
    within = np.mean(chain_var)
    return float(np.sqrt((between / within + n - 1) / n))


def _autocov(z: np.ndarray, w: _Work) -> np.ndarray:
    """ArviZ's ``autocov`` along the draws (in ``w``'s arrays)."""
    n, m = w.n, w.m
    np.subtract(z, z.mean(1, keepdims=True), out=w.centred)
    np.fft.rfft(w.centred, n=m, axis=1, out=w.spectrum)
    np.multiply(w.spectrum, np.conjugate(w.spectrum, out=w.conj), out=w.spectrum)
    np.fft.irfft(w.spectrum, n=m, axis=1, out=w.cov)
    cov = w.cov[:, :n]
    cov /= n
    return cov


def _ess_plain(z: np.ndarray, w: _Work) -> float:
    """ArviZ's ``_ess`` of a (chains, draws) array."""
    if (np.max(z) - np.min(z)) < np.finfo(float).resolution:
        return float(z.size)
    n_chain, n_draw = z.shape
    acov = _autocov(z, w)
    lag_mean = _LagMeans(acov, w)
    chain_mean = z.mean(axis=1)
    mean_var = lag_mean.upto(1)[0] * n_draw / (n_draw - 1.0)
    var_plus = mean_var * (n_draw - 1.0) / n_draw
    if n_chain > 1:
        var_plus += _var_ddof1(chain_mean)
    rho, max_t = _geyer(lag_mean, mean_var, var_plus, n_draw)
    total = n_chain * n_draw
    # ArviZ sums slices of an n_draw-long array that is 0 beyond the lags kept: the same values
    tau_hat = -1.0 + 2.0 * np.sum(np.array(rho[: max_t + 1])) + np.sum(np.array(rho[max_t + 1: max_t + 2]))
    tau_hat = max(tau_hat, 1 / np.log10(total))
    if any(r != r for r in rho):
        return float("nan")
    return float(total / tau_hat)


class _LagMeans:
    """``np.mean(acov[:, t])`` for the lags ``t`` asked for, computed in growing prefixes (Geyer's
    sequence usually stops after a few hundred lags): a row-wise mean of the transposed, contiguous
    array reduces each lag's chains in the same (pairwise) order as the 1-D mean ArviZ takes."""

    def __init__(self, acov: np.ndarray, w: _Work):
        self.acov, self.w, self.done = acov, w, 0

    def upto(self, lags: int) -> list:
        """The means of lags ``0..lags-1`` (at least; as many as there are), as Python floats."""
        lags = min(max(lags, 1), self.acov.shape[1])
        if lags > self.done:
            a, b = self.done, max(lags, min(2 * self.done, self.acov.shape[1]))
            np.copyto(self.w.by_lag[a:b], self.acov[:, a:b].T)
            np.mean(self.w.by_lag[a:b], axis=1, out=self.w.lag_mean[a:b])
            self.done = b
        return self.w.lag_mean[:self.done].tolist()


def _geyer(lag_mean: _LagMeans, mean_var: float, var_plus: float, n_draw: int) -> tuple[list, int]:
    """The autocorrelations (up to the last lag kept, as Python floats: ArviZ's IEEE operations in
    ArviZ's order) truncated by Geyer's initial positive sequence and made monotone, and that lag."""
    g = lag_mean.upto(256)
    rho_even = 1.0
    rho_odd = 1.0 - (mean_var - g[1]) / var_plus
    r = [rho_even, rho_odd]  # r[t] is ArviZ's rho_hat_t[t]; always len(r) == t + 1 below
    t = 1
    while t < (n_draw - 3) and (rho_even + rho_odd) > 0.0:
        if t + 2 >= len(g):
            g = lag_mean.upto(4 * len(g))
        rho_even = 1.0 - (mean_var - g[t + 1]) / var_plus
        rho_odd = 1.0 - (mean_var - g[t + 2]) / var_plus
        r += [rho_even, rho_odd] if (rho_even + rho_odd) >= 0 else [0.0, 0.0]
        t += 2
    max_t = t - 2
    if rho_even > 0:
        r[max_t + 1] = rho_even
    t = 1
    while t <= max_t - 2:
        if (r[t + 1] + r[t + 2]) > (r[t - 1] + r[t]):
            r[t + 1] = (r[t - 1] + r[t]) / 2.0
            r[t + 2] = r[t + 1]
        t += 2
    return r, max_t
