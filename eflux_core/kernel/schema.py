"""JSON Schemas generated from the attrs classes, so a class and its schema cannot drift.

The files under `schemas/` that are generated (the parameters and every event) are
written by `python -m eflux_runtime.tools.schemagen --write`; a test regenerates them and
fails if a checked-in file differs. Field metadata `doc`, `unit` and bounds become `description`,
`x-unit` and the numeric keywords.
"""

from __future__ import annotations

import collections.abc
import enum
import types
import typing
from typing import Any, Literal, Union

import attrs

from eflux_core.kernel.codec import field_types

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_BASE = "https://eflux.dev/schemas/"


class _Builder:
    def __init__(self, require_all: bool) -> None:
        self.require_all = require_all
        self.defs: dict[str, dict] = {}

    def for_type(self, tp: Any) -> dict:
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if tp is Any or tp is object:
            return {}
        if tp is type(None):
            return {"type": "null"}
        if tp is bool:
            return {"type": "boolean"}
        if tp is int:
            return {"type": "integer"}
        if tp is float:
            return {"type": "number"}
        if tp is str:
            return {"type": "string"}
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            return {"enum": [m.value for m in tp]}
        if attrs.has(tp):
            return self.for_class(tp)
        if origin is Literal:
            return {"enum": list(args)}
        if origin in (Union, types.UnionType):
            options = [self.for_type(a) for a in args]
            return {"anyOf": options}
        if origin is tuple:
            if len(args) == 2 and args[1] is Ellipsis:
                return {"type": "array", "items": self.for_type(args[0])}
            return {"type": "array", "prefixItems": [self.for_type(a) for a in args],
                    "items": False, "minItems": len(args), "maxItems": len(args)}
        if origin in (list, collections.abc.Sequence):
            return {"type": "array", "items": self.for_type(args[0]) if args else {}}
        if origin in (dict, collections.abc.Mapping):
            return {"type": "object", "additionalProperties": self.for_type(args[1]) if args else {}}
        raise TypeError(f"no JSON Schema mapping for {tp!r}")

    def for_class(self, cls: type) -> dict:
        name = cls.__name__
        if name not in self.defs:
            self.defs[name] = {}  # placeholder against recursion
            self.defs[name] = self._object(cls)
        return {"$ref": f"#/$defs/{name}"}

    def _object(self, cls: type) -> dict:
        hints = field_types(cls)
        properties, required = {}, []
        for f in attrs.fields(cls):
            if f.name.startswith("_"):
                continue
            prop = self.for_type(hints[f.name])
            meta = f.metadata
            if meta.get("doc"):
                prop = {**prop, "description": meta["doc"]}
            if meta.get("unit"):
                prop["x-unit"] = meta["unit"]
            for key in ("minimum", "exclusiveMinimum", "maximum"):
                if key in meta:
                    prop[key] = meta[key]
            if f.default is not attrs.NOTHING and not hasattr(f.default, "factory"):
                if isinstance(f.default, (int, float, str, bool)) or f.default is None:
                    prop["default"] = f.default
            properties[f.name] = prop
            if self.require_all or f.default is attrs.NOTHING:
                required.append(f.name)
        schema: dict[str, Any] = {"type": "object", "additionalProperties": False,
                                  "properties": properties}
        if required:
            schema["required"] = required
        doc = (cls.__doc__ or "").strip()
        if doc:
            schema["description"] = " ".join(doc.split("\n\n")[0].split())
        return schema


def schema_for(cls: type, *, schema_id: str, title: str, require_all: bool) -> dict:
    """A standalone schema for an attrs class, its nested classes under `$defs`."""
    builder = _Builder(require_all)
    ref = builder.for_class(cls)
    root = builder.defs.pop(ref["$ref"].rsplit("/", 1)[1])
    schema = {"$schema": SCHEMA_DIALECT, "$id": SCHEMA_BASE + schema_id, "title": title, **root}
    if builder.defs:
        schema["$defs"] = dict(sorted(builder.defs.items()))
    return schema
