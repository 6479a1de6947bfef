"""The study-file reference, generated from the schema: every key with its type, unit, default, range and an
example (``flexopt schema`` prints it; the docs site includes it).

The descriptions are the fields' ``Field(description=...)`` or their attribute docstrings (read from the source), the units their
:class:`~flexopt.studies.specs.Unit` metadata, the ranges their ``ge``/``gt``/``le``/``lt`` and length bounds,
the examples the values the shipped studies (:mod:`flexopt.studies.examples`) give the key.  A ``[[planners]]``
or ``[[controllers]]`` entry is listed once per registered kind.
"""

from __future__ import annotations

import tomllib
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal, Union

from annotated_types import Ge, Gt, Le, Lt, MaxLen, MinLen
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from .examples import examples_dir
from .specs import Unit

__all__ = ["KeyDoc", "study_keys", "study_reference"]


@dataclass(frozen=True)
class KeyDoc:
    """One key of a study file."""

    path: str
    """Its dotted path, e.g. ``simulation.t_after``; ``planners[optimal].m`` for a kinded entry."""
    section: str
    """The TOML table it is written in, e.g. ``[simulation]`` or ``[[planners]] kind = "optimal"``."""
    key: str
    type: str
    unit: str
    default: str
    range: str
    description: str
    example: str


def _args(ann) -> tuple:
    return typing.get_args(ann)


def _is_union(ann) -> bool:
    origin = typing.get_origin(ann)
    return origin is Union or origin is types.UnionType


def _strip(ann) -> tuple[Any, list]:
    """(the annotation without Annotated layers, their metadata)."""
    meta: list = []
    while typing.get_origin(ann) is typing.Annotated:
        meta.extend(ann.__metadata__)
        ann = _args(ann)[0]
    return ann, meta


def _type_text(ann) -> str:
    ann, _ = _strip(ann)
    if ann is type(None):
        return "none"
    if _is_union(ann):
        parts = [_type_text(a) for a in _args(ann) if a is not type(None)]
        return " or ".join(dict.fromkeys(parts))
    origin = typing.get_origin(ann)
    if origin is Literal:
        return " | ".join(f'"{a}"' if isinstance(a, str) else str(a) for a in _args(ann))
    if origin in (list, tuple):
        return f"list of {_type_text(_args(ann)[0])}" if _args(ann) else "list"
    if origin is dict:
        return f"table of {_type_text(_args(ann)[1])}"
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return "table"
    names = {float: "number", int: "integer", str: "string", bool: "boolean"}
    return names.get(ann, getattr(ann, "__name__", str(ann)))


def _metadata(ann, extra: list) -> list:
    """Every metadata item of the annotation tree (Annotated layers in unions and lists included)."""
    out = list(extra)
    ann, meta = _strip(ann)
    out.extend(meta)
    for a in _args(ann) if (_is_union(ann) or typing.get_origin(ann) in (list, tuple)) else ():
        out.extend(_metadata(a, []))
    return out


def _range_text(meta: list) -> str:
    parts = []
    for m in meta:
        if isinstance(m, Ge):
            parts.append(f">= {m.ge:g}")
        elif isinstance(m, Gt):
            parts.append(f"> {m.gt:g}")
        elif isinstance(m, Le):
            parts.append(f"<= {m.le:g}")
        elif isinstance(m, Lt):
            parts.append(f"< {m.lt:g}")
        elif isinstance(m, MinLen) and m.min_length > 1:
            parts.append(f"at least {m.min_length} entries")
        elif isinstance(m, MaxLen):
            parts.append(f"at most {m.max_length} entries")
    return ", ".join(dict.fromkeys(parts))


def _value_text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, BaseModel):
        return "(table)"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value_text(x)}" for k, x in v.items()) + " }"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _default_text(field) -> str:
    if field.is_required():
        return "required"
    if field.default_factory is not None:
        return _value_text(field.default_factory())
    if field.default is None or field.default is PydanticUndefined:
        return "(none)"
    return _value_text(field.default)


def _sub_models(ann) -> list[type[BaseModel]]:
    ann, _ = _strip(ann)
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    if _is_union(ann) or typing.get_origin(ann) in (list, tuple):
        return [m for a in _args(ann) for m in _sub_models(a)]
    return []


def _is_list(ann) -> bool:
    ann, _ = _strip(ann)
    if _is_union(ann):
        return any(_is_list(a) for a in _args(ann) if a is not type(None))
    return typing.get_origin(ann) in (list, tuple)


def _attribute_docs(model: type[BaseModel]) -> dict[str, str]:
    """The attribute docstrings of a model's fields (the string right under ``name: type = default``), through
    its bases; a class whose source cannot be read gives none."""
    import ast
    import inspect
    import textwrap

    docs: dict[str, str] = {}
    for klass in reversed(model.__mro__):
        if not (isinstance(klass, type) and issubclass(klass, BaseModel)) or klass is BaseModel:
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for stmt, nxt in zip(body, body[1:]):
            if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def _examples() -> list[dict]:
    out = []
    for path in sorted(examples_dir().glob("*.toml")):
        with open(path, "rb") as fh:
            out.append(tomllib.load(fh))
    return out


def _find(data, parts: list[str], kind: str | None):
    """The first value at ``parts`` in a study's data (a list of entries: the first of ``kind``)."""
    node = data
    for i, p in enumerate(parts):
        if isinstance(node, list):
            node = next((e for e in node if isinstance(e, dict) and (kind is None or e.get("kind") == kind)), None)
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    if isinstance(node, list) and node and isinstance(node[0], dict):
        return None
    return node


def _kinded() -> dict[str, tuple[str, dict[str, type[BaseModel]]]]:
    from .controllers import controller_class, controller_kinds
    from .planners import planner_class, planner_kinds

    return {"planners": ("planners", {k: planner_class(k) for k in planner_kinds()}),
            "controllers": ("controllers", {k: controller_class(k) for k in controller_kinds()})}


def _walk(model: type[BaseModel], prefix: list[str], section: str, kind: str | None, examples: list[dict],
          out: list[KeyDoc]) -> None:
    kinded = _kinded()
    docs = _attribute_docs(model)
    nested = []
    for name, field in model.model_fields.items():
        path = prefix + [name]
        dotted = ".".join(path)
        if not prefix and name == "controller":
            continue  # the single [controller] table takes the keys of one [[controllers]] entry
        if not prefix and name in kinded:
            table, classes = kinded[name]
            for k, cls in classes.items():
                head = f'[[{table}]] kind = "{k}"'
                nested.append((cls, [name], head, k))
            continue
        subs = _sub_models(field.annotation)
        if subs and not _type_text(field.annotation).startswith(("list of number", "number")):
            head = ".".join(path)
            head = f"[[{head}]]" if _is_list(field.annotation) else f"[{head}]"
            if kind is not None:
                head = f"{section} > {head}"
            nested.append((subs[0], path, head, kind))
            continue
        desc = " ".join((field.description or docs.get(name, "")).split())
        if name == "link_overrides":  # written links.<i>.<key> under a preset (specs.ArmSpec)
            out.append(KeyDoc(f"{dotted}", section, "links.<i>.<key>", "number", "the key's (see [[arm.links]])",
                              "(none)", "", desc, "links.2.m_tip = 0.8"))
            continue
        meta = _metadata(field.annotation, list(field.metadata))
        unit = next((str(m) for m in meta if isinstance(m, Unit)), "")
        ex = next((v for v in (_find(d, path, kind) for d in examples) if v is not None), None)
        if name == "kind" and kind is not None:
            ex = kind
        key_path = dotted if kind is None else f"{prefix[0]}[{kind}]." + ".".join(path[1:])
        out.append(KeyDoc(key_path, section, name, _type_text(field.annotation), unit, _default_text(field),
                          _range_text(meta), desc, "" if ex is None else _value_text(ex)))
    for cls, path, head, k in nested:
        _walk(cls, path, head, k, examples, out)


def study_keys() -> list[KeyDoc]:
    """Every key of a study file, section by section (the root keys first)."""
    from .schema import Study

    out: list[KeyDoc] = []
    _walk(Study, [], "(top level)", None, _examples(), out)
    return out


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ") if text else ""


def study_reference() -> str:
    """The reference as Markdown: one table per section (key, type, unit, default, range, description,
    example)."""
    keys = study_keys()
    lines = ["<!-- generated by `flexopt schema` from the study schema (flexopt/studies); do not edit -->", ""]
    section = None
    for k in keys:
        if k.section != section:
            section = k.section
            lines += ["", f"### `{section}`", "", "| key | type | unit | default | range | description | example |",
                      "|---|---|---|---|---|---|---|"]
        cells = [f"`{k.key}`", k.type, k.unit, k.default, k.range, k.description,
                 f"`{k.example}`" if k.example else ""]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines).strip() + "\n"
