r"""MAP-EM for the plane-constrained Gaussian mixture with a junk component.

The model (``docs/derivations.md`` §1 has the derivation):

.. math::

    p(x) = \pi_0 J(x) + \sum_{i=1}^K \pi_i\, N(x \mid \mu_i, \Sigma(\theta_i, a_i, b_i)),

with :math:`J` a fixed broad Gaussian centred on the data (the *junk*
component, paper §2.1) and the priors of :mod:`bayesdock.priors`.

One iteration is

1. **E-step and sufficient statistics in one fused pass** over the points
   (:func:`_estep_stats`): per component :math:`N_i = \sum_n h_{in}`, the
   first moments and the horizontal/vertical second moments of
   :math:`u = x - r_i` about a reference point :math:`r_i` (the current mean,
   so nothing cancels catastrophically), and the log likelihood.  Points are
   processed in fixed blocks of :data:`CHUNK`; every block writes its own
   partial sums, which are then added in block order, so the result does not
   depend on the number of threads.
2. **Conditional M-steps** (an ECM sequence; each step maximises the expected
   complete-data log posterior over one group given the others, so the log
   posterior never decreases): weights; means (the weighted mean, backtracked
   toward the old mean if the visibility prior, which depends on the bearing
   of :math:`\mu`, would make the step lose); yaw (closed form: the argument
   of a sum of two phasors in :math:`2\theta`, the data's scatter and the
   visibility prior's pull); :math:`a` and :math:`b` (closed form, truncated
   at :math:`a_{crit}`, :math:`b_{crit}`).

:func:`select_k`'s free-thickness criterion (:meth:`EMResult.free_thickness_log_lik`)
is two compiled passes with the same fixed blocks; on large scans the search
over K runs on a fixed subsample and only the best K are refined on all the
points (see :func:`select_k`).

The exponential of the E-step is a branch-free polynomial (:func:`_exp_neg`)
that LLVM vectorises; its relative error is below 2e-15 on :math:`[-10, 0]` and below 5e-14 on
:math:`[-708, -10]` (fast-math re-association loosens the range reduction there).
"""

from __future__ import annotations

from bayesdock.em.e_step import (  # noqa: F401
    CHUNK,
    PARALLEL_MIN_CHUNKS,
    exp_neg_block,
)
from bayesdock.em.fit import (  # noqa: F401
    fit_em,
    split_starts,
)
from bayesdock.em.m_step import (  # noqa: F401
    log_prior,
)
from bayesdock.em.result import (  # noqa: F401
    ConvergenceWarning,
    EMResult,
    EMSelection,
)
from bayesdock.em.select import (  # noqa: F401
    select_k,
)
from bayesdock.em.workspace import (  # noqa: F401
    junk_params,
)

__all__ = [
    "EMResult",
    "EMSelection",
    "fit_em",
    "select_k",
    "ConvergenceWarning",
    "log_prior",
    "junk_params",
    "split_starts",
    "exp_neg_block",
]
