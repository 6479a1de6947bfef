"""``csv``: one row per sample, units in the column names, the metadata in a sidecar JSON.

``plan.csv`` has one header line and one row per sample; ``pandas.read_csv("plan.csv")`` reads it as it
is.  Columns, i = 1..n (the joint, or the link of a tip deflection):

===================  =======================================================
``t_s``              sample time (s)
``theta_i_rad``      Theta_d,i (rad)
``dtheta_i_rad_s``   Theta_d,i' (rad/s)
``ddtheta_i_rad_s2`` Theta_d,i'' (rad/s^2)
``u_ff_i_Nm``        Eq. (10) feedforward torque (N m; absent with ``--no-effort``)
``w_tip_i_m``        desired tip deflection w_i(L_i) of link i (m)
``Kp_i_Nm_rad``      Eq. (13) position gain (N m/rad)
``Kd_i_Nms_rad``     Eq. (13) velocity gain (N m s/rad)
===================  =======================================================

``plan.csv.meta.json`` holds the metadata (study, run, joint names, rate, checks, ``reference_sha256``)
and ``columns``: each column's field, joint index and unit.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from .base import FIELDS, ExportedReference, FormatError, number_text, parse_meta_lines, register_format

__all__ = ["write_csv", "read_csv", "COLUMN_STEMS", "SIDECAR"]

SIDECAR = ".meta.json"
"""The sidecar's suffix, appended to the CSV's name."""
COLUMN_STEMS = {"positions": ("theta", "rad"), "velocities": ("dtheta", "rad_s"),
                "accelerations": ("ddtheta", "rad_s2"), "effort": ("u_ff", "Nm"), "tip_deflection": ("w_tip", "m"),
                "Kp": ("Kp", "Nm_rad"), "Kd": ("Kd", "Nms_rad")}
"""Field -> (column stem, unit tag): the column of joint i is ``<stem>_<i>_<unit>``."""


def column_name(field: str, i: int) -> str:
    """The CSV column of ``field`` for joint (link) ``i`` (1-based)."""
    stem, unit = COLUMN_STEMS[field]
    return f"{stem}_{i}_{unit}"


_OLD_COLUMNS = {"positions": "position", "velocities": "velocity", "accelerations": "acceleration",
                "effort": "effort", "Kp": "Kp", "Kd": "Kd"}
"""The columns of the first csv export (``# key: JSON`` lines, then ``t``, ``position_<joint>``, ...)."""


def _read_old(path: Path, text: str) -> ExportedReference:
    """A csv written by flexopt export before the sidecar (metadata as ``#`` lines, no units in the names)."""
    lines = text.splitlines()
    k = 0
    while k < len(lines) and lines[k].startswith("#"):
        k += 1
    meta = parse_meta_lines(lines[:k])
    names = lines[k].split(",")
    data = np.loadtxt(io.StringIO("\n".join(lines[k + 1:])), delimiter=",", ndmin=2)
    col = {name: data[:, i] for i, name in enumerate(names)}
    joints = tuple(meta.get("joint_names") or ())
    arrays = {}
    for f in FIELDS:
        cols = [f"tip_deflection_link{j + 1}" if f == "tip_deflection" else f"{_OLD_COLUMNS[f]}_{nm}"
                for j, nm in enumerate(joints)]
        arrays[f] = np.column_stack([col[c] for c in cols]) if all(c in col for c in cols) else None
    return ExportedReference(meta, joints, col["t"].copy(), **arrays)


def read_csv(path: Path) -> ExportedReference:
    """The reference of a ``csv`` export and its sidecar (or of an older export with ``#`` metadata lines)."""
    side = Path(f"{path}{SIDECAR}")
    text = Path(path).read_text("utf-8")
    if text.startswith("#") and not side.exists():
        return _read_old(Path(path), text)
    try:
        meta = json.loads(side.read_text("utf-8"))
    except OSError:
        raise FormatError(f"{path}: its metadata sidecar {side.name} is missing (written beside it by "
                          "flexopt export)") from None
    header, _, body = text.partition("\n")
    names = header.split(",")
    data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)  # float(): exact
    col = {name: data[:, i] for i, name in enumerate(names)}
    joints = tuple(meta.get("joint_names") or ())
    if "t_s" not in col:
        raise FormatError(f"{path}: no t_s column (a flexopt csv export has t_s first)")
    arrays = {}
    for f in FIELDS:
        cols = [column_name(f, j + 1) for j in range(len(joints))]
        arrays[f] = np.column_stack([col[c] for c in cols]) if all(c in col for c in cols) else None
    return ExportedReference(meta, joints, col["t_s"].copy(), **arrays)


@register_format("csv", ".csv", read=read_csv)
def write_csv(ref: ExportedReference) -> dict[str, str]:
    """CSV: one header line with units in the column names, one row per sample; metadata in ``<file>.meta.json``."""
    cols: list[tuple[str, np.ndarray]] = [("t_s", ref.t)]
    described = [{"column": "t_s", "field": "t", "joint": None, "unit": "s"}]
    for f in FIELDS:
        a = getattr(ref, f)
        if a is None:
            continue
        for j in range(ref.n):
            name = column_name(f, j + 1)
            cols.append((name, a[:, j]))
            described.append({"column": name, "field": f, "joint": j + 1, "unit": COLUMN_STEMS[f][1]})
    buf = io.StringIO()
    buf.write(",".join(name for name, _ in cols) + "\n")
    data = np.column_stack([c for _, c in cols])
    for row in data:
        buf.write(",".join(map(number_text, row)) + "\n")
    meta = {**ref.metadata, "file_format": "csv", "columns": described}
    return {"": buf.getvalue(), SIDECAR: json.dumps(meta, indent=1, sort_keys=True, allow_nan=False) + "\n"}
