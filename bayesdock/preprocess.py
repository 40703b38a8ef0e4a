"""Preparing a scan for the mixture fit: near-zero returns, range cropping, self-returns, floor
and ceiling removal, voxel downsampling.

:func:`preprocess` defaults: drop returns closer than 5 cm, no range crop,
drop self-returns (a dense shell all around the sensor, :func:`find_self_returns`),
remove the floor and the ceiling when found (:func:`find_horizontal_surface`),
a 2 cm voxel grid (:data:`DEFAULT_VOXEL`: evens out the near field's ``1/r^2``
oversampling) and at most 20 000 points (a larger voxel is then chosen
automatically).  Vectorised NumPy throughout: 10^6 points take a second or two.
"""


from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.base import Scan
from bayesdock.sensor import estimate_sensor

# the "column" test of find_horizontal_surface: xy cell (m), gap and height above
_COLUMN_CELL, _COLUMN_GAP, _COLUMN_HEIGHT = 0.25, 0.10, 0.6


def _covered(points: np.ndarray, cell: float, lo: float, hi: float):
    """Per point: does its xy cell hold another point ``lo``..``hi`` above / below it?

    Walls are *covered* (their other scan lines lie straight above and
    below); floor points seen in open space have nothing just above them,
    ceiling points nothing just below.  Vectorised: one sort of (cell, z) keys.

    Returns
    -------
    above, below : ndarray of bool, shape (N,)
    """
    n = points.shape[0]
    z = points[:, 2]
    c = np.floor(points[:, :2] / cell).astype(np.int64)
    c -= c.min(axis=0)
    ckey = c[:, 0] * (int(c[:, 1].max()) + 1) + c[:, 1]
    _, rank = np.unique(ckey, return_inverse=True)
    z0 = float(z.min())
    span = float(z.max()) - z0 + hi + 1.0
    key = rank.reshape(-1) * span + (z - z0)
    order = np.argsort(key)
    ks = key[order]
    j = np.searchsorted(ks, ks + lo, side="right")
    up = (j < n) & (ks[np.minimum(j, n - 1)] <= ks + hi)
    j = np.searchsorted(ks, ks - lo, side="left") - 1
    down = (j >= 0) & (ks[np.maximum(j, 0)] >= ks - hi)
    above = np.empty(n, dtype=bool)
    below = np.empty(n, dtype=bool)
    above[order] = up
    below[order] = down
    return above, below


class _NoSurface(Exception):
    """A step of :func:`find_horizontal_surface` found no surface; the argument says why."""


class _SurfaceSearch(NamedTuple):
    """The tuning options of :func:`find_horizontal_surface` (its keyword arguments but ``covered``)."""

    bin_width: float
    half_thickness: float
    min_fraction: float
    min_count: int
    contrast: float
    beyond_fraction: float
    beyond_plane_fraction: float
    min_offset: float
    max_tilt_deg: float
    min_extent: float
    max_thickness: float
    column_cell: float
    column_gap: float
    column_height: float
    max_column_fraction: float


def find_horizontal_surface(points: np.ndarray, side: str = "floor", *, bin_width: float = 0.01,
                            half_thickness: float = 0.03, min_fraction: float = 0.01, min_count: int = 15,
                            contrast: float = 3.0, beyond_fraction: float = 0.05,
                            beyond_plane_fraction: float = 0.02, min_offset: float = 0.10,
                            max_tilt_deg: float = 8.0, min_extent: float = 0.25, max_thickness: float = 0.15,
                            column_cell: float = _COLUMN_CELL, column_gap: float = _COLUMN_GAP,
                            column_height: float = _COLUMN_HEIGHT, max_column_fraction: float = 0.5,
                            covered: tuple | None = None):
    """Find the floor (or ceiling): a dense, thin, horizontal surface at the low (high) end.

    Method (for a ceiling read "below" for "above" and vice versa):

    1. Each point is *covered* when its xy cell (``column_cell`` metres) holds
       another point ``column_gap``..``column_height`` metres above it.  Walls
       are covered (their other scan lines lie straight above); a floor seen
       in open space is not, so the search uses the uncovered points only and
       scan lines on walls, however dense and thin, do not compete.
    2. Candidate levels: thin slabs (``±half_thickness``) of uncovered points
       that hold at least ``min_fraction`` of all points (and ``min_count``),
       are ``contrast`` times denser than the 0.3 m of uncovered points above
       them, have at most ``beyond_fraction`` of all points below them and lie
       at least ``min_offset`` below the sensor (z = 0).  The fullest wins.
    3. A plane ``z = a x + b y + c`` is fitted to its points (least squares,
       trimmed three times); it must tilt less than ``max_tilt_deg``, and at most
       ``beyond_plane_fraction`` of all points may lie more than ``2 half_thickness`` (5 cm at
       least) beyond it (a tilted fit to one scan line has the walls below it, a box's top
       the box's faces).
    4. The surface's half-thickness: from the plane toward the room, the first
       1 cm shell whose density is at most twice the background density (0.15-0.45 m
       into the room), at least 2 cm, at most ``max_thickness``.
    5. It must be a surface, not a line: its points spread at least
       ``min_extent`` metres (twice the smaller horizontal standard deviation),
       and at most ``max_column_fraction`` of them may be covered.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    side : {"floor", "ceiling"}
    covered : (ndarray of bool, ndarray of bool), optional
        ``_covered(points, column_cell, column_gap, column_height)`` if already
        computed (shared by the floor and ceiling searches).

    Returns
    -------
    dict
        ``found`` (bool); if not, ``reason``; if so, ``z`` (the surface at the
        sensor's xy), ``plane`` ``(a, b, c)`` with ``z = a x + b y + c``,
        ``tilt_deg``, ``thickness`` (half-thickness used to remove points),
        ``count`` (points within it), ``extent`` and ``column_fraction``.
    """
    if side not in ("floor", "ceiling"):
        raise ValueError("side must be 'floor' or 'ceiling'")
    o = _SurfaceSearch(
        bin_width=bin_width, half_thickness=half_thickness, min_fraction=min_fraction, min_count=min_count,
        contrast=contrast, beyond_fraction=beyond_fraction, beyond_plane_fraction=beyond_plane_fraction,
        min_offset=min_offset, max_tilt_deg=max_tilt_deg, min_extent=min_extent, max_thickness=max_thickness,
        column_cell=column_cell, column_gap=column_gap, column_height=column_height,
        max_column_fraction=max_column_fraction)
    try:
        z, zall, span, cov = _surface_heights(points, side, covered, o)
        zc = _densest_level(z, zall, span, cov, o)
        coef, tilt, d = _level_plane(points, z, cov, zc, o)
        thick, inslab, extent, colfrac = _surface_slab(points, d, cov, o)
    except _NoSurface as exc:
        return {"found": False, "reason": exc.args[0]}
    sgn = 1.0 if side == "floor" else -1.0
    plane = (sgn * float(coef[0]), sgn * float(coef[1]), sgn * float(coef[2]))
    return {
        "found": True,
        "z": plane[2],
        "plane": plane,
        "tilt_deg": tilt,
        "thickness": thick,
        "count": int(inslab.sum()),
        "extent": extent,
        "column_fraction": colfrac,
    }


def _surface_heights(points: np.ndarray, side: str, covered, o: _SurfaceSearch):
    """Step 1: the heights with the surface looked for at their low end, sorted, the range ``(lo, top)``
    searched, and which points are covered (from ``covered``, else computed)."""
    n = points.shape[0]
    if n < max(o.min_count, 3):
        raise _NoSurface("too few points")
    sgn = 1.0 if side == "floor" else -1.0
    z = sgn * points[:, 2]  # the surface looked for is at the low end of z
    zall = np.sort(z)
    lo, hi = float(zall[0]), float(zall[-1])
    if hi - lo < 4 * o.half_thickness:
        raise _NoSurface("scan too flat")
    top = min(hi, -o.min_offset)
    if top <= lo:
        raise _NoSurface(f"no points {o.min_offset} m beyond the sensor")
    if covered is None:
        covered = _covered(points, o.column_cell, o.column_gap, o.column_height)
    cov = covered[0] if side == "floor" else covered[1]
    return z, zall, (lo, top), cov


def _densest_level(z: np.ndarray, zall: np.ndarray, span: tuple, cov: np.ndarray, o: _SurfaceSearch) -> float:
    """Step 2: the centre of the fullest candidate level, a thin slab of uncovered points in ``span``."""
    lo, top = span
    n = zall.shape[0]
    zf = np.sort(z[~cov])
    half_thickness = o.half_thickness
    bw = max(o.bin_width, (top - lo) / 200000.0)
    centres = np.arange(lo + 0.5 * half_thickness, top + bw, bw)
    centres = centres[centres <= top]
    if centres.size == 0 or zf.size == 0:
        raise _NoSurface("no candidate levels")
    a = np.searchsorted(zf, centres - half_thickness, side="left")
    b = np.searchsorted(zf, centres + half_thickness, side="right")
    slab = b - a
    shell = 0.3
    c = np.searchsorted(zf, centres + half_thickness + shell, side="right")
    dens_slab = slab / (2 * half_thickness)
    dens_above = (c - b) / shell
    beyond = np.searchsorted(zall, centres - half_thickness, side="left") / n
    ok = (
        (slab >= max(o.min_count, o.min_fraction * n))
        & (dens_slab >= o.contrast * dens_above)
        & (beyond <= o.beyond_fraction)
    )
    if not ok.any():
        raise _NoSurface("no dense thin level at the end of the z range")
    k = int(np.argmax(np.where(ok, slab, -1)))
    return float(centres[k])


def _level_plane(points: np.ndarray, z: np.ndarray, cov: np.ndarray, zc: float, o: _SurfaceSearch):
    """Step 3: the plane fitted to the level at ``zc`` (its ``(a, b, c)``), its tilt (deg) and every
    point's height above it, checked for tilt and for points beyond it."""
    half_thickness = o.half_thickness
    sel = (np.abs(z - zc) <= half_thickness) & ~cov
    zc = float(np.median(z[sel]))
    sel = (np.abs(z - zc) <= half_thickness) & ~cov
    P = points[sel]
    zz = z[sel]
    A = np.column_stack([P[:, 0], P[:, 1], np.ones(P.shape[0])])
    coef = np.array([0.0, 0.0, zc])
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(A, zz, rcond=None)
        res = zz - A @ coef
        s = 1.4826 * float(np.median(np.abs(res - np.median(res)))) + 1e-4
        keep = np.abs(res) <= max(3 * s, 0.01)
        if keep.sum() < 3:
            break
        A, zz = A[keep], zz[keep]
    tilt = math.degrees(math.atan(math.hypot(coef[0], coef[1])))
    if tilt > o.max_tilt_deg:
        raise _NoSurface(f"densest level tilts {tilt:.1f} deg")
    # d > 0: toward the room
    d = z - (points[:, 0] * coef[0] + points[:, 1] * coef[1] + coef[2])
    # nothing lies beyond a floor: a tilted fit to one scan line, or a box's top, has the walls or the
    # box's faces below it
    past = float(np.mean(d < -max(2.0 * half_thickness, 0.05)))
    if past > o.beyond_plane_fraction:
        raise _NoSurface(f"{past:.0%} of the points lie beyond the fitted plane")
    return coef, tilt, d


def _surface_slab(points: np.ndarray, d: np.ndarray, cov: np.ndarray, o: _SurfaceSearch):
    """Steps 4-5: the surface's half-thickness, which points lie within it, their extent and the
    fraction of them covered, checked to be a surface rather than a line or scan lines on walls."""
    max_thickness = o.max_thickness
    step = 0.01
    ds = np.sort(d)
    cnt = np.diff(np.searchsorted(ds, np.arange(0.0, max_thickness + step / 2, step)))
    bg = (np.searchsorted(ds, 0.45) - np.searchsorted(ds, 0.15)) / 0.3
    low = np.nonzero(cnt / step <= 2.0 * bg)[0]
    thick = (int(low[0]) + 1) * step if low.size else max_thickness
    thick = float(min(max_thickness, max(0.02, thick)))
    inslab = np.abs(d) <= thick
    P = points[inslab]
    xy = P[:, :2] - P[:, :2].mean(axis=0)
    ev = np.linalg.eigvalsh(xy.T @ xy / max(1, xy.shape[0]))
    extent = 2.0 * math.sqrt(max(float(ev[0]), 0.0))
    if extent < o.min_extent:
        raise _NoSurface(f"level is a line, not a surface (extent {extent:.2f} m)")
    colfrac = float(cov[inslab].mean())
    if colfrac > o.max_column_fraction:
        raise _NoSurface(f"level looks like scan lines on walls ({colfrac:.0%} of it "
                         "lies under other points)")
    return thick, inslab, extent, colfrac


#: default voxel edge of :func:`preprocess` (metres).
#:
#: Why a 2 cm voxel by default: a LIDAR samples a fixed angular grid, so a
#: surface's point density grows as ``1/r^2`` toward the sensor, and a real
#: scan's near field (clutter on the desk or cart carrying the sensor, the
#: robot's own mount) can hold most of the points; every point weighs the
#: same in the mixture's likelihood.  Merging points closer than 2 cm loses
#: nothing the fit can resolve -- 2 cm is the priors' floor on a component's
#: size (``sqrt(a_crit) = sqrt(b_crit)``) and the order of a LIDAR's range noise
#: (VLP-16: about 3 cm; the simulator: 1.5 cm) -- and caps the density at
#: one point per 2 cm, which only the near field exceeds.  Measured: the
#: VLP-16 room frame (0.2 deg azimuth step) goes from 14 831 to 9 354 points,
#: its returns within 1 m from 44 % to 26 % of them; the simulator's sparse
#: scans (0.5 deg step) lose a median 0.4 % (at most 6 %) of their points;
#: a box face 0.5 m ahead (samples 4 mm apart along a scan line, 17 mm
#: between lines) keeps about one point per 2 cm cell of its face.
#: Pass ``voxel=None`` to :func:`preprocess` for the raw density.
DEFAULT_VOXEL = 0.02

# the self-return search of find_self_returns: ranges searched (m), window width
# (m), window step (m), bearing bins, coverage needed, points per occupied bin
_SELF_MAX_RANGE, _SELF_WINDOW, _SELF_STEP = 1.0, 0.10, 0.01
_SELF_BEARING_BINS, _SELF_MIN_COVERAGE, _SELF_MIN_PER_BIN = 72, 0.8, 2


def find_self_returns(
    points: np.ndarray,
    *,
    max_range: float = _SELF_MAX_RANGE,
    window: float = _SELF_WINDOW,
    step: float = _SELF_STEP,
    bearing_bins: int = _SELF_BEARING_BINS,
    min_coverage: float = _SELF_MIN_COVERAGE,
    min_per_bin: int = _SELF_MIN_PER_BIN,
):
    """Find returns from the sensor's own housing or mount: a dense shell all around it.

    A sensor's mount, base plate or the robot's body returns a shell of
    points at an almost constant range *in nearly every direction*; an object
    in the scene, however close, covers only the sector it subtends (a
    0.4 m box face at 0.5 m: about 45 deg of bearing), and nearby furniture
    lies at ranges that change with bearing.  Method:

    1. Ranges ``R = |p|`` (3-D) below ``max_range``; bearings
       ``atan2(y, x)`` in ``bearing_bins`` equal sectors of the full circle
       (5 deg by default).
    2. Range windows ``[R0, R0 + window)`` for ``R0 = 0, step, 2 step, ...``: a window
       *qualifies* when at least ``min_coverage`` of all sectors of the full
       360 deg (not only of those the scan sees) hold at least ``min_per_bin``
       of its points each.  A sensor with a narrower field of view never
       qualifies, so a scene in front of it is never taken for a mount.
    3. The innermost run of consecutive qualifying windows is the shell; its
       outer edge is the 99.5th percentile of the ranges of the points in it
       plus one ``step``.  The self-returns are the points at a range up to
       that edge (the shell and anything inside it).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Sensor frame (sensor at the origin).

    Returns
    -------
    dict
        ``found`` (bool); if not, ``reason`` and ``coverage`` (the best
        window's share of sectors); if so, ``inner`` (0.5th percentile of the
        shell's ranges, m), ``outer`` (its outer edge, m), ``coverage`` (the
        best qualifying window's share of sectors) and ``count`` (points at a
        range up to ``outer``, i.e. those to remove: ``|p| <= outer``).
    """
    n = points.shape[0]
    if n == 0:
        return {"found": False, "reason": "no points", "coverage": 0.0}
    R = np.sqrt(np.einsum("ij,ij->i", points, points))
    near = R < max_range
    if not near.any():
        return {"found": False, "reason": f"no returns within {max_range:g} m", "coverage": 0.0}
    Rn = R[near]
    bear = np.arctan2(points[near, 1], points[near, 0]) % (2.0 * math.pi)
    sector = np.minimum((bear * (bearing_bins / (2.0 * math.pi))).astype(np.int64),
                        bearing_bins - 1)
    starts, w, cover = _window_coverage(Rn, sector, max_range=max_range, step=step, window=window,
                                        bearing_bins=bearing_bins, min_per_bin=min_per_bin)
    best = float(cover.max())
    ok = cover >= min_coverage
    if not ok.any():
        return {"found": False, "coverage": round(best, 3),
                "reason": f"no shell around the sensor: the best {window:g} m range window within "
                          f"{max_range:g} m holds returns in {best:.0%} of the bearings "
                          f"(needs {min_coverage:.0%})"}
    i0 = int(np.argmax(ok))
    i1 = i0
    while i1 + 1 < ok.size and ok[i1 + 1]:
        i1 += 1
    lo, hi = starts[i0] * step, (starts[i1] + w) * step
    sel = (Rn >= lo) & (Rn < hi)
    inner, outer = (float(v) for v in np.quantile(Rn[sel], [0.005, 0.995]))
    outer += step
    return {"found": True, "inner": inner, "outer": outer,
            "coverage": round(float(cover[i0:i1 + 1].max()), 3),
            "count": int(np.count_nonzero(R <= outer))}


def _window_coverage(Rn: np.ndarray, sector: np.ndarray, *, max_range, step, window, bearing_bins, min_per_bin):
    """Step 2 of :func:`find_self_returns`: each range window's first range bin, the window's width in
    bins, and each window's share of the bearing sectors that hold ``min_per_bin`` of its points."""
    # per (1-step range bin, sector) counts; a window sums consecutive range bins
    nb = int(math.ceil(max_range / step))
    rbin = np.minimum((Rn / step).astype(np.int64), nb - 1)
    counts = np.zeros((nb, bearing_bins), dtype=np.int64)
    np.add.at(counts, (rbin, sector), 1)
    w = max(1, int(round(window / step)))
    csum = np.vstack([np.zeros((1, bearing_bins), dtype=np.int64), np.cumsum(counts, axis=0)])
    starts = np.arange(0, max(1, nb - w + 1))
    win = csum[np.minimum(starts + w, nb)] - csum[starts]
    cover = (win >= min_per_bin).sum(axis=1) / bearing_bins
    return starts, w, cover


def _voxel_keys(points: np.ndarray, voxel: float):
    g = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = g.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2.0**62:
        return (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]
    # very fine grid: unique rows instead
    _, inv = np.unique(g, axis=0, return_inverse=True)
    return inv.reshape(-1)


def voxel_count(points: np.ndarray, voxel: float) -> int:
    """How many points :func:`voxel_downsample` would keep at this voxel size."""
    k = np.sort(_voxel_keys(points, voxel))
    return int(1 + np.count_nonzero(k[1:] != k[:-1])) if k.size else 0


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Replace the points in each cubic voxel by their centroid.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    voxel : float
        Edge length (metres); the grid starts at the minimum corner.

    Returns
    -------
    ndarray, shape (M, 3), M <= N
        Centroids, ordered by voxel index (deterministic).
    """
    if points.shape[0] == 0:
        return points.copy()
    keys = _voxel_keys(points, voxel)
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv, minlength=uniq.size).astype(np.float64)
    out = np.empty((uniq.size, 3))
    for d in range(3):
        out[:, d] = np.bincount(inv, weights=points[:, d], minlength=uniq.size) / cnt
    return out


def _auto_voxel(points: np.ndarray, max_points: int, start: float | None = None):
    """Smallest voxel (to ~3%) that leaves at most ``max_points`` centroids."""
    ext = np.ptp(points, axis=0)
    # points lie on surfaces: count ~ area / v^2
    area = max(float(ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2]), 1e-6)
    v = start if start else math.sqrt(area / max_points) * 0.25
    v = max(v, 1e-4)
    lo, hi = 0.0, None
    for _ in range(40):
        cnt = voxel_count(points, v)
        if cnt <= max_points:
            hi = v
            break
        lo = v
        v *= max(1.1, min(4.0, math.sqrt(cnt / max_points) * 1.05))
    if hi is None:
        return None
    if lo <= 0:  # the first guess already fits: find a voxel below it that does not
        for _ in range(40):
            v = hi / 2.0
            if v < 1e-4:
                break
            if voxel_count(points, v) > max_points:
                lo = v
                break
            hi = v
    for _ in range(12):  # bisection to within 3%
        if lo <= 0 or hi / lo < 1.03:
            break
        mid = math.sqrt(lo * hi)
        if voxel_count(points, mid) <= max_points:
            hi = mid
        else:
            lo = mid
    return hi


def preprocess(scan: Scan, *, max_range: float | None = None, min_range: float = 0.05, remove_self: bool = True,
               remove_floor: bool = True, remove_ceiling: bool = True, voxel: float | None = DEFAULT_VOXEL,
               max_points: int | None = 20000, seed: int = 0, min_points: int = 10,
               lattice_aware: bool = False) -> Scan:
    """Clean a scan for fitting; returns a new :class:`Scan`.

    Steps, each counted in ``diagnostics``:

    1. drop returns closer than ``min_range`` (zero / near-zero returns);
    2. drop returns beyond ``max_range`` (if given);
    3. drop *self-returns*: a dense shell of returns all around the sensor (its housing, mount or the
       robot's body) and anything inside it, found by :func:`find_self_returns` -- only when the shell
       holds returns in at least 80 % of the bearings of the full circle within 1 m; a docking target,
       however close, covers a narrow sector and is kept;
    4. remove the floor (and points below it) and the ceiling (and points above it), found by
       :func:`find_horizontal_surface`;
    5. voxel downsampling (centroid per voxel) with edge ``voxel``, by default
       :data:`DEFAULT_VOXEL` = 2 cm (``None``: none; why 2 cm: see :data:`DEFAULT_VOXEL`);
       if more than ``max_points`` remain, a larger voxel is chosen automatically (deterministic);
    6. if still more than ``max_points`` (a pathological cloud), a random subset drawn with ``seed``.

    The sensor (:func:`bayesdock.sensor.estimate_sensor`: its channel lattice, azimuth step and
    field of view) is read off the returns after step 3, before the floor is removed, and kept in
    ``diagnostics["sensor"]``.  With ``lattice_aware`` (the patch family's preprocessing) and a
    lattice found, step 5 keeps the lattice: no voxel, and over ``max_points`` every m-th
    azimuth column is kept instead (the sensor's azimuth step then m times larger).

    Parameters
    ----------
    scan : Scan
        ``points`` of shape (N, 3).
    max_range, min_range : float
        Range limits (metres, distance from the sensor).
    remove_self : bool
        Whether to look for and remove self-returns (step 3).
    remove_floor, remove_ceiling : bool
        Whether to look for and remove the floor / ceiling.
    voxel : float or None
        Voxel edge (metres); default :data:`DEFAULT_VOXEL`; ``None``: no fixed voxel (only the
        ``max_points`` budget may choose one).
    max_points : int or None
        Most points kept (None: no limit).
    seed : int
        Seed of the final random subsampling (only used in step 6).
    min_points : int
        Fewest points that must survive; otherwise :class:`InputError`.

    Returns
    -------
    Scan
        ``points`` of shape (M, 3); ``diagnostics`` with ``n_in``, ``n_out``, ``removed`` (per step:
        ``near_zero``, ``max_range``, ``self_returns``, ``floor``, ``below_floor``, ``ceiling``,
        ``above_ceiling``, ``voxel``, ``subsample``), ``self_returns`` / ``floor`` / ``ceiling`` (search
        results), ``floor_z``, ``ceiling_z``, ``voxel_size`` (edge used or None), ``voxel_auto`` (chosen
        by the budget), ``voxel_default`` (the default edge was used), ``params`` and ``seconds``.

    Raises
    ------
    InputError
        Fewer than ``min_points`` points left, or bad arguments.
    """
    t0 = time.perf_counter()
    _check_options(min_range, max_range, voxel, max_points)
    pts = scan.points
    n_in = int(pts.shape[0])
    removed: dict = {}
    diag: dict = {"n_in": n_in, "removed": removed, "params": {
        "max_range": max_range, "min_range": min_range, "remove_self": remove_self, "remove_floor": remove_floor,
        "remove_ceiling": remove_ceiling, "voxel": voxel, "max_points": max_points, "seed": seed}}

    pts, r = _range_gate(pts, min_range, max_range, removed)
    pts = _without_self_returns(pts, r, remove_self, removed, diag)
    lattice = _lattice_sensor(pts, lattice_aware, diag)
    pts = _without_floor_ceiling(pts, (remove_floor, remove_ceiling), removed, diag)
    pts = _thinned(pts, lattice, (voxel, max_points, seed), removed, diag)
    diag["n_out"] = int(pts.shape[0])
    diag["seconds"] = time.perf_counter() - t0
    _check_enough_left(pts, n_in, removed, min_points, scan.source)
    return replace(scan, points=np.ascontiguousarray(pts), meta=dict(scan.meta), diagnostics=diag)


def _check_options(min_range, max_range, voxel, max_points) -> None:
    """:class:`InputError` on a bad range limit, voxel edge or point budget of :func:`preprocess`."""
    if min_range < 0:
        raise InputError(f"min_range must be >= 0, got {min_range}")
    if max_range is not None and not max_range > min_range:
        raise InputError(f"max_range ({max_range}) must exceed min_range ({min_range})")
    if voxel is not None and not (voxel > 0 and math.isfinite(voxel)):
        raise InputError(f"voxel must be a positive length, got {voxel}")
    if max_points is not None and max_points < 1:
        raise InputError(f"max_points must be >= 1, got {max_points}")


def _lattice_sensor(pts, lattice_aware, diag):
    """The sensor read off the returns (kept in ``diag["sensor"]``) when step 5 is to keep its lattice,
    else None."""
    sensor = estimate_sensor(pts) if pts.shape[0] else None
    diag["sensor"] = sensor.to_dict() if sensor is not None else None
    keep_lattice = bool(lattice_aware and sensor is not None and sensor.lattice)
    return sensor if keep_lattice else None


def _check_enough_left(pts, n_in, removed, min_points, source) -> None:
    """:class:`InputError` when fewer than ``min_points`` points survive the steps (``removed``)."""
    if pts.shape[0] < min_points:
        steps = ", ".join(f"{k} {v}" for k, v in removed.items() if v)
        raise InputError(
            f"only {pts.shape[0]} points left after preprocessing "
            f"(from {n_in}; removed: {steps or 'nothing'}), at least {min_points} needed",
            source,
        )


def _range_gate(pts, min_range, max_range, removed):
    """Steps 1-2: the returns within ``[min_range, max_range]``, and their ranges."""
    n_in = int(pts.shape[0])
    r = np.sqrt(np.einsum("ij,ij->i", pts, pts))
    keep = r >= max(min_range, 1e-9)
    removed["near_zero"] = int(n_in - np.count_nonzero(keep))
    if max_range is not None:
        far = r > max_range
        removed["max_range"] = int(np.count_nonzero(far & keep))
        keep &= ~far
    else:
        removed["max_range"] = 0
    return pts[keep], r[keep]


def _without_self_returns(pts, r, remove_self, removed, diag):
    """Step 3: the returns off the robot's own body (:func:`find_self_returns`) dropped."""
    removed["self_returns"] = 0
    if remove_self:
        res = find_self_returns(pts)
        diag["self_returns"] = res
        if res["found"]:
            mine = r <= res["outer"]
            removed["self_returns"] = int(np.count_nonzero(mine))
            pts = pts[~mine]
    else:
        diag["self_returns"] = {"found": False, "reason": "not requested"}
    return pts


def _without_floor_ceiling(pts, which, removed, diag):
    """Step 4: the floor and the ceiling (``which = (remove_floor, remove_ceiling)``) and what lies
    beyond them dropped."""
    remove_floor, remove_ceiling = which
    # both searches look at the same points; their removals are then combined
    covered = None
    if (remove_floor or remove_ceiling) and pts.shape[0] >= 3:
        covered = _covered(pts, _COLUMN_CELL, _COLUMN_GAP, _COLUMN_HEIGHT)
    drop = np.zeros(pts.shape[0], dtype=bool)
    for side, enabled in (("floor", remove_floor), ("ceiling", remove_ceiling)):
        beyond_key = "below_floor" if side == "floor" else "above_ceiling"
        removed[side] = 0
        removed[beyond_key] = 0
        diag[f"{side}_z"] = None
        if not enabled:
            diag[side] = {"found": False, "reason": "not requested"}
            continue
        res = find_horizontal_surface(pts, side, covered=covered)
        diag[side] = res
        if not res["found"]:
            continue
        a, b, c = res["plane"]
        d = pts[:, 2] - (a * pts[:, 0] + b * pts[:, 1] + c)
        on = np.abs(d) <= res["thickness"]
        past = d < -res["thickness"] if side == "floor" else d > res["thickness"]
        removed[side] = int(np.count_nonzero(on & ~drop))
        removed[beyond_key] = int(np.count_nonzero(past & ~on & ~drop))
        diag[f"{side}_z"] = res["z"]
        drop |= on | past
    if drop.any():
        pts = pts[~drop]
    return pts


def _thinned(pts, lattice, budget, removed, diag):
    """Steps 5-6: voxel thinning to the budget ``(voxel, max_points, seed)``, then a random subsample;
    a lattice sensor (``lattice``, else None) is thinned by whole azimuth columns instead of voxels.
    Returns the points; the voxel edge used, whether the budget chose it and whether it is the default
    go to ``diag``."""
    voxel, max_points, seed = budget
    sensor = lattice
    keep_lattice = lattice is not None
    n_before_voxel = int(pts.shape[0])
    unvoxelled = pts
    vsize = None
    auto = False
    diag["column_decimation"] = 1
    if keep_lattice:
        voxel = None
        if max_points is not None and pts.shape[0] > max_points:
            m = int(math.ceil(pts.shape[0] / max_points))
            az = np.arctan2(pts[:, 1], pts[:, 0])
            col = np.rint((az - sensor.azimuth_min) / sensor.azimuth_step).astype(np.int64)
            pts = pts[col % m == 0]
            diag["column_decimation"] = m
            diag["sensor"] = sensor.decimated(m).to_dict()
    if voxel is not None and pts.shape[0]:
        vsize = float(voxel)
        pts = voxel_downsample(pts, vsize)
    if max_points is not None and pts.shape[0] > max_points:
        # the larger voxel is applied to the points before the fixed one (no centroids of centroids)
        v = _auto_voxel(unvoxelled, max_points, start=vsize * 1.1 if vsize else None)
        if v is not None:
            vsize = float(v)
            auto = True
            pts = voxel_downsample(unvoxelled, vsize)
    removed["voxel"] = n_before_voxel - int(pts.shape[0])
    removed["subsample"] = 0
    if max_points is not None and pts.shape[0] > max_points:
        rng = np.random.default_rng(seed)
        idx = np.sort(rng.choice(pts.shape[0], size=max_points, replace=False))
        removed["subsample"] = int(pts.shape[0] - max_points)
        pts = pts[idx]
    diag["voxel_size"] = vsize
    diag["voxel_auto"] = auto
    diag["voxel_default"] = voxel is not None and voxel == DEFAULT_VOXEL and not auto
    return pts


_preprocess = preprocess  # the function, under a name the flag of prepared_points does not hide


def prepared_points(scan: Scan, *, preprocess: bool = True, family: str = "gaussian") -> Scan:
    """A scan as ``fit`` fits it: :func:`preprocess` (keeping the channel lattice for the patch
    family) unless ``preprocess`` is False, and at least 10 points left (InputError naming the file)."""
    if preprocess:
        scan = _preprocess(scan, lattice_aware=family == "patch")
    if scan.points.shape[0] < 10:
        raise InputError(f"only {scan.points.shape[0]} points left after preprocessing (need >= 10)", scan.source)
    return scan
