"""Study files (TOML -> validated pydantic config), the runner, execution backends and result files.

>>> from flexopt.studies import load_study, run_study          # doctest: +SKIP
>>> run = run_study(load_study("studies/quick.toml"), "reports/quick")  # doctest: +SKIP
>>> run.summary[["planner", "scenario", "residual_peak_m"]]       # doctest: +SKIP

The errors and the resource limits are imported with the package; every other name on first use
(:func:`flexopt.lazy_exports`), so that ``flexopt.studies.bounds`` or the schema loads neither the runner, the
result tables nor the exports. Any backend name imports :mod:`.backend_dask` first (it registers "dask").
"""

from typing import TYPE_CHECKING

from .. import lazy_exports
from .errors import Issue, StudyError
from .bounds import LIMITS, Limits

__all__ = [
    "Backend", "SerialBackend", "ProcessBackend", "DaskBackend", "make_backend", "register_backend", "BACKENDS",
    "BackendUnavailable",
    "Issue", "StudyError",
    "ResultsError", "OutputDirError", "ResultStore", "StudyResults", "load_results", "LIMITS", "Limits",
    "Progress", "NullProgress", "StudyRun", "execute_task", "run_study",
    "PlannerSpec", "PlanProblem", "planner_kinds", "register_planner",
    "ControllerSpec", "controller_kinds", "register_controller", "register_gain_form",
    "LoadedStudy", "Study", "TfGrid", "check_study", "load_study", "parse_study", "parse_tf_grid",
    "ExportError", "ExportCheckError", "export_run", "EXPORT_FORMATS", "read_export", "register_format",
]

_BACKENDS = ("BACKENDS", "Backend", "BackendUnavailable", "ProcessBackend", "SerialBackend", "make_backend",
             "register_backend")
_lazy_getattr, __dir__ = lazy_exports(__name__, {
    ".backend": _BACKENDS,
    ".backend_dask": ("DaskBackend",),
    ".results": ("OutputDirError", "ResultsError", "ResultStore", "StudyResults", "load_results"),
    ".planners": ("PlannerSpec", "PlanProblem", "planner_kinds", "register_planner"),
    ".controllers": ("ControllerSpec", "controller_kinds", "register_controller", "register_gain_form"),
    ".runner": ("NullProgress", "Progress", "StudyRun", "run_study"),
    ".tasks": ("execute_task",),
    ".schema": ("LoadedStudy", "Study", "TfGrid", "check_study", "load_study", "parse_study", "parse_tf_grid"),
    ".export": ("ExportCheckError", "ExportError", "export_run"),
    ".export_formats": ("EXPORT_FORMATS", "read_export", "register_format"),
})


def __getattr__(name: str):
    """A public name, imported on first use; a backend name registers "dask" first."""
    if name in _BACKENDS:
        from . import backend_dask  # noqa: F401  (registers "dask"; distributed is imported when it starts)
    return _lazy_getattr(name)


if TYPE_CHECKING:
    from .backend import (BACKENDS, Backend, BackendUnavailable, ProcessBackend, SerialBackend, make_backend,
                          register_backend)
    from .backend_dask import DaskBackend
    from .results import OutputDirError, ResultsError, ResultStore, StudyResults, load_results
    from .planners import PlannerSpec, PlanProblem, planner_kinds, register_planner
    from .controllers import ControllerSpec, controller_kinds, register_controller, register_gain_form
    from .runner import NullProgress, Progress, StudyRun, run_study
    from .tasks import execute_task
    from .schema import LoadedStudy, Study, TfGrid, check_study, load_study, parse_study, parse_tf_grid
    from .export import ExportCheckError, ExportError, export_run
    from .export_formats import EXPORT_FORMATS, read_export, register_format
