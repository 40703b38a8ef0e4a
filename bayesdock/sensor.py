r"""The sensor behind a scan: its angular lattice, field of view and range interval, read off the returns.

A spinning LIDAR fires on a grid of directions: ``channels`` fixed elevations times
azimuth steps.  The sensor-space patch family (``docs/patch_model.md``) describes returns as
densities in the sensor's own coordinates (azimuth :math:`\phi`, elevation :math:`\varepsilon`,
range :math:`r`) and needs to know that grid:

* the **channel lattice** -- the elevations of the channels -- where the scan has one.  Returns
  of one channel share one elevation (the range noise is along the beam), so the elevations
  cluster tightly; :func:`estimate_sensor` finds the clusters and, when their spacing is regular,
  fills in the channels that returned nothing (a channel that saw only the floor, removed by
  preprocessing, is still part of the sensor);
* the **azimuth step**, from the gaps between neighbouring returns of one channel;
* the **field of view** (azimuth and elevation spans) and the **range interval**, which bound
  the junk component's uniform density.

Where the elevations do not cluster (a voxel-downsampled or merged cloud), the sensor is
*continuous*: no lattice, and an angular resolution taken from the spacing of neighbouring
returns.

Nothing here depends on the fitting code: :class:`Sensor` is a frozen value that preprocessing
estimates once (before the floor is removed, so the lower channels are seen) and the fit carries.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["Sensor", "estimate_sensor", "sensor_coordinates", "scan_sensor", "DEFAULT_RESOLUTION", "DEFAULT_SENSOR"]

#: the simulator's (and the classifier's training) sensor: sim.lidar.LidarConfig defaults
DEFAULT_SENSOR = {"channels": 16, "elev_min_deg": -15.0, "elev_max_deg": 15.0, "hres_deg": 0.5}
#: angular resolution (rad) assumed when a scan gives no way to measure one (too few returns)
DEFAULT_RESOLUTION = math.radians(0.5)
#: elevations of one channel agree to this (rad); the clusters of a lattice are tighter
_CLUSTER_GAP = math.radians(0.08)
#: a lattice needs at least this share of the returns in its clusters, and clusters this tight (rad)
_LATTICE_SHARE = 0.9
_LATTICE_SPREAD = math.radians(0.05)
#: most channels a lattice may have (more clusters than this is a continuous cloud)
_MAX_CHANNELS = 256


@dataclass(frozen=True)
class Sensor:
    """What the fit needs to know of the sensor (angles in radians, ranges in metres).

    Attributes
    ----------
    lattice : bool
        Whether the scan has a channel lattice (the elevation measure is then a sum over
        ``channels``; otherwise an integral over elevation).
    channels : tuple of float
        Channel elevations, ascending (empty without a lattice).
    azimuth_step : float
        Angle between neighbouring returns of one channel.
    elevation_step : float
        Spacing of the channels (lattice) or the vertical resolution (continuous).
    azimuth_min, azimuth_max : float
        The horizontal field of view, in ``(-pi, pi]`` unwrapped so that ``min <= max`` (a span
        of ``2 pi`` for a full turn; the span may cross ``pi``).
    elevation_min, elevation_max : float
        The vertical field of view (a lattice: half a channel step beyond the outer channels).
    range_min, range_max : float
        The range interval of the returns.
    source : str
        How it was found: ``"lattice"``, ``"continuous"`` or ``"given"``.
    """

    lattice: bool
    channels: tuple = ()
    azimuth_step: float = DEFAULT_RESOLUTION
    elevation_step: float = DEFAULT_RESOLUTION
    azimuth_min: float = -math.pi
    azimuth_max: float = math.pi
    elevation_min: float = -math.radians(15.0)
    elevation_max: float = math.radians(15.0)
    range_min: float = 0.1
    range_max: float = 12.0
    source: str = "given"
    notes: tuple = field(default=(), compare=False)

    @property
    def measure(self) -> str:
        """``"lattice"`` or ``"continuous"``: the elevation measure of the fit."""
        return "lattice" if self.lattice else "continuous"

    @property
    def azimuth_span(self) -> float:
        """Width of the horizontal field of view (rad)."""
        return float(self.azimuth_max - self.azimuth_min)

    @property
    def full_turn(self) -> bool:
        """Whether the field of view is a whole turn."""
        return self.azimuth_span >= 2.0 * math.pi - 1e-9

    def with_ranges(self, r_min: float, r_max: float) -> "Sensor":
        """A copy with another range interval (the fitted points', after preprocessing)."""
        from dataclasses import replace

        return replace(self, range_min=float(r_min), range_max=float(r_max))

    def decimated(self, factor: int) -> "Sensor":
        """The sensor after keeping every ``factor``-th azimuth column."""
        from dataclasses import replace

        return replace(self, azimuth_step=float(self.azimuth_step * factor))

    def to_dict(self) -> dict:
        """JSON-ready description (angles in degrees as well, for people)."""
        d = asdict(self)
        d["channels"] = [float(c) for c in self.channels]
        d["notes"] = list(self.notes)
        d["measure"] = self.measure
        d["n_channels"] = len(self.channels)
        d["azimuth_step_deg"] = math.degrees(self.azimuth_step)
        d["elevation_step_deg"] = math.degrees(self.elevation_step)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Sensor":
        """Inverse of :meth:`to_dict` (extra keys ignored)."""
        names = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in names}
        kw["channels"] = tuple(float(c) for c in kw.get("channels", ()))
        kw["notes"] = tuple(kw.get("notes", ()))
        return cls(**kw)


def sensor_coordinates(points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Azimuth, elevation and range of each point (sensor at the origin).

    Parameters
    ----------
    points : ndarray of shape (N, 3)

    Returns
    -------
    phi, eps, r : ndarray of shape (N,)
        ``phi = atan2(y, x)`` in ``(-pi, pi]`` (``pi/2`` straight ahead), ``eps`` the
        elevation above the horizontal, ``r = |x|``.
    """
    P = np.asarray(points, dtype=np.float64)
    rho = np.hypot(P[:, 0], P[:, 1])
    return np.arctan2(P[:, 1], P[:, 0]), np.arctan2(P[:, 2], rho), np.sqrt(rho * rho + P[:, 2] ** 2)


def _clusters(eps: np.ndarray):
    """Sorted elevations cut where neighbours differ by more than ``_CLUSTER_GAP``: (centres, counts, spreads)."""
    s = np.sort(eps)
    cut = np.flatnonzero(np.diff(s) > _CLUSTER_GAP) + 1
    parts = np.split(s, cut)
    centres = np.array([float(np.median(p)) for p in parts])
    counts = np.array([p.size for p in parts])
    spreads = np.array([float(np.median(np.abs(p - np.median(p)))) for p in parts])
    return centres, counts, spreads


def _regular(centres: np.ndarray):
    """Fill the gaps of a regular lattice: (channels, step) when every gap is a whole number of steps."""
    if centres.size < 2:
        return None
    gaps = np.diff(centres)
    step = float(np.min(gaps))
    if step <= 0:
        return None
    # the smallest gap may be noisy: refine the step as the mean gap per step
    m = np.rint(gaps / step)
    if np.any(m < 1) or np.max(np.abs(gaps / step - m)) > 0.1:
        return None
    step = float((centres[-1] - centres[0]) / m.sum())
    n = int(m.sum()) + 1
    return centres[0] + step * np.arange(n), step


def _azimuth_step(phi, chan, n_chan):
    """Median gap between neighbouring returns of one channel (gaps of dropped returns excluded)."""
    gaps = []
    for c in range(n_chan):
        p = np.sort(phi[chan == c])
        if p.size < 3:
            continue
        g = np.diff(p)
        g = g[g > 1e-7]
        if g.size:
            gaps.append(g)
    if not gaps:
        return None
    g = np.concatenate(gaps)
    lo = float(np.percentile(g, 10))
    return float(np.median(g[g <= 1.5 * lo])) if lo > 0 else None


def _field(phi: np.ndarray, step: float) -> tuple[float, float]:
    """The azimuth interval holding every return, unwrapped, a step beyond the outermost (or a full turn)."""
    s = np.sort(phi)
    gaps = np.diff(np.concatenate([s, [s[0] + 2.0 * math.pi]]))
    i = int(np.argmax(gaps))
    if gaps[i] <= 4.0 * step:  # no gap wider than a few steps: a full turn
        return -math.pi, math.pi
    lo = s[(i + 1) % s.size]
    hi = s[i]
    if hi < lo:
        hi += 2.0 * math.pi
    lo, hi = lo - step, hi + step
    if hi - lo >= 2.0 * math.pi:
        return -math.pi, math.pi
    return float(lo), float(hi)


def _nn_resolution(phi, eps, sample: int = 4000, seed: int = 0):
    """Median angular distance to the nearest other return (a continuous cloud's resolution)."""
    from scipy.spatial import cKDTree

    n = phi.size
    if n < 3:
        return DEFAULT_RESOLUTION
    U = np.column_stack([np.cos(eps) * np.cos(phi), np.cos(eps) * np.sin(phi), np.sin(eps)])
    tree = cKDTree(U)
    idx = np.arange(n) if n <= sample else np.random.default_rng(seed).choice(n, sample, replace=False)
    d, _ = tree.query(U[idx], k=2)
    d = d[:, 1]
    d = d[d > 1e-9]
    return float(np.median(d)) if d.size else DEFAULT_RESOLUTION


def scan_sensor(points, sensor: Sensor | None = None, preprocess_info: dict | None = None) -> Sensor:
    """The sensor a fit uses: ``sensor`` if given, else the one preprocessing estimated
    (``preprocess_info["sensor"]``, a :meth:`Sensor.to_dict`), else :func:`estimate_sensor` of
    the points."""
    if sensor is not None:
        return sensor
    d = (preprocess_info or {}).get("sensor")
    if d:
        return Sensor.from_dict(d)
    return estimate_sensor(points)


def estimate_sensor(points, *, range_points=None) -> Sensor:
    """The sensor's lattice, field of view and range interval, from a scan's returns.

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        Returns in the sensor frame, best before the floor is removed (the floor's channels
        belong to the lattice too) and before any downsampling.
    range_points : ndarray of shape (M, 3), optional
        The points whose ranges bound the range interval (default ``points``).

    Returns
    -------
    Sensor
        ``lattice`` True when the elevations cluster into channels (at least 90 % of the
        returns within 0.05 degrees of their channel's median); the channels of a regular
        lattice are filled in between the outermost ones seen.
    """
    P = np.asarray(points, dtype=np.float64)
    phi, eps, r = sensor_coordinates(P)
    ok = r > 1e-6
    phi, eps, r = phi[ok], eps[ok], r[ok]
    rr = r if range_points is None else sensor_coordinates(range_points)[2]
    r_min, r_max = (float(rr.min()), float(rr.max())) if rr.size else (0.1, 12.0)
    notes = []
    if phi.size < 10:
        return Sensor(lattice=False, source="continuous", range_min=r_min, range_max=r_max,
                      notes=("too few returns to measure the sensor",))
    centres, counts, spreads = _clusters(eps)
    tight = spreads <= _LATTICE_SPREAD
    big = counts >= max(3, int(0.002 * phi.size))
    lattice = (centres.size <= _MAX_CHANNELS and centres.size >= 1
               and counts[tight & big].sum() >= _LATTICE_SHARE * phi.size)
    if lattice:
        seen = centres[tight & big]
        reg = _regular(seen)
        if reg is not None:
            chans, estep = reg
            if chans.size > seen.size:
                notes.append(f"{chans.size - seen.size} channel(s) without returns filled in")
        else:
            chans = seen
            estep = float(np.median(np.diff(seen))) if seen.size > 1 else DEFAULT_RESOLUTION
            notes.append("irregular channel spacing")
        # each return's channel: the nearest lattice elevation
        chan = np.clip(np.searchsorted((chans[1:] + chans[:-1]) / 2.0, eps), 0, chans.size - 1)
        astep = _azimuth_step(phi, chan, chans.size) or DEFAULT_RESOLUTION
        lo, hi = _field(phi, astep)
        return Sensor(lattice=True, channels=tuple(float(c) for c in chans), azimuth_step=astep,
                      elevation_step=float(estep), azimuth_min=lo, azimuth_max=hi,
                      elevation_min=float(chans[0] - estep / 2.0), elevation_max=float(chans[-1] + estep / 2.0),
                      range_min=r_min, range_max=r_max, source="lattice", notes=tuple(notes))
    res = _nn_resolution(phi, eps)
    lo, hi = _field(phi, res)
    return Sensor(lattice=False, channels=(), azimuth_step=res, elevation_step=res, azimuth_min=lo,
                  azimuth_max=hi, elevation_min=float(eps.min() - res), elevation_max=float(eps.max() + res),
                  range_min=r_min, range_max=r_max, source="continuous",
                  notes=("no channel lattice: elevations do not cluster",))
