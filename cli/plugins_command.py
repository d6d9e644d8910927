"""`eflux plugins`: what is installed, what each plugin provides, what runs by default."""

from __future__ import annotations

import json


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "plugins", help="list plugins, their stage ids and the defaults",
        description="List every plugin (built-in, installed through the `eflux` entry-point "
                    "group, or registered at run time) with its version and hooks, every "
                    "stage implementation id, which id each stage uses by default, and the "
                    "settings of every id that has some ([plugins.ID] tables, --option "
                    "ID.KEY=VALUE). Set EFLUX_DISABLE_PLUGIN_AUTOLOAD=1 to leave out "
                    "third-party plugins.")
    parser.add_argument("--json", action="store_true",
                        help="machine-readable output (settings as JSON Schemas)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.inputs.settings import settings_schema
    from eflux_core.kernel.contracts import DEFAULT_IDS, STAGES

    registry = args.registry
    plugins = registry.plugins()
    if args.json:
        print(json.dumps({
            "plugins": [{"name": p.name, "version": p.version, "source": p.source,
                         "hooks": list(p.hooks)} for p in plugins],
            "stages": {s: {"default": DEFAULT_IDS[s],
                           "ids": {i.id: {"plugin": i.plugin, "description": i.description}
                                   for i in registry.implementations[s].values()}}
                       for s in STAGES},
            "settings": {id: settings_schema(cls, id)
                         for id, cls in sorted(registry.settings_classes.items())}},
            indent=1, ensure_ascii=False))
        return 0
    print("plugins:")
    for p in plugins:
        hooks = ", ".join(h.removeprefix("eflux_") for h in p.hooks) or "no hooks"
        print(f"  {p.name:22s} {p.version:8s} {p.source:24s} {hooks}")
    print("\nstages (* = default):")
    for stage in STAGES:
        impls = registry.implementations[stage]
        if not impls:
            print(f"  {stage:11s} (no implementation installed)")
            continue
        for k, impl in enumerate(sorted(impls.values(), key=lambda i: i.id)):
            mark = "*" if impl.id == DEFAULT_IDS[stage] else " "
            label = stage if k == 0 else ""
            print(f"  {label:11s} {mark} {impl.id:14s} from {impl.plugin:22s} {impl.description}")
    print_settings(registry)
    return 0


def print_settings(registry) -> None:
    """Every id's settings: key, default, unit, what is allowed, what it does."""
    from eflux_core.model.params import parameter_rows

    print("\nsettings ([plugins.ID] in a scenario or eflux.toml, --option ID.KEY=VALUE):")
    for id, cls in sorted(registry.settings_classes.items()):
        print(f"  [plugins.{id}]")
        for row in parameter_rows(cls):
            unit = f" {row.unit}" if row.unit else ""
            allowed = f" ({row.allowed})" if row.allowed else ""
            print(f"    {row.name} = {row.default}{unit}{allowed}: {row.doc}")
