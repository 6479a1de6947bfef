"""The typed records of the study layer: what a task takes, what it returns, and their one plain-data form.

A task (:mod:`flexopt.studies.tasks`) takes a frozen *task record* and returns a frozen *result record*:

================  ====================  ===================================================================
task              takes                 returns
================  ====================  ===================================================================
``plan``          :class:`PlanTask`     :class:`PlanRecord`: the plan's status, the shared planner contract
                                        (``J``, ``J_tilde``, ...), the trajectory, and the planner kind's
                                        own scalar ``facts`` (``n_recursions``, ``tf_min``, ...)
``run``           :class:`RunTask`      :class:`RunRecord`: the closed loop's status, ``metrics`` (the
                                        summary row of :meth:`~flexopt.simulation.metrics.RunMetrics.as_row`),
                                        time series and the export record
``sweep``         :class:`SweepTask`    :class:`SweepRecord`: an |e|^2 point, or a plan and its closed loop
``adapt``         :class:`AdaptTask`    :class:`AdaptRecord`: one row per iteration of the ``[adapt]`` loop
``robustness``    :class:`ChunkTask`    :class:`ChunkRecord`: one row per plant of a chunk
================  ====================  ===================================================================

Every record is serialised here and only here: ``record.to_data()`` is the JSON point the
:class:`~flexopt.studies.results.ResultStore` writes (flat, the same keys as the record's fields, NaN as
null), ``Record.from_data(d)`` reads it back; :func:`task_from_data` builds a task record from plain data
(``{"task": "plan", ...}``).  t_f is ``tf`` (s) from the study file to the records; the tables name it
``tf_s`` at the CSV boundary (one documented rename, :mod:`flexopt.studies.tables`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Mapping

import numpy as np

from ..numerics.values import as_float, finite_or_none
from ..diagnostics import WarningRecord

__all__ = ["to_jsonable", "finite_or_none", "as_float", "Setup", "SpecRef", "PlanTask", "RunTask", "SweepTask",
           "AdaptTask", "ChunkTask", "TASK_RECORDS", "task_from_data", "PlanRecord", "RunRecord", "SweepRecord",
           "AdaptRecord", "ChunkRecord", "ExportRecord", "Record", "RESULT_RECORDS", "error_data"]


# ============================================================================= plain data
def to_jsonable(obj: Any) -> Any:
    """Plain JSON data from numpy arrays/scalars, tuples, dataclasses; NaN/inf become None."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if hasattr(obj, "__dataclass_fields__"):
        from dataclasses import asdict

        return to_jsonable(asdict(obj))
    return obj


# ============================================================================= task records (inputs)
@dataclass(frozen=True)
class SpecRef:
    """A planner or controller entry as task data: its physics keys (``kind`` included) and the module that
    registers its kind (a worker imports it before it validates the data)."""

    data: dict
    module: str | None = None


@dataclass(frozen=True, kw_only=True)
class Setup:
    """What every task of a study shares: ``[arm]`` data, the motion's end points, tolerances, ``[limits]``."""

    arm: dict
    theta0: tuple
    thetaf: tuple
    rtol: float
    atol: float
    limits: dict | None = None


@dataclass(frozen=True, kw_only=True)
class _Task:
    task: ClassVar[str] = ""
    setup: Setup

    def to_data(self) -> dict:
        """Plain data: ``{"task": name, **setup, **fields}`` (the inverse of :func:`task_from_data`)."""
        out: dict[str, Any] = {"task": self.task, **{f.name: getattr(self.setup, f.name) for f in fields(Setup)}}
        for f in fields(self):
            if f.name == "setup":
                continue
            v = getattr(self, f.name)
            if isinstance(v, SpecRef):
                out.update({f.name: v.data, f"{f.name}_module": v.module})
            else:
                out[f.name] = v
        return out


@dataclass(frozen=True, kw_only=True)
class PlanTask(_Task):
    """Plan one joint trajectory: a planner entry at one t_f."""

    task: ClassVar[str] = "plan"
    tf: float
    planner: SpecRef


@dataclass(frozen=True, kw_only=True)
class RunTask(_Task):
    """One closed-loop run of a plan (Eq. 13): controller, simulation options (with the controller's period),
    scenario; ``series``: store the time series and the export record."""

    task: ClassVar[str] = "run"
    planner: SpecRef
    trajectory: dict
    controller: SpecRef
    simulation: dict
    scenario: dict
    series: bool = True
    planned_gain: dict | None = None


@dataclass(frozen=True, kw_only=True)
class SweepTask(_Task):
    """One t_f of the sweep: ``what = "e2"`` (|e|^2 of the quintic, Fig. 3) or ``"closed_loop"`` (a planner's
    plan and its closed loop on one scenario)."""

    task: ClassVar[str] = "sweep"
    what: str
    tf: float
    planner: SpecRef | None = None
    controller: SpecRef | None = None
    simulation: dict | None = None
    scenario: dict | None = None

    def plan_task(self) -> PlanTask:
        """The plan of a closed-loop sweep point."""
        return PlanTask(setup=self.setup, tf=self.tf, planner=self.planner)


@dataclass(frozen=True, kw_only=True)
class AdaptTask(_Task):
    """The ``[adapt]`` loop at one t_f; ``plants``: Perturbation data each adapted plan also runs on."""

    task: ClassVar[str] = "adapt"
    tf: float
    adapt: dict
    planner: SpecRef | None
    controller: SpecRef
    simulation: dict
    scenario: dict
    plants: tuple = ()


@dataclass(frozen=True, kw_only=True)
class ChunkTask(_Task):
    """One chunk of plants (Perturbation data) of one plan's closed loop (the robustness part)."""

    task: ClassVar[str] = "robustness"
    planner: SpecRef
    trajectory: dict
    controller: SpecRef
    simulation: dict
    plants: tuple
    stability: bool = True
    planned_gain: dict | None = None


_REFS = ("planner", "controller")  # the task fields that are SpecRef: data + "<field>_module" in plain data

TASK_RECORDS: dict[str, type] = {c.task: c for c in (PlanTask, RunTask, SweepTask, AdaptTask, ChunkTask)}
"""Task name -> task record class."""


def task_from_data(d: Mapping) -> _Task:
    """A task record from plain data (``{"task": "plan", "arm": ..., "planner": {...}, ...}``); KeyError or
    TypeError for data that does not describe one."""
    cls = TASK_RECORDS[d["task"]]
    setup = Setup(**{f.name: d[f.name] for f in fields(Setup) if f.name in d})
    kw: dict[str, Any] = {}
    for f in fields(cls):
        if f.name == "setup":
            continue
        if f.name in _REFS:
            module = d[f"{f.name}_module"] if f"{f.name}_module" in d else None
            kw[f.name] = SpecRef(d[f.name], module) if f.name in d and d[f.name] is not None else None
        elif f.name in d:
            kw[f.name] = d[f.name]
    return cls(setup=setup, **kw)


# ============================================================================= result records (outputs)
def error_data(exc: BaseException, seconds: float) -> dict:
    """The plain data of a task that raised: ``status = "error"``, the message and the traceback."""
    import traceback

    return {"status": "error", "message": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
            "seconds": seconds}


def _warnings(v) -> tuple[WarningRecord, ...]:
    return tuple(w if isinstance(w, WarningRecord) else WarningRecord.from_dict(w) for w in (v or ()))


@dataclass(frozen=True, kw_only=True)
class Record:
    """A task's result: ``status`` (:data:`~flexopt.studies.tasks.TASK_STATUSES`), ``message``, timings."""

    status: str
    message: str = ""
    seconds: float | None = None
    traceback: str | None = None
    warnings: tuple[WarningRecord, ...] = ()

    def to_data(self) -> dict:
        """The JSON point: every field that is set (None fields left out), warnings as plain dicts."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "warnings":
                out["warnings"] = [w.as_dict() for w in v]
            elif f.name == "facts":
                out.update({k: x for k, x in v.items() if k not in out})
            elif isinstance(v, (Record, ExportRecord)):
                out[f.name] = v.to_data()
            elif v is not None:
                out[f.name] = v
        return to_jsonable(out)

    @classmethod
    def from_data(cls, d: Mapping | None):
        """The record of a JSON point (unknown keys ignored, except a plan's ``facts``); None for None."""
        if d is None:
            return None
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names and k != "facts"}
        kw["warnings"] = _warnings(d["warnings"] if "warnings" in d else ())
        kw.setdefault("status", "error")
        return cls._more(kw, d)

    @classmethod
    def _more(cls, kw: dict, d: Mapping):
        return cls(**kw)

    @property
    def ok(self) -> bool:
        """True for ``status == "success"``."""
        return self.status == "success"


#: the keys of a plan point that are not facts of the planner kind (the store adds key and point)
_PLAN_META = ("key", "point")


@dataclass(frozen=True, kw_only=True)
class PlanRecord(Record):
    """A plan (``plan`` task): the shared planner contract, the joint trajectory and the kind's own facts.

    ``facts``: the other scalar fields of the planner's result class and of its ``record()`` (e.g.
    ``n_recursions``, ``J_quintic``, ``J_recursion``, ``nfe``, ``tf_min``, ``binding_constraint``); read
    one with :meth:`fact` (None when this kind does not have it).
    """

    kind: str | None = None
    role: str | None = None
    solver_status: str | None = None
    solver_message: str | None = None
    converged: bool | None = None
    J: float | None = None
    J_tilde: float | None = None
    iterations: int | None = None
    solver_seconds: float | None = None
    B: list | None = None
    e2: float | None = None
    recursion_status: str | None = None
    peak_deflection_ratio: float | None = None
    planned_gain: dict | None = None
    trajectory: dict | None = None
    facts: dict = field(default_factory=dict)

    def fact(self, name: str):
        """The planner kind's own scalar ``name`` (None when it has none)."""
        return self.facts[name] if name in self.facts else None

    @classmethod
    def _more(cls, kw: dict, d: Mapping):
        names = {f.name for f in fields(cls)}
        kw["facts"] = {k: v for k, v in d.items() if k not in names and k not in _PLAN_META}
        return cls(**kw)

    def without_trajectory(self) -> "PlanRecord":
        """The same record without its trajectory (a sweep point stores the plan's numbers only)."""
        from dataclasses import replace

        return replace(self, trajectory=None)


@dataclass(frozen=True)
class ExportRecord:
    """What ``flexopt export`` needs of a run (:func:`flexopt.studies.tasks.export_record`): the joint
    trajectory (PPoly data), the :class:`~flexopt.control.reference.ReferenceFit` data of u_ff (Eq. 10)
    and the tip deflections, the gain data; or the ``error`` that kept it from being made."""

    trajectory: dict | None = None
    reference: dict | None = None
    gain: dict | None = None
    error: str | None = None

    def to_data(self) -> dict:
        """Plain data (the fields that are set)."""
        return {k: v for k, v in (("trajectory", self.trajectory), ("reference", self.reference),
                                  ("gain", self.gain), ("error", self.error)) if v is not None}

    @classmethod
    def from_data(cls, d: Mapping | None) -> "ExportRecord | None":
        """Inverse of :meth:`to_data` (None for None)."""
        return None if d is None else cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})

    @property
    def usable(self) -> bool:
        """True when it holds a trajectory, a reference and a gain."""
        return self.error is None and None not in (self.trajectory, self.reference, self.gain)


@dataclass(frozen=True, kw_only=True)
class RunRecord(Record):
    """A closed-loop run (``run`` task): ``metrics`` is its summary row (``residual_peak_m``, ``peak_u1_Nm``,
    ...); ``series`` the decimated time series and ``export`` the export record (when stored)."""

    sim_status: str | None = None
    sim_message: str | None = None
    blowup_time: float | None = None
    sim_seconds: float | None = None
    metrics: dict = field(default_factory=dict)
    series: dict | None = None
    export: ExportRecord | None = None

    @classmethod
    def _more(cls, kw: dict, d: Mapping):
        if "export" in kw and isinstance(kw["export"], Mapping):
            kw["export"] = ExportRecord.from_data(kw["export"])
        return cls(**kw)


@dataclass(frozen=True, kw_only=True)
class SweepRecord(Record):
    """A sweep point: ``e2``, ``recursion_status``, ``peak_deflection_ratio`` of an |e|^2 point, or the
    ``plan`` (without its trajectory), ``metrics`` and ``sim_status`` of a closed-loop point."""

    e2: float | None = None
    recursion_status: str | None = None
    peak_deflection_ratio: float | None = None
    plan: PlanRecord | None = None
    metrics: dict = field(default_factory=dict)
    sim_status: str | None = None

    @classmethod
    def _more(cls, kw: dict, d: Mapping):
        kw["plan"] = PlanRecord.from_data(kw["plan"]) if "plan" in kw else None
        return cls(**kw)


@dataclass(frozen=True, kw_only=True)
class AdaptRecord(Record):
    """The ``[adapt]`` loop at one t_f: ``rows`` (one per iteration,
    :meth:`~flexopt.planners.adaptive.AdaptIteration.as_row`) and ``plants`` (per iteration, the plan's rows
    on the Monte Carlo plants)."""

    rows: tuple = ()
    plants: tuple = ()

    @classmethod
    def _more(cls, kw: dict, d: Mapping):
        kw["rows"] = tuple(kw["rows"]) if "rows" in kw else ()
        kw["plants"] = tuple(kw["plants"]) if "plants" in kw else ()
        return cls(**kw)


@dataclass(frozen=True, kw_only=True)
class ChunkRecord(Record):
    """One chunk of plants (``robustness`` task): ``rows``, one
    :func:`~flexopt.simulation.robustness.plant_row` per plant, in plant order."""

    rows: tuple = ()

    @classmethod
    def _more(cls, kw: dict, d: Mapping):
        kw["rows"] = tuple(kw["rows"]) if "rows" in kw else ()
        return cls(**kw)


RESULT_RECORDS: dict[str, type] = {"plan": PlanRecord, "run": RunRecord, "sweep": SweepRecord,
                                   "adapt": AdaptRecord, "robustness": ChunkRecord}
"""Task name -> the record class it returns."""
