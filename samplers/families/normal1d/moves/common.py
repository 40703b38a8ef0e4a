"""What the trans-dimensional moves share: the move probability b_k."""

from __future__ import annotations

from bayesdock.jit import njit


@njit
def birth_prob(k, kmax):
    """Probability of proposing split / birth at k components."""
    if k >= kmax:
        return 0.0
    if k <= 1:
        return 1.0
    return 0.5
