"""Names of the plane family's state: the only place its column and slot numbers are written.

``par`` rows (:data:`MX` ... :data:`T`), the prior-constant vector ``pri`` (``P_*``), the
proposal-tuning vector ``tune`` (``T_*``, :data:`DEFAULT_TUNE`), the move ids (:data:`MOVES`,
``M_*``) and the sweep's move record (:data:`NINFO`), and the columns of the mode jump's library
(``JC`` ..., ``JM_*``).  The state itself is described in the package's docstring."""

from __future__ import annotations

import numpy as np

MX, MY, MZ, TH, A, B, W, T = 0, 1, 2, 3, 4, 5, 6, 7


NPAR = 8


#: column of the kept draws (``run_chain(...)["par"]``) holding each row's allocated point count
N_ALLOC = 8


NSTAT = 8


CHUNK = 2048


SUB = 128


#: move ids (rows of the proposed/accepted counts)
MOVES = ("weights", "mean", "yaw", "a", "b", "allocation", "beta_a", "beta_b",
         "split", "merge", "birth", "death", "merge_split", "t", "beta_t", "junk_birth", "junk_death",
         "csplit", "cmerge", "crepartition", "jump")


(M_WEIGHTS, M_MEAN, M_YAW, M_A, M_B, M_ALLOC, M_BETA_A, M_BETA_B, M_SPLIT, M_MERGE, M_BIRTH, M_DEATH,
 M_MERGESPLIT, M_T, M_BETA_T, M_JBIRTH, M_JDEATH, M_CSPLIT, M_CMERGE, M_CREPART, M_JUMP) = range(21)


#: length of a sweep's move record: (move, accepted, log ratio) for split/merge,
#: birth/death, merge-split and junk birth/death; then the collapsed moves (i) and
#: (j): (the last attempt's move, the fraction of attempts accepted, its log ratio); then the
#: mode jump (k): (its move id or -1 when it did not run, the fraction of attempts accepted, the last log ratio)
NINFO = 18


NMOVES = len(MOVES)


# prior constants vector ``pri``
(P_GAMMA, P_ALPHA, P_SA, P_ACRIT, P_SB, P_BCRIT, P_KAPPA, P_G, P_HA, P_HB, P_LOGV, P_LVNORM,
 P_FREE, P_ST, P_TCRIT, P_HT) = range(16)


NPRI = 16


#: the thickness families: "free" (t sampled, its own truncated IG prior with
#: a hierarchical scale beta_t) and "fixed" (the paper's t = gamma a)
THICKNESS = ("fixed", "free")


#: split/merge proposal constants: yaw sd, log-b sd, normal and vertical offset
#: scales (relative to the parent's sd in that direction), weight of the broad
#: (uniform) part of the yaw perturbation, merge-pair proposal floor, a test
#: hook: the factor on the log Jacobian in the split/merge ratio (1 is
#: correct; the tests set 0 as a negative control that must fail), the
#: probability per sweep of the fixed-k merge-split move (g) (off by default:
#: valid, but on the test scenes never accepted, max log ratio -9 in 2e4
#: tries), the log-t sd of the split (free thickness only), and the probability
#: that a split draws u from the data-driven proposal (:func:`dd_target`); then
#: the numbers of collapsed split/merge attempts (i) and of collapsed re-partitions
#: (j) per sweep (0: off, the default; :func:`collapsed_tune` switches them on)
#: and the probability that (i) and (j) use the vertical map
#: (:func:`split_map_any`) instead of the horizontal one; last, the number of mode-jump
#: attempts (k) per sweep (0: off, the default; they need a mode library, :func:`jump_library`)
DEFAULT_TUNE = np.array([0.12, 0.25, 0.5, 0.5, 0.2, 0.05, 1.0, 0.0, 0.25, 0.5, 0.0, 0.0, 0.5, 0.0])


(T_SDTH, T_SDB, T_TAUN, T_TAUZ, T_EPSTH, T_QFLOOR, T_JACW, T_MSPROB, T_SDT, T_DD, T_CSM, T_CRP, T_VERT,
 T_JUMP) = range(14)


NTUNE = 14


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


#: columns of a mode-jump library row (one component of one mode): centre (mx, my, mz, yaw, log a,
#: log b, log t), scales (sd along the centre's d, n and z, the yaw's sd, sds of log a, log b, log t),
#: the row's constant log normaliser, its Dirichlet parameter, the yaw's von Mises concentration (in 2 theta)
JC, JS, JK0, JALPHA, JKAPPA = 0, 7, 14, 15, 16


JLW = 17


#: columns of a mode row: first library row, k, the junk's Dirichlet parameter, the mode's constant
JM_OFF, JM_K, JM_ALPHA0, JM_CONST = 0, 1, 2, 3


#: largest k a mode may have (the proposal density sums over k! labellings by a 2^k subset recursion)
JUMP_KMAX = 12
