"""The mode jump's proposal from pilot runs (``docs/patch_model.md`` §9; the move is ``moves/jump.py``).

:func:`pilot_fits` picks the EM fits to explore (the chains' distinct starts, then the other K
whose EM fit is within :data:`PILOT_LOGPOST_WINDOW` nats of the best EM log posterior);
:func:`run_pilots` runs the sampler a short while from each; :func:`jump_library` turns every
run's draws at its most frequent k into a mode: one template per component, its centre and
scales the draws' (relabelled to the run's last draw by place), the scales inflated by
:data:`INFLATE`, and the weights' Dirichlet concentration the draws' times :data:`CONC`.
The library is fixed before the chains start, so the jump is a fixed proposal.
"""

from __future__ import annotations

import math

import numpy as np

from samplers.families.patch import model as pm
from samplers.families.patch.layout import NJCOL, Col, Glob, Jump
from samplers.families.patch.layout import JumpCol as J
from samplers.families.patch.moves.jump import JUMP_KMAX

__all__ = ["JUMP_KMAX", "PILOT_SWEEPS", "pilot_fits", "run_pilots", "jump_library", "with_jump", "mode_templates"]

#: sweeps of each pilot run (its first third is left out as burn-in)
PILOT_SWEEPS = 200
#: EM fits whose log posterior is within this many nats of the best also get a pilot
PILOT_LOGPOST_WINDOW = 10.0
#: at most this many pilots
MAX_PILOTS = 4
#: a run gives a mode only with at least this many draws at its most frequent k
MIN_DRAWS = 30
#: the draws' sds are widened by this (an independence proposal must not be lighter-tailed than its mode)
INFLATE = 1.2
#: the weights' Dirichlet concentration is the draws' times this
CONC = 0.7
#: floors of the templates' scales: ends, offset and edges (m), yaw (rad), log t
SD_FLOOR_M, SD_FLOOR_TH, SD_FLOOR_LT = 1e-3, 1e-3, 0.02
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _log_post_of(model, fit) -> float:
    s = pm.state_from_fit(model, fit.comp, fit.glob)
    return float(s.glob[Glob.LOGLIK] + s.glob[Glob.LOGPRIOR])


def pilot_fits(model, selection, starts_k) -> list:
    """The EM fits the pilots start from: the chains' distinct start K first, then the other K of the
    selection whose fit's log posterior (under the sampler's model) is within
    :data:`PILOT_LOGPOST_WINDOW` of the best, highest first; at most :data:`MAX_PILOTS`, k <= JUMP_KMAX."""
    fits = {k: f for k, f in selection.fits.items() if f is not None and 1 <= k <= min(JUMP_KMAX, model.k_max)}
    lp = {k: _log_post_of(model, f) for k, f in fits.items()}
    lp = {k: v for k, v in lp.items() if math.isfinite(v)}
    out = []
    for k in starts_k:
        if k in lp and k not in out:
            out.append(k)
    if lp:
        best = max(lp.values())
        for k in sorted(lp, key=lambda q: -lp[q]):
            if k not in out and lp[k] >= best - PILOT_LOGPOST_WINDOW:
                out.append(k)
    return [fits[k] for k in out[:MAX_PILOTS]]


def run_pilots(model, fits, rng, sweeps: int = PILOT_SWEEPS) -> list:
    """One run of ``sweeps`` sweeps of the sampler (without the jump) from each fit, in order, on ``rng``."""
    runs = []
    for fit in fits:
        state = pm.state_from_fit(model, fit.comp, fit.glob)
        runs.append(pm.run_chain(rng, model, state, int(sweeps), burn=int(sweeps) // 3))
    return runs


def _axial_mean(th):
    return (0.5 * math.atan2(np.mean(np.sin(2.0 * th)), np.mean(np.cos(2.0 * th)))) % math.pi


def _axial_dev(th, c):
    d = (th - c) % math.pi
    return np.where(d > 0.5 * math.pi, d - math.pi, d)


def mode_templates(rows):
    """Relabel a run's draws at one k to its last draw, by place (Hungarian on the centres).

    ``rows`` (D, k, NCOL): returns the relabelled rows (same shape).
    """
    from scipy.optimize import linear_sum_assignment

    ref = rows[-1, :, [Col.CX, Col.CY, Col.CZ]].T
    out = np.empty_like(rows)
    for d in range(rows.shape[0]):
        c = rows[d, :, [Col.CX, Col.CY, Col.CZ]].T
        cost = ((ref[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
        _, perm = linear_sum_assignment(cost)
        out[d] = rows[d, perm]
    return out


def jump_library(model, runs, *, tries: int = 1, inflate: float = INFLATE, conc: float = CONC,
                 min_draws: int = MIN_DRAWS) -> Jump:
    """The mode jump's proposal from pilot runs (:func:`samplers.families.patch.model.run_chain` outputs).

    A run with fewer than ``min_draws`` kept draws at its most frequent k, or k above JUMP_KMAX,
    gives no mode.
    """
    from scipy.special import i0e, log_ndtr

    pr = model.problem.prior
    rows_out, off, ks, a0s, consts = [], [], [], [], []
    for run in runs:
        R = np.asarray(run["rows"])
        if R.shape[0] == 0:
            continue
        kk = np.sum(np.isfinite(R[:, :, 0]), axis=1)
        vals, cnt = np.unique(kk, return_counts=True)
        k = int(vals[np.argmax(cnt)])
        sel = kk == k
        if cnt.max() < min_draws or not 1 <= k <= JUMP_KMAX:
            continue
        rows = mode_templates(R[sel, :k])
        w = np.concatenate([np.asarray(run["glob"])[sel, Glob.W0][:, None], rows[:, :, Col.W]], axis=1)
        wm = w.mean(axis=0)
        wv = np.maximum(w.var(axis=0), 1e-300)
        s = float(np.median(wm * (1.0 - wm) / wv - 1.0))
        alpha = np.maximum(conc * max(s, 1.0) * wm, 0.5)
        off.append(len(rows_out))
        ks.append(k)
        a0s.append(float(alpha[0]))
        consts.append(math.lgamma(float(alpha.sum())) - math.lgamma(float(alpha[0])) - math.lgamma(k + 1.0))
        for l in range(k):  # noqa: E741
            x = rows[:, l]
            t = np.zeros(NJCOL)
            t[J.CX] = np.mean(x[:, Col.CX])
            t[J.CY] = np.mean(x[:, Col.CY])
            th = _axial_mean(x[:, Col.TH])
            t[J.TH], t[J.CT], t[J.ST] = th, math.cos(th), math.sin(th)
            dx, dy = x[:, Col.CX] - t[J.CX], x[:, Col.CY] - t[J.CY]
            u = t[J.CT] * dx + t[J.ST] * dy
            v = -t[J.ST] * dx + t[J.CT] * dy
            parts = {J.M_A: u - 0.5 * x[:, Col.LEN], J.M_B: u + 0.5 * x[:, Col.LEN], J.M_V: v,
                     J.M_ZL: x[:, Col.CZ] - 0.5 * x[:, Col.HGT], J.M_ZH: x[:, Col.CZ] + 0.5 * x[:, Col.HGT],
                     J.M_LT: x[:, Col.LT]}
            for col, val in parts.items():
                t[col] = np.mean(val)
                floor = SD_FLOOR_LT if col == J.M_LT else SD_FLOOR_M
                t[col + 1] = max(inflate * float(np.std(val)), floor)
            t[J.M_ZL] = max(t[J.M_ZL], pr.z_floor)
            t[J.M_ZH] = min(t[J.M_ZH], pr.z_ceil)
            s_th = max(inflate * float(np.std(_axial_dev(x[:, Col.TH], th))), SD_FLOOR_TH)
            kap = min(1.0 / (4.0 * s_th * s_th), 1e5)
            t[J.KAPPA] = kap
            k0 = -(math.log(math.pi) + math.log(i0e(kap)) + kap)
            for col in (J.S_A, J.S_B, J.S_V, J.S_ZL, J.S_ZH, J.S_LT):
                k0 += -_HALF_LOG_2PI - math.log(t[col])
            k0 -= float(log_ndtr((t[J.M_ZL] - pr.z_floor) / t[J.S_ZL]))
            k0 -= float(log_ndtr((pr.z_ceil - t[J.M_ZH]) / t[J.S_ZH]))
            t[J.K0] = k0
            t[J.ALPHA] = alpha[1 + l]
            rows_out.append(t)
    if not ks:
        return pm.no_jump()
    return Jump(rows=np.ascontiguousarray(np.array(rows_out)), off=np.array(off, np.int64), k=np.array(ks, np.int64),
                alpha0=np.array(a0s), const=np.array(consts), tries=int(tries))


def with_jump(model, jump: Jump):
    """``model`` with the mode jump on (``jump`` from :func:`jump_library`); checks what the kernels do not."""
    import dataclasses

    M = jump.k.shape[0]
    for m in range(M):
        k, o = int(jump.k[m]), int(jump.off[m])
        if not (1 <= k <= min(model.k_max, JUMP_KMAX)) or o < 0 or o + k > jump.rows.shape[0] or not jump.alpha0[m] > 0:
            raise ValueError(f"jump library mode {m}: k = {k} (must be 1..{min(model.k_max, JUMP_KMAX)}), "
                             f"templates {o}..{o + k - 1} of {jump.rows.shape[0]}, junk alpha {jump.alpha0[m]}")
    if M:
        r = jump.rows
        sds = r[:, [J.S_A, J.S_B, J.S_V, J.S_ZL, J.S_ZH, J.S_LT]]
        pr = model.problem.prior
        if (np.any(~(sds > 0)) or np.any(~(r[:, J.ALPHA] > 0)) or np.any(r[:, J.M_ZL] < pr.z_floor)
                or np.any(r[:, J.M_ZH] > pr.z_ceil) or np.any(~np.isfinite(r))):
            raise ValueError("jump library: a scale or alpha <= 0, an edge's centre past the floor or ceiling, "
                             "or a non-finite entry")
    return dataclasses.replace(model, jump=jump)

