"""JSON Schemas of EFLUX: the scenario file, the planner parameters, the built-in plugins'
settings, every event and every Zenoh message.

`scenario.schema.json` is written by hand; `params.schema.json`, `plugins/*.json`,
`events/*.json` and `messages/*.json` are generated from the attrs classes (`python -m eflux_runtime.tools.schemagen --write`) and a test
checks they are current. Installed as the package `eflux_schemas`.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

HERE = Path(__file__).parent


def path_of(name: str) -> Path:
    return HERE / name


@cache
def load(name: str) -> dict:
    """A schema by its path under schemas/, e.g. 'scenario.schema.json' or
    'events/path.v1.schema.json'."""
    return json.loads(path_of(name).read_text(encoding="utf-8"))


def names() -> list[str]:
    return sorted(str(p.relative_to(HERE)) for p in HERE.rglob("*.json"))


@cache
def _registry():
    from referencing import Registry, Resource

    resources = []
    for name in names():
        schema = load(name)
        resources.append((schema["$id"], Resource.from_contents(schema)))
    return Registry().with_resources(resources)


@cache
def validator_for(name: str):
    """A jsonschema validator for the named schema, resolving references between files."""
    from jsonschema import Draft202012Validator

    return Draft202012Validator(load(name), registry=_registry())
