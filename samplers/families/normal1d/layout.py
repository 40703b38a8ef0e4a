"""Names of the R&G sampler's state: the only place its slot numbers are written.

The state lives in two buffers ``c in {0, 1}`` of fixed-size arrays (:class:`State`): a
trans-dimensional move writes its proposal into buffer ``1 - c`` and accepts by returning that
index, so a rejected move leaves the state untouched.

* ``W[c, :k]``, ``MU[c, :k]``, ``V[c, :k]``: weights, means (increasing), variances;
* ``Z[c, :n]``: allocations (0-based component index); ``NJ[c, :k]``: counts per component;
* ``K[c]``: the number of components; and the scalar beta, passed alongside.

The kernels take :class:`Consts` (the data and the prior vector ``P``, named by :class:`Hyper`),
:class:`State`, :class:`Work` (scratch) and, for the loop, :class:`Trace` (where each sweep is
recorded).  Move ids are :class:`Move` (``MOVE_*`` are their ``int`` values).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np


class Move(IntEnum):
    """Move ids (the first field of a move's record)."""

    WEIGHTS = 0  # (a)
    MEANS = 1  # (b)
    VARIANCES = 2  # (b)
    ALLOCATIONS = 3  # (c)
    BETA = 4  # (d)
    SPLIT = 5  # (e)
    MERGE = 6  # (e)
    BIRTH = 7  # (f)
    DEATH = 8  # (f)


MOVE_WEIGHTS, MOVE_MEANS, MOVE_VARIANCES, MOVE_ALLOC, MOVE_BETA = (int(m) for m in list(Move)[:5])
MOVE_SPLIT, MOVE_MERGE, MOVE_BIRTH, MOVE_DEATH = (int(m) for m in list(Move)[5:])
MOVE_NAMES = tuple(m.name.lower() for m in Move)


class Hyper(IntEnum):
    """Entries of the prior vector ``P`` (``Normal1dPriors.as_array``)."""

    XI = 0  # the means' prior centre
    KAPPA = 1  # the means' prior precision
    ALPHA = 2  # shape of the precisions' gamma
    G = 3  # shape of beta's gamma
    H = 4  # rate of beta's gamma
    DELTA = 5  # the weights' Dirichlet parameter
    VAR_FLOOR = 6  # the variances' floor v_min


XI, KAPPA, ALPHA, G, H, DELTA, VAR_FLOOR = (int(h) for h in Hyper)
NHYPER = len(Hyper)

# testing only: deliberately broken variants, to show the checks can fail
BUG_NO_ORDER_FACTOR = 1   # drop the (k+1) ordered-prior factor in split and birth
BUG_BIRTH_JACOBIAN = 2    # use (1-w*)^k instead of (1-w*)^(k-1) in birth/death


class Consts(NamedTuple):
    """What a chain does not change: the data, the prior and the switches."""

    y: np.ndarray  # (n,) the data
    P: np.ndarray  # (NHYPER,) the prior, named by Hyper
    kmax: int
    lik: float  # 1.0, or 0.0 for the prior only (every data term multiplied by it)
    flags: int  # BUG_* bits (testing only; 0)


class State(NamedTuple):
    """The chain's two buffers (see the module docstring)."""

    W: np.ndarray  # (2, kmax)
    MU: np.ndarray  # (2, kmax)
    V: np.ndarray  # (2, kmax)
    Z: np.ndarray  # (2, n) int64
    NJ: np.ndarray  # (2, kmax) int64
    K: np.ndarray  # (2,) int64


class Work(NamedTuple):
    """Scratch of the moves."""

    work: np.ndarray  # (5, max(kmax, n8)), n8 = n rounded up to a multiple of 8 (special.padded)
    Q: np.ndarray  # (kmax, n8) the allocation step's component-major probabilities
    pair: np.ndarray  # (5, n8) split/merge: the pair's points' y, t, exp(-|t|) and two log-likelihood ratios
    second: np.ndarray  # (n,) int64 split/merge: 1 where a pair's point is in the second component
    acc: np.ndarray  # (4, kmax) the means' and variances' sums per component, in four interleaved rows


class Trace(NamedTuple):
    """Per-sweep records (one row per sweep)."""

    k: np.ndarray  # int16
    k_empty: np.ndarray  # int16
    loglik: np.ndarray
    beta: np.ndarray
    mu_bar: np.ndarray  # mean of the means
    sum_prec: np.ndarray  # sum of the precisions
    move: np.ndarray  # (S, 2) int8 the ids of moves (e) and (f), -1 when k_max = 1
    accepted: np.ndarray  # (S, 3) bool: means kept in order, (e), (f)
    log_ratio: np.ndarray  # (S, 2) log acceptance ratios of (e) and (f)
