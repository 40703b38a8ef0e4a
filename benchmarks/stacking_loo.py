"""The LOO densities that stack non-mixing chains: truncated (TIS) against Pareto-smoothed (PSIS) importance sampling.

    python benchmarks/stacking_loo.py [--reps 200] [--draws 100] [--no-golden]

``samplers/stacking.py`` estimates each chain's leave-one-out density of every point from its
(at most 100) kept draws; the chains' stacking weights maximise the log score of those densities.
This compares the two estimators on

* synthetic cases with a known answer, each ``--reps`` times with new data and draws: a normal
  mean under a flat prior, whose p(y_i | y_-i) is a normal in closed form (``normal_mean``, 40
  points; ``normal_outlier``, 20 points of which the last is 10 sd out: its ratios are
  heavy-tailed, and it is also run with 4000 draws); two chains of
  two normal models of t_3 data (sd 1 and sd 3, each mean's exact posterior), whose stacking
  weights from the exact LOO densities are the answer (``two_models_t3``);
* the hand-built chains of ``tests/unit/test_stacking.py`` (k = 1 and k = 2 fits of a two-plane
  scene: the k = 2 chain must get the weight);
* the RJ golden cases ``fit_rj_patch_boxwall`` and ``fit_rj_gaussian_boxwall``
  (``tests/golden/golden.py``: the same commands, run in this process), whose chains disagree and are
  stacked: each chain's elpd and weight, the largest k-hat, and p(k) with each estimator.

Per case: the elpd error against the exact LOO (mean absolute, over the replicates), the weights
(and their mean absolute error against the exact-LOO weights), the largest Pareto k-hat and the
points above ``khat_threshold``.  Writes ``reports/stacking_loo.json`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.stats import norm

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bayesdock.result import write_json  # noqa: E402
from samplers import stacking  # noqa: E402

GOLDEN = ("fit_rj_patch_boxwall", "fit_rj_gaussian_boxwall")


def _estimates(ll):
    """(TIS lpd, PSIS lpd, PSIS k-hat) of one chain's (S, N) pointwise log likelihood."""
    lpd_p, k = stacking.psis_loo(ll)
    return stacking.tis_loo_log_density(ll), lpd_p, k


def _normal_case(rng, n: int, S: int, outlier: float):
    y = rng.normal(0.3, 1.0, n)
    if outlier:
        y[-1] = y[:-1].mean() + outlier
    mu = rng.normal(y.mean(), 1.0 / math.sqrt(n), S)  # the exact posterior, flat prior, sd 1
    ll = norm.logpdf(y[None, :], mu[:, None], 1.0)
    exact = norm.logpdf(y, (y.sum() - y) / (n - 1), math.sqrt(1.0 + 1.0 / (n - 1)))
    return ll, exact


def normal_cases(reps: int, S: int, outlier: float = 0.0, n: int = 40, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    err = {"tis": [], "psis": []}
    last = {"tis": [], "psis": []}
    kmax, klast, bad = [], [], []
    thr = stacking.khat_threshold(S)
    for _ in range(reps):
        ll, exact = _normal_case(rng, n, S, outlier)
        t, p, k = _estimates(ll)
        err["tis"].append(t.sum() - exact.sum())
        err["psis"].append(p.sum() - exact.sum())
        last["tis"].append(t[-1] - exact[-1])
        last["psis"].append(p[-1] - exact[-1])
        kmax.append(float(np.max(k)))
        klast.append(float(k[-1]))
        bad.append(int(np.sum(k > thr)))
    out = {"case": "normal_outlier" if outlier else "normal_mean", "n": n, "outlier_sd": outlier, "draws": S,
           "reps": reps}
    for m in ("tis", "psis"):
        e, el = np.asarray(err[m]), np.asarray(last[m])
        out[m] = {"elpd_bias": float(e.mean()), "elpd_mae": float(np.abs(e).mean()),
                  "last_point_bias": float(el.mean()), "last_point_rmse": float(np.sqrt(np.mean(el ** 2)))}
    out["psis"].update(khat_max_median=float(np.median(kmax)), khat_last_median=float(np.median(klast)),
                       points_over_threshold_mean=float(np.mean(bad)), threshold=thr)
    return out


def two_models(reps: int, S: int, n: int = 100, seed: int = 1) -> dict:
    """Normal models of sd 1 and sd 3 for t_3 data: the exact LOO (flat prior on the mean) is closed-form."""
    rng = np.random.default_rng(seed)
    sds = (1.0, 3.0)
    rows = {"exact": [], "tis": [], "psis": []}
    elpd_err = {"tis": [], "psis": []}
    kmax = []
    for _ in range(reps):
        y = rng.standard_t(3, n)
        ex, ts, ps, ks = [], [], [], []
        for sd in sds:
            mu = rng.normal(y.mean(), sd / math.sqrt(n), S)
            ll = norm.logpdf(y[None, :], mu[:, None], sd)
            ex.append(norm.logpdf(y, (y.sum() - y) / (n - 1), sd * math.sqrt(1.0 + 1.0 / (n - 1))))
            t, p, k = _estimates(ll)
            ts.append(t)
            ps.append(p)
            ks.append(float(np.max(k)))
        for key, lpd in (("exact", ex), ("tis", ts), ("psis", ps)):
            rows[key].append(stacking.stacking_weights(np.stack(lpd))[0])
        for key, lpd in (("tis", ts), ("psis", ps)):
            elpd_err[key].append([a.sum() - b.sum() for a, b in zip(lpd, ex)])
        kmax.append(ks)
    w_ex = np.asarray(rows["exact"])
    out = {"case": "two_models_t3", "n": n, "draws": S, "reps": reps,
           "exact": {"weight_sd1_mean": float(w_ex.mean())}}
    for m in ("tis", "psis"):
        w = np.asarray(rows[m])
        e = np.asarray(elpd_err[m])
        out[m] = {"weight_sd1_mean": float(w.mean()), "weight_mae": float(np.abs(w - w_ex).mean()),
                  "elpd_mae_by_chain": [float(v) for v in np.abs(e).mean(axis=0)]}
    out["psis"]["khat_max_median_by_chain"] = [float(v) for v in np.median(np.asarray(kmax), axis=0)]
    return out


def two_planes() -> dict:
    """The chains of tests/unit/test_stacking.py::test_chains_in_different_modes_are_stacked_towards_the_better_one."""
    from bayesdock.em import fit_em
    from bayesdock.priors import PlanePriors
    from samplers.families import plane3d as P

    rng = np.random.default_rng(5)
    n = 150
    a = np.c_[rng.uniform(-1.5, 1.5, n), 3 + 0.01 * rng.standard_normal(n), rng.uniform(-0.5, 0.5, n)]
    b = np.c_[2.0 + 0.01 * rng.standard_normal(n), rng.uniform(0.5, 2.5, n), rng.uniform(-0.5, 0.5, n)]
    X = np.vstack([a, b])
    k_max, D = 4, 200
    pri = PlanePriors(k_max=k_max)
    model = P.make_model(X, pri)
    lls = []
    for k in (1, 2):
        fit = fit_em(X, k, pri, seed=0, n_init=4, warn=False, thickness="free")
        par = np.full((D, k_max + 1, P.NPAR + 1), np.nan)
        par[:, 0, P.W] = fit.junk_weight
        for j in range(fit.k):
            r = par[:, j + 1]
            r[:, P.MX:P.MZ + 1] = fit.mu[j] + 0.003 * rng.standard_normal((D, 3))
            r[:, P.TH] = fit.theta[j] + 0.002 * rng.standard_normal(D)
            r[:, P.A] = fit.a[j] * np.exp(0.05 * rng.standard_normal(D))
            r[:, P.B] = fit.b[j] * np.exp(0.05 * rng.standard_normal(D))
            r[:, P.T] = fit.t[j] * np.exp(0.05 * rng.standard_normal(D))
            r[:, P.W] = fit.weights[j]
            r[:, P.N_ALLOC] = 10
        sel = np.unique(np.linspace(0, D - 1, stacking.STACK_DRAWS).astype(int))
        lls.append(P.pointwise_log_lik(model, par[sel]))
    return {"case": "two_planes_k1_k2", **_chain_table(lls)}


def _chain_table(lls) -> dict:
    """TIS and PSIS elpd, weights and the PSIS k-hat of chains' (S, N) pointwise log likelihoods (and the seconds
    each estimator took, all chains)."""
    t0 = time.perf_counter()
    for ll in lls:
        stacking.tis_loo_log_density(ll)
    t1 = time.perf_counter()
    est = [_estimates(ll) for ll in lls]
    t2 = time.perf_counter()
    tis = np.stack([e[0] for e in est])
    psis = np.stack([e[1] for e in est])
    thr = stacking.khat_threshold(min(ll.shape[0] for ll in lls))
    return {"n": int(lls[0].shape[1]), "draws": [int(ll.shape[0]) for ll in lls],
            "tis": {"elpd": tis.sum(axis=1).tolist(), "weights": stacking.stacking_weights(tis).tolist(),
                    "loo_seconds": t1 - t0},
            "psis": {"elpd": psis.sum(axis=1).tolist(), "weights": stacking.stacking_weights(psis).tolist(),
                     "loo_seconds": t2 - t1 - (t1 - t0),
                     "khat_max": [float(np.max(e[2])) for e in est], "threshold": thr,
                     "points_over_threshold": [int(np.sum(e[2] > thr)) for e in est],
                     "points_over_0.7": [int(np.sum(e[2] > 0.7)) for e in est]}}


def golden_case(case: str, tmp: Path) -> dict:
    """One RJ golden case's command, run here, its stacked chains taken apart (both estimators)."""
    sys.path.insert(0, str(ROOT / "tests" / "golden"))
    import golden

    import bayesdock.cli as cli
    from samplers.posterior import PlanePosterior

    scene, args = golden.FITS[case]
    name, seed = golden.SCENES[scene]
    scan = tmp / f"{scene}.npz"
    if not scan.exists():
        cli.main(["simulate", "--scene", name, "--seed", str(seed), "--out", str(scan)])
    seen = {}
    orig_stacking, orig_set = stacking.chain_stacking, PlanePosterior.set_chain_weights

    def chain_stacking(ll_by_chain):
        seen["ll"] = [np.asarray(ll) for ll in ll_by_chain]
        return orig_stacking(ll_by_chain)

    def set_chain_weights(self, weights, info=None):
        if info is not None and "loo_elpd" in (info or {}):
            seen["post"] = self
        return orig_set(self, weights, info)

    stacking.chain_stacking, PlanePosterior.set_chain_weights = chain_stacking, set_chain_weights
    try:
        cli.main(["fit", str(scan), *args, "--out", str(tmp / f"{case}.json")])
    finally:
        stacking.chain_stacking, PlanePosterior.set_chain_weights = orig_stacking, orig_set
    if "ll" not in seen:
        return {"case": case, "stacked": False}
    out = {"case": case, "stacked": True, **_chain_table(seen["ll"])}
    post = seen["post"]
    for m in ("tis", "psis"):
        post.set_chain_weights(np.asarray(out[m]["weights"]), post.chain_weighting)
        out[m]["p_occupied_k"] = {str(k): v for k, v in post.k_occupied_posterior().items()}
    out["chain_modes_k"] = [int(np.bincount(kd).argmax()) for kd in post.k_occupied_draws]
    out["golden_file_chain_weights"] = golden.json.loads((golden.HERE / f"{case}.json").read_text())[
        "diagnostics"]["chain_weights"]
    return out


def _fmt_w(w) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in w) + "]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=200, help="replicates of each synthetic case")
    ap.add_argument("--draws", type=int, default=stacking.STACK_DRAWS, help="draws per chain (synthetic cases)")
    ap.add_argument("--no-golden", action="store_true", help="leave out the RJ golden cases")
    ap.add_argument("--out", default=str(ROOT / "reports" / "stacking_loo.json"))
    a = ap.parse_args(argv)
    S = a.draws
    res = [normal_cases(a.reps, S), normal_cases(a.reps, S, 10.0, n=20), normal_cases(a.reps, 4000, 10.0, n=20),
           two_models(a.reps, S), two_planes()]
    if not a.no_golden:
        with tempfile.TemporaryDirectory() as tmp:
            res += [golden_case(c, Path(tmp)) for c in GOLDEN]
    print(f"{'case':<24} {'S':>5} {'':>5} {'elpd bias':>10} {'elpd MAE':>9} {'last pt RMSE':>12}  PSIS k-hat")
    for r in res[:3]:
        p = r["psis"]
        for m in ("tis", "psis"):
            x = r[m]
            tail = (f"max {p['khat_max_median']:.2f}, last {p['khat_last_median']:.2f} (medians); "
                    f"{p['points_over_threshold_mean']:.2f} pts > {p['threshold']:.2f}") if m == "psis" else ""
            print(f"{r['case']:<24} {r['draws']:>5} {m:>5} {x['elpd_bias']:10.4f} {x['elpd_mae']:9.4f} "
                  f"{x['last_point_rmse']:12.4f}  {tail}")
    r = res[3]
    print(f"\n{r['case']} (S = {r['draws']}, {r['reps']} reps): exact-LOO weight of sd 1 "
          f"{r['exact']['weight_sd1_mean']:.3f}")
    for m in ("tis", "psis"):
        x = r[m]
        print(f"  {m:>4}: weight {x['weight_sd1_mean']:.3f}, |w - w_exact| {x['weight_mae']:.4f}, elpd MAE by chain "
              f"{_fmt_w(x['elpd_mae_by_chain'])}" + (f", median max k-hat {_fmt_w(x['khat_max_median_by_chain'])}"
                                                     if m == "psis" else ""))
    for r in res[4:]:
        if not r.get("stacked", True):
            print(f"\n{r['case']}: chains not stacked")
            continue
        print(f"\n{r['case']} (N = {r['n']}, draws {r['draws']})")
        for m in ("tis", "psis"):
            x = r[m]
            line = (f"  {m:>4}: elpd [{', '.join(f'{v:.2f}' for v in x['elpd'])}], weights {_fmt_w(x['weights'])}, "
                    f"{x['loo_seconds']:.3f} s")
            if m == "psis":
                line += (f", k-hat max {_fmt_w(x['khat_max'])}, pts > {x['threshold']:.2f}: "
                         f"{x['points_over_threshold']}, > 0.7: {x['points_over_0.7']}")
            if "p_occupied_k" in x:
                line += ", p(occupied k) " + "  ".join(f"{k}:{v:.4f}" for k, v in x["p_occupied_k"].items())
            print(line)
    write_json(Path(a.out), {"schema": "bayesdock.stacking_loo/1", "cases": res})
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
