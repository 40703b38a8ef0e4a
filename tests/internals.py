"""The library's internals that tests check directly, reached in this one place.

A test uses the public names of a module, or one of the internals below: functions whose exact
behaviour the tests pin down although they are no part of the API (a step of the pipeline's
feedback, a term of the geometric class likelihood, ...).  Whoever renames or folds one of them
changes it here and sees at once which tests depend on it.  Each is re-exported under its own name.
"""

from bayesdock.dock import _corner_ends_seen  # a box face's ends as the planner reads them
from bayesdock.feedback import _piece  # one side of the feedback's cut as a patch
from bayesdock.pipeline import _feedback  # the Gaussian EM's feedback round
from bayesdock.recognition import (  # terms of the geometric class likelihoods
    _part_of_log_uniform,
    _part_of_uniform,
    _share_ratio,
    _through_ratio,
)
from bayesdock.target import _height_log_likelihood  # the target height's likelihood
from reports import _plots as report_plots  # the report's figures, each drawn alone
from reports._model import normalise as report_model  # a result read as the report's model
from reports._plots import _dict_get  # the report's reader of optional diagnostics
from reports.benchmarks_page import _domain_table  # the benchmark page's domain-shift table
from samplers.families.patch.moves.birthdeath import _junk_draw  # the junk birth's proposal draw
from sim.closed_loop import _scene  # the closed loop's scene builder

__all__ = ["_corner_ends_seen", "_piece", "_feedback", "_part_of_log_uniform",
           "_part_of_uniform", "_share_ratio", "_through_ratio", "_height_log_likelihood", "_dict_get", "report_plots",
           "report_model", "_domain_table", "_junk_draw", "_scene"]
