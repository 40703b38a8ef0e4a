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

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numba.core import types
from numba.extending import intrinsic

from bayesdock._jit import njit
from bayesdock.errors import InputError
from bayesdock.traces import ess, rhat
from samplers.chains import run_chains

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

SCHEMA = "bayesdock.rj1d/1"

# move ids (the info record's first field)
MOVE_WEIGHTS, MOVE_MEANS, MOVE_VARIANCES, MOVE_ALLOC, MOVE_BETA = 0, 1, 2, 3, 4
MOVE_SPLIT, MOVE_MERGE, MOVE_BIRTH, MOVE_DEATH = 5, 6, 7, 8
MOVE_NAMES = ("weights", "means", "variances", "allocations", "beta",
              "split", "merge", "birth", "death")

# testing only: deliberately broken variants, to show the checks can fail
BUG_NO_ORDER_FACTOR = 1   # drop the (k+1) ordered-prior factor in split and birth
BUG_BIRTH_JACOBIAN = 2    # use (1-w*)^k instead of (1-w*)^(k-1) in birth/death

_LOG2PI = math.log(2.0 * math.pi)
_LOG6 = math.log(6.0)

# number of statistics recorded per Geweke draw (see geweke_marginal)
GEWEKE_STATS = ("k", "k_empty", "mu_bar", "log_beta", "log_mean_prec", "y_bar", "w_first")


# --------------------------------------------------------------------------- input


def read_data(path) -> np.ndarray:
    """Read a text file of numbers.

    Values are separated by white space or commas.  A first line holding a single
    integer ``n`` is taken as the count when ``n`` values follow it; when it is
    followed by a different number of values, the file is an error unless every
    value in it is an integer (then the first line is read as data).

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    numpy.ndarray
        The values, float64, in file order.

    Raises
    ------
    bayesdock.errors.InputError
        Missing or unreadable file, no numbers, a token that is not a number, NaN or
        infinite values, a count that does not match, fewer than 2 values, or all
        values identical (R&G's priors need a positive range).
    """
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", p)
    if p.is_dir():
        raise InputError("is a directory, not a data file", p)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise InputError("not a text file of numbers", p) from None
    except OSError as e:
        raise InputError(f"cannot read file ({e.strerror or e})", p) from None

    lines = [ln.replace(",", " ").split() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise InputError("empty file: no numbers in it", p)
    tokens = [t for ln in lines for t in ln]
    vals = np.empty(len(tokens))
    for i, t in enumerate(tokens):
        try:
            vals[i] = float(t)
        except ValueError:
            raise InputError(f"value {i + 1} is not a number: {t[:30]!r}", p) from None
    bad = np.flatnonzero(~np.isfinite(vals))
    if bad.size:
        raise InputError(f"value {bad[0] + 1} is not finite: {tokens[bad[0]]!r}", p)

    first = lines[0]
    if len(first) == 1 and _is_int_literal(first[0]) and len(tokens) > 1:
        count = int(first[0])
        rest = vals[1:]
        if rest.size == count:
            vals = rest
        elif not all(_is_int_literal(t) for t in tokens):
            raise InputError(
                f"first line gives the count n = {count} but {rest.size} values follow", p)
    if vals.size < 2:
        raise InputError(f"need at least 2 values, found {vals.size}", p)
    if np.ptp(vals) == 0.0:
        raise InputError("all values are identical (the data range is 0)", p)
    return vals


def _is_int_literal(t: str) -> bool:
    return t.isdigit() or (len(t) > 1 and t[0] in "+" and t[1:].isdigit())


def _check_data(y) -> np.ndarray:
    y = np.ascontiguousarray(np.asarray(y, dtype=np.float64).ravel())
    if y.size < 2:
        raise InputError(f"need at least 2 data values, got {y.size}")
    if not np.all(np.isfinite(y)):
        raise InputError("data contain NaN or infinite values")
    return y


# --------------------------------------------------------------------------- priors


@dataclass(frozen=True)
class Normal1dPriors:
    """Hyperparameters of R&G's model.

    The field defaults are R&G's defaults for data of range 1 centred on 0; use
    :meth:`from_data` for their data-based defaults.

    Parameters
    ----------
    xi : float
        Prior mean of the component means.
    kappa : float
        Prior precision of the component means (R&G: :math:`1/R^2`).
    alpha : float
        Shape of the gamma prior of each component precision.
    g, h : float
        Shape and rate of the gamma prior of :math:`\\beta` (R&G: 0.2 and
        :math:`10/R^2`).
    delta : float
        Dirichlet parameter of the weights.
    k_max : int
        Largest number of components; ``k`` is uniform on ``1..k_max``.
    var_floor : float
        Lower end of the support of the component variances (default
        :math:`10^{-100}R^2`).  Not one of R&G's parameters: a purely numerical
        bound.  Data with ties make R&G's posterior improper (a component holding
        only tied values can let its variance and :math:`\beta` run to 0), and the
        bound keeps such chains finite.  The prior mass it cuts off is below
        :math:`10^{-19}` (:math:`\beta` would have to be below about
        :math:`10^{-98}R^2`), so for ordinary data it changes nothing.
    """

    xi: float = 0.0
    kappa: float = 1.0
    alpha: float = 2.0
    g: float = 0.2
    h: float = 10.0
    delta: float = 1.0
    k_max: int = 30
    var_floor: float = 1e-100

    @classmethod
    def from_data(cls, y, **overrides) -> "Normal1dPriors":
        """R&G's default priors for data ``y``, with optional overrides.

        Parameters
        ----------
        y : array_like
            The data; ``xi`` is its midrange, ``kappa = 1/R**2``, ``h = 10/R**2``.
        **overrides
            Any field, e.g. ``k_max=20``.

        Returns
        -------
        Normal1dPriors
        """
        y = _check_data(y)
        lo, hi = float(np.min(y)), float(np.max(y))
        r = hi - lo
        if not r > 0:
            raise InputError("all data values are identical (the data range is 0)")
        base = dict(xi=0.5 * (lo + hi), kappa=1.0 / r**2, alpha=2.0, g=0.2, h=10.0 / r**2,
                    delta=1.0, k_max=30, var_floor=1e-100 * r**2)
        unknown = set(overrides) - set(base)
        if unknown:
            raise TypeError(f"unknown prior fields: {sorted(unknown)}")
        base.update(overrides)
        return cls(**base)

    def validate(self) -> "Normal1dPriors":
        """Check the values; raise :class:`~bayesdock.errors.InputError` if bad.

        Returns
        -------
        Normal1dPriors
            ``self``.
        """
        for name in ("kappa", "alpha", "g", "h", "delta", "var_floor"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"prior {name} must be positive and finite, got {v!r}")
        if not np.isfinite(self.xi):
            raise InputError(f"prior xi must be finite, got {self.xi!r}")
        if int(self.k_max) != self.k_max or not 1 <= self.k_max <= 1000:
            raise InputError(f"k_max must be an integer in 1..1000, got {self.k_max!r}")
        return self

    def as_array(self) -> np.ndarray:
        """``[xi, kappa, alpha, g, h, delta, var_floor]`` as float64 (the kernels' layout)."""
        return np.array([self.xi, self.kappa, self.alpha, self.g, self.h, self.delta,
                         self.var_floor], dtype=np.float64)


# --------------------------------------------------------------------------- kernels
#
# State: buffers c in {0, 1} of
#   W[c, :k], MU[c, :k], V[c, :k]  weights, means (increasing), variances
#   Z[c, :n]                       allocations (0-based component index)
#   NJ[c, :k]                      counts per component
#   K[c]                           number of components
# and the scalar beta.  P = [xi, kappa, alpha, g, h, delta, var_floor].


@njit
def _b_k(k, kmax):
    """Probability of proposing split / birth at k components."""
    if k >= kmax:
        return 0.0
    if k <= 1:
        return 1.0
    return 0.5


@njit
def _log_beta_fn(a, b):
    return math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)


@njit
def _split_log_ratio(k, w0, m0, v0, w1, m1, v1, w2, m2, v2, u1, u2, u3,
                     l1, l2, loglik_ratio, log_palloc, beta, P, kmax, flags):
    """log A of R&G eq. (11): split of one of k components into two (k -> k+1)."""
    xi, kappa, alpha, delta = P[0], P[1], P[2], P[5]
    lr = loglik_ratio
    # p(k+1)/p(k) = 1 (uniform prior on k)
    # weights (Dirichlet) and allocations
    lr += (delta - 1.0) * math.log(w1 * w2 / w0) - _log_beta_fn(delta, k * delta)
    lr += l1 * math.log(w1 / w0) + l2 * math.log(w2 / w0)
    # means: ordered-prior normaliser ratio (k+1)!/k! and the normal densities
    if not (flags & 1):
        lr += math.log(k + 1.0)
    lr += 0.5 * math.log(kappa / (2.0 * math.pi)) - 0.5 * kappa * (
        (m1 - xi) ** 2 + (m2 - xi) ** 2 - (m0 - xi) ** 2)
    # variances: densities of sigma^2 under 1/sigma^2 ~ Gamma(alpha, beta)
    lv0, lv1, lv2 = math.log(v0), math.log(v1), math.log(v2)
    lr += alpha * math.log(beta) - math.lgamma(alpha) - (alpha + 1.0) * (lv1 + lv2 - lv0)
    lr -= beta * (1.0 / v1 + 1.0 / v2 - 1.0 / v0)
    # proposal: d_{k+1} / (b_k P_alloc g22(u1) g22(u2) g11(u3))
    bk = _b_k(k, kmax)
    lr += math.log((1.0 - _b_k(k + 1, kmax)) / bk) - log_palloc
    lr -= 2.0 * _LOG6 + math.log(u1 * (1.0 - u1)) + math.log(u2 * (1.0 - u2))
    # Jacobian
    lr += math.log(w0 * abs(m2 - m1)) + lv1 + lv2 - lv0
    lr -= math.log(u2 * (1.0 - u2 * u2) * u3 * (1.0 - u3))
    return lr


@njit
def _birth_log_ratio(k, k0, wstar, n, P, kmax, flags):
    """log A for the birth of an empty component at k components, k0 of them empty."""
    delta = P[5]
    lr = (delta - 1.0) * math.log(wstar) + (n + k * (delta - 1.0)) * math.log1p(-wstar)
    lr -= _log_beta_fn(k * delta, delta)
    if not (flags & 1):
        lr += math.log(k + 1.0)
    lr += math.log((1.0 - _b_k(k + 1, kmax)) / (_b_k(k, kmax) * (k0 + 1.0)))
    # proposal density of w*: g_{1,k}(w) = k (1-w)^(k-1)
    lr -= math.log(k) + (k - 1.0) * math.log1p(-wstar)
    # Jacobian (1-w*)^(k-1)
    if flags & 2:
        lr += k * math.log1p(-wstar)
    else:
        lr += (k - 1.0) * math.log1p(-wstar)
    return lr


@intrinsic
def _i64_bits_as_f64(typingctx, x):
    """Reinterpret the bits of an int64 as a float64 (vectorisable)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return sig, codegen


_INV_LN2 = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10


@njit
def _exp_nonpos(x):
    """exp(x) for x <= 0, branch-free so that loops over it vectorise.

    Cody-Waite reduction x = n ln2 + r, |r| <= ln2/2, a degree-13 Taylor polynomial
    for exp(r) and 2^n built from its bits.  Relative error below 2e-15 against
    ``math.exp``; 0 for x < -708 (where exp(x) < 1e-307: these are probabilities
    relative to the largest one, which is 1).
    """
    xc = max(x, -708.0)
    nf = math.floor(xc * _INV_LN2 + 0.5)
    r = (xc - nf * _LN2_HI) - nf * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    res = p * _i64_bits_as_f64((np.int64(nf) + 1023) << 52)
    return res if x >= -708.0 else 0.0


@njit
def _gibbs_weights(rng, c, W, NJ, K, delta):
    k = K[c]
    s = 0.0
    for j in range(k):
        g = rng.standard_gamma(delta + NJ[c, j])
        W[c, j] = g
        s += g
    if s > 0.0:
        for j in range(k):
            W[c, j] /= s
    return MOVE_WEIGHTS, True, 0.0


@njit
def _gibbs_means(rng, c, y, lik, W, MU, V, Z, NJ, K, xi, kappa, work):
    """Draw all means from their unrestricted conditionals; keep iff still ordered."""
    k = K[c]
    n = y.shape[0]
    sums = work[0]
    prop = work[1]
    for j in range(k):
        sums[j] = 0.0
    for i in range(n):
        sums[Z[c, i]] += y[i]
    for j in range(k):
        ip = lik / V[c, j]
        prec = ip * NJ[c, j] + kappa
        m = (ip * sums[j] + kappa * xi) / prec
        prop[j] = m + rng.standard_normal() / math.sqrt(prec)
    ok = True
    for j in range(1, k):
        if not prop[j] > prop[j - 1]:
            ok = False
            break
    if ok:
        for j in range(k):
            MU[c, j] = prop[j]
        return MOVE_MEANS, True, 0.0
    return MOVE_MEANS, False, -np.inf


@njit
def _gibbs_variances(rng, c, y, lik, MU, V, Z, NJ, K, alpha, beta, vmin, work):
    """Variances from their conditionals; a draw below ``vmin`` (outside the
    support) is rejected and the old value kept."""
    k = K[c]
    n = y.shape[0]
    ss = work[0]
    for j in range(k):
        ss[j] = 0.0
    for i in range(n):
        j = Z[c, i]
        d = y[i] - MU[c, j]
        ss[j] += d * d
    sp = 0.0                             # sum of precisions, for the beta step; summed
    for j in range(k):                   # here, in a loop with draws, in a fixed order
        v = (beta + lik * 0.5 * ss[j]) / rng.standard_gamma(alpha + lik * 0.5 * NJ[c, j])
        if v >= vmin:
            V[c, j] = v
        sp += 1.0 / V[c, j]
    return MOVE_VARIANCES, True, sp


@njit
def _gibbs_alloc(rng, c, y, lik, W, MU, V, Z, NJ, K, work, Q):
    """Allocation Gibbs step; returns (move id, True, observed-data log-likelihood).

    The log-likelihood at the current (w, mu, sigma) comes from the same
    normalisers, so it is free.  Laid out component-major in ``Q`` (k_max, n) so
    that the loops over points vectorise (with :func:`_exp_nonpos`).
    """
    k = K[c]
    n = y.shape[0]
    a = work[0]
    b = work[1]
    mu = MU[c]
    w = W[c]
    v = V[c]
    z = Z[c]
    nj = NJ[c]
    mx = work[3]
    for j in range(k):
        a[j] = math.log(w[j]) - 0.5 * math.log(v[j])
        b[j] = 0.5 / v[j]
        nj[j] = 0
    for i in range(n):
        mx[i] = -np.inf
    for j in range(k):
        aj = a[j]
        bj = b[j]
        mj = mu[j]
        qj = Q[j]
        for i in range(n):
            d = y[i] - mj
            q = aj - bj * d * d
            qj[i] = q
            mx[i] = max(mx[i], q)
    for j in range(k):
        qj = Q[j]
        for i in range(n):
            qj[i] = _exp_nonpos(qj[i] - mx[i])
    for j in range(1, k):
        qj = Q[j]
        qp = Q[j - 1]
        for i in range(n):
            qj[i] += qp[i]               # cumulative over components
    # The log-likelihood is summed inside the (never vectorised) sampling loop so
    # that its summation order is fixed.  Every Q[k-1, i] lies in [1, k], so
    # products of 128 of them stay far below overflow: one log per 128 points.
    ll = 0.0
    pr = 1.0
    ql = Q[k - 1]
    cum = work[2]
    s = 0.0
    if lik == 0.0:                       # prior only: P(z_i = j) = w_j
        for j in range(k):
            s += w[j]
            cum[j] = s
    for i in range(n):
        if lik == 0.0:
            u = rng.random() * s
            jj = 0
            while jj < k - 1 and cum[jj] <= u:
                jj += 1
        else:
            u = rng.random() * ql[i]
            jj = 0
            while jj < k - 1 and Q[jj, i] <= u:
                jj += 1
        z[i] = jj
        nj[jj] += 1
        ll += mx[i]
        pr *= ql[i]
        if (i & 127) == 127:
            ll += math.log(pr)
            pr = 1.0
    ll += math.log(pr)
    return MOVE_ALLOC, True, ll - 0.5 * n * _LOG2PI


@njit
def _gibbs_beta(rng, k, sum_prec, alpha, g, h):
    return rng.standard_gamma(g + k * alpha) / (h + sum_prec)


@njit
def _pair_terms(yi, lw1, m1, h1, lv1, lw2, m2, h2, lv2, m0, h0, lv0, lik):
    """For one point of a split/merged pair: log P(z = first | pair), the log of
    the log-probability difference, and the two log-likelihood ratios.

    ``h = 1/(2 sigma^2)``, ``lv = log(sigma^2)/2``.  Returns
    ``(t, lp1, lr1, lr2)``: ``t = q2 - q1`` with ``q = log w + lik * log N``,
    ``lp1 = log P(first) = -softplus(t)``, ``lr1/lr2`` = log N(y | new) - log N(y | merged).
    """
    d1 = yi - m1
    d2 = yi - m2
    d0 = yi - m0
    g0 = -lv0 - h0 * d0 * d0
    g1 = -lv1 - h1 * d1 * d1
    g2 = -lv2 - h2 * d2 * d2
    t = (lw2 + lik * g2) - (lw1 + lik * g1)
    sp = max(t, 0.0) + math.log1p(math.exp(-abs(t)))
    return t, -sp, g1 - g0, g2 - g0


@njit
def _split(rng, c, y, lik, P, kmax, beta, W, MU, V, Z, NJ, K, flags):
    """Split move; returns (buffer, move id, accepted, log A)."""
    s = 1 - c
    k = K[c]
    n = y.shape[0]
    j = min(int(rng.random() * k), k - 1)
    w0, m0, v0 = W[c, j], MU[c, j], V[c, j]
    u1 = rng.beta(2.0, 2.0)
    u2 = rng.beta(2.0, 2.0)
    u3 = rng.beta(1.0, 1.0)
    w1 = w0 * u1
    w2 = w0 * (1.0 - u1)
    m1 = m0 - u2 * math.sqrt(v0 * w2 / w1)
    m2 = m0 + u2 * math.sqrt(v0 * w1 / w2)
    if (j > 0 and not MU[c, j - 1] < m1) or (j < k - 1 and not m2 < MU[c, j + 1]):
        return c, MOVE_SPLIT, False, -np.inf        # not adjacent: no reverse merge
    f = (1.0 - u2 * u2) * v0 * w0
    v1 = u3 * f / w1
    v2 = (1.0 - u3) * f / w2
    if not (w1 > 0.0 and w2 > 0.0 and v1 >= P[6] and v2 >= P[6] and m2 > m1):
        return c, MOVE_SPLIT, False, -np.inf        # numerically degenerate draw
    # the proposal, in buffer s
    for jj in range(j):
        W[s, jj] = W[c, jj]
        MU[s, jj] = MU[c, jj]
        V[s, jj] = V[c, jj]
        NJ[s, jj] = NJ[c, jj]
    for jj in range(j + 1, k):
        W[s, jj + 1] = W[c, jj]
        MU[s, jj + 1] = MU[c, jj]
        V[s, jj + 1] = V[c, jj]
        NJ[s, jj + 1] = NJ[c, jj]
    W[s, j], MU[s, j], V[s, j] = w1, m1, v1
    W[s, j + 1], MU[s, j + 1], V[s, j + 1] = w2, m2, v2
    lw1 = math.log(w1)
    lw2 = math.log(w2)
    h0, h1, h2 = 0.5 / v0, 0.5 / v1, 0.5 / v2
    lv0, lv1, lv2 = 0.5 * math.log(v0), 0.5 * math.log(v1), 0.5 * math.log(v2)
    l1 = 0
    l2 = 0
    llr = 0.0
    lpa = 0.0
    for i in range(n):
        zi = Z[c, i]
        if zi < j:
            Z[s, i] = zi
        elif zi > j:
            Z[s, i] = zi + 1
        else:
            t, lp1, r1, r2 = _pair_terms(y[i], lw1, m1, h1, lv1, lw2, m2, h2, lv2,
                                         m0, h0, lv0, lik)
            if math.log(rng.random()) < lp1:
                Z[s, i] = j
                l1 += 1
                lpa += lp1
                llr += lik * r1
            else:
                Z[s, i] = j + 1
                l2 += 1
                lpa += lp1 + t
                llr += lik * r2
    NJ[s, j] = l1
    NJ[s, j + 1] = l2
    la = _split_log_ratio(k, w0, m0, v0, w1, m1, v1, w2, m2, v2, u1, u2, u3,
                          l1, l2, llr, lpa, beta, P, kmax, flags)
    if math.log(rng.random()) < la:
        K[s] = k + 1
        return s, MOVE_SPLIT, True, la
    return c, MOVE_SPLIT, False, la


@njit
def _merge(rng, c, y, lik, P, kmax, beta, W, MU, V, Z, NJ, K, flags):
    """Merge move; returns (buffer, move id, accepted, log A_merge = -log A_split)."""
    s = 1 - c
    k = K[c]
    n = y.shape[0]
    j = min(int(rng.random() * (k - 1)), k - 2)
    w1, m1, v1 = W[c, j], MU[c, j], V[c, j]
    w2, m2, v2 = W[c, j + 1], MU[c, j + 1], V[c, j + 1]
    w0 = w1 + w2
    m0 = (w1 * m1 + w2 * m2) / w0
    v0 = w1 * w2 * ((m2 - m1) / w0) ** 2 + (w1 * v1 + w2 * v2) / w0
    u1 = w1 / w0
    u2 = (m2 - m1) * math.sqrt(w1 * w2 / v0) / w0
    u3 = w1 * v1 / (w1 * v1 + w2 * v2)
    if not (0.0 < u1 < 1.0 and 0.0 < u2 < 1.0 and 0.0 < u3 < 1.0 and v0 > 0.0):
        return c, MOVE_MERGE, False, -np.inf        # numerically degenerate pair
    for jj in range(j):
        W[s, jj] = W[c, jj]
        MU[s, jj] = MU[c, jj]
        V[s, jj] = V[c, jj]
        NJ[s, jj] = NJ[c, jj]
    for jj in range(j + 2, k):
        W[s, jj - 1] = W[c, jj]
        MU[s, jj - 1] = MU[c, jj]
        V[s, jj - 1] = V[c, jj]
        NJ[s, jj - 1] = NJ[c, jj]
    W[s, j], MU[s, j], V[s, j] = w0, m0, v0
    l1 = NJ[c, j]
    l2 = NJ[c, j + 1]
    NJ[s, j] = l1 + l2
    lw1 = math.log(w1)
    lw2 = math.log(w2)
    h0, h1, h2 = 0.5 / v0, 0.5 / v1, 0.5 / v2
    lv0, lv1, lv2 = 0.5 * math.log(v0), 0.5 * math.log(v1), 0.5 * math.log(v2)
    llr = 0.0
    lpa = 0.0
    for i in range(n):
        zi = Z[c, i]
        if zi < j:
            Z[s, i] = zi
        elif zi > j + 1:
            Z[s, i] = zi - 1
        else:
            Z[s, i] = j
            t, lp1, r1, r2 = _pair_terms(y[i], lw1, m1, h1, lv1, lw2, m2, h2, lv2,
                                         m0, h0, lv0, lik)
            if zi == j:
                lpa += lp1
                llr += lik * r1
            else:
                lpa += lp1 + t
                llr += lik * r2
    la = -_split_log_ratio(k - 1, w0, m0, v0, w1, m1, v1, w2, m2, v2, u1, u2, u3,
                           l1, l2, llr, lpa, beta, P, kmax, flags)
    if math.log(rng.random()) < la:
        K[s] = k - 1
        return s, MOVE_MERGE, True, la
    return c, MOVE_MERGE, False, la


@njit
def _split_merge(rng, c, y, lik, P, kmax, beta, W, MU, V, Z, NJ, K, flags):
    if rng.random() < _b_k(K[c], kmax):
        return _split(rng, c, y, lik, P, kmax, beta, W, MU, V, Z, NJ, K, flags)
    return _merge(rng, c, y, lik, P, kmax, beta, W, MU, V, Z, NJ, K, flags)


@njit
def _birth_death(rng, c, y, P, kmax, beta, W, MU, V, Z, NJ, K, flags):
    """Birth or death of an empty component; returns (buffer, move id, accepted, log A)."""
    s = 1 - c
    k = K[c]
    n = y.shape[0]
    xi, kappa, alpha = P[0], P[1], P[2]
    k0 = 0
    for j in range(k):
        if NJ[c, j] == 0:
            k0 += 1
    if rng.random() < _b_k(k, kmax):
        ws = rng.beta(1.0, float(k))
        ms = xi + rng.standard_normal() / math.sqrt(kappa)
        vs = beta / rng.standard_gamma(alpha)
        if not (0.0 < ws < 1.0 and vs >= P[6]):
            return c, MOVE_BIRTH, False, -np.inf
        la = _birth_log_ratio(k, k0, ws, n, P, kmax, flags)
        if not math.log(rng.random()) < la:
            return c, MOVE_BIRTH, False, la
        pos = 0
        while pos < k and MU[c, pos] < ms:
            pos += 1
        sc = 1.0 - ws
        for jj in range(k):
            t = jj if jj < pos else jj + 1
            W[s, t] = W[c, jj] * sc
            MU[s, t] = MU[c, jj]
            V[s, t] = V[c, jj]
            NJ[s, t] = NJ[c, jj]
        W[s, pos], MU[s, pos], V[s, pos], NJ[s, pos] = ws, ms, vs, 0
        for i in range(n):
            zi = Z[c, i]
            Z[s, i] = zi if zi < pos else zi + 1
        K[s] = k + 1
        return s, MOVE_BIRTH, True, la
    # death
    if k0 == 0:
        return c, MOVE_DEATH, False, -np.inf
    r = min(int(rng.random() * k0), k0 - 1)
    pos = -1
    for j in range(k):
        if NJ[c, j] == 0:
            if r == 0:
                pos = j
                break
            r -= 1
    ws = W[c, pos]
    la = -_birth_log_ratio(k - 1, k0 - 1, ws, n, P, kmax, flags)
    if not math.log(rng.random()) < la:
        return c, MOVE_DEATH, False, la
    sc = 1.0 / (1.0 - ws)
    for jj in range(k):
        if jj == pos:
            continue
        t = jj if jj < pos else jj - 1
        W[s, t] = W[c, jj] * sc
        MU[s, t] = MU[c, jj]
        V[s, t] = V[c, jj]
        NJ[s, t] = NJ[c, jj]
    for i in range(n):
        zi = Z[c, i]
        Z[s, i] = zi if zi < pos else zi - 1
    K[s] = k - 1
    return s, MOVE_DEATH, True, la


@njit
def _run_sweeps(rng, y, P, kmax, lik, flags, n_sweeps, offset,
                W, MU, V, Z, NJ, K, cur, beta, work, Q,
                out_k, out_k0, out_ll, out_beta, out_mubar, out_prec,
                out_move, out_acc, out_loga):
    """Run ``n_sweeps`` sweeps, recording sweep ``t`` at row ``offset + t``.

    Returns the final buffer index and beta (the state lives in the arrays).
    """
    xi, kappa, alpha, g, h, delta = P[0], P[1], P[2], P[3], P[4], P[5]
    for t in range(n_sweeps):
        r = offset + t
        _gibbs_weights(rng, cur, W, NJ, K, delta)                                   # (a)
        _, acc_mu, _ = _gibbs_means(rng, cur, y, lik, W, MU, V, Z, NJ, K, xi, kappa, work)
        _, _, sp = _gibbs_variances(rng, cur, y, lik, MU, V, Z, NJ, K, alpha, beta, P[6],
                                    work)                                          # (b)
        _, _, ll = _gibbs_alloc(rng, cur, y, lik, W, MU, V, Z, NJ, K, work, Q)         # (c)
        beta = _gibbs_beta(rng, K[cur], sp, alpha, g, h)                            # (d)
        out_acc[r, 0] = acc_mu
        if kmax > 1:
            cur, mv, acc, la = _split_merge(rng, cur, y, lik, P, kmax, beta,
                                            W, MU, V, Z, NJ, K, flags)              # (e)
            out_move[r, 0] = mv
            out_acc[r, 1] = acc
            out_loga[r, 0] = la
            cur, mv, acc, la = _birth_death(rng, cur, y, P, kmax, beta,
                                            W, MU, V, Z, NJ, K, flags)              # (f)
            out_move[r, 1] = mv
            out_acc[r, 2] = acc
            out_loga[r, 1] = la
        else:
            out_move[r, 0] = -1
            out_move[r, 1] = -1
            out_loga[r, 0] = np.nan
            out_loga[r, 1] = np.nan
        k = K[cur]
        k0 = 0
        mb = 0.0
        pr = 0.0
        for j in range(k):
            if NJ[cur, j] == 0:
                k0 += 1
            mb += MU[cur, j]
            pr += 1.0 / V[cur, j]
        out_k[r] = k
        out_k0[r] = k0
        out_ll[r] = ll
        out_beta[r] = beta
        out_mubar[r] = mb / k
        out_prec[r] = pr
    return cur, beta


@njit
def _init_state(rng, y, P, lik, W, MU, V, Z, NJ, K):
    """R&G / Nmix start: k = 1, all points in it, beta = g/h, then mu, sigma from
    their conditionals.  Returns beta."""
    n = y.shape[0]
    xi, kappa, alpha, g, h = P[0], P[1], P[2], P[3], P[4]
    beta = g / h
    K[0] = 1
    K[1] = 1
    W[0, 0] = 1.0
    NJ[0, 0] = n
    for i in range(n):
        Z[0, i] = 0
    s = 0.0
    for i in range(n):
        s += y[i]
    v0 = beta / alpha
    prec = lik * n / v0 + kappa
    MU[0, 0] = (lik * s / v0 + kappa * xi) / prec + rng.standard_normal() / math.sqrt(prec)
    ss = 0.0
    for i in range(n):
        ss += (y[i] - MU[0, 0]) ** 2
    V[0, 0] = max(P[6], (beta + lik * 0.5 * ss) / rng.standard_gamma(alpha + lik * 0.5 * n))
    return beta


@njit
def _draw_prior_state(rng, n, P, kmax, c, W, MU, V, Z, NJ, K, y):
    """Draw (k, w, mu, sigma^2, beta, z) from the prior and y | z, theta; returns beta.

    The target is R&G's joint density restricted to sigma_j^2 >= var_floor, so a
    draw with a variance below the floor is discarded whole (practically never).
    """
    xi, kappa, alpha, g, h, delta, vmin = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    while True:
        k = min(1 + int(rng.random() * kmax), kmax)
        K[c] = k
        s = 0.0
        for j in range(k):
            W[c, j] = rng.standard_gamma(delta)
            s += W[c, j]
        for j in range(k):
            W[c, j] /= s
            MU[c, j] = xi + rng.standard_normal() / math.sqrt(kappa)
        MU[c, :k] = np.sort(MU[c, :k])
        beta = rng.standard_gamma(g) / h
        ok = True
        for j in range(k):
            V[c, j] = beta / rng.standard_gamma(alpha)
            NJ[c, j] = 0
            if not V[c, j] >= vmin:
                ok = False
        if ok:
            break
    for i in range(n):
        u = rng.random()
        acc = 0.0
        jj = k - 1
        for j in range(k):
            acc += W[c, j]
            if u < acc:
                jj = j
                break
        Z[c, i] = jj
        NJ[c, jj] += 1
        y[i] = MU[c, jj] + math.sqrt(V[c, jj]) * rng.standard_normal()
    return beta


@njit
def _geweke_stats(c, y, W, MU, V, NJ, K, beta, out, r):
    k = K[c]
    n = y.shape[0]
    k0 = 0
    mb = 0.0
    pr = 0.0
    for j in range(k):
        if NJ[c, j] == 0:
            k0 += 1
        mb += MU[c, j]
        pr += 1.0 / V[c, j]
    yb = 0.0
    for i in range(n):
        yb += y[i]
    out[r, 0] = k
    out[r, 1] = k0
    out[r, 2] = mb / k
    out[r, 3] = math.log(beta)
    out[r, 4] = math.log(pr / k)
    out[r, 5] = yb / n
    out[r, 6] = W[c, 0]


@njit
def _geweke_mc(rng, n, P, kmax, m, out):
    W = np.zeros((2, kmax))
    MU = np.zeros((2, kmax))
    V = np.ones((2, kmax))
    Z = np.zeros((2, n), dtype=np.int64)
    NJ = np.zeros((2, kmax), dtype=np.int64)
    K = np.ones(2, dtype=np.int64)
    y = np.zeros(n)
    for r in range(m):
        beta = _draw_prior_state(rng, n, P, kmax, 0, W, MU, V, Z, NJ, K, y)
        _geweke_stats(0, y, W, MU, V, NJ, K, beta, out, r)


@njit
def _geweke_sc(rng, n, P, kmax, m, sweeps_per_draw, flags, out):
    W = np.zeros((2, kmax))
    MU = np.zeros((2, kmax))
    V = np.ones((2, kmax))
    Z = np.zeros((2, n), dtype=np.int64)
    NJ = np.zeros((2, kmax), dtype=np.int64)
    K = np.ones(2, dtype=np.int64)
    y = np.zeros(n)
    work = np.zeros((4, max(kmax, n)))
    Q = np.zeros((kmax, n))
    ok = np.zeros(1, dtype=np.int16)
    ok0 = np.zeros(1, dtype=np.int16)
    oll = np.zeros(1)
    ob = np.zeros(1)
    omb = np.zeros(1)
    opr = np.zeros(1)
    omv = np.zeros((1, 2), dtype=np.int8)
    oac = np.zeros((1, 3), dtype=np.bool_)
    ola = np.zeros((1, 2))
    cur = 0
    beta = _draw_prior_state(rng, n, P, kmax, cur, W, MU, V, Z, NJ, K, y)
    for r in range(m):
        for _ in range(sweeps_per_draw):
            cur, beta = _run_sweeps(rng, y, P, kmax, 1.0, flags, 1, 0, W, MU, V, Z, NJ, K,
                                    cur, beta, work, Q, ok, ok0, oll, ob, omb, opr, omv, oac, ola)
        for i in range(n):
            j = Z[cur, i]
            y[i] = MU[cur, j] + math.sqrt(V[cur, j]) * rng.standard_normal()
        _geweke_stats(cur, y, W, MU, V, NJ, K, beta, out, r)


# --------------------------------------------------------------------------- Python API


def _new_state(n, kmax):
    return dict(
        W=np.zeros((2, kmax)), MU=np.zeros((2, kmax)), V=np.ones((2, kmax)),
        Z=np.zeros((2, n), dtype=np.int64), NJ=np.zeros((2, kmax), dtype=np.int64),
        K=np.ones(2, dtype=np.int64), work=np.zeros((4, max(kmax, n))),
        Q=np.zeros((kmax, n)),
    )


def run_chain(rng, y, sweeps, priors, *, prior_only=False, flags=0, report=None,
              chunk=5000) -> dict:
    """Run one chain of the compiled sampler from R&G's start (k = 1).

    Parameters
    ----------
    rng : numpy.random.Generator
        The chain's generator (advanced in place).
    y : ndarray
        Data, float64.
    sweeps : int
        Number of sweeps to run and record.
    priors : Normal1dPriors
    prior_only : bool
        Switch the likelihood off.
    flags : int
        Testing only: ``BUG_*`` bits select deliberately wrong variants.
    report : callable, optional
        Called with the number of sweeps just done, after each chunk.
    chunk : int
        Sweeps per compiled call (only the progress granularity; results do not
        depend on it).

    Returns
    -------
    dict
        Per-sweep traces ``k``, ``k_empty``, ``loglik``, ``beta``, ``mu_bar`` (mean of
        the means), ``sum_prec`` (sum of the precisions), ``move`` (sweeps, 2: the ids of
        moves (e) and (f)), ``accepted`` (sweeps, 3: means kept in order, (e), (f)),
        ``log_ratio`` (sweeps, 2: log acceptance ratios of (e) and (f)); the final
        state ``final`` (k, w, mu, sigma2, z, beta); ``seconds`` spent in compiled code.
    """
    y = _check_data(y)
    n = y.size
    kmax = int(priors.k_max)
    P = priors.as_array()
    lik = 0.0 if prior_only else 1.0
    st = _new_state(n, kmax)
    out = dict(
        k=np.zeros(sweeps, dtype=np.int16), k_empty=np.zeros(sweeps, dtype=np.int16),
        loglik=np.zeros(sweeps), beta=np.zeros(sweeps), mu_bar=np.zeros(sweeps),
        sum_prec=np.zeros(sweeps), move=np.zeros((sweeps, 2), dtype=np.int8),
        accepted=np.zeros((sweeps, 3), dtype=np.bool_), log_ratio=np.zeros((sweeps, 2)),
    )
    t0 = time.perf_counter()
    beta = _init_state(rng, y, P, lik, st["W"], st["MU"], st["V"], st["Z"], st["NJ"], st["K"])
    cur = 0
    done = 0
    chunk = max(1, int(chunk))
    while done < sweeps:
        m = min(chunk, sweeps - done)
        cur, beta = _run_sweeps(rng, y, P, kmax, lik, int(flags), m, done,
                                st["W"], st["MU"], st["V"], st["Z"], st["NJ"], st["K"],
                                cur, beta, st["work"], st["Q"],
                                out["k"], out["k_empty"], out["loglik"], out["beta"],
                                out["mu_bar"], out["sum_prec"], out["move"], out["accepted"],
                                out["log_ratio"])
        done += m
        if report is not None:
            report(m)
    out["seconds"] = time.perf_counter() - t0
    k = int(st["K"][cur])
    out["final"] = dict(k=k, w=st["W"][cur, :k].copy(), mu=st["MU"][cur, :k].copy(),
                        sigma2=st["V"][cur, :k].copy(), z=st["Z"][cur].copy(), beta=float(beta))
    return out


def _worker(rng, chain, task, report):
    return run_chain(rng, task["y"], task["sweeps"], task["priors"],
                     prior_only=task["prior_only"], flags=task["flags"], report=report)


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


def _rhat_k(kp, rhat):
    """R-hat of k; one chain is split into its two halves first (ArviZ needs 2)."""
    if kp.shape[0] == 1:
        half = kp.shape[1] // 2
        if half < 4:
            return float("nan")
        kp = np.stack([kp[0, :half], kp[0, half:2 * half]])
    return rhat(kp)


def sample(y, sweeps, burn, seed, chains=1, priors=None, progress=None, *,
           processes=None, prior_only=False, flags=0) -> Rj1dResult:
    """Sample R&G's posterior (or prior) of a univariate normal mixture with unknown k.

    Parameters
    ----------
    y : array_like
        Data (at least 2 finite values, not all equal when ``priors`` is None).
    sweeps : int
        Sweeps per chain, burn-in included.
    burn : int
        Sweeps discarded from each chain for the summaries (``0 <= burn < sweeps``).
    seed : int, None or SeedSequence
        Chain ``c`` uses ``default_rng(seed).spawn(chains)[c]``: the same seed gives
        the same result, whatever ``processes``.
    chains : int
    priors : Normal1dPriors, optional
        Default: :meth:`Normal1dPriors.from_data` (R&G's defaults).
    progress : bool, optional
        Progress bar (default: when stderr is a terminal).
    processes : int, optional
        Worker processes (default: one per core, at most ``chains``).
    prior_only : bool
        Switch the likelihood off (prior recovery checks).
    flags : int
        Testing only; 0 is the correct sampler.

    Returns
    -------
    Rj1dResult
    """
    t0 = time.perf_counter()
    y = _check_data(y)
    try:
        sweeps, burn, chains = int(sweeps), int(burn), int(chains)
    except (TypeError, ValueError):
        raise InputError("sweeps, burn and chains must be integers") from None
    if sweeps < 1:
        raise InputError(f"sweeps must be >= 1, got {sweeps}")
    if not 0 <= burn < sweeps:
        raise InputError(f"burn must be in 0..sweeps-1 (sweeps = {sweeps}), got {burn}")
    if chains < 1:
        raise InputError(f"chains must be >= 1, got {chains}")
    priors = (Normal1dPriors.from_data(y) if priors is None else priors).validate()
    task = dict(y=y, sweeps=sweeps, priors=priors, prior_only=bool(prior_only), flags=int(flags))
    outs = run_chains(_worker, task, seed=seed, chains=chains, processes=processes,
                      total_sweeps_per_chain=sweeps, progress=progress, desc="rj1d")

    def stack(key):
        return np.stack([o[key] for o in outs])

    k = stack("k")
    move, accd = stack("move"), stack("accepted")
    kp = k[:, burn:].astype(np.int64)
    counts = np.bincount(kp.ravel(), minlength=int(priors.k_max) + 1)
    total = kp.size
    kmax_seen = int(kp.max())
    k_post = {j: counts[j] / total for j in range(1, kmax_seen + 1)}
    mcse = {}
    for j, p in k_post.items():
        if 0.0 < p < 1.0:
            e = ess((kp == j).astype(float))
            mcse[j] = float(np.sqrt(p * (1 - p) / e)) if e > 0 else float("nan")
        else:
            mcse[j] = 0.0
    mv, ac = move[:, burn:], accd[:, burn:]
    acceptance, proposed = {}, {}
    for name, mid, col in (("split", MOVE_SPLIT, 0), ("merge", MOVE_MERGE, 0),
                           ("birth", MOVE_BIRTH, 1), ("death", MOVE_DEATH, 1)):
        sel = mv[..., col] == mid
        proposed[name] = int(sel.sum())
        acceptance[name] = float(ac[..., col + 1][sel].mean()) if sel.any() else float("nan")
    acceptance["means_in_order"] = float(ac[..., 0].mean())
    return Rj1dResult(
        n=int(y.size), sweeps=sweeps, burn=burn, chains=chains,
        seed=seed, priors=priors, prior_only=bool(prior_only),
        k=k, k_empty=stack("k_empty"), loglik=stack("loglik"), beta=stack("beta"),
        mu_bar=stack("mu_bar"), sum_prec=stack("sum_prec"), move=move, accepted=accd,
        log_ratio=stack("log_ratio"), k_posterior=k_post, acceptance=acceptance,
        proposed=proposed, rhat_k=_rhat_k(kp, rhat), ess_k=ess(kp), mcse=mcse,
        seconds=time.perf_counter() - t0,
        kernel_seconds=[float(o["seconds"]) for o in outs],
        final=[o["final"] for o in outs],
    )


# --------------------------------------------------------------------------- testing aids


def draw_prior(rng, n, priors, draws):
    """Marginal-conditional simulator: i.i.d. draws of (theta, y) from the joint.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Data size.
    priors : Normal1dPriors
    draws : int

    Returns
    -------
    ndarray, (draws, 7)
        The statistics :data:`GEWEKE_STATS` of each draw.
    """
    out = np.zeros((int(draws), len(GEWEKE_STATS)))
    _geweke_mc(rng, int(n), priors.as_array(), int(priors.k_max), int(draws), out)
    return out


geweke_marginal = draw_prior


def geweke_successive(rng, n, priors, draws, sweeps_per_draw=1, flags=0):
    """Successive-conditional simulator of Geweke (2004).

    Starts from a draw of the joint, then alternates ``sweeps_per_draw`` sweeps of
    the sampler given y with a fresh draw of y given (z, mu, sigma).  If the sampler
    leaves the posterior invariant, the draws have the joint distribution of
    :func:`draw_prior`.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
    priors : Normal1dPriors
        Fixed priors (not data-based: y changes).
    draws : int
    sweeps_per_draw : int
    flags : int
        Testing only (deliberately wrong sampler variants).

    Returns
    -------
    ndarray, (draws, 7)
        The statistics :data:`GEWEKE_STATS` after each y draw.
    """
    out = np.zeros((int(draws), len(GEWEKE_STATS)))
    _geweke_sc(rng, int(n), priors.as_array(), int(priors.k_max), int(draws),
               int(sweeps_per_draw), int(flags), out)
    return out


def split_transform(w, mu, s2, u1, u2, u3):
    """R&G's split map (w, mu, sigma^2, u1, u2, u3) -> (w1, w2, mu1, mu2, s2_1, s2_2).

    Returns
    -------
    tuple of float
    """
    w1, w2 = w * u1, w * (1 - u1)
    m1 = mu - u2 * np.sqrt(s2 * w2 / w1)
    m2 = mu + u2 * np.sqrt(s2 * w1 / w2)
    f = (1 - u2**2) * s2 * w
    return w1, w2, m1, m2, u3 * f / w1, (1 - u3) * f / w2


def merge_transform(w1, w2, m1, m2, v1, v2):
    """Inverse of :func:`split_transform`: returns (w, mu, sigma^2, u1, u2, u3)."""
    w = w1 + w2
    mu = (w1 * m1 + w2 * m2) / w
    s2 = w1 * w2 * ((m2 - m1) / w) ** 2 + (w1 * v1 + w2 * v2) / w
    u1 = w1 / w
    u2 = (m2 - m1) * np.sqrt(w1 * w2 / s2) / w
    u3 = w1 * v1 / (w1 * v1 + w2 * v2)
    return w, mu, s2, u1, u2, u3


def split_log_ratio(k, w0, m0, v0, u1, u2, u3, l1, l2, loglik_ratio, log_palloc, beta,
                    priors, flags=0):
    """log A of the split (R&G eq. 11) as the compiled sampler computes it.

    Returns
    -------
    float
    """
    w1, w2, m1, m2, v1, v2 = split_transform(w0, m0, v0, u1, u2, u3)
    return float(_split_log_ratio(int(k), w0, m0, v0, w1, m1, v1, w2, m2, v2, u1, u2, u3,
                                  int(l1), int(l2), float(loglik_ratio), float(log_palloc),
                                  float(beta), priors.as_array(), int(priors.k_max), int(flags)))


def birth_log_ratio(k, k0, wstar, n, priors, flags=0):
    """log A of the birth at k components, k0 empty, as the sampler computes it.

    Returns
    -------
    float
    """
    return float(_birth_log_ratio(int(k), int(k0), float(wstar), int(n), priors.as_array(),
                                  int(priors.k_max), int(flags)))
