"""Writes or checks the generated JSON Schemas under `schemas/`: Θ, the settings of every
built-in plugin id, every event kind and every Zenoh message, from their attrs classes.

    python -m eflux_runtime.tools.schemagen --write     # after changing a payload class
    python -m eflux_runtime.tools.schemagen --check     # exit 1 naming the stale files
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from eflux_core.kernel.schema import schema_for


def generated_schemas() -> dict[str, dict]:
    """Relative path under `schemas/` -> schema, for every generated schema (of the
    built-in plugins only: third-party ones are not loaded)."""
    from eflux_core.inputs.settings import settings_schema
    from eflux_core.kernel.events import event_schema
    from eflux_core.model.params import Params
    from eflux_runtime.plugins import load_registry

    registry = load_registry(autoload=False)
    out = {"params.schema.json": schema_for(
        Params, schema_id="params.schema.json", title="EFLUX planner parameters Θ",
        require_all=False)}
    for id, cls in sorted(registry.settings_classes.items()):
        out[f"plugins/{id}.schema.json"] = settings_schema(cls, id)
    for kind in registry.event_kinds.values():
        out[kind.schema_file] = event_schema(kind)
    from eflux_runtime.distributed.messages import message_schemas

    out.update(message_schemas())
    return out


def dumps(schema: dict) -> str:
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def schema_dir() -> Path:
    import eflux_schemas

    return Path(eflux_schemas.__file__).parent


def stale_files(directory: Path) -> list[str]:
    """Generated schema files that are missing or differ from the classes."""
    stale = []
    for rel, schema in generated_schemas().items():
        path = directory / rel
        if not path.exists() or path.read_text(encoding="utf-8") != dumps(schema):
            stale.append(rel)
    return stale


def write_all(directory: Path) -> list[str]:
    written = []
    for rel, schema in generated_schemas().items():
        path = directory / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        text = dumps(schema)
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
            written.append(rel)
    return written


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m eflux_runtime.tools.schemagen",
        description="Regenerate (--write) or check (--check) the JSON Schemas that are "
                    "generated from the attrs classes.")
    parser.add_argument("--dir", type=Path, default=None,
                        help="schemas folder (default: the installed eflux_schemas package)")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", action="store_true")
    group.add_argument("--check", action="store_true")
    args = parser.parse_args(argv)
    directory = args.dir or schema_dir()
    if args.write:
        for rel in write_all(directory):
            print(f"wrote {directory / rel}")
        return 0
    stale = stale_files(directory)
    for rel in stale:
        print(f"stale: {directory / rel}", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
