"""The export registry: the sampled reference (:class:`ExportedReference`), the format record
(:class:`ExportFormat`), :func:`register_format` and the atomic writer :func:`write_export`.

A format is one module of :mod:`flexopt.studies.exports` with one :func:`register_format`
(imported by the package's ``__init__``).  Its writer takes an :class:`ExportedReference`
and returns either

* the text of one file (``str``), or
* ``{suffix: text}`` for a file with sidecars (``""``: the file itself, e.g.
  ``{"": csv, ".meta.json": json}`` writes ``plan.csv`` and ``plan.csv.meta.json``),

or, for a ``layout="directory"`` format (a rosbag2), writes the directory it is given
(which does not exist yet).  :func:`write_export` stages everything beside the target
and renames it into place: a failure leaves nothing half-written.  The reader takes the
written path and returns the :class:`ExportedReference` back (None: the format carries
no samples, e.g. a controller configuration).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

__all__ = ["ExportedReference", "ExportFormat", "EXPORT_FORMATS", "register_format", "read_export", "write_export",
           "UNITS", "FIELDS", "SAMPLED_FIELDS", "number_text", "meta_lines", "parse_meta_lines",
           "reference_sha256", "FormatError"]

FIELDS = ("positions", "velocities", "accelerations", "effort", "tip_deflection", "Kp", "Kd")
"""The sampled fields of an export, (n_samples, n) each."""
SAMPLED_FIELDS = ("positions", "velocities", "accelerations", "effort")
"""The fields a reference that was sent carries (what :func:`reference_sha256` hashes, with ``t``)."""
UNITS = {"t": "s", "positions": "rad", "velocities": "rad/s", "accelerations": "rad/s^2", "effort": "N m",
         "tip_deflection": "m", "Kp": "N m/rad", "Kd": "N m s/rad"}


class FormatError(ValueError):
    """An export file cannot be read back (names the file and what is wrong)."""


@dataclass(frozen=True, eq=False)
class ExportedReference:
    """The samples of one export and their metadata.

    ``t`` (k,) are the sample times t0 + i / rate (s); ``positions``,
    ``velocities``, ``accelerations`` (Theta_d and its derivatives),
    ``effort`` (u_ff of Eq. 10; None when exported with ``--no-effort``),
    ``tip_deflection`` (desired w_i(L_i)), ``Kp``, ``Kd`` are (k, n) arrays (None
    when a format does not carry them, e.g. the tip deflections and gains of
    ``ros2``).  ``rates`` maps a field to its time derivative at the samples (used
    by the continuity check, not written).  ``metadata`` holds at least
    ``study_sha256``, ``flexopt_version``, ``planner``, ``tf_s``, ``t0_s``,
    ``rate_hz`` and ``reference_sha256``.
    """

    metadata: dict
    joint_names: tuple[str, ...]
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray | None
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

    @property
    def sha256(self) -> str:
        """The reference's own hash (:func:`reference_sha256` of its samples)."""
        return reference_sha256(self)

    def time_from_start_ns(self) -> np.ndarray:
        """round(i 1e9 / rate) (ns, int64): the exact sample instants relative to the first sample."""
        return np.rint(np.arange(self.n_samples) * (1e9 / self.rate)).astype(np.int64)

    def replay_source(self, ne: int, peak_deflection_ratio: float | None = None):
        """A :class:`~flexopt.simulation.replay.ReplaySource` of these samples (ne: the plant's elastic coordinates)."""
        from ...simulation.replay import ReplaySource

        if self.effort is None:
            raise ValueError("this export carries no effort (written with --no-effort): no feedforward to replay")
        return ReplaySource(self.t0, self.tf, self.rate, self.positions, self.velocities, self.effort, ne,
                            ddtheta=self.accelerations, peak_deflection_ratio=peak_deflection_ratio)

    def replay_gain(self):
        """A :class:`~flexopt.simulation.replay.ReplayGain` of the exported gains (ValueError if there are none)."""
        from ...simulation.replay import ReplayGain

        if self.Kp is None or self.Kd is None:
            raise ValueError("this export carries no gains (ros2 files do not): take them from the study")
        return ReplayGain(self.t0, self.rate, self.Kp, self.Kd)


def reference_sha256(ref: ExportedReference) -> str:
    """sha256 of what a controller is sent: the time_from_start nanoseconds and the sampled fields.

    Hashed: the int64 ``time_from_start`` (ns), then positions, velocities,
    accelerations and effort (float64, sample-major; an absent effort hashes as the
    tag ``no-effort``), then the joint names.  A file read back (any format with
    these fields, written with round-trip numbers) hashes the same as the export
    that wrote it; a record names the reference it ran by this hash.
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(ref.time_from_start_ns(), "<i8").tobytes())
    for f in SAMPLED_FIELDS:
        a = getattr(ref, f)
        h.update(f.encode() + (b"none" if a is None else np.ascontiguousarray(a, "<f8").tobytes()))
    h.update(json.dumps(list(ref.joint_names)).encode())
    return h.hexdigest()


Writer = Callable[..., "str | dict[str, str] | None"]


@dataclass(frozen=True)
class ExportFormat:
    """A registered format: ``name``, file ``suffix``, ``write``, ``read`` (None: no samples to read back),
    ``layout`` ("file" or "directory"), and the first line of the writer's docstring."""

    name: str
    suffix: str
    write: Writer
    read: Callable[[Path], ExportedReference] | None
    description: str
    layout: Literal["file", "directory"] = "file"


EXPORT_FORMATS: dict[str, ExportFormat] = {}
"""Every export format by name, in registration order."""


def register_format(name: str, suffix: str, read: Callable[[Path], ExportedReference] | None = None,
                    layout: Literal["file", "directory"] = "file") -> Callable:
    """Decorator of a writer: registers the format ``name`` with its reader (module docstring)."""
    def deco(write: Writer) -> Writer:
        doc = (write.__doc__ or "").strip()
        if not doc:
            raise TypeError(f"the writer of format {name!r} needs a docstring (it documents the format)")
        if name in EXPORT_FORMATS and EXPORT_FORMATS[name].write is not write:
            raise ValueError(f"export format {name!r} is already registered")
        EXPORT_FORMATS[name] = ExportFormat(name, suffix, write, read, doc.splitlines()[0], layout)
        return write

    return deco


def read_export(path, fmt: str | None = None) -> ExportedReference:
    """Read an export back (format from ``fmt``, else the file's metadata or suffix)."""
    p = Path(path)
    if fmt is None:
        found = [f for f in EXPORT_FORMATS.values() if p.name.endswith(f.suffix)
                 and (f.layout == "directory") == p.is_dir()]
        if not found:
            raise FormatError(f"{p}: unknown suffix; give the format (one of "
                              f"{', '.join(k for k, f in EXPORT_FORMATS.items() if f.read is not None)})")
        fmt = max(found, key=lambda f: len(f.suffix)).name  # plan.goal.yaml: follow_joint_trajectory, not ros2
    form = EXPORT_FORMATS[fmt]
    if form.read is None:
        raise FormatError(f"{p}: format {fmt!r} carries no samples to read back")
    return form.read(p)


def write_export(fmt: str, ref: ExportedReference, path) -> tuple[Path, ...]:
    """Write ``ref`` in format ``fmt`` at ``path`` atomically (staged beside it, then renamed): the paths written."""
    form = EXPORT_FORMATS[fmt]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if form.layout == "directory":
        stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        try:
            inner = stage / path.name
            form.write(ref, inner)
            if path.exists():
                shutil.rmtree(path) if path.is_dir() else path.unlink()
            os.replace(inner, path)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
        return (path,)
    out = form.write(ref)
    files = {"": out} if isinstance(out, str) else dict(out)
    staged = []
    try:
        for suffix, text in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{suffix}.", dir=path.parent)
            with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
                fh.write(text)
            staged.append((Path(tmp), Path(f"{path}{suffix}")))
        for tmp, dst in sorted(staged, key=lambda x: x[1] == path):  # the file itself last
            os.replace(tmp, dst)
    finally:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
    return tuple(dst for _, dst in staged)


# ----------------------------------------------------------------------------- shared text helpers
def number_text(x) -> str:
    """Shortest round-trip text of a finite float, always with a '.' before an exponent (YAML 1.1 reads it)."""
    r = repr(float(x))
    if "e" in r:
        m, e = r.split("e")
        if "." not in m:
            r = f"{m}.0e{e}"
    return r


def meta_lines(meta: dict) -> str:
    """``# key: <JSON value>`` lines (YAML comments)."""
    return "".join(f"# {k}: {json.dumps(v, sort_keys=True)}\n" for k, v in meta.items())


def parse_meta_lines(lines: list[str]) -> dict:
    """The metadata of :func:`meta_lines` back (lines that are not ``# key: JSON`` are skipped)."""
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
