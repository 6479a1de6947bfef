"""The job engine of a study: jobs, their keys, their execution on a backend and the point store.

Every part of a run (plans, closed-loop runs, the t_f sweep, ``[adapt]``, the robustness chunks) is a list
of :class:`Job`: a task record (:mod:`flexopt.studies.records`), its :func:`key`, its labels for the
tables, and its result record once known.  :func:`execute` loads the cached points, sends the missing
ones to a :class:`~flexopt.studies.backend.Backend` (longest first), stores each point as it finishes
and reads it back as the same record a cached point gives.

Keys
----
A job's key hashes everything that determines its result (the task's data, the flexopt version and
:func:`code_hash`: the source of :mod:`flexopt.studies.tasks` and of every flexopt module it imports,
transitively: :func:`flexopt.numerics.jitcache.import_closure`).  A table, the metadata, the
orchestration or a report is not in that closure: changing them reuses every point; changing a module
the tasks import (the specs, the records, a planner kind, the physics) recomputes them.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol

from .. import __version__
from ..numerics.jitcache import import_closure
from .backend import Backend
from .records import RESULT_RECORDS, Record, to_jsonable
from .results import ResultStore
from .schema import spec_hash
from .tasks import execute_task

__all__ = ["Job", "Labels", "key", "code_hash", "execute", "tf_label", "Progress", "NullProgress",
           "RESULTS_VERSION", "FAILURE_STATUSES", "TASK_ROOT"]

RESULTS_VERSION = 2
FAILURE_STATUSES = ("solver_failed", "failed", "error")
"""Task statuses that are failures: counted in ``metadata.failures`` (exit code 1) and never reused from the cache."""

TASK_ROOT = "studies/tasks.py"
"""The task code, relative to the flexopt package: :func:`code_hash` hashes its import closure."""


class Progress(Protocol):
    """What the runner reports while it works (the CLI draws rich progress bars)."""

    def phase(self, name: str, total: int, reused: int) -> None:
        """A phase starts with ``total`` tasks of which ``reused`` come from the cache."""

    def advance(self, name: str, label: str, status: str) -> None:
        """One task of the phase finished."""

    def log(self, text: str) -> None:
        """A line of information (verbose)."""


class NullProgress:
    """Progress sink that ignores everything."""

    def phase(self, name: str, total: int, reused: int) -> None:
        """Ignored."""

    def advance(self, name: str, label: str, status: str) -> None:
        """Ignored."""

    def log(self, text: str) -> None:
        """Ignored."""


@lru_cache(maxsize=4)
def code_hash(root: str | Path | None = None) -> str:
    """Hash of the source that computes results: :data:`TASK_ROOT` and its import closure under ``root``
    (default: this flexopt), by path relative to ``root`` and content.

    Part of every point's key: results computed by other code are not reused.
    """
    root = Path(__file__).resolve().parents[1] if root is None else Path(root).resolve()
    h = hashlib.sha256()
    for f in import_closure(root / TASK_ROOT, root):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def key(*parts) -> str:
    """The key of a point: a hash of ``parts`` (the task's data), the results version, flexopt and :func:`code_hash`."""
    return spec_hash({"v": RESULTS_VERSION, "flexopt": __version__, "code": code_hash(), "parts": parts}, n=16)


def tf_label(tf: float) -> str:
    """t_f in a point's name: ``tf005.0000`` (sorts as text); bounded for any t_f (the value is in the point)."""
    return f"tf{tf:08.4f}" if tf < 1e4 else f"tf{tf:.4e}"


@dataclass(frozen=True)
class Labels:
    """What the tables know of a job besides its result (None where it does not apply).

    ``tf`` is the job's t_f (s): the plan's for a plan, a run or a chunk, the sweep point's, the
    ``[adapt]`` loop's.  ``sample_period`` is the controller's (None: continuous).
    """

    tf: float | None = None
    planner: str | None = None
    kind: str | None = None
    role: str | None = None
    m: int | None = None
    variant: bool = False
    cross_check: str | None = None
    scenario: str | None = None
    controller: str | None = None
    controller_kind: str | None = None
    sample_period: float | None = None
    loop: str | None = None
    series: str | None = None
    analysis: str | None = None
    start: int = 0
    count: int = 0
    plants: int = 0


@dataclass(eq=False)
class Job:
    """One point of a study: ``group`` (its directory in the store), ``name``, ``key`` ("" for a job that is
    never computed: a run whose plan failed), the ``task`` record, ``labels``, ``cost`` (in recursions: the
    engine sends the longest first), ``plan`` (a run's plan job), the ``result`` record and whether it was
    ``reused`` from the store."""

    group: str
    name: str
    key: str
    task: Any
    labels: Labels
    cost: float = 0.0
    plan: "Job | None" = None
    result: Record | None = None
    reused: bool = False

    @property
    def status(self) -> str | None:
        """The result's status (None while not computed)."""
        return None if self.result is None else self.result.status

    def failure_line(self) -> str:
        """``group name: status: message`` (the metadata's ``failures``)."""
        r = self.result
        return f"{self.group} {self.name}: {self.status}: {str(r.message if r else '')[:300]}"

    def record_of(self, data: dict) -> Record:
        """The result record of a stored point of this job."""
        return RESULT_RECORDS[self.task.task].from_data(data)


def execute(jobs: list[Job], store: ResultStore, backend: Backend, progress: Progress, phase: str) -> None:
    """Load the cached points of ``jobs``, compute the rest on ``backend`` (longest first), store each as it
    finishes; every job's ``result`` is then the record its stored point reads back as."""
    todo: list[Job] = []
    for j in jobs:
        cached = store.load_point(j.group, j.key)
        rec = None if cached is None else j.record_of(cached)
        if rec is not None and rec.status not in FAILURE_STATUSES:
            j.result, j.reused = rec, True
        else:
            todo.append(j)
    progress.phase(phase, len(jobs), len(jobs) - len(todo))
    todo.sort(key=lambda j: -j.cost)  # longest first: less idle time at the end of a phase

    def done(i: int, result: Record | dict) -> None:
        j = todo[i]
        data = to_jsonable(result.to_data() if isinstance(result, Record) else result)  # a backend's error dict
        j.result = j.record_of(data)  # the same record a cached point gives
        store.save_point(j.group, j.name, j.key, data, {"tf": j.labels.tf, "group": j.group})
        progress.advance(phase, j.name, str(j.result.status))

    if todo:
        backend.map(execute_task, [j.task for j in todo], on_done=done)
