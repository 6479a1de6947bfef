"""Kinded entries of a study (planners, controllers): the kind a spec class declares, and the pydantic validator
that validates an entry with the registered class of its ``kind`` (errors keep their key paths)."""

from __future__ import annotations

import typing
from typing import Any, Callable, Mapping

from pydantic_core import PydanticCustomError

from .errors import did_you_mean

__all__ = ["kind_of", "kind_dispatcher", "registered_kind"]


def kind_of(cls) -> str:
    """The kind a spec class declares as ``kind: Literal["<kind>"]``; TypeError otherwise."""
    field = cls.model_fields["kind"] if "kind" in cls.model_fields else None
    args = typing.get_args(field.annotation) if field is not None else ()
    if field is None or typing.get_origin(field.annotation) is not typing.Literal or len(args) != 1:
        raise TypeError(f"{cls.__name__} must declare its kind as `kind: Literal[\"<kind>\"]`")
    return str(args[0])


def kind_dispatcher(registry: Mapping[str, type], base: type, what: str, default: str | None = None) -> Callable:
    """A ``WrapValidator`` function: an entry (a table) validated by ``registry[entry["kind"]]``.

    ``what`` names the error types (``<what>_kind_missing``, ``<what>_kind_unknown``, with the registered
    kinds and a did-you-mean); ``default`` is the kind of an entry without one (None: ``kind`` is required).
    """

    def dispatch(value: Any, handler):
        if isinstance(value, base):
            return value
        if not isinstance(value, dict):
            return handler(value)  # the base model reports "must be a table"
        kinds = tuple(registry)
        if "kind" not in value and default is None:
            raise PydanticCustomError(f"{what}_kind_missing", "missing required key 'kind'",
                                      {"kinds": ", ".join(kinds)})
        kind = value["kind"] if "kind" in value else default
        if not isinstance(kind, str) or kind not in registry:
            hint = did_you_mean(str(kind), kinds)
            raise PydanticCustomError(f"{what}_kind_unknown", "unknown kind{hint}",
                                      {"hint": f"; did you mean {hint!r}?" if hint else "", "kinds": ", ".join(kinds),
                                       "tag": kind})
        return registry[kind].model_validate({**value, "kind": kind} if "kind" not in value else value)

    return dispatch


def registered_kind(cls, base: type, registry: Mapping[str, type], what: str, method: str, signature: str) -> str:
    """Check that ``cls`` may join ``registry`` (a documented ``base`` subclass with ``kind: Literal[...]`` that
    defines ``method``, a kind not taken by another class) and return its kind; TypeError or ValueError."""
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise TypeError(f"register_{what} decorates {base.__name__} subclasses, got {cls!r}")
    kind = kind_of(cls)
    if getattr(cls, method) is getattr(base, method):
        raise TypeError(f"{cls.__name__} must define {signature}")
    if not (cls.__doc__ or "").strip():
        raise TypeError(f"{cls.__name__} needs a docstring (it documents the {what} kind)")
    old = registry[kind] if kind in registry else None
    if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ValueError(f"{what} kind {kind!r} is already registered by {old.__module__}.{old.__qualname__}")
    return kind
