"""bayesdock: find and dock at objects in sparse 3-D LIDAR scans.

The data flow, one module per stage::

    scan file -> bayesdock.io -> bayesdock.preprocess -> bayesdock.em (MAP-EM) -> samplers.rjmcmc
              -> posterior model set -> bayesdock.classify -> bayesdock.interpret
              -> bayesdock.dock -> bayesdock.result (RESULT.json) -> reports

Importing it sets nothing (no environment variables, no Numba configuration): the command line
and the API entry points call :func:`bayesdock.runtime.configure` before any kernel runs.
"""

__version__ = "0.1.0"
