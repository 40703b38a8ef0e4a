"""The result of :func:`~samplers.families.normal1d.sample` (:class:`Rj1dResult`): traces, summaries, JSON."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from samplers.families.normal1d.priors import Normal1dPriors

SCHEMA = "bayesdock.rj1d/1"


def _jsonable(v):
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


@dataclass
class Rj1dResult:
    """Result of :func:`sample`.

    Attributes
    ----------
    n, sweeps, burn, chains : int
    seed : int or None
    priors : Normal1dPriors
    prior_only : bool
    k : ndarray, (chains, sweeps)
        Number of components after each sweep (burn-in included).
    k_empty : ndarray, (chains, sweeps)
        Number of empty components.
    loglik : ndarray, (chains, sweeps)
        Observed-data log-likelihood after each sweep.
    beta, mu_bar, sum_prec : ndarray, (chains, sweeps)
        :math:`\\beta`, mean of the means, sum of the precisions.
    move, accepted, log_ratio : ndarray
        Per-sweep move records, see :func:`run_chain`.
    k_posterior : dict
        ``{k: p}`` after burn-in, pooled over chains, for ``k = 1..max k seen``.
    acceptance : dict
        ``accepted / proposed`` after burn-in for ``split``, ``merge``, ``birth``,
        ``death`` (a split failing the adjacency check and a death with no empty
        component count as proposed and rejected, as in Nmix); also
        ``means_in_order``, the fraction of mean updates kept.
    proposed : dict
        Number of proposals of each move after burn-in.
    rhat_k, ess_k : float
        Rank-normalised split R-hat and bulk ESS of ``k`` after burn-in (with one
        chain, R-hat compares its two halves).
    mcse : dict
        Monte Carlo standard error of each ``k_posterior`` entry,
        :math:`\\sqrt{p(1-p)/\\mathrm{ESS}}` with the ESS of the indicator of ``k``.
    seconds : float
        Wall time of :func:`sample`.
    kernel_seconds : list of float
        Time in compiled code, per chain.
    final : list of dict
        Final state of each chain.
    """

    n: int
    sweeps: int
    burn: int
    chains: int
    seed: object
    priors: Normal1dPriors
    prior_only: bool
    k: np.ndarray
    k_empty: np.ndarray
    loglik: np.ndarray
    beta: np.ndarray
    mu_bar: np.ndarray
    sum_prec: np.ndarray
    move: np.ndarray
    accepted: np.ndarray
    log_ratio: np.ndarray
    k_posterior: dict
    acceptance: dict
    proposed: dict
    rhat_k: float
    ess_k: float
    mcse: dict
    seconds: float
    kernel_seconds: list = field(default_factory=list)
    final: list = field(default_factory=list)

    def k_probs(self) -> np.ndarray:
        """p(k) as an array indexed by k (index 0 unused), length ``k_max + 1``."""
        p = np.zeros(int(self.priors.k_max) + 1)
        for key, v in self.k_posterior.items():
            p[int(key)] = v
        return p

    def to_json_dict(self) -> dict:
        """The ``bayesdock.rj1d/1`` result, plus extra diagnostics.

        Returns
        -------
        dict
            ``schema, n, sweeps, burn, k_posterior, acceptance (split, merge, birth,
            death), seconds`` as the contract says, plus ``chains``, ``seed``,
            ``prior_only``, ``rhat_k``, ``ess_k``, ``mcse``, ``means_in_order``,
            ``proposed``, ``priors`` and ``sampler``.
        """
        acc = {m: _jsonable(float(self.acceptance[m])) for m in ("split", "merge", "birth", "death")}
        return {
            "schema": SCHEMA,
            "n": int(self.n),
            "sweeps": int(self.sweeps),
            "burn": int(self.burn),
            "k_posterior": {str(k): float(p) for k, p in self.k_posterior.items()},
            "acceptance": acc,
            "seconds": float(self.seconds),
            "chains": int(self.chains),
            "seed": self.seed if isinstance(self.seed, (int, type(None))) else str(self.seed),
            "prior_only": bool(self.prior_only),
            "rhat_k": _jsonable(float(self.rhat_k)),
            "ess_k": _jsonable(float(self.ess_k)),
            "mcse": {str(k): _jsonable(float(v)) for k, v in self.mcse.items()},
            "means_in_order": _jsonable(float(self.acceptance["means_in_order"])),
            "proposed": {m: int(v) for m, v in self.proposed.items()},
            "priors": {k: (int(v) if k == "k_max" else float(v))
                       for k, v in asdict(self.priors).items()},
            "sampler": "Richardson & Green (1997) reversible jump, compiled (samplers.families.normal1d)",
        }


def rhat_of_k(kp, rhat):
    """R-hat of k; one chain is split into its two halves first (ArviZ needs 2)."""
    if kp.shape[0] == 1:
        half = kp.shape[1] // 2
        if half < 4:
            return float("nan")
        kp = np.stack([kp[0, :half], kp[0, half:2 * half]])
    return rhat(kp)
