"""``rosbag2`` / ``rosbag2_mcap``: the reference as a ROS 2 bag (sqlite3 or mcap storage), written with the pure
Python ``rosbags`` package (no ROS install).

The bag directory holds one ``trajectory_msgs/msg/JointTrajectory`` message (the ``ros2`` format's
content, effort included unless ``--no-effort``) on :data:`TRAJECTORY_TOPIC`, joint_trajectory_controller's
topic interface, stamped at t = 0, and the export's metadata as JSON in ``metadata.yaml``'s
``custom_data`` (key :data:`METADATA_KEY`; bag format version 9)::

    ros2 bag info plan.bag
    ros2 bag play plan.bag          # publishes the trajectory to the controller

``rosbags`` is an optional dependency (``pip install 'flexopt[lab]'``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .base import ExportedReference, FormatError, register_format

__all__ = ["write_rosbag2", "write_rosbag2_mcap", "read_rosbag2", "TRAJECTORY_TOPIC", "METADATA_KEY",
           "typestore", "open_writer", "bag_metadata", "require_rosbags", "STORAGES"]

TRAJECTORY_TOPIC = "/joint_trajectory_controller/joint_trajectory"
"""The topic of the trajectory message (joint_trajectory_controller's ``~/joint_trajectory``)."""
METADATA_KEY = "flexopt"
"""The ``custom_data`` key of the export's metadata (JSON)."""
STORAGES = ("sqlite3", "mcap")
"""The storage plugins a bag may use."""


def require_rosbags():
    """The ``rosbags`` package, or a FormatError saying how to install it."""
    try:
        import rosbags.rosbag2  # noqa: F401
    except ImportError:
        raise FormatError("rosbag2 files need the 'rosbags' package: pip install 'flexopt[lab]' "
                          "(or pip install rosbags)") from None
    import rosbags

    return rosbags


def typestore():
    """The ROS 2 Jazzy message types of ``rosbags``."""
    require_rosbags()
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def open_writer(path: Path, storage: str):
    """An opened ``rosbags`` Writer (bag version 9) of ``storage`` ("sqlite3" or "mcap") at the new ``path``."""
    require_rosbags()
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise FormatError(f"bag storage {storage!r}: expected one of {', '.join(STORAGES)}")
    w = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    w.open()
    return w


def bag_metadata(path: Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag directory's metadata.yaml (FormatError if unreadable)."""
    import yaml

    p = Path(path) / "metadata.yaml"
    try:
        info = yaml.safe_load(p.read_text("utf-8"))["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"{path}: not a rosbag2 directory (cannot read {p.name}: {exc})") from None
    return info


def _time(ns: int):
    ts = typestore()
    Duration = ts.types["builtin_interfaces/msg/Duration"]
    return Duration(sec=int(ns // 10**9), nanosec=int(ns % 10**9))


def _trajectory_message(ref: ExportedReference):
    ts = typestore()
    T = ts.types
    empty = np.zeros(0)
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                      frame_id=str(ref.metadata.get("frame_id", "")))
    points = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.asarray(ref.positions[i], float), velocities=np.asarray(ref.velocities[i], float),
        accelerations=np.asarray(ref.accelerations[i], float),
        effort=empty if ref.effort is None else np.asarray(ref.effort[i], float), time_from_start=_time(int(ns)))
        for i, ns in enumerate(ref.time_from_start_ns())]
    return T["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=list(ref.joint_names), points=points)


def _write(ref: ExportedReference, path: Path, storage: str, fmt: str) -> None:
    ts = typestore()
    msgtype = "trajectory_msgs/msg/JointTrajectory"
    w = open_writer(path, storage)
    try:
        conn = w.add_connection(TRAJECTORY_TOPIC, msgtype, typestore=ts)
        w.set_custom_data(METADATA_KEY, json.dumps({**ref.metadata, "file_format": fmt, "storage": storage},
                                                   sort_keys=True, allow_nan=False))
        w.write(conn, 0, ts.serialize_cdr(_trajectory_message(ref), msgtype))
    finally:
        w.close()


def read_rosbag2(path: Path) -> ExportedReference:
    """The reference of a ``rosbag2`` export (either storage)."""
    require_rosbags()
    from rosbags.rosbag2 import Reader

    info = bag_metadata(path)
    custom = info.get("custom_data") or {}
    if METADATA_KEY not in custom:
        raise FormatError(f"{path}: a bag without flexopt metadata (custom_data.{METADATA_KEY}); "
                          "not written by flexopt export")
    meta = json.loads(custom[METADATA_KEY])
    ts = typestore()
    with Reader(Path(path)) as r:
        conns = [c for c in r.connections if c.topic == TRAJECTORY_TOPIC]
        if not conns:
            raise FormatError(f"{path}: no {TRAJECTORY_TOPIC} topic")
        _, _, raw = next(iter(r.messages(connections=conns)))
        msg = ts.deserialize_cdr(raw, conns[0].msgtype)
    pts = msg.points
    ns = np.array([p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in pts], np.int64)
    t = float(meta.get("t0_s", 0.0)) + ns / 1e9
    arr = {f: np.array([getattr(p, f) for p in pts], float) for f in ("positions", "velocities", "accelerations")}
    effort = np.array([p.effort for p in pts], float) if pts and len(pts[0].effort) else None
    return ExportedReference(meta, tuple(msg.joint_names), t, **arr, effort=effort)


@register_format("rosbag2", ".bag", read=read_rosbag2, layout="directory")
def write_rosbag2(ref: ExportedReference, path: Path) -> None:
    """rosbag2 (sqlite3): one trajectory_msgs/JointTrajectory on the controller's topic, metadata in custom_data."""
    _write(ref, path, "sqlite3", "rosbag2")


@register_format("rosbag2_mcap", ".mcap.bag", read=read_rosbag2, layout="directory")
def write_rosbag2_mcap(ref: ExportedReference, path: Path) -> None:
    """rosbag2 (mcap): the same content as ``rosbag2`` in the mcap storage."""
    _write(ref, path, "mcap", "rosbag2_mcap")
