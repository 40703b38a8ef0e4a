"""Runtime settings for the compiled kernels: one explicit call, nothing at import.

Kept apart from :mod:`bayesdock.jit` so that the command line can call it without importing
Numba first.
"""

from __future__ import annotations

import os

__all__ = ["configure", "cores", "CORES_VARIABLE"]

#: the environment variable that gives a process its share of the machine's cores
CORES_VARIABLE = "BAYESDOCK_CORES"


def cores() -> int:
    """The cores this process may use: ``$BAYESDOCK_CORES`` when set to a positive integer (a batch
    worker's share of the machine, set by :mod:`bayesdock.batch`), else all of them.  The chains' threads
    and their kernels' threads are shared out from this (:func:`samplers.chains.default_workers`)."""
    try:
        n = int(os.environ.get(CORES_VARIABLE, "0"))
    except ValueError:
        n = 0
    return n if n > 0 else (os.cpu_count() or 1)


def configure(*, omp_wait_policy: str | None = "PASSIVE") -> None:
    """The runtime settings of the compiled kernels, set before the first parallel kernel runs.

    Called by the command line (:func:`bayesdock.cli.main`) and the API entry points
    (:func:`bayesdock.pipeline.fit_scan`, :class:`bayesdock.model.PlaneMixtureModel`); a script
    that calls lower-level functions may call it itself.  ``omp_wait_policy``: OpenMP threads
    that spin while they wait stall badly when the machine's cores are busy with other work (a
    2-core robot computer always is), so by default they sleep (``OMP_WAIT_POLICY=PASSIVE``).  A
    value the user set in the environment is kept, and ``None`` sets nothing.  OpenMP reads the
    variable when Numba first starts its thread pool, so a later call changes nothing in this
    process (chains in spawned processes inherit it).
    """
    if omp_wait_policy and "OMP_WAIT_POLICY" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = str(omp_wait_policy)
