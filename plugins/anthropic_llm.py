"""Stage plugins `anthropic`: Stages I-III of the paper reasoned by Claude.

    Stage I    B -> C   one narrow region per conversation, guided protocol (layout, pattern,
                        reverse-consistency check, then the schema); EFLUX checks the labels
                        against B and asks again when they disagree
    Stage II   C -> A   guided chain of thought with a reverse prediction, the decision rule
                        and the canonical pattern-strategy mappings; EFLUX checks coverage,
                        schedule, widths and partitions, and asks again when they fail
    Stage III  A -> Π   a strict JSON plan; the model may call the validator's Point, Path and
                        Snapshot checks as tools (run here, through `request.validator`);
                        retries carry γ, F, Π*, H and the repair mode (minimal edits of Π*
                        in local-fix mode, a regeneration in full-replan mode)

Structured output comes through tool use: each stage offers an answer tool whose input
schema is derived from the event schemas in `schemas/` (the same C, A and Π the
deterministic stages fill). Replies are parsed strictly; in Stage III anything unusable
becomes the candidate the validator reports (a schema violation in H), never a crash.

Every request is an `llm_exchange` event with the messages sent, the reply, the tool
results, usage, latency and what was parsed; `final` marks the reply a stage took its
result from (the `recorded` plugin replays those). The client is the official SDK,
imported only when a request is made; ANTHROPIC_API_KEY and ANTHROPIC_BASE_URL are
honoured; rate limits, server errors and time-outs are retried with the SDK's backoff
(setting `retries`), then end the run with a PlanningFailed. The key is never recorded.
Sampling parameters are not sent: the API version of the SDK 2.x (2026-10-21) rejects
them, so the setting `temperature` is recorded as not applied.

Its settings (`[plugins.anthropic]`, `--option anthropic.KEY=VALUE`) are
AnthropicSettings below, shared by the three stages.
"""

from __future__ import annotations

import copy
import json
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import attrs
from attrs import frozen

from eflux_core.kernel.codec import describe_error, from_data, to_data
from eflux_core.kernel.contracts import (
    Registration,
    SceneRequest,
    StageContext,
    StrategyRequest,
    WaypointRequest,
    stage,
)
from eflux_core.kernel.errors import InputError, PlanningFailed
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.kernel.verdict import Violation
from eflux_core.model.exchange import LlmExchange
from eflux_core.model.params import param
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import Station, WaypointPlan
from eflux_core.model.problem import Problem
from eflux_core.model.regions import EnvironmentRecords, NarrowRegion
from eflux_core.model.scene import RegionContext, SceneContext, severity_of
from eflux_core.model.strategy import AdaptationStrategy
from eflux_core.numerics.strategy_checks import check_strategy, num
from eflux_plugins import prompts
from eflux_plugins.reasoning import no_region_strategy, scene_overview

PLUGIN_ID = "anthropic"
KEY_ENV = "ANTHROPIC_API_KEY"
BASE_URL_ENV = "ANTHROPIC_BASE_URL"
DEFAULT_BASE_URL = "https://api.anthropic.com"
VIOLATIONS_SHOWN = 20    # violation records shown per attempt in a retry prompt

STAGE_TITLES = {"scene": "Stage I (scene interpretation)",
                "strategy": "Stage II (adaptation strategy)",
                "waypoints": "Stage III (waypoint generation)"}


# ---- registration --------------------------------------------------------------------------


@frozen
class AnthropicSettings:
    """The LLM client of the `anthropic` stage plugins."""

    model: str = param("claude-sonnet-4-5", "model name")
    temperature: float = param(0.2, "sampling temperature of the paper; not sent, because the "
                               "API version of the anthropic SDK 2.x (2026-10-21) rejects "
                               "sampling parameters", minimum=0, maximum=1)
    max_tokens: int = param(8192, "largest reply", minimum=1)
    timeout: float = param(120.0, "time allowed for one request", unit="s", exclusive_minimum=0)
    retries: int = param(2, "retries of rate-limited, failed or timed-out requests", minimum=0)
    tool_rounds: int = param(8, "largest number of tool-calling rounds in one Stage III attempt",
                             minimum=0)
    corrections: int = param(2, "times Stage I (per region) or Stage II asks again after an "
                             "answer that is unusable or inconsistent with B", minimum=0)


@hookimpl
def eflux_plugin_settings() -> dict[str, type]:
    return {PLUGIN_ID: AnthropicSettings}


@hookimpl
def eflux_register_scene_interpreters() -> list[Registration]:
    return [Registration(PLUGIN_ID, stage(interpret_scene, preflight=preflight),
                         "Claude reads each narrow region of B (guided protocol, checked against B)")]


@hookimpl
def eflux_register_adaptation_strategies() -> list[Registration]:
    return [Registration(PLUGIN_ID, stage(choose_strategy, preflight=preflight),
                         "Claude chooses deformation or reconfiguration (guided CoT, checked)")]


@hookimpl
def eflux_register_waypoint_generators() -> list[Registration]:
    return [Registration(PLUGIN_ID, stage(generate_waypoints, preflight=preflight),
                         "Claude proposes stations, may call the validator's checks as tools")]


def settings_of(ctx: StageContext) -> AnthropicSettings:
    return ctx.settings or AnthropicSettings()


def preflight(problem: Problem, settings: Any) -> None:
    """A missing key or SDK is reported before any stage runs."""
    import importlib.util

    if not os.environ.get(KEY_ENV):
        raise InputError(
            f"the `anthropic` stage plugins need an API key, and {KEY_ENV} is not set. Set it "
            f"(and {BASE_URL_ENV} to go through a gateway or a local server), or plan this "
            f"stage offline with the deterministic plugin (drop --llm anthropic, or "
            f"--use STAGE=geometric).")
    if importlib.util.find_spec("anthropic") is None:
        raise InputError("the `anthropic` stage plugins need the Python package `anthropic` "
                         "(the official SDK); install it with `pip install anthropic`.")


# ---- numbers and text of the grounding ----------------------------------------------------------


def pt(p: Sequence[float]) -> str:
    return f"[{num(p[0])}, {num(p[1])}]"


def pts(points: Sequence[Sequence[float]]) -> str:
    return "[" + ", ".join(pt(p) for p in points) + "]"


def workspace_text(problem: Problem) -> str:
    return pts(problem.workspace.boundary)


def team_text(problem: Problem, records: EnvironmentRecords) -> str:
    team = problem.team
    formation = team.formation
    n = formation.count
    offsets = ", ".join(f"{rid} {pt(o)}" for rid, o in zip(formation.robot_ids, formation.offsets))
    complete = len(formation.edges) == n * (n - 1) // 2
    topology = "the complete graph" if complete else \
        "edges " + ", ".join(f"{a}-{b}" for a, b in formation.edges)
    return (f"{n} robots ({', '.join(formation.robot_ids)}) of radius r = {num(team.robot_radius)} m "
            f"with safety margin δ = {num(team.safety_margin)} m: every robot centre keeps "
            f"r+δ = {num(team.clearance)} m from obstacles and the boundary, every pair of centres "
            f"keeps 2(r+δ) = {num(team.separation)} m, and 2r = {num(2 * team.robot_radius)} m. "
            f"Nominal formation F `{formation.name}` (team frame: x forward along γ, y to the "
            f"left, centroid at the origin): {offsets}; topology E_nom: {topology}. Its "
            f"path-lateral footprint width W_nom = {num(records.nominal_width)} m.")


def obstacles_text(problem: Problem) -> str:
    if not problem.obstacles:
        return "none"
    lines = []
    for o in problem.obstacles:
        if o.shape == "circle":
            lines.append(f"- {o.id}: circle, centre {pt(o.center)}, radius {num(o.radius)}")
        else:
            lines.append(f"- {o.id}: {o.shape}, vertices {pts(o.vertices)}")
    return "\n".join(lines)


def path_text(path: CentroidPath) -> str:
    return "\n".join(f"- s {num(s)}: {pt(p)}" for s, p in zip(path.arc_lengths, path.points))


def _ids(ids: Sequence[str]) -> str:
    return ", ".join("the workspace boundary" if i == "boundary" else i for i in ids) or "nothing"


def region_list_text(records: EnvironmentRecords) -> str:
    if not records.regions:
        return "none"
    lines = []
    for r in records.regions:
        relation = (f"then {r.relation_to_next} with the next region (gap {num(r.gap_to_next)} m)"
                    if r.relation_to_next else "the last region")
        lines.append(f"- {r.id}: s {num(r.arc_range[0])} to {num(r.arc_range[1])} m, "
                     f"ρ = {num(r.width_ratio)}, w^safe = {num(r.safe_width)} m; {relation}")
    return "\n".join(lines)


def region_text(region: NarrowRegion, problem: Problem) -> str:
    r2 = 2 * problem.team.robot_radius
    cs = region.cross_section
    channels = "\n".join(
        f"    - channel {k + 1}: lateral offsets {num(c.offset_min)} to {num(c.offset_max)} m "
        f"(centre {num(c.center_offset)} m, width {num(c.width)} m, "
        f"{'traversable' if c.traversable else 'too narrow for one robot'}), bounded left by "
        f"{_ids([c.left_obstacle])}, right by {_ids([c.right_obstacle])}"
        for k, c in enumerate(cs.channels)) or "    - none"
    nominal = region.safe_width >= region.nominal_width
    connected = region.safe_width >= r2
    gap = (f"{num(region.gap_to_next)} m of free path to the next region, relation "
           f"`{region.relation_to_next}`" if region.relation_to_next else "none (the last region)")
    return (f"{region.id}:\n"
            f"  - extent: s {num(region.arc_range[0])} to {num(region.arc_range[1])} m along γ "
            f"(length {num(region.length)} m)\n"
            f"  - narrowest: w_j = {num(region.min_width)} m at s {num(region.min_width_s)} m, "
            f"point {pt(region.min_width_point)}\n"
            f"  - bounded on the left of γ by {_ids(region.left_obstacles)}; on the right by "
            f"{_ids(region.right_obstacles)}; nearby context: {_ids(region.context_obstacles)}\n"
            f"  - W_nom = {num(region.nominal_width)} m, ρ_j = w_j / W_nom = "
            f"{num(region.width_ratio)}, w_j^safe = w_j - 2δ = {num(region.safe_width)} m\n"
            f"  - smallest formation margin c_m {num(region.min_margin)} m; width trend "
            f"{num(region.width_trend)} m per m; net heading change {num(region.heading_change)} "
            f"rad, total turning {num(region.total_turn)} rad\n"
            f"  - cross-section at s {num(cs.s)} m, heading {num(cs.heading)} rad, reaching "
            f"{num(cs.half_range)} m each side of γ (left positive), "
            f"{len(cs.traversable_channels)} traversable channel(s):\n{channels}\n"
            f"  - gap to the next region: {gap}\n"
            f"  - precomputed: w^safe >= W_nom (nominal formation fits)? "
            f"{'yes' if nominal else 'no'} ({num(region.safe_width)} vs {num(region.nominal_width)} m); "
            f"w^safe >= 2r (a connected deformation fits)? {'yes' if connected else 'no'} "
            f"({num(region.safe_width)} vs {num(r2)} m)")


def records_text(records: EnvironmentRecords, problem: Problem) -> str:
    if not records.regions:
        return "no narrow regions: the nominal formation clears every obstacle along γ"
    return "\n".join(region_text(r, problem) for r in records.regions)


def as_json(value: Any) -> str:
    return json.dumps(to_data(value), indent=1, ensure_ascii=False)


# ---- answer schemas, derived from the event schemas -------------------------------------------


def answer_schema(event: str, definition: str,
                  drop: Mapping[str, Sequence[str]] | None = None) -> dict:
    """The JSON Schema of `definition` in the event schema `event`, self-contained for a
    tool's input_schema: references inlined, fields listed in `drop` (per definition)
    removed, fields with defaults made optional, units folded into the descriptions."""
    import eflux_schemas

    defs = eflux_schemas.load(f"events/{event}.v1.schema.json")["$defs"]
    drop = drop or {}

    def resolve_def(name: str) -> dict:
        node = copy.deepcopy(defs[name])
        props = node.get("properties", {})
        for key in drop.get(name, ()):
            props.pop(key, None)
        node["required"] = [k for k in node.get("required", [])
                            if k in props and "default" not in props[k]]
        return resolve(node)

    def resolve(node: Any) -> Any:
        if isinstance(node, list):
            return [resolve(v) for v in node]
        if not isinstance(node, dict):
            return node
        if "$ref" in node:
            return resolve_def(node["$ref"].rsplit("/", 1)[-1])
        out = {k: resolve(v) for k, v in node.items() if k not in ("default", "x-unit")}
        if "x-unit" in node:
            out["description"] = (out.get("description", "") + f" [{node['x-unit']}]").strip()
        items = out.get("prefixItems")
        if items and all(i == items[0] for i in items):
            out.pop("prefixItems")
            out["items"] = items[0]
        return out

    return resolve_def(definition)


def _object(properties: dict, required: Sequence[str], description: str = "") -> dict:
    schema = {"type": "object", "additionalProperties": False, "properties": properties,
              "required": list(required)}
    if description:
        schema["description"] = description
    return schema


def _text(description: str) -> dict:
    return {"type": "string", "description": description}


def scene_tool() -> dict:
    context = answer_schema("scene", "RegionContext",
                            {"RegionContext": ("traversable_channels", "reasoning")})
    protocol = {
        "layout": _text("step 1: the local obstacle layout (bounding obstacles on each side, "
                        "context obstacles, the narrowest cross-section and its channels)"),
        "pattern_evidence": _text("step 2: the evidence from B that decides the pattern"),
        "reverse_check": _text("step 3: what your labels predict B shows, compared with B"),
    }
    schema = _object({**protocol, **context["properties"]},
                     [*protocol, *context["required"]], context.get("description", ""))
    return {"name": "submit_region_context",
            "description": "Submit the interpretation of the narrow region asked about.",
            "input_schema": schema}


STRATEGY_STEPS = ("path_reading", "region_grouping", "strategy_evaluation",
                  "reverse_prediction", "feasibility_checks")


def strategy_tool() -> dict:
    strategy = answer_schema("strategy", "AdaptationStrategy",
                             {"AdaptationStrategy": ("trace", "checks")})
    steps = {
        "path_reading": _text("1: the path-level picture of the regions"),
        "region_grouping": _text("2: which regions are handled together, and why"),
        "strategy_evaluation": _text("3: deformation versus reconfiguration per group, with "
                                     "the deciding numbers from B"),
        "reverse_prediction": _text("4: the simulated team behaviour, checked against C"),
        "feasibility_checks": _text("5: coverage, widths, partitions, merges"),
    }
    schema = _object({"reasoning": _object(steps, list(steps), "the guided chain of thought"),
                      **strategy["properties"]}, ["reasoning", *strategy["required"]],
                     strategy.get("description", ""))
    return {"name": "submit_strategy",
            "description": "Submit the adaptation strategy for every narrow region.",
            "input_schema": schema}


def plan_schema() -> dict:
    return answer_schema("candidate", "WaypointPlan",
                         {"WaypointPlan": ("attempt",), "Station": ("t",)})


def station_schema() -> dict:
    return answer_schema("candidate", "Station", {"Station": ("t",)})


def waypoint_tools(local_fix: bool) -> list[dict]:
    station = station_schema()
    point = station["properties"]["positions"]["additionalProperties"]
    tools = [
        {"name": "check_point",
         "description": "Point check: the clearance of one point to the obstacles and the "
                        "boundary, against r+δ.",
         "input_schema": _object({"point": point}, ["point"])},
        {"name": "check_path",
         "description": "Segment/path check: the smallest clearance along a polyline (two "
                        "points for one segment, or a robot's whole path), against r+δ.",
         "input_schema": _object({"points": {"type": "array", "items": point, "minItems": 2}},
                                 ["points"])},
        {"name": "check_snapshot",
         "description": "Snapshot check of one station: pairwise separation against 2(r+δ), "
                        "the realized normalized Laplacian, the shape error and λ2 per subgroup.",
         "input_schema": _object({"positions": station["properties"]["positions"],
                                  "groups": station["properties"]["groups"]}, ["positions"])},
        {"name": "submit_plan",
         "description": "Submit the whole waypoint plan Π (ends the attempt).",
         "input_schema": plan_schema()},
    ]
    if local_fix:
        edit = _object({"station": {"type": "integer", "minimum": 0,
                                    "description": "index of the station of Π* to change"},
                        "positions": station["properties"]["positions"],
                        "groups": station["properties"]["groups"]},
                       ["station", "positions"],
                       "new positions for some or all robots of one station of Π* (robots not "
                       "listed keep theirs); groups replaces the station's partition if given")
        tools.append({"name": "submit_edits",
                      "description": "Submit minimal edits of the best candidate Π* (ends the "
                                     "attempt); every station not listed stays as it is.",
                      "input_schema": _object({"edits": {"type": "array", "items": edit,
                                                         "minItems": 1},
                                               "note": _text("what the edits fix")},
                                              ["edits"])})
    return tools


ANSWER_TOOLS = ("submit_plan", "submit_edits")
CHECK_TOOLS = ("check_point", "check_path", "check_snapshot")


def schema_problems(schema: dict, data: Any, limit: int = 4) -> list[str]:
    from jsonschema import Draft202012Validator

    errors = sorted(Draft202012Validator(schema).iter_errors(data), key=lambda e: list(e.path))
    out = []
    for error in errors[:limit]:
        where = "/".join(str(p) for p in error.absolute_path) or "the answer"
        out.append(f"at {where}: {error.message}")
    if len(errors) > limit:
        out.append(f"and {len(errors) - limit} more schema error(s)")
    return out


# ---- the client and the exchange record -----------------------------------------------------------


@frozen
class Reply:
    """One request and what came back."""

    round: int
    system: str
    messages: tuple[Any, ...]
    tools: tuple[str, ...]
    content: tuple[dict, ...]
    stop_reason: str | None
    input_tokens: int
    output_tokens: int
    latency: float

    def tool_uses(self) -> list[dict]:
        return [b for b in self.content if b.get("type") == "tool_use"]

    def text(self) -> str:
        return "\n".join(b.get("text", "") for b in self.content if b.get("type") == "text")

    def answer(self, names: Sequence[str]) -> dict | None:
        for block in self.tool_uses():
            if block.get("name") in names:
                return block
        return None


class LlmSession:
    """The requests of one stage call: the SDK client, the round counter, and the record of
    every exchange through `ctx.emit`."""

    def __init__(self, ctx: StageContext, attempt: int, prompt: prompts.PromptTemplate) -> None:
        self.ctx = ctx
        self.llm = settings_of(ctx)
        self.attempt = attempt
        self.prompt = prompt
        self.key = os.environ.get(KEY_ENV) or ""
        self.base_url = os.environ.get(BASE_URL_ENV) or None
        self.round = 0
        self._client = None

    def client(self):
        if self._client is None:
            import anthropic

            timeout = anthropic.Timeout(self.llm.timeout, connect=min(self.llm.timeout, 10.0))
            self._client = anthropic.Anthropic(api_key=self.key, base_url=self.base_url,
                                               max_retries=self.llm.retries, timeout=timeout,
                                               open_telemetry=False)
        return self._client

    def send(self, system: str, messages: list[dict], tools: list[dict]) -> Reply:
        """One request (with the SDK's retries). A failure is recorded, then ends the run."""
        import anthropic

        self.round += 1
        sent = tuple(copy.deepcopy(messages))
        names = tuple(t["name"] for t in tools)
        self.ctx.progress(f"{self.llm.model}: request {self.round}"
                          + (f" of attempt {self.attempt}" if self.attempt else ""))
        start = time.perf_counter()
        try:
            message = self.client().messages.create(
                model=self.llm.model, max_tokens=self.llm.max_tokens, system=system,
                messages=list(sent), tools=tools, tool_choice={"type": "auto"})
        except anthropic.AnthropicError as exc:
            latency = time.perf_counter() - start
            reason = self.redact(_describe_api_error(exc, self.llm))
            self._emit(self.round, system, sent, names, (), None, 0, 0, latency, error=reason)
            raise PlanningFailed(self.failure_message(reason)) from None
        latency = time.perf_counter() - start
        usage = message.usage
        return Reply(round=self.round, system=system, messages=sent, tools=names,
                     content=tuple(_block_data(b) for b in message.content),
                     stop_reason=message.stop_reason, input_tokens=usage.input_tokens or 0,
                     output_tokens=usage.output_tokens or 0, latency=latency)

    def record(self, reply: Reply, *, parsed: Any = None, parse_error: str | None = None,
               tool_results: Sequence[dict] = (), final: bool = False) -> None:
        self._emit(reply.round, reply.system, reply.messages, reply.tools, reply.content,
                   reply.stop_reason,
                   reply.input_tokens, reply.output_tokens, reply.latency, parsed=parsed,
                   parse_error=parse_error, tool_results=tuple(tool_results), final=final)

    def _emit(self, round_: int, system, messages, tools, content, stop_reason, input_tokens,
              output_tokens, latency, *, error=None, parsed=None, parse_error=None,
              tool_results=(), final=False) -> None:
        self.ctx.emit("llm_exchange", LlmExchange(
            stage=self.ctx.stage, attempt=self.attempt, round=round_, model=self.llm.model,
            temperature=None, max_tokens=self.llm.max_tokens, system=system, messages=messages,
            tools=tools, response=content, stop_reason=stop_reason, input_tokens=input_tokens,
            output_tokens=output_tokens, latency=round(latency, 6), error=error, parsed=parsed,
            parse_error=parse_error, tool_results=tool_results, final=final,
            prompt=self.prompt.ident, timeout=self.llm.timeout, retries=self.llm.retries))

    def redact(self, text: str) -> str:
        return text.replace(self.key, "[API key]") if self.key else text

    def failure_message(self, reason: str) -> str:
        where = self.base_url or DEFAULT_BASE_URL
        return (f"{STAGE_TITLES[self.ctx.stage]} got no answer from the Anthropic API at {where}: "
                f"{reason}. Every exchange so far is in the run's recording (`eflux inspect`). "
                f"Try again later, raise anthropic.retries or anthropic.timeout, check "
                f"{BASE_URL_ENV}, or plan this stage offline (--use {self.ctx.stage}=geometric).")


def _describe_api_error(exc: Exception, llm) -> str:
    import anthropic

    retries = f"{llm.retries} retr{'y' if llm.retries == 1 else 'ies'}"
    if isinstance(exc, anthropic.APITimeoutError):
        return f"every request timed out after {num(llm.timeout)} s ({retries})"
    if isinstance(exc, anthropic.APIConnectionError):
        return f"cannot connect ({retries}): {exc}"
    if isinstance(exc, anthropic.APIStatusError):
        status = exc.status_code
        what = ("rate limited" if status == 429 else "authentication failed (check the key)"
                if status in (401, 403) else "server error" if status >= 500
                else "the request was refused")
        detail = exc.message if isinstance(exc.message, str) else str(exc)
        suffix = f" after {retries}" if status == 429 or status >= 500 else ""
        return f"{what}, HTTP {status}{suffix}: {detail}"
    return f"{type(exc).__name__}: {exc}"


def _block_data(block) -> dict:
    """A reply block as plain data, in the form it is sent back in the next request."""
    kind = getattr(block, "type", None)
    if kind == "text":
        return {"type": "text", "text": block.text}
    if kind == "tool_use":
        return {"type": "tool_use", "id": block.id, "name": block.name, "input": block.input}
    return block.model_dump(mode="json", exclude_none=True)


def _user(blocks: list[dict] | str) -> dict:
    return {"role": "user", "content": blocks if isinstance(blocks, str) else list(blocks)}


def _assistant(reply: Reply) -> dict:
    # the API refuses empty text blocks in a request, even ones it sent itself
    return {"role": "assistant", "content": [copy.deepcopy(b) for b in reply.content
                                             if not (b.get("type") == "text" and not b.get("text"))]}


def _tool_result(tool_use_id: str, content: Any, is_error: bool = False) -> dict:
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


def _correction(reply: Reply, answer_name: str, problems: Sequence[str]) -> dict:
    """The user turn that tells the model what was wrong with its answer."""
    text = ("Your answer cannot be used:\n" + "\n".join(f"- {p}" for p in problems)
            + f"\nCorrect it and call `{answer_name}` again.")
    uses = reply.tool_uses()
    if not uses:
        return _user(text)
    return _user([_tool_result(u["id"], text if u.get("name") == answer_name else
                               f"there is no tool `{u.get('name')}` in this stage", True)
                  for u in uses])


CUT_OFF = "the reply was cut off at anthropic.max_tokens before it was complete"


def _answer_input(reply: Reply, answer_name: str) -> tuple[Any, str | None]:
    if reply.stop_reason == "max_tokens":  # a tool call in it may be truncated too
        return None, CUT_OFF
    block = reply.answer([answer_name])
    if block is not None:
        return block.get("input"), None
    if reply.stop_reason == "refusal":
        return None, "the model refused to answer"
    if reply.tool_uses():
        names = ", ".join(u.get("name", "?") for u in reply.tool_uses())
        return None, f"the reply calls {names} instead of `{answer_name}`"
    return json_from_text(reply.text())


def converse(session: LlmSession, system: str, user: str, tool: dict,
             parse: Callable[[Any], tuple[Any, list[str]]], subject: str) -> Any:
    """Ask until `parse` accepts the answer, at most anthropic.corrections + 1 times."""
    messages = [_user(user)]
    problems: list[str] = []
    replies = session.llm.corrections + 1
    for _ in range(replies):
        reply = session.send(system, messages, [tool])
        raw, problem = _answer_input(reply, tool["name"])
        result, problems = (None, [problem]) if problem else parse(raw)
        if not problems:
            session.record(reply, parsed=to_data(result), final=True)
            return result
        session.record(reply, parsed=raw, parse_error="; ".join(problems))
        messages += [_assistant(reply), _correction(reply, tool["name"], problems)]
    raise PlanningFailed(
        f"{STAGE_TITLES[session.ctx.stage]}: the model's answer for {subject} was still unusable "
        f"after {replies} repl{'y' if replies == 1 else 'ies'}: {'; '.join(problems)}. The exchanges are in the run's "
        f"recording. Allow more corrections (anthropic.corrections), try another model "
        f"(anthropic.model) or use the deterministic plugin "
        f"(--use {session.ctx.stage}=geometric).")


# ---- Stage I: B -> C ----------------------------------------------------------------------------


def interpret_scene(request: SceneRequest, ctx: StageContext) -> SceneContext:
    template = prompts.load("scene")
    session = LlmSession(ctx, 0, template)
    records, problem = request.records, request.problem
    tool = scene_tool()
    contexts = []
    for k, region in enumerate(records.regions):
        previous = records.regions[k - 1].relation_to_next if k else None
        ctx.progress(f"interpreting {region.id}")
        system, user = scene_prompt(template, request, region)
        contexts.append(converse(
            session, system, user, tool,
            lambda raw, region=region, previous=previous, prompt=system + user:
                parse_region_context(raw, region, previous, problem, prompt, tool),
            region.id))
    return SceneContext(regions=contexts, overview=scene_overview(request.path, contexts))


def scene_prompt(template: prompts.PromptTemplate, request: SceneRequest,
                 region: NarrowRegion) -> tuple[str, str]:
    problem, records = request.problem, request.records
    user = template.render(
        "user", workspace=workspace_text(problem), team=team_text(problem, records),
        path_length=num(request.path.length), path=path_text(request.path),
        obstacles=obstacles_text(problem), region_list=region_list_text(records),
        region_id=region.id, region_record=region_text(region, problem))
    return template.render("system"), user


NUMBER = re.compile(r"(?<![\w.\-])-?\d+(?:\.\d+)?(?![\w.]*\w)")


def numbers_in(text: str, ids: Sequence[str] = ()) -> list[str]:
    """The numbers a text quotes, as written; identifiers (which may hold digits) left out."""
    for ident in sorted(ids, key=len, reverse=True):
        text = text.replace(ident, " ")
    return NUMBER.findall(text)


def unquoted_numbers(text: str, source: str, ids: Sequence[str]) -> list[str]:
    """Numbers in `text` that are not numbers of `source`, rounded to as many decimals as
    `text` writes them with (so 0.39 quotes 0.389, 0.4 does not quote 0.389)."""
    known = [float(k) for k in numbers_in(source, ids)]
    out = []
    for quoted in numbers_in(text, ids):
        decimals = len(quoted.partition(".")[2])
        tolerance = 0.5 * 10.0 ** -min(decimals, 3) + 1e-9
        if not any(abs(float(quoted) - k) <= tolerance for k in known):
            out.append(quoted)
    return out


def parse_region_context(raw: Any, region: NarrowRegion, previous, problem: Problem,
                         prompt: str, tool: dict) -> tuple[RegionContext | None, list[str]]:
    problems = schema_problems(tool["input_schema"], raw)
    if problems:
        return None, problems
    fields = {k: v for k, v in raw.items() if k not in ("layout", "pattern_evidence", "reverse_check")}
    reasoning = (f"layout: {raw['layout']}\npattern: {raw['pattern_evidence']}\n"
                 f"reverse check: {raw['reverse_check']}")
    try:
        context = from_data(RegionContext, {
            **fields, "traversable_channels": len(region.cross_section.traversable_channels),
            "reasoning": reasoning})
    except Exception as exc:
        return None, [describe_error(exc)]
    return context, region_consistency(context, region, previous, problem, prompt)


def region_consistency(c: RegionContext, region: NarrowRegion, previous, problem: Problem,
                       prompt: str) -> list[str]:
    """Stage I's reverse-consistency check on our side: the labels that B decides."""
    r2 = 2 * problem.team.robot_radius
    out = []
    if c.region_id != region.id:
        out.append(f"region_id is {c.region_id!r}, but the region asked about is {region.id!r}")
    expected = severity_of(region, problem.team.robot_radius)
    if c.severity != expected:
        out.append(f"severity {c.severity!r} disagrees with B: ρ = {num(region.width_ratio)} and "
                   f"w^safe = {num(region.safe_width)} m against 2r = {num(r2)} m make it {expected!r}")
    nominal = region.safe_width >= region.nominal_width
    if c.nominal_passable != nominal:
        out.append(f"nominal_passable must be {str(nominal).lower()}: w^safe = "
                   f"{num(region.safe_width)} m, W_nom = {num(region.nominal_width)} m")
    connected = region.safe_width >= r2
    if c.connected_passable != connected:
        out.append(f"connected_passable must be {str(connected).lower()}: w^safe = "
                   f"{num(region.safe_width)} m, 2r = {num(r2)} m")
    if c.relation_to_previous != previous:
        out.append(f"relation_to_previous must be {json.dumps(previous)} as B gives it")
    if c.relation_to_next != region.relation_to_next:
        out.append(f"relation_to_next must be {json.dumps(region.relation_to_next)} as B gives it")
    if c.pattern == "dual_bypass" and len(region.cross_section.traversable_channels) < 2:
        out.append("pattern dual_bypass needs at least two traversable channels, and B's "
                   "cross-section has fewer")
    bounding = [i for i in (*region.left_obstacles, *region.right_obstacles) if i != "boundary"]
    if bounding and not any(i in c.description for i in bounding):
        out.append(f"the description must name the bounding obstacles ({', '.join(bounding)})")
    invented = unquoted_numbers(c.description, prompt, _all_ids(problem, region))
    if invented:
        out.append(f"the description quotes numbers that are not in the records: "
                   f"{', '.join(invented)}; quote numbers only as given")
    return out


def _all_ids(problem: Problem, *regions: NarrowRegion) -> list[str]:
    return [*(o.id for o in problem.obstacles), *problem.team.robot_ids, *(r.id for r in regions)]


# ---- Stage II: C -> A ---------------------------------------------------------------------------


def choose_strategy(request: StrategyRequest, ctx: StageContext) -> AdaptationStrategy:
    if not request.records.regions:
        return no_region_strategy()
    template = prompts.load("strategy")
    session = LlmSession(ctx, 0, template)
    system, user = strategy_prompt(template, request)
    tool = strategy_tool()
    return converse(session, system, user, tool,
                    lambda raw: parse_strategy(raw, request, tool), "the strategy")


def strategy_prompt(template: prompts.PromptTemplate, request: StrategyRequest) -> tuple[str, str]:
    problem, records = request.problem, request.records
    sp = problem.params.strategy
    user = template.render(
        "user", workspace=workspace_text(problem), team=team_text(problem, records),
        path_length=num(request.path.length), path=path_text(request.path),
        obstacles=obstacles_text(problem), region_records=records_text(records, problem),
        scene=as_json(request.scene), lead_in=num(sp.lead_in), recovery=num(sp.recovery),
        width_slack=num(sp.width_slack), max_distortion=num(sp.max_distortion),
        region_ids=", ".join(r.id for r in records.regions))
    return template.render("system"), user


def parse_strategy(raw: Any, request: StrategyRequest,
                   tool: dict) -> tuple[AdaptationStrategy | None, list[str]]:
    problems = schema_problems(tool["input_schema"], raw)
    if problems:
        return None, problems
    trace = tuple(f"{step.replace('_', ' ')}: {raw['reasoning'][step]}" for step in STRATEGY_STEPS)
    try:
        strategy = from_data(AdaptationStrategy, {"adaptations": raw["adaptations"],
                                                  "trace": list(trace), "checks": []})
    except Exception as exc:
        return None, [describe_error(exc)]
    problems, checks = check_strategy(strategy, request.records, request.problem.team,
                                      request.path.length)
    return attrs.evolve(strategy, checks=checks), problems


# ---- Stage III: A -> Π --------------------------------------------------------------------------


def generate_waypoints(request: WaypointRequest, ctx: StageContext) -> WaypointPlan:
    template = prompts.load("waypoints")
    session = LlmSession(ctx, request.attempt, template)
    mode = request.feedback[-1].mode if request.feedback else None
    local_fix = mode == "local-fix" and request.best is not None
    tools = waypoint_tools(local_fix)
    budget = settings_of(ctx).tool_rounds
    system, user = waypoint_prompt(template, request, earlier_parse_errors(ctx, request.attempt),
                                   tool_rounds=budget)
    messages = [_user(user)]
    used = 0
    while True:
        reply = session.send(system, messages, tools)
        answer = reply.answer(ANSWER_TOOLS)
        checks = [u for u in reply.tool_uses() if u.get("name") in CHECK_TOOLS]
        if answer is None and checks and used < budget:
            used += 1
            results = [run_tool(request.validator, u) for u in reply.tool_uses()]
            session.record(reply, parsed=None, tool_results=results)
            note = ([] if used < budget else
                    [{"type": "text", "text": f"That was the last of your {budget} tool round(s) "
                                              f"in this attempt: submit the plan now."}])
            messages += [_assistant(reply), _user([*results, *note])]
            continue
        plan, problem = plan_from_reply(reply, answer, request,
                                        budget if checks and used >= budget else None)
        session.record(reply, parsed=to_data(plan), parse_error=problem, final=True)
        return plan


def run_tool(validator, use: dict) -> dict:
    """One tool call of the model, answered by the validator (errors become tool errors)."""
    name, args = use.get("name"), use.get("input") or {}
    try:
        if name == "check_point":
            result = validator.check_point(args["point"])
        elif name == "check_path":
            result = validator.check_path(args["points"])
        elif name == "check_snapshot":
            result = validator.check_snapshot(args["positions"], args.get("groups"))
        else:
            return _tool_result(use["id"], f"`{name}` cannot be called before the answer; "
                                           f"call it to submit, alone", True)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        missing = f"missing argument {exc}" if isinstance(exc, KeyError) else str(exc)
        return _tool_result(use["id"], f"{name}: {missing}", True)
    return _tool_result(use["id"], result)


def plan_from_reply(reply: Reply, answer: dict | None, request: WaypointRequest,
                    out_of_rounds: int | None) -> tuple[WaypointPlan, str | None]:
    """The candidate this reply gives; an unusable reply gives an empty stand-in (its note
    says why) so the validator reports it as a schema violation. `out_of_rounds` is the
    tool-round budget when the reply came after the last round, else None."""
    if reply.stop_reason == "max_tokens":
        return stand_in(request, CUT_OFF), CUT_OFF
    if answer is not None and answer.get("name") == "submit_edits":
        return edits_plan(answer.get("input"), request)
    if answer is not None:
        raw, problem = answer.get("input"), None
    elif out_of_rounds is not None:
        raw, problem = None, (f"the tool rounds (anthropic.tool_rounds = {out_of_rounds}) ran "
                              f"out before a plan was submitted")
    else:
        raw, problem = _answer_input(reply, "submit_plan")
    if problem is None:
        plan, problem = parse_plan(raw, request.attempt)
        if plan is not None:
            return plan, None
    return stand_in(request, problem), problem


def parse_plan(raw: Any, attempt: int) -> tuple[WaypointPlan | None, str | None]:
    problems = schema_problems(plan_schema(), raw)
    if problems:
        return None, "the plan does not fit the schema: " + "; ".join(problems)
    try:
        return from_data(WaypointPlan, {**raw, "attempt": attempt}), None
    except Exception as exc:
        return None, f"the plan does not fit the schema: {describe_error(exc)}"


def edits_plan(raw: Any, request: WaypointRequest) -> tuple[WaypointPlan, str | None]:
    """Π* with the model's edits applied."""
    best = request.best
    schema = next(t for t in waypoint_tools(True) if t["name"] == "submit_edits")["input_schema"]
    problems = schema_problems(schema, raw)
    if best is None:
        problems.append("there is no Π* to edit")
    if not problems:
        bad = [e["station"] for e in raw["edits"] if e["station"] >= len(best.stations)]
        if bad:
            problems.append(f"Π* has stations 0 to {len(best.stations) - 1}; no station {bad[0]}")
    if problems:
        problem = "the edits cannot be applied: " + "; ".join(problems)
        return stand_in(request, problem), problem
    stations = list(best.stations)
    for edit in raw["edits"]:
        k = edit["station"]
        positions = {**stations[k].positions, **edit["positions"]}
        groups = edit.get("groups", stations[k].groups)
        stations[k] = Station(positions=positions, groups=groups)
    edited = sorted({e["station"] for e in raw["edits"]})
    note = f"local fix of Π* (attempt {best.attempt}): stations {edited} edited"
    if raw.get("note"):
        note += f"; {raw['note']}"
    return WaypointPlan(robots=best.robots, stations=stations, attempt=request.attempt,
                        note=note), None


def stand_in(request: WaypointRequest, problem: str) -> WaypointPlan:
    return WaypointPlan(robots=request.problem.team.robot_ids, stations=(),
                        attempt=request.attempt, note=f"unusable reply: {problem}")


def earlier_parse_errors(ctx: StageContext, attempt: int) -> list[tuple[int, str]]:
    """Why earlier attempts' replies were unusable (the verdict only says the candidate was
    empty), read back from this run's own exchange events."""
    out = []
    for event in ctx.bus.events:
        p = event.payload
        if event.kind == "llm_exchange" and p.stage == ctx.stage and p.final and \
                p.parse_error and p.attempt < attempt:
            out.append((p.attempt, p.parse_error))
    return out


def waypoint_prompt(template: prompts.PromptTemplate, request: WaypointRequest,
                    parse_errors: Sequence[tuple[int, str]] = (),
                    tool_rounds: int = AnthropicSettings().tool_rounds) -> tuple[str, str]:
    problem, records, path = request.problem, request.records, request.path
    team = problem.team
    end_heading = float(path.heading(path.length))
    goal_slots = team.formation.placed(problem.task.goal, end_heading)
    start = problem.start_positions()
    user = template.render(
        "user", workspace=workspace_text(problem), team=team_text(problem, records),
        start=_positions_text(team.robot_ids, start), goal=pt(problem.task.goal),
        goal_slots=_positions_text(team.robot_ids, goal_slots),
        endpoint_tolerance=num(problem.params.validation.endpoint_tolerance),
        path_length=num(path.length), path=path_text(path), obstacles=obstacles_text(problem),
        region_records=records_text(records, problem), scene=as_json(request.scene),
        strategy=as_json(request.strategy),
        station_spacing=num(problem.params.waypoints.station_spacing),
        progress_tolerance=num(problem.params.validation.progress_tolerance),
        direction_tolerance=num(problem.params.validation.direction_tolerance),
        tool_rounds=tool_rounds, attempt=request.attempt,
        attempts=problem.params.planning.attempts,
        retry=retry_text(template, request, parse_errors))
    return template.render("system"), user


def retry_text(template: prompts.PromptTemplate, request: WaypointRequest,
               parse_errors: Sequence[tuple[int, str]]) -> str:
    if not request.feedback:
        return ""
    feedback = feedback_text(request.feedback, parse_errors)
    mode = request.feedback[-1].mode
    best = request.best
    if mode == "local-fix" and best is not None:
        violations = request.best_verdict.blocking_violations if request.best_verdict else ()
        return template.render(
            "local-fix", feedback=feedback, best_violations=violations_text(violations),
            best_size=f"attempt {best.attempt}, {len(best.stations)} stations", best=plan_text(best))
    best_section = "" if best is None or not best.stations else (
        f"\nFor reference, the best candidate so far (attempt {best.attempt}, "
        f"{len(best.stations)} stations):\n{plan_text(best)}")
    return template.render("full-replan", feedback=feedback, best_section=best_section)


def feedback_text(feedback, parse_errors: Sequence[tuple[int, str]]) -> str:
    errors = dict(parse_errors)
    parts = []
    for entry in feedback:
        head = (f"attempt {entry.attempt}: {entry.blocking} blocking violation(s); repair mode "
                f"chosen after it: {entry.mode}")
        if entry.attempt in errors:
            head += f"\n  its reply was unusable: {errors[entry.attempt]}"
        parts.append(head + "\n" + violations_text(entry.violations, indent="  "))
    return "\n".join(parts)


def violations_text(violations: Sequence[Violation], indent: str = "") -> str:
    if not violations:
        return indent + "- none"
    ordered = sorted(violations, key=lambda v: not v.blocking)
    lines = [indent + "- " + violation_line(v) for v in ordered[:VIOLATIONS_SHOWN]]
    if len(ordered) > VIOLATIONS_SHOWN:
        lines.append(indent + f"- and {len(ordered) - VIOLATIONS_SHOWN} more")
    return "\n".join(lines)


def violation_line(v: Violation) -> str:
    parts = [("blocking " if v.blocking else "diagnostic ") + v.kind]
    if v.robots:
        parts.append("robots " + ", ".join(v.robots))
    if v.obstacle:
        parts.append(f"obstacle {v.obstacle}")
    if v.stations:
        parts.append(f"stations {v.stations[0]}-{v.stations[1]}")
    if v.segments:
        parts.append(f"segments {v.segments[0]}-{v.segments[1]}")
    if v.required is not None and v.actual is not None:
        parts.append(f"required {num(v.required)}, actual {num(v.actual)}, error {num(v.error)}")
    return "; ".join(parts) + f": {v.message}"


def plan_text(plan: WaypointPlan) -> str:
    lines = []
    for k, station in enumerate(plan.stations):
        positions = ", ".join(f"{r} {pt(station.positions[r])}" for r in plan.robots
                              if r in station.positions)
        groups = "[" + ", ".join("[" + ", ".join(g) + "]" for g in station.groups) + "]"
        lines.append(f"#{k}: {positions}; groups {groups}")
    return "\n".join(lines)


def _positions_text(robots: Sequence[str], xy) -> str:
    return ", ".join(f"{r} {pt(p)}" for r, p in zip(robots, xy))
