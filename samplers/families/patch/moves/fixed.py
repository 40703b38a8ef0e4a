r"""Fixed-k random-walk updates of one component: its place, its yaw, each of its four edges.

Each proposes a new row for component j, scores it with
:func:`~samplers.families.patch.moves.common.row_change` (the collapsed likelihood) and the
component's prior, and accepts by Metropolis-Hastings.  The step sizes are functions of
quantities the move leaves unchanged (t, the weight, the length, the plane's offset; not
the last allocation draw's counts, which depend on the parameters the move changes), so the
proposals are symmetric, except the along-plane edge step, whose size (one
azimuth step in metres at the edge, :math:`\sigma(s) \propto (c^2 + s^2)/|c|`) depends on the edge
itself: its Hastings ratio is included.  In the row's coordinates (centre, length, height)
an edge step is a unit-Jacobian map of the edges, so no Jacobian enters.
"""

from __future__ import annotations

import math

from bayesdock.jit import njit_exact as njit
from samplers.families.patch.density import TAIL, wrap
from samplers.families.patch.layout import Col, Glob, Move
from samplers.families.patch.moves.common import ANY_ZONE, accept, commit_row, row_change, row_frame
from samplers.families.patch.prior import log_prior_component


@njit
def _try(rng, prob, st, sc, j, proposal, counts, zone):
    """Score the proposal ``(newrow, log_q, move)`` for j (``log_q`` the proposal's Hastings term), accept
    or not, count it under ``move``.

    ``zone = (za, zb)``: the bearings (relative to j's) where j's footprint changes, when narrower than
    its window (``ANY_ZONE``: j's old and new windows).
    """
    pts, grid, pr = prob
    newrow, log_q, move = proposal
    counts[move, 0] += 1
    lp_new = log_prior_component(newrow, st.glob[Glob.BETA_T], pr)
    if lp_new == -math.inf:
        rng.random()  # the same number of draws either way
        return False
    lp_old = log_prior_component(st.comp[j], st.glob[Glob.BETA_T], pr)
    dll, i0, i1, i2, i3 = row_change(pts, grid, st, sc, j, newrow, pr.likelihood, zone)
    if accept(rng, dll + lp_new - lp_old + log_q):
        commit_row(st, sc, j, i0, i1, i2, i3, pr.likelihood)
        st.glob[Glob.LOGLIK] += dll
        counts[move, 1] += 1
        return True
    return False


@njit
def place_move(rng, prob, tune, st, sc, j, counts):
    """The centre moved along and across the plane (sizes, yaw and height kept)."""
    pts = prob.pts
    row = st.comp[j]
    ct, sn, _, _ = row_frame(row)
    t = math.exp(row[Col.LT])
    n = max(pts.phi.shape[0] * row[Col.W], 1.0)
    sd_n = tune.s_n * math.sqrt(t / n)
    e1 = rng.standard_normal()
    e2 = rng.standard_normal()
    dd = tune.s_d * e1
    dn = sd_n * e2
    new = sc.row
    for c in range(new.shape[0]):
        new[c] = row[c]
    new[Col.CX] = row[Col.CX] + dd * ct - dn * sn
    new[Col.CY] = row[Col.CY] + dd * sn + dn * ct
    return _try(rng, prob, st, sc, j, (new, 0.0, Move.PLACE), counts, ANY_ZONE)


@njit
def yaw_move(rng, prob, tune, st, sc, j, counts):
    """The yaw turned about the centre."""
    pts = prob.pts
    row = st.comp[j]
    t = math.exp(row[Col.LT])
    n = max(pts.phi.shape[0] * row[Col.W], 1.0)
    L = row[Col.LEN]
    sd = min(tune.s_th_max, tune.s_th * math.sqrt(t / (n * L * L / 12.0 + 1e-12)))
    new = sc.row
    for c in range(new.shape[0]):
        new[c] = row[c]
    new[Col.TH] = (row[Col.TH] + sd * rng.standard_normal()) % math.pi
    return _try(rng, prob, st, sc, j, (new, 0.0, Move.PLACE), counts, ANY_ZONE)


@njit
def _along_sd(s, c, step, scale):
    return scale * step * (c * c + s * s) / max(abs(c), 1e-3)


@njit
def _step_log_q(x, sd, tune):
    """Log density of an edge step x under the two-part mixture of normals of sd ``sd`` and ``s_edge_wide sd``."""
    p = tune.p_edge_wide
    wide = tune.s_edge_wide * sd
    a = math.log(1.0 - p) - math.log(sd) - 0.5 * (x / sd) ** 2
    b = math.log(p) - math.log(wide) - 0.5 * (x / wide) ** 2
    m = max(a, b)
    return m + math.log(math.exp(a - m) + math.exp(b - m))


@njit
def edge_move(rng, prob, tune, st, sc, j, which, counts):
    """One edge moved: which 0 / 1 the ends along the plane, 2 / 3 the bottom / top.

    The step is drawn from a mixture: with probability ``p_edge_wide`` ``s_edge_wide`` times wider.
    An edge past the last beam that reaches the surface (a leg's foot below the lowest channel, a
    wall's end beyond the field) sits on a plateau of flat likelihood up to the prior's bound, half a
    metre or more, which the narrow step alone crosses in hundreds of sweeps."""
    grid, pr = prob.grid, prob.pr
    row = st.comp[j]
    ct, sn, sc_along, cn = row_frame(row)
    new = sc.row
    for c in range(new.shape[0]):
        new[c] = row[c]
    e = rng.standard_normal()
    if rng.random() < tune.p_edge_wide:
        e *= tune.s_edge_wide
    log_q = 0.0
    if which < 2:
        lo = sc_along - 0.5 * row[Col.LEN]
        hi = sc_along + 0.5 * row[Col.LEN]
        s0 = lo if which == 0 else hi
        sd0 = _along_sd(s0, cn, pr.len_cell, tune.s_edge)
        s1 = s0 + sd0 * e
        sd1 = _along_sd(s1, cn, pr.len_cell, tune.s_edge)
        log_q = _step_log_q(s0 - s1, sd1, tune) - _step_log_q(s1 - s0, sd0, tune)
        if which == 0:
            lo = s1
        else:
            hi = s1
        if hi <= lo:
            rng.random()
            counts[Move.EXTENT, 0] += 1
            return False
        mid = 0.5 * (lo + hi)
        new[Col.LEN] = hi - lo
        new[Col.CX] = ct * mid - sn * cn
        new[Col.CY] = sn * mid + ct * cn
        # the zone: the old and the new edge's bearings, soft tails included
        b0 = math.atan2(sn * s0 + ct * cn, ct * s0 - sn * cn)
        b1 = math.atan2(sn * s1 + ct * cn, ct * s1 - sn * cn)
        beta = math.atan2(row[Col.CY], row[Col.CX])
        r0 = wrap(b0 - beta)
        r1 = wrap(b1 - beta)
        t = 2.0 * TAIL * grid.w_phi
        return _try(rng, prob, st, sc, j, (new, log_q, Move.EXTENT), counts, (min(r0, r1) - t, max(r0, r1) + t))
    else:
        lo = row[Col.CZ] - 0.5 * row[Col.HGT]
        hi = row[Col.CZ] + 0.5 * row[Col.HGT]
        d = tune.s_edge * pr.hgt_cell * max(abs(cn), 0.1) * e
        if which == 2:
            lo += d
        else:
            hi += d
        if hi <= lo:
            rng.random()
            counts[Move.EXTENT, 0] += 1
            return False
        new[Col.CZ] = 0.5 * (lo + hi)
        new[Col.HGT] = hi - lo
    return _try(rng, prob, st, sc, j, (new, log_q, Move.EXTENT), counts, ANY_ZONE)
