"""The golden results of issue #9: seeded commands give the bits they gave before the restructuring.

Slow (about a minute) and machine-bound (the files were captured on this project's x86-64 machine
with the ``.venv``'s Numba and NumPy), so it runs with ``./run test -m slow`` only; see
``tests/golden/golden.py``.
"""

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("golden", Path(__file__).parents[1] / "golden" / "golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)


def test_diff_finds_the_first_difference():
    a = {"k": {"map": 2}, "w": [0.5, 0.25]}
    assert golden._diff(a, {"k": {"map": 2}, "w": [0.5, 0.25]}) is None
    assert (golden._diff(a, {"k": {"map": 2}, "w": [0.5, 0.25000000000000006]})
            == "/w[1]: 0.25 against 0.25000000000000006")
    assert golden._diff(a, {"k": {"map": 3}, "w": [0.5, 0.25]}) == "/k/map: 2 against 3"
    assert "keys" in golden._diff(a, {"k": {"map": 2}})


def test_strip_drops_wall_times_and_folders(tmp_path):
    res = {"diagnostics": {"seconds": 3.0, "timings": {"em_seconds": 1.0}, "scan": f"{tmp_path}/a.npz",
                           "preprocess": {"seconds": 0.1, "n_in": 10}}}
    assert golden._strip(res, tmp_path) == {"diagnostics": {"scan": "<tmp>/a.npz", "preprocess": {"n_in": 10}}}


@pytest.mark.slow
def test_golden_results_are_bit_identical():
    bad = golden.check()
    assert not bad, "\n".join(bad)
