"""The split map and the log acceptance ratios as Python functions, for the tests and for scripts
that check them against independent computations."""

from __future__ import annotations

import numpy as np

from samplers.families.normal1d.layout import Consts
from samplers.families.normal1d.moves.birthdeath import log_birth_ratio
from samplers.families.normal1d.moves.splitmerge import log_split_ratio


def split_transform(w, mu, s2, u1, u2, u3):
    """R&G's split map (w, mu, sigma^2, u1, u2, u3) -> (w1, w2, mu1, mu2, s2_1, s2_2).

    Returns
    -------
    tuple of float
    """
    w1, w2 = w * u1, w * (1 - u1)
    m1 = mu - u2 * np.sqrt(s2 * w2 / w1)
    m2 = mu + u2 * np.sqrt(s2 * w1 / w2)
    f = (1 - u2**2) * s2 * w
    return w1, w2, m1, m2, u3 * f / w1, (1 - u3) * f / w2


def merge_transform(w1, w2, m1, m2, v1, v2):
    """Inverse of :func:`split_transform`: returns (w, mu, sigma^2, u1, u2, u3)."""
    w = w1 + w2
    mu = (w1 * m1 + w2 * m2) / w
    s2 = w1 * w2 * ((m2 - m1) / w) ** 2 + (w1 * v1 + w2 * v2) / w
    u1 = w1 / w
    u2 = (m2 - m1) * np.sqrt(w1 * w2 / s2) / w
    u3 = w1 * v1 / (w1 * v1 + w2 * v2)
    return w, mu, s2, u1, u2, u3


def split_log_ratio(k, parent, u, alloc, beta, priors, flags=0):
    """log A of the split (R&G eq. 11) as the compiled sampler computes it.

    Parameters
    ----------
    k : int
        Components before the split.
    parent : (w, mu, sigma^2) of the component split
    u : (u1, u2, u3)
    alloc : (l1, l2, log likelihood ratio, log P_alloc)
        The children's point counts, the log likelihood ratio of their points (children over
        parent) and the log probability of the allocation proposal's choices.
    beta : float
    priors : Normal1dPriors
    flags : int
        Testing only (``BUG_*``).

    Returns
    -------
    float
    """
    w0, m0, v0 = (float(x) for x in parent)
    u1, u2, u3 = (float(x) for x in u)
    l1, l2, llr, lpa = alloc
    w1, w2, m1, m2, v1, v2 = split_transform(w0, m0, v0, u1, u2, u3)
    return float(log_split_ratio(_consts(priors, flags), int(k), (w0, m0, v0), (float(w1), float(m1), float(v1)),
                                 (float(w2), float(m2), float(v2)), (u1, u2, u3),
                                 (int(l1), int(l2), float(llr), float(lpa)), float(beta)))


def birth_log_ratio(k, k0, wstar, n, priors, flags=0):
    """log A of the birth at k components, k0 empty, as the sampler computes it.

    Returns
    -------
    float
    """
    return float(log_birth_ratio(_consts(priors, flags), int(k), int(k0), float(wstar), int(n)))


def _consts(priors, flags) -> Consts:
    """The constants the ratio kernels read (no data: they take the counts they need)."""
    return Consts(np.zeros(0), priors.as_array(), int(priors.k_max), 1.0, int(flags))
