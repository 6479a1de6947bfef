"""Errors raised while reading a study file.

Every problem names the file, the key path inside it (``planners[1].m``), the
offending value and what was expected.  :class:`StudyError` carries one or
more :class:`Issue`; the CLI prints :attr:`StudyError.summary` on one line and
:meth:`StudyError.detail_lines` below it, without a traceback.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import Any, Iterable

__all__ = ["Issue", "StudyError", "did_you_mean", "format_path", "MISSING"]


class _Missing:
    def __repr__(self) -> str:  # pragma: no cover - cosmetic
        return "<missing>"


MISSING: Any = _Missing()


def format_path(parts: Iterable[Any]) -> str:
    """Key path as written by a user: ``("planners", 1, "m")`` -> ``planners[1].m``."""
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out or "<top level>"


def did_you_mean(word: str, candidates: Iterable[str]) -> str | None:
    """Closest candidate to ``word`` by difflib ratio, or None when nothing is close."""
    cands = [str(c) for c in candidates]
    hit = difflib.get_close_matches(str(word), cands, n=1, cutoff=0.6)
    if not hit:
        lowered = {c.lower(): c for c in cands}
        hit = difflib.get_close_matches(str(word).lower(), list(lowered), n=1, cutoff=0.6)
        hit = [lowered[h] for h in hit]
    return hit[0] if hit else None


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class Issue:
    """One problem in a study file.

    Parameters
    ----------
    path : str
        Key path inside the file (``planners[1].m``), ``<top level>`` for the root.
    message : str
        What is wrong.
    value : Any
        The offending value (``MISSING`` when the key is absent).
    expected : str, optional
        What would have been accepted.
    line, column : int, optional
        Position in the file when known (TOML syntax errors).
    """

    path: str
    message: str
    value: Any = MISSING
    expected: str | None = None
    line: int | None = None
    column: int | None = None
    source: str | None = None

    def describe(self) -> str:
        """``path: message (got VALUE; expected ...)`` on one line."""
        where = self.path
        if self.line is not None:
            where = f"line {self.line}" + (f", column {self.column}" if self.column is not None else "")
        bits = []
        if self.value is not MISSING:
            bits.append(f"got {_short(self.value)}")
        if self.expected:
            bits.append(f"expected {self.expected}")
        tail = f" ({'; '.join(bits)})" if bits else ""
        return f"{where}: {self.message}{tail}"


@dataclass(frozen=True)
class StudyError(Exception):
    """A study file that cannot be used: bad TOML, unknown keys, wrong values, inconsistent sections."""

    file: str
    issues: tuple[Issue, ...] = field(default_factory=tuple)
    kind: str = "invalid study"

    def __post_init__(self) -> None:
        object.__setattr__(self, "issues", tuple(self.issues))
        Exception.__init__(self, self.summary)

    @property
    def summary(self) -> str:
        """One line: the file, and the problem (or how many problems there are)."""
        if not self.issues:
            return f"{self.file}: {self.kind}"
        if len(self.issues) > 1:
            return f"{self.file}: {self.kind}: {len(self.issues)} problems"
        first = self.issues[0]
        if first.line is not None:
            loc = f"{self.file}:{first.line}" + (f":{first.column}" if first.column is not None else "")
            return f"{loc}: {self.kind}: {first.message}"
        return f"{self.file}: {self.kind}: {first.path}: {first.message}"

    def detail_lines(self) -> list[str]:
        """Indented detail lines for the CLI: value and expectation, or one line per issue."""
        if len(self.issues) == 1:
            i = self.issues[0]
            out = []
            if i.line is not None and i.source is not None:
                out.append(f"  {i.line:>4} | {i.source}")
                if i.column is not None:
                    out.append(f"       | {' ' * (i.column - 1)}^")
            if i.value is not MISSING:
                out.append(f"  value:    {_short(i.value)}")
            if i.expected:
                out.append(f"  expected: {i.expected}")
            return out
        return [f"  {i.describe()}" for i in self.issues]

    def __str__(self) -> str:
        return "\n".join([self.summary, *self.detail_lines()])

    def __reduce__(self):  # picklable across processes
        return (StudyError, (self.file, self.issues, self.kind))
