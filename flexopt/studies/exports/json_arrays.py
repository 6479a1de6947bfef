"""``json``: ``{"format", "metadata", "joint_names", "units", "t", <field>: (n_samples x n) arrays}``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .base import FIELDS, UNITS, ExportedReference, register_format

__all__ = ["write_json", "read_json"]


def read_json(path: Path) -> ExportedReference:
    """The reference of a ``json`` export."""
    d = json.loads(Path(path).read_text("utf-8"))
    meta = d["metadata"]
    arrays = {f: (np.asarray(d[f], float) if d.get(f) is not None else None) for f in FIELDS}
    return ExportedReference(meta, tuple(d["joint_names"]), np.asarray(d["t"], float), **arrays)


@register_format("json", ".json", read=read_json)
def write_json(ref: ExportedReference) -> str:
    """JSON: ``format``, ``metadata``, ``joint_names``, ``units``, ``t`` and each field as (n_samples x n) arrays."""
    d = {"format": ref.metadata.get("format"), "metadata": {**ref.metadata, "file_format": "json"},
         "joint_names": list(ref.joint_names), "units": UNITS, "t": ref.t.tolist()}
    for f in FIELDS:
        a = getattr(ref, f)
        d[f] = None if a is None else a.tolist()
    return json.dumps(d, indent=None, separators=(",", ":"), allow_nan=False) + "\n"
