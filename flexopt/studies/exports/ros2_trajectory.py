"""``ros2``: a ``trajectory_msgs/msg/JointTrajectory`` as YAML (the message ``ros2 topic pub`` takes).

header, joint_names, points with positions, velocities, accelerations, effort (the Eq. 10 feedforward,
left out with ``--no-effort``) and time_from_start {sec, nanosec}; the metadata as ``# key: <JSON value>``
comment lines (the message has no field for them, nor for the tip deflections and gains: use csv or json).

joint_trajectory_controller accepts points with ``effort`` only when it commands the effort interface
(releases before Jazzy reject them): export with ``--no-effort`` for any other controller.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from .base import ExportedReference, meta_lines, number_text, parse_meta_lines, register_format

__all__ = ["write_ros2", "read_ros2", "trajectory_yaml", "trajectory_from_message"]


def _flow(a) -> str:
    return "[" + ", ".join(map(number_text, a)) + "]"


def trajectory_yaml(ref: ExportedReference, indent: str = "") -> str:
    """The JointTrajectory's header, joint_names and points as YAML block lines, each prefixed by ``indent``."""
    buf = io.StringIO()
    frame = json.dumps(str(ref.metadata.get("frame_id", "")))
    buf.write(f"{indent}header:\n{indent}  stamp:\n{indent}    sec: 0\n{indent}    nanosec: 0\n"
              f"{indent}  frame_id: {frame}\n")
    buf.write(f"{indent}joint_names: [" + ", ".join(json.dumps(nm) for nm in ref.joint_names) + "]\n")
    buf.write(f"{indent}points:\n")
    ns = ref.time_from_start_ns()
    p = indent
    for i in range(ref.n_samples):
        sec, nsec = divmod(int(ns[i]), 10**9)
        buf.write(f"{p}  - positions: {_flow(ref.positions[i])}\n"
                  f"{p}    velocities: {_flow(ref.velocities[i])}\n"
                  f"{p}    accelerations: {_flow(ref.accelerations[i])}\n"
                  + (f"{p}    effort: {_flow(ref.effort[i])}\n" if ref.effort is not None else f"{p}    effort: []\n")
                  + f"{p}    time_from_start:\n{p}      sec: {sec}\n{p}      nanosec: {nsec}\n")
    return buf.getvalue()


def trajectory_from_message(msg: dict, meta: dict) -> ExportedReference:
    """An ExportedReference from a parsed JointTrajectory mapping (an empty effort list: no effort)."""
    pts = msg["points"]
    ns = np.array([p["time_from_start"]["sec"] * 10**9 + p["time_from_start"]["nanosec"] for p in pts], np.int64)
    t = float(meta.get("t0_s", 0.0)) + ns / 1e9
    arrays = {f: np.array([p[f] for p in pts], float) for f in ("positions", "velocities", "accelerations")}
    effort = np.array([p["effort"] for p in pts], float) if pts and len(pts[0].get("effort") or ()) else None
    return ExportedReference(meta, tuple(msg["joint_names"]), t, **arrays, effort=effort)


def read_ros2(path: Path) -> ExportedReference:
    """The reference of a ``ros2`` export."""
    import yaml

    text = Path(path).read_text("utf-8")
    meta = parse_meta_lines([ln for ln in text.splitlines() if ln.startswith("#")])
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    return trajectory_from_message(yaml.load(text, Loader=loader), meta)


@register_format("ros2", ".yaml", read=read_ros2)
def write_ros2(ref: ExportedReference) -> str:
    """ROS 2 ``trajectory_msgs/msg/JointTrajectory`` YAML (positions, velocities, accelerations, effort)."""
    head = ("# trajectory_msgs/msg/JointTrajectory written by flexopt export "
            + ("(effort: the Eq. (10) feedforward torque, N m)\n" if ref.effort is not None else "(no effort)\n"))
    return head + meta_lines({**ref.metadata, "file_format": "ros2"}) + trajectory_yaml(ref)
