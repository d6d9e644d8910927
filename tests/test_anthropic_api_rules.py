"""The fake Messages API refuses what the real one refuses and streams, caches and cuts off
as it does, so the `anthropic` plugin's tests mean something: checked here with the real
SDK, request by request."""

from __future__ import annotations

import copy
import json
import urllib.request

import anthropic
import pytest
from fake_messages_api import FakeMessagesApi, Reply, reply_text, reply_tool_use, tool_use_block

STRICT_POINT = {"type": "object", "additionalProperties": False,
                "properties": {"point": {"type": "array", "items": {"type": "number"}}},
                "required": ["point"]}
TOOL = {"name": "check_point", "description": "a point", "input_schema": STRICT_POINT,
        "strict": True}
LONG = "The grounding of a plan, long enough to be cached. " * 80


@pytest.fixture(scope="module")
def api():
    with FakeMessagesApi() as server:
        yield server


def client(api, version: str | None = None) -> anthropic.Anthropic:
    headers = {"anthropic-version": version} if version else None
    return anthropic.Anthropic(api_key=api.api_key, base_url=api.base_url, max_retries=0,
                               default_headers=headers)


def ask(api, *, version=None, model="claude-sonnet-5-5", answer=None, **kwargs):
    """One streamed request; the final message, or the refusal's message."""
    api.script(answer or reply_text("fine"))
    body = {"model": model, "max_tokens": 2000,
            "messages": [{"role": "user", "content": "hello"}], **kwargs}
    try:
        with client(api, version).messages.stream(**body) as stream:
            return stream.get_final_message()
    except anthropic.APIStatusError as exc:
        api._steps.clear()
        return f"{exc.status_code}: {exc.message}"


def test_sampling_parameters_follow_the_api_version_and_the_model(api):
    for model in ("claude-sonnet-5-5", "claude-sonnet-4-6"):
        refused = ask(api, model=model, extra_body={"temperature": 0.2})
        assert "400" in refused and "temperature: Extra inputs are not permitted" in refused
    old = "2023-06-01"
    assert ask(api, version=old, model="claude-sonnet-4-6",
               extra_body={"temperature": 0.2}).stop_reason == "end_turn"
    assert "`temperature` is deprecated for this model." in ask(
        api, version=old, model="claude-sonnet-5-5", extra_body={"temperature": 0.2})


def test_models_and_their_output_limits(api):
    assert "404" in ask(api, model="claude-sonnet-4-5")
    assert "maximum allowed number of output tokens for claude-sonnet-4-6" in ask(
        api, model="claude-sonnet-4-6", max_tokens=64_001)


def test_a_forced_tool_choice_only_where_the_model_does_not_think(api):
    forced = {"type": "tool", "name": "check_point"}
    refused = ask(api, tools=[TOOL], tool_choice=forced)
    assert "forced tool use (any, tool) is not supported with thinking" in refused
    answer = reply_tool_use("check_point", {"point": [1, 2]})
    message = ask(api, model="claude-haiku-4-5", tools=[TOOL], tool_choice=forced, answer=answer)
    assert [b.type for b in message.content] == ["tool_use"]
    assert "no tool named 'nothing'" in ask(api, model="claude-haiku-4-5", tools=[TOOL],
                                            tool_choice={"type": "tool", "name": "nothing"})


def test_strict_schemas_stay_in_the_supported_subset(api):
    bounded = copy.deepcopy(TOOL)
    bounded["input_schema"]["properties"]["point"]["maxItems"] = 2
    assert "strict tools do not support 'maxItems'" in ask(api, tools=[bounded])
    open_map = copy.deepcopy(TOOL)
    del open_map["input_schema"]["additionalProperties"]
    assert "additionalProperties must be false" in ask(api, tools=[open_map])
    optional = copy.deepcopy(TOOL)
    optional["input_schema"]["properties"].update({f"p{k}": {"type": "number"} for k in range(25)})
    assert "25 optional parameters, at most 24" in ask(api, tools=[optional])
    unstrict = {**bounded, "strict": False}
    assert ask(api, tools=[unstrict]).stop_reason == "end_turn"


def test_tool_results_answer_the_tool_uses_of_the_turn_before(api):
    use = tool_use_block("check_point", {"point": [1, 2]}, id="toolu_rule")
    result = {"type": "tool_result", "tool_use_id": "toolu_rule", "content": "ok"}

    def conversation(answer_turn):
        return [{"role": "user", "content": "check"},
                {"role": "assistant", "content": [use]}, {"role": "user", "content": answer_turn}]

    good = ask(api, model="claude-haiku-4-5", tools=[TOOL], messages=conversation([result]))
    assert good.stop_reason == "end_turn"
    assert "without `tool_result` blocks immediately after" in ask(
        api, model="claude-haiku-4-5", tools=[TOOL],
        messages=conversation([{"type": "text", "text": "go on"}]))
    assert "tool_result blocks must come first" in ask(
        api, model="claude-haiku-4-5", tools=[TOOL],
        messages=conversation([{"type": "text", "text": "here:"}, result]))
    stray = {**result, "tool_use_id": "toolu_other"}
    assert "unexpected `tool_use_id`" in ask(api, model="claude-haiku-4-5", tools=[TOOL],
                                             messages=conversation([stray]))
    assert "must end with a user message" in ask(
        api, messages=[{"role": "user", "content": "hi"}, {"role": "assistant", "content": "Th"}])


def test_thinking_blocks_go_back_with_the_tool_results(api):
    first = ask(api, tools=[TOOL], answer=reply_tool_use("check_point", {"point": [1, 2]}))
    thinking, use = [b.model_dump(mode="json", exclude_none=True) for b in first.content]
    assert thinking["type"] == "thinking" and thinking["signature"].startswith("sig_")
    result = {"type": "tool_result", "tool_use_id": use["id"], "content": "ok"}
    turns = [{"role": "user", "content": "hello"}, {"role": "assistant", "content": [thinking, use]},
             {"role": "user", "content": [result]}]
    assert ask(api, tools=[TOOL], messages=turns).stop_reason == "end_turn"
    turns[1] = {"role": "assistant", "content": [use]}
    assert "thinking blocks of the last assistant turn must be passed back" in ask(
        api, tools=[TOOL], messages=turns)


def test_cache_breakpoints_at_most_four_and_reads_of_the_prefix(api):
    mark = {"type": "ephemeral"}
    system = [{"type": "text", "text": LONG, "cache_control": mark}]
    blocks = [{"type": "text", "text": f"part {k}", "cache_control": mark} for k in range(4)]
    assert "A maximum of 4 blocks with cache_control may be provided. Found 5." in ask(
        api, system=system, messages=[{"role": "user", "content": blocks}])
    first = ask(api, system=system)
    again = ask(api, system=system, messages=[{"role": "user", "content": "something else"}])
    assert first.usage.cache_read_input_tokens == 0 and first.usage.cache_creation_input_tokens > 0
    assert again.usage.cache_read_input_tokens == first.usage.cache_creation_input_tokens
    # a breakpoint on a prefix shorter than the model's minimum: a note, not an error
    notes = len(api.cache.notes)
    short = ask(api, system=[{"type": "text", "text": "short", "cache_control": mark}])
    assert short.usage.cache_creation_input_tokens == 0 and len(api.cache.notes) == notes + 1
    assert "1h may not follow a ttl of 5m" in ask(
        api, system=system, messages=[{"role": "user", "content": [
            {"type": "text", "text": "x", "cache_control": {"type": "ephemeral", "ttl": "1h"}}]}])


def test_a_stream_is_the_real_event_sequence_and_stops_at_max_tokens(api):
    api.script(Reply(content=[{"type": "text", "text": "words " * 400}]))
    body = {"model": "claude-haiku-4-5", "max_tokens": 100, "stream": True,
            "messages": [{"role": "user", "content": "talk"}]}
    request = urllib.request.Request(
        f"{api.base_url}/v1/messages", data=json.dumps(body).encode(), method="POST",
        headers={"x-api-key": api.api_key, "anthropic-version": "2026-10-21",
                 "content-type": "application/json"})
    with urllib.request.urlopen(request, timeout=10) as response:
        assert response.headers["content-type"] == "text/event-stream"
        kinds = [line[7:] for line in response.read().decode().splitlines()
                 if line.startswith("event: ")]
    assert kinds[:3] == ["message_start", "ping", "content_block_start"]
    assert set(kinds[3:-3]) == {"content_block_delta"}
    assert kinds[-3:] == ["content_block_stop", "message_delta", "message_stop"]
    message = ask(api, model="claude-haiku-4-5", max_tokens=100,
                  answer=Reply(content=[{"type": "text", "text": "words " * 400}]))
    assert message.stop_reason == "max_tokens" and message.usage.output_tokens == 100
    assert 0 < len(message.content[0].text) < 2400
