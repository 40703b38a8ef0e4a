r"""Split one patch into two abutting ones, or merge two into one, along the plane or up it.

The bijection, its Jacobian and the acceptance ratio are derived in ``docs/patch_model.md`` §7.
A parent row ``(w, theta, x, y, z, L, H, tau)`` and the auxiliaries
``u = (u1, g, d_theta, d_n, d_s, d_e, d_tau, u_w)`` map to two children; in the parent's frame
(direction d, normal n, centre c):

* **along** (cut across the length): the lengths ``L1 = u1 (L - g)``, ``L2 = (1 - u1)(L - g)``
  (a gap g between them), centres ``c + (-L/2 + L1/2) d + d_n n`` and
  ``c + (L/2 - L2/2) d - d_n n``, heights ``H exp(+-d_e)``, centre heights ``z +- d_s``;
* **up** (cut across the height): heights ``u1 (H - g)``, ``(1 - u1)(H - g)`` stacked with the gap
  g, centres ``c +- d_s d +- d_n n``, lengths ``L exp(+-d_e)``;
* both: yaws ``theta +- d_theta``, ``tau +- d_tau``, weights ``w u_w``, ``w (1 - u_w)``.

Child 1 is the lower one (along d, or in z), so the merge recovers the labelling from the pair.
:math:`|J| = 32\, w\, H\, (L - g)` (along) and :math:`32\, w\, L\, (H - g)` (up).  ``u_w`` is drawn
from a Beta about the children's share of the angular area, :math:`N_1 / (N_1 + N_2)`: two abutting
halves of one surface with that share give every return the parent's density.
"""

from __future__ import annotations

import math

import numpy as np

from bayesdock.jit import njit_exact as njit
from samplers.families.patch import density as D
from samplers.families.patch.layout import NCOL, Col, Glob, Move
from samplers.families.patch.moves.common import (
    accept,
    axial_diff,
    commit_full,
    full_change,
    lbeta_pdf,
    lnorm,
    move_probs,
)
from samplers.families.patch.prior import log_prior_component, log_prior_k


@njit
def _ncdf(x):
    return 0.5 * math.erfc(-x * _SQRT1_2)


NAUX = 9
U1, GAP, DTH, DN, DS, DE, DTAU, UW, SHORT = range(NAUX)
#: the maps: the cut across the length (along) or the height (up); the other extent either perturbed
#: in log ratio or kept by one child and shortened within its span for the other (nested)
ALONG, UP, ALONG_NESTED, UP_NESTED = 0, 1, 2, 3
_SQRT1_2 = 0.7071067811865476
_ID_SPLIT = int(Move.SPLIT)
_ID_MERGE = int(Move.MERGE)


@njit
def _cut_is_up(mode):
    return mode == UP or mode == UP_NESTED


@njit
def _nested(mode):
    return mode == ALONG_NESTED or mode == UP_NESTED


@njit
def split_map(par, aux, mode, c1, c2):
    """Children of ``par`` given ``aux`` under map ``mode``; returns log |J| (``docs/patch_model.md`` §7)."""
    th = par[Col.TH]
    ct = math.cos(th)
    st = math.sin(th)
    cd = ct * par[Col.CX] + st * par[Col.CY]
    cn = -st * par[Col.CX] + ct * par[Col.CY]
    w = par[Col.W]
    for c in range(NCOL):
        c1[c] = par[c]
        c2[c] = par[c]
    c1[Col.W] = w * aux[UW]
    c2[Col.W] = w * (1.0 - aux[UW])
    c1[Col.TH] = (th + aux[DTH]) % math.pi
    c2[Col.TH] = (th - aux[DTH]) % math.pi
    c1[Col.LT] = par[Col.LT] + aux[DTAU]
    c2[Col.LT] = par[Col.LT] - aux[DTAU]
    up = _cut_is_up(mode)
    # the cut extent E at position q_cut, the shared extent F at position q_sh
    E = par[Col.HGT] if up else par[Col.LEN]
    F = par[Col.LEN] if up else par[Col.HGT]
    q_cut = par[Col.CZ] if up else cd
    q_sh = cd if up else par[Col.CZ]
    S = E - aux[GAP]
    E1 = aux[U1] * S
    E2 = (1.0 - aux[U1]) * S
    p1 = q_cut - 0.5 * E + 0.5 * E1
    p2 = q_cut + 0.5 * E - 0.5 * E2
    if _nested(mode):
        ue = aux[DE]
        short = aux[SHORT]
        s_pos = q_sh + (aux[DS] - 0.5) * (1.0 - ue) * F
        F1, s1 = (ue * F, s_pos) if short == 0.0 else (F, q_sh)
        F2, s2 = (F, q_sh) if short == 0.0 else (ue * F, s_pos)
        ljac = math.log(8.0 * w * S * (1.0 - ue) * F * F)
    else:
        F1 = F * math.exp(aux[DE])
        F2 = F * math.exp(-aux[DE])
        s1 = q_sh + aux[DS]
        s2 = q_sh - aux[DS]
        ljac = math.log(32.0 * w * S * F)
    if up:
        c1[Col.HGT], c2[Col.HGT], c1[Col.CZ], c2[Col.CZ] = E1, E2, p1, p2
        c1[Col.LEN], c2[Col.LEN] = F1, F2
        d1, d2 = s1, s2
    else:
        c1[Col.LEN], c2[Col.LEN] = E1, E2
        c1[Col.HGT], c2[Col.HGT], c1[Col.CZ], c2[Col.CZ] = F1, F2, s1, s2
        d1, d2 = p1, p2
    n1 = cn + aux[DN]
    n2 = cn - aux[DN]
    c1[Col.CX] = ct * d1 - st * n1
    c1[Col.CY] = st * d1 + ct * n1
    c2[Col.CX] = ct * d2 - st * n2
    c2[Col.CY] = st * d2 + ct * n2
    return ljac


@njit
def merge_map(ra, rb, mode, par, aux):
    """The parent and auxiliaries of the pair (ra, rb) (either order) under map ``mode``.

    Returns (log |J| of the split, swapped), ``swapped`` True when ``rb`` is child 1 (the lower one
    on the cut axis); log |J| is -inf when no split of this map gives the pair.
    """
    d_ab = axial_diff(ra[Col.TH], rb[Col.TH])
    th = (rb[Col.TH] + 0.5 * d_ab) % math.pi
    ct = math.cos(th)
    st = math.sin(th)
    up = _cut_is_up(mode)
    if up:
        swapped = rb[Col.CZ] < ra[Col.CZ]
    else:
        swapped = ct * rb[Col.CX] + st * rb[Col.CY] < ct * ra[Col.CX] + st * ra[Col.CY]
    r1 = rb if swapped else ra
    r2 = ra if swapped else rb
    for c in range(NCOL):
        par[c] = 0.0
    for c in range(NAUX):
        aux[c] = 0.0
    w = r1[Col.W] + r2[Col.W]
    par[Col.W] = w
    par[Col.TH] = th
    aux[UW] = r1[Col.W] / w
    aux[DTH] = axial_diff(r1[Col.TH], th)
    par[Col.LT] = 0.5 * (r1[Col.LT] + r2[Col.LT])
    aux[DTAU] = 0.5 * (r1[Col.LT] - r2[Col.LT])
    p1d = ct * r1[Col.CX] + st * r1[Col.CY]
    p2d = ct * r2[Col.CX] + st * r2[Col.CY]
    p1n = -st * r1[Col.CX] + ct * r1[Col.CY]
    p2n = -st * r2[Col.CX] + ct * r2[Col.CY]
    cn = 0.5 * (p1n + p2n)
    aux[DN] = 0.5 * (p1n - p2n)
    if up:
        E1, E2, p1, p2 = r1[Col.HGT], r2[Col.HGT], r1[Col.CZ], r2[Col.CZ]
        F1, F2, s1, s2 = r1[Col.LEN], r2[Col.LEN], p1d, p2d
    else:
        E1, E2, p1, p2 = r1[Col.LEN], r2[Col.LEN], p1d, p2d
        F1, F2, s1, s2 = r1[Col.HGT], r2[Col.HGT], r1[Col.CZ], r2[Col.CZ]
    E = (p2 - p1) + 0.5 * (E1 + E2)
    q_cut = p1 + 0.5 * E - 0.5 * E1
    S = E1 + E2
    aux[GAP] = E - S
    aux[U1] = E1 / S
    ljac = -np.inf
    if _nested(mode):
        if F1 < F2:
            F, q_sh, ue, short, sp = F2, s2, F1 / F2, 0.0, s1
        else:
            F, q_sh, ue, short, sp = F1, s1, F2 / F1, 1.0, s2
        aux[DE] = ue
        aux[SHORT] = short
        aux[DS] = (sp - q_sh) / ((1.0 - ue) * F) + 0.5 if ue < 1.0 else 0.5
        if E > 0.0 and S > 0.0 and 0.0 < ue < 1.0 and 0.0 < aux[DS] < 1.0:
            ljac = math.log(8.0 * w * S * (1.0 - ue) * F * F)
    else:
        F = math.sqrt(F1 * F2)
        q_sh = 0.5 * (s1 + s2)
        aux[DE] = 0.5 * math.log(F1 / F2)
        aux[DS] = 0.5 * (s1 - s2)
        if E > 0.0 and S > 0.0:
            ljac = math.log(32.0 * w * S * F)
    if up:
        par[Col.HGT], par[Col.CZ], par[Col.LEN] = E, q_cut, F
        cd = q_sh
    else:
        par[Col.LEN], par[Col.HGT], par[Col.CZ] = E, F, q_sh
        cd = q_cut
    par[Col.CX] = ct * cd - st * cn
    par[Col.CY] = st * cd + ct * cn
    return ljac, swapped


@njit
def _yaw_log_q(x, tune):
    """Log density of the yaw perturbation: a two-part normal mixture truncated to |x| < pi/4."""
    if not abs(x) < 0.25 * math.pi:
        return -np.inf
    q = 0.25 * math.pi
    p = tune.sm_p_wide
    z = (p * (2.0 * _ncdf(q / tune.sm_th_wide) - 1.0) + (1.0 - p) * (2.0 * _ncdf(q / tune.sm_th) - 1.0))
    f = (p * math.exp(lnorm(x, tune.sm_th_wide)) + (1.0 - p) * math.exp(lnorm(x, tune.sm_th)))
    return math.log(f / z) if f > 0.0 else -np.inf


@njit
def _gap_log_q(g, ext, tune):
    """Log density of the gap: N(0, (sm_gap E)^2) truncated to |g| < E, mixed with the uniform on (-E, E).

    The narrow part proposes abutting halves; the wide one a surface seen in two runs with a stretch
    between them hidden by something nearer (a wall behind a box), which the narrow part would
    propose with a density of e^-17 at a gap of a fifth of the length."""
    narrow = math.exp(lnorm(g, tune.sm_gap * ext)) / (2.0 * _ncdf(1.0 / tune.sm_gap) - 1.0)
    return math.log((1.0 - tune.sm_p_gap_wide) * narrow + tune.sm_p_gap_wide / (2.0 * ext))


@njit
def aux_log_q(aux, par, mode, m_area, tune):
    """Log density of the auxiliaries under map ``mode`` (u_w given the children's area share ``m_area``)."""
    ext = par[Col.HGT] if _cut_is_up(mode) else par[Col.LEN]
    lq = lbeta_pdf(aux[U1], 2.0, 2.0)
    if not abs(aux[GAP]) < ext:
        return -np.inf
    lq += _gap_log_q(aux[GAP], ext, tune)
    lq += _yaw_log_q(aux[DTH], tune)
    lq += lnorm(aux[DN], tune.sm_n)
    if _nested(mode):  # u_e and the short child's place uniform on (0, 1), which child is short: 1/2
        if not (0.0 < aux[DE] < 1.0 and 0.0 < aux[DS] < 1.0):
            return -np.inf
        lq += math.log(0.5)
    else:
        lq += lnorm(aux[DS], tune.sm_z)
        lq += lnorm(aux[DE], tune.sm_h)
    lq += lnorm(aux[DTAU], tune.sm_lt)
    if not (0.0 < m_area < 1.0):
        return -np.inf
    lq += lbeta_pdf(aux[UW], tune.sm_conc * m_area, tune.sm_conc * (1.0 - m_area))
    return lq


@njit
def _draw_aux(rng, par, mode, tune, aux):
    """All auxiliaries but u_w (which needs the children's areas)."""
    ext = par[Col.HGT] if _cut_is_up(mode) else par[Col.LEN]
    aux[U1] = rng.beta(2.0, 2.0)
    if rng.random() < tune.sm_p_gap_wide:
        g = ext * (2.0 * rng.random() - 1.0)
    else:
        while True:
            g = tune.sm_gap * ext * rng.standard_normal()
            if abs(g) < ext:
                break
    aux[GAP] = g
    while True:
        sd = tune.sm_th_wide if rng.random() < tune.sm_p_wide else tune.sm_th
        x = sd * rng.standard_normal()
        if abs(x) < 0.25 * math.pi:
            break
    aux[DTH] = x
    aux[DN] = tune.sm_n * rng.standard_normal()
    if _nested(mode):
        aux[DS] = rng.random()
        aux[DE] = rng.random()
        aux[SHORT] = 1.0 if rng.random() < 0.5 else 0.0
    else:
        aux[DS] = tune.sm_z * rng.standard_normal()
        aux[DE] = tune.sm_h * rng.standard_normal()
        aux[SHORT] = 0.0
    aux[DTAU] = tune.sm_lt * rng.standard_normal()


@njit
def draw_mode(rng, tune):
    """The map of a split or merge: up with probability p_vertical, nested with probability p_nested."""
    up = rng.random() < tune.p_vertical
    nested = rng.random() < tune.p_nested
    if nested:
        return UP_NESTED if up else ALONG_NESTED
    return UP if up else ALONG


@njit
def closeness(ra, rb, mode, tune):
    """How likely the merge is to pick the pair: exp(-(yaw, offset and gap differences in tune's scales)).

    The gap is along the map's cut axis; the plain maps also count the misalignment on the other axis
    (a nested pair's short piece may sit anywhere along its partner).
    """
    d_ab = axial_diff(ra[Col.TH], rb[Col.TH])
    th = (rb[Col.TH] + 0.5 * d_ab) % math.pi
    ct = math.cos(th)
    st = math.sin(th)
    off = abs(-st * (ra[Col.CX] - rb[Col.CX]) + ct * (ra[Col.CY] - rb[Col.CY]))
    sep_d = abs(ct * (ra[Col.CX] - rb[Col.CX]) + st * (ra[Col.CY] - rb[Col.CY]))
    sep_z = abs(ra[Col.CZ] - rb[Col.CZ])
    if _cut_is_up(mode):
        gap = max(0.0, sep_z - 0.5 * (ra[Col.HGT] + rb[Col.HGT]))
        mis = sep_d
    else:
        gap = max(0.0, sep_d - 0.5 * (ra[Col.LEN] + rb[Col.LEN]))
        mis = sep_z
    if _nested(mode):
        mis = 0.0
    return math.exp(-(abs(d_ab) / tune.mg_th + off / tune.mg_off + (gap + mis) / tune.mg_gap))


@njit
def pair_log_prob(comp, k, a, b, vertical, tune):
    """log P(the merge picks the pair {a, b}): a uniform first member, the second by closeness."""
    p = 0.0
    for first, second in ((a, b), (b, a)):
        tot = 0.0
        for l in range(k):  # noqa: E741
            if l != first:
                tot += closeness(comp[first], comp[l], vertical, tune)
        if tot > 0.0:
            p += closeness(comp[first], comp[second], vertical, tune) / tot
    return math.log(p / k) if p > 0.0 else -np.inf


@njit
def log_dirichlet_ratio(alpha, m, wa, wb, w):
    """log of Dir_{m+1}(.., wa, wb, ..) / Dir_m(.., w, ..): one weight w of m split into wa + wb."""
    return (math.lgamma((m + 1) * alpha) - math.lgamma(m * alpha) - math.lgamma(alpha)
            + (alpha - 1.0) * (math.log(wa) + math.log(wb) - math.log(w)))


@njit
def split_log_ratio(pr, tune, k, dll, bt, split, big, aux_q):
    """log A of a split of ``par`` (in the k-component state) into ``c1``, ``c2`` (``split = (par, c1,
    c2)``; rows ia, ib of the (k+1)-component ``comp_big``, ``big = (comp_big, ia, ib)``), with
    log-likelihood change ``dll`` and beta_t ``bt``; ``aux_q = (aux, ljac, vertical, m_area)``: the
    auxiliary draws, the log Jacobian, the map (up or along) and the area share the weight's
    proposal centres on."""
    par, c1, c2 = split
    comp_big, ia, ib = big
    aux, ljac, vertical, m_area = aux_q
    lb, _ = move_probs(k, pr.k_max)
    _, ld = move_probs(k + 1, pr.k_max)
    lr = dll + log_prior_k(k + 1, pr) - log_prior_k(k, pr) + math.log(k + 1.0)
    lr += log_dirichlet_ratio(pr.alpha, k + 1, c1[Col.W], c2[Col.W], par[Col.W])
    lr += log_prior_component(c1, bt, pr) + log_prior_component(c2, bt, pr) - log_prior_component(par, bt, pr)
    lr += pair_log_prob(comp_big, k + 1, ia, ib, vertical, tune) + ld
    lr -= lb + math.log(1.0 / k) + aux_log_q(aux, par, vertical, m_area, tune)
    return lr + ljac


@njit
def _area_share(sc, k2, ia, ib, kappa, grid):
    D.geometry(sc.comp, k2, grid, sc.geo)
    n1 = D.normaliser(sc.geo, k2, ia, kappa, grid)
    n2 = D.normaliser(sc.geo, k2, ib, kappa, grid)
    return n1 / (n1 + n2) if n1 + n2 > 0.0 else -1.0


@njit
def split_move(rng, prob, tune, st, sc, counts, info):
    """Split a random component (along or up); ``info`` gets (Move.SPLIT, accepted, log A)."""
    pts, grid, pr = prob
    k = st.k[0]
    counts[Move.SPLIT, 0] += 1
    info[0] = float(_ID_SPLIT)
    info[1] = 0
    info[2] = -np.inf
    j = rng.integers(0, k)
    vertical = draw_mode(rng, tune)
    aux = np.empty(NAUX)
    _draw_aux(rng, st.comp[j], vertical, tune, aux)
    par = st.comp[j].copy()
    for a in range(k):
        for c in range(NCOL):
            sc.comp[a, c] = st.comp[a, c]
    for c in range(st.glob.shape[0]):
        sc.glob[c] = st.glob[c]
    aux[UW] = 0.5
    c1 = sc.row
    c2 = sc.row2
    ljac = split_map(par, aux, vertical, c1, c2)
    if not math.isfinite(ljac):
        rng.random()
        return False
    for c in range(NCOL):
        sc.comp[j, c] = c1[c]
        sc.comp[k, c] = c2[c]
    m = _area_share(sc, k + 1, j, k, st.glob[Glob.KAPPA], grid)
    if not (0.0 < m < 1.0):
        rng.random()
        return False
    aux[UW] = rng.beta(tune.sm_conc * m, tune.sm_conc * (1.0 - m))
    ljac = split_map(par, aux, vertical, c1, c2)
    if not (c1[Col.W] > 0.0 and c2[Col.W] > 0.0):
        rng.random()
        return False
    for c in range(NCOL):
        sc.comp[j, c] = c1[c]
        sc.comp[k, c] = c2[c]
    bt = st.glob[Glob.BETA_T]
    if log_prior_component(c1, bt, pr) == -np.inf or log_prior_component(c2, bt, pr) == -np.inf:
        rng.random()
        return False
    ll = full_change(pts, grid, sc, k + 1, pr.likelihood)
    dll = ll - st.glob[Glob.LOGLIK] if pr.likelihood == 1 else 0.0
    lr = split_log_ratio(pr, tune, k, dll, bt, (par, c1, c2), (sc.comp, j, k), (aux, ljac, vertical, m))
    info[2] = lr
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k + 1, pr.likelihood)
        counts[Move.SPLIT, 1] += 1
        info[1] = 1
        return True
    return False


@njit
def merge_move(rng, prob, tune, st, sc, counts, info):
    """Merge a pair chosen by :func:`pair_log_prob`'s rule; ``info`` gets (Move.MERGE, accepted, log A)."""
    pts, grid, pr = prob
    k = st.k[0]
    counts[Move.MERGE, 0] += 1
    info[0] = float(_ID_MERGE)
    info[1] = 0
    info[2] = -np.inf
    vertical = draw_mode(rng, tune)
    a = rng.integers(0, k)
    tot = 0.0
    for l in range(k):  # noqa: E741
        if l != a:
            tot += closeness(st.comp[a], st.comp[l], vertical, tune)
    u = rng.random() * tot
    b = -1
    acc = 0.0
    for l in range(k):  # noqa: E741
        if l == a:
            continue
        acc += closeness(st.comp[a], st.comp[l], vertical, tune)
        b = l
        if u < acc:
            break
    if b < 0 or tot <= 0.0:
        rng.random()
        return False
    par = np.empty(NCOL)
    aux = np.empty(NAUX)
    ljac, swapped = merge_map(st.comp[a], st.comp[b], vertical, par, aux)
    i1 = b if swapped else a
    i2 = a if swapped else b
    # the children's area share, in the current state (the split's proposed state)
    kappa = st.glob[Glob.KAPPA]
    n1 = D.normaliser(st.geo, k, i1, kappa, grid)
    n2 = D.normaliser(st.geo, k, i2, kappa, grid)
    m = n1 / (n1 + n2) if n1 + n2 > 0.0 else -1.0
    bt = st.glob[Glob.BETA_T]
    # the merged state: parent at min(a, b), the last row moved into max(a, b)
    lo = min(a, b)
    hi = max(a, b)
    for r in range(k):
        for c in range(NCOL):
            sc.comp[r, c] = st.comp[r, c]
    for c in range(st.glob.shape[0]):
        sc.glob[c] = st.glob[c]
    for c in range(NCOL):
        sc.comp[lo, c] = par[c]
    if hi != k - 1:
        for c in range(NCOL):
            sc.comp[hi, c] = st.comp[k - 1, c]
    if log_prior_component(par, bt, pr) == -np.inf or not (0.0 < m < 1.0) or ljac == -np.inf:
        rng.random()
        return False
    ll = full_change(pts, grid, sc, k - 1, pr.likelihood)
    dll = ll - st.glob[Glob.LOGLIK] if pr.likelihood == 1 else 0.0
    lr = -split_log_ratio(pr, tune, k - 1, -dll, bt, (par, st.comp[i1], st.comp[i2]), (st.comp, i1, i2),
                          (aux, ljac, vertical, m))
    info[2] = lr
    if accept(rng, lr):
        sc.glob[Glob.LOGLIK] = ll if pr.likelihood == 1 else 0.0
        commit_full(st, sc, k - 1, pr.likelihood)
        counts[Move.MERGE, 1] += 1
        info[1] = 1
        return True
    return False


@njit
def split_merge_move(rng, prob, tune, st, sc, counts, info):
    """Split with probability b_k, else merge."""
    pr = prob.pr
    k = st.k[0]
    lb, _ = move_probs(k, pr.k_max)
    if rng.random() < math.exp(lb):
        return split_move(rng, prob, tune, st, sc, counts, info)
    return merge_move(rng, prob, tune, st, sc, counts, info)
