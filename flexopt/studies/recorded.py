"""A recorded run read back: a rosbag2 (sqlite3 or mcap, read with ``rosbags``) or a CSV, resampled onto the
controller's grid as an identification :class:`~flexopt.simulation.identification.RunRecord`.

What a record holds (the names come from ``[record]`` or the command line, :class:`RecordSpec`):

* rosbag2: ``sensor_msgs/msg/JointState`` on ``joint_states`` (header stamps; position in rad, velocity,
  effort = the torque the controller commanded, N m; joints matched by name), the strain gauges'
  ``std_msgs/msg/Float64MultiArray`` on ``strain`` (``strain_field``, one tip deflection per link in m,
  stamped by the bag's receive time), and ``std_msgs/msg/String`` on ``reference_topic``: the
  ``reference_sha256`` of the export that was sent, published when the motion started (its bag time is t0);
* CSV: one header line and the columns ``csv_time`` (s), ``csv_theta``, ``csv_effort``, ``csv_tip`` (one
  per joint / link; defaults ``theta_<i>_rad``, ``u_<i>_Nm``, ``w_tip_<i>_m``), the motion starting at the
  first row; the reference named by ``reference_sha256`` (a key or ``--reference-sha256``).

The reference is the export that was sent (any format :func:`~flexopt.studies.exports.read_export` reads):
its ``reference_sha256`` must match the record's.  Sample k of the record is the message whose stamp is
nearest t0 + k Ts (Ts = 1 / the export's rate).  :class:`RecordError` (exit code 2) names the file, the
topic or column and what is wrong for: a missing topic or column; stamps that go back
(non-monotonic) or jump off the grid by more than ``max_jitter`` Ts; more dropped samples than
``max_dropped`` (a fraction; the dropped ones are interpolated linearly); NaNs; joint angles whose motion is
180/pi times the reference's (degrees where radians are expected); a record that does not cover the motion
and the residual window (t_f + ``t_after``); a reference hash that does not match.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..simulation.identification import RunRecord
from . import cdr
from .exports import ExportedReference, FormatError, read_export
from .specs import RecordSpec

__all__ = ["RecordSpec", "RecordError", "RecordedRun", "read_record", "read_bag", "read_record_csv",
           "DEGREE_RATIO"]

DEGREE_RATIO = 180.0 / math.pi
"""A joint motion this many times the reference's is in degrees."""


class RecordError(Exception):
    """A recorded run that cannot be used: ``summary`` and ``details`` lines; CLI exit code 2."""

    exit_code = 2

    def __init__(self, summary: str, details: list[str] | tuple[str, ...] = ()):
        super().__init__(summary)
        self.summary = summary
        self.details = tuple(details)


@dataclass(frozen=True, eq=False)
class RecordedRun:
    """A record on the controller grid: the identification ``record``, the ``reference`` it ran, and facts.

    ``dropped`` maps each signal to the grid samples it missed (interpolated), ``max_jitter`` is the
    largest |stamp - grid time| / Ts seen, ``source`` the file, ``t_motion_end`` t0 + t_f + t_after.
    """

    record: RunRecord
    reference: ExportedReference
    source: str
    dropped: dict = field(default_factory=dict)
    max_jitter: float = 0.0
    read_seconds: float = 0.0


# ----------------------------------------------------------------------------- resampling
def _grid_index(path: str, what: str, t: np.ndarray, t0: float, Ts: float, max_jitter: float) -> np.ndarray:
    """Grid index of each stamp; RecordError for stamps that go back or jump off the grid."""
    if t.size == 0:
        raise RecordError(f"{path}: {what} has no messages")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise RecordError(f"{path}: {what}: time stamps are not increasing (message {i + 1} at {t[i + 1]:.9f} s "
                          f"follows {t[i]:.9f} s)", ["  stamps must be strictly increasing (one message per sample)"])
    x = (t - t0) / Ts
    k = np.rint(x).astype(np.int64)
    off = np.abs(x - k)
    if np.any(off > max_jitter):
        i = int(np.argmax(off > max_jitter))
        raise RecordError(f"{path}: {what}: message {i} at {t[i] - t0:.6f} s is {off[i]:.2f} sample periods off "
                          f"the controller grid (Ts = {Ts:g} s; accepted: record.max_jitter = {max_jitter:g})",
                          ["  a jump in the time stamps, or a record at another rate than the reference"])
    if np.any(np.diff(k) == 0):
        i = int(np.argmax(np.diff(k) == 0))
        raise RecordError(f"{path}: {what}: two messages on one controller sample (at {t[i] - t0:.6f} s)",
                          [f"  the record is faster than the reference's {1 / Ts:g} Hz"])
    return k


def _on_grid(path: str, what: str, k: np.ndarray, values: np.ndarray, K: int, max_dropped: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """values (m, c) at grid indices k -> (K, c) on 0..K-1, dropped samples interpolated linearly between their
    neighbours (a commanded torque too: held, it leaves a misfit the identification's reduced chi^2 shows);
    (array, dropped indices)."""
    keep = (k >= 0) & (k < K)
    k, values = k[keep], values[keep]
    out = np.full((K, values.shape[1]), np.nan)
    out[k] = values
    missing = np.setdiff1d(np.arange(K), k)
    if missing.size > max_dropped * K:
        raise RecordError(f"{path}: {what}: {missing.size} of {K} samples missing ({missing.size / K:.1%}; accepted: "
                          f"record.max_dropped = {max_dropped:g})", [f"  first missing at sample {int(missing[0])}"])
    if missing.size:
        if k.size < 2:
            raise RecordError(f"{path}: {what}: fewer than two samples on the grid")
        for c in range(values.shape[1]):
            out[missing, c] = np.interp(missing, k, values[:, c])
    return out, missing


def _check_finite(path: str, what: str, a: np.ndarray, t0: float, Ts: float) -> None:
    bad = ~np.isfinite(a)
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise RecordError(f"{path}: {what}: NaN or infinite value at sample {i} ({t0 + i * Ts:.6f} s), "
                          f"entry {j + 1}")


def _assemble(path: str, spec: RecordSpec, ref: ExportedReference, t_after: float, t0: float,
              streams: dict[str, tuple[np.ndarray, np.ndarray]], seconds: float) -> RecordedRun:
    """Streams (stamps (m,), values (m, c)) -> the RecordedRun on the reference's grid."""
    Ts = 1.0 / ref.rate
    K = int(math.ceil((ref.tf - ref.t0 + t_after) / Ts - 1e-9)) + 1
    arrays, dropped, jitter = {}, {}, 0.0
    for what, (t, v) in streams.items():
        _check_finite(path, what, v, t[0] if t.size else t0, Ts)
        k = _grid_index(path, what, t, t0, Ts, spec.max_jitter)
        if k[-1] < K - 1:
            raise RecordError(f"{path}: {what}: the record ends {k[-1] * Ts:.4f} s after the motion's start; the "
                              f"motion and the residual window need {(K - 1) * Ts:.4f} s (t_f - t0 = "
                              f"{ref.tf - ref.t0:g} s + t_after = {t_after:g} s)")
        if k[0] > 0:
            raise RecordError(f"{path}: {what}: the first message is {k[0] * Ts:.4f} s after the motion's start "
                              "(the record must cover the whole motion)")
        jitter = max(jitter, float(np.max(np.abs((t - t0) / Ts - k))))
        arrays[what], dropped[what] = _on_grid(path, what, k, v, K, spec.max_dropped)
    theta, u, tip = arrays["position"], arrays["effort"], arrays["strain"]
    if theta.shape[1] != ref.n or u.shape[1] != ref.n or tip.shape[1] != ref.n:
        raise RecordError(f"{path}: the record has {theta.shape[1]} joint angles, {u.shape[1]} torques and "
                          f"{tip.shape[1]} tip deflections; the reference has {ref.n} joints")
    span_ref = np.ptp(ref.positions, axis=0)
    span = np.ptp(theta, axis=0)
    for j in range(ref.n):
        if span_ref[j] > 1e-3 and abs(span[j] / span_ref[j] / DEGREE_RATIO - 1.0) < 0.2:
            raise RecordError(f"{path}: joint {ref.joint_names[j]!r} moves {span[j]:.4g} where the reference moves "
                              f"{span_ref[j]:.4g} rad: degrees where radians are expected",
                              ["  JointState.position is in rad (REP 103); convert the record"])
    rec = RunRecord(ref.t0, Ts, theta, u, tip, spec.sensors())
    return RecordedRun(rec, ref, path, {k: v.tolist() for k, v in dropped.items()}, jitter, seconds)


def _check_reference(path: str, ref: ExportedReference, sha: str | None) -> None:
    want = ref.sha256
    if sha is None:
        raise RecordError(f"{path}: the record names no reference (no reference_sha256)",
                          ["  publish the export's reference_sha256 when the motion starts, or give "
                           "--reference-sha256 / record.reference_sha256"])
    if sha.strip().lower() != want:
        raise RecordError(f"{path}: the record ran reference {sha.strip()[:16]}..., not the given export "
                          f"({want[:16]}...)", ["  give the export that was sent (--reference)"])


# ----------------------------------------------------------------------------- rosbag2
def _messages(reader, ts, conns) -> list:
    return [(t_ns, ts.deserialize_cdr(raw, c.msgtype)) for c, t_ns, raw in reader.messages(connections=conns)]


def _joint_states(ts, js: list) -> tuple:
    """(names, stamps ns, position, velocity, effort) of the JointState messages: decoded at once
    (:mod:`~flexopt.studies.cdr`, checked against ``rosbags`` on the first message), else one by one."""
    msgtype = "sensor_msgs/msg/JointState"
    batch = cdr.joint_states([raw for _, raw in js])
    first = ts.deserialize_cdr(js[0][1], msgtype)
    if batch is not None and batch.names == tuple(first.name) and np.array_equal(
            batch.position[0], np.asarray(first.position, float)):
        return batch.names, batch.stamp_ns, batch.position, batch.velocity, batch.effort
    msgs = [ts.deserialize_cdr(raw, msgtype) for _, raw in js]
    names = tuple(msgs[0].name)
    n = len(names)

    def arr(m, f):
        a = np.asarray(getattr(m, f), float)
        return a if a.size == n else np.full(n, np.nan)

    ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs], np.int64)
    return (names, ns, np.array([arr(m, "position") for m in msgs]), np.array([arr(m, "velocity") for m in msgs]),
            np.array([arr(m, "effort") for m in msgs]))


def _strain(path: str, ts, sg: list, msgtype: str, topic: str, field: str) -> np.ndarray:
    """The strain messages' ``field`` as (m, links): decoded at once for a Float64MultiArray ``data``, else
    one by one."""
    first = ts.deserialize_cdr(sg[0][1], msgtype)
    if not hasattr(first, field):
        raise RecordError(f"{path}: {topic}: no field {field!r} (record.strain_field)")
    if msgtype == "std_msgs/msg/Float64MultiArray" and field == "data":
        batch = cdr.float64_arrays([raw for _, raw in sg])
        if batch is not None and np.array_equal(batch[0], np.asarray(first.data, float)):
            return batch
    rows = [np.asarray(getattr(ts.deserialize_cdr(raw, msgtype), field), float) for _, raw in sg]
    if len({r.size for r in rows}) != 1:
        raise RecordError(f"{path}: {topic}: messages with different numbers of values")
    return np.array(rows)


def read_bag(path, spec: RecordSpec, ref: ExportedReference, t_after: float) -> RecordedRun:
    """A rosbag2 record (sqlite3 or mcap) on the reference's grid (module docstring)."""
    import time

    from .exports.rosbag2 import require_rosbags, typestore

    start = time.perf_counter()
    try:
        require_rosbags()
    except FormatError as exc:
        raise RecordError(str(exc)) from None
    from rosbags.rosbag2 import Reader

    p = str(path)
    ts = typestore()
    try:
        reader = Reader(Path(path))
        reader.open()
    except Exception as exc:  # noqa: BLE001  (rosbags raises its own error types for a broken bag)
        raise RecordError(f"{p}: not a readable rosbag2 ({type(exc).__name__}: {exc})") from None
    try:
        topics = {c.topic: c for c in reader.connections}
        for name, topic in (("record.joint_states", spec.joint_states), ("record.strain", spec.strain)):
            if topic not in topics:
                raise RecordError(f"{p}: no topic {topic!r} ({name})", [f"  topics: {', '.join(sorted(topics))}"])
        sha, ns_start = None, None
        if spec.reference_topic in topics:
            msgs = _messages(reader, ts, [topics[spec.reference_topic]])
            if msgs:
                ns_start, sha = int(msgs[0][0]), str(msgs[0][1].data)
        sha = sha if sha is not None else spec.reference_sha256
        _check_reference(p, ref, sha)
        js_conns = [c for c in reader.connections if c.topic == spec.joint_states]
        sg_conns = [c for c in reader.connections if c.topic == spec.strain]
        for name, conns, want in (("record.joint_states", js_conns, "sensor_msgs/msg/JointState"),
                                  ("record.strain", sg_conns, None)):
            if want is not None and conns[0].msgtype != want:
                raise RecordError(f"{p}: topic {conns[0].topic!r} ({name}) carries {conns[0].msgtype}, not {want}")
        js = [(t, bytes(raw)) for _, t, raw in reader.messages(connections=js_conns)]
        sg = [(t, bytes(raw)) for _, t, raw in reader.messages(connections=sg_conns)]
    finally:
        reader.close()
    if not js:
        raise RecordError(f"{p}: topic {spec.joint_states!r} has no messages")
    if not sg:
        raise RecordError(f"{p}: topic {spec.strain!r} has no messages")
    names, ns_js, pos, vel, eff = _joint_states(ts, js)
    try:
        order = [names.index(nm) for nm in ref.joint_names]
    except ValueError:
        raise RecordError(f"{p}: {spec.joint_states}: joints {list(names)} do not include the reference's "
                          f"{list(ref.joint_names)}") from None
    pos, eff = pos[:, order], eff[:, order]
    ns0 = ns_start if ns_start is not None else int(ns_js[0])  # times relative to the start, from integer ns
    t_js = (ns_js - ns0) * 1e-9
    tip = _strain(p, ts, sg, sg_conns[0].msgtype, spec.strain, spec.strain_field)
    t_sg = (np.array([t for t, _ in sg], np.int64) - ns0) * 1e-9
    t0 = 0.0
    streams = {"position": (t_js, pos), "effort": (t_js, eff), "strain": (t_sg, tip)}
    return _assemble(p, spec, ref, t_after, t0, streams, time.perf_counter() - start)


# ----------------------------------------------------------------------------- CSV
def read_record_csv(path, spec: RecordSpec, ref: ExportedReference, t_after: float) -> RecordedRun:
    """A CSV record on the reference's grid (module docstring)."""
    import time

    import pandas as pd

    start = time.perf_counter()
    p = str(path)
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as exc:
        raise RecordError(f"{p}: cannot read the CSV ({exc})") from None
    n = ref.n
    cols = {"position": spec.csv_theta or [f"theta_{i}_rad" for i in range(1, n + 1)],
            "effort": spec.csv_effort or [f"u_{i}_Nm" for i in range(1, n + 1)],
            "strain": spec.csv_tip or [f"w_tip_{i}_m" for i in range(1, n + 1)]}
    for key, names in (("csv_time", [spec.csv_time]), *((f"csv_{k}", v) for k, v in cols.items())):
        missing = [c for c in names if c not in df.columns]
        if missing:
            raise RecordError(f"{p}: no column {missing[0]!r} (record.{key})", [f"  columns: {', '.join(df.columns)}"])
    _check_reference(p, ref, spec.reference_sha256)
    t = df[spec.csv_time].to_numpy(float)
    if not np.all(np.isfinite(t)):
        raise RecordError(f"{p}: column {spec.csv_time!r}: NaN time stamps")
    streams = {k: (t, df[v].to_numpy(float)) for k, v in cols.items()}
    return _assemble(p, spec, ref, t_after, float(t[0]), streams, time.perf_counter() - start)


def read_record(path, spec: RecordSpec, reference, t_after: float) -> RecordedRun:
    """A recorded run (a bag directory, or a ``.csv``) against the export that was sent (a path or a reference)."""
    ref = reference if isinstance(reference, ExportedReference) else _read_reference(reference)
    p = Path(path)
    if not p.exists():
        raise RecordError(f"{p}: no such record")
    if p.is_dir() or p.suffix in (".mcap", ".db3"):
        return read_bag(p.parent if p.is_file() else p, spec, ref, t_after)
    if p.suffix.lower() == ".csv":
        return read_record_csv(p, spec, ref, t_after)
    raise RecordError(f"{p}: a record is a rosbag2 directory or a .csv file")


def _read_reference(path) -> ExportedReference:
    try:
        return read_export(path)
    except (FormatError, OSError, ValueError, KeyError) as exc:
        raise RecordError(f"--reference {path}: cannot read the export ({exc})") from None
