"""The scan-wide detection falloff kappa: a random walk, every normaliser recomputed."""

from __future__ import annotations

from bayesdock.jit import njit_exact as njit
from samplers.families.patch.layout import Glob, Move
from samplers.families.patch.moves.common import accept, commit_full, full_change, load_scratch


@njit
def kappa_move(rng, prob, tune, st, sc, counts):
    """kappa' = kappa + s_kappa N(0, 1) (rejected below 0), scored on the whole likelihood and its prior."""
    pts, grid, pr = prob
    counts[Move.KAPPA, 0] += 1
    kap = st.glob[Glob.KAPPA]
    new = kap + tune.s_kappa * rng.standard_normal()
    if new < 0.0:
        rng.random()
        return False
    load_scratch(st, sc)
    sc.glob[Glob.KAPPA] = new
    k = st.k[0]
    ll = full_change(pts, grid, sc, k, pr.likelihood)
    dll = ll - st.glob[Glob.LOGLIK] if pr.likelihood == 1 else 0.0
    if accept(rng, dll - pr.kappa_rate * (new - kap)):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k, pr.likelihood)
        counts[Move.KAPPA, 1] += 1
        return True
    return False
