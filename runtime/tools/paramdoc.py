"""Writes docs/parameters.md from the Θ classes and the settings of every built-in plugin:
`python -m eflux_runtime.tools.paramdoc > docs/parameters.md`."""

from __future__ import annotations

import attrs

from eflux_core.model.params import Params, parameter_rows


def table(cls: type) -> list[str]:
    lines = ["| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    for row in parameter_rows(cls):
        doc = row.doc.replace("|", "\\|")
        lines.append(f"| `{row.name}` | `{row.default}` | {row.unit} | {row.allowed} | {doc} |")
    return lines


def title(cls: type) -> str:
    """The first paragraph of a class's docstring, on one line."""
    return " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())


def render() -> str:
    from eflux_runtime.plugins import load_registry

    lines = ["# Planner parameters Θ and plugin settings", "",
             "Generated from `eflux_core/model/params.py` and the built-in plugins' settings "
             "classes by `python -m eflux_runtime.tools.paramdoc`; do not edit by hand.", "",
             "Θ holds what the method defines or several parts read; override any of it in a "
             "scenario's `[params.<section>]` table or with `--param SECTION.KEY=VALUE`. "
             "What a single plugin reads is that plugin's settings: a `[plugins.<id>]` table "
             "of a scenario or of the project's eflux.toml, or `--option ID.KEY=VALUE` "
             "(docs/plugins.md).", ""]
    for section in attrs.fields(Params):
        cls = type(section.default.factory())
        lines += [f"## `[params.{section.name}]`: {title(cls)}", "", *table(cls), ""]
    registry = load_registry(autoload=False)
    lines += ["# Settings of the built-in plugins", ""]
    for id, cls in sorted(registry.settings_classes.items()):
        lines += [f"## `[plugins.{id}]`: {title(cls)}", "", *table(cls), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(render(), end="")
