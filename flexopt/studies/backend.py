"""Execution backends: run independent study tasks serially, in worker processes, or anywhere else.

A task is a top-level (picklable) function of plain data returning plain data
(:func:`flexopt.studies.tasks.execute_task`), so any executor can run it.  A
backend implements :class:`Backend` (``map``, ``close``, context manager) and is
registered once, by name, with :func:`register_backend`; ``make_backend`` and
the CLI's ``--backend`` option list the registered names.  ``on_done(index,
result)`` is called in the calling process as each task finishes (in
completion order), which is where the runner stores per-point results
atomically and advances progress bars.

Cancellation.  ``close(cancel=True)`` must stop the workers promptly (not wait
for running tasks) and be idempotent: the runner calls it when a run is
interrupted (SIGINT, SIGTERM: :mod:`flexopt.studies.interrupts`) or fails,
before it writes the finished points' tables, and the CLI's ``with`` block
calls it again.  :class:`ProcessBackend` terminates its worker processes;
its workers ignore SIGINT (the parent decides), die on SIGTERM and die with
the parent (:func:`~flexopt.studies.interrupts.worker_signals`).

A task whose planner kind is registered in a module the worker has not imported
carries that module's name (``planner_module``) and imports it: workers that do
not fork from the study's process (spawn, Dask) find the kind too, provided the
module is importable there.

A backend that cannot start (e.g. an unreachable Dask scheduler) raises
:class:`BackendUnavailable` from ``__enter__``, before any task runs or any
file is written; the CLI turns it into exit code 2.  Factories may accept
keyword options (``make_backend(..., scheduler=...)``).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence

__all__ = ["Backend", "SerialBackend", "ProcessBackend", "make_backend", "register_backend", "BACKENDS",
           "BackendUnavailable"]

OnDone = Callable[[int, Any], None]


class BackendUnavailable(RuntimeError):
    """A backend could not start (missing optional dependency, unreachable scheduler): nothing was run."""


class Backend(Protocol):
    """Maps a picklable function over items; results in input order.  Used as a context manager."""

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], on_done: OnDone | None = None) -> list:
        """``[fn(x) for x in items]`` in input order; ``on_done(i, result)`` as each finishes."""
        ...

    def close(self, cancel: bool = False) -> None:
        """Release the workers; ``cancel``: drop queued tasks and stop running ones now (idempotent)."""
        ...

    def __enter__(self) -> "Backend":
        ...

    def __exit__(self, *exc) -> None:
        ...


@dataclass(frozen=True)
class SerialBackend:
    """Run tasks one after the other in this process (debugging, tiny studies)."""

    def close(self, cancel: bool = False) -> None:
        """Nothing to release."""
        pass

    def __enter__(self) -> "SerialBackend":
        return self

    def __exit__(self, *exc) -> None:
        pass

    def map(self, fn, items, on_done: OnDone | None = None) -> list:
        """``[fn(x) for x in items]``, one after the other; ``on_done(i, result)`` after each."""
        out = []
        for i, item in enumerate(items):
            r = fn(item)
            out.append(r)
            if on_done is not None:
                on_done(i, r)
        return out


class ProcessBackend:
    """Run tasks in a pool of worker processes (``concurrent.futures.ProcessPoolExecutor``).

    Compiled numba code is the expensive part of a fresh worker (several
    seconds per kernel, per process).  With the ``fork`` start method and
    ``warmup=True`` (the default on Linux) the calling process compiles what
    the tasks need before the pool is forked, so that the workers inherit the
    compiled code: study tasks (items that carry an ``arm``) are warmed by
    :func:`flexopt.studies.warm.warm_up` once per arm structure, other items
    by running the first one here.
    With ``spawn`` each worker compiles (or loads from numba's disk cache) once
    and the pool is reused across calls until :meth:`close`.

    Parameters
    ----------
    workers : int
        Number of worker processes (>= 1).
    start_method : {"fork", "spawn", "forkserver"}, optional
        Default: ``fork`` where available, else ``spawn``.
    warmup : bool
        Compile in this process before the pool forks (study warm-up, or the first task).
    """

    def __init__(self, workers: int = 2, start_method: str | None = None, warmup: bool = True):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"ProcessBackend.workers must be an integer >= 1, got {workers!r}")
        methods = multiprocessing.get_all_start_methods()
        if start_method is None:
            start_method = "fork" if "fork" in methods else "spawn"
        if start_method not in methods:
            raise ValueError(f"ProcessBackend.start_method must be one of {methods}, got {start_method!r}")
        self.workers = workers
        self.start_method = start_method
        self.warmup = bool(warmup)
        self._pool: ProcessPoolExecutor | None = None
        self._warmed: set[str] = set()

    def __repr__(self) -> str:
        return f"ProcessBackend(workers={self.workers}, start_method={self.start_method!r}, warmup={self.warmup})"

    @property
    def _forking(self) -> bool:
        return self.start_method == "fork"

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            from .interrupts import worker_signals

            ctx = multiprocessing.get_context(self.start_method)
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=worker_signals)
        return self._pool

    def map(self, fn, items, on_done: OnDone | None = None) -> list:
        """``[fn(x) for x in items]`` on the worker processes, in input order; ``on_done`` in completion order."""
        items = list(items)
        results: list = [None] * len(items)
        first = 0
        if items and self.warmup and self._forking and not self._warm_study(items):
            results[0] = fn(items[0])  # compiles here; the forked workers inherit it
            if on_done is not None:
                on_done(0, results[0])
            first = 1
        rest = range(first, len(items))
        if len(rest) == 0:
            return results
        if len(rest) == 1 or self.workers == 1:
            for i in rest:
                results[i] = fn(items[i])
                if on_done is not None:
                    on_done(i, results[i])
            return results
        pool = self._executor()
        futures: dict[Future, int] = {pool.submit(fn, items[i]): i for i in rest}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    i = futures[f]
                    results[i] = f.result()
                    if on_done is not None:
                        on_done(i, results[i])
        except BaseException:
            from .interrupts import acknowledge

            acknowledge()
            for f in pending:
                f.cancel()
            self.close(cancel=True)
            raise
        if self._forking:
            self.close()  # fork afresh next time, after the next warm-up
        return results

    def _warm_study(self, items) -> bool:
        """Warm this process for the arm structures among study task items; False when there are none."""
        from .warm import study_warmups, warm_up

        arms = study_warmups(items)
        for key, arm in arms.items():
            if key not in self._warmed:
                try:
                    warm_up(arm)
                except Exception:  # noqa: BLE001 - the tasks report their own errors
                    pass
                self._warmed.add(key)
        return bool(arms)

    def close(self, cancel: bool = False) -> None:
        """Shut the worker pool down; ``cancel``: drop queued tasks and terminate the workers now
        (SIGTERM, then SIGKILL after 2 s) instead of waiting for their tasks (idempotent)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if not cancel:
            pool.shutdown(wait=True)
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + 2.0
        for p in procs:
            p.join(timeout=max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(timeout=1.0)

    def __enter__(self) -> "ProcessBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close(cancel=exc[0] is not None)


BACKENDS: dict[str, Callable[..., Backend]] = {}
"""Registered backends: ``name -> factory(workers, **options) -> Backend``."""


def register_backend(name: str) -> Callable:
    """Decorator: register ``factory(workers: int, **options) -> Backend`` under ``name`` (replacing an earlier one)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a backend name must be an identifier, got {name!r}")

    def deco(factory: Callable[[int], Backend]) -> Callable[[int], Backend]:
        BACKENDS[name] = factory
        return factory

    return deco


@register_backend("serial")
def _serial(workers: int) -> Backend:
    return SerialBackend()


@register_backend("process")
def _process(workers: int) -> Backend:
    return ProcessBackend(workers=max(1, workers))


def make_backend(workers: int | None = None, name: str | None = None, **options) -> Backend:
    """The backend ``name`` (see :data:`BACKENDS`) with ``workers`` workers.

    Without a name: ``workers`` <= 1 gives :class:`SerialBackend`, otherwise a
    :class:`ProcessBackend`.  ``workers=None`` means ``min(2, os.cpu_count())``.
    ``options`` go to the factory (e.g. ``scheduler=`` for ``"dask"``).
    """
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    if name is None:
        name = "serial" if workers <= 1 else "process"
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; registered: {', '.join(BACKENDS)}")
    return BACKENDS[name](workers, **options)
