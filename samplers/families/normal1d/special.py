"""Numerics the kernels share: log B(a, b), a branch-free exp for x <= 0, padded lengths, constants."""

from __future__ import annotations

import math

import numpy as np
from numba.core import types
from numba.extending import intrinsic

from bayesdock.jit import njit

LOG2PI = math.log(2.0 * math.pi)


LOG6 = math.log(6.0)


@njit
def padded(n):
    """``n`` rounded up to a multiple of 8: the length of the vectorised passes over points, so
    that no scalar remainder is left (8 doubles fill an AVX-512 register)."""
    return (n + 7) // 8 * 8


@njit
def log_beta_fn(a, b):
    """log B(a, b)."""
    return math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)


@intrinsic
def _i64_bits_as_f64(typingctx, x):
    """Reinterpret the bits of an int64 as a float64 (vectorisable)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return sig, codegen


_INV_LN2 = 1.4426950408889634


_LN2_HI = 6.93147180369123816490e-01


_LN2_LO = 1.90821492927058770002e-10


@njit
def exp_nonpos(x):
    """exp(x) for x <= 0, branch-free so that loops over it vectorise.

    Cody-Waite reduction x = n ln2 + r, |r| <= ln2/2, a degree-13 Taylor polynomial
    for exp(r) and 2^n built from its bits.  Relative error below 2e-15 against
    ``math.exp``; 0 for x < -708 (where exp(x) < 1e-307: these are probabilities
    relative to the largest one, which is 1).
    """
    xc = max(x, -708.0)
    nf = math.floor(xc * _INV_LN2 + 0.5)
    r = (xc - nf * _LN2_HI) - nf * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    res = p * _i64_bits_as_f64((np.int64(nf) + 1023) << 52)
    return res if x >= -708.0 else 0.0
