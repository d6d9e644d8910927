"""Stage plugins `anthropic`: Stages I-III of the paper reasoned by Claude.

    Stage I    B -> C   one narrow region per conversation, guided protocol (layout, pattern,
                        reverse-consistency check, then the schema); EFLUX checks the labels
                        against B and asks again when they disagree        (`scene`)
    Stage II   C -> A   guided chain of thought with a reverse prediction, the decision rule
                        and the canonical pattern-strategy mappings; EFLUX checks coverage,
                        schedule, widths and partitions, and asks again     (`strategy`)
    Stage III  A -> Π   a strict JSON plan; the model may call the validator's Point, Path and
                        Snapshot checks as tools (run here, through `request.validator`);
                        retries carry γ, F, Π*, H and the repair mode (minimal edits of Π*
                        in local-fix mode, a regeneration in full-replan mode) (`waypoints`)

The package is split by concern: `grounding` writes B, I and γ as prompt text, `schemas`
derives the answer tools from the event schemas in `schemas/`, `session` is the client
(the official SDK, imported on the first request) and the record of every request as an
`llm_exchange` event, `turns` builds the messages and parses answers, and `feedback`
writes H and Π* for a retry. The key is never recorded.

Its settings (`[plugins.anthropic]`, `--option anthropic.KEY=VALUE`) are
`session.AnthropicSettings`, shared by the three stages.
"""

from __future__ import annotations

from eflux_core.kernel.contracts import Registration, stage
from eflux_core.kernel.hookspec import hookimpl
from eflux_plugins.anthropic.scene import interpret_scene
from eflux_plugins.anthropic.session import PLUGIN_ID, AnthropicSettings, preflight
from eflux_plugins.anthropic.strategy import choose_strategy
from eflux_plugins.anthropic.waypoints import generate_waypoints

__all__ = ["PLUGIN_ID", "AnthropicSettings", "interpret_scene", "choose_strategy",
           "generate_waypoints"]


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
