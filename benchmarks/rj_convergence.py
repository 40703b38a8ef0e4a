"""How long the plane RJ sampler needs to converge: 4 chains on ~1,000-point scenes and a 15k-point frame.

Run: ``python benchmarks/rj_convergence.py [--quick] [--ladder 250,...] [--collapsed] [--mode-jump]
[--b-crit B]``; writes ``reports/rj_convergence.json`` and prints a table.  ``--collapsed`` switches on
the moves of docs/rjmcmc_plane.md §14 (``sample_planes(collapsed=True)``), ``--mode-jump`` the mode
jump of §15 (``sample_planes(mode_jump=True)``; its pilot runs are inside the timed attempt).  ``--b-crit`` sets the
lower truncation of the vertical variance b (``PlanePriors.b_crit``) for EM and the
sampler alike.  ``--family-only``: just the free- vs fixed-thickness p(k) on the
synthetic 3-plane scene of docs/rjmcmc_plane.md §8.

Targets (issue #3): on a simulated scene of about 1,000 points, 4 chains
converge — R-hat of k < 1.01 and bulk ESS of k >= 400 — in under 30 s; on a
15,000-point frame a usable posterior in under 2 minutes.

Method. Per scene, MAP-EM's ``select_k`` (K = 1..``--em-k-max``, default 8) runs once (timed apart: it is the
chains' start, shared by every attempt). Then ``sample_planes`` runs with 4
chains (one process per core, so 2 at a time on this 2-core machine) and
``sweeps`` from the ladder, each attempt from scratch, until the criteria hold;
the reported time is that attempt's sampling wall time (compile excluded: one
short warm-up run first). k is the *occupied* count (components holding
points; R&G's k also counts empty ones, whose R-hat is reported too). Chains
start from different EM fits (best K, K+1, K-1, K+2), so agreement is a real
test of mixing between numbers of surfaces. When every kept draw of every
chain has the same occupied k, R-hat is undefined (zero variance): that is
reported as ``"agree": true`` and counted as converged only if the chains
started at different K.

"Usable" on the 15k-point frame (``tests/data/real/vlp16_room.pcd``,
preprocessed as ``bayesdock fit`` does): the model set exists and R-hat of the
log likelihood < 1.1 after the given sweeps; the time is reported against 2
minutes.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SCENES = (("box-wall", None), ("legs", None), ("random", 5006), ("random", 5011), ("random", 5003))
RHAT_MAX = 1.01
ESS_MIN = 400.0


def _scene_points(name, seed):
    import sim

    sc = sim.simulate(name, seed=0 if seed is None else seed)
    return sc.points, (name if seed is None else f"random-{seed}")


def _ring_pieces(post, priors=None):
    """Mean number, per kept draw of each chain, of occupied components with b < 2 b_crit."""
    from bayesdock.priors import PlanePriors
    from samplers.families.plane3d import N_ALLOC, B

    b_crit = (priors or PlanePriors()).b_crit
    par = post.par[:, :, 1:, :]
    occ = np.nan_to_num(par[..., N_ALLOC]) > 0
    thin = occ & (np.nan_to_num(par[..., B], nan=np.inf) < 2.0 * b_crit)
    return thin.sum(axis=2).mean(axis=1)


def _attempt(X, sel, sweeps, chains, seed, priors=None, collapsed=False, mode_jump=False):
    from samplers.rjmcmc import sample_planes

    t0 = time.perf_counter()
    post = sample_planes(X, priors, chains=chains, sweeps=sweeps, seed=seed, init=sel, progress=False,
                         collapsed=collapsed, mode_jump=mode_jump)
    dt = time.perf_counter() - t0
    kd = post.k_occupied_draws
    agree = bool(np.all(kd == kd.flat[0]))
    rh = float(post.rhat_k_occupied)
    es = float(post.ess_k_occupied)
    start_k = [int(v) for v in post.start_k]
    ok = (rh < RHAT_MAX and es >= ESS_MIN) if not agree else len(set(start_k)) > 1
    return {
        "sweeps": sweeps, "seconds": round(dt, 2), "rhat_k": None if math.isnan(rh) else round(rh, 4),
        "ess_k": None if math.isnan(es) else round(es, 1), "agree": agree,
        "k_occupied_posterior": {str(k): round(p, 4) for k, p in post.k_occupied_posterior().items()},
        "rhat_k_sampled": round(float(post.rhat_k), 4), "ess_k_sampled": round(float(post.ess_k), 1),
        "rhat_log_lik": round(float(post.rhat_log_lik), 4), "start_k": start_k,
        "per_chain_k_occupied_mode": [int(np.bincount(kd[c]).argmax()) for c in range(kd.shape[0])],
        "acceptance": {m: (None if math.isnan(v) else round(v, 4)) for m, v in post.acceptance().items()
                       if m in ("split", "merge", "birth", "death", "junk_birth", "junk_death", "csplit", "cmerge",
                                "crepartition", "jump")},
        "mean_log_post_per_chain": [round(float(post.log_post[c, post.draw_index].mean()), 1)
                                    for c in range(post.chains)],
        # occupied components as thin as a single scan ring (b below twice its floor), per draw
        "ring_pieces_per_chain": [round(float(v), 2) for v in _ring_pieces(post, priors)],
        # the k of each mode of the mode jump's library (None without --mode-jump or when no pilot gave one)
        "jump_mode_k": None if post.jump_mode_k is None else list(post.jump_mode_k),
        "converged": bool(ok),
    }, post


def run(ladder, chains=4, seed=1, quick=False, frame=True, em_thickness="free", priors=None, collapsed=False,
        mode_jump=False, em_k_max=8):
    import warnings

    from bayesdock.em import ConvergenceWarning, select_k
    from samplers.rjmcmc import sample_planes

    scenes = SCENES[:2] if quick else SCENES
    rows = []
    # warm-up: compile the sampler in this process and in the workers' cache
    Xw, _ = _scene_points("legs", None)
    sample_planes(Xw[:300], chains=2, sweeps=20, seed=0, progress=False, processes=1, collapsed=collapsed,
                  mode_jump=mode_jump)
    for name, s in scenes:
        X, label = _scene_points(name, s)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            sel = select_k(X, range(1, em_k_max + 1), priors, seed=0, threads=1, thickness=em_thickness)
        em_s = time.perf_counter() - t0
        attempts = []
        for sw in ladder:
            a, _ = _attempt(X, sel, sw, chains, seed, priors, collapsed, mode_jump)
            attempts.append(a)
            print(f"  {label:12s} N={X.shape[0]:5d} sweeps={sw:5d} {a['seconds']:6.1f}s  R-hat(k)={a['rhat_k']} "
                  f"ESS(k)={a['ess_k']} agree={a['agree']} p(k)={a['k_occupied_posterior']} "
                  f"starts={a['start_k']} modes={a['per_chain_k_occupied_mode']}", flush=True)
            if a["converged"]:
                break
        conv = next((a for a in attempts if a["converged"]), None)
        rows.append({"scene": label, "n_points": int(X.shape[0]), "em_select_k_seconds": round(em_s, 2),
                     "attempts": attempts, "converged_sweeps": conv["sweeps"] if conv else None,
                     "converged_seconds": conv["seconds"] if conv else None,
                     "target_met": bool(conv and conv["seconds"] <= 30.0)})
    from bayesdock.priors import PlanePriors

    out = {"schema": "bayesdock.bench.rj_convergence/1", "em_thickness": em_thickness,
           "priors": (priors or PlanePriors()).to_dict(), "collapsed": bool(collapsed), "mode_jump": bool(mode_jump),
           "em_k_max": int(em_k_max),
           "criteria": {"rhat_k_max": RHAT_MAX, "ess_k_min": ESS_MIN},
           "chains": chains, "ladder": list(ladder), "scenes": rows,
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version()}}
    if frame:
        out["frame"] = _frame(chains, seed, 500 if quick else 1000, em_thickness, priors, collapsed, mode_jump,
                              em_k_max)
    return out


def _frame(chains, seed, sweeps, em_thickness="free", priors=None, collapsed=False, mode_jump=False, em_k_max=8):
    import warnings

    from bayesdock.em import ConvergenceWarning, select_k
    from bayesdock.scan import load_scan, preprocess
    from samplers.rjmcmc import sample_planes

    path = ROOT / "tests" / "data" / "real" / "vlp16_room.pcd"
    X = preprocess(load_scan(path)).points
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sel = select_k(X, range(1, em_k_max + 1), priors, seed=0, thickness=em_thickness)
    em_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    post = sample_planes(X, priors, chains=chains, sweeps=sweeps, seed=seed, init=sel, progress=False,
                         collapsed=collapsed, mode_jump=mode_jump)
    rj_s = time.perf_counter() - t1
    ms = post.model_set()
    res = {"file": str(path.relative_to(ROOT)), "n_points": int(X.shape[0]), "sweeps": sweeps,
           "em_select_k_seconds": round(em_s, 1), "rjmcmc_seconds": round(rj_s, 1),
           "total_seconds": round(em_s + rj_s, 1), "rhat_log_lik": round(float(post.rhat_log_lik), 3),
           "rhat_k": round(float(post.rhat_k_occupied), 3) if not math.isnan(post.rhat_k_occupied) else None,
           "k_occupied_posterior": {str(k): round(p, 4) for k, p in post.k_occupied_posterior().items()},
           "models": len(ms), "usable": bool(ms) and float(post.rhat_log_lik) < 1.1,
           "target_met": bool(ms) and float(post.rhat_log_lik) < 1.1 and (em_s + rj_s) <= 120.0}
    print(f"  VLP-16 frame N={X.shape[0]} EM {em_s:.1f}s RJ {sweeps} sweeps {rj_s:.1f}s "
          f"R-hat(loglik)={res['rhat_log_lik']} p(k)={res['k_occupied_posterior']}", flush=True)
    return res


def family_check(sweeps=2000, seed=17, collapsed=False, priors=None):
    """docs/rjmcmc_plane.md §8's synthetic scene (2 walls, a box face: 3 planes, N = 520) under both
    thickness families: one chain each from EM's selected K; occupied-k distribution after burn-in.
    ``priors`` (default ``PlanePriors()``) serve EM and the sampler alike, as in :func:`run`."""
    import warnings

    sys.path.insert(0, str(ROOT / "tests"))
    from test_plane3d import _scene

    from bayesdock.em import ConvergenceWarning, select_k
    from bayesdock.priors import PlanePriors
    from samplers.families import plane3d as P

    X, _, _ = _scene(np.random.default_rng(seed))
    pr = priors or PlanePriors()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sel = select_k(X, range(1, 9), pr, seed=0)
    lib = P.library_from_fits(X, [sel.fits[k] for k in sorted(sel.fits)], pr)
    out = {"scene": ("tests/statistical/test_plane3d.py::_scene (2 walls 4 m and 2.5 m, a 0.4 m box face, "
                     "10 clutter points)"),
           "n_points": int(X.shape[0]), "true_planes": 3, "em_k": int(sel.best_k), "sweeps": sweeps, "families": {}}
    for fam in ("free", "fixed"):
        model = P.make_model(X, pr, thickness=fam, library=lib, tune=P.collapsed_tune() if collapsed else None)
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        o = P.run_chain(rng, model, P.state_from_em(rng, model, sel.fits[sel.best_k]), sweeps, burn=sweeps // 2)
        ko = np.sum(np.nan_to_num(o["par"][:, 1:, P.N_ALLOC]) > 0, axis=1)
        vals, cnt = np.unique(ko, return_counts=True)
        out["families"][fam] = {"k_occupied_posterior": {str(int(v)): round(float(c) / ko.size, 4)
                                                         for v, c in zip(vals, cnt)},
                                "seconds": round(time.perf_counter() - t0, 2)}
        print(f"  family {fam:5s}: EM K = {sel.best_k}, p(occupied k) = {out['families'][fam]['k_occupied_posterior']}",
              flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two scenes, a shorter frame run")
    ap.add_argument("--ladder", default="250,500,1000,2000,4000", help="sweeps per chain to try, in order")
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-frame", action="store_true", help="skip the 15k-point frame")
    ap.add_argument("--family-only", action="store_true",
                    help="only the free-vs-fixed thickness comparison on the synthetic 3-plane scene")
    ap.add_argument("--em-thickness", choices=("fixed", "free"), default=None,
                    help="family of the EM fits the chains start from (default: the pipeline's, "
                         "bayesdock.pipeline.RJ_START_THICKNESS)")
    ap.add_argument("--collapsed", action="store_true",
                    help="with the collapsed split/merge, re-partition and vertical split (docs/rjmcmc_plane.md §14)")
    ap.add_argument("--mode-jump", action="store_true",
                    help="with the mode jump between pilot-run modes (docs/rjmcmc_plane.md §15)")
    ap.add_argument("--em-k-max", type=int, default=8,
                    help="largest K of the EM fits the chains start from (and the mode jump's pilots), default 8")
    ap.add_argument("--b-crit", type=float, default=None,
                    help="lower truncation of b (m^2) for EM and the sampler (default: PlanePriors')")
    ap.add_argument("--out", default=str(ROOT / "reports" / "rj_convergence.json"))
    a = ap.parse_args(argv)
    ladder = [int(v) for v in a.ladder.split(",") if v.strip()]
    from bayesdock.pipeline import RJ_START_THICKNESS
    from bayesdock.priors import PlanePriors

    em_thickness = a.em_thickness or RJ_START_THICKNESS
    priors = None if a.b_crit is None else PlanePriors(b_crit=a.b_crit)
    if a.family_only:
        res = {"schema": "bayesdock.bench.rj_convergence/1",
               "family": family_check(collapsed=a.collapsed, priors=priors)}
        from bayesdock.result import write_json

        write_json(a.out, res)
        print(f"wrote {a.out}")
        return
    res = run(ladder, chains=a.chains, seed=a.seed, quick=a.quick, frame=not a.no_frame,
              em_thickness=em_thickness, priors=priors, collapsed=a.collapsed, mode_jump=a.mode_jump,
              em_k_max=a.em_k_max)
    res["family"] = family_check(collapsed=a.collapsed, priors=priors)
    from bayesdock.result import write_json

    write_json(a.out, res)
    ok = sum(r["target_met"] for r in res["scenes"])
    print(f"scenes converged within 30 s: {ok}/{len(res['scenes'])}; wrote {a.out}")


if __name__ == "__main__":
    main()
