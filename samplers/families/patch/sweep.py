"""One sweep of the patch sampler, composed of its moves, and the compiled loop over sweeps.

A sweep, in order (``docs/patch_model.md`` §6-§7, §9):

0. the mode jump, ``Jump.tries`` times (none where the jump is off);
1. split or merge (split with probability b_k = 1/2, 1 at k = 1, 0 at k_max);
2. birth or death (the same b_k);
3. the detection falloff kappa;
4. for every component: its place or its yaw (one of them at random), and one of its four edges
   at random (random walks; a random scan of the fixed-k moves keeps the sweep's cost at two
   likelihood changes per component);
5. the allocation block: allocations, weights, every t, beta_t (Gibbs; the allocations then dropped).

Every move scores proposals on the likelihood with the allocations summed out, so the order is
free; the allocation block comes last so that each kept draw's allocation counts (its occupied
components) belong to its parameters.  Every ``REFRESH`` sweeps the cached densities are
recomputed from scratch at a fixed sweep index, so rounding never accumulates and a resumed run
repeats an uninterrupted one bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch import density as D
from samplers.families.patch.layout import NCOL, Col, Glob, Stat
from samplers.families.patch.moves.allocation import allocation_move
from samplers.families.patch.moves.birthdeath import birth_death_move
from samplers.families.patch.moves.common import any_hidden
from samplers.families.patch.moves.fixed import edge_move, place_move, yaw_move
from samplers.families.patch.moves.hyper import kappa_move
from samplers.families.patch.moves.jump import jump_move
from samplers.families.patch.moves.splitmerge import split_merge_move
from samplers.families.patch.prior import log_prior_state

#: the cached densities are recomputed from the parameters every this many sweeps
REFRESH = 50
#: columns of the posterior's draws (as ``samplers.posterior`` reads them): centre, yaw, a, b, weight, t, count
PAR_MX, PAR_MY, PAR_MZ, PAR_TH, PAR_A, PAR_B, PAR_W, PAR_T, PAR_N = range(9)
NPAR_OUT = 9


@njit
def refresh_state(prob, st, sc):
    """Recompute the state's caches and its log likelihood and log prior."""
    pts, grid, pr = prob
    k = st.k[0]
    if pr.likelihood == 1:
        ll = D.refresh_parts(pts, grid, (st.comp, k, st.glob), (st.geo, st.norm, st.dens, st.tot), (st.F, st.P, st.T),
                             (sc.idx, sc.rho, sc.hp, sc.v, sc.lbuf, sc.cols))
        if any_hidden(st.norm, k):
            ll = -np.inf
    else:
        D.geometry(st.comp, k, grid, st.geo)
        ll = 0.0
    st.glob[Glob.LOGLIK] = ll
    st.glob[Glob.LOGPRIOR] = log_prior_state(st.comp, k, st.glob, pr)
    return ll


@njit
def sweep(rng, prob, prop, st, sc, counts, stat):
    """One sweep; ``stat`` (NSTAT,) receives its statistics (:class:`~samplers.families.patch.layout.Stat`)."""
    tune, lib, jl = prop
    pr = prob.pr
    jumps = 0
    if jl.k.shape[0] > 0:
        for _ in range(jl.tries):
            jumps += jump_move(rng, prob, jl, st, sc, counts)
    stat[Stat.JUMP_ACCEPT] = jumps
    info = np.empty(3)
    info[0] = -1.0
    info[1] = 0.0
    info[2] = np.nan
    if tune.p_sm >= 1.0 or rng.random() < tune.p_sm:
        split_merge_move(rng, prob, tune, st, sc, counts, info)
    stat[Stat.SM_MOVE] = info[0]
    stat[Stat.SM_ACCEPT] = info[1]
    stat[Stat.SM_LOGR] = info[2]
    info[0] = -1.0
    info[1] = 0.0
    info[2] = np.nan
    if tune.p_bd >= 1.0 or rng.random() < tune.p_bd:
        birth_death_move(rng, prob, tune, lib, st, sc, counts, info)
    stat[Stat.BD_MOVE] = info[0]
    stat[Stat.BD_ACCEPT] = info[1]
    stat[Stat.BD_LOGR] = info[2]
    kappa_move(rng, prob, tune, st, sc, counts)
    k = st.k[0]
    for j in range(k):
        if rng.random() < 0.5:
            place_move(rng, prob, tune, st, sc, j, counts)
        else:
            yaw_move(rng, prob, tune, st, sc, j, counts)
        edge_move(rng, prob, tune, st, sc, j, rng.integers(0, 4), counts)
    allocation_move(rng, prob, st, sc, counts)
    st.glob[Glob.LOGPRIOR] = log_prior_state(st.comp, k, st.glob, pr)
    stat[Stat.K] = k
    stat[Stat.LOGLIK] = st.glob[Glob.LOGLIK]
    stat[Stat.LOGPOST] = st.glob[Glob.LOGLIK] + st.glob[Glob.LOGPRIOR]
    stat[Stat.KAPPA] = st.glob[Glob.KAPPA]
    stat[Stat.BETA_T] = st.glob[Glob.BETA_T]
    stat[Stat.W0] = st.glob[Glob.W0]


@njit
def _record(st, par, rows, globs, d):
    """Draw d of the outputs: the posterior's rows (junk first) and the raw component rows."""
    k = st.k[0]
    par[d, 0, PAR_W] = st.glob[Glob.W0]
    par[d, 0, PAR_N] = st.nalloc[0]
    for j in range(k):
        r = st.comp[j]
        p = par[d, 1 + j]
        p[PAR_MX] = r[Col.CX]
        p[PAR_MY] = r[Col.CY]
        p[PAR_MZ] = r[Col.CZ]
        p[PAR_TH] = r[Col.TH]
        p[PAR_A] = r[Col.LEN] * r[Col.LEN] / 12.0
        p[PAR_B] = r[Col.HGT] * r[Col.HGT] / 12.0
        p[PAR_W] = r[Col.W]
        p[PAR_T] = math.exp(r[Col.LT])
        p[PAR_N] = st.nalloc[1 + j]
        for c in range(NCOL):
            rows[d, j, c] = r[c]
    for c in range(st.glob.shape[0]):
        globs[d, c] = st.glob[c]


@njit
def run_block(rng, prob, prop, st, sc, span, out, counts):
    """Sweeps it0 .. it0 + nb - 1 (``span = (it0, nb, burn, thin)``): per-sweep statistics into
    ``stats[:nb]``, kept draws into ``par``/``rows`` (``out = (stats, par, rows, globs)``).

    The draws kept are those of sweeps ``it >= burn`` with ``(it - burn) % thin == 0``; returns
    how many this block kept.  ``prob`` is the :class:`~samplers.families.patch.layout.Problem`,
    ``prop`` the :class:`~samplers.families.patch.layout.Proposal`.
    """
    it0, nb, burn, thin = span
    stats, par, rows, globs = out
    d = np.int64(0)  # not a literal: _record gets one typing, not a Literal[int](0) one besides
    for s in range(nb):
        it = it0 + s
        if it % REFRESH == 0:
            refresh_state(prob, st, sc)
        sweep(rng, prob, prop, st, sc, counts, stats[s])
        if it >= burn and (it - burn) % thin == 0:
            _record(st, par, rows, globs, d)
            d += 1
    return d
