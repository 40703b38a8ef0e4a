"""Helpers that several test modules and the golden results share."""

from __future__ import annotations


def without_times(x, *, drop=("timings",), replace=()):
    """A result with its wall times left out: every key that contains ``seconds`` and the keys in
    ``drop`` (at any depth), and in every string each ``(old, new)`` of ``replace`` substituted (a
    run's temporary folder, say)."""
    if isinstance(x, dict):
        return {k: without_times(v, drop=drop, replace=replace) for k, v in x.items()
                if "seconds" not in k and k not in drop}
    if isinstance(x, list):
        return [without_times(v, drop=drop, replace=replace) for v in x]
    if isinstance(x, str):
        for old, new in replace:
            x = x.replace(old, new)
    return x
