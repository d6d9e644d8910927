"""A local stand-in for the Anthropic Messages API, served over HTTP on 127.0.0.1.

Tests start it themselves (`with FakeMessagesApi(key) as api:`), point the SDK at it with
ANTHROPIC_BASE_URL=api.base_url, and script it with a queue of steps, one per request
received (SDK retries included):

    api.script(reply_tool_use("submit_plan", plan), http_error(429, retry_after_ms=10),
               delayed(3.0, reply_text("late")), lambda request: reply_text(...))

A step is a `Reply`, an `HttpError`, a `Delayed` step, or a callable that receives the
request (a `Received`) and returns one of those, so an answer can be computed from what
was sent. Every request is kept in `api.requests` for assertions. The server speaks the
wire format of POST /v1/messages: it checks the key (x-api-key or Authorization: Bearer),
the anthropic-version header and the body's required fields, and rejects the sampling
parameters the API version the SDK sends no longer takes (temperature, top_p, top_k),
so a client that sends them fails here as it would against the real API. A request with
no step left gets a 400 (which the SDK does not retry), so an under-scripted test fails
loudly instead of hanging.
"""

from __future__ import annotations

import itertools
import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from attrs import define, field, frozen

REJECTED_FIELDS = ("temperature", "top_p", "top_k")
REQUIRED_FIELDS = ("model", "max_tokens", "messages")

_ids = itertools.count(1)


@frozen
class Reply:
    """A 200 response: a complete assistant message."""

    content: tuple[dict, ...] = field(converter=tuple)
    stop_reason: str = "end_turn"
    input_tokens: int = 100
    output_tokens: int = 50


@frozen
class HttpError:
    """An error response with the API's error body and optional retry headers."""

    status: int
    error_type: str = "api_error"
    message: str = "scripted error"
    headers: dict = field(factory=dict)


@frozen
class Delayed:
    """Wait `seconds` before answering with `then` (a client time-out closes first)."""

    seconds: float
    then: Step


Step = Reply | HttpError | Delayed | Callable[["Received"], Any]


@frozen
class Received:
    """One request as the server got it."""

    path: str
    headers: dict  # lower-case names
    body: Any

    @property
    def messages(self) -> list:
        return self.body.get("messages", [])

    @property
    def last_user_text(self) -> str:
        """All text of the last user turn (tool results included), for assertions."""
        return _text_of(self.messages[-1]["content"]) if self.messages else ""

    @property
    def all_text(self) -> str:
        system = self.body.get("system", "")
        system = system if isinstance(system, str) else _text_of(system)
        return system + "\n" + "\n".join(_text_of(m["content"]) for m in self.messages)

    def tool_results(self) -> list[dict]:
        """The tool_result blocks of the last user turn."""
        if not self.messages or isinstance(self.messages[-1]["content"], str):
            return []
        return [b for b in self.messages[-1]["content"] if b.get("type") == "tool_result"]


def _text_of(content) -> str:
    if isinstance(content, str):
        return content
    parts = []
    for block in content:
        if block.get("type") == "text":
            parts.append(block["text"])
        elif block.get("type") == "tool_result":
            parts.append(_text_of(block.get("content", "")))
        elif block.get("type") == "tool_use":
            parts.append(json.dumps(block.get("input")))
    return "\n".join(parts)


# ---- step builders ----------------------------------------------------------------------------


def text_block(text: str) -> dict:
    return {"type": "text", "text": text}


def tool_use_block(name: str, input: dict, id: str | None = None) -> dict:
    return {"type": "tool_use", "id": id or f"toolu_{next(_ids):04d}", "name": name,
            "input": input}


def reply_text(text: str, **kwargs) -> Reply:
    return Reply(content=[text_block(text)], **kwargs)


def reply_tool_use(name: str, input: dict, *, text: str | None = None, **kwargs) -> Reply:
    blocks = ([text_block(text)] if text else []) + [tool_use_block(name, input)]
    return Reply(content=blocks, stop_reason="tool_use", **kwargs)


def reply_tools(*calls: tuple[str, dict], text: str | None = None, **kwargs) -> Reply:
    """One reply with several tool_use blocks."""
    blocks = ([text_block(text)] if text else []) + [tool_use_block(n, i) for n, i in calls]
    return Reply(content=blocks, stop_reason="tool_use", **kwargs)


def http_error(status: int, *, retry_after_ms: float | None = None,
               retry_after: float | None = None, message: str = "scripted error") -> HttpError:
    kinds = {400: "invalid_request_error", 401: "authentication_error", 404: "not_found_error",
             429: "rate_limit_error", 529: "overloaded_error"}
    headers = {}
    if retry_after_ms is not None:
        headers["retry-after-ms"] = str(retry_after_ms)
    if retry_after is not None:
        headers["retry-after"] = str(retry_after)
    return HttpError(status, kinds.get(status, "api_error"), message, headers)


def delayed(seconds: float, then: Step) -> Delayed:
    return Delayed(seconds, then)


# ---- the server ----------------------------------------------------------------------------


@define
class FakeMessagesApi:
    """The server. Use as a context manager; it listens on a free loopback port."""

    api_key: str = "sk-ant-test-key"
    requests: list[Received] = field(factory=list)
    _steps: list[Step] = field(factory=list)
    _lock: threading.Lock = field(factory=threading.Lock)
    _stop: threading.Event = field(factory=threading.Event)
    _server: ThreadingHTTPServer | None = None
    _thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}"

    def env(self) -> dict[str, str]:
        """Environment variables that point the SDK (and eflux) at this server."""
        return {"ANTHROPIC_BASE_URL": self.base_url, "ANTHROPIC_API_KEY": self.api_key}

    def script(self, *steps: Step) -> FakeMessagesApi:
        with self._lock:
            self._steps.extend(steps)
        return self

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._steps)

    def __enter__(self) -> FakeMessagesApi:
        api = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:  # noqa: N802 (http.server's naming)
                api._handle(self)

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True,
                                        name="fake-messages-api")
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._server.shutdown()
        self._server.server_close()

    # ---- handling one request ----------------------------------------------------------------

    def _handle(self, handler: BaseHTTPRequestHandler) -> None:
        length = int(handler.headers.get("content-length") or 0)
        raw = handler.rfile.read(length)
        headers = {k.lower(): v for k, v in handler.headers.items()}
        try:
            body = json.loads(raw or b"{}")
        except ValueError:
            body = None
        received = Received(path=handler.path.split("?")[0], headers=headers, body=body)
        with self._lock:
            self.requests.append(received)
        problem = self._request_problem(received)
        if problem is not None:
            self._send(handler, problem)
            return
        with self._lock:
            step = self._steps.pop(0) if self._steps else None
        if step is None:
            self._send(handler, HttpError(400, "invalid_request_error",
                                          "fake server: no scripted response left for this request"))
            return
        self._answer(handler, step, received)

    def _request_problem(self, r: Received) -> HttpError | None:
        if r.path != "/v1/messages":
            return HttpError(404, "not_found_error", f"fake server: no route {r.path}")
        bearer = r.headers.get("authorization", "")
        key = r.headers.get("x-api-key") or (bearer[7:] if bearer.startswith("Bearer ") else None)
        if key != self.api_key:
            return HttpError(401, "authentication_error", "invalid x-api-key")
        if not r.headers.get("anthropic-version"):
            return HttpError(400, "invalid_request_error", "anthropic-version header is required")
        if not isinstance(r.body, dict):
            return HttpError(400, "invalid_request_error", "the body is not a JSON object")
        missing = [f for f in REQUIRED_FIELDS if f not in r.body]
        if missing:
            return HttpError(400, "invalid_request_error", f"{missing[0]}: Field required")
        extra = [f for f in REJECTED_FIELDS if f in r.body]
        if extra:
            return HttpError(400, "invalid_request_error", f"{extra[0]}: Extra inputs are not permitted")
        return None

    def _answer(self, handler, step: Step, received: Received) -> None:
        while True:
            if isinstance(step, Delayed):
                if self._stop.wait(step.seconds):
                    return
                step = step.then
            elif callable(step) and not isinstance(step, (Reply, HttpError)):
                step = step(received)
            else:
                break
        self._send(handler, step, received)

    def _send(self, handler, step: Reply | HttpError, received: Received | None = None) -> None:
        if isinstance(step, Reply):
            model = (received.body or {}).get("model", "claude-test") if received else "claude-test"
            payload = {"id": f"msg_{next(_ids):06d}", "type": "message", "role": "assistant",
                       "model": model, "content": list(step.content),
                       "stop_reason": step.stop_reason, "stop_sequence": None,
                       "usage": {"input_tokens": step.input_tokens,
                                 "output_tokens": step.output_tokens}}
            status, headers = 200, {}
        else:
            payload = {"type": "error", "error": {"type": step.error_type, "message": step.message}}
            status, headers = step.status, step.headers
        data = json.dumps(payload).encode()
        try:
            handler.send_response(status)
            handler.send_header("content-type", "application/json")
            handler.send_header("content-length", str(len(data)))
            handler.send_header("request-id", f"req_{next(_ids):06d}")
            for name, value in headers.items():
                handler.send_header(name, value)
            handler.end_headers()
            handler.wfile.write(data)
            handler.wfile.flush()
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up (a time-out): nothing to answer
