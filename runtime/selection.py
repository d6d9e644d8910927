"""Which implementation each stage of a run uses, with which settings: the one place where
the command line, a scenario and the project's eflux.toml meet the registry.

Stage choices: the command line's (--use, --llm) win over the scenario's [plugins], which
win over eflux.toml's; stages named nowhere use their defaults. Settings: --option over the
scenario's [plugins.<id>] tables over eflux.toml's, key by key, over the declared defaults.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

from eflux_core.inputs.project import Project, find_project
from eflux_core.inputs.settings import SettingsLayer, resolve_settings, scenario_layer
from eflux_core.kernel.contracts import Selection

if TYPE_CHECKING:
    from eflux_core.kernel.registry import Registry
    from eflux_core.model.problem import Problem


def merge_choices(problem: Problem, uses: Mapping[str, str],
                  project: Mapping[str, str] | None = None) -> dict[str, str]:
    """Stage -> id: the command line over the scenario's [plugins] over eflux.toml."""
    merged = dict(project or {})
    merged.update(dict(problem.plugins))
    merged.update(uses)
    return merged


def select_stages(registry: Registry, problem: Problem, *, uses: Mapping[str, str] | None = None,
                  options: Iterable[SettingsLayer] = (), project: Project | None = None
                  ) -> Selection:
    """The stages of a run of `problem`: choices and settings from eflux.toml (found from
    the working directory unless `project` is given), the scenario and `uses`/`options`."""
    project = find_project() if project is None else project
    choices = merge_choices(problem, uses or {}, project.choices)
    return select_with(registry, choices, [project.settings, scenario_layer(problem), *options])


def select_with(registry: Registry, choices: Mapping[str, str],
                layers: Iterable[SettingsLayer]) -> Selection:
    """The stages for explicit `choices`, with settings resolved from `layers` (lowest
    first)."""
    known = {id for by_id in registry.implementations.values() for id in by_id}
    settings = resolve_settings(registry.settings_classes, known, list(layers))
    return registry.select(choices, settings)


def settings_options(options: Mapping[str, Mapping[str, object]] | None,
                     source: str = "options") -> list[SettingsLayer]:
    """Settings given as data ({id: {key: value}}, the library's `options=`) as a layer."""
    return [SettingsLayer(source, dict(options))] if options else []
