"""The mode jump's library (move (k), docs/rjmcmc_plane.md): the modes of short pilot runs,
matched across runs and summarised as per-component proposal densities."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from samplers.families.labelling import match
from samplers.families.plane3d.layout import (
    JALPHA,
    JC,
    JK0,
    JKAPPA,
    JLW,
    JS,
    JUMP_KMAX,
    MX,
    MY,
    MZ,
    NPAR,
    P_ACRIT,
    P_BCRIT,
    P_FREE,
    P_TCRIT,
    T_JUMP,
    TH,
    A,
    B,
    T,
    W,
)
from samplers.families.plane3d.model import PlaneModel
from samplers.families.plane3d.special import HALF_LOG_2PI

#: the mode jump's proposal scales: the pilot draws' sds times this
JUMP_INFLATE = 1.2


#: the Dirichlet concentration of the weights: the pilot's (method of moments) times this
JUMP_CONC = 0.7


#: fewest pilot draws with the pilot's most frequent k for a mode to be kept
JUMP_MIN_DRAWS = 20


def _place_distance(rows, ref):
    """Squared distances between the centres of ``rows`` (k, NPAR) and ``ref`` (k2, NPAR): (k, k2)."""
    return ((rows[:, None, MX:MZ + 1] - ref[None, :, MX:MZ + 1]) ** 2).sum(axis=2)


def mode_marginals(par):
    """One mode's per-component marginals from a run's kept draws ``par`` (S, k_max + 1, >= NPAR).

    The draws with the run's most frequent k, relabelled to the last of them by place
    (:func:`samplers.families.labelling.match` on :func:`_place_distance`: a leg's yaw is noise), give per
    component its centre (mean place, axial mean yaw, mean
    log a, log b, log t) and marginal sds (along the centre's d, n and z, of the yaw, of the
    three log sizes), and the weights their means and Dirichlet concentration (method of
    moments, the median over the weights).  Used by :func:`jump_library` and
    ``benchmarks/rj_jump_probe.py``.

    Returns
    -------
    dict or None
        ``k``, ``draws`` (how many had that k), ``centre`` (k, 7), ``sd`` (k, 7),
        ``weight_mean`` (k + 1,), ``concentration``; None without draws.
    """
    par = np.asarray(par)
    ks = np.sum(np.isfinite(par[:, 1:, W]), axis=1)
    if ks.size == 0:
        return None
    vals, cnt = np.unique(ks, return_counts=True)
    k = int(vals[np.argmax(cnt)])
    if k < 1:
        return None
    sel = par[ks == k, :k + 1, :NPAR]
    ref = sel[-1, 1:]
    D = np.empty_like(sel)
    for s_ in range(sel.shape[0]):
        D[s_, 0] = sel[s_, 0]
        D[s_, 1:] = sel[s_, 1:][match(sel[s_, 1:], ref, _place_distance)[0]]
    w = D[:, :, W]
    wm = w.mean(axis=0)
    wv = np.maximum(w.var(axis=0), 1e-300)
    centre = np.empty((k, 7))
    sd = np.empty((k, 7))
    for l in range(k):
        C = D[:, l + 1]
        th = float(np.mod(np.angle(np.mean(np.exp(2j * C[:, TH]))) / 2, np.pi))
        centre[l, 0:3] = C[:, MX:MZ + 1].mean(axis=0)
        centre[l, 3] = th
        ct, st = math.cos(th), math.sin(th)
        dx, dy = C[:, MX] - centre[l, 0], C[:, MY] - centre[l, 1]
        dth = (C[:, TH] - th + np.pi / 2) % np.pi - np.pi / 2
        sd[l, 0:4] = [np.std(ct * dx + st * dy), np.std(-st * dx + ct * dy), np.std(C[:, MZ]),
                      np.sqrt(np.mean(dth ** 2))]
        for q, col in enumerate((A, B, T)):
            lv = np.log(C[:, col])
            centre[l, 4 + q] = float(lv.mean())
            sd[l, 4 + q] = float(np.std(lv))
    return {"k": k, "draws": int(sel.shape[0]), "centre": centre, "sd": sd, "weight_mean": wm,
            "concentration": float(np.median(wm * (1 - wm) / wv - 1.0))}


def jump_library(model: PlaneModel, runs, *, inflate: float = JUMP_INFLATE, conc: float = JUMP_CONC,
                 min_draws: int = JUMP_MIN_DRAWS):
    """The mode jump's library from pilot runs (docs/rjmcmc_plane.md §15).

    Each run (a :func:`run_chain` output whose kept draws sit in one mode) gives one mode
    from its :func:`mode_marginals`: per component the centre (the log sizes' kept at or
    above their floors) and scales (the marginal sds times ``inflate``, floored); the
    weights get a Dirichlet whose concentration is the draws' times ``conc``.  A run with
    fewer than ``min_draws`` draws at its most frequent k, or k above ``JUMP_KMAX``, is
    left out.

    Returns
    -------
    (ndarray of shape (R, JLW), ndarray of shape (M, 4))
        Library rows and mode rows (:class:`PlaneModel` ``jlib``, ``jmodes``).
    """
    from scipy.special import i0e, log_ndtr

    pri = model.pri
    free = pri[P_FREE] != 0.0
    crit = (pri[P_ACRIT], pri[P_BCRIT], pri[P_TCRIT])
    rows, modes = [], []
    for run in runs:
        mm = mode_marginals(run["par"])
        if mm is None or mm["draws"] < min_draws or mm["k"] > JUMP_KMAX:
            continue
        k = mm["k"]
        alpha = np.maximum(conc * max(mm["concentration"], 1.0) * mm["weight_mean"], 0.5)
        off = len(rows)
        for l in range(k):
            r = np.zeros(JLW)
            r[JC:JC + 7] = mm["centre"][l]
            sd = mm["sd"][l].copy()
            if not free:  # t = gamma a: no t in the proposal
                r[JC + 6] = 0.0
                sd[6] = 0.0
            for q in range(3 if free else 2):
                r[JC + 4 + q] = max(r[JC + 4 + q], math.log(crit[q]))
            sd = np.maximum(inflate * sd, [1e-4, 1e-4, 1e-4, 1e-3, 0.01, 0.01, 0.01])
            r[JS:JS + 7] = sd
            kap = min(1.0 / (4.0 * sd[3] ** 2), 1e5)
            r[JKAPPA] = kap
            k0 = (-3 * HALF_LOG_2PI - math.log(sd[0] * sd[1] * sd[2])
                  - (math.log(math.pi) + math.log(i0e(kap)) + kap))
            for q in range(3 if free else 2):
                z = (math.log(crit[q]) - r[JC + 4 + q]) / sd[4 + q]
                k0 += -HALF_LOG_2PI - math.log(sd[4 + q]) - float(log_ndtr(-z))
            r[JK0] = k0
            r[JALPHA] = alpha[l + 1]
            rows.append(r)
        modes.append([off, k, alpha[0], math.lgamma(alpha.sum()) - math.lgamma(alpha[0]) - math.lgamma(k + 1.0)])
    if not modes:
        return np.zeros((0, JLW)), np.zeros((0, 4))
    return np.array(rows), np.array(modes, dtype=float)


def with_jump(model: PlaneModel, library, attempts: int = 1) -> PlaneModel:
    """``model`` with the mode jump (k) on: ``library`` from :func:`jump_library`, ``attempts`` per sweep."""
    jlib, jmodes = (np.ascontiguousarray(np.asarray(v, dtype=np.float64)) for v in library)
    if jlib.ndim != 2 or jlib.shape[1] != JLW or jmodes.ndim != 2 or jmodes.shape[1] != 4:
        raise ValueError(f"jump library must be (R, {JLW}) rows and (M, 4) modes")
    # the kernels do not check bounds: a mode must fit the state arrays and its rows the library,
    # and the sizes' centres must sit at or above their floors (the draws' rejection step needs it)
    pri = model.pri
    floors = np.log([pri[P_ACRIT], pri[P_BCRIT], pri[P_TCRIT] if pri[P_FREE] != 0.0 else 1e-300])
    for m, (off, k, a0, _) in enumerate(jmodes):
        k, off = int(k), int(off)
        if not (1 <= k <= min(model.k_max, JUMP_KMAX)) or off < 0 or off + k > jlib.shape[0] or not a0 > 0:
            raise ValueError(f"jump library mode {m}: k = {k} (must be 1..{min(model.k_max, JUMP_KMAX)}), "
                             f"rows {off}..{off + k - 1} of {jlib.shape[0]}, junk alpha {a0}")
        rows = jlib[off:off + k]
        if np.any(rows[:, JC + 4:JC + 7] < floors) or np.any(rows[:, JS:JS + 7] <= 0) or np.any(rows[:, JALPHA] <= 0):
            raise ValueError(f"jump library mode {m}: a size centre below its floor, or a scale or alpha <= 0")
    tune = model.tune.copy()
    tune[T_JUMP] = float(attempts) if jmodes.shape[0] else 0.0
    return replace(model, jlib=jlib, jmodes=jmodes, tune=tune)
