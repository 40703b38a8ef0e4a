"""The Python face of bayesdock for posterior-analysis scripts.

::

    from bayesdock.model import PlaneMixtureModel
    model = PlaneMixtureModel()                      # default priors and sampler settings
    em = model.fit_em("scan.npz")                    # EM fits over K (the RJ sampler's starts)
    post = model.sample("scan.npz", chains=4, sweeps=2000, init=em)
    post.k_occupied_posterior()                      # {k: p(k | data)}, k = surfaces holding points
    post.k_posterior()                               # R&G's k (empty components counted too)
    post.model_set()                                 # distinct models with probabilities
    post.trace                                       # ArviZ data (InferenceData / DataTree)
    print(post.summary())

A *scan* argument is a file path (any format :func:`bayesdock.io.load_scan`
reads, preprocessed as the command line does), a :class:`bayesdock.io.Scan`,
or an ndarray of shape (N, 3) used as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bayesdock.em import EMSelection, select_k
from bayesdock.priors import PlanePriors, load_priors
from bayesdock.runtime import configure

__all__ = ["PlaneMixtureModel", "SamplerSettings", "as_points"]


@dataclass(frozen=True)
class SamplerSettings:
    """RJMCMC settings (defaults work for scans of 10^3-10^4 points)."""

    chains: int = 4
    sweeps: int = 2000
    burn: int | None = None  #: default: a quarter of the sweeps
    thin: int = 1
    threads: int | None = None  #: chains in threads of this process, this many at once (default: one per core)
    processes: int | None = None  #: instead of threads, spawned worker processes (a script needs the main guard)
    n_init: int = 4  #: EM random starts per K for the initial fits


def as_points(scan, preprocess: bool = True) -> np.ndarray:
    """Points of shape (N, 3) from a path, a Scan or an array."""
    from bayesdock.io import Scan, load_scan
    from bayesdock.preprocess import preprocess as prep

    if isinstance(scan, (str, Path)):
        s = load_scan(scan)
        return (prep(s) if preprocess else s).points
    if isinstance(scan, Scan):
        return (prep(scan) if preprocess else scan).points
    X = np.ascontiguousarray(scan, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {X.shape}")
    return X


@dataclass
class PlaneMixtureModel:
    """The plane-mixture model: its family's priors and the sampler's settings.

    Parameters
    ----------
    priors : PlanePriors or path to a TOML file, optional
    sampler : SamplerSettings, optional
    k_range : range, optional
        K values for the EM fits (default 1..priors.k_max).
    thickness : {"free", "fixed"}
        The sampler's component family: ``"free"`` (default), each plane's
        thickness a parameter; ``"fixed"``, the paper's thickness gamma a
        (docs/rjmcmc_plane.md §8, §10).  EM fits the free thickness too (the sampler's
        starts), unless :meth:`fit_em` is told ``thickness="fixed"``.
    """

    priors: PlanePriors | str | Path | None = None
    sampler: SamplerSettings = field(default_factory=SamplerSettings)
    k_range: range | None = None
    thickness: str = "free"

    def __post_init__(self):
        configure()
        if self.priors is None:
            self.priors = PlanePriors()
        elif isinstance(self.priors, (str, Path)):
            self.priors = load_priors(self.priors)

    def fit_em(self, scan, *, seed=0, progress=None, thickness: str | None = None) -> EMSelection:
        """MAP-EM fits across K; ``.best`` is the fit the criterion picks.

        ``thickness``: the EM family (:func:`bayesdock.em.fit_em`); the default is
        the sampler's starts' (``pipeline.RJ_START_THICKNESS``, the free thickness,
        as ``bayesdock fit --method em``); ``"fixed"`` is the paper's gamma a.
        """
        from bayesdock.pipeline import RJ_START_THICKNESS

        X = as_points(scan)
        thickness = thickness or RJ_START_THICKNESS
        kr = self.k_range or range(1, int(self.priors.k_max) + 1)
        return select_k(X, kr, self.priors, n_init=self.sampler.n_init, seed=seed, progress=progress,
                        thickness=thickness)

    def sample(self, scan, *, chains: int | None = None, sweeps: int | None = None, init=None, seed=0,
               progress=None, prior_only: bool = False):
        """Run the RJ sampler from EM starts; returns a ``samplers.posterior.PlanePosterior``."""
        from samplers.rjmcmc import sample_planes

        X = as_points(scan)
        s = self.sampler
        if init is None and not prior_only:
            init = self.fit_em(X, seed=seed, progress=progress)
        return sample_planes(X, self.priors, chains=chains or s.chains, sweeps=sweeps or s.sweeps, burn=s.burn,
                             thin=s.thin, seed=seed, init=init, threads=s.threads, processes=s.processes,
                             progress=progress, prior_only=prior_only, thickness=self.thickness)
