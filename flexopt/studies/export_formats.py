"""The export formats (kept for its old import path): see :mod:`flexopt.studies.exports`."""

from .exports import (EXPORT_FORMATS, FIELDS, UNITS, ExportedReference, ExportFormat, FormatError, read_export,
                      reference_sha256, register_format, write_export)

__all__ = ["EXPORT_FORMATS", "FIELDS", "UNITS", "ExportedReference", "ExportFormat", "FormatError", "read_export",
           "reference_sha256", "register_format", "write_export"]
