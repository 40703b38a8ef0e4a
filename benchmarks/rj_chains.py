"""What each RJ chain holds, and what pooling versus stacking makes of it.

    python benchmarks/rj_chains.py [--seeds 5002] [--scene random] [--k-max K] [--sweeps S]

For each scene (``sim.simulate(scene, seed)``, the accuracy benchmark's scenes) the
sampler runs as ``bayesdock fit --method rjmcmc`` does (EM's ``select_k`` over
1..k_max with the pipeline's start family, then 4 chains from its best K, K+1, K-1,
K+2).  Per chain: its start k, the occupied k it holds, its mean log likelihood and
log posterior, its LOO elpd and its stacking weight (``samplers/stacking.py``);
then p(occupied k) with the chains pooled (each 1/4) and as the result carries
it (stacked when the chains disagree).  Writes ``reports/rj_chains.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "benchmarks"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))


def run(scene: str, seed: int, k_max: int | None, sweeps: int | None, chains: int = 4) -> dict:
    from train_classifier import training_scan

    import bayesdock.pipeline as P
    from bayesdock.em import select_k
    from bayesdock.priors import PlanePriors
    from samplers.families import plane3d
    from samplers.rjmcmc import chain_loo, sample_planes

    sc, _ = training_scan(scene, seed)
    pri = PlanePriors() if k_max is None else PlanePriors(k_max=int(k_max))
    rng = np.random.default_rng(0)  # as fit_scan(seed=0) draws its EM and chain seeds
    sel = select_k(sc.points, range(1, pri.k_max + 1), pri, n_init=10, seed=rng, thickness=P.RJ_START_THICKNESS)
    kw = {} if sweeps is None else {"sweeps": int(sweeps)}
    post = sample_planes(sc.points, pri, chains=chains, seed=rng.integers(2**63), init=sel, progress=False, **kw)
    weighted = post.k_occupied_posterior()
    stacked_info = post.chain_weighting
    # the per-chain LOO elpd, computed whether or not the run stacked (the density needs no move library)
    w, elpd, _ = chain_loo(post, plane3d.make_model(sc.points, pri, box=post.box))
    post.set_chain_weights(None)
    pooled = post.k_occupied_posterior()
    kd = post.k_occupied_draws
    di = post.draw_index
    rows = []
    for c in range(post.chains):
        v, n = np.unique(kd[c], return_counts=True)
        rows.append({"chain": c, "start_k": int(post.start_k[c]), "occupied_k": {int(a): int(b) for a, b in zip(v, n)},
                     "mean_log_lik": float(post.log_lik[c, di].mean()),
                     "mean_log_post": float(post.log_post[c, di].mean()),
                     "loo_elpd": float(elpd[c]), "stacking_weight": float(w[c])})
    return {"scene": scene, "seed": seed, "n_points": int(sc.n_points), "k_max": int(pri.k_max),
            "em_best_k": int(sel.best_k), "rhat_log_lik": float(post.rhat_log_lik),
            "stacked": stacked_info is not None, "chains": rows,
            "p_k_pooled": {str(k): v for k, v in pooled.items()},
            "p_k_result": {str(k): v for k, v in weighted.items()}}


def main(argv=None) -> int:
    from train_classifier import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="5002")
    ap.add_argument("--scene", default="random", choices=("random", "room"))
    ap.add_argument("--k-max", type=int, default=None, help="largest K (default PlanePriors().k_max)")
    ap.add_argument("--sweeps", type=int, default=None, help="sweeps per chain (default the sampler's)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "rj_chains.json"))
    a = ap.parse_args(argv)
    out = []
    for s in parse_seeds(a.seeds):
        r = run(a.scene, s, a.k_max, a.sweeps)
        out.append(r)
        print(f"{a.scene} {s}: N = {r['n_points']}, k_max {r['k_max']}, EM best K {r['em_best_k']}, "
              f"R-hat(log lik) {r['rhat_log_lik']:.2f}, {'stacked' if r['stacked'] else 'pooled'}")
        print(f"  {'chain':>5} {'start k':>7} {'occupied k (draws)':<24} {'log lik':>9} {'log post':>9} "
              f"{'LOO elpd':>9} {'weight':>7}")
        for c in r["chains"]:
            occ = ", ".join(f"{k}:{n}" for k, n in c["occupied_k"].items())
            print(f"  {c['chain']:>5} {c['start_k']:>7} {occ:<24} {c['mean_log_lik']:9.1f} "
                  f"{c['mean_log_post']:9.1f} {c['loo_elpd']:9.1f} {c['stacking_weight']:7.3f}")
        fmt = lambda d: "  ".join(f"{k}:{v:.3f}" for k, v in sorted(d.items(), key=lambda kv: int(kv[0])))  # noqa: E731
        print(f"  p(occupied k) pooled: {fmt(r['p_k_pooled'])}")
        print(f"  p(occupied k) result: {fmt(r['p_k_result'])}")
    from bayesdock.result import write_json

    write_json(Path(a.out), {"schema": "bayesdock.rj_chains/1", "runs": out})
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
