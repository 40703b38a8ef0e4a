"""The R&G priors (:class:`Normal1dPriors`), with the data-based defaults of Richardson & Green (1997)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bayesdock.errors import InputError
from samplers.families.normal1d.data import check_data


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
        y = check_data(y)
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
