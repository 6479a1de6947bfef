"""Study files (TOML -> validated pydantic config), the runner, execution backends and result files.

>>> from flexopt.studies import load_study, run_study          # doctest: +SKIP
>>> run = run_study(load_study("studies/quick.toml"), "reports/quick")  # doctest: +SKIP
>>> run.summary[["planner", "scenario", "residual_peak_m"]]       # doctest: +SKIP
"""

from .backend import (BACKENDS, Backend, BackendUnavailable, ProcessBackend, SerialBackend, make_backend,
                      register_backend)
from .backend_dask import DaskBackend  # registers "dask" (distributed is imported when it starts)
from .errors import Issue, StudyError
from .bounds import LIMITS, Limits
from .results import OutputDirError, ResultsError, ResultStore, StudyResults, load_results
from .planners import PlannerSpec, PlanProblem, planner_kinds, register_planner
from .controllers import ControllerSpec, controller_kinds, register_controller, register_gain_form
from .runner import NullProgress, Progress, StudyRun, run_study
from .tasks import execute_task
from .schema import LoadedStudy, Study, TfGrid, check_study, load_study, parse_study, parse_tf_grid

__all__ = [
    "Backend", "SerialBackend", "ProcessBackend", "DaskBackend", "make_backend", "register_backend", "BACKENDS",
    "BackendUnavailable",
    "Issue", "StudyError",
    "ResultsError", "OutputDirError", "ResultStore", "StudyResults", "load_results", "LIMITS", "Limits",
    "Progress", "NullProgress", "StudyRun", "execute_task", "run_study",
    "PlannerSpec", "PlanProblem", "planner_kinds", "register_planner",
    "ControllerSpec", "controller_kinds", "register_controller", "register_gain_form",
    "LoadedStudy", "Study", "TfGrid", "check_study", "load_study", "parse_study", "parse_tf_grid",
]

from .export import ExportCheckError, ExportError, export_run  # noqa: E402
from .export_formats import EXPORT_FORMATS, read_export, register_format  # noqa: E402

__all__ += ["ExportError", "ExportCheckError", "export_run", "EXPORT_FORMATS", "read_export", "register_format"]
