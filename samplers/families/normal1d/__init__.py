r"""Richardson & Green (1997) reversible-jump sampler for univariate normal mixtures.

This is the project's *reference* RJ sampler: the exact algorithm of
Richardson & Green (1997, JRSS B 59, 731-792; with their 1998 correction), whole
sweeps compiled with Numba, checked against Richardson & Green's published posteriors
(``tests/statistical/test_rj1d.py``, ``benchmarks/rj1d_speed.py``).

Model
-----
Data :math:`y_1..y_n`.  With :math:`R` the data range,

* :math:`k \sim \mathrm{Uniform}\{1..k_{max}\}`
* :math:`w \mid k \sim \mathrm{Dirichlet}(\delta, \dots, \delta)`
* :math:`\mu_j \sim N(\xi, \kappa^{-1})` i.i.d., restricted to
  :math:`\mu_1 < \dots < \mu_k`; the restricted density is :math:`k!\prod_j N(\mu_j)`
* :math:`\sigma_j^{-2} \mid \beta \sim \Gamma(\alpha, \beta)` (shape, rate)
* :math:`\beta \sim \Gamma(g, h)`
* :math:`P(z_i = j \mid w) = w_j`,  :math:`y_i \mid z_i = j \sim N(\mu_j, \sigma_j^2)`

Defaults (:meth:`Normal1dPriors.from_data`): :math:`\xi` = midrange,
:math:`\kappa = 1/R^2`, :math:`\alpha = 2`, :math:`g = 0.2`, :math:`h = 10/R^2`,
:math:`\delta = 1`, :math:`k_{max} = 30`.

One numerical addition: the variances are kept above a floor
:math:`v_{min} = 10^{-100}R^2` (the target is R&G's density restricted to
:math:`\sigma_j^2 \ge v_{min}`; proposals below it are rejected).  With tied data
R&G's posterior is improper - a component holding only tied values can take its
variance, and :math:`\beta`, to 0 - and the floor keeps such chains finite.  The
prior mass it removes is below :math:`10^{-19}`.

One sweep
---------
(a) weights :math:`w \sim \mathrm{Dir}(\delta + n_1, \dots, \delta + n_k)`;

(b) means: all :math:`\mu_j` are drawn together from their unrestricted full
conditionals :math:`N\big((\sigma_j^{-2} S_j + \kappa\xi)/(\sigma_j^{-2}n_j + \kappa),
(\sigma_j^{-2}n_j + \kappa)^{-1}\big)` (:math:`S_j` the sum of the :math:`y` allocated
to :math:`j`) and the draw is kept only if it is still strictly increasing, else all
old means are kept.  This is R&G's treatment (and Nmix's).  It is a
Metropolis-Hastings step whose independence proposal is proportional to the target
on the ordered set, so its acceptance probability is 1 inside the set and 0
outside.  Then the variances from :math:`\sigma_j^{-2} \sim \Gamma(\alpha + n_j/2,
\beta + \tfrac12\sum_{z_i=j}(y_i-\mu_j)^2)`;

(c) allocations :math:`P(z_i = j) \propto w_j N(y_i \mid \mu_j, \sigma_j^2)`;

(d) :math:`\beta \sim \Gamma(g + k\alpha, h + \sum_j \sigma_j^{-2})`;

(e) split (probability :math:`b_k`) or merge (:math:`d_k = 1 - b_k`);

(f) birth (:math:`b_k`) or death (:math:`d_k`) of an empty component.

:math:`b_1 = 1`, :math:`b_{k_{max}} = 0`, otherwise :math:`b_k = d_k = 1/2`.

Split and merge (e)
-------------------
*Merge* picks one of the :math:`k-1` adjacent pairs :math:`(j_1, j_2 = j_1+1)`
uniformly and replaces it by one component that keeps the zeroth, first and second
moments:

.. math::
   w = w_1 + w_2,\quad w\mu = w_1\mu_1 + w_2\mu_2,\quad
   w(\mu^2 + \sigma^2) = w_1(\mu_1^2 + \sigma_1^2) + w_2(\mu_2^2 + \sigma_2^2),

and gives it all the points of the pair.  *Split* is its inverse: it picks one of the
:math:`k` components uniformly, draws :math:`u_1, u_2 \sim \mathrm{Be}(2,2)`,
:math:`u_3 \sim \mathrm{Be}(1,1)` and sets

.. math::
   w_1 = w u_1,\ w_2 = w(1-u_1),\quad
   \mu_1 = \mu - u_2\sigma\sqrt{w_2/w_1},\ \mu_2 = \mu + u_2\sigma\sqrt{w_1/w_2},\\
   \sigma_1^2 = u_3(1-u_2^2)\sigma^2 w/w_1,\ \sigma_2^2 = (1-u_3)(1-u_2^2)\sigma^2 w/w_2,

which keeps the three moments.  The split is rejected at once unless the two new
means are *adjacent* (no other :math:`\mu_l` in :math:`[\mu_1, \mu_2]`): only then
can the merge, which joins adjacent pairs only, undo it, so the pair of moves is a
bijection between (state with :math:`k`, component, :math:`u`) and (state with
:math:`k+1`, adjacent pair).  The points of the split component go to
:math:`j_1` or :math:`j_2` one by one with probability proportional to
:math:`w_{j}N(y_i\mid\mu_{j},\sigma^2_{j})`, :math:`j\in\{j_1,j_2\}`; the product of the
probabilities of the choices made is :math:`P_{alloc}`.

The split is accepted with probability :math:`\min(1, A)` and the merge with
:math:`\min(1, 1/A)`, :math:`A` evaluated at the split/merged pair, where (R&G eq. 11)
:math:`A` is the product of

* likelihood ratio: :math:`\prod_{z_i=j_1}N(y_i\mid\mu_1,\sigma_1^2)
  \prod_{z_i=j_2}N(y_i\mid\mu_2,\sigma_2^2) / \prod_{z_i\in\{j_1,j_2\}}N(y_i\mid\mu,\sigma^2)`;
* prior ratio, term by term (new over old):
  :math:`p(k+1)/p(k)` (= 1 here);
  weights and allocations: :math:`w_1^{\delta-1+l_1}w_2^{\delta-1+l_2} /
  \big(w^{\delta-1+l_1+l_2} B(\delta, k\delta)\big)` (the Dirichlet normalisers
  :math:`\Gamma((k+1)\delta)/\Gamma(\delta)^{k+1}` over :math:`\Gamma(k\delta)/\Gamma(\delta)^k`
  give :math:`1/B(\delta, k\delta)`; :math:`l_1, l_2` are the numbers of points given to
  the two new components);
  means: :math:`(k+1)\sqrt{\kappa/2\pi}\exp\{-\tfrac\kappa2[(\mu_1-\xi)^2 + (\mu_2-\xi)^2
  - (\mu-\xi)^2]\}` - the factor :math:`(k+1) = (k+1)!/k!` is the ratio of the
  normalisers of the *ordered* priors;
  variances (densities of :math:`\sigma^2`): :math:`\beta^\alpha/\Gamma(\alpha)\,
  (\sigma_1^2\sigma_2^2/\sigma^2)^{-\alpha-1}\exp\{-\beta(\sigma_1^{-2}+\sigma_2^{-2}
  -\sigma^{-2})\}`;
* proposal ratio: :math:`d_{k+1}/(b_k P_{alloc})` over the densities of the
  :math:`u`'s, :math:`g_{2,2}(u_1)g_{2,2}(u_2)g_{1,1}(u_3)`  (the :math:`1/k` for choosing
  the component to split and the :math:`1/k` for choosing one of the :math:`k` adjacent
  pairs of the bigger model cancel);
* Jacobian of :math:`(w,\mu,\sigma^2,u_1,u_2,u_3)\mapsto(w_1,w_2,\mu_1,\mu_2,
  \sigma^2_1,\sigma^2_2)`:
  :math:`w|\mu_1-\mu_2|\sigma_1^2\sigma_2^2 / \big(u_2(1-u_2^2)u_3(1-u_3)\sigma^2\big)`
  (checked numerically in the tests).

Birth and death (f)
-------------------
*Birth* draws :math:`w^* \sim \mathrm{Be}(1,k)`, :math:`\mu^* \sim N(\xi,\kappa^{-1})`,
:math:`\sigma^{*-2} \sim \Gamma(\alpha,\beta)`, rescales the old weights by
:math:`1-w^*` and inserts the new, empty, component where its mean belongs in the
order.  *Death* picks one of the :math:`k_0` empty components uniformly, removes it
and rescales the weights by :math:`1/(1-w^*)`.  With :math:`k` and :math:`k_0` the
numbers of components and of empty components *before the birth*, the birth's

.. math::
   A = \frac{p(k+1)}{p(k)}\,\frac{w^{*\,\delta-1}(1-w^*)^{n+k(\delta-1)}}{B(k\delta,\delta)}
       \,(k+1)\,\frac{d_{k+1}}{(k_0+1)\,b_k}\,\frac{1}{g_{1,k}(w^*)}\,(1-w^*)^{k-1}.

The :math:`(1-w^*)^n` is the allocations' prior (every point's weight shrinks), the
:math:`(k+1)` is again the ratio of the ordered-prior normalisers; the prior
densities of :math:`\mu^*, \sigma^*` cancel against their proposal densities;
:math:`(1-w^*)^{k-1}` is the Jacobian of :math:`(w_1..w_{k-1}, w^*) \mapsto
(w_1(1-w^*), .., w_{k-1}(1-w^*), w^*)` on the simplex (the :math:`k`-th old weight is
not free).  That exponent :math:`k-1` is the 1998 correction's form (it is also what
Green's Nmix uses).  Death is accepted with :math:`\min(1, 1/A)`.

Implementation
--------------
The state lives in fixed-size arrays of length ``k_max`` (components in increasing
order of :math:`\mu`) and two buffers; a trans-dimensional move writes its proposal
into the other buffer and "accepts" by swapping the buffer index, so a rejected
move leaves the state untouched.  Each move is a compiled function of
``(rng, state)`` returning the (possibly new) buffer index and an info record
``(move id, accepted, log acceptance ratio)``.  One compiled call runs many sweeps;
the random numbers come from the chain's ``numpy.random.Generator`` passed into
the compiled code (Numba >= 0.56 draws from it; the stream is NumPy's own), so
``sample(seed=s)`` is reproducible and chain ``c`` is independent of the number of
processes.

``prior_only=True`` switches the likelihood off (every data term is multiplied by
0): the sampler must then reproduce the prior, which the tests check.
"""

from __future__ import annotations

from samplers.families.normal1d.chain import (  # noqa: F401
    run_chain,
    sample,
)
from samplers.families.normal1d.data import (  # noqa: F401
    read_data,
)
from samplers.families.normal1d.geweke import (  # noqa: F401
    GEWEKE_STATS,
    draw_prior,
    geweke_marginal,
    geweke_successive,
)
from samplers.families.normal1d.layout import (  # noqa: F401
    BUG_BIRTH_JACOBIAN,
    BUG_NO_ORDER_FACTOR,
    MOVE_ALLOC,
    MOVE_BETA,
    MOVE_BIRTH,
    MOVE_DEATH,
    MOVE_MEANS,
    MOVE_MERGE,
    MOVE_NAMES,
    MOVE_SPLIT,
    MOVE_VARIANCES,
    MOVE_WEIGHTS,
)
from samplers.families.normal1d.priors import (  # noqa: F401
    Normal1dPriors,
)
from samplers.families.normal1d.result import (  # noqa: F401
    SCHEMA,
    Rj1dResult,
)
from samplers.families.normal1d.wrappers import (  # noqa: F401
    birth_log_ratio,
    merge_transform,
    split_log_ratio,
    split_transform,
)

__all__ = [
    "MOVE_NAMES",
    "Normal1dPriors",
    "Rj1dResult",
    "read_data",
    "run_chain",
    "sample",
    "draw_prior",
    "geweke_successive",
    "geweke_marginal",
    "split_transform",
    "merge_transform",
    "split_log_ratio",
    "birth_log_ratio",
]
