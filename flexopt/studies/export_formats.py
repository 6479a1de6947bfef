"""The files ``flexopt export`` writes: one writer and one reader per format, registered once.

=========  ========  =========================================================
format     suffix    content
=========  ========  =========================================================
``csv``    .csv      ``# key: <JSON value>`` metadata lines, then one row per
                     sample: ``t``, ``position_<joint>``, ``velocity_<joint>``,
                     ``acceleration_<joint>``, ``effort_<joint>``,
                     ``tip_deflection_link<i>``, ``Kp_<joint>``, ``Kd_<joint>``
``json``   .json     ``{"format", "metadata", "joint_names", "t", "positions",
                     ...}``, arrays sample-major (n_samples x n)
``ros2``   .yaml     a ``trajectory_msgs/msg/JointTrajectory`` (header,
                     joint_names, points with positions, velocities,
                     accelerations, effort, time_from_start {sec, nanosec});
                     the metadata as ``# key: <JSON value>`` comment lines
                     (the message has no field for them, nor for the tip
                     deflections and gains: use csv or json for those)
=========  ========  =========================================================

Units: s, rad, rad/s, rad/s^2, N m (effort = the Eq. (10) feedforward u_ff), m
(tip deflection w_i(L_i)), N m/rad (Kp), N m s/rad (Kd).  Numbers are written
with Python's shortest round-trip representation, so a file read back gives
the exported samples exactly.

A new format is a writer ``ExportedReference -> str`` and a reader
``str -> ExportedReference``, registered with :func:`register_format`.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["ExportedReference", "ExportFormat", "EXPORT_FORMATS", "register_format", "read_export", "UNITS",
           "FIELDS", "write_csv", "write_json", "write_ros2"]

FIELDS = ("positions", "velocities", "accelerations", "effort", "tip_deflection", "Kp", "Kd")
"""The sampled fields of an export, (n_samples, n) each."""
UNITS = {"t": "s", "positions": "rad", "velocities": "rad/s", "accelerations": "rad/s^2", "effort": "N m",
         "tip_deflection": "m", "Kp": "N m/rad", "Kd": "N m s/rad"}
_COLUMN = {"positions": "position", "velocities": "velocity", "accelerations": "acceleration", "effort": "effort",
           "Kp": "Kp", "Kd": "Kd"}


@dataclass(frozen=True, eq=False)
class ExportedReference:
    """The samples of one export and their metadata.

    ``t`` (k,) are the sample times t0 + i / rate (s); ``positions``,
    ``velocities``, ``accelerations`` (Theta_d and its derivatives),
    ``effort`` (u_ff of Eq. 10), ``tip_deflection`` (desired w_i(L_i)),
    ``Kp``, ``Kd`` are (k, n) arrays (None when a format does not carry them,
    e.g. the tip deflections and gains of ``ros2``).  ``rates`` maps a field
    to its time derivative at the samples (used by the continuity check, not
    written).  ``metadata`` holds at least ``study_sha256``,
    ``flexopt_version``, ``planner``, ``tf_s``, ``t0_s`` and ``rate_hz``.
    """

    metadata: dict
    joint_names: tuple[str, ...]
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray
    tip_deflection: np.ndarray | None = None
    Kp: np.ndarray | None = None
    Kd: np.ndarray | None = None
    rates: dict | None = None

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def rate(self) -> float:
        """Sample rate (Hz)."""
        return float(self.metadata["rate_hz"])

    @property
    def t0(self) -> float:
        """Start of the motion (s), the time of the first sample."""
        return float(self.metadata["t0_s"])

    @property
    def tf(self) -> float:
        """End of the planned motion (s)."""
        return float(self.metadata["tf_s"])

    def time_from_start_ns(self) -> np.ndarray:
        """round(i 1e9 / rate) (ns, int64): the exact sample instants relative to the first sample."""
        return np.rint(np.arange(self.n_samples) * (1e9 / self.rate)).astype(np.int64)

    def replay_source(self, ne: int, peak_deflection_ratio: float | None = None):
        """A :class:`~flexopt.simulation.replay.ReplaySource` of these samples (ne: the plant's elastic coordinates)."""
        from ..simulation.replay import ReplaySource

        return ReplaySource(self.t0, self.tf, self.rate, self.positions, self.velocities, self.effort, ne,
                            ddtheta=self.accelerations, peak_deflection_ratio=peak_deflection_ratio)

    def replay_gain(self):
        """A :class:`~flexopt.simulation.replay.ReplayGain` of the exported gains (ValueError if there are none)."""
        from ..simulation.replay import ReplayGain

        if self.Kp is None or self.Kd is None:
            raise ValueError("this export carries no gains (ros2 files do not): take them from the study")
        return ReplayGain(self.t0, self.rate, self.Kp, self.Kd)


@dataclass(frozen=True)
class ExportFormat:
    """A registered file format: its ``name``, file ``suffix``, ``write`` and ``read`` functions."""

    name: str
    suffix: str
    write: Callable[[ExportedReference], str]
    read: Callable[[str], ExportedReference]
    description: str


EXPORT_FORMATS: dict[str, ExportFormat] = {}
"""Every export format by name, in registration order."""


def register_format(name: str, suffix: str, read: Callable[[str], ExportedReference]) -> Callable:
    """Decorator of a writer ``ExportedReference -> str``: registers the format ``name`` with its reader."""
    def deco(write: Callable[[ExportedReference], str]) -> Callable[[ExportedReference], str]:
        doc = (write.__doc__ or "").strip()
        if not doc:
            raise TypeError(f"the writer of format {name!r} needs a docstring (it documents the format)")
        EXPORT_FORMATS[name] = ExportFormat(name, suffix, write, read, doc.splitlines()[0])
        return write

    return deco


def read_export(path, fmt: str | None = None) -> ExportedReference:
    """Read an export file back (format from ``fmt`` or the file's suffix)."""
    from pathlib import Path

    p = Path(path)
    if fmt is None:
        found = [f for f in EXPORT_FORMATS.values() if p.name.endswith(f.suffix)]
        if not found:
            raise ValueError(f"{p}: unknown suffix; give the format (one of {', '.join(EXPORT_FORMATS)})")
        fmt = found[0].name
    return EXPORT_FORMATS[fmt].read(p.read_text("utf-8"))


# ----------------------------------------------------------------------------- shared helpers
def _num(x) -> str:
    """Shortest round-trip text of a finite float, always with a '.' before an exponent (YAML 1.1 reads it)."""
    r = repr(float(x))
    if "e" in r:
        m, e = r.split("e")
        if "." not in m:
            r = f"{m}.0e{e}"
    return r


def _meta_lines(meta: dict) -> str:
    return "".join(f"# {k}: {json.dumps(v, sort_keys=True)}\n" for k, v in meta.items())


def _parse_meta_lines(lines: list[str]) -> dict:
    meta = {}
    for line in lines:
        body = line[1:].strip()
        key, sep, value = body.partition(": ")
        if sep:
            try:
                meta[key] = json.loads(value)
            except ValueError:
                continue
    return meta


def _field_names(meta: dict) -> tuple[str, ...]:
    return tuple(meta.get("joint_names") or ())


# ----------------------------------------------------------------------------- csv
def _columns(ref: ExportedReference) -> list[tuple[str, np.ndarray]]:
    cols: list[tuple[str, np.ndarray]] = [("t", ref.t)]
    for f in FIELDS:
        a = getattr(ref, f)
        if a is None:
            continue
        for j in range(ref.n):
            name = f"tip_deflection_link{j + 1}" if f == "tip_deflection" else f"{_COLUMN[f]}_{ref.joint_names[j]}"
            cols.append((name, a[:, j]))
    return cols


def _read_csv(text: str) -> ExportedReference:
    lines = text.splitlines()
    k = 0
    while k < len(lines) and lines[k].startswith("#"):
        k += 1
    meta = _parse_meta_lines(lines[:k])
    header = lines[k].split(",")
    data = np.loadtxt(io.StringIO("\n".join(lines[k + 1:])), delimiter=",", ndmin=2)  # float(): exact
    col = {name: data[:, i] for i, name in enumerate(header)}
    names = _field_names(meta)
    arrays = {}
    for f in FIELDS:
        cols = [f"tip_deflection_link{j + 1}" if f == "tip_deflection" else f"{_COLUMN[f]}_{nm}"
                for j, nm in enumerate(names)]
        arrays[f] = np.column_stack([col[c] for c in cols]) if all(c in col for c in cols) else None
    return ExportedReference(meta, names, col["t"].copy(), **arrays)


@register_format("csv", ".csv", read=_read_csv)
def write_csv(ref: ExportedReference) -> str:
    """CSV: ``# key: <JSON>`` metadata lines, a header, one row per sample (t, then each field per joint)."""
    cols = _columns(ref)
    buf = io.StringIO()
    buf.write(_meta_lines({**ref.metadata, "file_format": "csv"}))
    buf.write(",".join(name for name, _ in cols) + "\n")
    data = np.column_stack([c for _, c in cols])
    for row in data:
        buf.write(",".join(map(_num, row)) + "\n")
    return buf.getvalue()


# ----------------------------------------------------------------------------- json
def _read_json(text: str) -> ExportedReference:
    d = json.loads(text)
    meta = d["metadata"]
    arrays = {f: (np.asarray(d[f], float) if d.get(f) is not None else None) for f in FIELDS}
    return ExportedReference(meta, tuple(d["joint_names"]), np.asarray(d["t"], float), **arrays)


@register_format("json", ".json", read=_read_json)
def write_json(ref: ExportedReference) -> str:
    """JSON: ``format``, ``metadata``, ``joint_names``, ``units``, ``t`` and each field as (n_samples x n) arrays."""
    d = {"format": ref.metadata.get("format"), "metadata": {**ref.metadata, "file_format": "json"},
         "joint_names": list(ref.joint_names), "units": UNITS, "t": ref.t.tolist()}
    for f in FIELDS:
        a = getattr(ref, f)
        d[f] = None if a is None else a.tolist()
    return json.dumps(d, indent=None, separators=(",", ":"), allow_nan=False) + "\n"


# ----------------------------------------------------------------------------- ros2
def _flow(a) -> str:
    return "[" + ", ".join(map(_num, a)) + "]"


def _read_ros2(text: str) -> ExportedReference:
    import yaml

    meta = _parse_meta_lines([ln for ln in text.splitlines() if ln.startswith("#")])
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    msg = yaml.load(text, Loader=loader)
    pts = msg["points"]
    ns = np.array([p["time_from_start"]["sec"] * 10**9 + p["time_from_start"]["nanosec"] for p in pts], np.int64)
    t = float(meta.get("t0_s", 0.0)) + ns / 1e9
    arrays = {f: np.array([p[key] for p in pts], float)
              for f, key in (("positions", "positions"), ("velocities", "velocities"),
                             ("accelerations", "accelerations"), ("effort", "effort"))}
    return ExportedReference(meta, tuple(msg["joint_names"]), t, **arrays)


@register_format("ros2", ".yaml", read=_read_ros2)
def write_ros2(ref: ExportedReference) -> str:
    """ROS 2 ``trajectory_msgs/msg/JointTrajectory`` YAML (positions, velocities, accelerations, effort)."""
    buf = io.StringIO()
    buf.write("# trajectory_msgs/msg/JointTrajectory written by flexopt export "
              "(effort: the Eq. (10) feedforward torque, N m)\n")
    buf.write(_meta_lines({**ref.metadata, "file_format": "ros2"}))
    frame = json.dumps(str(ref.metadata.get("frame_id", "")))
    buf.write(f"header:\n  stamp:\n    sec: 0\n    nanosec: 0\n  frame_id: {frame}\n")
    buf.write("joint_names: [" + ", ".join(json.dumps(nm) for nm in ref.joint_names) + "]\n")
    buf.write("points:\n")
    ns = ref.time_from_start_ns()
    for i in range(ref.n_samples):
        sec, nsec = divmod(int(ns[i]), 10**9)
        buf.write(f"  - positions: {_flow(ref.positions[i])}\n"
                  f"    velocities: {_flow(ref.velocities[i])}\n"
                  f"    accelerations: {_flow(ref.accelerations[i])}\n"
                  f"    effort: {_flow(ref.effort[i])}\n"
                  f"    time_from_start:\n      sec: {sec}\n      nanosec: {nsec}\n")
    return buf.getvalue()
