"""Would a global "mode jump" make the plane chains mix?  A probe of the posterior's shape inside a mode.

Run: ``python benchmarks/rj_jump_probe.py [--scenes legs,box-wall] [--sweeps 600] [--out FILE.json]``;
prints a table (and writes JSON with ``--out``).

Why (issue #3; docs/rjmcmc_plane.md §13-§15). The chains keep the modes of their EM
starts, tens of nats apart. The textbook global move between known modes is an
independence (or "darting") proposal: draw a whole new state from a Gaussian-like
approximation of a mode, accept with p(θ') q(θ) / (p(θ) q(θ')). It works when q has the
mode's shape, so this probe measures how far the cheap shape, independent per-parameter
marginals, is from the posterior.

Method. Per scene: MAP-EM's ``select_k``; 4 pilot chains of the default sampler from the
starts ``sample_planes`` uses (best K, K+1, K-1, K+2), ``--sweeps`` each, the last 2/3 kept.
Per chain: its kept draws with its most frequent k, relabelled to the last of them by place
(Hungarian; ``plane3d.mode_marginals``, which the mode jump's library is built from), give
each component's marginal posterior sd of its centre along its own d (along the plane), n
(normal) and z, of its yaw and of log a, log b, log t; and the
weights' Dirichlet concentration (method of moments). Then, 20 times per group, every
component of the chain's last state gets one group's coordinate moved by an independent
N(0, marginal sd²) and the log posterior (allocations summed out,
``plane3d.log_posterior``) is re-evaluated. If the posterior were independent across those
coordinates the mean change would be about -k/2 · (marginal / conditional variance)
≈ -k; the table gives that ratio, ``-2 mean(Δ) / k``.  A ratio of r means the
independent proposal's draws fall sqrt(r) conditional sds off in every such coordinate.
The weights' row moves them by a Dirichlet draw of the pilot's concentration about the
current weights (ratio over k + 1 coordinates).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

GROUPS = ("d", "n", "z", "yaw", "log_a", "log_b", "log_t", "weights")


def _perturbed(rng, state, sd, conc, group):
    from samplers.families.plane3d import MX, MY, MZ, TH, A, B, T, W

    s = state.copy()
    k = s.k
    for j in range(1, k + 1):
        e = rng.standard_normal()
        g = sd[j - 1]
        c, sn = math.cos(s.par[j, TH]), math.sin(s.par[j, TH])
        if group == "d":
            s.par[j, MX] += c * g[0] * e
            s.par[j, MY] += sn * g[0] * e
        elif group == "n":
            s.par[j, MX] -= sn * g[1] * e
            s.par[j, MY] += c * g[1] * e
        elif group == "z":
            s.par[j, MZ] += g[2] * e
        elif group == "yaw":
            s.par[j, TH] = (s.par[j, TH] + g[3] * e) % np.pi
        elif group == "log_a":
            s.par[j, A] *= math.exp(g[4] * e)
        elif group == "log_b":
            s.par[j, B] *= math.exp(g[5] * e)
        elif group == "log_t":
            s.par[j, T] *= math.exp(g[6] * e)
    if group == "weights":
        s.par[:k + 1, W] = rng.dirichlet(max(conc, 1.0) * s.par[:k + 1, W])
    return s


def probe(name, sweeps=600, seed=1, draws_per_group=20):
    import sim
    from bayesdock.em import select_k
    from bayesdock.priors import PlanePriors
    from samplers.families import plane3d as P
    from samplers.rjmcmc import em_starts

    X = sim.simulate(name, seed=0).points
    pri = PlanePriors()
    sel = select_k(X, range(1, 9), pri, seed=0, threads=1, thickness="free")
    starts = em_starts(X, pri, sel)
    model = P.make_model(X, pri, library=P.library_from_fits(X, [sel.fits[k] for k in sorted(sel.fits)], pri))
    rng = np.random.default_rng(seed)
    burn = sweeps // 3
    rows = []
    for c in range(4):
        fit = starts[c % len(starts)]
        out = P.run_chain(rng, model, P.state_from_em(rng, model, fit), sweeps, burn=burn)
        mm = P.mode_marginals(out["par"])
        k, sd, conc = mm["k"], mm["sd"], mm["concentration"]
        st = out["state"]
        lp0 = P.log_posterior(model, st)
        ratios = {}
        for g in GROUPS:
            if st.k != k:
                ratios[g] = None
                continue
            dl = [P.log_posterior(model, _perturbed(rng, st, sd, conc, g)) - lp0 for _ in range(draws_per_group)]
            dl = np.array(dl)
            n_coord = k + 1 if g == "weights" else k
            ratios[g] = None if not np.all(np.isfinite(dl)) else round(float(-2.0 * dl.mean() / n_coord), 1)
        rows.append({"chain": c, "start_k": int(fit.k), "k": k, "draws_at_k": mm["draws"],
                     "mean_log_post": round(float(out["log_post"][burn:].mean()), 1),
                     "variance_ratio": ratios,
                     "marginal_sd_along_d_m": [round(float(v), 4) for v in sd[:, 0]]})
    return {"scene": name, "n_points": int(X.shape[0]), "chains": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="legs,box-wall")
    ap.add_argument("--sweeps", type=int, default=600)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = {"schema": "bayesdock.bench.rj_jump_probe/1", "sweeps": a.sweeps, "seed": a.seed, "scenes": []}
    for name in a.scenes.split(","):
        r = probe(name.strip(), a.sweeps, a.seed)
        res["scenes"].append(r)
        print(f"{r['scene']} (N = {r['n_points']}): variance ratio marginal / conditional "
              f"(1 = independent), per chain")
        print("  chain start k  k  mean log post  " + "  ".join(f"{g:>7s}" for g in GROUPS))
        for c in r["chains"]:
            v = c["variance_ratio"]
            print(f"  {c['chain']:5d} {c['start_k']:7d} {c['k']:2d} {c['mean_log_post']:14.1f}  "
                  + "  ".join(f"{'-' if v[g] is None else v[g]:>7}" for g in GROUPS), flush=True)
    res["seconds"] = round(time.perf_counter() - t0, 1)
    if a.out:
        from bayesdock.result import write_json

        write_json(a.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
