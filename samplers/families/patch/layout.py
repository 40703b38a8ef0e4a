"""Names of everything the patch family's kernels pass around: the only place an index is written.

A component is one row of ``State.comp`` with the columns :class:`Col`; the scan-wide
quantities are the entries :class:`Glob` of ``State.glob``; :class:`Geo` names the columns of
the derived geometry that the density computes from a row.  Kernels take a few named tuples
(:class:`Points`, :class:`Grid`, :class:`Prior`, :class:`Tune`, :class:`State`) instead of their
fields one by one.  Every move's statistics are declared once here (:data:`MOVES`,
:data:`SWEEP_STATS`) and read by name downstream.

The parameterisation (``docs/patch_model.md`` §1): a component is a vertical rectangle with yaw
``TH`` (its in-plane horizontal direction ``d = (cos TH, sin TH, 0)``, normal
``n = (-sin TH, cos TH, 0)``), centre ``(CX, CY, CZ)``, length ``LEN`` along ``d``, height
``HGT`` along z, and ``LT`` = log t, t the variance of the range residual along the beam.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

__all__ = ["Col", "Glob", "Geo", "NCOL", "NGLOB", "NGEO", "Points", "Grid", "Prior", "Tune", "State", "Scratch",
           "Library", "JumpCol", "NJCOL", "Jump", "Problem", "Proposal",
           "MOVES", "Move", "SWEEP_STATS", "Stat", "NSTAT"]


class Col(IntEnum):
    """Columns of a component row."""

    W = 0  # weight
    TH = 1  # yaw in [0, pi) (an axis)
    CX = 2  # centre x (m)
    CY = 3  # centre y (m)
    CZ = 4  # centre height (m)
    LEN = 5  # length along the plane (m)
    HGT = 6  # height (m)
    LT = 7  # log of t, the range residual's variance (m^2)


NCOL = len(Col)


class Glob(IntEnum):
    """Scan-wide entries of ``State.glob``."""

    W0 = 0  # the junk's weight
    KAPPA = 1  # detection falloff q(i) = cos(i)^KAPPA (up to the cut-off)
    BETA_T = 2  # scale of the inverse-gamma prior on t (a hyperparameter)
    LOGLIK = 3  # cache: log likelihood of the state
    LOGPRIOR = 4  # cache: log prior of the state


NGLOB = len(Glob)


class Geo(IntEnum):
    """Columns of the geometry derived from a component row (``density.geometry``)."""

    CT = 0  # cos(yaw)
    ST = 1  # sin(yaw)
    C = 2  # plane offset: centre . n (m); the plane is {x : x . n = C}
    BETA = 3  # bearing of the centre (rad)
    LO = 4  # bearing of the first end, relative to BETA (rad, < 0)
    HI = 5  # bearing of the second end, relative to BETA (rad, > 0)
    ZLO = 6  # bottom edge (m)
    ZHI = 7  # top edge (m)
    T = 8  # t (m^2)
    LOGW = 9  # log weight
    VALID = 10  # 1 where the patch faces the sensor (|C| >= Grid.c_min), else 0


NGEO = len(Geo)


class Points(NamedTuple):
    """The returns in sensor coordinates, sorted by azimuth (arrays of shape (N,))."""

    phi: np.ndarray  # azimuth in (-pi, pi], ascending
    eps: np.ndarray  # elevation
    r: np.ndarray  # range
    ceps: np.ndarray  # cos(elevation)


class Grid(NamedTuple):
    """The sensor as the density sees it (``density.make_grid``; angles in rad)."""

    lattice: int  # 1: the elevation measure is a sum over ``chan``; 0: an integral
    chan: np.ndarray  # channel elevations (lattice), shape (C,); empty otherwise
    chan_w: float  # measure of one channel (its elevation step), so both measures are in rad
    w_phi: float  # softness of the azimuth edges (half an azimuth step)
    w_eps: float  # softness of the elevation edges (half a channel step)
    dphi: float  # quadrature step in azimuth (w_phi / 1.5)
    deps: float  # quadrature step in elevation (continuous measure, occluded columns)
    az_lo: float  # field of view in azimuth, unwrapped (az_lo <= az_hi)
    az_hi: float
    full: int  # 1: the field of view is a whole turn
    el_lo: float  # field of view in elevation
    el_hi: float
    log_junk: float  # log density of the junk (uniform over the field and the range interval)
    i_max: float  # detection cut-off incidence (rad)
    w_inc: float  # softness of the cut-off (rad)
    margin: float  # a component is nearer than another on a beam when nearer by this (m)
    c_min: float  # a patch whose plane passes nearer the sensor than this is invalid (m)


class Prior(NamedTuple):
    """Hyperparameters as the kernels see them (``prior.kernel_prior``)."""

    lam: float  # k - 1 ~ Poisson(lam), truncated to k <= k_max
    k_max: int
    alpha: float  # Dirichlet concentration of (junk, components)
    box: np.ndarray  # (2, 3): the centre's uniform region, lower and upper corners
    log_vol: float  # log volume of the box
    len_mu: float  # log-normal prior of the length: log median, log sd
    len_sd: float
    len_cell: float  # lower bound: this angle (one azimuth step) at the centre's range (rad)
    len_max: float  # upper bound (m)
    hgt_mu: float
    hgt_sd: float
    hgt_cell: float  # lower bound: one channel step at the centre's range (rad)
    hgt_max: float
    z_floor: float  # nothing extends below the floor nor above the ceiling (m; the region's bounds where none seen)
    z_ceil: float
    t_shape: float  # t ~ IG(t_shape, beta_t), beta_t ~ Gamma(t_g, t_h)
    t_g: float
    t_h: float
    t_min: float  # EM's floor on t (m^2)
    kappa_vis: float  # visibility prior on yaw: concentration and log normaliser
    vis_lognorm: float
    kappa_rate: float  # detection falloff ~ Exponential(kappa_rate)
    likelihood: int  # 0: prior only (a check)


class Tune(NamedTuple):
    """Proposal scales and move probabilities of the sweep (``sweep.default_tune``)."""

    s_d: float  # place: sd of the centre's step along the plane (m)
    s_n: float  # place: sd across it, times sqrt(t / n_j)
    s_th: float  # yaw: sd times sqrt(t / (n_j L^2 / 12)), at most s_th_max (rad)
    s_th_max: float
    s_edge: float  # an edge's step sd, in azimuth steps (along) or channel steps (up) at its range
    s_edge_wide: float  # an edge's wide step (a mixture part), in multiples of the narrow one: an edge past
    #                     the last beam or the field's end has a plateau of flat likelihood to cross
    p_edge_wide: float  # the wide part's weight
    s_kappa: float  # detection falloff's step sd
    sm_th: float  # split: sd of the narrow part of the yaw perturbation (rad)
    sm_th_wide: float  # split: sd of the wide part
    sm_p_wide: float  # split: weight of the wide part
    sm_n: float  # split: sd of the offset across the plane (m)
    sm_z: float  # split: sd of the shared extent's centre (m)
    sm_h: float  # split: sd of the shared extent's half log-ratio
    sm_lt: float  # split: sd of the half log-ratio of t
    sm_gap: float  # split: sd of the gap, relative to the cut extent
    sm_p_gap_wide: float  # split: weight of the gap's wide part, uniform on (-E, E): a run hidden by an occluder
    sm_conc: float  # split: Beta concentration of the weight share about the children's area share
    p_vertical: float  # split/merge: probability of a map that cuts the height (up) rather than the length
    p_nested: float  # split/merge: probability of a nested map (one child keeps the shared extent)
    mg_th: float  # merge: closeness scales of the pair choice (yaw rad, offset m, gap m)
    mg_off: float
    mg_gap: float
    p_lib: float  # birth (not from the junk): probability of a library candidate (else a prior draw)
    p_junk: float  # birth: probability of a small patch at a return the junk holds (``moves/birthdeath.py``)
    bj_pos: float  # junk birth: sd of the centre about the return (m)
    bj_th: float  # junk birth: sd of the yaw about facing the sensor (rad)
    bj_log: float  # junk birth: sd of log length and log height about two lattice cells
    bj_lt: float  # junk birth: sd of log t about log(beta_t / t_shape)
    bj_n: float  # junk birth: the newborn's weight is about this many returns (a Beta of mean bj_n / N)
    p_sm: float  # probability of a split/merge attempt in a sweep
    p_bd: float  # probability of a birth/death attempt in a sweep


class State(NamedTuple):
    """A chain's state; ``dens``, ``tot``, ``norm``, ``geo`` and the caches in ``glob`` follow from the rest."""

    comp: np.ndarray  # (k_max, NCOL), rows 0..k-1 in use
    glob: np.ndarray  # (NGLOB,)
    k: np.ndarray  # (1,) int64
    geo: np.ndarray  # (k_max, NGEO)
    norm: np.ndarray  # (k_max,) normaliser N_j of each component
    dens: np.ndarray  # (N, k_max + 1): column 0 the junk's w0 p0, column 1 + j component j's w_j p_j
    tot: np.ndarray  # (N,) row sums of dens
    nalloc: np.ndarray  # (k_max + 1,) points allocated to the junk and each component by the last allocation draw
    F: np.ndarray  # (k_max,) the normalisers' parts (``density.parts``): free terms,
    P: np.ndarray  # (k_max, k_max) pair terms P[j, l] (j's footprint that a nearer l covers),
    T: np.ndarray  # (k_max, k_max, k_max) triple terms T[j, l, l2], l < l2


class Scratch(NamedTuple):
    """A proposal's workspace: a second state's arrays and small buffers (one per chain)."""

    comp: np.ndarray  # (k_max, NCOL)
    glob: np.ndarray  # (NGLOB,)
    geo: np.ndarray  # (k_max, NGEO)
    norm: np.ndarray  # (k_max,)
    dens: np.ndarray  # (N, k_max + 1)
    tot: np.ndarray  # (N,)
    idx: np.ndarray  # (k_max,) int64
    rho: np.ndarray  # (k_max,)
    hp: np.ndarray  # (k_max,)
    v: np.ndarray  # (k_max,)
    lbuf: np.ndarray  # (k_max,)
    cols: np.ndarray  # (k_max + 1,) bool
    aff: np.ndarray  # (k_max,) bool
    row: np.ndarray  # (NCOL,)
    row2: np.ndarray  # (NCOL,)
    alloc: np.ndarray  # (N,) int64: the last allocation draw
    F: np.ndarray  # (k_max,) the proposal's normaliser parts, as State's
    P: np.ndarray  # (k_max, k_max)
    T: np.ndarray  # (k_max, k_max, k_max)
    perm_g: np.ndarray  # (k_max, k_max) the mode jump's template log densities (``moves/jump.py``)
    perm_f: np.ndarray  # (2^min(k_max, JUMP_KMAX),) its permanent's subset table


class Library(NamedTuple):
    """Patches the data-driven birth proposes near (rows of EM fits), and the kernel's scales."""

    rows: np.ndarray  # (L, NCOL)
    s_pos: float  # centre sd (m)
    s_th: float  # yaw sd (rad)
    s_log: float  # log length / height sd
    s_cz: float  # centre height sd (m)
    s_lt: float  # log t sd


class JumpCol(IntEnum):
    """Columns of a mode-jump template: one component of one mode (``moves/jump.py``).

    The template's frame is its centre ``(CX, CY)`` and direction ``(CT, ST)`` (yaw ``TH``).  A
    component row is read in it as the along-plane coordinates of its two ends (``A``, ``B``), its
    centre's offset across the plane (``V``), its bottom and top edges (``ZL``, ``ZH``) and log t
    (``LT``); each has a normal density (``M_*`` mean, ``S_*`` sd; the bottom edge truncated to the
    floor and the top edge to the ceiling), 2 TH a von Mises of concentration ``KAPPA``, and ``K0``
    is the sum of their log normalisers.  ``ALPHA``: the component's Dirichlet concentration.
    """

    CX = 0
    CY = 1
    TH = 2
    CT = 3
    ST = 4
    KAPPA = 5
    M_A = 6
    S_A = 7
    M_B = 8
    S_B = 9
    M_V = 10
    S_V = 11
    M_ZL = 12
    S_ZL = 13
    M_ZH = 14
    S_ZH = 15
    M_LT = 16
    S_LT = 17
    ALPHA = 18
    K0 = 19


NJCOL = len(JumpCol)


class Jump(NamedTuple):
    """The mode jump's proposal: M modes, mode m the templates ``rows[off[m]:off[m] + k[m]]`` (``moves/jump.py``)."""

    rows: np.ndarray  # (R, NJCOL) templates
    off: np.ndarray  # (M,) int64 first template of each mode
    k: np.ndarray  # (M,) int64 components of each mode
    alpha0: np.ndarray  # (M,) the junk weight's Dirichlet concentration
    const: np.ndarray  # (M,) lgamma(alpha0 + sum alpha) - lgamma(alpha0) - lgamma(k + 1)
    tries: int  # attempts per sweep (0: the jump is off)


class Problem(NamedTuple):
    """The scan as the kernels see it: the returns, the sensor's grid, the prior (``PatchProblem.kernel()``)."""

    pts: Points
    grid: Grid
    pr: Prior


class Proposal(NamedTuple):
    """The proposals' constants: the tuning, the birth library, the mode jump (``PatchModel.proposal()``)."""

    tune: Tune
    lib: Library
    jl: Jump


class Move(IntEnum):
    """The moves of a sweep, in the order their counts are kept."""

    SPLIT = 0
    MERGE = 1
    BIRTH = 2
    DEATH = 3
    PLACE = 4  # centre and yaw
    EXTENT = 5  # length, height and centre height
    THICK = 6  # log t
    WEIGHTS = 7  # weights (data augmentation: allocations drawn, weights from the Dirichlet)
    KAPPA = 8  # detection falloff
    HYPER = 9  # beta_t (Gibbs)
    JUMP = 10  # the mode jump: an independence proposal of a whole configuration (k, weights, rows)


MOVES = tuple(m.name.lower() for m in Move)


class Stat(IntEnum):
    """Columns of the per-sweep statistics (``SWEEP_STATS`` gives their dtypes)."""

    K = 0
    LOGLIK = 1
    LOGPOST = 2
    SM_MOVE = 3  # split/merge: the move tried (Move.SPLIT, Move.MERGE) or -1
    SM_ACCEPT = 4
    SM_LOGR = 5
    BD_MOVE = 6  # birth/death
    BD_ACCEPT = 7
    BD_LOGR = 8
    KAPPA = 9
    BETA_T = 10
    W0 = 11
    JUMP_ACCEPT = 12  # mode jumps accepted this sweep


NSTAT = len(Stat)

#: the per-sweep statistics, declared once with their dtypes (as PyMC's ``stats_dtypes_shapes``)
SWEEP_STATS = {
    "k": np.int64, "log_lik": np.float64, "log_post": np.float64,
    "sm_move": np.int64, "sm_accept": np.int64, "sm_log_ratio": np.float64,
    "bd_move": np.int64, "bd_accept": np.int64, "bd_log_ratio": np.float64,
    "kappa": np.float64, "beta_t": np.float64, "junk_weight": np.float64, "jump_accept": np.int64,
}
assert len(SWEEP_STATS) == NSTAT
