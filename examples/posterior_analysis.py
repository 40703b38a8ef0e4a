"""Posterior analysis of one scan with the RJ sampler and ArviZ.

    python examples/posterior_analysis.py [SCAN] [--sweeps N] [--out FIG.png]

Without SCAN it simulates the paper's box-in-front-of-a-wall scene.  Prints
p(k | data), the posterior model set and the sampler's diagnostics, and saves
ArviZ trace plots of k and the log likelihood.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from bayesdock.model import PlaneMixtureModel, SamplerSettings


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scan", nargs="?", help="scan file (default: a simulated box-wall scene)")
    ap.add_argument("--sweeps", type=int, default=1000)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--out", default="posterior_trace.png")
    a = ap.parse_args(argv)
    scan = a.scan
    if scan is None:
        from sim import simulate

        scan = Path(tempfile.mkdtemp()) / "box-wall.npz"
        simulate("box-wall", seed=0).save(scan)

    model = PlaneMixtureModel(sampler=SamplerSettings(chains=a.chains, sweeps=a.sweeps))
    em = model.fit_em(scan)
    print(f"EM picks K = {em.best_k} by {em.criterion}")
    post = model.sample(scan, init=em, seed=1)
    print("p(k | data), occupied components:", {k: round(p, 3) for k, p in post.k_occupied_posterior().items()})
    print("p(k | data), R&G's k (empty components too):", {k: round(p, 3) for k, p in post.k_posterior().items()})
    print(post.summary())
    for m in post.model_set()[:3]:
        print(f"model k={m.k}: probability {m.probability:.3f}")

    import arviz as az
    import matplotlib

    matplotlib.use("Agg")
    axes = az.plot_trace(post.trace, var_names=["k_occupied", "k"])
    fig = axes.ravel()[0].figure
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
