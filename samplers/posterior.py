r"""The posterior of the RJ plane sampler: traces, diagnostics, relabelling, model set.

Component labels are not identified (the prior and likelihood are symmetric
under permutations), so every summary here is either permutation-invariant
(k, the log likelihood, sorted yaws, counts of large components) or computed
after *relabelling*: conditional on k, each draw's components are matched to
a reference draw's by the Hungarian algorithm on a distance in
:math:`(\mu, \theta)` (the yaw as an axis).  Draws that match a reference
well form one *model*; the model set is the list of distinct models with
their posterior probabilities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bayesdock import traces
from samplers.families.labelling import match
from samplers.families.patch.layout import MOVES as PATCH_MOVES
from samplers.families.patch.layout import Stat
from samplers.families.plane3d import JM_K, MOVES, MX, MZ, N_ALLOC, TH, A, B, T, W
from samplers.families.plane3d.layout import Info

__all__ = ["PlanePosterior", "PosteriorModel", "relabel", "component_distance"]

#: distance scales of the matching: horizontal/vertical position floors (m), yaw (rad)
MATCH_POS_FLOOR = 0.05
MATCH_YAW_SCALE = 0.2
#: a draw belongs to a model when every matched component is within this
#: (squared, scaled) distance of the reference's
MATCH_THRESHOLD = 16.0
#: components with ``a`` above this (m^2; along-plane sd > 0.2 m) count as "large"
LARGE_A = 0.04


def _axial_diff(t1, t2):
    d = np.mod(np.asarray(t1) - np.asarray(t2), np.pi)
    return np.minimum(d, np.pi - d)


def component_distance(comp, ref) -> np.ndarray:
    """Scaled squared distances between two sets of components.

    Parameters
    ----------
    comp : ndarray of shape (k, >= 6)
        Rows ``(mx, my, mz, theta, a, b, ...)``.
    ref : ndarray of shape (k2, >= 6)

    Returns
    -------
    ndarray of shape (k, k2)
        ``|d mu_xy|^2 / s_xy^2 + d mu_z^2 / s_z^2 + (d theta / 0.2)^2`` with
        ``s_xy = max(0.05, sqrt(a_ref))``, ``s_z = max(0.05, sqrt(b_ref))`` and
        ``d theta`` the axial difference.
    """
    comp = np.asarray(comp)
    ref = np.asarray(ref)
    sxy = np.maximum(MATCH_POS_FLOOR, np.sqrt(ref[:, A]))
    sz = np.maximum(MATCH_POS_FLOOR, np.sqrt(ref[:, B]))
    dxy = (comp[:, None, 0] - ref[None, :, 0]) ** 2 + (comp[:, None, 1] - ref[None, :, 1]) ** 2
    dz = (comp[:, None, 2] - ref[None, :, 2]) ** 2
    dth = _axial_diff(comp[:, None, TH], ref[None, :, TH])
    return dxy / sxy ** 2 + dz / sz ** 2 + (dth / MATCH_YAW_SCALE) ** 2


def relabel(comp, ref, distance=None):
    """Match ``comp`` to ``ref`` (same k) by the Hungarian algorithm: ``(perm, cost)`` as
    :func:`samplers.families.labelling.match`, with ``distance`` by default
    :func:`component_distance`."""
    return match(comp, ref, component_distance if distance is None else distance)


def _axial_mean_sd(theta):
    z = np.exp(2j * np.asarray(theta))
    m = z.mean()
    R = min(abs(m), 1.0)
    mean = float(np.mod(0.5 * np.angle(m), np.pi))
    sd = float(0.5 * math.sqrt(max(-2.0 * math.log(R), 0.0))) if R > 0 else float("inf")
    return mean, sd


@dataclass
class PosteriorModel:
    """One distinct model of the posterior model set.

    Attributes
    ----------
    k : int
    probability : float
        Posterior probability (share of the kept draws, each chain weighted by ``chain_weights``).
    n_draws : int
    mean : ndarray of shape (k, 3)
    yaw : ndarray of shape (k,)
        Axial means in ``[0, pi)``.
    a, b, weight, t : ndarray of shape (k,)
        Posterior means (``t``: the thickness, variance along the normal).
    sd_mean : ndarray of shape (k, 3)
    sd_yaw, sd_a, sd_b, sd_weight, sd_t : ndarray of shape (k,)
        Posterior standard deviations (yaw: circular sd of the axis).
    junk_weight, sd_junk_weight : float
    draws : ndarray of shape (n_draws, k, 9)
        The relabelled draws (columns as ``plane3d.par`` plus ``N_ALLOC``, the
        points allocated to the component in that draw).
    """

    k: int
    probability: float
    n_draws: int
    mean: np.ndarray
    yaw: np.ndarray
    a: np.ndarray
    b: np.ndarray
    weight: np.ndarray
    sd_mean: np.ndarray
    sd_yaw: np.ndarray
    sd_a: np.ndarray
    sd_b: np.ndarray
    sd_weight: np.ndarray
    t: np.ndarray
    sd_t: np.ndarray
    junk_weight: float
    sd_junk_weight: float
    draws: np.ndarray = field(repr=False)
    #: the component family: "gaussian" (the plane sampler) or "patch" (a, b the extents' uniform-equivalent variances)
    family: str = "gaussian"

    def components(self) -> list[dict]:
        """Components as dictionaries (``mean, yaw, a, b, t, weight`` and ``sd``), sorted by weight.

        A patch's also carry ``family`` and ``extent`` (``along`` and ``up`` edges about ``mean``,
        from the uniform-equivalent ``a = L^2 / 12``, ``b = H^2 / 12``).
        """
        order = np.argsort(-self.weight)
        out = []
        for j in order:
            c = {"mean": [float(v) for v in self.mean[j]], "yaw": float(self.yaw[j]), "a": float(self.a[j]),
                 "b": float(self.b[j]), "t": float(self.t[j]), "weight": float(self.weight[j]),
                 "sd": {"mean": [float(v) for v in self.sd_mean[j]], "yaw": float(self.sd_yaw[j]),
                        "a": float(self.sd_a[j]), "b": float(self.sd_b[j]), "t": float(self.sd_t[j]),
                        "weight": float(self.sd_weight[j])}}
            if self.family == "patch":
                half_l, half_h = 0.5 * math.sqrt(12.0 * c["a"]), 0.5 * math.sqrt(12.0 * c["b"])
                c = {"family": "patch", **c, "extent": {"along": [-half_l, half_l], "up": [-half_h, half_h]}}
            out.append(c)
        return out

    def rows(self) -> np.ndarray:
        """The posterior-mean components as ``plane3d.par`` rows, ndarray of shape (k, 8)."""
        r = np.empty((self.k, 8))
        r[:, MX:MZ + 1] = self.mean
        r[:, TH] = self.yaw
        r[:, A] = self.a
        r[:, B] = self.b
        r[:, W] = self.weight
        r[:, T] = self.t
        return r

    @classmethod
    def from_draws(cls, draws, junk, probability, family: str = "gaussian"):
        """Summarise relabelled draws (n, k, 9) and junk weights (n,)."""
        draws = np.asarray(draws)
        k = draws.shape[1]
        yaw = np.empty(k)
        sd_yaw = np.empty(k)
        for j in range(k):
            yaw[j], sd_yaw[j] = _axial_mean_sd(draws[:, j, TH])
        sd = draws.std(axis=0) if draws.shape[0] > 1 else np.zeros(draws.shape[1:])
        m = draws.mean(axis=0)
        return cls(k=k, probability=float(probability), n_draws=draws.shape[0], mean=m[:, MX:MZ + 1],
                   yaw=yaw, a=m[:, A], b=m[:, B], weight=m[:, W], sd_mean=sd[:, MX:MZ + 1], sd_yaw=sd_yaw,
                   sd_a=sd[:, A], sd_b=sd[:, B], sd_weight=sd[:, W], t=m[:, T], sd_t=sd[:, T],
                   junk_weight=float(np.mean(junk)),
                   sd_junk_weight=float(np.std(junk)), draws=draws, family=family)


def _jump_mode_k(model):
    """The k of each mode of ``model``'s mode-jump library, or None without one."""
    if model.jmodes.shape[0] == 0:
        return None
    return tuple(int(v) for v in model.jmodes[:, JM_K])


@dataclass
class PlanePosterior:
    """Draws of the RJ plane sampler, chain by chain.

    Attributes
    ----------
    k, log_lik, log_post : ndarray of shape (C, S)
        Every sweep (burn-in included; ``burn`` says where it ends).
    hyp : ndarray of shape (C, S, 3)
        ``beta_a, beta_b, beta_t`` (``beta_t`` constant in the fixed-thickness family).
    info : ndarray of shape (C, S, 15)
        Split/merge, birth/death, merge-split and junk birth/death records per
        sweep (move id, accepted, log ratio).
    par : ndarray of shape (C, D, k_max + 1, 9)
        Kept draws (post-burn, thinned); row 0 the junk (weight only), rows
        beyond k NaN; columns as ``plane3d.par`` plus ``N_ALLOC`` (the points
        allocated to the row in that draw: 0 for an empty component).
    counts : ndarray of shape (C, len(MOVES), 2)
        Proposed and accepted counts per move (:data:`MOVES`).
    burn, thin : int
    chain_weights : ndarray of shape (C,) or None
        Weights of the chains in every posterior summary (p(k), the model
        set, presence probabilities); None: equal (the draws are pooled).
        :func:`samplers.rjmcmc.sample_planes` sets stacking weights when the
        chains disagree (:mod:`samplers.stacking`).
    chain_weighting : dict or None
        How the weights came about (method, the R-hat that triggered them, each
        chain's LOO elpd).
    jump_mode_k : tuple of int or None
        The k of each mode in the mode jump's library (``sample_planes(mode_jump=True)``,
        docs/rjmcmc_plane.md §15); None when the run had no library.
    """

    k: np.ndarray
    log_lik: np.ndarray
    log_post: np.ndarray
    hyp: np.ndarray
    info: np.ndarray
    par: np.ndarray
    counts: np.ndarray
    burn: int
    thin: int
    k_max: int
    n_points: int
    priors: object
    box: np.ndarray
    seed: object = 0
    seconds: float = 0.0
    chain_seconds: np.ndarray | None = None
    start_k: np.ndarray | None = None
    prior_only: bool = False
    chain_weights: np.ndarray | None = None
    chain_weighting: dict | None = None
    jump_mode_k: tuple | None = None
    family: str = "gaussian"
    _models: list | None = field(default=None, repr=False)
    _trace: object = field(default=None, repr=False)

    # ------------------------------------------------------------ building
    @classmethod
    def from_chains(cls, results, *, model, burn, thin, seed=0, seconds=0.0, prior_only=False):
        """Stack the per-chain dictionaries of :func:`plane3d.run_chain`."""
        st = lambda key: np.stack([r[key] for r in results])  # noqa: E731
        return cls(k=st("k"), log_lik=st("log_lik"), log_post=st("log_post"), hyp=st("hyp"), info=st("info"),
                   par=st("par"), counts=st("counts"), burn=int(burn), thin=int(thin), k_max=model.k_max,
                   n_points=int(np.asarray(model.xs).shape[0]) if not prior_only else 0, priors=model.priors,
                   box=model.box, seed=seed, seconds=float(seconds),
                   chain_seconds=np.array([r.get("seconds", np.nan) for r in results]),
                   start_k=np.array([r.get("start_k", -1) for r in results]), prior_only=prior_only,
                   jump_mode_k=_jump_mode_k(model))

    # ------------------------------------------------------------ shapes
    @property
    def chains(self) -> int:
        """Number of chains."""
        return int(self.k.shape[0])

    @property
    def sweeps(self) -> int:
        """Sweeps per chain, burn-in included."""
        return int(self.k.shape[1])

    def _post(self, x):
        return np.asarray(x)[:, self.burn:]

    @property
    def weights(self) -> np.ndarray:
        """Weight of each chain, ndarray of shape (C,), summing to 1."""
        if self.chain_weights is None:
            return np.full(self.chains, 1.0 / self.chains)
        w = np.asarray(self.chain_weights, dtype=float)
        return w / w.sum()

    def set_chain_weights(self, weights, info: dict | None = None) -> None:
        """Weight the chains (None: equal); clears the cached model set."""
        self.chain_weights = None if weights is None else np.asarray(weights, dtype=float)
        self.chain_weighting = info
        self._models = None

    def _cell_weights(self, n_per_chain: int) -> np.ndarray:
        """Weights of the (C, n) cells of a per-chain array: chain weight / n, shape (C, n)."""
        return np.repeat(self.weights[:, None] / max(n_per_chain, 1), n_per_chain, axis=1)

    @staticmethod
    def _weighted_counts(values, weights) -> dict[int, float]:
        v = np.asarray(values).ravel()
        w = np.asarray(weights, dtype=float).ravel()
        keys = np.unique(v)
        tot = w.sum()
        return {int(k): float(w[v == k].sum() / tot) for k in keys}

    @property
    def draw_index(self) -> np.ndarray:
        """Sweep index of each kept draw, ndarray of shape (D,)."""
        return self.burn + self.thin * np.arange(self.par.shape[1])

    @property
    def k_draws(self) -> np.ndarray:
        """k of each kept draw, ndarray of shape (C, D)."""
        return self.k[:, self.draw_index]

    @property
    def k_occupied_draws(self) -> np.ndarray:
        """Components holding at least one point in each kept draw, ndarray of shape (C, D).

        k in Richardson & Green's model counts empty components too (born
        from the prior, they hold no data and die again); the occupied count
        is the number of surfaces the data support in that draw.
        """
        return np.sum(np.nan_to_num(self.par[:, :, 1:, N_ALLOC], nan=0.0) > 0, axis=2)

    def k_occupied_posterior(self) -> dict[int, float]:
        """Posterior of the occupied-component count over the kept draws: ``{k: p}`` (chains weighted)."""
        kk = self.k_occupied_draws
        return self._weighted_counts(kk, self._cell_weights(kk.shape[1]))

    def component_draws(self, name: str) -> np.ndarray:
        """Padded draws of one component quantity.

        Parameters
        ----------
        name : {"mean", "yaw", "a", "b", "t", "weight"}

        Returns
        -------
        ndarray of shape (C, D, k_max) (``mean``: (C, D, k_max, 3)), NaN beyond k.
        """
        cols = {"yaw": TH, "a": A, "b": B, "t": T, "weight": W}
        if name == "mean":
            return self.par[:, :, 1:, MX:MZ + 1]
        return self.par[:, :, 1:, cols[name]]

    # ------------------------------------------------------------ k and diagnostics
    def k_posterior(self) -> dict[int, float]:
        """Posterior of k from every post-burn sweep of every chain: ``{k: p}`` (chains weighted)."""
        kk = self._post(self.k)
        return self._weighted_counts(kk, self._cell_weights(kk.shape[1]))

    @property
    def k_map(self) -> int:
        """Most probable k."""
        kp = self.k_posterior()
        return max(kp, key=kp.get)

    @property
    def rhat_k(self) -> float:
        """Rank-normalised split R-hat of k across chains."""
        return traces.rhat(self._post(self.k).astype(float))

    @property
    def ess_k(self) -> float:
        """Bulk ESS of k."""
        return traces.ess(self._post(self.k).astype(float))

    @property
    def rhat_log_lik(self) -> float:
        """R-hat of the log likelihood."""
        return traces.rhat(self._post(self.log_lik))

    @property
    def ess_log_lik(self) -> float:
        """Bulk ESS of the log likelihood."""
        return traces.ess(self._post(self.log_lik))

    @property
    def rhat_k_occupied(self) -> float:
        """R-hat of the occupied-component count across chains (kept draws)."""
        return traces.rhat(self.k_occupied_draws.astype(float))

    @property
    def ess_k_occupied(self) -> float:
        """Bulk ESS of the occupied-component count (kept draws)."""
        return traces.ess(self.k_occupied_draws.astype(float))

    def acceptance(self) -> dict[str, float]:
        """Acceptance rate of every move over all chains and sweeps: ``{move: rate}``."""
        c = self.counts.sum(axis=0)
        return {m: (float(c[i, 1]) / c[i, 0] if c[i, 0] else float("nan")) for i, m in enumerate(MOVES)}

    def diagnostics(self) -> dict:
        """R-hat / ESS of k and of the log likelihood, acceptance rates, timing.

        ``rhat_k`` / ``ess_k`` are those of the *occupied* count (the k of the
        model set and of RESULT.json); ``rhat_k_sampled`` / ``ess_k_sampled``
        and ``k_sampled_posterior`` those of R&G's k, which counts empty
        components too (:attr:`rhat_k`, :meth:`k_posterior`).
        """
        kd = self.k_occupied_draws
        modes = [int(np.bincount(kd[c]).argmax()) if kd.shape[1] else None for c in range(kd.shape[0])]
        return {"rhat_k": self.rhat_k_occupied, "ess_k": self.ess_k_occupied,
                # R-hat is undefined (null in JSON) when every chain holds one k: these say whether they agree
                "k_chain_modes": modes, "k_chains_agree": len(set(modes)) <= 1,
                # the k each chain started from: agreement says more where these differ
                "chain_start_k": None if self.start_k is None else [int(v) for v in self.start_k],
                "rhat_k_sampled": self.rhat_k, "ess_k_sampled": self.ess_k,
                "k_sampled_posterior": {str(k): p for k, p in self.k_posterior().items()},
                "rhat_log_lik": self.rhat_log_lik,
                "ess_log_lik": self.ess_log_lik, "acceptance": self.acceptance(),
                "chains": self.chains,
                "chain_weights": self.weights.tolist(),
                "chain_weighting": self.chain_weighting or {"method": "equal (draws pooled)"},
                "sweeps": self.sweeps, "burn": self.burn, "thin": self.thin, "seconds": self.seconds,
                **({} if self.jump_mode_k is None else {"jump_mode_k": list(self.jump_mode_k)})}

    # ------------------------------------------------------------ ArviZ
    @property
    def trace(self):
        """ArviZ data (via :mod:`bayesdock.traces`) of the kept draws.

        ``posterior``: ``k``, ``k_occupied``, ``junk_weight``, ``beta_a``, ``beta_b``, ``beta_t``,
        ``yaw_sorted`` (C, D, k_max; NaN-padded), ``n_large`` (components with
        ``a > LARGE_A``), ``total_object_weight``.  ``sample_stats``:
        ``k``, ``log_posterior`` (= ``lp``), ``acceptance``
        (mean of the sweep's split/merge, birth/death, merge-split and junk
        birth/death accept flags) and each flag.  ``log_likelihood`` (ArviZ's group): ``scan``, each
        draw's log likelihood of the whole scan (one observation).
        """
        if self._trace is None:
            di = self.draw_index
            yaw = np.sort(self.component_draws("yaw"), axis=2)  # NaN sort last
            a = self.component_draws("a")
            post = {
                "k": self.k_draws,
                "k_occupied": self.k_occupied_draws,
                "junk_weight": self.par[:, :, 0, W],
                "beta_a": self.hyp[:, di, 0],
                "beta_b": self.hyp[:, di, 1],
                "beta_t": self.hyp[:, di, 2],
                "yaw_sorted": yaw,
                "n_large": np.sum(np.nan_to_num(a, nan=0.0) > LARGE_A, axis=2),
                "total_object_weight": np.nansum(self.component_draws("weight"), axis=2),
            }
            sm = self.info[:, di, Info.SM_ACCEPT]
            bd = self.info[:, di, Info.BD_ACCEPT]
            ms = self.info[:, di, Info.MS_ACCEPT]
            # records of older runs may be shorter (saved before the later moves existed)
            jk = self.info[:, di, Info.JUNK_ACCEPT] if self.info.shape[2] > Info.JUNK_ACCEPT else np.zeros_like(sm)
            # the opt-in moves, the collapsed split/merge (i) and the mode jump (k), record
            # move -1 when they are off (the default): the mean acceptance leaves them out then
            rates, opt = [sm, bd, ms, jk], []
            optional = ((Info.COLLAPSED_MOVE, Info.COLLAPSED_ACCEPT), (Info.JUMP_MOVE, Info.JUMP_ACCEPT))
            for move_col, accept_col in optional:
                ran = self.info.shape[2] > accept_col and bool(np.any(self.info[:, di, move_col] >= 0))
                opt.append(self.info[:, di, accept_col] if ran else np.zeros_like(sm))
                rates += [opt[-1]] if ran else []
            cs, mj = opt
            stats = {"k": self.k_draws, "log_posterior": self.log_post[:, di], "lp": self.log_post[:, di],
                     "acceptance": sum(rates) / len(rates), "accept_split_merge": sm,
                     "accept_birth_death": bd, "accept_merge_split": ms, "accept_junk_birth_death": jk,
                     "accept_collapsed_split_merge": cs, "accept_mode_jump": mj}
            # each draw's log likelihood of the whole scan: ArviZ's log_likelihood group, one observation
            self._trace = traces.from_chains(post, stats, attrs={
                "sampler": "bayesdock.rjmcmc.plane3d", "burn": self.burn, "thin": self.thin,
                "n_points": self.n_points, "prior_only": int(self.prior_only)},
                log_likelihood={"scan": self.log_lik[:, di]})
        return self._trace

    def to_netcdf(self, path) -> None:
        """Write :attr:`trace` to NetCDF."""
        traces.to_netcdf(self.trace, path)

    # ------------------------------------------------------------ model set
    def model_set(self, *, max_per_k: int = 4, min_probability: float = 0.0,
                  max_draws: int = 8000) -> list[PosteriorModel]:
        """The distinct models of the posterior, most probable first.

        Models are made of each draw's *occupied* components (those holding
        at least one point; empty components, which R&G's k also counts, are
        dropped), so a model's ``k`` is the occupied count
        (:meth:`k_occupied_posterior`).  Conditional on that k, the
        highest-posterior draw is the first reference;
        draws whose Hungarian-matched components all lie within
        ``MATCH_THRESHOLD`` of it form its model; the best remaining draw is
        the next reference, up to ``max_per_k`` models per k.  Draws left over
        (matching no reference) add their probability to the model they match
        best; a model's components are summarised from its members only.

        At most ``max_draws`` kept draws are used (evenly thinned), so the
        cost stays bounded for long runs.

        Returns
        -------
        list of PosteriorModel
            Probabilities sum to 1 over the whole list (before ``min_probability``).
        """
        if self._models is None:
            self._models = self._build_models(max_per_k, max_draws)
        return [m for m in self._models if m.probability >= min_probability]

    def _build_models(self, max_per_k, max_draws):
        par = self.par.reshape(-1, self.par.shape[2], self.par.shape[3])
        lp = self.log_post[:, self.draw_index].ravel()
        dw = self._cell_weights(self.par.shape[1]).ravel()
        if par.shape[0] > max_draws:
            sel = np.linspace(0, par.shape[0] - 1, max_draws).astype(int)
            par, lp, dw = par[sel], lp[sel], dw[sel]
        keep = dw > 1e-9 * dw.max()  # chains stacked out of the mixture carry no model
        par, lp, dw = par[keep], lp[keep], dw[keep]
        total = dw.sum()
        # each draw's occupied components (empty ones carry no information about the scene)
        occ = np.nan_to_num(par[:, 1:, N_ALLOC], nan=0.0) > 0
        kd = occ.sum(axis=1)
        models = []
        for k in np.unique(kd):
            idx = np.flatnonzero(kd == k)
            junk = par[idx, 0, W]
            if k == 0:
                models.append(PosteriorModel.from_draws(np.zeros((idx.size, 0, par.shape[2])), junk,
                                                        float(dw[idx].sum() / total), family=self.family))
                continue
            comps = np.stack([par[d, 1:][occ[d]] for d in idx])
            free = np.ones(len(idx), dtype=bool)
            member = np.zeros(len(idx), dtype=bool)  # within MATCH_THRESHOLD of its group's reference
            n_groups = 0
            best_cost = np.full(len(idx), np.inf)
            best_group = np.full(len(idx), -1)
            perms = np.zeros((len(idx), k), dtype=int)
            while free.any() and n_groups < max_per_k:
                r = np.flatnonzero(free)[np.argmax(lp[idx][free])]
                ref = comps[r]
                g = n_groups
                for t in np.flatnonzero(free):  # a draw, once a member, stays in its group
                    perm, cost = relabel(comps[t], ref)
                    c = float(np.max(cost))
                    if c < best_cost[t]:
                        best_cost[t] = c
                        best_group[t] = g
                        perms[t] = perm
                    if c < MATCH_THRESHOLD:
                        member[t] = True
                        free[t] = False
                free[r] = False
                n_groups += 1
            for g in range(n_groups):
                # the draws left over (matching no reference) add their mass to the model they match
                # best, but not their components: averaging a draw whose components are far from the
                # reference's blurs the model (a box face matched to a wall piece, averaged in between)
                sel = np.flatnonzero(best_group == g)
                mem = sel[member[sel]]
                if mem.size == 0:
                    continue
                draws = np.stack([comps[t][perms[t]] for t in mem])
                models.append(PosteriorModel.from_draws(draws, junk[mem], float(dw[idx[sel]].sum() / total),
                                                        family=self.family))
        models.sort(key=lambda m: -m.probability)
        return models

    def presence_probability(self, components) -> np.ndarray:
        """Posterior probability that each given component is present (any k).

        A component counts as present in a draw when some component of that
        draw lies within ``MATCH_THRESHOLD`` of it (:func:`component_distance`,
        scaled by the given component's sizes).

        Parameters
        ----------
        components : ndarray of shape (m, >= 6) or PosteriorModel
            Rows ``(mx, my, mz, theta, a, b, ...)``.

        Returns
        -------
        ndarray of shape (m,)
        """
        if isinstance(components, PosteriorModel):
            m = components
            components = m.rows()
        ref = np.asarray(components, dtype=float)
        par = self.par.reshape(-1, self.par.shape[2], self.par.shape[3])[:, 1:, :]
        flat = par.reshape(-1, par.shape[2])
        D = component_distance(np.nan_to_num(flat, nan=1e6), ref).reshape(par.shape[0], par.shape[1], -1)
        D[np.isnan(par[:, :, 0]) | ~(np.nan_to_num(par[:, :, N_ALLOC], nan=0.0) > 0)] = np.inf
        dw = self._cell_weights(self.par.shape[1]).ravel()
        # a weighted share: the dot product and the sum round apart, so clip to [0, 1]
        return np.clip((dw @ (np.min(D, axis=1) < MATCH_THRESHOLD)) / dw.sum(), 0.0, 1.0)

    def best_model(self) -> PosteriorModel:
        """The most probable model of :meth:`model_set`."""
        return self.model_set()[0]

    # ------------------------------------------------------------ printing
    def summary(self) -> str:
        """A printable table: p(k), diagnostics, acceptance and the best model's components."""
        lines = []
        kp = self.k_posterior()
        lines.append(f"RJMCMC plane mixture: {self.chains} chains x {self.sweeps} sweeps "
                     f"(burn {self.burn}, thin {self.thin}), N = {self.n_points}, {self.seconds:.1f} s")
        lines.append("p(k): " + "  ".join(f"{k}:{p:.3f}" for k, p in sorted(kp.items()))
                     + "   (k counts empty components)")
        lines.append("p(occupied k): "
                     + "  ".join(f"{k}:{p:.3f}" for k, p in sorted(self.k_occupied_posterior().items()))
                     + f"   R-hat = {self.rhat_k_occupied:.3f}  ESS = {self.ess_k_occupied:.0f}")
        lines.append(f"R-hat(k) = {self.rhat_k:.3f}  ESS(k) = {self.ess_k:.0f}  "
                     f"R-hat(loglik) = {self.rhat_log_lik:.3f}  ESS(loglik) = {self.ess_log_lik:.0f}")
        if self.chain_weighting:
            lines.append("chains weighted by stacking (" + str(self.chain_weighting.get("why", "")) + "): "
                         + "  ".join(f"{w:.3f}" for w in self.weights))
            bad, thr = self.chain_weighting.get("pareto_k_bad"), self.chain_weighting.get("pareto_k_threshold")
            if bad and thr is not None:
                lines.append(f"  LOO points with Pareto k-hat > {thr:.2f} (estimate unreliable), per chain: "
                             + "  ".join(str(b) for b in bad))
        acc = self.acceptance()
        lines.append("acceptance: " + "  ".join(f"{m} {acc[m]:.3f}" for m in
                                                ("mean", "beta_a", "beta_b", "beta_t", "split", "merge", "birth",
                                                 "death", "junk_birth", "junk_death", "merge_split") if m in acc))
        ms = self.model_set()
        lines.append(f"models: {len(ms)}; most probable: " + ", ".join(
            f"k={m.k} p={m.probability:.3f}" for m in ms[:5]))
        if ms:
            m = ms[0]
            lines.append(f"best model (k = {m.k}, p = {m.probability:.3f}, junk weight {m.junk_weight:.3f}):")
            lines.append(f"{'#':>3} {'x':>7} {'y':>7} {'z':>7} {'yaw deg':>8} {'sd':>5} {'sqrt a':>7} "
                         f"{'sqrt b':>7} {'sqrt t':>7} {'weight':>7}")
            for i, c in enumerate(m.components()):
                lines.append(f"{i:>3} {c['mean'][0]:7.3f} {c['mean'][1]:7.3f} {c['mean'][2]:7.3f} "
                             f"{math.degrees(c['yaw']):8.1f} {math.degrees(c['sd']['yaw']):5.1f} "
                             f"{math.sqrt(c['a']):7.3f} {math.sqrt(c['b']):7.3f} {math.sqrt(c['t']):7.3f} "
                             f"{c['weight']:7.3f}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


@dataclass
class PatchPosterior(PlanePosterior):
    """Draws of the patch sampler (:func:`samplers.rjmcmc.sample_patches`), chain by chain.

    As :class:`PlanePosterior` (its ``par`` columns hold each patch as the posterior summaries
    read it: centre, yaw, the uniform-equivalent ``a = L^2/12`` and ``b = H^2/12``, weight, t and
    the allocation count), plus the raw rows and scan-wide values of the kept draws.

    Attributes
    ----------
    stats : ndarray of shape (C, S, NSTAT)
        Per-sweep statistics (``samplers.families.patch.layout.SWEEP_STATS``).
    rows : ndarray of shape (C, D, k_max, NCOL)
        Kept draws' component rows (``samplers.families.patch.layout.Col``), NaN beyond k.
    globs : ndarray of shape (C, D, NGLOB)
        Kept draws' junk weight, detection falloff and beta_t.
    sensor : dict or None
        The sensor the model used (``bayesdock.sensor.Sensor.to_dict``).
    """

    stats: np.ndarray | None = None
    rows: np.ndarray | None = None
    globs: np.ndarray | None = None
    sensor: dict | None = None

    @classmethod
    def from_chains(cls, results, *, model, burn, thin, seed=0, seconds=0.0, prior_only=False):
        """Stack the per-chain dictionaries of :func:`samplers.families.patch.model.run_chain`."""
        st = lambda key: np.stack([r[key] for r in results])  # noqa: E731
        stats = st("stats")
        hyp = stats[:, :, [Stat.KAPPA, Stat.BETA_T, Stat.W0]]
        return cls(k=st("k"), log_lik=st("log_lik"), log_post=st("log_post"), hyp=hyp, info=stats, par=st("par"),
                   counts=st("counts"), burn=int(burn), thin=int(thin), k_max=model.k_max,
                   n_points=0 if prior_only else model.n, priors=model.priors, box=model.box, seed=seed,
                   seconds=float(seconds), chain_seconds=np.array([r.get("seconds", np.nan) for r in results]),
                   start_k=np.array([r.get("start_k", -1) for r in results]), prior_only=prior_only,
                   family="patch", stats=stats, rows=st("rows"), globs=st("glob"),
                   sensor=model.problem.sensor.to_dict(),
                   # the k of each mode of the mode jump's library (docs/patch_model.md §9), None where it is off
                   jump_mode_k=tuple(int(v) for v in model.jump.k) if model.jump.k.shape[0] else None)

    def acceptance(self) -> dict[str, float]:
        """Acceptance rate of every move of the patch sampler: ``{move: rate}``."""
        c = self.counts.sum(axis=0)
        return {m: (float(c[i, 1]) / c[i, 0] if c[i, 0] else float("nan")) for i, m in enumerate(PATCH_MOVES)}

    def diagnostics(self) -> dict:
        """As :meth:`PlanePosterior.diagnostics`, with the family, the sensor's measure and kappa."""
        d = super().diagnostics()
        d["family"] = "patch"
        if self.sensor is not None:
            d["measure"] = self.sensor.get("measure")
        di = self.draw_index
        if di.size:
            kap = self.hyp[:, di, 0]
            d["kappa"] = {"mean": float(np.mean(kap)), "sd": float(np.std(kap))}
        return d

    @property
    def trace(self):
        """ArviZ data of the kept draws: k, the occupied k, junk weight, kappa, beta_t, sorted yaws, n_large;
        ``sample_stats``: k, log posterior, and the split/merge and birth/death accept flags; ``log_likelihood``
        (ArviZ's group): ``scan``, each draw's log likelihood of the whole scan."""
        if self._trace is None:
            di = self.draw_index
            yaw = np.sort(self.component_draws("yaw"), axis=2)
            a = self.component_draws("a")
            post = {"k": self.k_draws, "k_occupied": self.k_occupied_draws, "junk_weight": self.par[:, :, 0, W],
                    "kappa": self.hyp[:, di, 0], "beta_t": self.hyp[:, di, 1], "yaw_sorted": yaw,
                    "n_large": np.sum(np.nan_to_num(a, nan=0.0) > LARGE_A, axis=2),
                    "total_object_weight": np.nansum(self.component_draws("weight"), axis=2)}
            sm = self.stats[:, di, Stat.SM_ACCEPT]
            bd = self.stats[:, di, Stat.BD_ACCEPT]
            stats = {"k": self.k_draws, "log_posterior": self.log_post[:, di], "lp": self.log_post[:, di],
                     "acceptance": 0.5 * (sm + bd), "accept_split_merge": sm, "accept_birth_death": bd}
            self._trace = traces.from_chains(post, stats, attrs={
                "sampler": "bayesdock.rjmcmc.patch", "burn": self.burn, "thin": self.thin,
                "n_points": self.n_points, "prior_only": int(self.prior_only)},
                log_likelihood={"scan": self.log_lik[:, di]})
        return self._trace

    def summary(self) -> str:
        """A printable table: p(k), diagnostics, acceptance and the best model's patches."""
        lines = []
        lines.append(f"RJMCMC patch mixture: {self.chains} chains x {self.sweeps} sweeps (burn {self.burn}, thin "
                     f"{self.thin}), N = {self.n_points}, {self.seconds:.1f} s")
        lines.append("p(occupied k): "
                     + "  ".join(f"{k}:{p:.3f}" for k, p in sorted(self.k_occupied_posterior().items()))
                     + f"   R-hat = {self.rhat_k_occupied:.3f}  ESS = {self.ess_k_occupied:.0f}")
        lines.append(f"R-hat(loglik) = {self.rhat_log_lik:.3f}  ESS(loglik) = {self.ess_log_lik:.0f}")
        acc = self.acceptance()
        lines.append("acceptance: " + "  ".join(f"{m} {v:.3f}" for m, v in acc.items() if v == v))
        ms = self.model_set()
        lines.append(f"models: {len(ms)}; most probable: "
                     + ", ".join(f"k={m.k} p={m.probability:.3f}" for m in ms[:5]))
        if ms:
            m = ms[0]
            lines.append(f"best model (k = {m.k}, p = {m.probability:.3f}, junk weight {m.junk_weight:.3f}):")
            lines.append(f"{'#':>3} {'x':>7} {'y':>7} {'z':>7} {'yaw deg':>8} {'length':>7} {'height':>7} "
                         f"{'sqrt t':>7} {'weight':>7}")
            for i, c in enumerate(m.components()):
                lines.append(f"{i:>3} {c['mean'][0]:7.3f} {c['mean'][1]:7.3f} {c['mean'][2]:7.3f} "
                             f"{math.degrees(c['yaw']):8.1f} {math.sqrt(12 * c['a']):7.3f} "
                             f"{math.sqrt(12 * c['b']):7.3f} "
                             f"{math.sqrt(c['t']):7.3f} {c['weight']:7.3f}")
        return "\n".join(lines)


__all__ += ["PatchPosterior"]
