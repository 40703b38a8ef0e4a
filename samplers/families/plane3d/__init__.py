r"""The plane family for the reversible-jump sampler: compiled moves and sweep.

The model (derivations and the split/merge Jacobian in
``docs/rjmcmc_plane.md``):

* :math:`k \sim p(k)` on ``1..k_max`` (uniform, or truncated Poisson);
* weights :math:`(\pi_0, \pi_1, \dots, \pi_k) \sim \mathrm{Dir}(\alpha)`,
  :math:`\pi_0` the junk's;
* :math:`\mu_j` uniform on a box (the data's bounding box, enlarged);
* :math:`\theta_j \mid \mu_j` the visibility prior (von Mises in :math:`2\theta`);
* :math:`a_j \sim \mathrm{IG}(s_a, \beta_a)` truncated to :math:`a_j \ge a_{crit}`,
  :math:`b_j \sim \mathrm{IG}(s_b, \beta_b)` truncated to :math:`b_j \ge b_{crit}`;
* the thickness (variance along the normal) :math:`t_j`: in the *free*
  family (default) :math:`t_j \sim \mathrm{IG}(s_t, \beta_t)` truncated to
  :math:`t_j \ge t_{crit}`; in the *fixed* family (the paper's)
  :math:`t_j = \gamma a_j`;
* :math:`\beta_a \sim \Gamma(g, h_a)`, :math:`\beta_b \sim \Gamma(g, h_b)`,
  :math:`\beta_t \sim \Gamma(g, h_t)` (free family);
* allocations :math:`z_n \in \{0, 1..k\}`, 0 the junk (a fixed broad Gaussian).

State layout (fixed size, so nothing is allocated per move):

* ``par`` : float64 (k_max + 1, 8), columns ``MX, MY, MZ, TH, A, B, W, T``;
  row 0 is the junk (only ``W`` used), rows ``1..k`` the object components
  (in the fixed family ``T`` is kept equal to ``gamma A``);
* ``z`` : int64 (N,), allocations in ``0..k``;
* ``stats`` : float64 (k_max + 1, 8), per component ``n, sx, sy, sz, sxx, sxy,
  syy, szz`` of the allocated points, moments about the data centre ``c0``
  (always consistent with ``z``);
* ``hyp`` : float64 (3,), ``beta_a, beta_b, beta_t`` (``beta_t`` unused in the fixed family);
* ``k`` : int.

Each move is a compiled function of ``(rng, model arrays, state arrays)``
that proposes into scratch buffers and copies into the state only on
acceptance, so a rejected move leaves the state exactly as it was.  The
Python wrappers (:func:`split_move`, :func:`sweep` ...) copy the state first
and so are pure: ``(rng, state) -> (new state, info)``.
"""

from __future__ import annotations

from samplers.families.plane3d.chain import (  # noqa: F401
    log_posterior,
    run_chain,
    sweep,
)
from samplers.families.plane3d.layout import (  # noqa: F401
    CHUNK,
    COLLAPSED_ATTEMPTS,
    DEFAULT_TUNE,
    JALPHA,
    JC,
    JK0,
    JKAPPA,
    JLW,
    JM_ALPHA0,
    JM_CONST,
    JM_K,
    JM_OFF,
    JS,
    JUMP_KMAX,
    M_A,
    M_ALLOC,
    M_B,
    M_BETA_A,
    M_BETA_B,
    M_BETA_T,
    M_BIRTH,
    M_CMERGE,
    M_CREPART,
    M_CSPLIT,
    M_DEATH,
    M_JBIRTH,
    M_JDEATH,
    M_JUMP,
    M_MEAN,
    M_MERGE,
    M_MERGESPLIT,
    M_SPLIT,
    M_T,
    M_WEIGHTS,
    M_YAW,
    MOVES,
    MX,
    MY,
    MZ,
    N_ALLOC,
    NINFO,
    NMOVES,
    NPAR,
    NPRI,
    NSTAT,
    NTUNE,
    NU,
    P_ACRIT,
    P_ALPHA,
    P_BCRIT,
    P_FREE,
    P_G,
    P_GAMMA,
    P_HA,
    P_HB,
    P_HT,
    P_KAPPA,
    P_LOGV,
    P_LVNORM,
    P_SA,
    P_SB,
    P_ST,
    P_TCRIT,
    SUB,
    T_CRP,
    T_CSM,
    T_DD,
    T_EPSTH,
    T_JACW,
    T_JUMP,
    T_MSPROB,
    T_QFLOOR,
    T_SDB,
    T_SDT,
    T_SDTH,
    T_TAUN,
    T_TAUZ,
    T_VERT,
    TH,
    THICKNESS,
    A,
    B,
    T,
    W,
    collapsed_tune,
)
from samplers.families.plane3d.model import (  # noqa: F401
    PlaneModel,
    PlaneState,
    default_box,
    library_from_fits,
    make_model,
    make_state,
    pointwise_log_lik,
    state_from_em,
    state_from_prior,
)
from samplers.families.plane3d.modes import (  # noqa: F401
    jump_library,
    mode_marginals,
    with_jump,
)
from samplers.families.plane3d.prior import (  # noqa: F401
    log_k_prior,
)
from samplers.families.plane3d.special import (  # noqa: F401
    log_gammainc_p,
    rtrunc_ig,
    rvonmises,
)
from samplers.families.plane3d.wrappers import (  # noqa: F401
    allocation_move,
    birth_move,
    collapsed_merge_log_ratio,
    collapsed_move,
    collapsed_repartition_log_ratio,
    collapsed_split_log_ratio,
    components_move,
    death_move,
    hyper_move,
    jump_draw,
    jump_log_q,
    junk_birth_log_ratio,
    junk_death_log_ratio,
    junk_move,
    merge_log_ratio,
    merge_move,
    merge_split_move,
    merge_transform,
    mode_jump_log_ratio,
    mode_jump_move,
    split_log_ratio,
    split_move,
    split_transform,
    weights_move,
)

__all__ = [
    "MX",
    "MY",
    "MZ",
    "TH",
    "A",
    "B",
    "W",
    "T",
    "NPAR",
    "N_ALLOC",
    "NU",
    "THICKNESS",
    "MOVES",
    "PlaneModel",
    "PlaneState",
    "make_model",
    "state_from_em",
    "state_from_prior",
    "split_transform",
    "merge_transform",
    "split_move",
    "merge_move",
    "birth_move",
    "death_move",
    "merge_split_move",
    "junk_move",
    "junk_birth_log_ratio",
    "junk_death_log_ratio",
    "library_from_fits",
    "pointwise_log_lik",
    "weights_move",
    "components_move",
    "hyper_move",
    "allocation_move",
    "sweep",
    "run_chain",
    "log_posterior",
    "log_gammainc_p",
    "rtrunc_ig",
    "rvonmises",
    "split_log_ratio",
    "merge_log_ratio",
    "make_state",
    "default_box",
    "log_k_prior",
    "DEFAULT_TUNE",
    "collapsed_split_log_ratio",
    "collapsed_merge_log_ratio",
    "collapsed_repartition_log_ratio",
    "collapsed_move",
    "collapsed_tune",
    "jump_library",
    "mode_marginals",
    "with_jump",
    "jump_log_q",
    "jump_draw",
    "mode_jump_log_ratio",
    "mode_jump_move",
    "JLW",
]
