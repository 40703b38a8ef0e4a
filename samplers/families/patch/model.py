"""The patch sampler's Python face: the model of one scan, a chain's state, running a chain.

:func:`make_model` bundles what a chain needs and never changes (points in sensor coordinates,
the sensor grid, the kernel prior, the proposal scales, the birth library);
:class:`ChainState` is what changes (a frozen copy is handed out after every block, so a
checkpoint holds it whole); :func:`run_chain` runs the compiled sweeps of
:mod:`samplers.families.patch.sweep` in blocks.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from samplers.families.patch import sweep as S
from samplers.families.patch.layout import (
    MOVES,
    NCOL,
    NGEO,
    NGLOB,
    NJCOL,
    NSTAT,
    Col,
    Glob,
    Jump,
    Library,
    Move,
    Proposal,
    Scratch,
    Stat,
    State,
    Tune,
)
from samplers.families.patch.moves.jump import JUMP_KMAX
from samplers.families.patch.select import PatchProblem, make_problem

__all__ = ["PatchModel", "ChainState", "make_model", "state_from_fit", "run_chain", "default_tune",
           "pointwise_log_lik", "FAMILY"]

FAMILY = "patch"


#: the probability of a birth from the junk where it is switched on (``sample_patches(junk_birth=True)``;
#: off by default: ``docs/patch_model.md`` §9 says why)
JUNK_BIRTH_P = 0.5


def default_tune() -> Tune:
    """Proposal scales that accept about 20-50 % on the benchmark scenes (``docs/patch_model.md`` §6)."""
    return Tune(s_d=0.01, s_n=1.0, s_th=1.0, s_th_max=0.05, s_edge=0.7, s_edge_wide=12.0, p_edge_wide=0.2, s_kappa=0.15,
                sm_th=0.02, sm_th_wide=0.5, sm_p_wide=0.2, sm_n=0.01, sm_z=0.02, sm_h=0.05, sm_lt=0.1,
                sm_gap=0.03, sm_p_gap_wide=0.2, sm_conc=30.0, p_vertical=0.4, p_nested=0.4, mg_th=0.15, mg_off=0.1,
                mg_gap=0.3, p_lib=0.7,
                p_junk=0.0, bj_pos=0.02, bj_th=0.2, bj_log=0.5, bj_lt=0.5, bj_n=3.0, p_sm=1.0, p_bd=1.0)


@dataclass
class PatchModel:
    """Everything a chain needs that does not change (one scan, its sensor, the prior, the proposals)."""

    problem: PatchProblem
    tune: Tune
    library: Library
    prior_only: bool = False
    #: the mode jump's proposal (``moves/jump.py``; :func:`samplers.families.patch.modes.jump_library`); off by default
    jump: Jump = dataclasses.field(default_factory=lambda: no_jump())

    @property
    def k_max(self) -> int:
        """Most components."""
        return int(self.problem.priors.k_max)

    @property
    def n(self) -> int:
        """Number of points."""
        return int(self.problem.points.shape[0])

    @property
    def priors(self):
        """The :class:`bayesdock.priors.PatchPriors`."""
        return self.problem.priors

    @property
    def box(self) -> np.ndarray:
        """The centres' region, (2, 3)."""
        return self.problem.box

    @property
    def xs(self) -> np.ndarray:
        """The points' x (the posterior reads the point count from it)."""
        return self.problem.points[:, 0]

    def proposal(self) -> Proposal:
        """The proposals' constants as the kernels take them."""
        return Proposal(self.tune, self.library, self.jump)

    def digest_fields(self) -> dict:
        """What identifies the model for a checkpoint."""
        p = self.problem
        d = {"points": p.points, "grid": np.array([v for v in p.grid if np.isscalar(v)], float),
             "chan": p.grid.chan, "prior": np.array([v for v in p.prior if np.isscalar(v)], float),
             "box": p.box, "tune": np.array(list(self.tune), float), "library": self.library.rows,
             "prior_only": np.array([self.prior_only])}
        if self.jump.k.shape[0]:  # (without the jump, a checkpoint's digest is the one it had before the jump existed)
            d["jump"] = self.jump.rows
            d["jump_modes"] = np.concatenate([self.jump.off, self.jump.k, self.jump.alpha0, [self.jump.tries]])
        return d


@dataclass
class ChainState:
    """A chain's state after some sweeps (the arrays of :class:`~samplers.families.patch.layout.State`)."""

    comp: np.ndarray
    glob: np.ndarray
    k: np.ndarray
    geo: np.ndarray
    norm: np.ndarray
    dens: np.ndarray
    tot: np.ndarray
    nalloc: np.ndarray
    F: np.ndarray
    P: np.ndarray
    T: np.ndarray

    def copy(self) -> "ChainState":
        """A deep copy."""
        return ChainState(**{f.name: getattr(self, f.name).copy() for f in dataclasses.fields(self)})

    def kernel(self) -> State:
        """The kernels' view (shares the arrays)."""
        return State(comp=self.comp, glob=self.glob, k=self.k, geo=self.geo, norm=self.norm, dens=self.dens,
                     tot=self.tot, nalloc=self.nalloc, F=self.F, P=self.P, T=self.T)

    @property
    def n_components(self) -> int:
        """k."""
        return int(self.k[0])


def make_scratch(n: int, k_max: int) -> Scratch:
    """A chain's proposal workspace."""
    return Scratch(comp=np.zeros((k_max, NCOL)), glob=np.zeros(NGLOB), geo=np.zeros((k_max, NGEO)),
                   norm=np.zeros(k_max), dens=np.zeros((n, k_max + 1)), tot=np.zeros(n),
                   idx=np.zeros(k_max, np.int64), rho=np.zeros(k_max), hp=np.zeros(k_max), v=np.zeros(k_max),
                   lbuf=np.zeros(k_max), cols=np.zeros(k_max + 1, np.bool_), aff=np.zeros(k_max, np.bool_),
                   row=np.zeros(NCOL), row2=np.zeros(NCOL), alloc=np.zeros(n, np.int64), F=np.zeros(k_max),
                   P=np.zeros((k_max, k_max)), T=np.zeros((k_max, k_max, k_max)), perm_g=np.zeros((k_max, k_max)),
                   perm_f=np.zeros(1 << min(k_max, JUMP_KMAX)))


def no_jump() -> Jump:
    """The mode jump switched off (no modes)."""
    return Jump(rows=np.zeros((0, NJCOL)), off=np.zeros(0, np.int64), k=np.zeros(0, np.int64), alpha0=np.zeros(0),
                const=np.zeros(0), tries=0)


def library_from_fits(fits, k_max: int) -> Library:
    """The birth library: every component of the given patch EM fits (at most 4 k_max rows)."""
    rows = [np.asarray(f.comp) for f in fits if f is not None and f.k > 0]
    arr = np.concatenate(rows) if rows else np.zeros((0, NCOL))
    arr = arr[: 4 * k_max]
    return Library(rows=np.ascontiguousarray(arr, dtype=np.float64), s_pos=0.05, s_th=0.05, s_log=0.1, s_cz=0.03,
                   s_lt=0.3)


def make_model(points, sensor=None, priors=None, *, box=None, prior_only: bool = False, fits=(), tune=None,
               problem: PatchProblem | None = None) -> PatchModel:
    """The patch sampler's model of one scan.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
    sensor : bayesdock.sensor.Sensor, optional
    priors : bayesdock.priors.PatchPriors, optional
    box : ndarray of shape (2, 3), optional
    prior_only : bool
        Switch the likelihood off (the chains then sample the prior: a check).
    fits : iterable of PatchFit
        EM fits whose components make the birth library.
    problem : PatchProblem, optional
        The scan already prepared (then points, sensor, priors and box are taken from it).
    """
    prob = problem if problem is not None else make_problem(points, sensor, priors, box=box,
                                                             likelihood=not prior_only)
    if prior_only and prob.prior.likelihood == 1:
        prob = dataclasses.replace(prob, prior=prob.prior._replace(likelihood=0))
    return PatchModel(problem=prob, tune=tune or default_tune(), library=library_from_fits(fits, prob.priors.k_max),
                      prior_only=prior_only)


def _empty_state(n: int, k_max: int) -> ChainState:
    return ChainState(comp=np.full((k_max, NCOL), np.nan), glob=np.zeros(NGLOB), k=np.zeros(1, np.int64),
                      geo=np.zeros((k_max, NGEO)), norm=np.zeros(k_max), dens=np.zeros((n, k_max + 1)),
                      tot=np.zeros(n), nalloc=np.zeros(k_max + 1), F=np.zeros(k_max), P=np.zeros((k_max, k_max)),
                      T=np.zeros((k_max, k_max, k_max)))


def state_from_fit(model: PatchModel, comp, glob) -> ChainState:
    """A chain's start from patch rows ``comp`` (k, NCOL) and scan-wide values ``glob`` (caches filled)."""
    comp = np.asarray(comp, dtype=np.float64)
    k = comp.shape[0]
    if not 1 <= k <= model.k_max:
        raise ValueError(f"a start needs 1..{model.k_max} components, got {k}")
    s = _empty_state(model.n, model.k_max)
    s.comp[:k] = comp
    s.glob[:] = glob
    s.k[0] = k
    w = np.concatenate([[s.glob[Glob.W0]], s.comp[:k, Col.W]])
    w = np.maximum(w, 1e-6)
    w /= w.sum()
    s.glob[Glob.W0] = w[0]
    s.comp[:k, Col.W] = w[1:]
    s.nalloc[: k + 1] = w * model.n
    sc = make_scratch(model.n, model.k_max)
    S.refresh_state(model.problem.kernel(), s.kernel(), sc)
    return s


def run_chain(rng, model: PatchModel, state: ChainState, sweeps: int, *, burn: int = 0, thin: int = 1,
              report=None, block: int = 200, it0: int = 0) -> dict:
    """Run one chain from ``state`` (not changed) for ``sweeps`` sweeps, in compiled blocks.

    Parameters
    ----------
    rng : numpy.random.Generator
    burn, thin : int
        Draws are kept from sweep ``burn`` on (counted from this call's first sweep), every ``thin``-th.
    report : callable, optional
        ``report(n)`` after each block of ``n`` sweeps.
    it0 : int
        The index of this call's first sweep in the whole run (fixes the refresh schedule).

    Returns
    -------
    dict
        ``k``, ``log_lik``, ``log_post`` (S,), ``stats`` (S, NSTAT), ``par`` (D, k_max + 1, 9) the
        posterior's rows (junk first), ``rows`` (D, k_max, NCOL) the raw rows, ``glob`` (D, NGLOB),
        ``counts`` (len(MOVES), 2), ``state`` the final ChainState.
    """
    s = state.copy()
    st = s.kernel()
    p = model.problem
    km = model.k_max
    nd = max(0, -(-(sweeps - burn) // thin)) if sweeps > burn else 0
    stats = np.zeros((sweeps, NSTAT))
    par = np.full((nd, km + 1, S.NPAR_OUT), np.nan)
    rows = np.full((nd, km, NCOL), np.nan)
    globs = np.full((nd, NGLOB), np.nan)
    counts = np.zeros((len(MOVES), 2), dtype=np.int64)
    sc = make_scratch(model.n, km)
    it = 0
    d = 0
    while it < sweeps:
        nb = min(block, sweeps - it)
        got = S.run_block(rng, p.kernel(), model.proposal(), st, sc, (it0 + it, nb, it0 + burn, thin),
                          (stats[it:it + nb], par[d:], rows[d:], globs[d:]), counts)
        d += got
        it += nb
        if report is not None:
            report(nb)
    return {"k": stats[:, Stat.K].astype(np.int64), "log_lik": stats[:, Stat.LOGLIK].copy(),
            "log_post": stats[:, Stat.LOGPOST].copy(), "stats": stats, "par": par[:d], "rows": rows[:d],
            "glob": globs[:d], "counts": counts, "state": s}


def pointwise_log_lik(model: PatchModel, rows, globs) -> np.ndarray:
    """Per-point log likelihood of each draw (stacking's LOO), ndarray of shape (D, N)."""
    p = model.problem
    km = model.k_max
    out = np.zeros((rows.shape[0], model.n))
    s = _empty_state(model.n, km)
    sc = make_scratch(model.n, km)
    for d in range(rows.shape[0]):
        k = int(np.sum(np.isfinite(rows[d, :, 0])))
        s.comp[:] = np.nan
        s.comp[:k] = rows[d, :k]
        s.glob[:] = globs[d]
        s.k[0] = k
        S.refresh_state(p.kernel(), s.kernel(), sc)
        out[d, p.order] = np.log(s.tot)
    return out


__all__ += ["make_scratch", "library_from_fits", "no_jump", "Move", "Stat"]
_ = math
