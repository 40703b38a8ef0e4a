"""The process's share of the cores: what the chains' threads are counted from."""

from __future__ import annotations

import os

import pytest

from bayesdock import runtime
from samplers.chains import default_workers


@pytest.mark.parametrize("value, expect", [("1", 1), ("3", 3), ("0", None), ("-2", None), ("many", None), (None, None)])
def test_cores_is_the_batch_workers_share_when_set(monkeypatch, value, expect):
    if value is None:
        monkeypatch.delenv(runtime.CORES_VARIABLE, raising=False)
    else:
        monkeypatch.setenv(runtime.CORES_VARIABLE, value)
    assert runtime.cores() == (expect if expect is not None else (os.cpu_count() or 1))


def test_chains_take_one_thread_per_core_of_the_share(monkeypatch):
    monkeypatch.setenv(runtime.CORES_VARIABLE, "1")
    assert default_workers(4) == 1
    monkeypatch.setenv(runtime.CORES_VARIABLE, "3")
    assert default_workers(4) == 3 and default_workers(2) == 2
