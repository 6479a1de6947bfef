"""Dask distributed backend: study tasks on a LocalCluster or on an existing Dask cluster.

::

    flexopt run studies/paper.toml --backend dask -j 4            # LocalCluster: 4 worker processes
    flexopt run studies/paper.toml --scheduler tcp://host:8786    # an existing cluster (implies dask)
    DASK_SCHEDULER_ADDRESS=tcp://host:8786 flexopt run studies/paper.toml --backend dask

:class:`DaskBackend` implements :class:`~flexopt.studies.backend.Backend`:

* ``map(fn, items, on_done)`` submits one task per item (``pure=False`` and a
  key unique to this call: two equal items are two tasks) and collects them
  with ``distributed.as_completed``: ``on_done(i, result)`` runs in the
  calling process as each task finishes, which is where the runner stores
  the point atomically, so an interrupted run resumes as with any backend.
* A worker that dies (killed, out of memory) loses no task: the scheduler
  reschedules what it held on the other workers (up to
  ``distributed.scheduler.allowed-failures`` deaths per task); a task that
  still ends in ``KilledWorker`` is resubmitted ``resubmit`` more times.
  Every index gets exactly one ``on_done``; a nanny restarts the worker.
* A task function that raises gives, in its place, the error record
  ``{"status": "error", "message", "traceback"}`` (the runner stores it as a
  failed point) and the other tasks go on; ``retries`` re-runs raising tasks
  (default 0: the study's task functions never raise and are deterministic).
* An unreachable scheduler raises
  :class:`~flexopt.studies.backend.BackendUnavailable` from ``__enter__``,
  before any task is submitted (the CLI exits with code 2, writing nothing).
* The worker plugin ``WarmKernels`` warms every worker, those that join or
  are restarted later included, for each arm structure the tasks carry
  (:func:`flexopt.studies.warm.warm_up`: the model and its compiled kernels).

``distributed`` is imported only when a backend starts (the optional extra
``flexopt[dask]``); importing this module costs nothing.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import os
import traceback
import uuid
from typing import Any, Callable, Sequence

from .backend import BackendUnavailable, OnDone, register_backend
from .warm import study_warmups, warm_up

__all__ = ["DaskBackend", "SCHEDULER_ENV", "error_record"]

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
"""Environment variable with the scheduler address used when none is given."""


def _distributed():
    try:
        import distributed
    except ImportError as exc:  # the optional extra is missing
        raise BackendUnavailable("the dask backend needs dask.distributed: pip install 'flexopt[dask]'") from exc
    return distributed


def error_record(exc: BaseException, tb=None) -> dict:
    """The result recorded for a task whose function raised: status ``error``, message and traceback."""
    text = "".join(traceback.format_exception(type(exc), exc, tb if tb is not None else exc.__traceback__))
    return {"status": "error", "message": f"{type(exc).__name__}: {exc}", "traceback": text}


def _plugin_class():
    """``WarmKernels``: created on first use so that importing this module does not import distributed."""
    cls = globals().get("_WarmKernels")
    if cls is not None:
        return cls
    distributed = _distributed()

    class WarmKernels(distributed.WorkerPlugin):
        """Worker plugin: :func:`~flexopt.studies.warm.warm_up` one arm structure when a worker starts."""

        idempotent = True  # registering it again (another run on the same cluster) is a no-op

        def __init__(self, arm: dict, sample_period: float = 0.002):
            self.arm = arm
            self.sample_period = float(sample_period)
            self.timings: dict | None = None
            self.error: str | None = None

        async def setup(self, worker) -> None:
            """Compile (or load) the kernels in a thread: the worker's event loop stays responsive."""
            try:
                self.timings = await asyncio.to_thread(warm_up, self.arm, self.sample_period)
            except Exception as exc:  # noqa: BLE001 - the tasks report their own errors
                self.error = f"{type(exc).__name__}: {exc}"

    WarmKernels.__module__ = __name__
    WarmKernels.__qualname__ = "WarmKernels"
    globals()["_WarmKernels"] = WarmKernels
    return WarmKernels


def __getattr__(name: str):
    if name == "WarmKernels":  # pickle finds the plugin class by name on the workers
        return _plugin_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class DaskBackend:
    """Run tasks on a Dask cluster (``dask.distributed``).

    Parameters
    ----------
    workers : int
        Worker processes of the LocalCluster started when no scheduler is
        given (1 thread each).  Ignored for an existing cluster.
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``); default
        ``$DASK_SCHEDULER_ADDRESS``; neither: a LocalCluster.
    warm : bool
        Register the ``WarmKernels`` worker plugin for each arm structure the
        tasks carry (see :func:`~flexopt.studies.warm.study_warmups`).
    retries : int
        Re-runs of a task whose function raised (``Client.map(retries=)``).
    resubmit : int
        Resubmissions of a task that ended in ``KilledWorker``.
    connect_timeout : float, optional
        Seconds to wait for the scheduler (default: dask's
        ``distributed.comm.timeouts.connect``).
    cluster_options : dict, optional
        Extra keyword arguments of ``distributed.LocalCluster``.
    """

    def __init__(self, workers: int = 2, scheduler: str | None = None, *, warm: bool = True, retries: int = 0,
                 resubmit: int = 2, connect_timeout: float | None = None, cluster_options: dict | None = None):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"DaskBackend.workers must be an integer >= 1, got {workers!r}")
        for name, v in (("retries", retries), ("resubmit", resubmit)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"DaskBackend.{name} must be an integer >= 0, got {v!r}")
        self.workers = workers
        self.scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
        self.warm = bool(warm)
        self.retries = retries
        self.resubmit = resubmit
        self.connect_timeout = connect_timeout
        self.cluster_options = dict(cluster_options or {})
        self.warmups: Callable[[Sequence[Any]], dict] = study_warmups
        self._client = None
        self._cluster = None
        self._warmed: set[str] = set()
        self._pending: set = set()

    def __repr__(self) -> str:
        where = self.scheduler or f"LocalCluster({self.workers} workers)"
        return f"DaskBackend({where})"

    def describe(self) -> str:
        """One line for the user: scheduler, workers, dashboard (the CLI prints it)."""
        if self._client is None:
            return repr(self)
        info = self._client.scheduler_info()
        what = "LocalCluster" if self._cluster is not None else "Dask scheduler"
        link = getattr(self._client, "dashboard_link", None)
        return (f"dask: {what} {info.get('address', self.scheduler)}, {len(info.get('workers', {}))} worker(s)"
                + (f", dashboard {link}" if link else ""))

    # ------------------------------------------------------------------ life cycle
    @property
    def client(self):
        """The ``distributed.Client`` (started on first use)."""
        return self.start()._client

    def start(self) -> "DaskBackend":
        """Connect to the scheduler, or start the LocalCluster; :class:`BackendUnavailable` if impossible."""
        if self._client is not None:
            return self
        distributed = _distributed()
        if self.scheduler:
            timeout = self.connect_timeout
            kw = {} if timeout is None else {"timeout": timeout}
            try:
                self._client = distributed.Client(self.scheduler, set_as_default=False, **kw)
            except (OSError, TimeoutError, ValueError) as exc:
                import dask

                waited = timeout if timeout is not None else dask.config.get("distributed.comm.timeouts.connect")
                raise BackendUnavailable(f"cannot reach the Dask scheduler at {self.scheduler!r} "
                                         f"(waited {waited}; DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT sets the wait): "
                                         f"{type(exc).__name__}: {exc}") from None
            return self
        opts = {"n_workers": self.workers, "threads_per_worker": 1, "processes": True, "dashboard_address": ":0",
                "silence_logs": logging.ERROR, **self.cluster_options}
        try:
            self._cluster = distributed.LocalCluster(**opts)
            self._client = distributed.Client(self._cluster, set_as_default=False)
        except Exception as exc:  # noqa: BLE001 - a cluster that cannot start is an unavailable backend
            self.close()
            raise BackendUnavailable(f"cannot start a Dask LocalCluster: {type(exc).__name__}: {exc}") from exc
        return self

    def close(self, cancel: bool = False) -> None:
        """Cancel what is pending (``cancel``), close the client and the LocalCluster (if this backend started it)."""
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        self._warmed.clear()
        if client is not None:
            if cancel and self._pending:
                try:
                    client.cancel(list(self._pending))
                except Exception:  # noqa: BLE001 - closing anyway
                    pass
            self._pending = set()
            client.close()
        if cluster is not None:
            cluster.close()

    def __enter__(self) -> "DaskBackend":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close(cancel=exc[0] is not None)

    # ------------------------------------------------------------------ warm workers
    def warm_up(self, items: Sequence[Any]) -> dict:
        """Register ``WarmKernels`` for each arm structure among ``items`` not warmed yet; worker -> status."""
        if not self.warm:
            return {}
        client = self.client
        plugin = _plugin_class()
        out: dict = {}
        for key, arm in self.warmups(items).items():
            if key in self._warmed:
                continue
            name = "flexopt-warm-" + hashlib.sha256(key.encode()).hexdigest()[:12]
            out.update(client.register_plugin(plugin(arm), name=name) or {})
            self._warmed.add(key)
        return out

    # ------------------------------------------------------------------ map
    def map(self, fn, items, on_done: OnDone | None = None) -> list:
        """``[fn(x) for x in items]`` on the cluster, in input order; ``on_done(i, result)`` in completion order."""
        items = list(items)
        if not items:
            return []
        distributed = _distributed()
        client = self.client
        self.warm_up(items)
        token = uuid.uuid4().hex[:12]
        name = getattr(fn, "__name__", "task")
        keys = [f"{name}-{i}-{token}" for i in range(len(items))]
        futures = client.map(fn, items, key=keys, retries=self.retries, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        attempts = [0] * len(items)
        results: list = [None] * len(items)
        self._pending = set(futures)
        stream = distributed.as_completed(futures, loop=client.loop)
        try:
            for fut in stream:
                i = index.pop(fut.key)
                self._pending.discard(fut)
                if fut.status == "finished":
                    result = fut.result()
                elif fut.status == "error":
                    exc = fut.exception()
                    if isinstance(exc, distributed.KilledWorker) and attempts[i] < self.resubmit:
                        attempts[i] += 1
                        again = client.submit(fn, items[i], key=f"{keys[i]}-r{attempts[i]}", retries=self.retries,
                                              pure=False)
                        index[again.key] = i
                        self._pending.add(again)
                        stream.add(again)
                        fut.release()
                        continue
                    result = error_record(exc, fut.traceback())
                else:  # cancelled: the scheduler is gone or the client closed
                    raise RuntimeError(f"Dask task {fut.key} was {fut.status} (lost the scheduler?); "
                                       f"the finished points are stored")
                fut.release()
                results[i] = result
                if on_done is not None:
                    on_done(i, result)
        except BaseException:
            if self._pending:
                try:
                    client.cancel(list(self._pending))
                except Exception:  # noqa: BLE001 - re-raising the original error
                    pass
            raise
        finally:
            self._pending = set()
        return results


@register_backend("dask")
def _dask(workers: int, scheduler: str | None = None, **options) -> DaskBackend:
    return DaskBackend(workers=max(1, workers), scheduler=scheduler, **options)
