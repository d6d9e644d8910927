"""`eflux plan --llm anthropic` end to end: the real command in a subprocess, talking to
the fake Messages API on loopback through ANTHROPIC_BASE_URL."""

from __future__ import annotations

import json

import pytest
from anthropic_answers import admissible, corridor_with_answers, plan_answer
from conftest import run_eflux
from fake_messages_api import FakeMessagesApi, http_error, reply_tool_use

from eflux_recordings.reader import read

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return corridor_with_answers(tmp_path_factory.mktemp("scenario"), retries=1)


def no_key_env() -> dict:
    return {"ANTHROPIC_API_KEY": "", "ANTHROPIC_BASE_URL": "http://127.0.0.1:9"}


def test_a_missing_key_is_reported_before_any_work(corridor, tmp_path):
    run = tmp_path / "run.mcap"
    result = run_eflux("plan", corridor["file"], "--use", "waypoints=anthropic", "-o", run,
                       env=no_key_env())
    assert result.returncode == 2, result.stderr
    assert "ANTHROPIC_API_KEY is not set" in result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    recording = read(run)
    assert [e.kind for e in recording.events] == ["run_started", "run_finished"]
    assert recording.last("run_finished").payload.outcome == "input_error"


def test_an_llm_run_end_to_end(corridor, tmp_path):
    run, plan_file = tmp_path / "run.mcap", tmp_path / "plan.json"
    with FakeMessagesApi() as api:
        api.script(http_error(429, retry_after_ms=10),
                   reply_tool_use("submit_region_context", corridor["scene"]),
                   reply_tool_use("submit_strategy", corridor["strategy"]),
                   reply_tool_use("submit_plan", corridor["plan"]))
        result = run_eflux("-vv", "plan", corridor["file"], "--llm", "anthropic", "-o", run,
                           "--plan-json", plan_file, env=api.env())
        key = api.api_key
    assert result.returncode == 0, result.stderr
    assert "test-corridor: admissible plan" in result.stdout
    assert "  T_plan " in result.stdout and "N_att 1, V_1st 0, N_tok 450" in result.stdout
    assert len(api.requests) == 4  # the SDK retried the 429 once
    # the paper's metrics are recorded too, and every exchange is in the recording
    recording = read(run)
    metrics = recording.last("run_finished").payload.metrics
    assert metrics["N_att"] == 1 and metrics["V_1st"] == 0 and metrics["N_tok"] == 450
    exchanges = [e.payload for e in recording.of_kind("llm_exchange")]
    assert [(x.stage, x.final) for x in exchanges] == [("scene", True), ("strategy", True),
                                                       ("waypoints", True)]
    assert {c.stage: c.id for c in recording.events[0].payload.stages}["waypoints"] == "anthropic"
    # the key appears nowhere: not in the terminal (SDK debug logs included), not in the file
    assert key not in result.stdout + result.stderr
    assert key.encode() not in run.read_bytes()
    # the exported plan is admissible for check-plan too
    assert json.loads(plan_file.read_text())["admissible"] is True
    check = run_eflux("check-plan", corridor["file"], plan_file)
    assert check.returncode == 0, check.stdout + check.stderr


def test_a_persistent_server_error_exits_1_with_a_clean_message(corridor, tmp_path):
    run = tmp_path / "run.mcap"
    with FakeMessagesApi() as api:
        api.script(*[http_error(503, retry_after_ms=10)] * 2)
        result = run_eflux("plan", corridor["file"], "--llm", "anthropic", "-o", run, env=api.env())
    assert result.returncode == 1
    assert "eflux: error: Stage I (scene interpretation) got no answer from the Anthropic API" \
           in result.stderr
    assert "server error, HTTP 503 after 1 retry" in result.stderr
    assert "Traceback" not in result.stderr and f"recorded to {run}" in result.stderr
    recording = read(run)
    failed = [e.payload for e in recording.of_kind("llm_exchange")]
    assert len(failed) == 1 and failed[0].error.startswith("server error, HTTP 503")
    assert recording.last("stage_failed").payload.stage == "scene"
    finished = recording.last("run_finished").payload
    assert (finished.outcome, finished.exit_code) == ("stage_failed", 1)


def test_mixed_stages_on_a_benchmark_scenario(tmp_path):
    """The paper's 0.7 m corridor: deterministic Stages I-II, Claude's Stage III."""
    from test_anthropic_checks import deterministic

    from eflux_core.kernel.codec import to_data

    g, _, _, strategy = deterministic("corridor-0.7-square")
    plan = plan_answer(g, json.loads(json.dumps(to_data(strategy))))
    assert admissible(g, plan)
    run = tmp_path / "run.mcap"
    with FakeMessagesApi() as api:
        api.script(reply_tool_use("submit_plan", plan))
        result = run_eflux("plan", "corridor-0.7-square", "--use", "waypoints=anthropic", "-o", run,
                           env=api.env())
    assert result.returncode == 0, result.stderr
    assert "corridor-0.7-square: admissible plan" in result.stdout and "N_tok 150" in result.stdout
    (request,) = api.requests
    assert '"mode": "line"' in request.last_user_text and "wall-north" in request.last_user_text
    recording = read(run)
    chosen = {c.stage: c.id for c in recording.events[0].payload.stages}
    assert (chosen["scene"], chosen["strategy"], chosen["waypoints"]) == \
           ("geometric", "geometric", "anthropic")
    assert [e.payload.stage for e in recording.of_kind("llm_exchange")] == ["waypoints"]
