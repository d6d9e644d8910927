"""The turns of a conversation: the messages EFLUX sends, and the answers it takes from
the model's replies (a tool call, or JSON text), asking again when an answer is unusable."""

from __future__ import annotations

import copy
import json
import re
from collections.abc import Callable, Sequence
from typing import Any

from eflux_core.kernel.codec import to_data
from eflux_core.kernel.errors import PlanningFailed
from eflux_plugins.anthropic.schemas import CHECK_TOOLS
from eflux_plugins.anthropic.session import STAGE_TITLES, LlmSession, Reply


def user_turn(blocks: list[dict] | str) -> dict:
    return {"role": "user", "content": blocks if isinstance(blocks, str) else list(blocks)}


def text_blocks(parts: Sequence[str]) -> list[dict]:
    """A user turn's text parts as blocks; the first, the grounding, heads the cache."""
    return [{"type": "text", "text": p} for p in parts]


def assistant_turn(reply: Reply) -> dict:
    # the API refuses empty text blocks in a request, even ones it sent itself
    return {"role": "assistant", "content": [copy.deepcopy(b) for b in reply.content
                                             if not (b.get("type") == "text" and not b.get("text"))]}


def tool_result(tool_use_id: str, content: Any, is_error: bool = False) -> dict:
    text = content if isinstance(content, str) else json.dumps(content, allow_nan=False)
    block = {"type": "tool_result", "tool_use_id": tool_use_id, "content": text}
    if is_error:
        block["is_error"] = True
    return block


def json_from_text(text: str) -> tuple[Any, str | None]:
    """The JSON object a text reply consists of (alone, or as its one fenced block)."""
    body = text.strip()
    fences = re.findall(r"```(?:json)?\s*\n(.*?)\n?```", body, re.DOTALL)
    if len(fences) == 1:
        body = fences[0].strip()
    if not body:
        return None, "the reply holds no answer: neither a tool call nor JSON text"

    def reject_constant(name: str):
        raise ValueError(f"{name} is not a JSON number")

    try:
        data = json.loads(body, parse_constant=reject_constant)
    except ValueError as exc:
        return None, f"the reply is not valid JSON ({exc})"
    if not isinstance(data, dict):
        return None, f"the reply's JSON is a {type(data).__name__}, not an object"
    return data, None


def correction(reply: Reply, answer_name: str, problems: Sequence[str]) -> dict:
    """The user turn that tells the model what was wrong with its answer."""
    text = ("Your answer cannot be used:\n" + "\n".join(f"- {p}" for p in problems)
            + f"\nCorrect it and call `{answer_name}` again.")
    uses = reply.tool_uses()
    if not uses:
        return user_turn(text)
    return user_turn([tool_result(u["id"], text if u.get("name") == answer_name else
                                  not_this_stage(u.get("name"), answer_name), True)
                      for u in uses])


def not_this_stage(name: str | None, answer_name: str) -> str:
    if name in CHECK_TOOLS:
        return f"`{name}` is answered in Stage III only; answer with `{answer_name}`"
    return f"`{name}` is not this stage's tool; answer with `{answer_name}`"


def cut_off(reply: Reply) -> str:
    return f"the reply was cut off at max_tokens = {reply.max_tokens} before it was complete"


def budget_note(reply: Reply, budget: int, answer_name: str, advice: str = "") -> dict:
    """What a request after a cut-off reply adds to the last user turn: the budget."""
    return {"type": "text", "text": (
        f"Your previous reply was cut off at {reply.max_tokens} output tokens, before it was "
        f"complete, and could not be used. This request allows {budget} output tokens, "
        f"thinking included: keep reasoning and text short{advice}, and call `{answer_name}`.")}


def with_note(messages: Sequence[dict], note: dict) -> list[dict]:
    """The conversation with `note` added at the end of its last (user) turn."""
    out = copy.deepcopy(list(messages))
    content = out[-1]["content"]
    if isinstance(content, str):
        content = [{"type": "text", "text": content}]
    out[-1] = {**out[-1], "content": [*content, note]}
    return out


def answer_input(reply: Reply, answer_name: str) -> tuple[Any, str | None]:
    if reply.cut_off:  # a tool call in it may be truncated too
        return None, cut_off(reply)
    block = reply.answer([answer_name])
    if block is not None:
        return block.get("input"), None
    if reply.stop_reason == "refusal":
        return None, "the model refused to answer"
    if reply.tool_uses():
        names = ", ".join(u.get("name", "?") for u in reply.tool_uses())
        return None, f"the reply calls {names} instead of `{answer_name}`"
    return json_from_text(reply.text())


def converse(session: LlmSession, system: str, user: list[dict], tools: list[dict],
             answer_name: str, parse: Callable[[Any], tuple[Any, list[str]]],
             subject: str) -> Any:
    """Ask until `parse` accepts the answer, at most anthropic.corrections + 1 times. A reply
    cut off at max_tokens is asked again with the largest budget, and the model told so."""
    messages = [user_turn(user)]
    problems: list[str] = []
    replies = session.llm.corrections + 1
    budget = session.budget(session.llm.reply_tokens)
    for _ in range(replies):
        reply = session.send(system, messages, tools, max_tokens=budget, answer=answer_name)
        raw, problem = answer_input(reply, answer_name)
        result, problems = (None, [problem]) if problem else parse(raw)
        if not problems:
            session.record(reply, parsed=to_data(result), final=True)
            return result
        session.record(reply, parsed=raw, parse_error="; ".join(problems))
        if reply.cut_off:
            budget = session.largest_budget
            messages = with_note(messages, budget_note(reply, budget, answer_name))
        else:
            messages += [assistant_turn(reply), correction(reply, answer_name, problems)]
    raise PlanningFailed(
        f"{STAGE_TITLES[session.ctx.stage]}: the model's answer for {subject} was still unusable "
        f"after {replies} repl{'y' if replies == 1 else 'ies'}: {'; '.join(problems)}. The "
        f"exchanges are in the run's recording. Allow more corrections (anthropic.corrections), "
        f"{'raise anthropic.reply_tokens or anthropic.max_tokens, ' if reply.cut_off else ''}try "
        f"another model (anthropic.model) or use the deterministic plugin "
        f"(--use {session.ctx.stage}=geometric).")
