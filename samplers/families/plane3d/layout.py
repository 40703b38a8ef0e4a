"""Names of the plane family's state: the only place its column and slot numbers are written.

The kernels take a few named tuples instead of their arrays one by one: :class:`Data` (the points),
:class:`Prior` (the prior's constants), :class:`Proposal` (tuning and proposal libraries),
:class:`Chain` (the state a sweep changes in place), :class:`Scratch` (a sweep's work buffers),
:class:`Span` and :class:`Record` (which sweeps to run and where they go).  Indices into arrays are
named by :class:`IntEnum` classes: :class:`Par` (columns of a component row of ``par``),
:class:`Pri` (entries of ``pri``), :class:`Tune` (entries of ``tune``), :class:`Move` (rows of the
move counts), :class:`Info` (a sweep's move record), :class:`JumpCol` and :class:`ModeCol` (the
mode jump's library).  The module-level aliases (``MX``, ``P_ALPHA``, ``T_SDTH``, ``M_SPLIT`` ...)
are their plain ``int`` values, which is what the compiled kernels index with.  The state's
meaning is described in the package's docstring.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np


class Par(IntEnum):
    """Columns of a component row of ``par`` (row 0 is the junk: only ``W`` is used)."""

    MX = 0  # mean x (m)
    MY = 1  # mean y (m)
    MZ = 2  # mean height (m)
    TH = 3  # yaw in [0, pi) (an axis)
    A = 4  # horizontal variance along the plane (m^2)
    B = 5  # vertical variance (m^2)
    W = 6  # weight
    T = 7  # thickness: the variance along the normal (m^2); gamma A in the fixed family


MX, MY, MZ, TH, A, B, W, T = (int(c) for c in Par)
NPAR = len(Par)
#: column of the kept draws (``run_chain(...)["par"]``) holding each row's allocated point count
N_ALLOC = NPAR
#: columns of ``stats``: n, sx, sy, sz, sxx, sxy, syy, szz (moments about the data centre)
NSTAT = 8
#: points per fixed block of the allocation pass (blocks run in parallel; results do not depend on the threads)
CHUNK = 2048
#: points per sub-block of the density pass inside a block
SUB = 128


class Move(IntEnum):
    """Move ids: rows of the proposed/accepted counts (``counts[move, 0]`` proposed, ``[move, 1]`` accepted)."""

    WEIGHTS = 0  # (a)
    MEAN = 1  # (b): the means (MH)
    YAW = 2  # (b)
    A = 3  # (b)
    B = 4  # (b)
    ALLOCATION = 5  # (c)
    BETA_A = 6  # (d)
    BETA_B = 7  # (d)
    SPLIT = 8  # (e)
    MERGE = 9  # (e)
    BIRTH = 10  # (f)
    DEATH = 11  # (f)
    MERGE_SPLIT = 12  # (g)
    T = 13  # (b), free thickness
    BETA_T = 14  # (d), free thickness
    JUNK_BIRTH = 15  # (h)
    JUNK_DEATH = 16  # (h)
    CSPLIT = 17  # (i)
    CMERGE = 18  # (i)
    CREPARTITION = 19  # (j)
    JUMP = 20  # (k)


MOVES = tuple(m.name.lower() for m in Move)
NMOVES = len(Move)
(M_WEIGHTS, M_MEAN, M_YAW, M_A, M_B, M_ALLOC, M_BETA_A, M_BETA_B, M_SPLIT, M_MERGE, M_BIRTH, M_DEATH,
 M_MERGESPLIT, M_T, M_BETA_T, M_JBIRTH, M_JDEATH, M_CSPLIT, M_CMERGE, M_CREPART, M_JUMP) = (int(m) for m in Move)


class Info(IntEnum):
    """A sweep's move record (``run_chain(...)["info"]`` columns): (move id, accepted, log ratio) of
    split/merge, birth/death, merge-split and junk birth/death; for the collapsed moves (i) and (j)
    the last attempt's move, the fraction of attempts accepted and its log ratio; for the mode jump
    (k) its move id (-1 when it did not run), the fraction accepted and the last log ratio."""

    SM_MOVE = 0
    SM_ACCEPT = 1
    SM_LOGR = 2
    BD_MOVE = 3
    BD_ACCEPT = 4
    BD_LOGR = 5
    MS_MOVE = 6
    MS_ACCEPT = 7
    MS_LOGR = 8
    JUNK_MOVE = 9
    JUNK_ACCEPT = 10
    JUNK_LOGR = 11
    COLLAPSED_MOVE = 12
    COLLAPSED_ACCEPT = 13
    COLLAPSED_LOGR = 14
    JUMP_MOVE = 15
    JUMP_ACCEPT = 16
    JUMP_LOGR = 17


NINFO = len(Info)


class Pri(IntEnum):
    """Entries of the prior-constant vector ``pri`` (``model.make_model`` fills them from the priors)."""

    GAMMA = 0  # thickness ratio t = gamma a (fixed family)
    ALPHA = 1  # Dirichlet parameter of the weights
    SA = 2  # shape of a's inverse gamma
    ACRIT = 3  # a's lower truncation
    SB = 4  # shape of b's inverse gamma
    BCRIT = 5  # b's lower truncation
    KAPPA = 6  # visibility prior's concentration (von Mises in 2 theta)
    G = 7  # shape of the hyperpriors' gammas
    HA = 8  # rate of beta_a's gamma
    HB = 9  # rate of beta_b's gamma
    LOGV = 10  # log volume of the means' box
    LVNORM = 11  # log normaliser of the visibility prior
    FREE = 12  # 1 in the free-thickness family, 0 in the fixed one
    ST = 13  # shape of t's inverse gamma (free family)
    TCRIT = 14  # t's lower truncation (free family)
    HT = 15  # rate of beta_t's gamma (free family)


(P_GAMMA, P_ALPHA, P_SA, P_ACRIT, P_SB, P_BCRIT, P_KAPPA, P_G, P_HA, P_HB, P_LOGV, P_LVNORM,
 P_FREE, P_ST, P_TCRIT, P_HT) = (int(p) for p in Pri)
NPRI = len(Pri)
#: the thickness families: "free" (t sampled, its own truncated IG prior with
#: a hierarchical scale beta_t) and "fixed" (the paper's t = gamma a)
THICKNESS = ("fixed", "free")


class Tune(IntEnum):
    """Entries of the proposal-tuning vector ``tune`` (defaults in :data:`DEFAULT_TUNE`)."""

    SDTH = 0  # split: yaw sd
    SDB = 1  # split: log-b sd
    TAUN = 2  # split: normal offset scale (relative to the parent's sd in that direction)
    TAUZ = 3  # split: vertical offset scale (same)
    EPSTH = 4  # split: weight of the broad (uniform) part of the yaw perturbation
    QFLOOR = 5  # merge-pair proposal floor
    JACW = 6  # test hook: factor on the log Jacobian (1 is correct; 0 is the tests' negative control)
    MSPROB = 7  # probability per sweep of the fixed-k merge-split (g)
    SDT = 8  # split: log-t sd (free thickness)
    DD = 9  # probability that a split draws u from the data-driven proposal (moves.datadriven)
    CSM = 10  # collapsed split/merge (i) attempts per sweep
    CRP = 11  # collapsed re-partition (j) attempts per sweep
    VERT = 12  # probability that (i) and (j) use the vertical map (moves.splitmap.split_map_any)
    JUMP = 13  # mode-jump (k) attempts per sweep (they need a mode library: modes.jump_library)


(T_SDTH, T_SDB, T_TAUN, T_TAUZ, T_EPSTH, T_QFLOOR, T_JACW, T_MSPROB, T_SDT, T_DD, T_CSM, T_CRP, T_VERT,
 T_JUMP) = (int(t) for t in Tune)
NTUNE = len(Tune)
#: the default proposal constants.  The merge-split (g) is off: valid, but on the test scenes never
#: accepted (max log ratio -9 in 2e4 tries); the collapsed moves (i), (j) are off
#: (:func:`collapsed_tune` switches them on), and so is the mode jump (k).
DEFAULT_TUNE = np.array([{Tune.SDTH: 0.12, Tune.SDB: 0.25, Tune.TAUN: 0.5, Tune.TAUZ: 0.5, Tune.EPSTH: 0.2,
                          Tune.QFLOOR: 0.05, Tune.JACW: 1.0, Tune.MSPROB: 0.0, Tune.SDT: 0.25, Tune.DD: 0.5,
                          Tune.CSM: 0.0, Tune.CRP: 0.0, Tune.VERT: 0.5, Tune.JUMP: 0.0}[t] for t in Tune])
#: attempts per sweep of (i) and (j) when switched on (docs/rjmcmc_plane.md §14)
COLLAPSED_ATTEMPTS = (4, 2)


def collapsed_tune(tune=None) -> np.ndarray:
    """A copy of ``tune`` (default :data:`DEFAULT_TUNE`) with the collapsed moves (i) and (j) on.

    They are off by default: under the default priors they take the chains to pieces of
    single scan rings (p(k) towards k_max on ring-scanned scenes; docs/rjmcmc_plane.md §14),
    and each attempt costs an O(NK) pass over the points.
    """
    t = np.array(DEFAULT_TUNE if tune is None else tune, dtype=float)
    t[T_CSM], t[T_CRP] = COLLAPSED_ATTEMPTS
    return t


#: length of the split's u vector (u[7] is used by the free family only)
NU = 8


class JumpCol(IntEnum):
    """Where the blocks of a mode-jump library row start (one row per component of a mode)."""

    C = 0  # 7 columns: the centre (mx, my, mz, yaw, log a, log b, log t)
    S = 7  # 7 columns: scales (sd along the centre's d, n and z, the yaw's sd, sds of log a, log b, log t)
    K0 = 14  # the row's constant log normaliser
    ALPHA = 15  # its Dirichlet parameter
    KAPPA = 16  # the yaw's von Mises concentration (in 2 theta)


JC, JS, JK0, JALPHA, JKAPPA = (int(c) for c in JumpCol)
#: width of a library row
JLW = JKAPPA + 1


class ModeCol(IntEnum):
    """Columns of a mode row of the jump's library."""

    OFF = 0  # first library row
    K = 1  # k
    ALPHA0 = 2  # the junk's Dirichlet parameter
    CONST = 3  # the mode's constant


JM_OFF, JM_K, JM_ALPHA0, JM_CONST = (int(c) for c in ModeCol)


#: largest k a mode may have (the proposal density sums over k! labellings by a 2^k subset recursion)
JUMP_KMAX = 12


class Data(NamedTuple):
    """The points the likelihood sees: arrays of shape (N,) (N = 0 when the likelihood is off)."""

    xs: np.ndarray  # coordinates
    ys: np.ndarray
    zs: np.ndarray
    xc: np.ndarray  # coordinates relative to c0 (for the sufficient statistics)
    yc: np.ndarray
    zc: np.ndarray
    lj: np.ndarray  # log density of each point under the junk component (weight excluded)
    c0: np.ndarray  # (3,) the data centre


class Prior(NamedTuple):
    """The prior's constants."""

    pri: np.ndarray  # (NPRI,) named by Pri
    logpk: np.ndarray  # (k_max + 1,) log p(k), -inf at 0
    kmax: int
    box: np.ndarray  # (2, 3) lower and upper corners of the means' uniform prior


class Proposal(NamedTuple):
    """The proposals' constants: the tuning vector and the libraries of the data-driven moves."""

    tune: np.ndarray  # (NTUNE,) named by Tune
    lib: np.ndarray  # (L, NPAR) candidate components of the junk birth (h) (L = 0: the move is off)
    libsd: np.ndarray  # (L, 6) their proposal scales
    jlib: np.ndarray  # (R, JLW) the mode jump's (k) library, columns JumpCol (R = 0: the move is off)
    jmodes: np.ndarray  # (M, 4) its modes, columns ModeCol


class Chain(NamedTuple):
    """The state a sweep changes in place (a :class:`~samplers.families.plane3d.model.PlaneState`'s arrays)."""

    kk: np.ndarray  # (1,) int64: k
    par: np.ndarray  # (k_max + 1, NPAR): row 0 the junk, rows 1..k the components
    z: np.ndarray  # (N,) int64 allocations in 0..k
    stats: np.ndarray  # (k_max + 1, NSTAT) sufficient statistics of the allocations
    hyp: np.ndarray  # (3,) beta_a, beta_b, beta_t


class Scratch(NamedTuple):
    """A sweep's work buffers (``kernel.new_scratch``); nothing in them carries from one sweep to the next."""

    newpar: np.ndarray  # (k_max + 1, NPAR) a proposed state
    newstats: np.ndarray  # (k_max + 1, NSTAT)
    idx: np.ndarray  # (N,) int64 points of a component
    side: np.ndarray  # (N,) int64 their child in a split
    ualloc: np.ndarray  # (N,) their allocation uniforms
    u: np.ndarray  # (NU,) a split's auxiliary variables
    U: np.ndarray  # (N,) the allocation pass's uniforms
    cstats: np.ndarray  # (n_chunks, k_max + 1, NSTAT) the allocation pass's partial sums
    cll: np.ndarray  # (n_chunks,) and log likelihoods
    info: np.ndarray  # (NINFO,) the sweep's move record, named by Info
    mpar: np.ndarray  # (k_max + 1, NPAR) an intermediate (merged) state
    mstats: np.ndarray  # (k_max + 1, NSTAT)
    mz: np.ndarray  # (N,) int64
    pu: np.ndarray  # (NU,) a merge's split variables
    amax: np.ndarray  # (N,) int64 each point's most probable component (collapsed moves, mode jump)
    amax2: np.ndarray  # (N,) int64 the same under a proposal
    amax3: np.ndarray  # (N,) int64
    llc: np.ndarray  # (1,) the mixture log likelihood of the current state (collapsed moves, mode jump)


class Span(NamedTuple):
    """Which sweeps a compiled run covers and which of them it keeps."""

    it0: int  # first sweep
    n_sweeps: int  # how many
    burn: int  # draws are kept from sweep burn on,
    thin: int  # every thin-th


class Record(NamedTuple):
    """Where a compiled run writes: per-sweep traces (S rows), kept draws (D rows), move counts."""

    k: np.ndarray  # (S,) int64
    log_lik: np.ndarray  # (S,)
    log_post: np.ndarray  # (S,)
    hyp: np.ndarray  # (S, 3)
    info: np.ndarray  # (S, NINFO)
    par: np.ndarray  # (D, k_max + 1, NPAR + 1): rows as par, then N_ALLOC; NaN beyond k
    counts: np.ndarray  # (NMOVES, 2) int64 proposed and accepted per move, accumulated


class Consts(NamedTuple):
    """Per-component constants of the density passes (``density.comp_consts``), rows 0..k."""

    mu: np.ndarray  # (k + 1, 3) means
    cs: np.ndarray  # cos(yaw)
    sn: np.ndarray  # sin(yaw)
    ia: np.ndarray  # 1 / a
    ib: np.ndarray  # 1 / b
    g1: np.ndarray  # a / t - 1 (bayesdock.plane.thickness_factor)
    logc: np.ndarray  # log w + log normaliser (row 0: the junk's log weight)
