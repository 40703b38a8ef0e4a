"""Labellings of mixture components, shared by the families: the sum over labellings that a
label-invariant proposal density needs (the mode jumps), and the matching of one set of
components to another (:func:`match`, the relabelling of draws).

A proposal that draws k components from k fixed templates and puts them in a uniformly random
order has, at a state with components 1..k, the density (1/k!) sum over the k! assignments of
templates to components of the product of the template densities: the permanent of
``exp(G)``, ``G[j, l]`` the log density of component j under template l, divided by k!.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from bayesdock.jit import njit_exact as njit

__all__ = ["log_permanent", "log_mean_exp", "match"]


def match(comp, ref, distance):
    """Match ``comp`` to ``ref`` (same k) by the Hungarian algorithm on ``distance(comp, ref)``,
    a (k, k) cost matrix.

    Returns
    -------
    perm : ndarray of shape (k,)
        ``comp[perm[j]]`` is matched to ``ref[j]``.
    cost : ndarray of shape (k,)
        Matched distances, in ``ref`` order.
    """
    D = distance(comp, ref)
    r, c = linear_sum_assignment(D)
    perm = np.empty(len(c), dtype=int)
    perm[c] = r
    return perm, D[perm, np.arange(len(c))]


@njit
def log_permanent(G, k, f):
    """log of the permanent of ``exp(G[:k, :k])`` (the sum over the k! labellings).

    The subset recursion log f(S) = logsumexp_{l in S} (log f(S - l) + G[|S| - 1, l]) over the
    2^k subsets S of the templates, in the log domain: no under- or overflow whatever the
    entries' scale (scaling rows by their maxima underflows where two components sit near one
    template).  ``f`` is scratch of length at least 2^k.  O(2^k k).
    """
    full = (1 << k) - 1
    f[0] = 0.0
    for mask in range(1, full + 1):
        j = -1
        mm = mask
        while mm:
            j += mm & 1
            mm >>= 1
        mx = -np.inf
        for l in range(k):  # noqa: E741
            if mask & (1 << l):
                v = f[mask ^ (1 << l)] + G[j, l]
                if v > mx:
                    mx = v
        if mx == -np.inf:
            f[mask] = -np.inf
            continue
        s = 0.0
        for l in range(k):  # noqa: E741
            if mask & (1 << l):
                v = f[mask ^ (1 << l)] + G[j, l]
                if v > -np.inf:
                    s += math.exp(v - mx)
        f[mask] = mx + math.log(s)
    return f[full]


@njit
def log_mean_exp(vals):
    """log of the mean of exp(vals) (an equal mixture of densities given in logs; -inf entries allowed)."""
    n = vals.shape[0]
    best = -np.inf
    for m in range(n):
        if vals[m] > best:
            best = vals[m]
    if best == -np.inf:
        return -np.inf
    s = 0.0
    for m in range(n):
        if vals[m] > -np.inf:
            s += math.exp(vals[m] - best)
    return best + math.log(s) - math.log(n)
