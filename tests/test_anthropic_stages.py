"""The `anthropic` Stages I-III against the fake Messages API, in this process: the real
SDK over HTTP on loopback, the real path planner, validator and refiner, Algorithm 1.

The scripted answers are computed from the geometry (tests/anthropic_answers.py) and the
plans are checked admissible by the validator before they are served.
"""

from __future__ import annotations

import copy
import json
import re

import attrs
import pytest
from anthropic_answers import (
    LLM_ALL,
    admissible,
    ground,
    plan_answer,
    region_answer,
    run_planner,
    strategy_answer,
    verdict,
    with_llm_settings,
)
from conftest import CORRIDOR, scenario_text
from fake_messages_api import (
    FakeMessagesApi,
    HttpError,
    delayed,
    http_error,
    reply_text,
    reply_tool_use,
    reply_tools,
)

from eflux_core.inputs import scenario
from eflux_core.kernel.codec import to_data
from eflux_core.kernel.errors import PlanningFailed
from eflux_core.kernel.events import event_to_data
from eflux_plugins import anthropic_llm as llm
from eflux_plugins.anthropic_llm import num

OPEN_FIELD = scenario_text("open-field")


@pytest.fixture(scope="module")
def g():
    problem = with_llm_settings(scenario.loads(CORRIDOR), retries=1, timeout=3.0)
    return ground(problem)


@pytest.fixture(scope="module")
def answers(g):
    strategy = strategy_answer(g)
    plan = plan_answer(g, strategy)
    assert admissible(g, plan)
    return {"scene": region_answer(g, 0), "strategy": strategy, "plan": plan}


@pytest.fixture
def api(monkeypatch):
    with FakeMessagesApi() as server:
        for name, value in server.env().items():
            monkeypatch.setenv(name, value)
        yield server


def stages_i_ii(answers):
    return (reply_tool_use("submit_region_context", answers["scene"]),
            reply_tool_use("submit_strategy", answers["strategy"]))


def positions(plan_payload) -> list:
    return json.loads(json.dumps([to_data(s)["positions"] for s in plan_payload.stations]))


def waypoint_requests(api):
    return [r for r in api.requests if any(t["name"] == "submit_plan" for t in r.body["tools"])]


# ---- the successful paths ------------------------------------------------------------------


def test_a_correct_plan_on_the_first_attempt(g, answers, api):
    api.script(*stages_i_ii(answers), reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.error is None and out.result.admissible
    assert (out.result.attempts, out.result.first_blocking) == (1, 0)
    exchanges = out.exchanges()
    assert [(x.stage, x.attempt, x.final, x.parse_error) for x in exchanges] == [
        ("scene", 0, True, None), ("strategy", 0, True, None), ("waypoints", 1, True, None)]
    assert out.result.tokens == sum(x.input_tokens + x.output_tokens for x in exchanges) == 450
    assert out.result.metrics()["N_tok"] == 450
    final = out.of_kind("plan")[-1]
    assert positions(final.plan) == [s["positions"] for s in answers["plan"]["stations"]]
    # C and A are what the model said, completed from B and by the checks
    scene = out.of_kind("scene")[-1].regions[0]
    assert (scene.severity, scene.pattern, scene.traversable_channels) == ("severe", "corridor", 1)
    assert scene.reasoning.startswith("layout: NR1 is bounded")
    strategy = out.of_kind("strategy")[-1]
    assert len(strategy.trace) == 5 and strategy.trace[3].startswith("reverse prediction:")
    assert strategy.checks[0] == "every narrow region is covered: NR1 by D1"
    # what was sent: the answer tools with schemas, no sampling parameters, the key as Bearer
    scene_request, strategy_request, waypoint_request = api.requests
    assert [t["name"] for t in scene_request.body["tools"]] == ["submit_region_context"]
    assert [t["name"] for t in waypoint_request.body["tools"]] == [
        "check_point", "check_path", "check_snapshot", "submit_plan"]
    for request in api.requests:
        assert "temperature" not in request.body
        assert request.body["model"] == llm.AnthropicSettings().model
        assert request.headers["authorization"] == f"Bearer {api.api_key}"
    assert "Interpret this one now: NR1." in scene_request.last_user_text
    assert '"region_id": "NR1"' in waypoint_request.last_user_text
    # every exchange records the messages sent and the reply, never the key
    assert exchanges[2].messages[0]["content"] == waypoint_request.messages[0]["content"]
    assert exchanges[2].response[0]["name"] == "submit_plan"
    assert exchanges[2].prompt == "waypoints@1" and exchanges[0].temperature is None
    assert api.api_key not in json.dumps([event_to_data(e) for e in out.events])


def test_no_narrow_region_asks_only_for_the_waypoints(api):
    problem = with_llm_settings(scenario.loads(OPEN_FIELD), retries=0, timeout=3.0)
    grounding = ground(problem)
    assert not grounding.records.regions
    plan = plan_answer(grounding, {"adaptations": []}, spacing=1.0)
    assert admissible(grounding, plan)
    api.script(reply_tool_use("submit_plan", plan))
    out = run_planner(problem, LLM_ALL)
    assert out.result.admissible
    assert [x.stage for x in out.exchanges()] == ["waypoints"]
    assert out.of_kind("strategy")[-1].adaptations == ()


# ---- feedback-guided retry -----------------------------------------------------------------


def test_malformed_json_then_a_correct_plan(g, answers, api):
    broken = '```json\n{"robots": ["r1", "r2", "r3", "r4"], "stations": [{"positions": \n```'
    api.script(*stages_i_ii(answers), reply_text(broken), reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible and out.result.attempts == 2
    first, second = out.exchanges("waypoints")
    assert first.final and "not valid JSON" in first.parse_error
    assert first.parsed["stations"] == [] and first.parsed["note"].startswith("unusable reply")
    verdicts = out.of_kind("verdict")
    assert not verdicts[0].admissible and {v.kind for v in verdicts[0].blocking_violations} == {"schema"}
    assert out.result.first_blocking == verdicts[0].blocking
    assert out.of_kind("feedback")[0].mode == "full-replan"
    retry = waypoint_requests(api)[1].last_user_text
    assert "This is attempt 2 of 5." in retry and "Repair mode: full replan" in retry
    assert "its reply was unusable: the reply is not valid JSON" in retry
    assert "blocking schema" in retry
    assert second.parse_error is None and second.attempt == 2


def _push_into_wall(plan: dict, robot: str, stations: range, y: float) -> dict:
    bad = copy.deepcopy(plan)
    for k in stations:
        bad["stations"][k]["positions"][robot][1] = y
    return bad


def test_a_collision_the_refiner_cannot_fix_then_a_minimal_edit(g, answers, api):
    plan = answers["plan"]
    middle = [k for k, s in enumerate(plan["stations"]) if 9.0 <= s["positions"]["r1"][0] <= 10.2]
    bad = _push_into_wall(plan, "r1", range(middle[0], middle[0] + 3), 4.6)  # 0.25 m into wall-north
    assert any(v.kind == "obstacle_clearance" and v.obstacle == "wall-north"
               for v in verdict(g, bad).blocking_violations)
    seen = {}

    def minimal_edit(request):
        text = request.last_user_text
        seen["text"] = text
        ranges = re.findall(r"blocking obstacle_clearance; robots r1; obstacle wall-north; "
                            r"stations (\d+)-(\d+)", text)
        edits = [{"station": k, "positions": {"r1": plan["stations"][k]["positions"]["r1"]}}
                 for k in sorted({k for a, b in ranges for k in range(int(a), int(b) + 1)})]
        seen["edited"] = [e["station"] for e in edits]
        return reply_tool_use("submit_edits", {"edits": edits, "note": "r1 back on γ"})

    api.script(*stages_i_ii(answers), reply_tool_use("submit_plan", bad), minimal_edit)
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible and out.result.attempts == 2
    refined = out.of_kind("refined")
    assert refined and refined[0].attempt == 1
    after_refine = out.of_kind("verdict")[1]
    assert any(v.kind == "obstacle_clearance" for v in after_refine.blocking_violations)
    assert out.of_kind("feedback")[0].mode == "local-fix"
    # the second request carries the violation records and Π*, and offers minimal edits
    request = waypoint_requests(api)[1]
    assert "submit_edits" in [t["name"] for t in request.body["tools"]]
    assert "Repair mode: local fix" in seen["text"] and "Π* (attempt 1," in seen["text"]
    assert seen["edited"] == list(range(middle[0], middle[0] + 3))
    feedback = out.of_kind("feedback")[0]
    record = next(v for v in feedback.violations if v.kind == "obstacle_clearance")
    assert f"stations {record.stations[0]}-{record.stations[1]}" in seen["text"]
    assert (f"required {num(record.required)}, actual {num(record.actual)}, "
            f"error {num(record.error)}") in seen["text"]
    candidate = out.of_kind("candidate")[1]
    assert candidate.note.startswith("local fix of Π* (attempt 1): stations")
    assert out.exchanges("waypoints")[1].final


def test_tool_use_rounds_for_point_path_and_snapshot(g, answers, api):
    plan = answers["plan"]
    inside = [10.0, 4.6]
    segment = [[5.0, 4.0], [15.0, 4.0]]
    snapshot = plan["stations"][0]["positions"]
    results = {}

    def second_round(request):
        results["round1"] = request.tool_results()
        return reply_tools(("check_snapshot", {"positions": snapshot, "groups": [["r1", "r2", "r3", "r4"]]}),
                           ("check_point", {"point": [1.0]}))

    def submit(request):
        results["round2"] = request.tool_results()
        return reply_tool_use("submit_plan", plan)

    api.script(*stages_i_ii(answers),
               reply_tools(("check_point", {"point": inside}), ("check_path", {"points": segment})),
               second_round, submit)
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible and out.result.attempts == 1
    point, path = results["round1"]
    assert json.loads(point["content"]) == g.validator.check_point(inside)
    assert json.loads(point["content"])["ok"] is False and not point.get("is_error")
    assert json.loads(path["content"]) == g.validator.check_path(segment)
    snap, bad = results["round2"]
    assert json.loads(snap["content"]) == g.validator.check_snapshot(snapshot, [["r1", "r2", "r3", "r4"]])
    assert bad["is_error"] is True and "check_point" in bad["content"]
    rounds = out.exchanges("waypoints")
    assert [(x.round, x.final, len(x.tool_results)) for x in rounds] == [(1, False, 2), (2, False, 2),
                                                                          (3, True, 0)]
    assert rounds[0].tool_results[0] == results["round1"][0]


def test_the_tool_budget_ends_the_attempt(g, answers, api):
    problem = with_llm_settings(g.problem, tool_rounds=1)
    check = reply_tools(("check_point", {"point": [4.0, 4.0]}))
    api.script(*stages_i_ii(answers), check, check, reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(problem, LLM_ALL)

    assert out.result.admissible and out.result.attempts == 2
    first = [x for x in out.exchanges("waypoints") if x.attempt == 1]
    assert "tool rounds (anthropic.tool_rounds = 1) ran out" in first[-1].parse_error
    assert "That was the last of your 1 tool round(s)" in api.requests[3].last_user_text


# ---- Stages I and II ask again when the answer disagrees with B -----------------------------


def test_stage_i_corrects_labels_that_disagree_with_b(g, answers, api):
    wrong = {**answers["scene"], "severity": "mild", "nominal_passable": True,
             "description": "A corridor between wall-north and wall-south, 0.9 m wide."}
    api.script(reply_tool_use("submit_region_context", wrong),
               reply_tool_use("submit_region_context", answers["scene"]),
               reply_tool_use("submit_strategy", answers["strategy"]),
               reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible
    first, second = out.exchanges("scene")
    assert not first.final and second.final
    assert "severity 'mild' disagrees with B" in first.parse_error
    assert "nominal_passable must be false" in first.parse_error
    assert "numbers that are not in the records: 0.9" in first.parse_error
    correction = api.requests[1].tool_results()
    assert correction[0]["is_error"] and "make it 'severe'" in correction[0]["content"]
    assert out.of_kind("scene")[-1].regions[0].severity == "severe"


def test_stage_i_gives_up_cleanly(g, answers, api):
    wrong = {**answers["scene"], "relation_to_next": "continuous"}
    api.script(*[reply_tool_use("submit_region_context", wrong)] * 3)
    out = run_planner(g.problem, LLM_ALL)

    assert isinstance(out.error, PlanningFailed)
    assert "Stage I (scene interpretation): the model's answer for NR1 was still unusable " \
           "after 3 replies" in out.error.message
    assert "--use scene=geometric" in out.error.message
    assert [f.stage for f in out.of_kind("stage_failed")] == ["scene"]
    assert len(out.exchanges("scene")) == 3


def test_stage_ii_corrects_a_strategy_that_does_not_fit(g, answers, api):
    too_wide = copy.deepcopy(answers["strategy"])
    too_wide["adaptations"][0]["deformation"]["target_width"] = 0.9
    uncovered = copy.deepcopy(answers["strategy"])
    uncovered["adaptations"][0]["regions"] = ["NR7"]
    api.script(reply_tool_use("submit_region_context", answers["scene"]),
               reply_tool_use("submit_strategy", too_wide),
               reply_tool_use("submit_strategy", uncovered),
               reply_tool_use("submit_strategy", answers["strategy"]),
               reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible
    wide, lost, good = out.exchanges("strategy")
    assert "target_width 0.9 m must lie between 2r = 0.3 m and the smallest w^safe of its " \
           "regions, 0.5 m" in wide.parse_error
    assert "'NR7', which is not a narrow region" in lost.parse_error
    assert "no adaptation covers NR1" in lost.parse_error
    assert good.final and good.parsed["checks"][0].startswith("every narrow region is covered")


def test_a_text_answer_that_is_not_the_schema_is_corrected(g, answers, api):
    api.script(reply_text("NR1 looks like a corridor to me."),
               reply_tool_use("submit_region_context", {**answers["scene"], "extra": 1}),
               reply_tool_use("submit_region_context", answers["scene"]),
               reply_tool_use("submit_strategy", answers["strategy"]),
               reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible
    text, extra, _ = out.exchanges("scene")
    assert "not valid JSON" in text.parse_error
    assert "Additional properties are not allowed ('extra' was unexpected)" in extra.parse_error
    assert api.requests[1].messages[-1]["content"].startswith("Your answer cannot be used")


# ---- the API failing ---------------------------------------------------------------------------


def test_a_rate_limit_then_success(g, answers, api):
    api.script(http_error(429, retry_after_ms=20), *stages_i_ii(answers),
               reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible
    assert len(api.requests) == 4
    assert api.requests[0].body == api.requests[1].body
    assert api.requests[1].headers["x-stainless-retry-count"] == "1"
    assert [x.stage for x in out.exchanges()] == ["scene", "strategy", "waypoints"]
    assert all(x.error is None for x in out.exchanges())


def test_a_persistent_server_error_is_a_clean_planning_failure(g, answers, api):
    api.script(*stages_i_ii(answers), *[http_error(500, retry_after_ms=10)] * 2)
    out = run_planner(g.problem, LLM_ALL)

    assert isinstance(out.error, PlanningFailed)
    message = out.error.message
    assert "Stage III (waypoint generation) got no answer from the Anthropic API at " \
           f"{api.base_url}: server error, HTTP 500 after 1 retry" in message
    assert "recording" in message and "anthropic.retries" in message
    assert len(api.requests) == 4 and api.pending == 0
    failed = out.exchanges("waypoints")
    assert len(failed) == 1 and failed[0].error.startswith("server error, HTTP 500")
    assert failed[0].response == () and failed[0].messages
    assert [x.final for x in out.exchanges()] == [True, True, False]
    assert [f.stage for f in out.of_kind("stage_failed")] == ["waypoints"]


def test_a_time_out_is_a_clean_planning_failure(g, answers, api):
    problem = with_llm_settings(g.problem, timeout=0.4, retries=1)
    api.script(*stages_i_ii(answers), *[delayed(5.0, reply_tool_use("submit_plan", answers["plan"]))] * 2)
    out = run_planner(problem, LLM_ALL)

    assert isinstance(out.error, PlanningFailed)
    assert "every request timed out after 0.4 s (1 retry)" in out.error.message
    assert len(api.requests) == 4
    assert out.exchanges("waypoints")[0].error == "every request timed out after 0.4 s (1 retry)"


def test_the_key_is_redacted_from_errors(g, answers, api):
    api.script(HttpError(401, "authentication_error", f"invalid x-api-key {api.api_key}"))
    out = run_planner(g.problem, LLM_ALL)

    assert isinstance(out.error, PlanningFailed)
    assert api.api_key not in out.error.message and "[API key]" in out.error.message
    assert "authentication failed (check the key), HTTP 401" in out.error.message
    assert api.api_key not in json.dumps([event_to_data(e) for e in out.events])


def test_the_correction_budget_is_theta(g, answers, api):
    problem = with_llm_settings(g.problem, corrections=0)
    wrong = {**answers["scene"], "pattern": "dual_bypass"}
    api.script(reply_tool_use("submit_region_context", wrong))
    out = run_planner(problem, LLM_ALL)

    assert isinstance(out.error, PlanningFailed)
    assert "still unusable after 1 reply: pattern dual_bypass needs at least two traversable " \
           "channels" in out.error.message
    assert len(api.requests) == 1


def test_a_reply_cut_off_at_max_tokens_is_unusable(g, answers, api):
    truncated = reply_tool_use("submit_plan", {"robots": ["r1"]})
    api.script(*stages_i_ii(answers), attrs.evolve(truncated, stop_reason="max_tokens"),
               reply_tool_use("submit_plan", answers["plan"]))
    out = run_planner(g.problem, LLM_ALL)

    assert out.result.admissible and out.result.attempts == 2
    first = out.exchanges("waypoints")[0]
    assert first.stop_reason == "max_tokens" and "cut off at anthropic.max_tokens" in first.parse_error
