"""What the test folders share.

The tests are in three folders: ``unit`` (one module or function at a time), ``statistical``
(samplers checked by statistics: prior recovery, Geweke, known posteriors, cross-checks) and
``integration`` (commands, the pipeline end to end, the closed loop, the reports, the code's
shape).  The helpers beside this file (``fakes.py``, ``patch_reference.py``) and the data in
``data/`` and ``golden/`` serve all three.  This folder and the three are put on ``sys.path``, so
that a test imports the helpers, and the scenes and fixtures another test module defines (the mode
jump's tests use ``test_plane3d``'s and ``test_checkpoint``'s), by name whichever folder runs.
"""

import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
# the checkout's root too, so that a test imports ``benchmarks`` however pytest was started
for _d in (TESTS.parent, TESTS, TESTS / "unit", TESTS / "statistical", TESTS / "integration"):
    if str(_d) not in sys.path:
        sys.path.insert(0, str(_d))
