"""Result files of a study run: atomic writes, per-point cache, tidy tables, loading for reports.

Layout of ``reports/<study-name>/`` (or ``--out DIR``)::

    metadata.json          study sha256, versions, Ipopt version, seeds, timings, failures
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
    points/plan/*.json     per-plan results   } cached by a hash of the task's configuration:
    points/run/*.json      per-run results    } a re-run recomputes only missing points
    sweep/points/*.json    per-sweep-point results
    robustness/points/*.json  per chunk of plants of one plan
    index.html, report.pdf the report (written by flexopt.reports)

Every file is written to a temporary file in the same directory and moved
into place with :func:`os.replace`, so an interrupted run never leaves a
half-written file behind.  Large tables (the time series, the Monte Carlo
plants) are Parquet (pyarrow); the small summaries stay CSV.  Results written
before the Parquet switch (``timeseries.csv``) are still read.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_write_csv",
    "ResultStore", "StudyResults", "ResultsError", "load_results", "to_jsonable",
    "SUMMARY", "TIMESERIES", "SWEEP", "PLANS", "CROSSCHECKS", "ADAPT", "METADATA", "STUDY_COPY", "atomic_write_parquet",
    "SENSITIVITY", "SENSITIVITY_MAP", "MONTE_CARLO", "ROBUSTNESS", "read_table",
]

SUMMARY = "summary.csv"
TIMESERIES = "timeseries.parquet"
_TIMESERIES_CSV = "timeseries.csv"  # results written before the Parquet switch
SWEEP = "sweep.csv"
PLANS = "plans.csv"
CROSSCHECKS = "crosschecks.csv"
ADAPT = "adapt.csv"
METADATA = "metadata.json"
STUDY_COPY = "study.toml"
SENSITIVITY = "sensitivity.csv"
SENSITIVITY_MAP = "sensitivity_map.csv"
MONTE_CARLO = "monte_carlo.parquet"
ROBUSTNESS = "robustness.csv"


class ResultsError(Exception):
    """A results directory that cannot be read (missing or corrupt files)."""


# ----------------------------------------------------------------------------- atomic writes
def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same directory, fsync, os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """UTF-8 text, atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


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


@dataclass(frozen=True)
class ResultStore:
    """A results directory with its per-point cache.

    Points are JSON files ``<group>/<name>-<key>.json``; ``key`` is a hash of
    everything that determines the point's result, so a point is reused only
    when its configuration is unchanged.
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
        return self._point_dir(group) / f"{_SAFE.sub('_', name)}-{key}.json"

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

    def save_point(self, group: str, name: str, key: str, payload: dict) -> Path:
        """Store a point atomically (the payload gets its ``key``)."""
        return atomic_write_json(self.point_file(group, name, key), {**payload, "key": key})

    def write_csv(self, name: str, df: pd.DataFrame, float_format: str | None = None) -> Path:
        """Write a table ``name`` atomically."""
        return atomic_write_csv(self.path(name), df, float_format)

    def write_parquet(self, name: str, df: pd.DataFrame) -> Path:
        """Write a (large) table ``name`` as Parquet, atomically."""
        return atomic_write_parquet(self.path(name), df)

    def write_json(self, name: str, obj: Any) -> Path:
        """Write JSON ``name`` atomically."""
        return atomic_write_json(self.path(name), obj)

    def write_text(self, name: str, text: str) -> Path:
        """Write text ``name`` atomically."""
        return atomic_write_text(self.path(name), text)


# ----------------------------------------------------------------------------- loading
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
    adapt: pd.DataFrame = field(default_factory=pd.DataFrame)

    @property
    def name(self) -> str:
        """The study's name."""
        return str(self.metadata.get("study", {}).get("name", self.root.name))

    @property
    def title(self) -> str:
        """The report title."""
        return str(self.metadata.get("report", {}).get("title") or f"flexopt study: {self.name}")

    @property
    def formats(self) -> list[str]:
        """The report formats of the study."""
        return list(self.metadata.get("report", {}).get("formats") or ["html", "pdf"])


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
    study_text = (root / STUDY_COPY).read_text("utf-8") if (root / STUDY_COPY).exists() else ""
    ts = root / TIMESERIES
    return StudyResults(
        root=root, metadata=meta, summary=_read_csv(root / SUMMARY),
        timeseries=read_table(ts if ts.exists() or not (root / _TIMESERIES_CSV).exists() else root / _TIMESERIES_CSV),
        sweep=_read_csv(root / SWEEP), plans=_read_csv(root / PLANS), study_text=study_text,
        crosschecks=_read_csv(root / CROSSCHECKS), sensitivity=_read_csv(root / SENSITIVITY),
        sensitivity_map=_read_csv(root / SENSITIVITY_MAP), monte_carlo=_read_parquet(root / MONTE_CARLO),
        robustness=_read_csv(root / ROBUSTNESS), adapt=_read_csv(root / ADAPT),
    )
