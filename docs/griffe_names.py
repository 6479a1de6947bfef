"""griffe extension for the API pages: a numpydoc entry ``tf, t_after : float`` documents several names at once;
griffe keeps it as one attribute named "tf, t_after", which mkdocstrings cannot link.  Split it into one
entry per name (same annotation and description)."""

from __future__ import annotations

import griffe


class SplitNames(griffe.Extension):
    """Split the multi-name entries of Attributes and Parameters sections."""

    def on_package(self, *, pkg, **kwargs) -> None:
        """Walk the whole package once it is loaded."""
        self._walk(pkg, set())

    def _walk(self, obj, seen: set) -> None:
        if id(obj) in seen:
            return
        seen.add(id(obj))
        if obj.docstring is not None:
            sections = obj.docstring.parsed
            for sec in sections:
                if sec.kind.value in ("attributes", "parameters", "other_parameters"):
                    sec.value = [item for entry in sec.value for item in self._split(entry)]
            obj.docstring.__dict__["parsed"] = sections
        for member in list(obj.members.values()):
            if not member.is_alias:
                self._walk(member, seen)

    @staticmethod
    def _split(entry) -> list:
        names = [n.strip() for n in entry.name.split(",")]
        if len(names) == 1 or not all(n.isidentifier() for n in names):
            return [entry] if entry.name.strip() and all(p for p in entry.name.split(".")) else []
        return [type(entry)(name=n, annotation=entry.annotation, description=entry.description) for n in names]
