"""JSON Schemas: the generated ones match the classes; the scenario schema matches the
loader; every event a real run emits validates against its kind's schema."""

from __future__ import annotations

import json

import pytest

import eflux_schemas
from eflux_core.inputs import scenario
from eflux_core.kernel.events import EventBus, event_kinds, event_to_data
from eflux_core.kernel.pipeline import Planner
from eflux_runtime.plugins import load_registry
from eflux_runtime.tools.schemagen import stale_files


def test_generated_schemas_are_current():
    stale = stale_files(eflux_schemas.HERE)
    assert not stale, f"regenerate with `python -m eflux_runtime.tools.schemagen --write`: {stale}"


def test_every_event_kind_has_a_versioned_schema_file(registry):
    assert registry.event_kinds and set(registry.event_kinds) <= set(event_kinds())
    for kind in registry.event_kinds.values():  # the built-ins' (other tests add their own)
        schema = eflux_schemas.load(kind.schema_file)
        assert schema["$id"].endswith(kind.schema_file)
        assert schema["properties"]["kind"]["const"] == kind.name
        assert f"v{kind.version}" in schema["title"]


def test_the_scenario_schema_knows_the_formations():
    from eflux_core.model.formations import template_names

    schema = eflux_schemas.load("scenario.schema.json")
    assert schema["properties"]["team"]["properties"]["formation"]["enum"] == template_names()


def test_every_builtin_scenario_validates_against_the_scenario_schema():
    import tomllib

    validator = eflux_schemas.validator_for("scenario.schema.json")
    for name in scenario.builtin_names():
        data = tomllib.loads(scenario.resolve(name).read_text())
        assert not list(validator.iter_errors(data)), name


@pytest.fixture(scope="module")
def events():
    problem = scenario.load("large-obstacle-triangle")
    registry = load_registry(autoload=False)
    bus = EventBus(lambda event: None)
    Planner(problem, registry.select({}), bus).run()
    return bus.events


def test_every_emitted_event_validates_against_its_schema(events):
    kinds = {e.kind for e in events}
    assert {"path", "regions", "scene", "strategy", "candidate", "verdict", "plan",
            "trajectory"} <= kinds
    for event in events:
        data = json.loads(json.dumps(event_to_data(event)))
        validator = eflux_schemas.validator_for(event_kinds()[event.kind].schema_file)
        errors = list(validator.iter_errors(data))
        assert not errors, (event.kind, errors[0].message)


def test_events_chain_b_to_c_to_a_to_plan(events):
    by_kind = {}
    for e in events:
        by_kind.setdefault(e.kind, []).append(e)
    path, regions = by_kind["path"][0], by_kind["regions"][0]
    scene, strategy = by_kind["scene"][0], by_kind["strategy"][0]
    assert regions.derived_from == (path.seq,)
    assert scene.derived_from == (regions.seq,)
    assert scene.seq in strategy.derived_from
    first = by_kind["candidate"][0]
    assert strategy.seq in first.derived_from
    assert by_kind["verdict"][0].derived_from == (first.seq,)


def test_the_parameter_docs_are_current():
    from conftest import REPO

    from eflux_runtime.tools.paramdoc import render

    written = (REPO / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert written == render(), ("regenerate with `python -m eflux_runtime.tools.paramdoc > "
                                 "docs/parameters.md`")
