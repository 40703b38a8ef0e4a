r"""The mode jump: an independence proposal of a whole configuration from templates of the posterior's modes.

The chains keep the local modes of their starts: a surface cut differently, or one more patch
on a few returns, is tens of nats away through states that split/merge and birth/death rarely
cross (``docs/patch_model.md`` §9).  This move proposes a whole state -- k, the weights and every
component's row; the detection falloff and beta_t are kept -- from a fixed mixture of M modes
(:class:`~samplers.families.patch.layout.Jump`, built from pilot runs by
:func:`samplers.families.patch.modes.jump_library`):

.. math::

    q(\theta) = \frac1M \sum_{m:\, k_m = k} q_m(\theta), \qquad
    q_m(\theta) = \frac1{k!} \sum_\sigma \mathrm{Dir}(w \mid \alpha_{m0}, \alpha_{m\sigma(1)}, \dots)
        \prod_j q_{m\sigma(j)}(x_j),

the sum over the k! labellings making q label-invariant as the posterior is (its permanent,
:func:`samplers.families.labelling.log_permanent`).  A template's density of a row ``x_j`` is a
product of independent parts in the template's frame (:class:`~samplers.families.patch.layout.JumpCol`):
normals of the along-plane coordinates of the two ends and of the centre's offset across the
plane, a normal of the bottom edge truncated to the floor and of the top edge truncated to the
ceiling, a normal of log t, and a von Mises of twice the yaw.  From the row's coordinates
(yaw, centre, length, height, log t) to these the map is a rotation and two unit-determinant
linear maps, so no Jacobian enters.  As a reversible jump the dimension-matching variables are
the new state forwards and the old one backwards, and the map exchanges them (|J| = 1); the move
is tried ``Jump.tries`` times in every sweep in every state, so its choice probability cancels:

.. math::

    \log A = \log p(\theta' \mid x) - \log p(\theta \mid x) + \log q(\theta) - \log q(\theta').

A state whose k no mode has, or with k above :data:`JUMP_KMAX`, has q = 0: the move never leaves
it, and never proposes it.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.labelling import log_mean_exp, log_permanent
from samplers.families.patch.layout import Col, Glob, Move
from samplers.families.patch.layout import JumpCol as J
from samplers.families.patch.moves.common import accept, commit_full, full_change, von_mises
from samplers.families.patch.prior import log_prior_state

__all__ = ["JUMP_KMAX", "template_log_q", "jump_log_q", "jump_draw", "jump_move"]

#: the most components a mode may have (the permanent costs 2^k k)
JUMP_KMAX = 12
_ID_JUMP = int(Move.JUMP)


@njit
def _coords(row, jr):
    """A row read in template jr's frame: (along of its first end, of its second, across, bottom, top)."""
    dx = row[Col.CX] - jr[J.CX]
    dy = row[Col.CY] - jr[J.CY]
    u = jr[J.CT] * dx + jr[J.ST] * dy
    v = -jr[J.ST] * dx + jr[J.CT] * dy
    half = 0.5 * row[Col.LEN]
    hh = 0.5 * row[Col.HGT]
    return u - half, u + half, v, row[Col.CZ] - hh, row[Col.CZ] + hh


@njit
def template_log_q(row, jr, pr):
    """Log density of a row's geometry and log t (its weight aside) under template ``jr``; -inf off its support."""
    a, b, v, zl, zh = _coords(row, jr)
    if zl < pr.z_floor or zh > pr.z_ceil:
        return -np.inf
    lq = jr[J.K0] + jr[J.KAPPA] * math.cos(2.0 * (row[Col.TH] - jr[J.TH]))
    e = (a - jr[J.M_A]) / jr[J.S_A]
    s = e * e
    e = (b - jr[J.M_B]) / jr[J.S_B]
    s += e * e
    e = (v - jr[J.M_V]) / jr[J.S_V]
    s += e * e
    e = (zl - jr[J.M_ZL]) / jr[J.S_ZL]
    s += e * e
    e = (zh - jr[J.M_ZH]) / jr[J.S_ZH]
    s += e * e
    e = (row[Col.LT] - jr[J.M_LT]) / jr[J.S_LT]
    s += e * e
    return lq - 0.5 * s


@njit
def jump_log_q(comp, k, w0, jl, pr, G, f):
    """log q of the state (rows ``comp[:k]``, junk weight ``w0``) under the mode jump's proposal.

    ``G`` (at least k x k) and ``f`` (at least 2^k) are scratch.
    """
    M = jl.k.shape[0]
    if M == 0 or k > JUMP_KMAX or not (w0 > 0.0):
        return -np.inf
    lw0 = math.log(w0)
    vals = np.empty(M)
    for m in range(M):
        vals[m] = -np.inf
        if jl.k[m] != k:
            continue
        off = jl.off[m]
        for j in range(k):
            wj = comp[j, Col.W]
            lwj = math.log(wj) if wj > 0.0 else -np.inf
            for l in range(k):  # noqa: E741
                jr = jl.rows[off + l]
                al = jr[J.ALPHA]
                G[j, l] = template_log_q(comp[j], jr, pr) + (al - 1.0) * lwj - math.lgamma(al)
        vals[m] = jl.const[m] + (jl.alpha0[m] - 1.0) * lw0 + log_permanent(G, k, f)
    return log_mean_exp(vals)


@njit
def _normal_above(rng, m, s, lo):
    """N(m, s^2) truncated to [lo, inf) by rejection (the library keeps m >= lo: at least half is kept)."""
    for _ in range(10000):
        x = m + s * rng.standard_normal()
        if x >= lo:
            return x
    return lo


@njit
def jump_draw(rng, jl, m, pr, comp):
    """Draw mode m's configuration into ``comp[:k]`` in a uniformly random order; returns (k, junk weight).

    The rows may fall outside the prior's support (a non-positive length, say): the move's
    acceptance test rejects them.
    """
    k = jl.k[m]
    off = jl.off[m]
    g0 = rng.gamma(jl.alpha0[m], 1.0)
    s = g0
    for l in range(k):  # noqa: E741
        jr = jl.rows[off + l]
        x = comp[l]
        x[Col.W] = rng.gamma(jr[J.ALPHA], 1.0)
        s += x[Col.W]
        x[Col.TH] = (0.5 * von_mises(rng, 2.0 * jr[J.TH], jr[J.KAPPA])) % math.pi
        a = jr[J.M_A] + jr[J.S_A] * rng.standard_normal()
        b = jr[J.M_B] + jr[J.S_B] * rng.standard_normal()
        v = jr[J.M_V] + jr[J.S_V] * rng.standard_normal()
        zl = _normal_above(rng, jr[J.M_ZL], jr[J.S_ZL], pr.z_floor)
        zh = -_normal_above(rng, -jr[J.M_ZH], jr[J.S_ZH], -pr.z_ceil)
        x[Col.LT] = jr[J.M_LT] + jr[J.S_LT] * rng.standard_normal()
        u = 0.5 * (a + b)
        x[Col.CX] = jr[J.CX] + u * jr[J.CT] - v * jr[J.ST]
        x[Col.CY] = jr[J.CY] + u * jr[J.ST] + v * jr[J.CT]
        x[Col.LEN] = b - a
        x[Col.CZ] = 0.5 * (zl + zh)
        x[Col.HGT] = zh - zl
    for l in range(k):  # noqa: E741
        comp[l, Col.W] /= s
    for l in range(k - 1, 0, -1):  # Fisher-Yates
        r = rng.integers(0, l + 1)
        if r != l:
            for c in range(comp.shape[1]):
                t = comp[l, c]
                comp[l, c] = comp[r, c]
                comp[r, c] = t
    return k, g0 / s


@njit
def jump_move(rng, prob, jl, st, sc, counts):
    """One mode jump; returns whether it was accepted (the allocation block then redraws the allocations)."""
    pts, grid, pr = prob
    G = sc.perm_g
    f = sc.perm_f
    counts[Move.JUMP, 0] += 1
    m = rng.integers(0, jl.k.shape[0])
    k2, w0 = jump_draw(rng, jl, m, pr, sc.comp)
    for c in range(st.glob.shape[0]):
        sc.glob[c] = st.glob[c]
    sc.glob[Glob.W0] = w0
    k = st.k[0]
    lq_old = jump_log_q(st.comp, k, st.glob[Glob.W0], jl, pr, G, f)
    ok = w0 > 0.0 and lq_old > -np.inf
    for j in range(k2):
        ok = ok and sc.comp[j, Col.W] > 0.0
    lp_new = log_prior_state(sc.comp, k2, sc.glob, pr) if ok else -np.inf
    if lp_new == -np.inf:
        rng.random()
        return False
    lq_new = jump_log_q(sc.comp, k2, w0, jl, pr, G, f)
    ll = full_change(pts, grid, sc, k2, pr.likelihood)
    dll = ll - st.glob[Glob.LOGLIK] if pr.likelihood == 1 else 0.0
    lr = dll + lp_new - log_prior_state(st.comp, k, st.glob, pr) + lq_old - lq_new
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        sc.glob[Glob.LOGPRIOR] = lp_new
        commit_full(st, sc, k2, pr.likelihood)
        counts[Move.JUMP, 1] += 1
        return True
    return False
