"""The reference of the description and scenario files, generated from the schema: every
key with its type, SI unit, default and description (``Field(description=...)``). The docs
build renders it as ``reference.md`` (``mkdocs_hooks.py``); nothing in it is written by hand.
"""

from __future__ import annotations

import types
import typing
from typing import Any, Literal

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from hilmpc.config.quantities import Unit
from hilmpc.config.schema import ModelDescription, Scenario, TestStand

# the files and the schema each one is read into
FILES = (
    ("Model description files (`models/*.toml`)", ModelDescription),
    ("Test stand files (`models/stands/*.toml`, `hil.stand`)", TestStand),
    ("Scenario files (`scenarios/*.toml`)", Scenario),
)


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The schema classes an annotation refers to (through unions, lists, dicts)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        out += _models_in(arg)
    return out


def _type_name(annotation: Any) -> str:
    """A short, readable name of a field's type."""
    origin = typing.get_origin(annotation)
    if origin is Literal:
        return " \\| ".join(f'`"{a}"`' if isinstance(a, str) else f"`{a}`"
                            for a in typing.get_args(annotation))
    if origin is typing.Annotated:
        return _type_name(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type_name(a) for a in typing.get_args(annotation))
    if origin in (list, tuple):
        args = typing.get_args(annotation)
        return f"list of {_type_name(args[0])}" if args else "list"
    if origin is dict:
        args = typing.get_args(annotation)
        return f"table of {_type_name(args[1])}" if args else "table"
    if annotation is type(None):
        return "none"
    if isinstance(annotation, type):
        if issubclass(annotation, BaseModel):
            return f"[{annotation.__name__}](#{annotation.__name__.lower()})"
        return {"float": "number", "int": "integer", "str": "text", "bool": "boolean"}.get(
            annotation.__name__, annotation.__name__)
    return str(annotation).replace("typing.", "")


def _unit(field) -> str:
    for meta in field.metadata:
        if isinstance(meta, Unit):
            return meta.symbol
    return ""


def _default(field) -> str:
    if field.default_factory is not None:
        return "(table)"
    if field.default is PydanticUndefined:
        return "**required**"
    value = field.default
    if isinstance(value, BaseModel):
        return "(table)"
    return f"`{value!r}`" if value is not None else "none"


def _table(cls: type[BaseModel]) -> list[str]:
    doc = (cls.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
    rows = [f"### {cls.__name__}", "", doc, "",
            "| key | type | unit (SI) | default | description |", "|---|---|---|---|---|"]
    for name, field in cls.model_fields.items():
        description = (field.description or "").replace("|", "\\|").replace("\n", " ")
        rows.append(f"| `{name}` | {_type_name(field.annotation)} | {_unit(field)} | "
                    f"{_default(field)} | {description} |")
    return rows + [""]


def reference_page() -> str:
    """The Markdown page: one section per file kind, one table per schema class in the
    order a file nests them."""
    lines = ["# Description files", "",
             "Every key of the files hilmpc reads, generated from the schema "
             "(`hilmpc.config.schema`). A quantity is a bare number in its SI unit or a "
             'string with a unit (`"127 mm"`, `"60 rpm"`, `"100 kN"`); unknown keys are '
             "errors. `hilmpc run --set key=value` and `hilmpc.load_scenario(name, "
             "key__sub=value)` take the same keys.", ""]
    seen: set[type[BaseModel]] = set()
    for title, root in FILES:
        lines += [f"## {title}", ""]
        queue = [root]
        while queue:
            cls = queue.pop(0)
            if cls in seen:
                continue
            seen.add(cls)
            lines += _table(cls)
            for field in cls.model_fields.values():
                queue += [m for m in _models_in(field.annotation) if m not in seen]
    return "\n".join(lines) + "\n"
