"""LLM exchanges: one event per request to a language model and its response."""

from __future__ import annotations

from typing import Any

from attrs import field, frozen


@frozen
class LlmExchange:
    """A request, the response (or the error instead of one), and what was parsed from it.
    The API key is never part of it."""

    stage: str = field(metadata={"doc": "scene, strategy or waypoints"})
    attempt: int = field(metadata={"doc": "Stage III attempt k (0 for Stages I and II)"})
    round: int = field(metadata={"doc": "request number within the attempt (tool-calling rounds)"})
    model: str
    temperature: float
    max_tokens: int
    system: str = field(metadata={"doc": "the system prompt"})
    messages: tuple[Any, ...] = field(converter=tuple, metadata={"doc": "the messages sent, in Messages API form"})
    tools: tuple[str, ...] = field(converter=tuple, metadata={"doc": "names of the tools offered"})
    response: tuple[Any, ...] = field(converter=tuple, metadata={"doc": "content blocks of the reply"})
    stop_reason: str | None
    input_tokens: int
    output_tokens: int
    latency: float = field(metadata={"doc": "time from request to reply, SDK retries included", "unit": "s"})
    error: str | None = field(metadata={"doc": "why there is no reply (rate limit, server error, time-out)"})
    parsed: Any = field(metadata={"doc": "the structured result parsed from the reply, if any"})
    parse_error: str | None = field(metadata={"doc": "why the reply could not be used"})

    def summary(self) -> str:
        if self.error:
            return f"{self.stage} attempt {self.attempt} round {self.round}: error {self.error}"
        result = "parsed" if self.parse_error is None else f"unusable: {self.parse_error}"
        return (f"{self.stage} attempt {self.attempt} round {self.round}: {self.stop_reason}, "
                f"{self.input_tokens}+{self.output_tokens} tokens, {self.latency:.2f} s, {result}")

