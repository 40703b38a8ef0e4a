"""The fixed-k moves: (a) the weights (Gibbs, Dirichlet), (b) each component's mean, yaw, a, b and t
(Metropolis-Hastings / Gibbs), (d) the hyperparameters beta_a, beta_b, beta_t (Gibbs)."""

from __future__ import annotations

import math

from bayesdock.jit import njit_exact as njit
from samplers.families.plane3d.layout import (
    M_A,
    M_B,
    M_BETA_A,
    M_BETA_B,
    M_BETA_T,
    M_MEAN,
    M_T,
    M_YAW,
    MX,
    MY,
    MZ,
    P_ACRIT,
    P_ALPHA,
    P_BCRIT,
    P_FREE,
    P_G,
    P_GAMMA,
    P_HA,
    P_HB,
    P_HT,
    P_KAPPA,
    P_SA,
    P_SB,
    P_ST,
    P_TCRIT,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.prior import in_box, log_vis
from samplers.families.plane3d.special import (
    PI,
    log_gamma_pdf,
    log_gammainc_p,
    rtrunc_ig,
    rvonmises,
    wrap_pi,
)


@njit
def gibbs_weights(rng, k, par, stats, pri):
    """(a) weights | allocations ~ Dirichlet(alpha + n_j), j = 0..k."""
    alpha = pri[P_ALPHA]
    tot = 0.0
    for j in range(k + 1):
        g = rng.gamma(alpha + stats[j, 0], 1.0)
        par[j, W] = g
        tot += g
    for j in range(k + 1):
        # a floor keeps log w finite when a tiny-alpha gamma underflows
        par[j, W] = max(par[j, W] / tot, 1e-300)


@njit
def scatter(st, mx, my, mz, c0):
    """Scatter of the allocated points about ``mu``: (sxx, sxy, syy, szz)."""
    n = st[0]
    dx = mx - c0[0]
    dy = my - c0[1]
    dz = mz - c0[2]
    sxx = max(st[4] - 2.0 * dx * st[1] + n * dx * dx, 0.0)
    sxy = st[5] - dx * st[2] - dy * st[1] + n * dx * dy
    syy = max(st[6] - 2.0 * dy * st[2] + n * dy * dy, 0.0)
    szz = max(st[7] - 2.0 * dz * st[3] + n * dz * dz, 0.0)
    return sxx, sxy, syy, szz


@njit
def update_components(rng, data, prior, chain, counts):
    """(b) per component: mean (independence MH), yaw, a, b and (free family) t (exact Gibbs)."""
    k, par, stats, hyp = chain.kk[0], chain.par, chain.stats, chain.hyp
    pri, box, c0 = prior.pri, prior.box, data.c0
    gamma = pri[P_GAMMA]
    g1 = 1.0 / gamma - 1.0
    kappa = pri[P_KAPPA]
    free = pri[P_FREE] != 0.0
    for j in range(1, k + 1):
        st = stats[j]
        n = st[0]
        th = par[j, TH]
        a = par[j, A]
        b = par[j, B]
        t = par[j, T]
        # --- mean: propose from N(xbar, Sigma/n) (or the box if empty); accept
        # for the box and the visibility prior (the likelihood cancels)
        if n > 0.0:
            c = math.cos(th)
            s = math.sin(th)
            e1 = rng.standard_normal() * math.sqrt(a / n)
            e2 = rng.standard_normal() * math.sqrt(t / n)
            e3 = rng.standard_normal() * math.sqrt(b / n)
            nx = c0[0] + st[1] / n + c * e1 - s * e2
            ny = c0[1] + st[2] / n + s * e1 + c * e2
            nz = c0[2] + st[3] / n + e3
        else:
            nx = box[0, 0] + (box[1, 0] - box[0, 0]) * rng.random()
            ny = box[0, 1] + (box[1, 1] - box[0, 1]) * rng.random()
            nz = box[0, 2] + (box[1, 2] - box[0, 2]) * rng.random()
        counts[M_MEAN, 0] += 1
        if in_box(nx, ny, nz, box):
            lr = 0.0
            if kappa > 0.0:
                lr = (log_vis(th, nx, ny, kappa, 0.0) - log_vis(th, par[j, MX], par[j, MY], kappa, 0.0))
            if lr >= 0.0 or math.log(rng.random()) < lr:
                par[j, MX] = nx
                par[j, MY] = ny
                par[j, MZ] = nz
                counts[M_MEAN, 1] += 1
        sxx, sxy, syy, szz = scatter(st, par[j, MX], par[j, MY], par[j, MZ], c0)
        # --- yaw: 2 theta | rest ~ von Mises (data phasor + visibility phasor);
        # the coefficient (1/t - 1/a)/2 is g1/(2a) in the fixed family
        cc = 0.5 * (1.0 / t - 1.0 / a)
        px = cc * 0.5 * (sxx - syy)
        py = cc * sxy
        if kappa > 0.0:
            phi = math.atan2(par[j, MY], par[j, MX]) + 0.5 * PI
            px += kappa * math.cos(2.0 * phi)
            py += kappa * math.sin(2.0 * phi)
        psi = rvonmises(rng, math.atan2(py, px), math.sqrt(px * px + py * py))
        th = wrap_pi(0.5 * psi)
        par[j, TH] = th
        counts[M_YAW, 0] += 1
        counts[M_YAW, 1] += 1
        # --- sizes: truncated inverse gammas
        c = math.cos(th)
        s = math.sin(th)
        nsn = max(sxx * s * s - 2.0 * sxy * s * c + syy * c * c, 0.0)
        if free:
            # a | . ~ IG(s_a + n/2, beta_a + S_dd/2), t | . ~ IG(s_t + n/2, beta_t + S_nn/2)
            sdd = max(sxx + syy - nsn, 0.0)
            par[j, A] = rtrunc_ig(rng, pri[P_SA] + 0.5 * n, hyp[0] + 0.5 * sdd, pri[P_ACRIT])
            par[j, T] = rtrunc_ig(rng, pri[P_ST] + 0.5 * n, hyp[2] + 0.5 * nsn, pri[P_TCRIT])
            counts[M_T, 0] += 1
            counts[M_T, 1] += 1
        else:
            # |Sigma| = gamma a^2 b: a | . ~ IG(s_a + n, beta_a + (S_dd + S_nn/gamma)/2)
            srho = sxx + syy + g1 * nsn
            par[j, A] = rtrunc_ig(rng, pri[P_SA] + n, hyp[0] + 0.5 * srho, pri[P_ACRIT])
            par[j, T] = gamma * par[j, A]
        par[j, B] = rtrunc_ig(rng, pri[P_SB] + 0.5 * n, hyp[1] + 0.5 * szz, pri[P_BCRIT])
        counts[M_A, 0] += 1
        counts[M_A, 1] += 1
        counts[M_B, 0] += 1
        counts[M_B, 1] += 1


@njit
def update_hyper(rng, k, par, hyp, pri, counts):
    """(d) beta_a, beta_b (and beta_t in the free family): independence MH.

    Target: ``beta^(g + k s - 1) exp(-(h + sum 1/a_j) beta) / P(s, beta/crit)^k``
    (the Gamma hyperprior times k truncated IG priors).  Proposal: an equal
    mixture of the untruncated Gamma conditional (exact when the truncation
    is negligible) and the hyperprior Gamma(g, h) (which reaches the small-beta
    tail, where the truncation makes the a's nearly independent of beta and
    the conditional proposal alone mixes very slowly).
    """
    g = pri[P_G]
    nq = 3 if pri[P_FREE] != 0.0 else 2
    for q in range(nq):
        if q == 0:
            col, sh, crit, h, mid = A, pri[P_SA], pri[P_ACRIT], pri[P_HA], M_BETA_A
        elif q == 1:
            col, sh, crit, h, mid = B, pri[P_SB], pri[P_BCRIT], pri[P_HB], M_BETA_B
        else:
            col, sh, crit, h, mid = T, pri[P_ST], pri[P_TCRIT], pri[P_HT], M_BETA_T
        si = 0.0
        for j in range(1, k + 1):
            si += 1.0 / par[j, col]
        shc = g + k * sh
        rc = h + si
        if rng.random() < 0.5:
            prop = rng.gamma(shc, 1.0 / rc)
        else:
            prop = rng.gamma(g, 1.0 / h)
        counts[mid, 0] += 1
        if not (prop > 0.0):
            continue
        old = hyp[q]
        lt_new = (shc - 1.0) * math.log(prop) - rc * prop - k * log_gammainc_p(sh, prop / crit)
        lt_old = (shc - 1.0) * math.log(old) - rc * old - k * log_gammainc_p(sh, old / crit)
        q1n = log_gamma_pdf(prop, shc, rc)
        q2n = log_gamma_pdf(prop, g, h)
        q1o = log_gamma_pdf(old, shc, rc)
        q2o = log_gamma_pdf(old, g, h)
        lq_new = max(q1n, q2n) + math.log1p(math.exp(-abs(q1n - q2n)))
        lq_old = max(q1o, q2o) + math.log1p(math.exp(-abs(q1o - q2o)))
        lr = lt_new - lt_old + lq_old - lq_new
        if lr >= 0.0 or math.log(rng.random()) < lr:
            hyp[q] = prop
            counts[mid, 1] += 1
