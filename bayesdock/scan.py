"""Reading LIDAR scans and preparing them for the mixture fit: the stable import path.

The readers live in :mod:`bayesdock.io` (one module per format behind :func:`load_scan`) and the
cleaning for the fit in :mod:`bayesdock.preprocess`; this module names both, so that scripts
written against ``bayesdock.scan`` keep working.  Nothing inside the library imports it.
"""

from __future__ import annotations

from bayesdock.io import (
    BAG_EXTENSIONS,
    MAX_ABS_COORD,
    POINTFIELD_TYPES,
    SUPPORTED_EXTENSIONS,
    Scan,
    ScanWarning,
    decode_pointcloud2,
    load_scan,
    lzf_decompress,
    save_points_npz,
    validate_points,
)
from bayesdock.preprocess import (
    DEFAULT_VOXEL,
    find_horizontal_surface,
    find_self_returns,
    preprocess,
    voxel_downsample,
)

__all__ = [
    "Scan",
    "ScanWarning",
    "SUPPORTED_EXTENSIONS",
    "MAX_ABS_COORD",
    "load_scan",
    "validate_points",
    "preprocess",
    "find_horizontal_surface",
    "find_self_returns",
    "DEFAULT_VOXEL",
    "voxel_downsample",
    "save_points_npz",
    "lzf_decompress",
    "decode_pointcloud2",
    "POINTFIELD_TYPES",
    "BAG_EXTENSIONS",
]
