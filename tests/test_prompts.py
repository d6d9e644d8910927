"""The prompt templates: readable, versioned files that name the schema they expect back;
rendered for benchmark scenarios they name every narrow region and quote no number the
grounding does not contain; the answer schemas are derived from the event schemas."""

from __future__ import annotations

import copy
import re

import pytest
from anthropic_answers import deterministic_c_and_a, ground
from jsonschema import Draft202012Validator

import eflux_schemas
from eflux_core.inputs import scenario
from eflux_core.kernel.codec import to_data
from eflux_core.kernel.contracts import (
    SceneRequest,
    StrategyRequest,
    WaypointRequest,
)
from eflux_core.kernel.verdict import Feedback
from eflux_core.model.scene import PATTERNS, SEVERITIES
from eflux_core.model.strategy import DEFORMATION_MODES
from eflux_plugins import anthropic_llm as llm
from eflux_plugins import prompts

BENCHMARKS = ["corridor-0.7-square", "large-obstacle-square", "challenge-square",
              "dense-field-1-triangle"]
NUMBER = re.compile(r"-?\d+(?:\.\d+)?")
INDEX = re.compile(r"#\d+:|\b(?:stations?|segments?) \d+(?:-\d+)?")


# ---- the templates --------------------------------------------------------------------------


def test_every_stage_has_a_versioned_template_naming_its_schema():
    assert prompts.names() == ["scene", "strategy", "waypoints"]
    tools = {"scene": "submit_region_context", "strategy": "submit_strategy",
             "waypoints": "submit_plan"}
    schemas = {"scene": "scene.v1", "strategy": "strategy.v1", "waypoints": "candidate.v1"}
    for name in prompts.names():
        template = prompts.load(name)
        assert template.name == name and template.version.isdigit()
        assert template.ident == f"{name}@{template.version}"
        assert f"`{tools[name]}`" in template.expects
        schema_file = f"schemas/events/{schemas[name]}.schema.json"
        assert schema_file in template.expects
        assert eflux_schemas.path_of(schema_file.removeprefix("schemas/")).is_file()
        assert {"system", "user"} <= set(template.sections)
    assert {"local-fix", "full-replan"} <= set(prompts.load("waypoints").sections)


def test_a_broken_template_is_rejected():
    with pytest.raises(ValueError, match="header lacks version"):
        prompts.parse("---\nprompt: x\nexpects: y\n---\n## system\na\n## user\nb\n")
    with pytest.raises(ValueError, match="needs '## system' and '## user'"):
        prompts.parse("---\nprompt: x\nversion: 1\nexpects: y\n---\n## user\nb\n")


# ---- the answer schemas ---------------------------------------------------------------------


def _refs(node) -> list:
    if isinstance(node, dict):
        return (["$ref"] if "$ref" in node else []) + [r for v in node.values() for r in _refs(v)]
    if isinstance(node, list):
        return [r for v in node for r in _refs(v)]
    return []


def test_the_plan_schema_is_the_candidate_schema_without_attempt_and_times():
    schema = llm.plan_schema()
    candidate = eflux_schemas.load("events/candidate.v1.schema.json")["$defs"]
    assert not _refs(schema)
    assert set(schema["properties"]) == set(candidate["WaypointPlan"]["properties"]) - {"attempt"}
    station = schema["properties"]["stations"]["items"]
    assert set(station["properties"]) == set(candidate["Station"]["properties"]) - {"t"}
    assert schema["required"] == ["robots", "stations"]
    point = station["properties"]["positions"]["additionalProperties"]
    assert point == {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
    good = {"robots": ["r1"], "stations": [{"positions": {"r1": [0, 1]}, "groups": [["r1"]]}]}
    Draft202012Validator.check_schema(schema)
    assert not list(Draft202012Validator(schema).iter_errors(good))
    bad = copy.deepcopy(good)
    bad["stations"][0]["t"] = 1.0
    assert llm.schema_problems(schema, bad) == [
        "at stations/0: Additional properties are not allowed ('t' was unexpected)"]


def test_the_stage_i_and_ii_tools_carry_the_protocol_then_the_schema():
    scene = llm.scene_tool()["input_schema"]
    assert list(scene["properties"])[:3] == ["layout", "pattern_evidence", "reverse_check"]
    assert scene["properties"]["severity"]["enum"] == list(SEVERITIES)
    assert scene["properties"]["pattern"]["enum"] == list(PATTERNS)
    assert "traversable_channels" not in scene["properties"]
    strategy = llm.strategy_tool()["input_schema"]
    assert list(strategy["properties"]) == ["reasoning", "adaptations"]
    assert list(strategy["properties"]["reasoning"]["properties"]) == list(llm.STRATEGY_STEPS)
    adaptation = strategy["properties"]["adaptations"]["items"]
    deformation = adaptation["properties"]["deformation"]["anyOf"][0]
    assert deformation["properties"]["mode"]["enum"] == list(DEFORMATION_MODES)
    assert "[m]" in adaptation["properties"]["s_begin"]["description"]
    for tool in (llm.scene_tool(), llm.strategy_tool(), *llm.waypoint_tools(True)):
        assert not _refs(tool["input_schema"])
        Draft202012Validator.check_schema(tool["input_schema"])


# ---- rendering for benchmark scenarios ----------------------------------------------------


def _numbers(value, *, in_text: bool = False) -> list[float]:
    """Every number in JSON data; with `in_text`, also those its strings quote."""
    if isinstance(value, str):
        return [float(x) for x in NUMBER.findall(value)] if in_text else []
    if isinstance(value, bool) or value is None:
        return []
    if isinstance(value, (int, float)):
        return [float(value)]
    if isinstance(value, dict):
        return [x for v in value.values() for x in _numbers(v, in_text=in_text)]
    return [x for v in value for x in _numbers(v, in_text=in_text)]


def _in(text: str, known: list[float]) -> bool:
    """`text` is one of `known`, written to its own number of decimals (at most 3)."""
    decimals = len(text.partition(".")[2])
    tolerance = 0.5 * 10.0 ** -min(decimals, 3) + 1e-9
    return any(abs(float(text) - k) <= tolerance for k in known)


@pytest.fixture(scope="module", params=BENCHMARKS)
def bench(request):
    """A benchmark scenario grounded, with C, A and Π from the deterministic stages."""
    g = ground(scenario.load(request.param))
    planner, scene, _, strategy = deterministic_c_and_a(g)
    first = WaypointRequest(g.problem, g.path, g.records, scene, strategy, g.validator, attempt=1)
    plan = planner.call("waypoints", first)
    return {"g": g, "scene": scene, "strategy": strategy, "plan": plan, "request": first}


def grounding_numbers(g) -> dict[str, list[float]]:
    """Every number of the grounding, by source: B; the problem I (workspace, obstacles,
    team and what r and δ imply, task, where the robots start and the goal slots); γ; Θ."""
    problem, team = g.problem, g.problem.team
    heading = float(g.path.heading(g.path.length))
    implied = [team.clearance, team.separation, 2 * team.robot_radius]
    problem_numbers = (_numbers(to_data(problem.workspace)) + _numbers(to_data(problem.obstacles))
                       + _numbers(to_data(team)) + implied + _numbers(to_data(problem.task))
                       + problem.start_positions().ravel().tolist()
                       + team.formation.placed(problem.task.goal, heading).ravel().tolist())
    centres = [c.center_offset for r in g.records.regions for c in r.cross_section.channels]
    return {"B": _numbers(to_data(g.records)) + centres, "I": problem_numbers,
            "path": _numbers(to_data(g.path)), "params": _numbers(to_data(problem.params))}


def ids_of(g, *values) -> list[str]:
    ids = [o.id for o in g.problem.obstacles] + list(g.problem.team.robot_ids)
    ids += [r.id for r in g.records.regions]
    for value in values:
        if hasattr(value, "adaptations"):
            for a in value.adaptations:
                ids.append(a.id)
                if a.reconfiguration:
                    ids += [s.id for s in a.reconfiguration.subgroups]
    return sorted(set(ids), key=len, reverse=True)


def invented(text: str, template, allowed: list[float], ids: list[str]) -> list[str]:
    """Numbers of `text` that are neither in `allowed` nor written in the template itself."""
    for ident in ids:
        text = text.replace(ident, "ID")
    text = text.replace("λ2", "lambda")
    text = INDEX.sub("IDX", text)  # station and segment numbers index Π*, they measure nothing
    static = [float(x) for x in NUMBER.findall(template.static_text().replace("λ2", ""))]
    return [x for x in NUMBER.findall(text) if not _in(x, allowed + static)]


def test_stage_i_prompts_name_every_region_and_only_numbers_of_b_and_i(bench):
    g = bench["g"]
    template = prompts.load("scene")
    numbers = grounding_numbers(g)
    request = SceneRequest(g.problem, g.path, g.records)
    for region in g.records.regions:
        system, user = llm.scene_prompt(template, request, region)
        text = system + user
        assert all(r.id in text for r in g.records.regions)
        assert f"Interpret this one now: {region.id}." in text
        # the region's own record quotes B alone (2r, the comparison, is implied by I)
        record = llm.region_text(region, g.problem)
        b_only = numbers["B"] + [2 * g.problem.team.robot_radius]
        assert not invented(record, template, b_only, ids_of(g))
        assert invented(record + " about 9.876 m", template, b_only, ids_of(g)) == ["9.876"]
        assert not invented(text, template, numbers["B"] + numbers["I"] + numbers["path"], ids_of(g))


def test_stage_ii_prompts_name_every_region_and_only_grounded_numbers(bench):
    g = bench["g"]
    template = prompts.load("strategy")
    numbers = grounding_numbers(g)
    system, user = llm.strategy_prompt(template, StrategyRequest(g.problem, g.path, g.records,
                                                                 bench["scene"]))
    text = system + user
    assert all(r.id in text for r in g.records.regions)
    allowed = numbers["B"] + numbers["I"] + numbers["path"] + numbers["params"] \
        + _numbers(to_data(bench["scene"]), in_text=True)
    assert not invented(text, template, allowed, ids_of(g))


def test_stage_iii_prompts_name_every_region_and_only_grounded_numbers(bench):
    g, plan = bench["g"], bench["plan"]
    template = prompts.load("waypoints")
    numbers = grounding_numbers(g)
    allowed = numbers["B"] + numbers["I"] + numbers["path"] + numbers["params"] \
        + _numbers(to_data(bench["scene"]), in_text=True) \
        + _numbers(to_data(bench["strategy"]), in_text=True)
    ids = ids_of(g, bench["strategy"])
    first = bench["request"]
    system, user = llm.waypoint_prompt(template, first)
    assert all(r.id in system + user for r in g.records.regions)
    assert not invented(system + user, template, allowed, ids)
    # a local-fix retry quotes Π* and the verdict's records, nothing else new
    moved = plan.with_array(plan.array + 0.2)
    v = g.validator.validate(moved)
    assert v.blocking
    entry = Feedback(attempt=1, blocking=v.blocking, score=v.score, violations=v.violations,
                     mode="local-fix")
    retry = WaypointRequest(g.problem, g.path, g.records, bench["scene"], bench["strategy"],
                            g.validator, attempt=2, best=moved, best_verdict=v, feedback=(entry,))
    system, user = llm.waypoint_prompt(template, retry, [(1, "nothing to report")])
    text = system + user
    assert "Repair mode: local fix" in text and "#0: " in text
    assert all(r.id in text for r in g.records.regions)
    extra = _numbers(to_data(moved)) + _numbers(to_data(v)) + [len(moved.stations)]
    messages = " ".join(x.message for x in v.violations)
    extra += [float(x) for x in NUMBER.findall(messages)]  # the validator's own words
    assert not invented(text, template, allowed + extra + [1, 2], ids)
