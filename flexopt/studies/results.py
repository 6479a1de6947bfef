"""Result files of a study run: atomic writes, per-point cache, tidy tables, loading for reports.

Layout of ``reports/<study-name>/`` (or ``--out DIR``)::

    metadata.json          study sha256, versions, Ipopt version, seeds, timings, failures; written FIRST,
                           marked incomplete (``complete: false``, the expected points), updated at the end
    .flexopt.lock          the lock a run holds on the directory (fcntl.flock): a second run waits
    study.toml             copy of the study file that produced the results
    summary.csv            one row per planner x t_f x scenario (metrics of the closed loop)
    timeseries.parquet     long format: run, planner, scenario, tf_s, t, variable, index, value (Parquet)
    sweep.csv              one row per (t_f, series): the Fig. 3 |e|^2 curve and closed-loop points
    plans.csv              planned joint trajectories (long format) of every planner (and the variants' other m)
    crosschecks.csv        collocation against its cross_check partner: J, J~, B and trajectory differences
    sensitivity.csv        robustness: residual against each plant parameter, per planner x t_f
    sensitivity_map.csv    robustness: the 2-D map (EI x tip mass)
    monte_carlo.parquet    robustness: one row per planner x t_f x Monte Carlo plant (Parquet)
    robustness.csv         robustness summary: insensitivity widths, Monte Carlo percentiles per planner x t_f
    mintime.csv            one row per minimum-time plan: t_f,min, status, binding constraint, fine-grid check
    points/plan/*.json     per-plan results   } cached by a hash of the task's configuration:
    points/run/*.json      per-run results    } a re-run recomputes only missing points
    sweep/points/*.json    per-sweep-point results
    robustness/points/*.json  per chunk of plants of one plan
    index.html, report.pdf the report (written by flexopt.reports)

Every file is written to a temporary file in the same directory and moved
into place with :func:`os.replace`, so an interrupted run never leaves a
half-written file behind (a hard exit removes the temporary files in flight,
:func:`remove_in_flight`).  A point file is named by a bounded key: at most
:data:`MAX_NAME` characters of its readable name, then the hash of its
configuration; the values (t_f, ...) are in the content (``point``).

A directory whose run was interrupted or killed has ``complete: false`` in its
metadata; :func:`load_results` still reads it and lists the points that are
missing (:attr:`StudyResults.missing`).

Large tables (the time series, the Monte Carlo plants) are Parquet (pyarrow); the small summaries
stay CSV.  Results written before the Parquet switch (``timeseries.csv``) are still read.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import pandas as pd

from .records import to_jsonable

__all__ = [
    "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_csv",
    "ResultStore", "StudyResults", "ResultsError", "OutputDirError", "load_results", "to_jsonable",
    "remove_in_flight", "SUMMARY", "TIMESERIES", "SWEEP", "PLANS", "CROSSCHECKS", "MINTIME", "ADAPT", "REMEDIES", "METADATA", "STUDY_COPY",
    "LOCK", "REPORT_FILES", "TABLES", "MAX_NAME", "atomic_write_parquet",
    "SENSITIVITY", "SENSITIVITY_MAP", "MONTE_CARLO", "ROBUSTNESS", "read_table", "TIMESERIES_CSV", "RunInfo",
]

SUMMARY = "summary.csv"
TIMESERIES = "timeseries.parquet"
TIMESERIES_CSV = "timeseries.csv"  # results written before the Parquet switch
SWEEP = "sweep.csv"
PLANS = "plans.csv"
CROSSCHECKS = "crosschecks.csv"
MINTIME = "mintime.csv"
ADAPT = "adapt.csv"
REMEDIES = "remedies.csv"
METADATA = "metadata.json"
STUDY_COPY = "study.toml"
SENSITIVITY = "sensitivity.csv"
SENSITIVITY_MAP = "sensitivity_map.csv"
MONTE_CARLO = "monte_carlo.parquet"
ROBUSTNESS = "robustness.csv"
LOCK = ".flexopt.lock"
REPORT_FILES = ("index.html", "report.pdf")
TABLES = {"runs": (SUMMARY, TIMESERIES, PLANS, CROSSCHECKS, MINTIME, ADAPT, REMEDIES), "sweep": (SWEEP,),
          "robustness": (SENSITIVITY, SENSITIVITY_MAP, MONTE_CARLO, ROBUSTNESS, REMEDIES)}
"""The tables each part of a study writes (``remedies.csv`` joins the runs and the robustness parts: rewritten
after either)."""
MAX_NAME = 96
"""Longest readable part of a point file's name (the key follows): file names stay far below 255 bytes."""


class ResultsError(Exception):
    """A results directory that cannot be read (missing or corrupt files)."""


class OutputDirError(Exception):
    """The results directory cannot be created, locked or written (read-only, full, not a directory, ...).

    ``path`` is what failed, ``reason`` the system's word for it; ``partial`` is set by the runner when
    points were computed before the failure (the CLI then exits with 1, else 2).
    """

    def __init__(self, path: str | Path, reason: str, partial: bool = False):
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason
        self.partial = partial

    @classmethod
    def from_os(cls, exc: OSError, path: str | Path | None = None) -> "OutputDirError":
        """From an OSError (its file name and strerror)."""
        where = path if path is not None else (exc.filename or "")
        return cls(where, exc.strerror or str(exc))


# ----------------------------------------------------------------------------- atomic writes
def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()
_IN_FLIGHT: set[str] = set()
_IN_FLIGHT_LOCK = threading.Lock()


def remove_in_flight() -> None:
    """Remove the temporary files of atomic writes in progress (before a hard exit; best effort)."""
    with _IN_FLIGHT_LOCK:
        paths = list(_IN_FLIGHT)
    for tmp in paths:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same directory, fsync, os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:64]}.", suffix=".tmp", dir=path.parent)
    with _IN_FLIGHT_LOCK:
        _IN_FLIGHT.add(tmp)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    finally:
        with _IN_FLIGHT_LOCK:
            _IN_FLIGHT.discard(tmp)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """UTF-8 text, atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """JSON (sorted keys, NaN-free), atomically."""
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=1, sort_keys=True, allow_nan=False) + "\n")


def atomic_write_csv(path: str | Path, df: pd.DataFrame, float_format: str | None = None) -> Path:
    """CSV via pandas (no index), atomically; ``float_format`` e.g. ``"%.6g"`` for long time series."""
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format=float_format)
    return atomic_write_text(path, buf.getvalue())


def atomic_write_parquet(path: str | Path, df: pd.DataFrame) -> Path:
    """Parquet via pandas + pyarrow (no index), atomically."""
    buf = io.BytesIO()
    df.reset_index(drop=True).to_parquet(buf, engine="pyarrow", index=False)
    return atomic_write_bytes(path, buf.getvalue())


# ----------------------------------------------------------------------------- point cache
_SAFE = re.compile(r"[^A-Za-z0-9_.+\-]")


_LOCK_FDS: set[int] = set()


def _close_lock_fds_in_child() -> None:
    """A forked worker must not keep the parent's results-directory lock alive (fork copies the fd)."""
    for fd in list(_LOCK_FDS):
        try:
            os.close(fd)
        except OSError:
            pass
    _LOCK_FDS.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_lock_fds_in_child)


def _lock_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
    except OSError:
        return ""
    return text


def point_name(name: str) -> str:
    """The readable part of a point file's name: safe characters, at most :data:`MAX_NAME` of them."""
    safe = _SAFE.sub("_", name)
    if len(safe) > MAX_NAME:
        import hashlib

        safe = safe[: MAX_NAME - 9] + "~" + hashlib.sha256(name.encode()).hexdigest()[:8]
    return safe


@dataclass(frozen=True)
class ResultStore:
    """A results directory with its per-point cache.

    Points are JSON files ``<group>/<name>-<key>.json`` (``name`` bounded by
    :func:`point_name`); ``key`` is a hash of everything that determines the
    point's result, so a point is reused only when its configuration is
    unchanged.  Every write failure is an :class:`OutputDirError`.
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    def path(self, name: str) -> Path:
        """The path of a result file ``name`` in this directory."""
        return self.root / name

    def _point_dir(self, group: str) -> Path:
        return self.root / group

    def point_file(self, group: str, name: str, key: str) -> Path:
        """Where the point ``key`` of ``group`` is stored."""
        return self._point_dir(group) / f"{point_name(name)}-{key}.json"

    def prepare(self) -> None:
        """Create the directory and prove it writable (a probe file); :class:`OutputDirError` otherwise."""
        try:
            if self.root.exists() and not self.root.is_dir():
                raise OutputDirError(self.root, "exists and is not a directory")
            self.root.mkdir(parents=True, exist_ok=True)
        except OutputDirError:
            raise
        except OSError as exc:
            raise OutputDirError.from_os(exc, self.root) from None
        try:
            fd, probe = tempfile.mkstemp(prefix=".flexopt-probe.", dir=self.root)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise OutputDirError(self.root, f"not writable ({exc.strerror or exc})") from None

    @contextlib.contextmanager
    def lock(self, on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
        """Hold the directory's lock (``fcntl.flock`` on :data:`LOCK`) for a run.

        A second run on the same directory waits for the first to finish (it then reuses
        the first run's points); ``on_wait(message)`` is called once before waiting.
        """
        import fcntl

        path = self.path(LOCK)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666 & ~_UMASK)
        except OSError as exc:
            raise OutputDirError.from_os(exc, path) from None
        _LOCK_FDS.add(fd)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _lock_holder(fd)
                if on_wait is not None:
                    on_wait(f"{self.root} is in use by another run ({holder or 'unknown process'}); waiting "
                            "for it to finish (Ctrl-C to stop waiting)")
                fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"pid {os.getpid()} on {os.uname().nodename}\n".encode(), 0)
            except OSError:
                pass  # the holder's note is a courtesy
            yield
        finally:
            _LOCK_FDS.discard(fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

    def load_point(self, group: str, key: str) -> dict | None:
        """The stored point with this key, or None (missing or unreadable)."""
        d = self._point_dir(group)
        if not d.is_dir():
            return None
        for f in d.glob(f"*-{key}.json"):
            try:
                data = json.loads(f.read_text("utf-8"))
            except (OSError, ValueError):
                return None
            if isinstance(data, dict) and data.get("key") == key:
                return data
        return None

    def save_point(self, group: str, name: str, key: str, payload: dict, info: dict | None = None) -> Path:
        """Store a point atomically: the payload, its ``key`` and ``point`` (its name and ``info``, e.g. t_f)."""
        path = self.point_file(group, name, key)
        try:
            return atomic_write_json(path, {**payload, "key": key, "point": {"name": name, **(info or {})}})
        except OSError as exc:
            raise OutputDirError.from_os(exc, path) from None

    def write_csv(self, name: str, df: pd.DataFrame, float_format: str | None = None) -> Path:
        """Write a table ``name`` atomically."""
        try:
            return atomic_write_csv(self.path(name), df, float_format)
        except OSError as exc:
            raise OutputDirError.from_os(exc, self.path(name)) from None

    def write_parquet(self, name: str, df: pd.DataFrame) -> Path:
        """Write a (large) table ``name`` as Parquet, atomically."""
        try:
            return atomic_write_parquet(self.path(name), df)
        except OSError as exc:
            raise OutputDirError.from_os(exc, self.path(name)) from None

    def write_json(self, name: str, obj: Any) -> Path:
        """Write JSON ``name`` atomically."""
        try:
            return atomic_write_json(self.path(name), obj)
        except OSError as exc:
            raise OutputDirError.from_os(exc, self.path(name)) from None

    def write_text(self, name: str, text: str) -> Path:
        """Write text ``name`` atomically."""
        try:
            return atomic_write_text(self.path(name), text)
        except OSError as exc:
            raise OutputDirError.from_os(exc, self.path(name)) from None

    def remove(self, *names: str) -> None:
        """Remove result files (stale tables and reports at the start of a run); OutputDirError on failure."""
        for name in names:
            try:
                self.path(name).unlink()
            except FileNotFoundError:
                pass
            except OSError as exc:
                raise OutputDirError.from_os(exc, self.path(name)) from None

    def remove_stale_temporaries(self) -> int:
        """Remove the temporary files a killed run left (``.<name>.<random>.tmp``, probes); call it only while
        holding :meth:`lock` (no other writer exists then).  Returns how many were removed."""
        n = 0
        for dirpath, _, files in os.walk(self.root):
            for f in files:
                if (f.startswith(".") and f.endswith(".tmp")) or f.startswith(".flexopt-probe."):
                    try:
                        os.unlink(os.path.join(dirpath, f))
                        n += 1
                    except OSError:
                        pass
        return n

    def stored_points(self, group: str) -> tuple[set[str], set[str]]:
        """(keys, readable names) of the point files of ``group`` present on disk."""
        d = self._point_dir(group)
        keys: set[str] = set()
        names: set[str] = set()
        try:
            entries = os.listdir(d)
        except OSError:
            return keys, names
        for e in entries:
            if e.endswith(".json") and "-" in e:
                stem = e[:-5]
                name, _, key = stem.rpartition("-")
                keys.add(key)
                names.add(name)
        return keys, names

    def missing(self, expected: list[dict]) -> list[str]:
        """``"group name"`` of each expected point (``{"group", "name", "key"}``) with no file on disk
        (by key; by name for points whose key was not known yet)."""
        by_group: dict[str, tuple[set[str], set[str]]] = {}
        out = []
        for e in expected:
            e = {"group": "", "name": None, "key": None, **e}
            g = str(e["group"])
            if g not in by_group:
                by_group[g] = self.stored_points(g)
            keys, names = by_group[g]
            key = e["key"]
            present = key in keys if key else point_name(str(e["name"] or "")) in names
            if not present:
                out.append(f"{g} {e['name']}")
        return out


# ----------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class RunInfo:
    """What the readers of ``metadata.json`` use of it (:meth:`from_data`: a key an older run's file lacks
    reads as its default here, the one place that knows them)."""

    complete: bool = True
    state: str | None = None
    study_name: str | None = None
    study_sha256: str | None = None
    title: str | None = None
    formats: tuple[str, ...] = ()
    flexopt_version: str | None = None
    parts: dict = field(default_factory=dict)

    @classmethod
    def from_data(cls, meta) -> "RunInfo":
        """The view of a parsed ``metadata.json`` (anything but a dict reads as the defaults)."""
        m = {"complete": True, "state": None, "study": {}, "report": {}, "versions": {}, "parts": {},
             **(meta if isinstance(meta, dict) else {})}
        study = {"name": None, "sha256": None, **(m["study"] if isinstance(m["study"], dict) else {})}
        report = {"title": None, "formats": None, **(m["report"] if isinstance(m["report"], dict) else {})}
        versions = {"flexopt": None, **(m["versions"] if isinstance(m["versions"], dict) else {})}
        return cls(complete=bool(m["complete"]), state=m["state"], study_name=study["name"],
                   study_sha256=study["sha256"], title=report["title"], formats=tuple(report["formats"] or ()),
                   flexopt_version=versions["flexopt"], parts=m["parts"] if isinstance(m["parts"], dict) else {})


@dataclass(frozen=True)
class StudyResults:
    """Saved results of a study, as read back by :func:`load_results` (what reports use)."""

    root: Path
    metadata: dict
    summary: pd.DataFrame
    timeseries: pd.DataFrame
    sweep: pd.DataFrame
    plans: pd.DataFrame
    study_text: str = ""
    crosschecks: pd.DataFrame = field(default_factory=pd.DataFrame)
    sensitivity: pd.DataFrame = field(default_factory=pd.DataFrame)
    sensitivity_map: pd.DataFrame = field(default_factory=pd.DataFrame)
    monte_carlo: pd.DataFrame = field(default_factory=pd.DataFrame)
    robustness: pd.DataFrame = field(default_factory=pd.DataFrame)
    mintime: pd.DataFrame = field(default_factory=pd.DataFrame)
    adapt: pd.DataFrame = field(default_factory=pd.DataFrame)
    remedies: pd.DataFrame = field(default_factory=pd.DataFrame)
    missing: tuple[str, ...] = ()
    """The points of an incomplete run that are not on disk (``"group name"``)."""

    def __repr__(self) -> str:
        tables = ", ".join(f"{name}={len(df)}" for name, df in (
            ("summary", self.summary), ("plans", self.plans), ("sweep", self.sweep), ("timeseries", self.timeseries),
            ("crosschecks", self.crosschecks), ("robustness", self.robustness)) if len(df))
        return (f"StudyResults(root={str(self.root)!r}, study={self.info.study_name!r}, state={self.state!r}, "
                f"rows: {tables})")

    @property
    def info(self) -> RunInfo:
        """The typed view of :attr:`metadata`."""
        return RunInfo.from_data(self.metadata)

    @property
    def complete(self) -> bool:
        """False when the run that wrote these results was interrupted or killed (see :attr:`missing`)."""
        return self.info.complete

    @property
    def state(self) -> str:
        """``complete``, or how the run ended: ``interrupted`` (a signal), ``failed``, ``running`` (killed
        while running, or still running)."""
        state = self.info.state
        return str(state) if state is not None else ("complete" if self.complete else "running")

    @property
    def name(self) -> str:
        """The study's name."""
        name = self.info.study_name
        return str(name) if name is not None else self.root.name

    @property
    def title(self) -> str:
        """The report title."""
        return str(self.info.title or f"flexopt study: {self.name}")

    @property
    def formats(self) -> list[str]:
        """The report formats of the study."""
        return list(self.info.formats or ["html", "pdf"])


def _read_csv(path: Path) -> pd.DataFrame:
    if not path.exists():
        return pd.DataFrame()
    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError:
        return pd.DataFrame()
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: cannot read ({exc})") from None


def _read_parquet(path: Path) -> pd.DataFrame:
    if not path.exists():
        return pd.DataFrame()
    try:
        return pd.read_parquet(path, engine="pyarrow")
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: cannot read ({exc})") from None


def read_table(path: str | Path) -> pd.DataFrame:
    """A result table by its file name: Parquet (``.parquet``) or CSV; empty when the file is absent."""
    path = Path(path)
    return _read_parquet(path) if path.suffix == ".parquet" else _read_csv(path)


def load_results(root: str | Path) -> StudyResults:
    """Read a results directory written by :func:`flexopt.studies.run_study`.

    Raises
    ------
    ResultsError
        When the directory or its ``metadata.json`` is missing or unreadable.
    """
    root = Path(root)
    if not root.is_dir():
        raise ResultsError(f"{root}: no such results directory")
    meta_path = root / METADATA
    if not meta_path.exists():
        raise ResultsError(f"{root}: not a flexopt results directory (no {METADATA}); run `flexopt run STUDY` first")
    try:
        meta = json.loads(meta_path.read_text("utf-8"))
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{meta_path}: cannot read ({exc})") from None
    if not isinstance(meta, dict):
        raise ResultsError(f"{meta_path}: not a flexopt metadata file")
    study_text = (root / STUDY_COPY).read_text("utf-8") if (root / STUDY_COPY).exists() else ""
    missing: list[str] = []
    info = RunInfo.from_data(meta)
    if not info.complete:
        store = ResultStore(root)
        for part in info.parts.values():
            part = {"complete": True, "expected": [], **part} if isinstance(part, dict) else {}
            if part and not part["complete"]:
                missing += store.missing(list(part["expected"] or []))
    ts = root / TIMESERIES
    return StudyResults(
        root=root, metadata=meta, summary=_read_csv(root / SUMMARY),
        timeseries=read_table(ts if ts.exists() or not (root / TIMESERIES_CSV).exists() else root / TIMESERIES_CSV),
        sweep=_read_csv(root / SWEEP), plans=_read_csv(root / PLANS), study_text=study_text,
        crosschecks=_read_csv(root / CROSSCHECKS), missing=tuple(missing), sensitivity=_read_csv(root / SENSITIVITY),
        sensitivity_map=_read_csv(root / SENSITIVITY_MAP), monte_carlo=_read_parquet(root / MONTE_CARLO),
        robustness=_read_csv(root / ROBUSTNESS), mintime=_read_csv(root / MINTIME), adapt=_read_csv(root / ADAPT),
        remedies=_read_csv(root / REMEDIES),
    )
