"""Does k count surfaces?  The mode of k against the visible surfaces, per method, on unseen scenes.

    python benchmarks/surface_count.py [--set shifted|train] [--seeds 6000-6049] [--methods ...]
                                       [--lambdas 2,4,8] [--lambda-scenes 5] [--quick] [--json FILE]
                                       [--[no-]mode-jump] [--[no-]junk-birth]

Scenes: ``--set shifted`` (default) is the test set: the project's scene generator with its second
parameterisation (``sim.simulate("shifted", seed)``: sensors of 8-32 channels, +-10 to +-25 deg,
0.2-1 deg steps, 0.3-1 m high, 0.5-3 cm noise, up to 12 % dropouts; boxes 0.2-1.2 m a side, legs
1-5 cm, walls 0.8-8 m by 0.6-2.5 m), disjoint from the training scenes' ranges
(``sim.simulate("random", seed)``: one 16-channel +-15 deg 0.5 deg sensor at 0.5 m; boxes 0.35-0.7 m,
legs 2-3 cm, walls 2-6 m by 1-1.5 m), which ``--set train`` draws (seeds 5000+, never trained on).

The visible surfaces of a scene: walls (an occluded wall counts once), vertical box faces and
legs.  Those with enough returns (walls 30, box faces 12, legs 8: the benchmarks' must-find rule)
must be counted; those with fewer may be: a method's k is *in range* when
``must <= k <= must + may``.  Box tops are not counted.

Methods (each fitted as ``bayesdock fit`` fits, on the points its preprocessing keeps):

* ``rjmcmc`` -- the patch family, RJMCMC (the default of ``bayesdock fit``); k its posterior mode;
* ``em`` -- the patch family's MAP-EM (K by BIC);
* ``rjmcmc-gaussian``, ``em-gaussian`` -- the paper's plane-constrained Gaussian family;
* ``dpgmm`` -- scikit-learn's Dirichlet-process ``BayesianGaussianMixture`` (full covariances, up to
  24 components), k = components of weight > 0.02;
* ``gmm`` -- scikit-learn's ``GaussianMixture`` (full covariances), K = 1..12 by BIC.

Reported per method: the share of scenes with k in range and within one of it, the mean posterior
mass on the range (1 or 0 for a point estimate), and for RJMCMC R-hat and bulk ESS of k, R-hat
of the log likelihood, the wall time (``diagnostics.seconds``, EM included), each chain's k and
the between-k moves' acceptance (split, merge, birth, death, jump; per scene and their means), and
how many of the scenes whose chains agree on k had chains started at different K (chains that all
start at one K and never change k "agree" too).  The
convergence target (4 chains on a ~1000-point scene: R-hat(k) < 1.01, ESS(k) >= 400 within 30 s)
is counted on the scenes with 700-1400 points.  ``--lambdas``: p(k) of the patch RJMCMC under
k - 1 ~ Poisson(lambda) on the first ``--lambda-scenes`` scenes.  ``--[no-]mode-jump`` and ``--[no-]junk-birth``
switch the patch sampler's mode jump and births from the junk (``docs/patch_model.md`` §9) on or off;
by default each is as ``bayesdock fit`` has it (both off).  Writes ``reports/surface_count_<set>.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sim import simulate, visible_surfaces  # noqa: E402

METHODS = ("rjmcmc", "em", "rjmcmc-gaussian", "em-gaussian", "dpgmm", "gmm")
#: the convergence target's scenes: about a thousand points
CONVERGENCE_POINTS = (700, 1400)


def parse_seeds(s: str) -> list[int]:
    out = []
    for part in s.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part.strip():
            out.append(int(part))
    return out


def _fit_ours(method, sc, seed, chains, sweeps, k_poisson=None, options=None):
    """``options``: the patch sampler's (``mode_jump``, ``junk_birth``) where given on the command line."""
    from bayesdock.pipeline import fit_scan
    from bayesdock.priors import PatchPriors
    from bayesdock.scan import Scan, preprocess

    meth, _, family = method.partition("-")
    family = family or "patch"
    pre = preprocess(Scan(sc.points), lattice_aware=family == "patch",
                     max_points=PATCH_MAX_POINTS if family == "patch" else 20000)
    kw = dict(method=meth, seed=seed, family=family, progress=False, preprocess_info=pre.diagnostics)
    if meth == "rjmcmc":
        kw.update(chains=chains, sweeps=sweeps)
        if family == "patch":
            kw.update(options or {})
    if k_poisson is not None:
        kw["priors"] = PatchPriors(k_poisson=float(k_poisson))
    res = fit_scan(pre.points, **kw)
    d = res["diagnostics"]
    post = {int(k): float(v) for k, v in res["k"]["posterior"].items()}
    return {"k": int(res["k"]["map"]), "posterior": post, "n_points": int(pre.points.shape[0]),
            "seconds": float(d["seconds"]), "rhat_k": d.get("rhat_k"), "ess_k": d.get("ess_k"),
            "rhat_log_lik": d.get("rhat_log_lik"), "measure": d.get("measure"),
            # why chains disagree: each chain's k and how often the between-k moves were accepted
            "k_chain_modes": d.get("k_chain_modes"), "acceptance": d.get("acceptance"),
            "chain_start_k": d.get("chain_start_k")}


def _fit_peer(method, sc, seed):
    from bayesdock.scan import Scan, preprocess
    from benchmarks import peers

    X = preprocess(Scan(sc.points)).points
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if method == "dpgmm":
            pf = peers.sklearn_dpgmm(X, 24, seed, min_weight=0.02)
        else:
            pf = peers.sklearn_gmm(X, range(1, 13), seed)
    return {"k": int(pf.k), "posterior": {int(pf.k): 1.0}, "n_points": int(X.shape[0]),
            "seconds": time.perf_counter() - t0}


#: the patch family's point budget here (column decimation keeps the lattice; k does not need more returns)
PATCH_MAX_POINTS = 6000


def scene_case(name, seed, methods, chains, sweeps, options=None):
    sc = simulate(name, seed=seed)
    must, may = visible_surfaces(sc.truth)
    out = {"scene": name, "seed": seed, "raw_points": int(sc.points.shape[0]), "must": must, "may": may,
           "methods": {}}
    for m in methods:
        try:
            r = (_fit_peer(m, sc, seed) if m in ("dpgmm", "gmm")
                 else _fit_ours(m, sc, 0, chains, sweeps, options=options))
        except Exception as e:  # noqa: BLE001 - a method that fails on a scene is reported, not fatal
            r = {"error": f"{type(e).__name__}: {e}"}
        if "k" in r:
            lo, hi = must, must + may
            r["in_range"] = bool(lo <= r["k"] <= hi)
            r["within_one"] = bool(lo - 1 <= r["k"] <= hi + 1)
            r["mass_in_range"] = float(sum(p for k, p in r["posterior"].items() if lo <= k <= hi))
            r["posterior"] = {str(k): v for k, v in sorted(r["posterior"].items())}
        out["methods"][m] = r
    return out


def summarise(cases, methods):
    out = {}
    for m in methods:
        rs = [c["methods"][m] for c in cases if "k" in c["methods"].get(m, {})]
        if not rs:
            out[m] = {"n": 0}
            continue
        s = {"n": len(rs), "in_range": float(np.mean([r["in_range"] for r in rs])),
             "within_one": float(np.mean([r["within_one"] for r in rs])),
             "mass_in_range": float(np.mean([r["mass_in_range"] for r in rs])),
             "median_seconds": float(np.median([r["seconds"] for r in rs])),
             "errors": sum("error" in c["methods"].get(m, {}) for c in cases)}
        if m.startswith("rjmcmc"):
            conv = [r for r in rs if CONVERGENCE_POINTS[0] <= r["n_points"] <= CONVERGENCE_POINTS[1]]
            ok = [r for r in conv if r["rhat_k"] is not None and r["rhat_k"] < 1.01 and (r["ess_k"] or 0) >= 400
                  and r["seconds"] <= 30.0]
            def fin(v):
                return v is not None and math.isfinite(v)

            agree = [r for r in rs if fin(r["rhat_k"]) and r["rhat_k"] < 1.01 and fin(r["ess_k"]) and r["ess_k"] >= 400]
            s.update(convergence_scenes=len(conv), converged_within_30s=len(ok),
                     rhat_log_lik_below_1_01=sum(1 for r in conv if (r["rhat_log_lik"] or 9) < 1.01),
                     # every scene: chains that agree on k (R-hat(k) < 1.01 and ESS(k) >= 400), and those that do not
                     # (each chain keeps the K it started from: the between-k moves are rarely accepted)
                     chains_agree_on_k=len(agree), chains_disagree_on_k=len(rs) - len(agree),
                     # of those that agree, the scenes whose chains started from fits at different K (agreement
                     # where every chain started at one K may only mean that no chain changed k)
                     chains_agree_from_different_k=sum(1 for r in agree if len(set(r.get("chain_start_k") or [])) > 1),
                     # the between-k moves' acceptance per attempt, mean over scenes
                     between_k_acceptance={mv: float(np.mean([r["acceptance"][mv] for r in rs
                                                              if fin((r.get("acceptance") or {}).get(mv))]
                                                             or [np.nan]))  # a move never tried: NaN
                                           for mv in ("split", "merge", "birth", "death", "jump")},
                     rhat_k_median=float(np.median([r["rhat_k"] for r in rs if fin(r["rhat_k"])] or [np.nan])),
                     ess_k_median=float(np.median([r["ess_k"] for r in rs if fin(r["ess_k"])] or [np.nan])))
        out[m] = s
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", choices=("shifted", "train"), default="shifted")
    ap.add_argument("--seeds", default=None, help="default 6000-6049 (shifted) or 5000-5049 (train)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--sweeps", type=int, default=2000)
    ap.add_argument("--lambdas", default="", help="e.g. 2,4,8: p(k) of the patch RJMCMC under each")
    ap.add_argument("--lambda-scenes", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="5 scenes, 600 sweeps")
    ap.add_argument("--json", default=None)
    ap.add_argument("--mode-jump", action=argparse.BooleanOptionalAction, default=None,
                    help="the patch sampler's mode jump (docs/patch_model.md §9; default: bayesdock fit's, off)")
    ap.add_argument("--junk-birth", action=argparse.BooleanOptionalAction, default=None,
                    help="the patch sampler's births from the junk (§9; default: bayesdock fit's, off)")
    a = ap.parse_args(argv)
    options = {k: v for k, v in (("mode_jump", a.mode_jump), ("junk_birth", a.junk_birth)) if v is not None}
    name = "shifted" if a.set == "shifted" else "random"
    seeds = parse_seeds(a.seeds or ("6000-6049" if a.set == "shifted" else "5000-5049"))
    if a.quick:
        seeds, a.sweeps = seeds[:5], 600
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown method(s) {bad}; known: {', '.join(METHODS)}")
    if any(s < 5000 for s in seeds):
        ap.error("seeds below 5000 are the training scenes'")
    t0 = time.perf_counter()
    cases = []
    for i, s in enumerate(seeds):
        c = scene_case(name, s, methods, a.chains, a.sweeps, options)
        cases.append(c)
        ks = ", ".join(f"{m} {c['methods'][m].get('k', 'err')}" for m in methods)
        print(f"[{i + 1}/{len(seeds)}] {name} {s}: surfaces {c['must']}+{c['may']}: {ks}", file=sys.stderr, flush=True)
    doc = {"set": a.set, "scene": name, "seeds": [seeds[0], seeds[-1]], "chains": a.chains, "sweeps": a.sweeps,
           "sampler_options": options,
           "min_points": __import__("sim").lidar.SURFACE_MIN_POINTS, "patch_max_points": PATCH_MAX_POINTS,
           "cases": cases,
           "summary": summarise(cases, methods)}
    lams = [float(x) for x in a.lambdas.split(",") if x.strip()]
    if lams:
        sens = []
        for s in seeds[:a.lambda_scenes]:
            sc = simulate(name, seed=s)
            must, may = visible_surfaces(sc.truth)
            row = {"seed": s, "must": must, "may": may}
            for lam in lams:
                r = _fit_ours("rjmcmc", sc, 0, a.chains, a.sweeps, k_poisson=lam, options=options)
                row[str(lam)] = {"k": r["k"], "posterior": {str(k): v for k, v in sorted(r["posterior"].items())}}
            sens.append(row)
            print(f"lambda {s}: " + ", ".join(f"{lam}: k={row[str(lam)]['k']}" for lam in lams), file=sys.stderr)
        doc["lambda_sensitivity"] = {"lambdas": lams, "scenes": sens}
    doc["seconds"] = time.perf_counter() - t0
    path = Path(a.json or ROOT / "reports" / f"surface_count_{a.set}.json")
    from bayesdock.result import write_json

    write_json(path, doc)
    print(json.dumps(doc["summary"], indent=1))
    print(f"wrote {path} ({doc['seconds']:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
