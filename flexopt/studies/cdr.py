"""Batch decoding of the two sensor messages of a record from their CDR bytes: ``sensor_msgs/msg/JointState``
and ``std_msgs/msg/Float64MultiArray`` (little-endian CDR, as ROS 2 writes them).

A recorder writes thousands of messages of one layout: the same joint names, frame and array lengths, only
the stamps and the numbers change.  :func:`joint_states` and :func:`float64_arrays` find the byte offsets of
the fields in the first message, check that every message has the same length and the same bytes outside the
stamp and the numbers (the names, the frame, the lengths), and read the fields of all messages at once with
numpy.  A batch that is not uniform returns None: the caller deserialises message by message (``rosbags``).
"""

from __future__ import annotations

import struct

import numpy as np

__all__ = ["joint_states", "float64_arrays", "JointStateBatch"]


class _Cursor:
    """Offsets in a CDR payload (alignment relative to the byte after the 4-byte encapsulation header)."""

    def __init__(self, buf: bytes):
        if len(buf) < 4 or buf[1] != 1:  # 0x0001: CDR little-endian
            raise ValueError("not little-endian CDR")
        self.buf, self.pos = buf, 4

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from("<I", self.buf, self.pos)
        self.pos += 4
        return v

    def string(self) -> bytes:
        n = self.u32()
        s = self.buf[self.pos:self.pos + n]
        self.pos += n
        return s

    def doubles(self) -> tuple[int, int]:
        """(offset, count) of a sequence<double>."""
        n = self.u32()
        if n:
            self.align(8)
        off = self.pos
        self.pos += 8 * n
        return off, n


class JointStateBatch:
    """The fields of many JointState messages: ``names`` (tuple), ``stamp_ns`` (m,), ``position``, ``velocity``,
    ``effort`` (m, n; NaN where a message has none)."""

    def __init__(self, names, stamp_ns, position, velocity, effort):
        self.names, self.stamp_ns = names, stamp_ns
        self.position, self.velocity, self.effort = position, velocity, effort


def _uniform(raws: list[bytes], variable: list[tuple[int, int]]) -> np.ndarray | None:
    """The messages as an (m, length) uint8 array when all have one length and the same bytes outside
    ``variable`` (offset, size) ranges; else None."""
    size = len(raws[0])
    if any(len(r) != size for r in raws):
        return None
    a = np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), size)
    fixed = np.ones(size, bool)
    for off, n in variable:
        fixed[off:off + n] = False
    if not np.array_equal(a[:, fixed], np.broadcast_to(a[0, fixed], (len(raws), int(fixed.sum())))):
        return None
    return a


def _f64(a: np.ndarray, off: int, n: int) -> np.ndarray:
    return np.ascontiguousarray(a[:, off:off + 8 * n]).view("<f8").reshape(a.shape[0], n).astype(float)


def joint_states(raws: list[bytes]) -> JointStateBatch | None:
    """Every JointState of ``raws`` decoded at once (None when they do not share one layout)."""
    if not raws:
        return None
    try:
        c = _Cursor(raws[0])
        stamp = c.pos
        c.pos += 8
        c.string()  # frame_id
        names = tuple(c.string().rstrip(b"\0").decode() for _ in range(c.u32()))
        arrays = [c.doubles() for _ in range(3)]
    except (ValueError, struct.error, UnicodeDecodeError):
        return None
    a = _uniform(raws, [(stamp, 8)] + [(off, 8 * n) for off, n in arrays])
    if a is None:
        return None
    sec = np.ascontiguousarray(a[:, stamp:stamp + 4]).view("<i4").ravel().astype(np.int64)
    nsec = np.ascontiguousarray(a[:, stamp + 4:stamp + 8]).view("<u4").ravel().astype(np.int64)
    out = [_f64(a, off, n) if n == len(names) else np.full((a.shape[0], len(names)), np.nan) for off, n in arrays]
    return JointStateBatch(names, sec * 10**9 + nsec, *out)


def float64_arrays(raws: list[bytes]) -> np.ndarray | None:
    """The ``data`` of every Float64MultiArray of ``raws`` as (m, k) (None when they do not share one layout)."""
    if not raws:
        return None
    try:
        c = _Cursor(raws[0])
        for _ in range(c.u32()):  # layout.dim: label, size, stride
            c.string()
            c.u32()
            c.u32()
        c.u32()  # data_offset
        off, n = c.doubles()
    except (ValueError, struct.error):
        return None
    a = _uniform(raws, [(off, 8 * n)])
    return None if a is None else _f64(a, off, n)
