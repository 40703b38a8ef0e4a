"""bayesdock: find and dock at objects in sparse 3-D LIDAR scans.

The data flow, one module per stage::

    scan file -> bayesdock.io -> bayesdock.preprocess -> bayesdock.em (MAP-EM) -> samplers.rjmcmc
              -> posterior model set -> bayesdock.classify -> bayesdock.interpret
              -> bayesdock.dock -> bayesdock.result (RESULT.json) -> reports
"""

from bayesdock import _jit  # noqa: F401  (sets the Numba cache directory first)

__version__ = "0.1.0"
