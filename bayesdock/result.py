"""RESULT.json of ``bayesdock fit`` (schema ``bayesdock.result/1``, see CONTRACT.md).

:func:`new_result` fills every key of the contract, so a stage that has not
run yet still leaves a valid file (``dock.found`` false with a reason);
:func:`write_json` writes atomically, so a crash never leaves half a file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.files import atomic_write_text

SCHEMA = "bayesdock.result/1"
LABELS = ("wall", "box", "leg", "error")

__all__ = ["SCHEMA", "LABELS", "new_result", "write_json", "read_json", "to_jsonable"]


def to_jsonable(obj):
    """Convert numpy scalars/arrays (recursively) and non-finite floats (to None)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def empty_dock(reason: str = "docking not planned") -> dict:
    """A ``dock`` entry that says no target was found, and why."""
    return {"found": False, "object": None, "probability": 0.0, "goal": None, "goal_sd": None,
            "command": None, "reason": reason}


def new_result(method: str, n_points: int, components: list[dict], k_map: int, k_posterior: dict,
               junk_weight: float, diagnostics: dict) -> dict:
    """Assemble a result with every contract key present."""
    comps = []
    for c in components:
        c = dict(c)
        c.setdefault("label", None)
        c.setdefault("label_probs", None)
        comps.append(c)
    return {
        "schema": SCHEMA,
        "method": method,
        "n_points": int(n_points),
        "k": {"map": int(k_map), "posterior": {str(int(k)): float(p) for k, p in sorted(k_posterior.items())}},
        "components": comps,
        "junk_weight": float(junk_weight),
        "objects": [],
        "dock": empty_dock(),
        "diagnostics": dict(diagnostics),
    }


def write_json(path, data) -> Path:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    text = json.dumps(to_jsonable(data), indent=1, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def read_json(path) -> dict:
    """Read a result file, with InputError on anything unusable."""
    p = Path(path)
    if p.is_dir():
        raise InputError("is a directory, expected a RESULT.json file", p)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError("no such file", p) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"not valid JSON ({e})", p) from None
    if not isinstance(d, dict) or not str(d.get("schema", "")).startswith("bayesdock.result/"):
        raise InputError("not a bayesdock result (missing or wrong 'schema')", p)
    return d
