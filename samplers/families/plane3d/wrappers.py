"""Pure Python wrappers of the compiled moves, ``(rng, model, state) -> (new state, info)``, and the
log ratios of single proposals, for the tests and for posterior-analysis scripts."""

from __future__ import annotations

import numpy as np

from samplers.families.plane3d.density import mix_pass
from samplers.families.plane3d.kernel import new_scratch
from samplers.families.plane3d.layout import (
    DEFAULT_TUNE,
    M_ALLOC,
    M_BETA_A,
    M_JUMP,
    M_MEAN,
    M_WEIGHTS,
    MOVES,
    NMOVES,
    NPAR,
    NPRI,
    NU,
    P_GAMMA,
    W,
)
from samplers.families.plane3d.model import PlaneModel, PlaneState, stats_from_z
from samplers.families.plane3d.moves.allocation import alloc_pass
from samplers.families.plane3d.moves.birthdeath import birth_death
from samplers.families.plane3d.moves.collapsed import (
    cmerge_core,
    collapsed_split_merge,
    crepart_core,
    csplit_core,
)
from samplers.families.plane3d.moves.datadriven import cdd_fill, points_of
from samplers.families.plane3d.moves.fixed import (
    gibbs_weights,
    update_components,
    update_hyper,
)
from samplers.families.plane3d.moves.jump import (
    draw_from_mode,
    jump_logq,
    modejump,
    modejump_core,
)
from samplers.families.plane3d.moves.junk import (
    jbirth_core,
    jdeath_core,
    junk_birth_death,
)
from samplers.families.plane3d.moves.mergesplit import merge_split
from samplers.families.plane3d.moves.splitmap import (
    merge_map_any,
    split_logjac_any,
    split_map_any,
)
from samplers.families.plane3d.moves.splitmerge import (
    merge_core,
    remove_row,
    split_core,
    split_merge,
)
from samplers.families.plane3d.prior import tie_thickness


def move_info(move_id, accepted, log_ratio):
    """A move record (id, accepted, log ratio) as a dict."""
    mid = int(move_id)
    return {"move": MOVES[mid] if mid >= 0 else "none", "accepted": bool(accepted), "log_ratio": float(log_ratio)}


def _pri_of(family) -> np.ndarray:
    """The prior-constant vector of a :class:`PlaneModel`, or a gamma (fixed family) for the tests."""
    if isinstance(family, PlaneModel):
        return family.pri
    if np.ndim(family) == 0:  # a bare gamma: the fixed family
        pri = np.zeros(NPRI)
        pri[P_GAMMA] = float(family)
        return pri
    return np.asarray(family, dtype=float)


def split_transform(parent, u, family, tune=None, vertical=False):
    """The split map: children of ``parent`` given ``u``.

    Parameters
    ----------
    parent : ndarray of shape (NPAR,)
        ``(mx, my, mz, theta, a, b, w, t)``.
    u : ndarray of shape (NU,)
    family : PlaneModel or float
        The model (its thickness family and gamma), or a bare gamma for the
        fixed family.
    vertical : bool
        The vertical map (moment-matched along z; docs/rjmcmc_plane.md §14)
        instead of the horizontal one (§3).

    Returns
    -------
    c1, c2 : ndarray of shape (NPAR,), or None outside the map's domain
    log_jacobian : float
    """
    pri = _pri_of(family)
    tune = np.asarray(DEFAULT_TUNE if tune is None else tune, dtype=float)
    p = np.asarray(parent, dtype=float)
    u = np.asarray(u, dtype=float)
    c1 = np.empty(NPAR)
    c2 = np.empty(NPAR)
    v = int(bool(vertical))
    if not split_map_any(p, u, pri, tune, c1, c2, v):
        return None, None, -np.inf
    return c1, c2, float(split_logjac_any(p, u, pri, tune, v))


def merge_transform(c1, c2, family, tune=None, vertical=False):
    """The merge map (inverse of :func:`split_transform`), for either order of the pair.

    Returns
    -------
    parent : ndarray of shape (NPAR,)
    u : ndarray of shape (NU,)
    swapped : bool
        True if ``c2`` plays the first child.
    """
    pri = _pri_of(family)
    tune = np.asarray(DEFAULT_TUNE if tune is None else tune, dtype=float)
    c1 = np.asarray(c1, dtype=float)
    c2 = np.asarray(c2, dtype=float)
    p = np.empty(NPAR)
    u = np.empty(NU)
    v = int(bool(vertical))
    if merge_map_any(c1, c2, pri, tune, p, u, v):
        return p, u, False
    if merge_map_any(c2, c1, pri, tune, p, u, v):
        return p, u, True
    raise ValueError("pair cannot be merged (coincident means)")


def split_log_ratio(model: PlaneModel, state: PlaneState, j: int, u, ualloc):
    """Log acceptance ratio of splitting component ``j`` with ``u`` and allocation uniforms.

    Returns
    -------
    log_ratio : float
    proposed : PlaneState
        The proposed (k+1)-state (child 1 at row j, child 2 at row k+1).
    """
    s = state.copy()
    data, prior, prop = model.kernel_inputs()
    sc = new_scratch(model.n, model.k_max)
    sc.ualloc[:] = np.broadcast_to(np.asarray(ualloc, dtype=float), (model.n,))
    sc.u[:] = np.asarray(u, dtype=float)
    lr, m = split_core(data, prior, prop.tune, s.chain(), int(j), np.full(2 * NU + 1, -1.0), sc)
    z = s.z.copy()
    z[sc.idx[:m][sc.side[:m] == 1]] = s.k + 1
    return float(lr), PlaneState(s.k + 1, sc.newpar, z, sc.newstats, s.hyp.copy())


def merge_log_ratio(model: PlaneModel, state: PlaneState, i: int, l: int):
    """Log acceptance ratio of merging the pair {i, l}, and the proposed (k-1)-state."""
    s = state.copy()
    data, prior, prop = model.kernel_inputs()
    newpar = np.empty_like(s.par)
    pu = np.empty(NU)
    lr, order = merge_core(data, prior, prop.tune, s.chain(), int(i), int(l), newpar, pu)
    lo, hi = min(i, l), max(i, l)
    z = s.z.copy()
    stats = s.stats.copy()
    stats[lo] += stats[hi]
    z[z == hi] = lo
    stats[hi] = 0.0
    remove_row(z, s.k, newpar, stats, hi)
    return float(lr), PlaneState(s.k - 1, newpar, z, stats, s.hyp.copy())


def mix_ll(model: PlaneModel, k: int, par):
    """The log likelihood with the allocations summed out, and each point's most probable component."""
    amax = np.empty(model.n, dtype=np.int64)
    return float(mix_pass(model.kernel_inputs()[0], int(k), par, amax)), amax


def collapsed_split_log_ratio(model: PlaneModel, state: PlaneState, j: int, u, vertical: bool = False):
    """Log ratio of the collapsed split (i) of component ``j`` with ``u``, and the proposed parameters.

    Returns
    -------
    log_ratio : float
    k : int
        The proposed k (``state.k + 1``).
    par : ndarray
        Its parameters (child 1 at row j, child 2 at row k+1); the
        allocations are not part of the move (they are redrawn after it).
    """
    v = int(bool(vertical))
    data, prior, prop = model.kernel_inputs()
    ll0, amax = mix_ll(model, state.k, state.par)
    idx = np.empty(model.n, dtype=np.int64)
    m = points_of(amax, int(j), idx)
    dd = np.empty(2 * NU + 1)
    cdd_fill(data, idx[:m], state.par[int(j)], model.pri, model.tune, dd, v)
    newpar = np.empty_like(state.par)
    lr, _ = csplit_core(data, prior, prop.tune, (state.k, state.par, state.hyp),
                        (int(j), np.asarray(u, dtype=float), dd, v), ll0, (newpar, np.empty(model.n, dtype=np.int64)))
    return float(lr), state.k + 1, newpar


def collapsed_merge_log_ratio(model: PlaneModel, state: PlaneState, i: int, l: int, vertical: bool = False):
    """Log ratio of the collapsed merge (i) of the pair {i, l}, the proposed k and parameters, and the
    split variables ``u`` of the reverse split."""
    data, prior, prop = model.kernel_inputs()
    ll0, _ = mix_ll(model, state.k, state.par)
    mpar = np.empty_like(state.par)
    pu = np.empty(NU)
    lr, _ = cmerge_core(data, prior, prop.tune, (state.k, state.par, state.hyp), (int(i), int(l), int(bool(vertical))),
                        ll0, (mpar, pu, np.empty(model.n, dtype=np.int64)), np.empty(model.n, dtype=np.int64))
    return float(lr), state.k - 1, mpar, pu


def collapsed_repartition_log_ratio(model: PlaneModel, state: PlaneState, i: int, l: int, u,
                                    vmerge: bool = False, vsplit: bool = False):
    """Log ratio of the collapsed re-partition (j) of the pair {i, l} with the re-split's ``u``
    (the merge by the vertical map if ``vmerge``, the split if ``vsplit``).

    Returns ``(log ratio, par, pu)``: the proposed parameters (same k; children at rows
    min(i, l) and k) and the u that splits the merged parent back into the pair.
    """
    data, prior, prop = model.kernel_inputs()
    ll0, _ = mix_ll(model, state.k, state.par)
    sc = new_scratch(model.n, model.k_max)
    sc.u[:] = np.asarray(u, dtype=float)
    lr, _ = crepart_core(data, prior, prop.tune, (state.k, state.par, state.hyp),
                         (int(i), int(l), int(bool(vmerge)), int(bool(vsplit))), ll0, sc, None)
    return float(lr), sc.newpar, sc.pu


def _collapsed_setup(model: PlaneModel, state: PlaneState):
    """A copy of ``state`` and what a move on the collapsed target needs: ``(s, st, sc, counts)``, the
    kernels' view of the copy, its scratch with the mixture log likelihood in ``sc.llc[0]`` and the
    most probable components in ``sc.amax``, and zero counts."""
    s = state.copy()
    st = s.chain()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    sc = new_scratch(model.n, model.k_max)
    sc.llc[0] = mix_pass(model.kernel_inputs()[0], s.k, s.par, sc.amax)
    return s, st, sc, counts


def collapsed_move(rng, model: PlaneModel, state: PlaneState):
    """One collapsed split-or-merge (i), then (if accepted) the allocations redrawn given the new
    parameters (the Gibbs step that makes the pair a valid kernel on the joint). Returns
    ``(new state, info)``; the input is not changed."""
    s, st, sc, counts = _collapsed_setup(model, state)
    data, prior, prop = model.kernel_inputs()
    mid, acc, lr = collapsed_split_merge(rng, data, prior, prop.tune, st, sc, counts)
    s.k = int(st.kk[0])
    if acc:
        s, _ = allocation_move(rng, model, s)
    return s, move_info(mid, acc, lr)


def jump_log_q(model: PlaneModel, k: int, par) -> float:
    """Log density of the state ``(k, par)`` under the mode jump's proposal (-inf off its support)."""
    return float(jump_logq(np.asarray(par, dtype=float), int(k), model.jlib, model.jmodes, model.pri))


def jump_draw(rng, model: PlaneModel, mode: int):
    """A draw ``(k, par)`` from mode ``mode`` of the mode jump's proposal."""
    out = np.full((model.k_max + 1, NPAR), np.nan)
    k = draw_from_mode(rng, model.jlib, model.jmodes, int(mode), model.pri, out)
    return int(k), out


def mode_jump_log_ratio(model: PlaneModel, state: PlaneState, k2: int, par2) -> float:
    """Log ratio of the mode jump (k) from ``state`` to the parameters ``(k2, par2)`` (allocations summed out)."""
    ll0, _ = mix_ll(model, state.k, state.par)
    lr, _ = modejump_core(*model.kernel_inputs(), (state.k, state.par, state.hyp), ll0, int(k2),
                          np.ascontiguousarray(par2, dtype=float), np.empty(model.n, dtype=np.int64))
    return float(lr)


def mode_jump_move(rng, model: PlaneModel, state: PlaneState):
    """One mode jump (k), then (if accepted) the allocations redrawn. Returns ``(new state, info)``."""
    s, st, sc, counts = _collapsed_setup(model, state)
    acc, lr = modejump(rng, *model.kernel_inputs(), st, sc, counts)
    s.k = int(st.kk[0])
    if acc:
        s, _ = allocation_move(rng, model, s)
    return s, move_info(M_JUMP, acc, lr)


def _jump_move(model: PlaneModel, state: PlaneState, call):
    """Run one compiled jump kernel on a copy of ``state``: ``call(st, sc, counts, info)`` changes the
    copy's arrays ``st`` (k in ``st.kk``) and writes (move id, accepted, log ratio) into ``info``."""
    s = state.copy()
    st = s.chain()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    info = np.empty(3)
    call(st, new_scratch(model.n, model.k_max), counts, info)
    s.k = int(st.kk[0])
    return s, move_info(info[0], info[1], info[2])


def split_move(rng, model: PlaneModel, state: PlaneState):
    """Split-or-merge move (e). Returns ``(new state, info)``; the input is not changed."""
    data, prior, prop = model.kernel_inputs()
    return _jump_move(model, state, lambda st, sc, counts, info: split_merge(
        rng, data, prior, prop.tune, st, sc, counts, info))


#: split and merge are one move (split with probability b_k, else merge)
merge_move = split_move


def birth_move(rng, model: PlaneModel, state: PlaneState):
    """Birth-or-death move (f). Returns ``(new state, info)``; the input is not changed."""
    _, prior, _ = model.kernel_inputs()
    return _jump_move(model, state, lambda st, sc, counts, info: birth_death(
        rng, prior, st, float(model.n), counts, info))


#: birth and death are one move (birth with probability b_k, else death)
death_move = birth_move


def weights_move(rng, model: PlaneModel, state: PlaneState):
    """(a) Gibbs update of the weights. Returns ``(new state, info)``; the input is not changed."""
    s = state.copy()
    gibbs_weights(rng, s.k, s.par, s.stats, model.pri)
    return s, move_info(M_WEIGHTS, True, 0.0)


def components_move(rng, model: PlaneModel, state: PlaneState):
    """(b) means (MH), yaws, a, b (Gibbs) of every component. Returns ``(new state, info)``;
    ``info["counts"]`` holds the proposed/accepted counts (the means' acceptance)."""
    s = state.copy()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    data, prior, _ = model.kernel_inputs()
    update_components(rng, data, prior, s.chain(), counts)
    # the yaw and size updates are Gibbs (always accepted); the means' MH
    # acceptances are in counts[M_MEAN]
    info = move_info(M_MEAN, True, np.nan)
    info["counts"] = counts
    return s, info


def hyper_move(rng, model: PlaneModel, state: PlaneState):
    """(d) MH updates of beta_a, beta_b (and beta_t). Returns ``(new state, info)``."""
    s = state.copy()
    counts = np.zeros((NMOVES, 2), dtype=np.int64)
    update_hyper(rng, s.k, s.par, s.hyp, model.pri, counts)
    info = move_info(M_BETA_A, counts[M_BETA_A, 1] > 0, np.nan)
    info["counts"] = counts
    return s, info


def allocation_move(rng, model: PlaneModel, state: PlaneState):
    """(c) Gibbs update of all allocations. Returns ``(new state, info)`` with the log likelihood."""
    s = state.copy()
    ll = alloc_pass(rng, model.kernel_inputs()[0], s.chain(), new_scratch(model.n, model.k_max))
    info = move_info(M_ALLOC, True, 0.0)
    info["log_lik"] = float(ll)
    return s, info


def junk_birth_log_ratio(model: PlaneModel, state: PlaneState, row, wstar: float, ualloc):
    """Log ratio of a junk birth of component ``row`` (NPAR,) with weight ``wstar`` and the proposed state.

    ``ualloc`` are the uniforms of the junk's points (ascending point order).
    """
    s = state.copy()
    n = model.n
    sc = new_scratch(n, model.k_max)
    sc.ualloc[:] = np.broadcast_to(np.asarray(ualloc, dtype=float), (n,))
    row = np.asarray(row, dtype=float).copy()
    tie_thickness(row, model.pri)
    lr, m = jbirth_core(*model.kernel_inputs(), s.chain(), row, float(wstar), sc)
    par = s.par.copy()
    par[:s.k + 1, W] *= 1.0 - wstar
    par[s.k + 1] = row
    par[s.k + 1, W] = wstar
    z = s.z.copy()
    z[sc.idx[:m][sc.side[:m] == 1]] = s.k + 1
    stats = np.zeros_like(s.stats)
    stats_from_z(model.xc, model.yc, model.zc, z, s.k + 1, stats)
    return float(lr), PlaneState(s.k + 1, par, z, stats, s.hyp.copy())


def junk_death_log_ratio(model: PlaneModel, state: PlaneState, r: int) -> float:
    """Log ratio of giving component ``r``'s points back to the junk."""
    return float(jdeath_core(*model.kernel_inputs(), state.chain(), int(r)))


def junk_move(rng, model: PlaneModel, state: PlaneState):
    """Junk birth-or-death move (h). Returns ``(new state, info)``; the input is not changed."""
    data, prior, prop = model.kernel_inputs()
    return _jump_move(model, state, lambda st, sc, counts, info: junk_birth_death(
        rng, data, prior, prop, st, sc, counts, info))


def merge_split_move(rng, model: PlaneModel, state: PlaneState):
    """(g) fixed-k merge-then-split. Returns ``(new state, info)``; the input is not changed."""
    data, prior, prop = model.kernel_inputs()
    return _jump_move(model, state, lambda st, sc, counts, info: merge_split(
        rng, data, prior, prop.tune, st, sc, counts, info))
